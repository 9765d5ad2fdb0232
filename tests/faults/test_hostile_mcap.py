"""MCAP decompression bombs through the real CLI: refused in one line, the sane chunks kept.

Each bomb is one chunk record built by hand (zstd frames of RLE blocks, an LZ4
frame of one zero block repeated: no compressor runs over the gigabytes) and
spliced between the chunks of a 6 s simulator log (cut before its summary: an
unfinished file, as a crashed writer leaves it). ``log info``, ``replay``,
``log recover`` and ``report`` run as subprocesses under a 2 GiB RLIMIT_AS
(a bomb that slips through dies of MemoryError instead of taking the VM), with
a deadline, and their peak RSS (``os.wait4``) and wall time are printed
(``-s``) for docs/reliability.md; the test bounds them well above what the
fix needs and far below what the bomb costs without it.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import lz4.frame  # type: ignore[import-untyped]
import pytest
import zstandard

from navkf.core.samples import AccelSample, PositionFix
from navkf.logs import LogReader, LogWriter
from tests.faults._measure import Measured, run_measured
from tests.logs._util import sim_samples

MIB = 1024 * 1024
GIB = 1024 * MIB
CHUNK_BYTES = 24 * 1024
PEAK_MB = 600  # the interpreter, numpy, matplotlib (report) and one chunk; a bomb is GiBs


# -- bombs, by hand ------------------------------------------------------------------------------


def zstd_rle_frame(total: int, *, content_size: bool = True) -> bytes:
    """A zstd frame of ``total`` zeros: 128 KiB RLE blocks of 4 bytes each (RFC 8878)."""
    out = bytearray(struct.pack("<I", 0xFD2FB528))
    out.append(3 << 6 if content_size else 0)  # frame header descriptor: 8-byte content size
    out.append(7 << 3)  # window descriptor: 2**(10 + 7) bytes = 128 KiB
    if content_size:
        out += struct.pack("<Q", total)
    left = total
    while left > 0:
        n = min(128 * 1024, left)
        left -= n
        last = 1 if left == 0 else 0
        out += (last | 1 << 1 | n << 3).to_bytes(3, "little")  # block type 1: RLE
        out.append(0)
    return bytes(out)


def lz4_zero_frame(total: int) -> bytes:
    """An LZ4 frame of ``total`` zeros: one independent 4 MiB block (16 kB) repeated."""
    block = 4 * MIB
    one = lz4.frame.compress(
        bytes(block),
        block_size=lz4.frame.BLOCKSIZE_MAX4MB,
        block_linked=False,
        content_checksum=False,
        store_size=False,
    )
    head, body = one[:7], one[7:-4]  # frame header, one block; then the end mark
    return head + body * (total // block) + struct.pack("<I", 0)


def chunk_record(time_ns: int, declared: int, compression: str, payload: bytes) -> bytes:
    """An MCAP chunk record (opcode 0x06) declaring ``declared`` uncompressed bytes, no CRC."""
    name = compression.encode()
    body = (
        struct.pack("<QQQI", time_ns, time_ns, declared, 0)
        + struct.pack("<I", len(name))
        + name
        + struct.pack("<Q", len(payload))
        + payload
    )
    return struct.pack("<BQ", 0x06, len(body)) + body


def test_the_bombs_are_what_they_claim() -> None:
    """The hand-built frames decompress (scaled down) to exactly the zeros they stand for."""
    small = zstd_rle_frame(3 * MIB + 5)
    assert zstandard.ZstdDecompressor().decompress(small) == bytes(3 * MIB + 5)
    assert zstandard.frame_content_size(zstd_rle_frame(8 * GIB)) == 8 * GIB
    bare = zstd_rle_frame(3 * MIB + 5, content_size=False)
    assert zstandard.frame_content_size(bare) == -1
    assert zstandard.ZstdDecompressor().decompress(bare, max_output_size=4 * MIB) == bytes(
        3 * MIB + 5
    )
    assert lz4.frame.decompress(lz4_zero_frame(32 * MIB)) == bytes(32 * MIB)
    assert 250_000 < len(zstd_rle_frame(8 * GIB)) < 270_000  # the 265 KB
    assert 60_000 < len(zstd_rle_frame(2 * GIB, content_size=False)) < 70_000  # its 68 KB


# -- the log they are hidden in ------------------------------------------------------------------


@dataclass(frozen=True)
class Host:
    data: bytes
    """The log up to its DataEnd record (an unfinished file): header, channels, chunks."""
    splice_at: int
    """Offset of the 5th chunk: the bomb goes before it."""
    bomb_time_ns: int
    inputs: int
    messages: int


def _records(data: bytes) -> list[tuple[int, int]]:
    """(opcode, offset) of every top-level record: an independent walk of the file."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        out.append((opcode, pos))
        pos += 9 + length
    return out


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> Host:
    path = tmp_path_factory.mktemp("host") / "good.mcap"
    samples = sim_samples(6.0, seed=4)
    with LogWriter(path, chunk_size=CHUNK_BYTES, flush_interval_s=None) as writer:
        for sample in samples:
            writer.write(sample)
    with LogReader(path) as reader:
        chunks = reader.chunks
        messages = sum(1 for _ in reader.iter_raw())
    assert len(chunks) >= 8
    data = path.read_bytes()
    data_end = next(offset for opcode, offset in _records(data) if opcode == 0x0F)
    inputs = sum(isinstance(s, AccelSample | PositionFix) for s in samples)
    return Host(data[:data_end], chunks[4].offset, chunks[3].message_end_ns, inputs, messages)


def bombed(host: Host, tmp_path: Path, name: str, chunk: bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(host.data[: host.splice_at] + chunk + host.data[host.splice_at :])
    return path


def _inputs(path: Path) -> int:
    with LogReader(path) as reader:
        return sum(isinstance(s, AccelSample | PositionFix) for _, s in reader.iter_samples())


def clean(run: Measured, what: str) -> Measured:
    print(f"\n  {what}: {run.figures()}")
    assert not run.timed_out, (what, run.figures())
    assert "Traceback" not in run.stderr + run.stdout, run.stderr
    assert "MemoryError" not in run.stderr, run.stderr
    assert run.peak_rss_mb < PEAK_MB, (what, run.figures())
    return run


def through_every_command(
    path: Path, tmp_path: Path, host: Host, kind: str, reason: str
) -> dict[str, Measured]:
    """log info, replay, log recover, report of ``path``: the bomb refused, the rest kept."""
    runs: dict[str, Measured] = {}
    info = clean(run_measured("log", "info", "--json", path, timeout_s=60), f"{path.name} info")
    assert info.rc == 0, info.stderr
    doc = json.loads(info.stdout)
    assert doc["messages"] == host.messages  # every message of every sane chunk
    assert doc["problem_counts"][kind] == 1, doc["problem_counts"]
    assert any(reason in p for p in doc["problems"]), doc["problems"]
    runs["log info"] = info

    out = tmp_path / f"{path.stem}.replay.mcap"
    replay = clean(run_measured("replay", path, "-o", out, "--max", timeout_s=60), "replay")
    assert replay.rc == 0, replay.stderr
    (warning,) = replay.lines("navkf: warning:")  # one line for the bomb (and the cut)
    assert kind in warning or reason in warning, warning
    assert _inputs(out) == host.inputs
    runs["replay"] = replay

    fixed = tmp_path / f"{path.stem}.recovered.mcap"
    recover = clean(run_measured("log", "recover", path, "-o", fixed, timeout_s=60), "recover")
    assert recover.rc == 0, recover.stderr
    assert reason in recover.stdout, recover.stdout
    assert _inputs(fixed) == host.inputs
    runs["log recover"] = recover

    folder = tmp_path / f"{path.stem}.report"
    report = clean(run_measured("report", path, "-o", folder, timeout_s=120), "report")
    assert report.rc == 0, report.stderr
    assert len(report.lines("navkf: warning:")) == 1, report.stderr
    assert (folder / "rms.md").stat().st_size > 0
    runs["report"] = report
    return runs


# -- the three bombs ---------------------------------------------------------------------


def test_zstd_chunk_declaring_8_gib(host: Host, tmp_path: Path) -> None:
    """265 KB of zstd stating 8 GiB: before, a MemoryError (an 8 GiB buffer); now skipped."""
    frame = zstd_rle_frame(8 * GIB)
    path = bombed(
        host, tmp_path, "zstd8g.mcap", chunk_record(host.bomb_time_ns, 8 * GIB, "zstd", frame)
    )
    assert path.stat().st_size < len(host.data) + 300_000
    through_every_command(path, tmp_path, host, "oversized_chunk", "more than the 64 MiB")


def test_small_file_of_zeros_declared_2_gib(host: Host, tmp_path: Path) -> None:
    """65 kB of zstd, no content size, 2 GiB of zeros: before, 2 GiB parsed as records."""
    frame = zstd_rle_frame(2 * GIB, content_size=False)
    chunk = chunk_record(host.bomb_time_ns, 2 * GIB, "zstd", frame)
    path = bombed(host, tmp_path, "zeros2g.mcap", chunk)
    through_every_command(path, tmp_path, host, "oversized_chunk", "more than the 64 MiB")


def test_lz4_chunk_that_lies_about_its_size(host: Host, tmp_path: Path) -> None:
    """8.4 MB of LZ4 declaring 1 MiB and holding 2 GiB: streamed, stopped one byte past 1 MiB."""
    frame = lz4_zero_frame(2 * GIB)
    path = bombed(host, tmp_path, "lz4.mcap", chunk_record(host.bomb_time_ns, MIB, "lz4", frame))
    through_every_command(path, tmp_path, host, "corrupt_chunk", "more than the 1048576 bytes")


def test_lz4_chunk_declaring_2_gib(host: Host, tmp_path: Path) -> None:
    frame = lz4_zero_frame(2 * GIB)
    chunk = chunk_record(host.bomb_time_ns, 2 * GIB, "lz4", frame)
    path = bombed(host, tmp_path, "lz4big.mcap", chunk)
    info = clean(run_measured("log", "info", "--json", path, timeout_s=60), "lz4 2 GiB info")
    assert info.rc == 0 and json.loads(info.stdout)["problem_counts"]["oversized_chunk"] == 1


def test_a_ratio_no_real_log_has(host: Host, tmp_path: Path) -> None:
    """32 MiB of zeros in 1 kB of zstd (32326:1), under the ceiling: skipped unread, so a file
    of many such chunks cannot ask for 30000x its size of work (navkf's logs are 5-8:1)."""
    declared = 32 * MIB
    chunk = chunk_record(host.bomb_time_ns, declared, "zstd", zstd_rle_frame(declared))
    path = bombed(host, tmp_path, "ratio.mcap", chunk)
    info = clean(run_measured("log", "info", "--json", path, timeout_s=60), "32326:1 info")
    doc = json.loads(info.stdout)
    assert doc["problem_counts"]["oversized_chunk"] == 1, doc["problem_counts"]
    (why,) = [p for p in doc["problems"] if "more than the 100:1" in p]
    assert 32000 < int(why.split("(")[-1].split(":1")[0]) < 33000, why  # 32 MiB / 1038 B
    assert doc["messages"] == host.messages
    # raised by the environment: decompressed, then refused at its first record (zeros)
    env = {**os.environ, "NAVKF_MAX_CHUNK_RATIO": "40000"}
    info = clean(run_measured("log", "info", "--json", path, env=env), "ratio 40000 info")
    doc = json.loads(info.stdout)
    assert "oversized_chunk" not in doc["problem_counts"], doc["problem_counts"]
    assert doc["problem_counts"]["corrupt_chunk"] == 1


def _filler(record: bytes, size: int) -> bytes:
    return record * (size // len(record))


def _channel_record(channel_id: int) -> bytes:
    body = struct.pack("<HHI", channel_id, 0, 1) + b"x" + struct.pack("<I", 4) + b"json"
    body += struct.pack("<I", 0)
    return struct.pack("<BQ", 0x04, len(body)) + body


FILLERS = {
    # 9-byte records a chunk cannot hold: zeros (opcode 0x00) and a private opcode
    "zeros": (bytes(9), "unknown (opcode 0x00) record in a chunk"),
    "opcode 0x80": (struct.pack("<BQ", 0x80, 0), "unknown (opcode 0x80) record in a chunk"),
    # the same channel again and again: no writer repeats a channel 131072 times in a chunk
    "repeated channel": (_channel_record(1), "more than 131072 repeated schema/channel"),
    # messages on a channel the file does not define: reported once, counted, not 2 M times
    "unknown channel": (struct.pack("<BQHIQQ", 5, 22, 999, 0, 5, 5), None),
}


@pytest.mark.parametrize("name", sorted(FILLERS))
def test_fillers_under_the_ceiling_stop_or_stay_cheap(
    host: Host, tmp_path: Path, name: str
) -> None:
    """64 MiB (the ceiling) of the cheapest records, uncompressed (ratio 1): 7.5 million
    records walked one by one before; now stopped at the first, or counted in the fast loop."""
    record, reason = FILLERS[name]
    payload = _filler(record, 64 * MIB)
    path = bombed(
        host, tmp_path, "filler.mcap", chunk_record(host.bomb_time_ns, len(payload), "", payload)
    )
    info = clean(run_measured("log", "info", "--json", path, timeout_s=120), f"64 MiB {name}")
    assert info.rc == 0, info.stderr
    doc = json.loads(info.stdout)
    assert doc["messages"] == host.messages
    if reason is None:
        assert doc["problem_counts"]["missing_channel"] == len(payload) // len(record)
        assert len(doc["problems"]) <= 20
    else:
        assert doc["problem_counts"]["corrupt_chunk"] == 1, doc["problem_counts"]
        assert any(reason in p for p in doc["problems"]), doc["problems"]
    assert info.wall_s < 60  # a bound, not a benchmark: minutes before


def test_the_ceiling_is_configurable(host: Host, tmp_path: Path) -> None:
    """``NAVKF_MAX_CHUNK_MB``: 16 refuses a 32 MiB chunk unread; nonsense is a usage error."""
    payload = bytes(32 * MIB)
    chunk = chunk_record(host.bomb_time_ns, len(payload), "", payload)
    path = bombed(host, tmp_path, "zeros32m.mcap", chunk)
    env = {**os.environ, "NAVKF_MAX_CHUNK_MB": "16"}
    info = clean(run_measured("log", "info", "--json", path, env=env), "ceiling 16 MiB")
    doc = json.loads(info.stdout)
    assert doc["problem_counts"].get("oversized_chunk") == 1, doc["problem_counts"]
    assert "corrupt_chunk" not in doc["problem_counts"]  # never read
    assert any("more than the 16 MiB" in p for p in doc["problems"])
    assert doc["messages"] == host.messages
    default = clean(run_measured("log", "info", "--json", path), "ceiling 64 MiB")
    counts = json.loads(default.stdout)["problem_counts"]
    assert "oversized_chunk" not in counts and counts["corrupt_chunk"] == 1, counts
    bad = run_measured("log", "info", path, env={**os.environ, "NAVKF_MAX_CHUNK_MB": "lots"})
    assert bad.rc == 2 and bad.stderr.count("\n") == 1, bad.stderr
    assert "NAVKF_MAX_CHUNK_MB" in bad.stderr and "Traceback" not in bad.stderr
