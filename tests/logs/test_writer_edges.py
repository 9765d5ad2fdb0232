"""LogWriter at its edges: exact file contents read back with the mcap package, option bounds,
the OS calls it makes (fsync, truncate) and what it says and keeps when they fail."""

from __future__ import annotations

import errno
import io
import os
import resource
import signal
import stat
import struct
import time
import types
from pathlib import Path
from typing import Any

import pytest
import zstandard
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk, Metadata, Schema, SummaryOffset
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.summary import Summary

import navkf.logs.writer as writer_module
from navkf import __version__
from navkf.core import wire
from navkf.core.samples import AccelSample, PositionFix
from navkf.errors import ConfigError, LogError
from navkf.logs import LogReader, LogWriter, rotated_path
from navkf.logs.writer import MAGIC
from tests.logs._util import expected_raw, mcap_messages, sim_samples

_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4
_PAYLOAD = b"0123456789"  # a message record of 1 + 8 + 22 + 10 = 41 bytes
_RECORD = 41


def _eio() -> OSError:
    return OSError(errno.EIO, os.strerror(errno.EIO))


def _summary(path: Path) -> Summary:
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    return summary


def _records(data: bytes) -> list[Any]:
    """Every record of ``data`` (records back to back, no magic) as the mcap package reads it."""
    starts = _record_starts(data)
    return [
        next(StreamReader(io.BytesIO(data[at:end]), skip_magic=True, emit_chunks=True).records)
        for at, end in zip(starts, [*starts[1:], len(data)], strict=True)
    ]


def _raw_writer(path: Path, **options: Any) -> LogWriter:
    writer = LogWriter(path, **options)
    writer.add_topic("/t", "test.T", b"{}")
    return writer


def _chunk_times(path: Path) -> list[tuple[int, int]]:
    return [(ci.message_start_time, ci.message_end_time) for ci in _summary(path).chunk_indexes]


# -- names and options ---------------------------------------------------------------------------


def test_rotated_names_keep_the_suffix_or_add_mcap(tmp_path: Path) -> None:
    assert rotated_path(tmp_path / "run.mcap", 1) == tmp_path / "run_0001.mcap"
    assert rotated_path(tmp_path / "run.log", 2) == tmp_path / "run_0002.log"
    assert rotated_path(tmp_path / "run", 3) == tmp_path / "run_0003.mcap"
    assert rotated_path(tmp_path / "a.b.mcap", 12) == tmp_path / "a.b_0012.mcap"
    assert rotated_path("run.mcap", 12345) == Path("run_12345.mcap")
    with LogWriter(tmp_path / "plain", rotate_s=1.0) as writer:
        writer.write(AccelSample(0, 0.0))
        writer.write(AccelSample(1_000_000_000, 0.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain_0001.mcap", "plain_0002.mcap"]


def test_options_are_kept_as_given(tmp_path: Path) -> None:
    options: dict[str, Any] = {
        "compression": "lz4",
        "chunk_size": 777,
        "flush_interval_s": 0.5,
        "rotate_bytes": 10_000,
        "rotate_s": 30.0,
        "profile": "p",
        "exclusive": True,
        "fsync": True,
    }
    writer = LogWriter(tmp_path / "o.mcap", **options)
    assert {name: getattr(writer, name) for name in options} == options
    assert writer.closed is False
    writer.close()
    assert writer.closed is True
    defaults = LogWriter(tmp_path / "d.mcap")
    assert (defaults.rotate_s, defaults.rotate_bytes, defaults.fsync) == (None, None, False)
    defaults.close()


def test_by_default_a_file_is_replaced_with_an_empty_profile(tmp_path: Path) -> None:
    path = tmp_path / "old.mcap"
    path.write_bytes(b"an older log")
    with LogWriter(path) as writer:
        writer.write(AccelSample(1, 0.5))
    assert [lt for _, lt, _, _ in mcap_messages(path)] == [1]
    with open(path, "rb") as stream:
        header = make_reader(stream).get_header()
    assert (header.profile, header.library) == ("", f"navkf {__version__}")


def test_config_errors_say_exactly_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        LogWriter(tmp_path / "x.mcap", compression="gzip")
    assert info.value.problems == ["compression must be one of zstd, lz4, none: 'gzip'"]
    with pytest.raises(LogError) as created:
        LogWriter(tmp_path / "missing" / "x.mcap")
    assert str(created.value) == (
        f"{tmp_path / 'missing' / 'x.mcap'}: cannot create log: No such file or directory"
    )
    writer = LogWriter(tmp_path / "x.mcap")
    writer.add_topic("/debug/text", "debug.Text", b"{}")
    with pytest.raises(LogError) as unknown:
        writer.write_raw("/other", b"{}", 1)
    known = ", ".join([*wire.TOPICS, "/debug/text"])
    assert str(unknown.value) == f"{tmp_path / 'x.mcap'}: unknown topic '/other' (known: {known})"
    writer.close()


# -- what the file holds --------------------------------------------------------------------------


@pytest.mark.parametrize(("compression", "name"), [("zstd", "zstd"), ("lz4", "lz4"), ("none", "")])
def test_chunks_are_compressed_as_asked_and_say_so(
    tmp_path: Path, compression: str, name: str
) -> None:
    path = tmp_path / "c.mcap"
    samples = sim_samples(1.0)
    with LogWriter(path, compression=compression, chunk_size=4096) as writer:
        for sample in samples:
            writer.write(sample)
    summary = _summary(path)
    assert len(summary.chunk_indexes) == writer.counters["chunks"] > 1
    assert {ci.compression for ci in summary.chunk_indexes} == {name}
    chunks = [
        r for r in _records(path.read_bytes()[len(MAGIC) : -len(MAGIC)]) if isinstance(r, Chunk)
    ]
    assert len(chunks) == len(summary.chunk_indexes)
    for chunk, ci in zip(chunks, summary.chunk_indexes, strict=True):
        assert chunk.compression == name
        raw = get_chunk_data_stream(chunk)[0].read(chunk.uncompressed_size)
        assert ci.compressed_size == len(chunk.data)
        if compression == "zstd":  # level 1: the speed chosen for replay (see the writer)
            assert chunk.data == zstandard.ZstdCompressor(level=1).compress(raw)
        elif compression == "none":
            assert chunk.data == raw
    assert [(t, lt, d) for t, lt, _, d in mcap_messages(path)] == expected_raw(samples)


def test_a_chunk_closes_when_it_reaches_chunk_size_not_before(tmp_path: Path) -> None:
    for chunk_size, expected in (
        (_RECORD, [(1, 1), (2, 2), (3, 3)]),
        (_RECORD + 1, [(1, 2), (3, 3)]),
    ):
        path = tmp_path / f"{chunk_size}.mcap"
        with _raw_writer(
            path, chunk_size=chunk_size, compression="none", flush_interval_s=None
        ) as writer:
            for t in (1, 2, 3):
                writer.write_raw("/t", _PAYLOAD, t)
        assert _chunk_times(path) == expected
        assert {ci.uncompressed_size for ci in _summary(path).chunk_indexes} <= {
            _RECORD,
            2 * _RECORD,
        }


def test_statistics_and_topic_counts_are_exact(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    with LogWriter(path, metadata={"run": {"k": "v"}}, flush_interval_s=None) as writer:
        writer.write(AccelSample(7, 0.0))
        writer.write(PositionFix(8, 1.0, 2.0))
        writer.flush()
        assert writer.topic_counts == {"/navkf/accel": 1, "/navkf/position": 1}
        writer.write(AccelSample(3, 0.0))  # earlier than the last chunk: out of order
        writer.write(AccelSample(12, 0.0))
    assert writer.topic_counts == {"/navkf/accel": 3, "/navkf/position": 1}
    assert writer.counters["out_of_order"] == 1
    stats = _summary(path).statistics
    assert stats is not None
    assert (stats.message_count, stats.message_start_time, stats.message_end_time) == (4, 3, 12)
    assert stats.channel_message_counts == {1: 3, 2: 1}
    assert (stats.chunk_count, stats.channel_count, stats.schema_count) == (2, 2, 2)
    assert (stats.attachment_count, stats.metadata_count) == (0, 2)


def test_messages_all_at_time_0_span_0_to_0(tmp_path: Path) -> None:
    path = tmp_path / "z.mcap"
    with LogWriter(path) as writer:
        writer.write(AccelSample(0, 0.0))
        writer.write(AccelSample(0, 1.0))
    stats = _summary(path).statistics
    assert stats is not None
    assert (stats.message_count, stats.message_start_time, stats.message_end_time) == (2, 0, 0)
    assert writer.counters["out_of_order"] == 0


def test_out_of_order_is_counted_across_chunks_from_the_first_message_at_0(tmp_path: Path) -> None:
    path = tmp_path / "o.mcap"
    with LogWriter(path, flush_interval_s=None) as writer:
        for t in (0, 5, 3, 9, 1, 7):
            writer.write(AccelSample(t, 0.0))
            writer.flush()  # each message its own chunk
    assert writer.counters["out_of_order"] == 3  # 3 after 5; 1 and 7 after 9
    assert writer.counters["chunks"] == 6
    assert [lt for _, lt, _, _ in mcap_messages(path)] == [0, 1, 3, 5, 7, 9]


def test_the_navkf_metadata_record_is_exactly_this(tmp_path: Path) -> None:
    before = time.time_ns()
    with LogWriter(tmp_path / "r.mcap", rotate_s=1.0) as writer:
        writer.write(AccelSample(0, 0.0))
        writer.write(AccelSample(1_000_000_000, 0.0))
    after = time.time_ns()
    for index, path in enumerate(writer.paths, start=1):
        with open(path, "rb") as stream:
            metadata = [(m.name, m.metadata) for m in make_reader(stream).iter_metadata()]
        assert [name for name, _ in metadata] == ["navkf"]
        values = dict(metadata[0][1])
        created = int(values.pop("created_unix_ns"))
        assert before <= created <= after
        assert values == {
            "wire_schema_version": str(wire.SCHEMA_VERSION),
            "writer": f"navkf {__version__}",
            "file_index": str(index),
        }


def test_channel_and_schema_ids_count_from_1_and_a_shared_schema_is_written_once(
    tmp_path: Path,
) -> None:
    path = tmp_path / "ids.mcap"
    with LogWriter(path) as writer:
        writer.add_topic("/debug/a", "debug.Text", b'{"type": "object"}')
        writer.add_topic("/debug/b", "debug.Text", b'{"type": "object"}')
        writer.write(AccelSample(1, 0.0))
        writer.write(PositionFix(2, 1.0, 2.0))
        writer.write_raw("/debug/a", b"{}", 3)
        writer.write_raw("/debug/b", b"{}", 4)
    summary = _summary(path)
    accel, position = wire.TOPICS["/navkf/accel"], wire.TOPICS["/navkf/position"]
    assert {i: s.name for i, s in summary.schemas.items()} == {
        1: accel.schema_name,
        2: position.schema_name,
        3: "debug.Text",
    }
    assert {i: (c.topic, c.schema_id) for i, c in summary.channels.items()} == {
        1: ("/navkf/accel", 1),
        2: ("/navkf/position", 2),
        3: ("/debug/a", 3),
        4: ("/debug/b", 3),
    }
    in_data = [
        r for r in _records(path.read_bytes()[len(MAGIC) : -len(MAGIC)]) if isinstance(r, Schema)
    ]
    # once in the data section (before its first channel), once in the summary
    assert [s.name for s in in_data].count("debug.Text") == 2
    assert [t for t, _, _, _ in mcap_messages(path)] == [
        "/navkf/accel",
        "/navkf/position",
        "/debug/a",
        "/debug/b",
    ]


def _summary_offsets(data: bytes) -> tuple[int, int, list[SummaryOffset]]:
    footer_at = len(data) - len(MAGIC) - _FOOTER_SIZE
    opcode, _, summary_start, offsets_start, _ = struct.unpack_from("<BQQQI", data, footer_at)
    assert opcode == Opcode.FOOTER
    offsets = _records(data[offsets_start:footer_at])
    assert all(isinstance(o, SummaryOffset) for o in offsets)
    return summary_start, offsets_start, offsets


def test_summary_offsets_point_at_each_group_of_the_summary(tmp_path: Path) -> None:
    path = tmp_path / "g.mcap"
    with LogWriter(path, chunk_size=4096) as writer:
        for sample in sim_samples(1.0):
            writer.write(sample)
    data = path.read_bytes()
    summary_start, offsets_start, offsets = _summary_offsets(data)
    assert [o.group_opcode for o in offsets] == [
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.STATISTICS,
        Opcode.CHUNK_INDEX,
        Opcode.METADATA_INDEX,
    ]
    at = summary_start
    for offset in offsets:  # back to back from the summary start up to the offsets
        assert offset.group_start == at
        group = data[offset.group_start : offset.group_start + offset.group_length]
        assert {group[i] for i in _record_starts(group)} == {offset.group_opcode}
        at += offset.group_length
    assert at == offsets_start


def _record_starts(data: bytes) -> list[int]:
    starts, at = [], 0
    while at < len(data):
        starts.append(at)
        (length,) = struct.unpack_from("<Q", data, at + 1)
        at += 1 + 8 + length
    assert at == len(data)
    return starts


def test_an_empty_log_has_statistics_and_metadata_index_only(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    LogWriter(path).close()
    _, _, offsets = _summary_offsets(path.read_bytes())
    assert [o.group_opcode for o in offsets] == [Opcode.STATISTICS, Opcode.METADATA_INDEX]
    summary = _summary(path)
    assert summary.statistics is not None
    stats = summary.statistics
    assert (stats.message_count, stats.message_start_time, stats.message_end_time) == (0, 0, 0)
    assert (stats.chunk_count, stats.metadata_count) == (0, 1)
    assert [m.name for m in summary.metadata_indexes] == ["navkf"]


# -- add_metadata ---------------------------------------------------------------------------------


def test_added_metadata_follows_the_closed_chunk_and_is_indexed(tmp_path: Path) -> None:
    path = tmp_path / "m.mcap"
    with LogWriter(path, flush_interval_s=None) as writer:
        writer.write(AccelSample(1, 0.0))
        writer.write(AccelSample(2, 0.0))
        writer.add_metadata("end", {"messages": "2", "note": ""})
        assert writer.counters["chunks"] == 1  # the open chunk went first
        writer.write(AccelSample(3, 0.0))
    data = path.read_bytes()
    summary = _summary(path)
    assert _chunk_times(path) == [(1, 2), (3, 3)]
    indexes = summary.metadata_indexes
    assert [m.name for m in indexes] == ["navkf", "end"]
    end = indexes[1]
    first, second = summary.chunk_indexes
    assert first.chunk_start_offset < end.offset < second.chunk_start_offset
    (record,) = _records(data[end.offset : end.offset + end.length])
    assert isinstance(record, Metadata)
    assert (record.name, record.metadata) == ("end", {"messages": "2", "note": ""})
    with open(path, "rb") as stream:
        got = [(m.name, m.metadata) for m in make_reader(stream).iter_metadata()]
    assert got[1:] == [("end", {"messages": "2", "note": ""})]
    assert summary.statistics is not None and summary.statistics.metadata_count == 2
    with pytest.raises(LogError, match="closed"):
        writer.add_metadata("late", {})


@pytest.mark.parametrize("values", [{"k": 1}, {1: "v"}, {"k": "v", "n": None}])
def test_added_metadata_must_be_strings_and_nothing_is_written_otherwise(
    tmp_path: Path, values: dict[Any, Any]
) -> None:
    path = tmp_path / "m.mcap"
    with LogWriter(path, flush_interval_s=None) as writer:
        writer.write(AccelSample(1, 0.0))
        with pytest.raises(ConfigError) as info:
            writer.add_metadata("bad", values)
        assert info.value.problems == ["metadata 'bad': keys and values must be strings"]
        assert writer.counters["chunks"] == 0  # refused before the open chunk was touched
        writer.write(AccelSample(2, 0.0))
    assert _chunk_times(path) == [(1, 2)]
    assert [m.name for m in _summary(path).metadata_indexes] == ["navkf"]


# -- rotation -------------------------------------------------------------------------------------


def test_rotate_bytes_on_both_sides_of_the_size_a_chunk_leaves(tmp_path: Path) -> None:
    """``rotate_bytes`` equal to the file size after a chunk rotates; one byte more does not."""
    probe = LogWriter(tmp_path / "probe.mcap", rotate_bytes=10**9, flush_interval_s=None)
    probe.write(AccelSample(0, 0.0))
    probe.flush()
    size = probe.counters["bytes"]  # the same bytes whatever the rotate_bytes (time_ns: 19 digits)
    probe.close()
    for rotate_bytes, files in ((size, [[0], [0]]), (size + 1, [[0, 0]])):
        folder = tmp_path / str(rotate_bytes)
        folder.mkdir()
        with LogWriter(folder / "r.mcap", rotate_bytes=rotate_bytes, flush_interval_s=None) as w:
            w.write(AccelSample(0, 0.0))
            w.flush()
            w.write(AccelSample(0, 1.0))  # log time 0 too: a size rotation waits for no time
        assert [[lt for _, lt, _, _ in mcap_messages(p)] for p in w.paths] == files


def test_a_failed_rotation_is_retried_and_counts_each_file_once(tmp_path: Path) -> None:
    writer = LogWriter(tmp_path / "r.mcap", rotate_s=1.0)
    writer.write(AccelSample(0, 0.0))
    blocker = tmp_path / "r_0002.mcap"
    blocker.mkdir()  # the next file cannot be created
    for t in (1, 2):
        with pytest.raises(LogError, match="cannot create log"):
            writer.write(AccelSample(t * 1_000_000_000, 0.0))
        assert writer.counters["bytes"] == (tmp_path / "r_0001.mcap").stat().st_size
    blocker.rmdir()
    writer.write(AccelSample(3_000_000_000, 0.0))
    writer.close()
    assert [p.name for p in writer.paths] == ["r_0001.mcap", "r_0002.mcap"]
    assert writer.counters["bytes"] == sum(p.stat().st_size for p in writer.paths)
    assert writer.counters["files"] == 2
    assert [[lt for _, lt, _, _ in mcap_messages(p)] for p in writer.paths] == [
        [0],
        [3_000_000_000],
    ]


# -- time-based flush -----------------------------------------------------------------------------


class _Clock:
    def __init__(self, now: float) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def _fake_clock(monkeypatch: pytest.MonkeyPatch, now: float) -> _Clock:
    clock = _Clock(now)
    monkeypatch.setattr(writer_module, "_monotonic", clock)
    fake_time = types.SimpleNamespace(monotonic=clock, time_ns=time.time_ns)
    monkeypatch.setattr(writer_module, "time", fake_time)
    return clock


def test_the_default_flush_interval_is_1_s_reached_exactly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = _fake_clock(monkeypatch, 100.0)
    path = tmp_path / "f.mcap"
    with LogWriter(path) as writer:
        writer.write(AccelSample(1, 0.0))  # the chunk is due at 101.0
        clock.now = 100.999
        assert not writer.maybe_flush()
        clock.now = 101.0
        assert writer.maybe_flush()
        assert writer.counters["chunks"] == 1
        writer.write(AccelSample(2, 0.0))  # a new chunk, due at 102.0
        clock.now = 101.999
        writer.write(AccelSample(3, 0.0))
        assert writer.counters["chunks"] == 1
        clock.now = 102.0
        writer.write(AccelSample(4, 0.0))  # a write at the due time closes the chunk
        assert writer.counters["chunks"] == 2
        writer.write(AccelSample(5, 0.0))
    assert _chunk_times(path) == [(1, 1), (2, 4), (5, 5)]


# -- fsync ----------------------------------------------------------------------------------------


def _record_fsyncs(monkeypatch: pytest.MonkeyPatch, fail: str = "") -> list[tuple[str, int]]:
    """os.fsync as ("file", size) or ("dir", inode); ``fail`` ("file", "dir") raises EIO."""
    calls: list[tuple[str, int]] = []
    real = os.fsync

    def fsync(fd: int) -> None:
        info = os.fstat(fd)
        kind = "dir" if stat.S_ISDIR(info.st_mode) else "file"
        calls.append((kind, info.st_ino if kind == "dir" else info.st_size))
        if kind == fail:
            raise _eio()
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return calls


def test_the_folder_is_fsynced_once_per_new_file_right_after_its_header(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = _record_fsyncs(monkeypatch)
    folder = tmp_path / "logs"
    folder.mkdir()
    with LogWriter(folder / "r.mcap", rotate_s=1.0, fsync=True, flush_interval_s=None) as w:
        for t in (0, 1, 2):
            w.write(AccelSample(t * 1_000_000_000, 0.0))
    assert len(w.paths) == 3
    kinds = [kind for kind, _ in calls]
    # per file: header, folder, channel, chunk, finished file
    assert kinds == ["file", "dir", "file", "file", "file"] * 3
    assert {value for kind, value in calls if kind == "dir"} == {folder.stat().st_ino}
    finals = [size for (kind, size) in calls[4::5]]
    assert finals == [p.stat().st_size for p in w.paths]


def test_without_fsync_nothing_is_fsynced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _record_fsyncs(monkeypatch)
    with LogWriter(tmp_path / "r.mcap", rotate_s=1.0, flush_interval_s=None) as w:
        for t in (0, 1):
            w.write(AccelSample(t * 1_000_000_000, 0.0))
    assert calls == []


def test_a_file_fsync_error_is_a_log_error_saying_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "f.mcap"
    writer = LogWriter(path, fsync=True)
    _record_fsyncs(monkeypatch, fail="file")
    with pytest.raises(LogError) as info:
        writer.write(AccelSample(1, 0.0))
    assert str(info.value) == f"{path}: cannot write log: Input/output error"
    assert isinstance(info.value.__cause__, OSError) and info.value.__cause__.errno == errno.EIO


def test_a_folder_fsync_error_fails_the_new_file_but_keeps_its_header(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _record_fsyncs(monkeypatch, fail="dir")
    path = tmp_path / "f.mcap"
    with pytest.raises(LogError) as info:
        LogWriter(path, fsync=True)
    assert str(info.value) == f"{tmp_path}: cannot sync log folder: Input/output error"
    with LogReader(path) as reader:  # written and synced before the folder was
        assert reader.header is not None and reader.metadata["navkf"]["file_index"] == "1"


def test_after_a_rotation_that_lost_its_file_writes_say_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    base = tmp_path / "r.mcap"
    writer = LogWriter(base, rotate_s=1.0, fsync=True)
    writer.write(AccelSample(0, 0.0))
    _record_fsyncs(monkeypatch, fail="dir")
    with pytest.raises(LogError, match="cannot sync log folder"):
        writer.write(AccelSample(1_000_000_000, 0.0))
    for _ in range(2):
        with pytest.raises(LogError) as info:
            writer.write(AccelSample(1_000_000_001, 0.0))
        assert str(info.value) == (
            f"{base}: log writer is without an open file after an earlier error"
        )
    writer.close()
    assert [[lt for _, lt, _, _ in mcap_messages(p)] for p in writer.paths[:1]] == [[0]]


# -- write errors ---------------------------------------------------------------------------------


class _Faulty:
    """Fault injection around the writer's real file: ``accept`` bytes per write at most
    (0: a write that stores nothing and says nothing); ``close_errors`` closes fail first."""

    def __init__(self, file: Any, accept: int | None = None, close_errors: int = 0) -> None:
        self._file = file
        self.accept = accept
        self.close_errors = close_errors
        self.writes = 0

    def write(self, data: Any) -> int:
        self.writes += 1
        if self.writes > 100_000:
            raise RuntimeError("the writer keeps writing the same bytes")
        if self.accept is None:
            return int(self._file.write(data))
        if self.accept == 0:
            return 0
        return int(self._file.write(bytes(data[: self.accept])))

    def close(self) -> None:
        if self.close_errors:
            self.close_errors -= 1
            raise _eio()
        self._file.close()

    def __getattr__(self, name: str) -> Any:  # fileno, seek, flush, closed
        return getattr(self._file, name)


def test_a_file_that_accepts_nothing_is_out_of_space(tmp_path: Path) -> None:
    path = tmp_path / "n.mcap"
    writer = LogWriter(path)
    size = writer.counters["bytes"]
    writer._file = _Faulty(writer._file, accept=0)  # type: ignore[assignment]
    with pytest.raises(LogError) as info:
        writer.write(AccelSample(1, 0.0))
    assert str(info.value) == f"{path}: cannot write log: No space left on device"
    cause = info.value.__cause__
    assert isinstance(cause, OSError)
    assert (cause.errno, cause.strerror) == (errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert writer.counters["bytes"] == size == path.stat().st_size


def test_short_writes_are_resumed_until_all_bytes_are_written(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    samples = sim_samples(1.0)
    writer = LogWriter(path, chunk_size=4096)
    fake = _Faulty(writer._file, accept=7)
    writer._file = fake  # type: ignore[assignment]
    for sample in samples:
        writer.write(sample)
    writer.close()
    assert fake.writes > 100
    assert writer.counters["bytes"] == path.stat().st_size
    assert [(t, lt, d) for t, lt, _, d in mcap_messages(path)] == expected_raw(samples)
    with open(path, "rb") as stream:
        checked = NonSeekingReader(stream, validate_crcs=True).iter_messages(log_time_order=False)
        assert sum(1 for _ in checked) == len(samples)


class _HalfThenFull:
    """The next write stores half its bytes; the one after fails: a torn record."""

    def __init__(self, file: Any) -> None:
        self._file = file
        self.calls = 0

    def write(self, data: Any) -> int:
        self.calls += 1
        if self.calls == 1:
            return int(self._file.write(bytes(data[: len(data) // 2])))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._file, name)


def test_a_torn_record_that_cannot_be_cut_off_makes_the_writer_refuse_more(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "t.mcap"
    writer = LogWriter(path)
    writer.write(AccelSample(1, 0.0))  # the channel is written; the message waits in the chunk
    size = path.stat().st_size
    writer._file = _HalfThenFull(writer._file)  # type: ignore[assignment]

    def ftruncate(fd: int, length: int) -> None:
        raise OSError(errno.EPERM, os.strerror(errno.EPERM))

    monkeypatch.setattr(os, "ftruncate", ftruncate)
    with pytest.raises(LogError) as first:
        writer.flush()
    assert str(first.value) == f"{path}: cannot write log: No space left on device"
    assert path.stat().st_size > size  # the torn half is still there
    why = "cannot write log: No space left on device; could not undo a partial record: "
    for action in (lambda: writer.write(PositionFix(2, 0.0, 0.0)), writer.close):
        with pytest.raises(LogError) as later:
            action()
        assert str(later.value) == (
            f"{path}: log file unusable since an earlier error: {why}Operation not permitted"
        )


def test_a_torn_record_is_cut_off_and_the_writer_goes_on(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    writer = LogWriter(path, flush_interval_s=None)
    writer.write(AccelSample(1, 0.0))
    size = path.stat().st_size
    real = writer._file
    writer._file = _HalfThenFull(real)  # type: ignore[assignment]
    with pytest.raises(LogError, match="No space left on device"):
        writer.flush()
    assert path.stat().st_size == size == writer.counters["bytes"]
    assert writer.counters["lost"] == 1
    writer._file = real
    writer.write(AccelSample(2, 0.0))
    writer.close()
    assert [lt for _, lt, _, _ in mcap_messages(path)] == [2]
    with LogReader(path) as reader:
        assert reader.finished and not reader.problems


def test_lost_messages_add_up_over_failed_chunks(tmp_path: Path) -> None:
    path = tmp_path / "l.mcap"
    writer = LogWriter(path, flush_interval_s=None)
    real = writer._file
    writer.write(AccelSample(1, 0.0))
    writer.write(AccelSample(2, 0.0))
    writer._file = _Faulty(real, accept=0)  # type: ignore[assignment]
    with pytest.raises(LogError, match="No space left on device"):
        writer.flush()
    writer.write(AccelSample(3, 0.0))
    writer.write(AccelSample(4, 0.0))
    writer.write(AccelSample(5, 0.0))
    with pytest.raises(LogError, match="No space left on device"):
        writer.flush()
    assert writer.counters["lost"] == 5
    writer._file = real
    writer.write(AccelSample(6, 0.0))
    writer.close()
    assert writer.counters["messages"] == 1
    assert writer.topic_counts == {"/navkf/accel": 1}
    assert [lt for _, lt, _, _ in mcap_messages(path)] == [6]


def test_a_failed_close_says_so_and_still_releases_the_file(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    writer = LogWriter(path)
    real = writer._file
    assert real is not None
    writer._file = _Faulty(real, close_errors=1)  # type: ignore[assignment]
    writer.write(AccelSample(1, 0.0))
    with pytest.raises(LogError) as info:
        writer.close()
    assert str(info.value) == f"{path}: cannot finish log: Input/output error"
    assert real.closed and writer.closed
    with LogReader(path) as reader:  # everything was written before the close failed
        assert reader.finished and sum(1 for _ in reader.iter_raw()) == 1


def test_a_close_that_fails_after_a_write_error_reports_the_write_error(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    writer = LogWriter(path)
    real = writer._file
    assert real is not None
    writer.write(AccelSample(1, 0.0))
    writer._file = _Faulty(real, accept=0, close_errors=5)  # type: ignore[assignment]
    with pytest.raises(LogError) as info:
        writer.close()
    assert str(info.value) == f"{path}: cannot write log: No space left on device"
    assert writer.closed
    real.close()


# -- file creation --------------------------------------------------------------------------------


@pytest.fixture
def file_size_limit() -> Any:
    """Set RLIMIT_FSIZE for this process (SIGXFSZ ignored: EFBIG, like a full disk)."""
    if not hasattr(signal, "SIGXFSZ"):
        pytest.skip("needs RLIMIT_FSIZE (POSIX)")
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    def limit(size: int | None) -> None:  # None: back to what it was
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft if size is None else size, hard))

    try:
        yield limit
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)


def test_a_file_that_cannot_take_its_header_is_removed(
    tmp_path: Path, file_size_limit: Any
) -> None:
    path = tmp_path / "h.mcap"
    file_size_limit(0)
    with pytest.raises(LogError) as info:
        LogWriter(path)
    assert str(info.value) == f"{path}: cannot write log: File too large"
    assert not path.exists()


def test_a_file_cut_inside_its_metadata_keeps_its_header(
    tmp_path: Path, file_size_limit: Any
) -> None:
    path = tmp_path / "h.mcap"
    file_size_limit(60)  # magic and header fit, the metadata record does not
    with pytest.raises(LogError, match="File too large"):
        LogWriter(path)
    file_size_limit(None)
    data = path.read_bytes()
    assert 0 < len(data) <= 60 and data.startswith(MAGIC)
    assert [type(r).__name__ for r in _records(data[len(MAGIC) :])] == ["Header"]


def test_a_file_that_cannot_be_removed_leaves_the_write_error(
    tmp_path: Path, file_size_limit: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    def unlink(path: Any, *args: Any, **kwargs: Any) -> None:
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(os, "unlink", unlink)
    path = tmp_path / "h.mcap"
    file_size_limit(0)
    with pytest.raises(LogError) as info:
        LogWriter(path)
    assert str(info.value) == f"{path}: cannot write log: File too large"
    file_size_limit(None)
    assert path.read_bytes() == b""


def test_under_a_file_size_limit_the_writer_knows_the_true_end(
    tmp_path: Path, file_size_limit: Any
) -> None:
    """In process (unlike test_writer's subprocess): every byte counted is in the file."""
    path = tmp_path / "capped.mcap"
    writer = LogWriter(path, chunk_size=8192, flush_interval_s=None)
    file_size_limit(60_000)
    errors = 0
    for sample in sim_samples(20.0):
        try:
            writer.write(sample)
        except LogError as exc:
            assert str(exc) == f"{path}: cannot write log: File too large"
            errors += 1
    with pytest.raises(LogError, match="File too large"):
        writer.close()
    file_size_limit(None)
    assert errors > 0 and writer.counters["lost"] > 0
    assert path.stat().st_size == writer.counters["bytes"] <= 60_000
    with LogReader(path) as reader:
        readable = sum(1 for _ in reader.iter_raw())
        assert {p.kind for p in reader.problems} == {"unfinished"}
    assert readable == writer.counters["messages"] > 0
