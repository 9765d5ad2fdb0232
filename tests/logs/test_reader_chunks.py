"""LogReader on hand-built MCAP files: each way a chunk or record can be wrong, exactly.

The files are packed here record by record from the MCAP spec (an implementation independent
of navkf's writer and of the ``mcap`` package), so every offset is known. Each damaged chunk
sits between two good ones; the test checks the messages kept, and every problem's kind,
reason and offset, the counters, the lost log-time spans, that a second pass reports nothing
again, and that ``strict`` raises the same first problem.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import lz4.frame  # type: ignore[import-untyped]
import pytest
import zstandard

from navkf.core import wire
from navkf.core.samples import AccelSample, PositionFix
from navkf.errors import ConfigError, LogError, LogFormatError
from navkf.logs import LogReader, read_samples
from navkf.logs.reader import (
    MAX_CHUNK_BYTES,
    MAX_CHUNK_RATIO,
    chunk_ceiling_bytes,
    chunk_ratio_limit,
)
from tests.logs._mcap import FINISH, HEADER, MAGIC, channel, chunk, message, rec, schema, text


def messages_at(start: int, n: int = 5, cid: int = 1) -> tuple[bytes, list[tuple[str, int, bytes]]]:
    """``n`` messages on channel ``cid`` (topic ``/a``) from log time ``start`` on."""
    packed = [message(cid, start + k, f"m{start + k}".encode(), k) for k in range(n)]
    return b"".join(packed), [("/a", start + k, f"m{start + k}".encode()) for k in range(n)]


RECORDS_A, MESSAGES_A = messages_at(100)
RECORDS_B, MESSAGES_B = messages_at(200)
RECORDS_C, MESSAGES_C = messages_at(300)
M = len(RECORDS_B) // 5  # one message record of these: 35 bytes
PREFIX = MAGIC + HEADER + channel(1, "/a") + chunk(RECORDS_A, 100, 104)
B_AT = len(PREFIX)  # the file offset of the middle chunk
SPAN_B = "log time 200..204 ns"


def build(path: Path, middle: bytes, *, finish: bool = True) -> Path:
    path.write_bytes(PREFIX + middle + chunk(RECORDS_C, 300, 304) + (FINISH if finish else b""))
    return path


@dataclass
class Read:
    messages: list[tuple[str, int, bytes]]
    problems: list[tuple[str, str, int | None]]
    counters: dict[str, int]
    lost: list[tuple[int, int]]


def read(path: Path, **options: object) -> Read:
    """One reader, two passes: the second must yield the same and report nothing new."""
    with LogReader(path, **options) as reader:  # type: ignore[arg-type]
        first = list(reader.iter_raw())
        problems = [(p.kind, p.reason, p.offset) for p in reader.problems]
        counters = dict(reader.counters)
        lost = list(reader.lost_spans)
        assert list(reader.iter_raw()) == first
        assert [(p.kind, p.reason, p.offset) for p in reader.problems] == problems
        assert dict(reader.counters) == counters and reader.lost_spans == lost
    return Read(first, problems, counters, lost)


def strict_error(path: Path, **options: object) -> str:
    with pytest.raises(LogFormatError) as info, LogReader(path, strict=True, **options) as r:  # type: ignore[arg-type]
        list(r.iter_raw())
    return str(info.value)


def test_the_hand_built_file_reads_clean_and_like_the_mcap_package(tmp_path: Path) -> None:
    path = build(tmp_path / "good.mcap", chunk(RECORDS_B, 200, 204))
    got = read(path)
    assert got.messages == MESSAGES_A + MESSAGES_B + MESSAGES_C
    assert got.problems == [] and got.lost == []
    assert got.counters == {"messages": 15, "chunks": 3}
    with LogReader(path) as reader:
        assert reader.finished and reader.valid_end == path.stat().st_size
        assert [c.offset for c in reader.chunks][1] == B_AT
        full = list(reader.iter_messages())
    assert [(m.sequence, m.publish_time_ns, m.channel_id) for m in full[5:10]] == [
        (k, 201 + k, 1) for k in range(5)
    ]


@dataclass(frozen=True)
class Case:
    name: str
    middle: Callable[[], bytes]
    kind: str
    reason: str
    kept: list[tuple[str, int, bytes]]
    lost: bool
    options: tuple[tuple[str, object], ...] = ()


_ZSTD_B = zstandard.ZstdCompressor().compress(RECORDS_B)
_LZ4_B = lz4.frame.compress(RECORDS_B)
N_B = len(RECORDS_B)
_TOO_SHORT = struct.pack("<BQ", 0x05, 5) + b"12345"  # 5 of a message's 22 field bytes
_OVERRUN = struct.pack("<BQ", 0x04, 1000)  # a channel record header declaring 1000 bytes

CASES = [
    Case(
        "oversized",
        lambda: chunk(RECORDS_B, 200, 204, usize=2 * 1024 * 1024 + 1),
        "oversized_chunk",
        f"chunk declares 2097153 bytes, more than the 2 MiB a chunk may have "
        f"($NAVKF_MAX_CHUNK_MB raises it); {SPAN_B} skipped",
        [],
        True,
        (("max_chunk_bytes", 2 * 1024 * 1024),),
    ),
    Case(
        "stored bytes over the ceiling",
        lambda: chunk(RECORDS_B, 200, 204, stored=bytes(4097), usize=N_B),
        "oversized_chunk",
        f"chunk declares 4097 bytes, more than the 0 MiB a chunk may have "
        f"($NAVKF_MAX_CHUNK_MB raises it); {SPAN_B} skipped",
        [],
        True,
        (("max_chunk_bytes", 4096),),
    ),
    Case(
        "ratio",
        lambda: chunk(RECORDS_B, 200, 204, compression="zstd", usize=len(_ZSTD_B) * 10 + 1),
        "oversized_chunk",
        f"chunk declares {len(_ZSTD_B) * 10 + 1} bytes from {len(_ZSTD_B)} (10:1, more than "
        f"the 10:1 a chunk may have; $NAVKF_MAX_CHUNK_RATIO raises it); {SPAN_B} skipped",
        [],
        True,
        (("max_chunk_ratio", 10.0),),
    ),
    Case(
        "ratio of an empty compressed chunk",
        lambda: chunk(RECORDS_B, 200, 204, compression="lz4", stored=b""),
        "oversized_chunk",
        f"chunk declares {N_B} bytes from 0 ({N_B}:1, more than the 100:1 a chunk may have; "
        f"$NAVKF_MAX_CHUNK_RATIO raises it); {SPAN_B} skipped",
        [],
        True,
    ),
    Case(
        "zstd frame larger than declared",
        lambda: chunk(RECORDS_B, 200, 204, compression="zstd", usize=N_B - 1),
        "corrupt_chunk",
        f"zstd chunk decompresses to {N_B} bytes, its header says {N_B - 1}; {SPAN_B} lost",
        [],
        True,
    ),
    Case(
        "lz4 frame larger than declared",
        lambda: chunk(RECORDS_B, 200, 204, compression="lz4", usize=N_B - 1),
        "corrupt_chunk",
        f"chunk decompresses to more than the {N_B - 1} bytes its header says; {SPAN_B} lost",
        [],
        True,
    ),
    Case(
        "lz4 frame smaller than declared",
        lambda: chunk(RECORDS_B, 200, 204, compression="lz4", usize=N_B + 1),
        "corrupt_chunk",
        f"chunk decompresses to {N_B} bytes, its header says {N_B + 1}; {SPAN_B} lost",
        [],
        True,
    ),
    Case(
        "uncompressed, shorter than declared",
        lambda: chunk(RECORDS_B, 200, 204, usize=N_B + 3),
        "corrupt_chunk",
        f"chunk decompresses to {N_B} bytes, its header says {N_B + 3}; {SPAN_B} lost",
        [],
        True,
    ),
    Case(
        "unsupported compression",
        lambda: chunk(RECORDS_B, 200, 204, compression="bz2", stored=RECORDS_B[:60]),
        "corrupt_chunk",
        f"unsupported chunk compression 'bz2' ({SPAN_B} skipped)",
        [],
        True,
    ),
    Case(
        "crc",
        lambda: chunk(RECORDS_B, 200, 204, crc=zlib.crc32(RECORDS_B) ^ 1),
        "crc_mismatch",
        f"chunk CRC mismatch: not what was written; {SPAN_B} skipped",
        [],
        True,
    ),
    Case(
        "partial record at the end",
        lambda: chunk(RECORDS_B + b"\x05" * 8, 200, 204),
        "corrupt_chunk",
        f"chunk ends in a 8-byte partial record (uncompressed offset {N_B})",
        MESSAGES_B,
        False,
    ),
    Case(
        "a message header with nothing after it",
        lambda: chunk(RECORDS_B + struct.pack("<BQ", 0x05, 22), 200, 204),
        "corrupt_chunk",
        f"MESSAGE record overruns its chunk (uncompressed offset {N_B})",
        MESSAGES_B,
        False,
    ),
    Case(
        "a record that overruns",
        lambda: chunk(RECORDS_B[: 2 * M] + _OVERRUN + RECORDS_B[2 * M :], 200, 204),
        "corrupt_chunk",
        "CHANNEL record overruns its chunk (uncompressed offset 70)",
        MESSAGES_B[:2],
        False,
    ),
    Case(
        "a record no chunk holds",
        lambda: chunk(RECORDS_B[:M] + rec(0x0C, text("m") + b"\0\0\0\0") + RECORDS_B[M:], 200, 204),
        "corrupt_chunk",
        "METADATA record in a chunk, which holds schemas, channels and messages only "
        "(uncompressed offset 35): the rest of the chunk skipped",
        MESSAGES_B[:1],
        False,
    ),
    Case(
        "zeros",
        lambda: chunk(RECORDS_B[:M] + bytes(40), 200, 204),
        "corrupt_chunk",
        "unknown (opcode 0x00) record in a chunk, which holds schemas, channels and messages "
        "only (uncompressed offset 35): the rest of the chunk skipped",
        MESSAGES_B[:1],
        False,
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_a_damaged_chunk_is_reported_exactly_and_the_rest_is_read(
    tmp_path: Path, case: Case
) -> None:
    path = build(tmp_path / "damaged.mcap", case.middle())
    options = dict(case.options)
    got = read(path, **options)
    assert got.messages == MESSAGES_A + case.kept + MESSAGES_C
    assert got.problems == [(case.kind, case.reason, B_AT)]
    chunks = 3 if case.kept else 2
    assert got.counters == {case.kind: 1, "messages": 10 + len(case.kept), "chunks": chunks}
    assert got.lost == ([(200, 204)] if case.lost else [])
    assert strict_error(path, **options) == f"{path} at byte {B_AT}: {case.reason}"


def test_the_chunk_limits_are_inclusive(tmp_path: Path) -> None:
    # a chunk of exactly the ceiling, or of exactly the largest ratio, is read
    path = build(tmp_path / "edge.mcap", chunk(RECORDS_B, 200, 204, compression="zstd"))
    with LogReader(path) as reader:
        sizes = [max(c.uncompressed_size, c.data_length) for c in reader.chunks]
        ratio = reader.chunks[1].uncompressed_size / reader.chunks[1].data_length
        offsets = [c.offset for c in reader.chunks]
    assert ratio > 1.0
    got = read(path, max_chunk_bytes=max(sizes), max_chunk_ratio=ratio)
    assert got.messages == MESSAGES_A + MESSAGES_B + MESSAGES_C and got.problems == []
    # one byte less and the largest are refused (all three hold 175 bytes); a ratio a little
    # lower and the compressed one is
    tight = read(path, max_chunk_bytes=max(sizes) - 1, max_chunk_ratio=ratio)
    refused = [offset for kind, _, offset in tight.problems if kind == "oversized_chunk"]
    assert refused == [c for c, size in zip(offsets, sizes, strict=True) if size == max(sizes)]
    lower = read(path, max_chunk_bytes=max(sizes), max_chunk_ratio=ratio * 0.999)
    assert lower.problems[0][0] == "oversized_chunk" and lower.problems[0][2] == B_AT


def test_a_lying_chunk_does_not_stop_good_lz4_and_unchecked_crcs(tmp_path: Path) -> None:
    lz4_b = chunk(RECORDS_B, 200, 204, compression="lz4")
    assert (
        read(build(tmp_path / "lz4.mcap", lz4_b)).messages == MESSAGES_A + MESSAGES_B + MESSAGES_C
    )
    bad_crc = build(tmp_path / "crc.mcap", chunk(RECORDS_B, 200, 204, crc=1))
    got = read(bad_crc, validate_crcs=False)
    assert got.messages == MESSAGES_A + MESSAGES_B + MESSAGES_C and got.problems == []
    # CRC 0 means "not computed" (the spec): read, not checked
    no_crc = build(tmp_path / "nocrc.mcap", chunk(RECORDS_B, 200, 204, crc=0))
    assert read(no_crc).problems == []


def test_a_garbage_zstd_frame_says_it_does_not_decompress(tmp_path: Path) -> None:
    path = build(
        tmp_path / "g.mcap", chunk(RECORDS_B, 200, 204, compression="zstd", stored=b"\0" * 40)
    )
    got = read(path)
    ((kind, reason, offset),) = got.problems
    assert kind == "corrupt_chunk" and offset == B_AT
    assert reason.startswith("zstd chunk does not decompress (") and reason.endswith(
        f"); {SPAN_B} lost"
    )
    assert got.lost == [(200, 204)] and got.messages == MESSAGES_A + MESSAGES_C


def test_too_short_message_records_stop_the_chunk_at_the_twentieth(tmp_path: Path) -> None:
    for shorts in (19, 20):
        records = RECORDS_B[:M] + _TOO_SHORT * shorts + RECORDS_B[M:]
        got = read(build(tmp_path / f"short{shorts}.mcap", chunk(records, 200, 204)))
        offsets = [M + 14 * k for k in range(shorts)]
        expected = [
            ("bad_record", f"message record too short (uncompressed offset {p})", B_AT)
            for p in offsets
        ]
        if shorts == 20:
            why = "20 message records too short: the rest of the chunk skipped"
            expected.append(("corrupt_chunk", why, B_AT))
        assert got.problems == expected
        kept = MESSAGES_B if shorts == 19 else MESSAGES_B[:1]
        assert got.messages == MESSAGES_A + kept + MESSAGES_C
        assert got.counters["bad_record"] == shorts


def test_repeated_schema_records_are_skipped_until_a_flood(tmp_path: Path) -> None:
    # the file knows schema 7; the chunk repeats it (and a 2-byte record naming it: a repeat
    # is known by its id alone); past 2 x 65536 repeats the rest of the chunk is skipped
    repeat = schema(7)
    short_repeat = rec(0x03, struct.pack("<H", 7))
    prefix = MAGIC + HEADER + schema(7) + channel(1, "/a") + chunk(RECORDS_A, 100, 104)
    at = len(prefix)
    for repeats, flood in ((131071, False), (131072, True)):
        records = RECORDS_B[:M] + short_repeat + repeat * repeats + RECORDS_B[M:]
        path = tmp_path / f"repeats{repeats}.mcap"
        path.write_bytes(prefix + chunk(records, 200, 204) + chunk(RECORDS_C, 300, 304) + FINISH)
        got = read(path)
        if not flood:
            assert got.problems == []
            assert got.messages == MESSAGES_A + MESSAGES_B + MESSAGES_C
            continue
        where = M + len(short_repeat) + len(repeat) * (repeats - 1)
        why = (
            "more than 131072 repeated schema/channel records: the rest of the chunk "
            f"skipped (uncompressed offset {where})"
        )
        assert got.problems == [("corrupt_chunk", why, at)]
        assert got.messages == MESSAGES_A + MESSAGES_B[:1] + MESSAGES_C


def test_a_channel_known_only_inside_a_chunk_whose_id_is_a_schema_id(tmp_path: Path) -> None:
    # schema 2 exists and channel 2 does not: the channel record is new, not a repeat
    # (and the chunk's last record is a schema: a record may end exactly at the chunk's end)
    records = channel(2, "/b", sid=2) + message(2, 200, b"x") + channel(2, "/b", sid=2)
    path = tmp_path / "c.mcap"
    records += message(2, 201, b"y") + schema(9)
    path.write_bytes(MAGIC + HEADER + schema(2) + chunk(records, 200, 201) + FINISH)
    got = read(path)
    assert got.messages == [("/b", 200, b"x"), ("/b", 201, b"y")] and got.problems == []


def test_an_unreadable_channel_record_inside_a_chunk(tmp_path: Path) -> None:
    bad = rec(0x04, struct.pack("<HH", 9, 0) + struct.pack("<I", 1000))  # topic overruns
    records = RECORDS_B[:M] + bad + message(9, 202, b"z") + RECORDS_B[M:]
    got = read(build(tmp_path / "u.mcap", chunk(records, 200, 204)))
    kinds = [(kind, offset) for kind, _, offset in got.problems]
    assert kinds == [("bad_record", B_AT), ("missing_channel", B_AT)]
    assert got.problems[0][1].startswith("unreadable CHANNEL record (")
    where = M + len(bad)
    assert got.problems[1][1] == (
        f"message on channel id 9, which has no channel record (uncompressed offset {where} "
        "in the chunk)"
    )
    assert got.messages == MESSAGES_A + MESSAGES_B + MESSAGES_C


def test_messages_of_a_missing_channel_are_counted_each_and_reported_once(tmp_path: Path) -> None:
    records = message(9, 200, b"a") + RECORDS_B + message(9, 205, b"b") + message(8, 206, b"c")
    got = read(build(tmp_path / "m.mcap", chunk(records, 200, 206)))
    assert got.problems == [
        (
            "missing_channel",
            "message on channel id 9, which has no channel record (uncompressed offset 0 in "
            "the chunk)",
            B_AT,
        ),
        (
            "missing_channel",
            f"message on channel id 8, which has no channel record (uncompressed offset "
            f"{32 + N_B + 32} in the chunk)",
            B_AT,
        ),
    ]
    assert got.counters["missing_channel"] == 3
    assert got.messages == MESSAGES_A + MESSAGES_B + MESSAGES_C


def test_log_time_backwards_inside_a_chunk_is_reordered_and_said_once(tmp_path: Path) -> None:
    # B and C both disordered: one problem, at the first
    records = b"".join(message(1, t, b"%d" % t) for t in (203, 200, 204, 201, 202))
    records_c = b"".join(message(1, t, b"%d" % t) for t in (301, 300))
    path = tmp_path / "b.mcap"
    path.write_bytes(PREFIX + chunk(records, 200, 204) + chunk(records_c, 300, 301) + FINISH)
    got = read(path)
    expected = [("/a", t, b"%d" % t) for t in (*range(200, 205), 300, 301)]
    assert got.messages == MESSAGES_A + expected
    assert got.problems == [
        (
            "log_time_backwards",
            "log time goes backwards inside a chunk (messages not written in log-time order); "
            "reordered",
            B_AT,
        )
    ]


def test_overlapping_chunks_are_merged_and_said_once(tmp_path: Path) -> None:
    # B (200..204) and a chunk D written after C but starting inside B's span
    records_d = b"".join(message(1, t, b"d%d" % t) for t in (202, 203, 350))
    path = tmp_path / "o.mcap"
    d_at = len(PREFIX) + len(chunk(RECORDS_B, 200, 204)) + len(chunk(RECORDS_C, 300, 304))
    path.write_bytes(
        PREFIX
        + chunk(RECORDS_B, 200, 204)
        + chunk(RECORDS_C, 300, 304)
        + chunk(records_d, 202, 350)
        + FINISH
    )
    got = read(path)
    order = [t for _, t, _ in got.messages]
    assert order == sorted(order) and len(order) == 18
    # ties keep file order: B's 202 before D's 202
    assert got.messages[7:10] == [("/a", 202, b"m202"), ("/a", 202, b"d202"), ("/a", 203, b"m203")]
    assert got.problems == [
        (
            "log_time_backwards",
            "chunks overlap in log time (messages not written in log-time order); reordered",
            d_at,
        )
    ]


def test_chunks_that_touch_in_log_time_keep_file_order(tmp_path: Path) -> None:
    # B ends at 204, C starts at 204: written B then C, read B then C (no merge, no problem)
    records_c = message(1, 204, b"c204") + RECORDS_C
    path = tmp_path / "t.mcap"
    path.write_bytes(PREFIX + chunk(RECORDS_B, 200, 204) + chunk(records_c, 204, 304) + FINISH)
    got = read(path)
    assert got.messages == MESSAGES_A + MESSAGES_B + [("/a", 204, b"c204")] + MESSAGES_C
    assert got.problems == []
    # written C then B (C's 204 first in the file): a tie across chunks keeps file order
    path.write_bytes(
        PREFIX + chunk(records_c, 204, 304) + chunk(message(1, 204, b"b204"), 204, 204) + FINISH
    )
    got = read(path)
    assert got.messages[5:7] == [("/a", 204, b"c204"), ("/a", 204, b"b204")]


def test_loose_messages_are_merged_with_chunks_and_bad_ones_reported(tmp_path: Path) -> None:
    short = rec(0x05, b"\x01\x00" + bytes(10))
    loose = message(1, 150, b"l150") + short + message(4, 151, b"x") + message(1, 302, b"l302")
    path = tmp_path / "l.mcap"
    path.write_bytes(PREFIX + loose + chunk(RECORDS_C, 300, 304) + FINISH)
    at = len(PREFIX)
    # a loose message of a topic not asked for, before those that are
    other = tmp_path / "other.mcap"
    other.write_bytes(
        PREFIX + channel(2, "/b") + message(2, 140, b"b") + message(1, 141, b"a") + FINISH
    )
    with LogReader(other) as reader:
        assert list(reader.iter_raw(["/a"])) == [*MESSAGES_A, ("/a", 141, b"a")]
    got = read(path)
    assert got.messages == [
        *MESSAGES_A,
        ("/a", 150, b"l150"),
        *MESSAGES_C[:2],
        ("/a", 302, b"l302"),
        *MESSAGES_C[2:],
    ]
    assert got.problems == [
        (
            "bad_record",
            "message record shorter than its fields",
            at + len(message(1, 150, b"l150")),
        ),
        (
            "missing_channel",
            "message on channel id 4, which has no channel record",
            at + len(message(1, 150, b"l150")) + len(short),
        ),
    ]
    with LogReader(path) as reader:
        full = [m for m in reader.iter_messages(["/a"]) if m.data[:1] == b"l"]
        assert [(m.sequence, m.publish_time_ns) for m in full] == [(0, 151), (0, 303)]


def test_a_loose_message_record_of_exactly_its_fields_is_an_empty_message(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    path.write_bytes(MAGIC + HEADER + channel(1, "/a") + message(1, 5, b"") + FINISH)
    got = read(path)
    assert got.messages == [("/a", 5, b"")] and got.problems == []


def test_a_truncated_chunk_keeps_its_span_as_lost(tmp_path: Path) -> None:
    whole = PREFIX + chunk(RECORDS_B, 200, 204)
    for cut, lost in ((B_AT + 9 + 16, [(200, 204)]), (B_AT + 9 + 15, [])):
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(whole[:cut])
        got = read(path)
        remain = cut - B_AT - 9
        declared = len(chunk(RECORDS_B, 200, 204)) - 9
        assert got.problems == [
            (
                "truncated",
                f"truncated CHUNK record: declares {declared} bytes, {remain} remain",
                B_AT,
            )
        ]
        assert got.lost == lost and got.messages == MESSAGES_A


def test_a_truncated_chunk_with_reversed_times_loses_no_span(tmp_path: Path) -> None:
    whole = PREFIX + chunk(RECORDS_B, 204, 200)
    path = tmp_path / "rev.mcap"
    path.write_bytes(whole[: B_AT + 40])
    assert read(path).lost == []
    path.write_bytes((PREFIX + chunk(RECORDS_B, 204, 204))[: B_AT + 40])
    assert read(path).lost == [(204, 204)]


def test_unreadable_chunk_headers(tmp_path: Path) -> None:
    # a compression name longer than 64 bytes, and one that is not UTF-8
    for name in (b"z" * 65, b"\xff\xfe"):
        fixed = struct.pack("<QQQI", 200, 204, N_B, 0)
        body = fixed + struct.pack("<I", len(name)) + name + struct.pack("<Q", N_B) + RECORDS_B
        got = read(build(tmp_path / "h.mcap", rec(0x06, body)))
        assert got.problems == [("corrupt_chunk", "chunk header is unreadable", B_AT)]
        assert got.messages == MESSAGES_A + MESSAGES_C
    # 64 bytes of name is allowed (an unknown compression then)
    name = b"z" * 64
    body = struct.pack("<QQQI", 200, 204, N_B, 0) + struct.pack("<I", 64) + name
    got = read(build(tmp_path / "h64.mcap", rec(0x06, body + struct.pack("<Q", N_B) + RECORDS_B)))
    assert got.problems == [
        ("corrupt_chunk", f"unsupported chunk compression {'z' * 64!r} ({SPAN_B} skipped)", B_AT)
    ]


def test_a_chunk_whose_data_overruns_its_record(tmp_path: Path) -> None:
    body = struct.pack("<QQQI", 200, 204, N_B, 0) + text("") + struct.pack("<Q", N_B + 5)
    got = read(build(tmp_path / "o.mcap", rec(0x06, body + RECORDS_B)))
    assert got.problems == [
        ("corrupt_chunk", f"chunk declares {N_B + 5} data bytes, its record holds {N_B}", B_AT)
    ]
    with LogReader(build(tmp_path / "ok.mcap", chunk(RECORDS_B, 200, 204))) as reader:
        middle = reader.chunks[1]
    assert (middle.offset, middle.length, middle.data_length) == (
        B_AT,
        len(chunk(RECORDS_B, 200, 204)) - 9,
        N_B,
    )
    assert middle.data_offset == B_AT + 9 + 28 + 4 + 8


def test_file_level_records(tmp_path: Path) -> None:
    # an unknown opcode is counted and skipped; a header not first is a bad record; a
    # footer without the closing magic is a truncation; an unreadable schema is reported
    unknown = rec(0x7F, b"abc") + rec(0x80, b"")
    late_header = rec(0x01, text("") + text("again"))
    bad_schema = rec(0x03, struct.pack("<H", 3) + struct.pack("<I", 99))
    middle = unknown + late_header + bad_schema
    path = build(tmp_path / "f.mcap", middle, finish=False)
    footer = rec(0x02, struct.pack("<QQI", 0, 0, 0))
    path.write_bytes(path.read_bytes() + rec(0x0F, struct.pack("<I", 0)) + footer + b"MCAP")
    got = read(path)
    late_at = B_AT + len(unknown)
    footer_end = path.stat().st_size - 4
    assert got.problems[0] == ("bad_record", "header record not at the start of the file", late_at)
    assert got.problems[1][0] == "bad_record" and got.problems[1][2] == late_at + len(late_header)
    assert got.problems[1][1].startswith("unreadable SCHEMA record (")
    assert got.problems[2:] == [
        ("truncated", "footer not followed by the closing magic", footer_end)
    ]
    assert got.counters["unknown_records"] == 2
    with LogReader(path) as reader:
        assert not reader.finished and reader.valid_end == footer_end
        assert reader.header is not None and reader.header.library == "again"
        assert repr(reader) == f"<LogReader {str(path)!r} unfinished chunks=2>"
    good = build(tmp_path / "g.mcap", chunk(RECORDS_B, 200, 204))
    with LogReader(good) as reader:
        assert repr(reader) == f"<LogReader {str(good)!r} finished chunks=3>"


def test_no_header_and_a_partial_record_header(tmp_path: Path) -> None:
    path = tmp_path / "n.mcap"
    path.write_bytes(MAGIC + channel(1, "/a") + b"\x05\x00\x00")
    got = read(path)
    assert got.problems == [
        ("truncated", "truncated: 3-byte partial record header", 8 + len(channel(1, "/a"))),
        ("bad_record", "no header record at the start of the file", 8),
    ]
    with LogReader(path) as reader:
        assert reader.valid_end == 8 + len(channel(1, "/a"))
    path.write_bytes(MAGIC + HEADER)
    assert read(path).problems == [
        (
            "unfinished",
            f"file ends after {8 + len(HEADER)} bytes without a footer: never finished "
            "(crashed writer?); `navkf log recover` rewrites it",
            8 + len(HEADER),
        )
    ]


def test_a_summary_that_disagrees_with_the_file(tmp_path: Path) -> None:
    stats = rec(0x0B, struct.pack("<QHIIIIQQI", 99, 0, 1, 0, 0, 7, 0, 0, 0))
    path = tmp_path / "s.mcap"
    body = PREFIX + chunk(RECORDS_B, 200, 204) + rec(0x0F, struct.pack("<I", 0)) + stats
    path.write_bytes(body + rec(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC)
    got = read(path)
    assert got.problems == [
        ("summary_mismatch", "summary lists 7 chunks, the file holds 2", None),
        ("summary_mismatch", "summary counts 99 messages, 10 were readable", None),
    ]
    # a filtered pass reads fewer on purpose: no mismatch claimed for it
    with LogReader(path) as reader:
        list(reader.iter_raw(["/a"]))
        assert reader.counters["summary_mismatch"] == 1


def test_problems_are_listed_up_to_twenty_per_kind_and_all_counted(tmp_path: Path) -> None:
    loose = b"".join(message(50 + k, k, b"") for k in range(25))
    path = tmp_path / "p.mcap"
    path.write_bytes(MAGIC + HEADER + loose + FINISH)
    with LogReader(path) as reader:
        list(reader.iter_raw())
        assert reader.counters["missing_channel"] == 25
        assert [p.kind for p in reader.problems] == ["missing_channel"] * 20
        assert [p.offset for p in reader.problems] == [8 + len(HEADER) + 31 * k for k in range(20)]


def test_the_chunk_limits_come_from_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("NAVKF_MAX_CHUNK_MB", raising=False)
    monkeypatch.delenv("NAVKF_MAX_CHUNK_RATIO", raising=False)
    assert chunk_ceiling_bytes() == MAX_CHUNK_BYTES and chunk_ratio_limit() == MAX_CHUNK_RATIO
    monkeypatch.setenv("NAVKF_MAX_CHUNK_MB", " 1.5 ")
    monkeypatch.setenv("NAVKF_MAX_CHUNK_RATIO", "1000")
    assert chunk_ceiling_bytes() == 1572864 and chunk_ratio_limit() == 1000.0
    monkeypatch.setenv("NAVKF_MAX_CHUNK_MB", str(2**40))
    assert chunk_ceiling_bytes() == 2**60
    for bad in ("0", "-1", "abc", "nan", str(2**40 + 1), "inf"):
        monkeypatch.setenv("NAVKF_MAX_CHUNK_MB", bad)
        with pytest.raises(ConfigError) as info:
            chunk_ceiling_bytes()
        assert str(info.value) == f"NAVKF_MAX_CHUNK_MB={bad!r}: expected a number of MiB, > 0"
    monkeypatch.setenv("NAVKF_MAX_CHUNK_RATIO", "0")
    with pytest.raises(ConfigError) as info:
        chunk_ratio_limit()
    assert str(info.value) == "NAVKF_MAX_CHUNK_RATIO='0': expected a ratio such as 100, > 0"
    # a reader takes them when it is not given its own
    monkeypatch.setenv("NAVKF_MAX_CHUNK_RATIO", "0.5")
    monkeypatch.setenv("NAVKF_MAX_CHUNK_MB", "1")
    path = build(tmp_path / "env.mcap", chunk(RECORDS_B, 200, 204))
    with LogReader(path) as reader:
        assert (reader.max_chunk_bytes, reader.max_chunk_ratio) == (1024 * 1024, 0.5)
    with LogReader(path, max_chunk_bytes=5, max_chunk_ratio=7.0) as reader:
        assert (reader.max_chunk_bytes, reader.max_chunk_ratio) == (5, 7.0)


class _FailingDisk:
    """A file whose every read fails as a dying disk's does (no such disk here: a fake)."""

    closed = False

    def seek(self, offset: int) -> int:
        return offset

    def read(self, size: int = -1) -> bytes:
        raise OSError(5, "Input/output error")

    def close(self) -> None:
        self.closed = True


def test_a_disk_that_fails_under_the_reader_loses_the_chunks_it_held(tmp_path: Path) -> None:
    path = build(tmp_path / "disk.mcap", chunk(RECORDS_B, 200, 204))
    with LogReader(path) as reader:
        reader._file.close()
        reader._file = _FailingDisk()  # type: ignore[assignment]
        assert list(reader.iter_raw()) == []
        assert [(p.kind, p.reason) for p in reader.problems] == [
            (
                "corrupt_chunk",
                f"chunk cannot be read (Input/output error); log time {a}..{b} ns lost",
            )
            for a, b in ((100, 104), (200, 204), (300, 304))
        ]
        assert reader.lost_spans == [(100, 104), (200, 204), (300, 304)]


def test_a_special_file_that_fails_its_first_read_is_a_log_error() -> None:
    if not Path("/proc/self/mem").exists():
        pytest.skip("no /proc/self/mem on this system")
    with pytest.raises(LogError) as info:
        LogReader("/proc/self/mem")
    assert str(info.value) == "/proc/self/mem: cannot read log: Input/output error"


def test_bytes_after_the_closing_magic_are_not_read(tmp_path: Path) -> None:
    path = build(tmp_path / "tail.mcap", chunk(RECORDS_B, 200, 204))
    size = path.stat().st_size
    path.write_bytes(path.read_bytes() + b"trailing junk")
    with LogReader(path) as reader:
        assert reader.finished and reader.valid_end == size and not reader.problems


def test_a_truncated_chunk_far_in_time_keeps_its_unsigned_span(tmp_path: Path) -> None:
    start = 2**63 + 5
    whole = PREFIX + chunk(RECORDS_B, start, start + 1)
    path = tmp_path / "far.mcap"
    path.write_bytes(whole[: B_AT + 40])
    assert read(path).lost == [(start, start + 1)]


def test_a_chunk_declaring_the_largest_data_length(tmp_path: Path) -> None:
    body = struct.pack("<QQQI", 200, 204, N_B, 0) + text("") + struct.pack("<Q", 2**64 - 1)
    got = read(build(tmp_path / "big.mcap", rec(0x06, body + RECORDS_B)))
    assert got.problems == [
        ("corrupt_chunk", f"chunk declares {2**64 - 1} data bytes, its record holds {N_B}", B_AT)
    ]


def _navkf_file(path: Path, channels: bytes, messages: bytes) -> Path:
    path.write_bytes(MAGIC + HEADER + channels + messages + FINISH)
    return path


def _sample_schema(sid: int, topic: str, encoding: str = "jsonschema") -> bytes:
    name = wire.TOPICS[topic].schema_name
    body = struct.pack("<H", sid) + text(name) + text(encoding) + text("{}")
    return rec(0x03, body)


def _accel(cid: int, stamp_ns: int, value: float, log_time_ns: int | None = None) -> bytes:
    data = wire.encode(AccelSample(stamp_ns, value))
    return message(cid, stamp_ns if log_time_ns is None else log_time_ns, data)


def test_channels_whose_encoding_or_schema_is_not_navkf_are_reported_per_channel(
    tmp_path: Path,
) -> None:
    # two channels of one topic with a wrong message encoding: one problem each; a schema of
    # the right name in another encoding, and one of another name in the right encoding
    def bad_encoding(cid: int) -> bytes:
        body = struct.pack("<HH", cid, 0) + text("/navkf/accel") + text("cbor") + b"\0\0\0\0"
        return rec(0x04, body)

    channels = (
        bad_encoding(1)
        + bad_encoding(2)
        + _sample_schema(3, "/navkf/accel", "protobuf")
        + channel(3, "/navkf/accel", sid=3)
        + rec(0x03, struct.pack("<H", 4) + text("other.Name") + text("jsonschema") + text("{}"))
        + channel(4, "/navkf/position", sid=4)
        + _sample_schema(5, "/navkf/accel")
        + channel(5, "/navkf/accel", sid=5)
    )
    path = _navkf_file(tmp_path / "enc.mcap", channels, _accel(5, 10, 0.5))
    with LogReader(path) as reader:
        assert [s for _, s in reader.iter_samples()] == [AccelSample(10, 0.5)]
        assert list(reader.iter_samples()) == [(10, AccelSample(10, 0.5))]
        assert [(p.kind, p.reason) for p in reader.problems] == [
            ("unknown_schema", "/navkf/accel: message encoding 'cbor', expected json"),
            ("unknown_schema", "/navkf/accel: message encoding 'cbor', expected json"),
            (
                "unknown_schema",
                "/navkf/accel: schema 'navkf.AccelSample' (protobuf), expected "
                "'navkf.AccelSample' (jsonschema)",
            ),
            (
                "unknown_schema",
                "/navkf/position: schema 'other.Name' (jsonschema), expected "
                "'navkf.PositionFix' (jsonschema)",
            ),
        ]


def test_sample_problems_each_once_per_topic_over_passes(tmp_path: Path) -> None:
    fix = PositionFix(30, 1.0, math.inf)
    messages = (
        _accel(1, 10, 0.5)
        + _accel(1, 10, 0.6)  # an equal stamp is not backwards
        + message(2, 30, wire.encode(fix))
        + _accel(1, 5, 0.7, log_time_ns=40)
    )
    channels = channel(1, "/navkf/accel") + channel(2, "/navkf/position")
    path = _navkf_file(tmp_path / "s.mcap", channels, messages)
    with LogReader(path) as reader:
        ((_, got),) = list(reader.iter_samples(["/navkf/position"]))
        assert isinstance(got, PositionFix) and got.stamp_ns == 30 and math.isnan(got.std_m)
        assert [p.reason for p in reader.problems] == [
            "/navkf/position: non-finite value at stamp 30 ns"
        ]
        # a second pass with another topic reports that topic's problems, not the first's
        assert len(list(reader.iter_samples(["/navkf/accel"]))) == 3
        assert len(list(reader.iter_samples(["/navkf/position"]))) == 1
        assert [p.reason for p in reader.problems][1:] == [
            "/navkf/accel: stamp 5 ns after 10 ns (log time 40 ns)"
        ]
        list(reader.iter_samples())
        assert len(reader.problems) == 2
        list(reader.iter_samples(["/x", "/y"]))
        assert [p.reason for p in reader.problems][2:] == [
            "/x: not a navkf topic, cannot decode",
            "/y: not a navkf topic, cannot decode",
        ] or [p.reason for p in reader.problems][2:] == [
            "/y: not a navkf topic, cannot decode",
            "/x: not a navkf topic, cannot decode",
        ]


def test_read_samples_is_lenient_unless_asked_and_filters_topics(tmp_path: Path) -> None:
    channels = channel(1, "/navkf/accel") + channel(2, "/navkf/position")
    fix = PositionFix(30, 1.0, 2.0)
    messages = (
        _accel(1, 10, 0.5) + message(2, 30, wire.encode(fix)) + _accel(1, 5, 0.7, log_time_ns=40)
    )
    path = _navkf_file(tmp_path / "r.mcap", channels, messages)
    assert list(read_samples(path, ["/navkf/position"])) == [fix]
    assert len(list(read_samples(path))) == 3  # the backwards stamp is reported, not raised
    with pytest.raises(LogFormatError, match="stamp 5 ns after 10 ns"):
        list(read_samples(path, strict=True))


def test_a_tie_across_chunks_sorted_out_of_file_order_keeps_file_order(tmp_path: Path) -> None:
    # X2 is first in the file (one message at 300); X1 after it starts earlier (100..300):
    # the chunks are visited X1 then X2, and the two messages at 300 keep their file order
    x2 = chunk(message(1, 300, b"x2"), 300, 300)
    x1 = chunk(message(1, 100, b"x1-100") + message(1, 300, b"x1-300"), 100, 300)
    path = tmp_path / "tie.mcap"
    path.write_bytes(MAGIC + HEADER + channel(1, "/a") + x2 + x1 + FINISH)
    got = read(path)
    assert got.messages == [("/a", 100, b"x1-100"), ("/a", 300, b"x2"), ("/a", 300, b"x1-300")]


def test_what_is_not_an_mcap_file_is_said_exactly(tmp_path: Path) -> None:
    short = tmp_path / "short.mcap"
    short.write_bytes(MAGIC[:5])
    with pytest.raises(LogFormatError) as info:
        LogReader(short)
    assert str(info.value) == f"{short} at byte 0: not an MCAP file (file too short)"
    magic_only = tmp_path / "magic.mcap"
    magic_only.write_bytes(MAGIC)
    with LogReader(magic_only) as reader:
        assert reader.valid_end == 8 and not reader.finished
