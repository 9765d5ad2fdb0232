"""LogWriter: files any MCAP reader opens, per the contract; rotation; crash safety."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path
from typing import Any

import jsonschema
import orjson
import pytest
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk, Message, MessageIndex
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream

from navkf.core import wire
from navkf.core.samples import AccelSample, Estimate, PositionFix, Status, VelocityFix
from navkf.errors import ConfigError, LogError
from navkf.logs import LogReader, LogWriter, rotated_path
from navkf.logs.writer import MAGIC
from tests.logs._util import expected_raw, mcap_messages, sim_samples


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_written_file_reads_back_identically_with_the_mcap_package(
    tmp_path: Path, compression: str
) -> None:
    samples = sim_samples(3.0)
    path = tmp_path / "a.mcap"
    with LogWriter(path, compression=compression, chunk_size=8 * 1024) as writer:
        for sample in samples:
            writer.write(sample)
    assert writer.counters["chunks"] > 3  # several chunks, so indexes and ordering are exercised
    got = mcap_messages(path)
    assert [(t, lt, d) for t, lt, _, d in got] == expected_raw(samples)
    assert all(pt == lt for _, lt, pt, _ in got)  # publish time = stamp = log time here
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(samples)
        assert summary.statistics.chunk_count == writer.counters["chunks"]
        assert len(summary.chunk_indexes) == writer.counters["chunks"]
        assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
        assert reader.get_header().library.startswith("navkf")
    # CRCs (chunks and data section) as checked by the mcap package's streaming reader
    with open(path, "rb") as stream:
        count = sum(
            1
            for _ in NonSeekingReader(stream, validate_crcs=True).iter_messages(
                log_time_order=False
            )
        )
    assert count == len(samples)


def _record_at(data: bytes, offset: int) -> tuple[object, int]:
    """The record at ``offset`` as the mcap package parses it, and its length with opcode/prefix."""
    record = next(
        StreamReader(io.BytesIO(data[offset:]), skip_magic=True, emit_chunks=True).records
    )
    (length,) = struct.unpack_from("<Q", data, offset + 1)
    return record, 1 + 8 + length


def test_hand_built_indexes_and_footer_crc_are_what_the_spec_says(tmp_path: Path) -> None:
    """Message index records (built here, not by the mcap package) and the footer CRC.

    The mcap package's readers never look at message indexes nor check the
    footer CRC, so each entry is followed to its message and the CRC recomputed.
    """
    path = tmp_path / "i.mcap"
    samples = sim_samples(3.0)
    with LogWriter(path, chunk_size=8 * 1024) as writer:
        for sample in samples:
            writer.write(sample)
        writer.write(AccelSample(1, 0.0))  # out of order: index entries need not be sorted
    data = path.read_bytes()
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 3
    indexed = 0
    for ci in summary.chunk_indexes:
        chunk, chunk_length = _record_at(data, ci.chunk_start_offset)
        assert isinstance(chunk, Chunk) and chunk_length == ci.chunk_length
        messages = [r for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
        assert (chunk.message_start_time, chunk.message_end_time) == (
            min(m.log_time for m in messages),
            max(m.log_time for m in messages),
        )
        chunk_data, _ = get_chunk_data_stream(chunk)
        uncompressed = chunk_data.read(chunk.uncompressed_size)
        # the indexes follow the chunk back to back, one per channel that has messages in it
        at = ci.chunk_start_offset + ci.chunk_length
        entries = []
        for channel_id, offset in sorted(ci.message_index_offsets.items(), key=lambda kv: kv[1]):
            assert offset == at
            index, length = _record_at(data, offset)
            assert isinstance(index, MessageIndex) and index.channel_id == channel_id
            at += length
            for log_time, inner in index.records:
                stream = ReadDataStream(io.BytesIO(uncompressed[inner:]))
                assert stream.read1() == Opcode.MESSAGE
                message = Message.read(stream, stream.read8())
                assert (message.channel_id, message.log_time) == (channel_id, log_time)
                entries.append((inner, channel_id))
        assert at - ci.chunk_start_offset - ci.chunk_length == ci.message_index_length
        assert len(entries) == len(set(entries)) == len(messages)  # each message exactly once
        indexed += len(entries)
    assert indexed == len(samples) + 1
    # footer: summary_crc covers the summary and the footer up to the CRC field
    footer_at = len(data) - len(MAGIC) - (1 + 8 + 8 + 8 + 4)
    opcode, _, summary_start, _, crc = struct.unpack_from("<BQQQI", data, footer_at)
    assert opcode == Opcode.FOOTER and data[-len(MAGIC) :] == MAGIC
    assert crc == zlib.crc32(data[summary_start : len(data) - len(MAGIC) - 4])


def test_sim_log_opens_and_plots_per_the_contract(tmp_path: Path) -> None:
    """What a foreign MCAP viewer needs: jsonschema schemas, json channels, valid messages."""
    path = tmp_path / "sim.mcap"
    with LogWriter(path) as writer:
        for sample in sim_samples(2.0):
            writer.write(sample)
        writer.write(VelocityFix(9, -0.4, 0.1, "gnss"))  # the simulator has no velocity aid
        writer.write(Estimate(10, 1, 0.1, 0.2, 0.3, 1.0, 0.5, 0.01, "ok"), 11)
        writer.write(Status(12, "degraded", {"accel_accepted": 5}, aid_age_s=0.5))
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        validators = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json"
            assert schema.encoding == "jsonschema"
            assert schema.name == wire.TOPICS[channel.topic].schema_name
            document = json.loads(schema.data)  # from the file, not from the package
            jsonschema.Draft202012Validator.check_schema(document)
            validators[channel.id] = jsonschema.Draft202012Validator(document)
        smoothed = {"/navkf/smoothed"}  # replay --smooth output only
        assert {c.topic for c in summary.channels.values()} == set(wire.TOPICS) - smoothed
        n = 0
        for _, channel, message in reader.iter_messages():
            validators[channel.id].validate(orjson.loads(message.data))
            n += 1
        assert n == summary.statistics.message_count  # type: ignore[union-attr]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metadata["navkf"]["wire_schema_version"] == "1"


def test_log_time_defaults_to_the_stamp_and_publish_time_is_the_stamp(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    with LogWriter(path) as writer:
        writer.write(AccelSample(1_000, 0.5, "a"))
        writer.write(PositionFix(2_000, 1.0, 2.0, "g"), log_time_ns=5_000)
        writer.write_raw("/navkf/accel", wire.encode(AccelSample(6_000, 1.0)), 7_000)
        writer.write_raw("/navkf/accel", wire.encode(AccelSample(8_000, 1.0)), 9_000, 8_000)
    got = [(t, lt, pt) for t, lt, pt, _ in mcap_messages(path)]
    assert got == [
        ("/navkf/accel", 1_000, 1_000),
        ("/navkf/position", 5_000, 2_000),
        ("/navkf/accel", 7_000, 7_000),
        ("/navkf/accel", 9_000, 8_000),
    ]


def test_metadata_and_profile_are_written(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    with LogWriter(path, metadata={"run": {"vehicle": "v1"}}, profile="navkf") as writer:
        writer.write(AccelSample(1, 0.0))
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "navkf"
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metadata["run"] == {"vehicle": "v1"}


def test_rotation_by_size_gives_complete_numbered_files(tmp_path: Path) -> None:
    samples = sim_samples(20.0)
    base = tmp_path / "run.mcap"
    with LogWriter(base, chunk_size=16 * 1024, rotate_bytes=40_000, flush_interval_s=None) as w:
        for sample in samples:
            w.write(sample)
    assert len(w.paths) >= 3
    assert w.paths == [tmp_path / f"run_{i:04d}.mcap" for i in range(1, len(w.paths) + 1)]
    assert sorted(tmp_path.iterdir()) == w.paths  # nothing else, no empty trailing file
    joined = []
    for path in w.paths:
        with LogReader(path) as reader:
            assert reader.finished and not reader.problems
        joined += [(t, lt, d) for t, lt, _, d in mcap_messages(path)]
        # overshoot is bounded by one chunk plus the summary
        assert path.stat().st_size < 40_000 + 16 * 1024 + 4096
    assert joined == expected_raw(samples)
    assert w.counters["files"] == len(w.paths)
    assert w.counters["bytes"] == sum(p.stat().st_size for p in w.paths)


def test_rotation_by_duration_splits_on_log_time(tmp_path: Path) -> None:
    samples = sim_samples(35.0)
    with LogWriter(tmp_path / "d.mcap", rotate_s=10.0) as writer:
        for sample in samples:
            writer.write(sample)
    assert [p.name for p in writer.paths] == [f"d_{i:04d}.mcap" for i in (1, 2, 3, 4)]
    spans = []
    for path in writer.paths:
        times = [lt for _, lt, _, _ in mcap_messages(path)]
        spans.append((times[0], times[-1]))
    assert spans[0][0] == 0
    for k, (first, last) in enumerate(spans):
        assert first == k * 10_000_000_000  # the first message at or past the deadline
        assert last - first < 10_000_000_000
    assert rotated_path(tmp_path / "d.mcap", 12) == tmp_path / "d_0012.mcap"


def test_time_based_flush_puts_old_messages_on_disk_before_close(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    writer = LogWriter(path, flush_interval_s=0.05)
    first = sim_samples(0.5)
    for sample in first:
        writer.write(sample)
    time.sleep(0.08)
    assert writer.maybe_flush()  # nothing arrives: the periodic call writes the chunk
    assert not writer.maybe_flush()  # and only once
    snapshot = tmp_path / "snapshot.mcap"
    shutil.copyfile(path, snapshot)  # what a SIGKILL now would leave on disk
    with LogReader(snapshot) as reader:
        assert not reader.finished
        assert list(reader.iter_raw()) == expected_raw(list(first))
        assert reader.counters["unfinished"] == 1
    writer.write(AccelSample(10**9, 0.25))
    time.sleep(0.08)
    # a write once the oldest buffered message is older than the interval closes the chunk
    writer.write(AccelSample(2 * 10**9, 0.5))
    shutil.copyfile(path, snapshot)
    with LogReader(snapshot) as reader:
        assert sum(1 for _ in reader.iter_raw()) == len(first) + 2
    writer.close()


def test_a_file_holds_its_channels_before_any_chunk_is_closed(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    writer = LogWriter(path, flush_interval_s=None)
    writer.write(AccelSample(1, 0.0))
    with LogReader(path) as reader:
        assert [c.topic for c in reader.channels.values()] == ["/navkf/accel"]
        assert reader.header is not None and reader.metadata["navkf"]["file_index"] == "1"
    writer.close()


def test_out_of_order_log_times_are_counted_and_read_back_in_order(tmp_path: Path) -> None:
    path = tmp_path / "o.mcap"
    times = [5, 3, 9, 1, 7]
    with LogWriter(path) as writer:
        for t in times:
            writer.write(AccelSample(t, float(t)))
    assert writer.counters["out_of_order"] == 3  # 3, 1 and 7 come after a later log time
    assert [lt for _, lt, _, _ in mcap_messages(path)] == sorted(times)


def test_misuse_and_bad_config_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        LogWriter(tmp_path / "x.mcap", compression="gzip", chunk_size=0, rotate_s=-1)
    assert len(info.value.problems) == 3 and "gzip" in str(info.value)
    with pytest.raises(ConfigError, match="metadata 'm'"):
        LogWriter(tmp_path / "x.mcap", metadata={"m": {"k": 1}})  # type: ignore[dict-item]
    with pytest.raises(LogError, match="cannot create log"):
        LogWriter(tmp_path / "missing" / "x.mcap")
    writer = LogWriter(tmp_path / "x.mcap")
    with pytest.raises(LogError, match="unknown topic '/other'"):
        writer.write_raw("/other", b"{}", 1)
    writer.write(AccelSample(1, 0.0))
    writer.close()
    writer.close()  # idempotent
    with pytest.raises(LogError, match="closed"):
        writer.write(AccelSample(2, 0.0))
    with pytest.raises(LogError, match="closed"):
        writer.flush()
    assert len(mcap_messages(tmp_path / "x.mcap")) == 1


def test_context_manager_finishes_the_file_on_error(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    with pytest.raises(RuntimeError), LogWriter(path) as writer:
        writer.write(AccelSample(1, 0.0))
        raise RuntimeError("boom")
    with LogReader(path) as reader:
        assert reader.finished and sum(1 for _ in reader.iter_raw()) == 1


def test_extra_topics_can_be_declared(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with LogWriter(path) as writer:
        writer.add_topic("/debug/text", "debug.Text", b'{"type": "object"}')
        writer.write_raw("/debug/text", b'{"text": "hi"}', 3)
    assert mcap_messages(path) == [("/debug/text", 3, 3, b'{"text": "hi"}')]


def test_disk_full_is_a_log_error(tmp_path: Path) -> None:
    if not Path("/dev/full").exists():
        pytest.skip("/dev/full not available on this system")
    with pytest.raises(LogError, match="No space left on device"):
        LogWriter("/dev/full")


class _FillingFile:
    """Fault injection: the writer's real file, failing like a full disk after ``limit`` bytes."""

    def __init__(self, file: Any, limit: int) -> None:
        self._file = file
        self.limit = limit

    def write(self, data: bytes) -> int:
        if self._file.tell() + len(data) > self.limit:
            raise OSError(28, "No space left on device")
        return self._file.write(data)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    @property
    def closed(self) -> bool:
        return bool(self._file.closed)


def test_a_failed_chunk_write_is_counted_and_does_not_accumulate(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    writer = LogWriter(path, chunk_size=4096, flush_interval_s=None)
    writer._file = _FillingFile(writer._file, limit=20_000)  # type: ignore[assignment]
    errors = 0
    for sample in sim_samples(3.0):
        try:
            writer.write(sample)
        except LogError as exc:
            assert "No space left on device" in str(exc)
            errors += 1
    counters = writer.counters
    assert errors > 0 and counters["lost"] > 0
    assert len(writer._buf) < 4096 + 200  # the buffer never grows past one chunk
    # what reached the file before the disk filled up is readable
    with LogReader(path) as reader:
        assert sum(1 for _ in reader.iter_raw()) == counters["messages"]


def test_bad_times_and_non_samples_are_refused_without_damage(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    with LogWriter(path) as writer:
        writer.write(AccelSample(5, 1.0))
        with pytest.raises(LogError, match=r"integers in 0\.\.2"):
            writer.write(AccelSample(6, 1.0), log_time_ns=-1)
        with pytest.raises(LogError, match=r"integers in 0\.\.2"):
            writer.write_raw("/navkf/accel", b"{}", 2**64)
        with pytest.raises(TypeError, match="not a sample"):
            writer.write("hello")  # type: ignore[arg-type]
        writer.write(AccelSample(7, 1.0))
        assert writer.counters["out_of_order"] == 0
    assert [lt for _, lt, _, _ in mcap_messages(path)] == [5, 7]


class _PartialFile:
    """Fault injection: the ``fail_at``-th chunk write stores only half its bytes, then fails."""

    def __init__(self, file: Any, fail_at: int) -> None:
        self._file = file
        self.fail_at = fail_at
        self.large_writes = 0
        self.failed = False
        self._pending_failure = False

    def write(self, data: Any) -> int:
        if self._pending_failure:
            self._pending_failure = False
            self.failed = True
            raise OSError(28, "No space left on device")
        if len(data) >= 4096:  # a chunk (compression "none", 4 KiB chunks), not a schema
            self.large_writes += 1
            if self.large_writes == self.fail_at:
                self._pending_failure = True  # a short write; the retry of the rest fails
                return int(self._file.write(bytes(data[: len(data) // 2])))
        return int(self._file.write(data))

    def __getattr__(self, name: str) -> Any:  # fileno, seek, tell, flush, close, closed
        return getattr(self._file, name)


def test_a_partial_write_is_cut_off_so_offsets_and_crc_match_the_file(tmp_path: Path) -> None:
    """A chunk half-written before the disk filled: the writer must not keep those bytes
    (offsets, indexes and the data CRC would be off by them); the chunk is counted lost,
    later chunks are written and the finished file is valid and CRC-clean."""
    samples = sim_samples(3.0)
    path = tmp_path / "partial.mcap"
    writer = LogWriter(path, compression="none", chunk_size=4096, flush_interval_s=None)
    fake = _PartialFile(writer._file, fail_at=3)
    writer._file = fake  # type: ignore[assignment]
    errors = 0
    for sample in samples:
        try:
            writer.write(sample)
        except LogError as exc:
            assert "No space left on device" in str(exc)
            errors += 1
    writer.close()
    assert fake.failed and errors == 1
    counters = writer.counters
    assert counters["lost"] > 0
    assert counters["messages"] + counters["lost"] == len(samples)
    assert path.stat().st_size == counters["bytes"]
    # the messages of the lost chunk are one contiguous run; everything else is there, in order
    got = [(t, lt, d) for t, lt, _, d in mcap_messages(path)]
    expected = expected_raw(samples)
    first_lost = next(i for i, (a, b) in enumerate(zip(got, expected, strict=False)) if a != b)
    assert got == expected[:first_lost] + expected[first_lost + counters["lost"] :]
    with open(path, "rb") as stream:
        crc_checked = sum(
            1
            for _ in NonSeekingReader(stream, validate_crcs=True).iter_messages(
                log_time_order=False
            )
        )
    assert crc_checked == counters["messages"]
    with LogReader(path) as reader:
        assert reader.finished and not reader.problems


def test_exclusive_writer_never_replaces_an_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "taken.mcap"
    path.write_bytes(b"someone else's log")
    with pytest.raises(LogError, match="already exists") as info:
        LogWriter(path, exclusive=True)
    assert isinstance(info.value.__cause__, FileExistsError)
    assert path.read_bytes() == b"someone else's log"
    free = tmp_path / "free.mcap"
    with LogWriter(free, exclusive=True) as writer:
        writer.write(AccelSample(1, 0.5))
    assert [lt for _, lt, _, _ in mcap_messages(free)] == [1]


# Writes a 20 s sim log under a file-size limit (stand-in for a full disk) and reports.
_CAPPED_WRITER = """
import json, signal, sys
from navkf.errors import LogError
from navkf.logs import LogWriter
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of death, like a full disk
writer = LogWriter(sys.argv[1], chunk_size=8192, flush_interval_s=None)
errors, first = 0, ""
for sample in block_samples(simulate(20.0, SimConfig(seed=2))):
    try:
        writer.write(sample)
    except LogError as exc:
        errors += 1
        first = first or str(exc)
try:
    writer.close()
    closed = "finished"
except LogError as exc:
    closed = str(exc)
print(json.dumps({"errors": errors, "first": first, "closed": closed, **writer.counters}))
"""


def _cap_file_size(limit_bytes: int) -> Any:
    import resource

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return limit


@pytest.mark.skipif(not hasattr(signal, "SIGXFSZ"), reason="needs RLIMIT_FSIZE (POSIX)")
def test_file_size_limit_leaves_a_valid_prefix_the_writer_accounts_for(tmp_path: Path) -> None:
    path = tmp_path / "capped.mcap"
    limit = 60_000
    done = subprocess.run(
        [sys.executable, "-c", _CAPPED_WRITER, str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=_cap_file_size(limit),
        env={**os.environ},
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["errors"] > 0 and "File too large" in report["first"]
    assert "cannot finish log" in report["closed"] or "cannot write log" in report["closed"]
    size = path.stat().st_size
    assert size <= limit
    assert size == report["bytes"], "the writer's idea of the file end must be the file's"
    assert report["lost"] > 0
    with LogReader(path) as reader:
        readable = sum(1 for _ in reader.iter_raw())
        kinds = {p.kind for p in reader.problems}
    # a clean prefix: unfinished (no room for the summary), nothing torn or corrupt
    assert kinds == {"unfinished"}, kinds
    assert readable == report["messages"] > 0


@pytest.mark.parametrize(
    ("option", "bad", "good"),
    [
        ("chunk_size", [0, -1], [1, 4096]),
        ("flush_interval_s", [0.0, -0.5], [None, 1e-6, 2.0]),
        ("rotate_bytes", [0, -1], [None, 1, 10_000]),
        ("rotate_s", [0.0, -1.0], [None, 1e-6, 60.0]),
        ("compression", ["gzip", ""], ["zstd", "lz4", "none"]),
    ],
)
def test_each_option_is_checked_on_both_sides_of_its_bound(
    tmp_path: Path, option: str, bad: list[object], good: list[object]
) -> None:
    for value in bad:
        with pytest.raises(ConfigError) as info:
            LogWriter(tmp_path / "bad.mcap", **{option: value})  # type: ignore[arg-type]
        assert len(info.value.problems) == 1 and option in str(info.value)
        assert not list(tmp_path.iterdir()), "a refused writer created a file"
    for i, value in enumerate(good):
        with LogWriter(tmp_path / f"good{i}.mcap", **{option: value}) as writer:  # type: ignore[arg-type]
            writer.write(AccelSample(1, 0.5))
        assert [[(t, lt) for t, lt, _, _ in mcap_messages(p)] for p in writer.paths] == [
            [("/navkf/accel", 1)]
        ]


def test_sequences_count_from_0_per_channel(tmp_path: Path) -> None:
    path = tmp_path / "seq.mcap"
    with LogWriter(path, chunk_size=512) as writer:
        for i in range(30):
            writer.write(AccelSample(2 * i, 0.0))
            if i % 3 == 0:
                writer.write(PositionFix(2 * i + 1, 1.0, 2.0))
    with open(path, "rb") as stream:
        seen = [
            (channel.topic, message.sequence)
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=True)
        ]
    assert [s for t, s in seen if t == "/navkf/accel"] == list(range(30))
    assert [s for t, s in seen if t == "/navkf/position"] == list(range(10))


def test_equal_log_times_are_in_order_within_and_across_chunks(tmp_path: Path) -> None:
    path = tmp_path / "eq.mcap"
    with LogWriter(path, flush_interval_s=None) as writer:
        writer.write(AccelSample(5, 0.0))
        writer.write(AccelSample(5, 1.0))
        writer.flush()  # the next message starts a chunk at the previous chunk's end time
        writer.write(AccelSample(5, 2.0))
        writer.write(AccelSample(4, 3.0))  # this one is out of order
    assert writer.counters["out_of_order"] == 1
    assert [lt for _, lt, _, _ in mcap_messages(path)] == [4, 5, 5, 5]


def test_a_topic_cannot_be_redeclared_once_it_has_messages(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    with LogWriter(path) as writer:
        writer.add_topic("/debug/text", "debug.Text", b'{"type": "object"}')
        writer.add_topic("/debug/text", "debug.Text2", b'{"type": "object"}')  # not yet used
        writer.write_raw("/debug/text", b'{"text": "hi"}', 3)
        with pytest.raises(LogError, match="topic '/debug/text' already has messages"):
            writer.add_topic("/debug/text", "debug.Other", b"{}")
        writer.write_raw("/debug/text", b'{"text": "again"}', 4)
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    assert [s.name for s in summary.schemas.values()] == ["debug.Text2"]
    assert [d for _, _, _, d in mcap_messages(path)] == [b'{"text": "hi"}', b'{"text": "again"}']
