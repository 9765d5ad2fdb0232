"""MCAP files packed record by record from the spec, for tests that need every offset known.

Independent of navkf's writer and of the ``mcap`` package: the record layouts are the spec's.
"""

from __future__ import annotations

import struct
import zlib

import lz4.frame  # type: ignore[import-untyped]
import zstandard

MAGIC = b"\x89MCAP0\r\n"


def rec(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def text(value: str) -> bytes:
    data = value.encode()
    return struct.pack("<I", len(data)) + data


HEADER = rec(0x01, text("") + text("hand-built"))
FINISH = rec(0x0F, struct.pack("<I", 0)) + rec(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC


def schema(sid: int, name: str = "s") -> bytes:
    return rec(0x03, struct.pack("<H", sid) + text(name) + text("jsonschema") + text("{}"))


def channel(cid: int, topic: str, sid: int = 0) -> bytes:
    return rec(0x04, struct.pack("<HH", cid, sid) + text(topic) + text("json") + b"\0\0\0\0")


def message(cid: int, log_time: int, data: bytes, seq: int = 0) -> bytes:
    return rec(0x05, struct.pack("<HIQQ", cid, seq, log_time, log_time + 1) + data)


def chunk(
    records: bytes,
    start: int,
    end: int,
    *,
    compression: str = "",
    usize: int | None = None,
    crc: int | None = None,
    stored: bytes | None = None,
) -> bytes:
    if stored is None:
        if compression == "zstd":
            stored = zstandard.ZstdCompressor().compress(records)
        elif compression == "lz4":
            stored = lz4.frame.compress(records)
        else:
            stored = records
    fixed = struct.pack(
        "<QQQI",
        start,
        end,
        len(records) if usize is None else usize,
        zlib.crc32(records) if crc is None else crc,
    )
    return rec(0x06, fixed + text(compression) + struct.pack("<Q", len(stored)) + stored)
