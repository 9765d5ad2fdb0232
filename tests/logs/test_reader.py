"""LogReader: log-time order, unfinished files, and every kind of damaged file."""

from __future__ import annotations

import io
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from navkf.core import wire
from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.errors import LogError, LogFormatError
from navkf.logs import LogReader, LogWriter, read_samples
from tests.logs._util import expected_raw, mcap_messages, sim_samples


def _write(path: Path, samples: list, **options: object) -> LogWriter:  # type: ignore[type-arg]
    with LogWriter(path, **options) as writer:  # type: ignore[arg-type]
        for sample in samples:
            writer.write(sample)
    return writer


@pytest.fixture
def log(tmp_path: Path) -> tuple[Path, list[tuple[str, int, bytes]]]:
    """A finished 6 s sim log of ~8 small chunks and what it holds."""
    samples = sim_samples(6.0)
    path = tmp_path / "log.mcap"
    writer = _write(path, samples, chunk_size=12 * 1024)
    assert writer.counters["chunks"] >= 6
    return path, expected_raw(samples)


def test_reads_samples_in_order_with_topic_filter(
    log: tuple[Path, list[tuple[str, int, bytes]]],
) -> None:
    path, expected = log
    with LogReader(path) as reader:
        assert reader.finished and reader.statistics is not None
        assert list(reader.iter_raw()) == expected
        assert reader.counters["messages"] == len(expected) and not reader.problems
        accel = list(reader.iter_raw(["/navkf/accel"]))
        samples = list(reader.iter_samples(["/navkf/position", "/navkf/truth"]))
        messages = list(reader.iter_messages())
    assert accel == [e for e in expected if e[0] == "/navkf/accel"]
    assert [wire.encode(s) for _, s in samples] == [
        d for t, _, d in expected if t in ("/navkf/position", "/navkf/truth")
    ]
    assert [m.sequence for m in messages if m.topic == "/navkf/truth"] == list(range(601))
    assert all(m.publish_time_ns == m.log_time_ns for m in messages)
    assert list(read_samples(path)) == [wire.decode(t, d) for t, _, d in expected]


def test_same_log_time_keeps_write_order_across_chunk_boundaries(tmp_path: Path) -> None:
    # three messages per stamp and tiny chunks: ties straddle chunk boundaries
    samples = [s for k in range(300) for s in (AccelSample(k, 1.0), PositionFix(k, 2.0, 1.0))]
    path = tmp_path / "ties.mcap"
    _write(path, samples, chunk_size=300)
    with LogReader(path) as reader:
        assert [s for _, s in reader.iter_samples()] == samples
        assert len(reader.chunks) > 50


def test_out_of_order_writes_come_back_sorted_and_stable(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    log_times = (100 + np.arange(2000) + rng.integers(-40, 40, 2000)).tolist()
    path = tmp_path / "ooo.mcap"
    with LogWriter(path, chunk_size=2000) as writer:
        for i, t in enumerate(log_times):
            writer.write(AccelSample(i, float(i)), log_time_ns=t)
    with LogReader(path) as reader:
        got = [(lt, s.stamp_ns) for lt, s in reader.iter_samples()]
        assert reader.counters["log_time_backwards"] >= 1  # reported, not fatal
    oracle = sorted(((t, i) for i, t in enumerate(log_times)), key=lambda x: x[0])  # stable
    assert got == oracle
    # the mcap package's reader agrees on the order of log times
    assert [lt for _, lt, _, _ in mcap_messages(path)] == [t for t, _ in oracle]


def _cut(src: Path, dst: Path, size: int) -> Path:
    dst.write_bytes(src.read_bytes()[:size])
    return dst


def test_unfinished_file_is_read_without_a_summary(
    tmp_path: Path, log: tuple[Path, list[tuple[str, int, bytes]]]
) -> None:
    path, expected = log
    with LogReader(path) as reader:
        last_chunk = reader.chunks[-1]
    data_end = path.read_bytes().rfind(b"\x0f\x04\x00\x00\x00\x00\x00\x00\x00")  # DataEnd record
    unfinished = _cut(path, tmp_path / "u.mcap", data_end)
    with LogReader(unfinished) as reader:
        assert not reader.finished and reader.statistics is None
        assert list(reader.iter_raw()) == expected
        assert reader.counters["unfinished"] == 1
        assert "never finished" in str(reader.problems[0])
    with pytest.raises(Exception), open(unfinished, "rb") as stream:  # noqa: B017
        # the indexed reader of the mcap package cannot (why recover exists)
        list(make_reader(stream).iter_messages())
    assert last_chunk.offset < data_end


def test_truncated_at_many_offsets_yields_a_prefix_and_says_where(
    tmp_path: Path, log: tuple[Path, list[tuple[str, int, bytes]]]
) -> None:
    path, expected = log
    size = path.stat().st_size
    rng = np.random.default_rng(20261214)
    offsets = sorted({0, 5, 8, 9, 20, size - 1, *rng.integers(0, size, 60).tolist()})
    copy = tmp_path / "cut.mcap"
    for offset in offsets:
        _cut(path, copy, offset)
        if offset < 8:
            with pytest.raises(LogFormatError, match="not an MCAP file") as info:
                LogReader(copy)
            assert info.value.offset == 0 and str(copy) in str(info.value)
            continue
        with LogReader(copy) as reader:
            got = list(reader.iter_raw())
            assert got == expected[: len(got)], f"cut at {offset}: not a prefix"
            assert not reader.finished
            kinds = set(reader.counters) - {"messages", "chunks"}
            assert kinds & {"truncated", "unfinished"}, f"cut at {offset}: {kinds}"
            for problem in reader.problems:
                assert problem.offset is None or 0 <= problem.offset <= offset
                assert str(copy) in str(problem)
        # strict mode raises the first problem instead
        with pytest.raises(LogFormatError), LogReader(copy, strict=True) as reader:
            list(reader.iter_raw())


def test_flipped_bytes_never_crash_and_never_invent_messages(
    tmp_path: Path, log: tuple[Path, list[tuple[str, int, bytes]]]
) -> None:
    path, expected = log
    original = path.read_bytes()
    valid = {(lt, d) for _, lt, d in expected}
    rng = np.random.default_rng(7)
    copy = tmp_path / "flip.mcap"
    damaged_runs = 0
    for trial in range(120):
        data = bytearray(original)
        where = int(rng.integers(0, len(data)))
        data[where] ^= int(rng.integers(1, 256))
        copy.write_bytes(bytes(data))
        try:
            reader = LogReader(copy)
        except LogFormatError as exc:
            assert where < 8 and exc.offset == 0
            continue
        with reader:
            got = list(reader.iter_raw())
            problems = sum(v for k, v in reader.counters.items() if k not in ("messages", "chunks"))
        assert all((lt, d) in valid for _, lt, d in got), f"trial {trial}: invented a message"
        assert len(got) <= len(expected)
        if [(lt, d) for _, lt, d in got] != [(lt, d) for _, lt, d in expected]:
            assert problems > 0, f"trial {trial}: byte {where} lost data silently"
            damaged_runs += 1
    assert damaged_runs > 10  # the loop really damaged data, and each time it was reported


def test_corrupt_chunk_is_skipped_and_the_rest_is_read(
    tmp_path: Path, log: tuple[Path, list[tuple[str, int, bytes]]]
) -> None:
    path, expected = log
    with LogReader(path) as reader:
        target = reader.chunks[2]
        counts = []
        for chunk in reader.chunks:
            counts.append(chunk)
        list(reader.iter_raw())
        per_chunk = [c.messages for c in reader.chunks]
    data = bytearray(path.read_bytes())
    middle = target.data_offset + target.data_length // 2
    data[middle : middle + 16] = bytes(16)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with LogReader(bad) as reader:
        got = list(reader.iter_raw())
        lost = per_chunk[2]
        assert got == expected[: sum(per_chunk[:2])] + expected[sum(per_chunk[:3]) :]
        assert len(got) == len(expected) - lost
        (problem,) = [p for p in reader.problems if p.kind in ("corrupt_chunk", "crc_mismatch")]
        assert problem.offset == target.offset
        assert reader.lost_spans == [(target.message_start_ns, target.message_end_ns)]
        assert reader.counters["summary_mismatch"] == 1  # the summary still counts them
    with pytest.raises(LogFormatError, match=f"at byte {target.offset}"):
        list(LogReader(bad, strict=True).iter_raw())


def test_chunks_after_ones_that_do_not_decompress_are_read_exactly(
    tmp_path: Path, log: tuple[Path, list[tuple[str, int, bytes]]]
) -> None:
    # one decompression context serves every chunk: a failed frame must not poison the next
    path, expected = log
    with LogReader(path) as reader:
        list(reader.iter_raw())
        chunks = list(reader.chunks)
        per_chunk = [c.messages for c in chunks]
    assert all(c.compression == "zstd" for c in chunks)
    damaged = {1, 3, 5}
    data = bytearray(path.read_bytes())
    for k in damaged:  # the zstd frame's magic number: no decompressor accepts it
        data[chunks[k].data_offset : chunks[k].data_offset + 4] = b"\x00\x00\x00\x00"
    bad = tmp_path / "bad_frames.mcap"
    bad.write_bytes(bytes(data))
    starts = [sum(per_chunk[:k]) for k in range(len(chunks) + 1)]
    kept = [
        m
        for k in range(len(chunks))
        if k not in damaged
        for m in expected[starts[k] : starts[k + 1]]
    ]
    with LogReader(bad) as reader:
        assert list(reader.iter_raw()) == kept
        assert reader.counters["corrupt_chunk"] == len(damaged)
        assert reader.lost_spans == [
            (chunks[k].message_start_ns, chunks[k].message_end_ns) for k in sorted(damaged)
        ]


def test_shared_chunk_not_closed_is_rejected_cleanly(shared_data: Path) -> None:
    path = shared_data / "mcap-bad" / "chunk_not_closed.mcap"
    with LogReader(path) as reader:
        assert list(reader.iter_raw()) == []
        (problem,) = reader.problems
        assert problem.kind == "truncated" and problem.offset == 39
        assert "CHUNK record" in problem.reason and str(path) in str(problem)
        assert reader.header is not None and reader.header.library == "mcap-rs-0.23.3"
    with pytest.raises(LogFormatError, match="at byte 39: truncated CHUNK"):
        LogReader(path, strict=True)


def test_shared_zstd_chunk_without_channels_is_reported(shared_data: Path) -> None:
    path = shared_data / "mcap-bad" / "zstd_chunk_with_padding.mcap"
    with LogReader(path) as reader:
        assert list(reader.iter_raw()) == []
        assert list(reader.iter_samples()) == []
        assert reader.counters["missing_channel"] == 12  # every message, none invented
        assert reader.counters["chunks"] == 1  # the chunk itself decompressed and passed its CRC
        problem = reader.problems[0]
        assert problem.kind == "missing_channel" and problem.offset == 25
        assert "channel id 0" in problem.reason
    with (
        pytest.raises(LogFormatError, match="no channel record"),
        LogReader(path, strict=True) as reader,
    ):
        list(reader.iter_raw())


def _foreign(path: Path, build: object) -> Path:
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start()
        build(writer)  # type: ignore[operator]
        writer.finish()
    return path


def test_unknown_schema_and_missing_channel_are_reported(tmp_path: Path) -> None:
    def build(writer: Writer) -> None:
        channel = writer.register_channel("/navkf/accel", "json", 9)  # no schema 9
        writer.add_message(channel, 1, wire.encode(AccelSample(1, 0.5)), 1)
        writer.add_message(7, 2, b"{}", 2)  # no channel 7

    path = _foreign(tmp_path / "f.mcap", build)
    with LogReader(path) as reader:
        samples = list(reader.iter_samples())
        assert samples == [(1, AccelSample(1, 0.5))]  # what is valid is still read
        assert reader.counters["unknown_schema"] == 1
        assert reader.counters["missing_channel"] == 1
        assert any("schema id 9" in p.reason for p in reader.problems)


def test_wrong_schema_name_or_encoding_is_reported_once(tmp_path: Path) -> None:
    def build(writer: Writer) -> None:
        schema = writer.register_schema("other.Accel", "protobuf", b"")
        channel = writer.register_channel("/navkf/accel", "json", schema)
        for k in range(3):
            writer.add_message(channel, k, wire.encode(AccelSample(k, 0.5)), k)

    path = _foreign(tmp_path / "s.mcap", build)
    with LogReader(path) as reader:
        assert len(list(reader.iter_samples())) == 3
        assert reader.counters["unknown_schema"] == 1


def test_nan_fields_bad_json_and_backwards_stamps(tmp_path: Path) -> None:
    path = tmp_path / "n.mcap"
    with LogWriter(path) as writer:
        writer.write(AccelSample(10, 1.0))
        writer.write(AccelSample(20, math.nan))  # null on the wire
        writer.write_raw("/navkf/accel", b'{"schema_version":1,"accel_mps2":NaN}', 30)
        writer.write(AccelSample(15, 2.0), log_time_ns=40)  # stamp goes backwards
        writer.write(Truth(50, 1.0, 2.0, 3.0, 4.0))
    with LogReader(path) as reader:
        got = list(reader.iter_samples())
        assert [lt for lt, _ in got] == [10, 20, 40, 50]
        assert math.isnan(got[1][1].accel_mps2)  # type: ignore[union-attr]
        assert reader.counters["nonfinite"] == 1
        assert reader.counters["decode_error"] == 1
        assert reader.counters["stamp_backwards"] == 1
        reasons = " | ".join(p.reason for p in reader.problems)
    assert "not valid JSON" in reasons and "log time 30 ns" in reasons
    assert "stamp 15 ns after 20 ns" in reasons
    with pytest.raises(LogFormatError, match="non-finite"):
        list(read_samples(path, strict=True))


def test_foreign_chunked_and_unchunked_files_read_like_the_mcap_package(tmp_path: Path) -> None:
    samples = sim_samples(1.0)
    for chunked in (True, False):
        path = tmp_path / f"foreign_{chunked}.mcap"
        with open(path, "wb") as stream:
            writer = Writer(stream, chunk_size=4096, use_chunking=chunked)
            writer.start()
            ids = {}
            for topic, spec in wire.TOPICS.items():
                sid = writer.register_schema(
                    spec.schema_name, "jsonschema", wire.schema_bytes(topic)
                )
                ids[topic] = writer.register_channel(topic, "json", sid)
            for sample in samples:
                topic = wire.topic_of(sample)
                writer.add_message(ids[topic], sample.stamp_ns, wire.encode(sample), 0)
            writer.finish()
        with LogReader(path) as reader:
            assert [(t, lt, d) for t, lt, d in reader.iter_raw()] == [
                (t, lt, d) for t, lt, _, d in mcap_messages(path)
            ]
            assert reader.finished and not reader.problems, reader.problems


def test_non_navkf_topics_are_raw_only(tmp_path: Path) -> None:
    def build(writer: Writer) -> None:
        channel = writer.register_channel("/foo", "json", 0)
        writer.add_message(channel, 1, b'{"x": 1}', 1)

    path = _foreign(tmp_path / "foo.mcap", build)
    with LogReader(path) as reader:
        assert list(reader.iter_raw()) == [("/foo", 1, b'{"x": 1}')]
    with LogReader(path) as reader:
        assert list(reader.iter_samples()) == []
        assert not reader.problems  # not asked for: nothing wrong
        assert list(reader.iter_samples(["/foo"])) == []
        assert reader.counters["unknown_topic"] == 1


def test_not_mcap_empty_missing_and_closed(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="file too short"):
        LogReader(empty)
    text = tmp_path / "text.mcap"
    text.write_text("hello, this is not a log\n")
    with pytest.raises(LogFormatError, match="bad magic"):
        LogReader(text)
    with pytest.raises(LogError, match="cannot open log"):
        LogReader(tmp_path / "missing.mcap")
    magic_only = tmp_path / "magic.mcap"
    magic_only.write_bytes(b"\x89MCAP0\r\n")
    with LogReader(magic_only) as reader:
        assert list(reader.iter_raw()) == []
        assert {"unfinished", "bad_record"} <= set(reader.counters)
    with pytest.raises(LogError, match="closed"):
        list(reader.iter_raw())


def test_problem_list_is_bounded_but_counters_are_complete(tmp_path: Path) -> None:
    def build(writer: Writer) -> None:
        for k in range(500):
            writer.add_message(3, k, b"{}", k)

    path = _foreign(tmp_path / "many.mcap", build)
    with LogReader(path) as reader:
        list(reader.iter_raw())
        assert reader.counters["missing_channel"] == 500
        assert 0 < len(reader.problems) <= 50


def test_chunk_record_with_inconsistent_lengths(tmp_path: Path) -> None:
    # a chunk whose inner data length exceeds its record: reported at its offset, scan goes on
    buf = io.BytesIO()
    writer = Writer(buf, compression=CompressionType.NONE)
    writer.start()
    writer.finish()
    data = bytearray(buf.getvalue())
    header_end = 8 + 9 + struct.unpack_from("<Q", data, 9)[0]
    body = struct.pack("<QQQI", 0, 0, 0, 0) + struct.pack("<I", 0) + struct.pack("<Q", 999)
    chunk = struct.pack("<BQ", 0x06, len(body)) + body
    data[header_end:header_end] = chunk
    path = tmp_path / "inconsistent.mcap"
    path.write_bytes(bytes(data))
    with LogReader(path) as reader:
        assert list(reader.iter_raw()) == []
        (problem,) = [p for p in reader.problems if p.kind == "corrupt_chunk"]
        assert problem.offset == header_end and "999 data bytes" in problem.reason


def test_stamps_out_of_range_are_decode_errors_and_the_rest_is_read(tmp_path: Path) -> None:
    path = tmp_path / "stamps.mcap"
    good = [AccelSample(k * 10_000_000, 0.1 * k, "imu") for k in range(1, 6)]
    with LogWriter(path) as writer:
        for k, sample in enumerate(good):
            writer.write(sample)
            if k == 2:  # a log time in range, a stamp that is not
                bad = b'{"schema_version":1,"stamp":{"sec":1000000000000,"nsec":0},'
                writer.write_raw("/navkf/accel", bad + b'"accel_mps2":0.5,"source":"x"}', 35)
                bad = b'{"schema_version":1,"stamp":{"sec":-5,"nsec":0},'
                writer.write_raw(
                    "/navkf/position", bad + b'"position_m":1.0,"std_m":2.5,"source":"x"}', 36
                )
    with LogReader(path) as reader:
        got = [sample for _, sample in reader.iter_samples()]
        assert got == good
        assert reader.counters["decode_error"] == 2
        reasons = [p.reason for p in reader.problems if p.kind == "decode_error"]
        assert len(reasons) == 2 and all("out of range" in r for r in reasons), reasons


def test_every_record_size_channels_inside_chunks_and_a_topic_filter(tmp_path: Path) -> None:
    """The chunk walker's fast path on a foreign file.

    Data of 0..40 bytes (31-byte records, the smallest message, end some chunks),
    small chunks, and channels first registered mid-stream and not repeated in the
    summary: each is known only from its record inside a chunk, after messages of
    other channels.
    """
    rng = np.random.default_rng(7)
    path = tmp_path / "sizes.mcap"
    topics = ["/a", "/b", "/c"]
    written: list[tuple[str, int, bytes]] = []
    with open(path, "wb") as stream:
        writer = Writer(
            stream, chunk_size=700, compression=CompressionType.NONE, repeat_channels=False
        )
        writer.start()
        ids: dict[str, int] = {}
        for k in range(600):
            topic = topics[0] if k < 50 else topics[int(rng.integers(0, 2 if k < 300 else 3))]
            if topic not in ids:
                ids[topic] = writer.register_channel(topic, "json", 0)
            data = bytes(rng.integers(0, 256, int(rng.integers(0, 41)), dtype=np.uint8))
            writer.add_message(ids[topic], k * 1000, data, k)
            written.append((topic, k * 1000, data))
        writer.finish()
    assert {t for t, _, _ in written} == set(topics) and any(not d for _, _, d in written)
    with LogReader(path) as reader:
        assert reader.channels == {}  # nothing outside the chunks names a channel
        assert list(reader.iter_raw()) == written
        assert reader.counters["chunks"] > 20 and not reader.problems, reader.problems
    with LogReader(path) as reader:  # a filter from the first pass on
        assert list(reader.iter_raw(["/b", "/c"])) == [m for m in written if m[0] != "/a"]
        full = list(reader.iter_messages(["/c"]))
        assert [(m.topic, m.log_time_ns, m.data) for m in full] == [
            m for m in written if m[0] == "/c"
        ]
        assert [m.publish_time_ns for m in full] == [m.log_time_ns // 1000 for m in full]


def test_too_short_message_record_inside_a_chunk_is_skipped(tmp_path: Path) -> None:
    def message(log_time: int, data: bytes) -> bytes:
        return struct.pack("<BQHIQQ", 0x05, 22 + len(data), 1, 0, log_time, log_time) + data

    records = (
        message(1, b'{"k": 1}')
        + struct.pack("<BQ", 0x05, 5)
        + b"12345"  # a message record with 5 of 22 field bytes
        + message(2, b'{"k": 2}')
        + message(3, b"")  # the smallest message: 31 bytes, last in the chunk
    )
    body = (
        struct.pack("<QQQI", 1, 3, len(records), 0)  # start, end, size, crc 0 = not checked
        + struct.pack("<I", 0)  # compression "" (none)
        + struct.pack("<Q", len(records))
        + records
    )
    path = tmp_path / "short.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream, use_chunking=False)
        writer.start()
        writer.register_channel("/k", "json", 0)
        stream.write(struct.pack("<BQ", 0x06, len(body)) + body)
        writer.finish()
    with LogReader(path) as reader:
        assert list(reader.iter_raw()) == [
            ("/k", 1, b'{"k": 1}'),
            ("/k", 2, b'{"k": 2}'),
            ("/k", 3, b""),
        ]
        (problem,) = [p for p in reader.problems if p.kind == "bad_record"]
        assert "too short" in problem.reason and "uncompressed offset 39" in problem.reason
