"""The log sink: a bounded buffer in front of one writer thread, and what it counts.

Real :class:`LogWriter` files in ``tmp_path``, read back with :class:`LogReader`; the failures
(a full disk, a bug in a write, a writer that cannot finish, a hung disk) come from
``LogWriter`` subclasses that fail where a real one does.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from navkf.core import wire
from navkf.core.samples import AccelSample
from navkf.errors import LogError, LogFormatError
from navkf.logs import LogReader, LogWriter
from navkf.logs.reader import RawMessage
from navkf.service.log_sink import DropBuffer, LogSink
from tests.conftest import run_python, until

pytestmark = pytest.mark.timeout(60)

ACCEL = "/navkf/accel"
FULL_WARNING = "log buffer full: dropping log messages (counted as log_dropped)"


def _raw(stamp_ns: int, accel: float = 0.5) -> tuple[str, bytes, int, int]:
    """A pre-encoded accel message logged 1 ms after its stamp."""
    return ACCEL, wire.encode(AccelSample(stamp_ns, accel)), stamp_ns + 1_000_000, stamp_ns


def _messages(path: Path) -> list[RawMessage]:
    with LogReader(path) as reader:
        assert reader.finished, f"{path} not finished"
        assert not reader.problems
        return list(reader.iter_messages())


def _records(caplog: pytest.LogCaptureFixture, level: int) -> list[str]:
    return [
        r.getMessage() for r in caplog.records if r.name == "navkf.service" and r.levelno == level
    ]


# -- the buffer -----------------------------------------------------------------------------------


@pytest.mark.parametrize("maxsize", [0, -1])
def test_a_buffer_of_less_than_one_item_is_refused(maxsize: int) -> None:
    with pytest.raises(ValueError, match=r"^maxsize must be >= 1$"):
        DropBuffer(maxsize, "full")


def test_a_buffer_of_one_holds_one_item() -> None:
    buffer = DropBuffer(1, "full")
    assert buffer.offer(_raw(1)) is True
    assert buffer.offer(_raw(2)) is False
    assert list(buffer.items) == [_raw(1)]
    assert (buffer.queued, buffer.dropped) == (1, 1)


def test_a_full_buffer_drops_new_items_counted_and_warns_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    buffer = DropBuffer(3, "the buffer is full")
    with caplog.at_level(logging.DEBUG, logger="navkf.service"):
        accepted = [buffer.offer(_raw(i)) for i in range(3)]
        assert _records(caplog, logging.WARNING) == []  # exactly full: nothing dropped yet
        accepted.append(buffer.offer(_raw(3)))
        assert _records(caplog, logging.WARNING) == ["the buffer is full"]  # the first drop
        accepted += [buffer.offer(_raw(i)) for i in range(4, 6)]
    assert accepted == [True, True, True, False, False, False]
    assert list(buffer.items) == [_raw(0), _raw(1), _raw(2)]  # the oldest kept, in order
    assert (buffer.queued, buffer.dropped) == (3, 3)
    assert _records(caplog, logging.WARNING) == ["the buffer is full"]
    # the consumer takes one: there is room for exactly one more, and no second warning
    buffer.items.popleft()
    with caplog.at_level(logging.DEBUG, logger="navkf.service"):
        assert buffer.offer(_raw(6)) is True
        assert buffer.offer(_raw(7)) is False
    assert list(buffer.items) == [_raw(1), _raw(2), _raw(6)]
    assert (buffer.queued, buffer.dropped) == (4, 4)
    assert _records(caplog, logging.WARNING) == ["the buffer is full"]


# -- writing --------------------------------------------------------------------------------------


def test_samples_and_raw_messages_are_written_as_offered(tmp_path: Path) -> None:
    path = tmp_path / "sink.mcap"
    sink = LogSink(LogWriter(path), drain_interval_s=0.01)
    assert sink.paths == [path]
    assert (sink.errors, sink.last_error, sink.finished, sink.stuck) == (0, "", False, False)
    assert sink.offer((AccelSample(10, 0.25), 150)) is True  # a sample: log time given apart
    assert sink.offer(_raw(20, -1.5)) is True  # pre-encoded: log and publish time apart
    assert sink.close(5.0) is True
    assert (sink.errors, sink.last_error, sink.finished, sink.stuck) == (0, "", True, False)
    got = [(m.topic, m.log_time_ns, m.publish_time_ns, m.data) for m in _messages(path)]
    assert got == [
        (ACCEL, 150, 10, wire.encode(AccelSample(10, 0.25))),
        (ACCEL, 1_000_020, 20, wire.encode(AccelSample(20, -1.5))),
    ]
    assert sink.paths == [path]
    assert sink.counters() == {
        "log_queued": 2,
        "log_dropped": 0,
        "log_errors": 0,
        "log_lost": 0,
        "log_messages": 2,
        "log_files": 1,
        "log_bytes": path.stat().st_size,
    }


def test_the_thread_drains_and_flushes_while_the_sink_is_open(tmp_path: Path) -> None:
    """Default drain interval (50 ms): an offered message reaches the writer within 0.6 s,
    and the writer's age flush (here 50 ms) writes its chunk without more messages."""
    path = tmp_path / "open.mcap"
    sink = LogSink(LogWriter(path, flush_interval_s=0.05))
    try:
        sink.offer(_raw(1_000))
        assert until(lambda: not sink.buffer.items, 0.6), "not drained within 0.6 s"
        assert until(lambda: sink.counters()["log_messages"] == 1, 2.0), "chunk not flushed"
        assert sink.counters()["log_bytes"] == path.stat().st_size  # on disk before close
    finally:
        assert sink.close(5.0)
    assert [m.publish_time_ns for m in _messages(path)] == [1_000]


def test_messages_wait_for_the_interval_and_close_writes_them(tmp_path: Path) -> None:
    """A long interval: nothing is taken from the buffer before it; close still drains all."""
    path = tmp_path / "slow.mcap"
    sink = LogSink(LogWriter(path), drain_interval_s=30.0)
    for i in range(3):
        sink.offer(_raw(i * 1_000))
    time.sleep(0.3)
    assert len(sink.buffer.items) == 3
    t0 = time.monotonic()
    assert sink.close(5.0) is True
    assert time.monotonic() - t0 < 2.0  # close wakes the thread: no wait for the interval
    assert [m.publish_time_ns for m in _messages(path)] == [0, 1_000, 2_000]


def test_the_default_buffer_holds_8192_messages(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "full.mcap"
    sink = LogSink(LogWriter(path), drain_interval_s=30.0)  # nothing drained until close
    item = _raw(5)
    with caplog.at_level(logging.WARNING, logger="navkf.service"):
        accepted = [sink.offer(item) for _ in range(8192 + 2)]
    assert accepted == [True] * 8192 + [False, False]
    assert _records(caplog, logging.WARNING) == [FULL_WARNING]
    assert sink.close(10.0) is True
    counters = sink.counters()
    assert (counters["log_queued"], counters["log_dropped"]) == (8192, 2)
    assert counters["log_messages"] == 8192
    assert len(_messages(path)) == 8192


def test_a_size_given_bounds_the_buffer(tmp_path: Path) -> None:
    sink = LogSink(LogWriter(tmp_path / "two.mcap"), 2, drain_interval_s=30.0)
    assert [sink.offer(_raw(i)) for i in range(3)] == [True, True, False]
    assert sink.close(5.0)
    assert sink.counters()["log_messages"] == 2


def test_the_paths_follow_rotation_while_open_and_after_close(tmp_path: Path) -> None:
    base = tmp_path / "rot.mcap"
    writer = LogWriter(base, chunk_size=1, rotate_bytes=1, compression="none")
    sink = LogSink(writer, drain_interval_s=0.01)
    first = list(writer.paths)
    assert sink.paths == first and len(first) == 1
    sink.offer(_raw(1_000))
    sink.offer(_raw(2_000))  # the first chunk closed the file past 1 byte: a second file
    assert until(lambda: len(sink.paths) == 2, 2.0)
    assert sink.paths == writer.paths
    returned = sink.paths
    returned.clear()  # a copy: the sink's list is not the caller's
    assert len(sink.paths) == 2
    assert sink.close(5.0)
    assert sink.paths == writer.paths and len(sink.paths) == 2
    assert [[m.publish_time_ns for m in _messages(p)] for p in sink.paths] == [[1_000], [2_000]]


# -- failures -------------------------------------------------------------------------------------


class _Failing(LogWriter):
    """A writer that raises ``fail[topic]`` when a message of that topic is written."""

    def __init__(self, path: Path, **kwargs: Any) -> None:
        super().__init__(path, **kwargs)
        self.fail: dict[str, BaseException] = {}

    def write_raw(self, topic: str, *args: Any, **kwargs: Any) -> None:
        if topic in self.fail:
            raise self.fail[topic]
        super().write_raw(topic, *args, **kwargs)


def test_write_errors_are_counted_and_reported_once_per_kind(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "errors.mcap"
    writer = _Failing(path)
    writer.fail = {
        "/disk": LogError("errors.mcap: cannot write log: No space left on device"),
        "/format": LogFormatError("errors.mcap: a log problem"),
        "/bug": KeyError("oops"),
        "/other": ValueError("bad value"),
    }
    sink = LogSink(writer, drain_interval_s=0.01)
    with caplog.at_level(logging.DEBUG, logger="navkf.service"):
        for topic in ("/disk", "/disk", "/format"):
            sink.offer((topic, b"{}", 1, 1))
        assert until(lambda: sink.errors == 3)
        # a LogError says what failed itself: its text as it is, without the class name
        assert sink.last_error == "errors.mcap: a log problem"
        sink.offer(("/bug", b"{}", 2, 2))
        assert until(lambda: sink.errors == 4)
        assert sink.last_error == "KeyError: 'oops'"
        sink.offer(("/other", b"{}", 3, 3))
        sink.offer(("/bug", b"{}", 4, 4))
        sink.offer(_raw(5))  # the thread goes on after every failure
        assert sink.close(5.0) is True
    assert sink.errors == 6 and sink.counters()["log_errors"] == 6
    assert sink.last_error == "KeyError: 'oops'"
    assert _records(caplog, logging.ERROR) == [
        "log write failed (counted as log_errors): "
        "errors.mcap: cannot write log: No space left on device",
        "log write failed (counted as log_errors): KeyError: 'oops'",
        "log write failed (counted as log_errors): ValueError: bad value",
    ]
    assert [m.publish_time_ns for m in _messages(path)] == [5]
    # said by the sink's own thread, by its name (a log format with %(threadName)s shows it)
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert {r.threadName for r in errors} == {"navkf-log"}


def test_a_real_writer_error_is_counted_with_its_text(tmp_path: Path) -> None:
    path = tmp_path / "negative.mcap"
    sink = LogSink(LogWriter(path), drain_interval_s=0.01)
    sink.offer((ACCEL, b"{}", -1, 0))  # not a time the file can hold
    sink.offer((AccelSample(7, 1.0), 7))
    assert sink.close(5.0) is True
    assert sink.errors == 1
    assert sink.last_error == (
        f"{path}: log and publish times must be integers in 0..2^64-1 ns, got -1 and 0"
    )
    assert [m.publish_time_ns for m in _messages(path)] == [7]


class _FullDisk(LogWriter):
    """Its disk fills up on demand: every write then fails as a real full disk does."""

    full = False

    def _file_write(self, data: bytes | bytearray) -> None:
        if self.full:
            raise LogError(f"{self.path}: cannot write log: No space left on device")
        super()._file_write(data)


def test_messages_of_a_chunk_the_disk_refused_are_counted_lost(tmp_path: Path) -> None:
    path = tmp_path / "lost.mcap"
    writer = _FullDisk(path, flush_interval_s=0.05, compression="none")
    sink = LogSink(writer, drain_interval_s=0.01)
    for i in range(3):
        sink.offer(_raw(i * 1_000))
    assert until(lambda: sink.counters()["log_messages"] == 3)  # one chunk, flushed by age
    size = path.stat().st_size
    writer.full = True
    sink.offer(_raw(10_000))
    sink.offer(_raw(11_000))
    assert until(lambda: sink.counters()["log_lost"] == 2)  # their chunk: refused, counted
    assert sink.errors == 1
    assert sink.last_error == f"{path}: cannot write log: No space left on device"
    assert sink.close(5.0) is False  # nor can the summary be written
    assert sink.errors == 2 and not sink.finished
    assert sink.counters() == {
        "log_queued": 5,
        "log_dropped": 0,
        "log_errors": 2,
        "log_lost": 2,
        "log_messages": 3,
        "log_files": 1,
        "log_bytes": size,
    }
    assert path.stat().st_size == size


class _BadFlush(LogWriter):
    def maybe_flush(self) -> bool:
        raise RuntimeError("flush bug")


def test_a_failing_age_flush_is_counted_and_the_thread_goes_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "flush.mcap"
    sink = LogSink(_BadFlush(path), drain_interval_s=0.01)
    with caplog.at_level(logging.ERROR, logger="navkf.service"):
        assert until(lambda: sink.errors >= 2), "the periodic flush is not called each round"
        sink.offer(_raw(1))
        assert until(lambda: not sink.buffer.items)
        assert sink.close(5.0) is True
    assert sink.last_error == "RuntimeError: flush bug"
    assert _records(caplog, logging.ERROR) == [
        "log write failed (counted as log_errors): RuntimeError: flush bug"
    ]
    assert [m.publish_time_ns for m in _messages(path)] == [1]


def test_an_exit_in_the_thread_still_finishes_the_log(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """SystemExit is not an Exception: the thread ends, counted, and still closes the file,
    with the files a rotation opened before it."""
    base = tmp_path / "exit.mcap"
    writer = _Failing(base, chunk_size=1, rotate_bytes=1, compression="none")
    writer.fail = {"/exit": SystemExit("bye")}
    sink = LogSink(writer, drain_interval_s=30.0)
    sink.offer(_raw(1_000))
    sink.offer(_raw(2_000))  # opens a second file
    sink.offer(("/exit", b"{}", 3_000, 3_000))
    sink.offer(_raw(4_000))  # never written: the thread has ended
    with caplog.at_level(logging.ERROR, logger="navkf.service"):
        assert sink.close(5.0) is True
    assert sink.finished and not sink.stuck
    assert sink.errors == 1
    assert sink.last_error == "SystemExit: bye"
    assert _records(caplog, logging.ERROR) == [
        "log writer thread ended (counted as log_errors): SystemExit: bye"
    ]
    assert len(writer.paths) == 2 and sink.paths == writer.paths
    assert [[m.publish_time_ns for m in _messages(p)] for p in sink.paths] == [[1_000], [2_000]]


class _CannotFinish(LogWriter):
    def close(self) -> None:
        super().close()
        raise LogError("finish.mcap: cannot finish log: Input/output error")


def test_a_log_that_cannot_be_finished_is_reported(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    sink = LogSink(_CannotFinish(tmp_path / "finish.mcap"), drain_interval_s=0.01)
    sink.offer(_raw(1))
    with caplog.at_level(logging.ERROR, logger="navkf.service"):
        assert sink.close(5.0) is False
    assert not sink.finished and not sink.stuck
    assert sink.errors == 1
    assert sink.last_error == "finish.mcap: cannot finish log: Input/output error"
    assert _records(caplog, logging.ERROR) == [
        "cannot finish the log (counted as log_errors): "
        "finish.mcap: cannot finish log: Input/output error"
    ]


class _Stuck(LogWriter):
    """Its first write hangs until released (a hung disk)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.entered = threading.Event()
        self.release = threading.Event()

    def write_raw(self, *args: Any, **kwargs: Any) -> None:
        self.entered.set()
        self.release.wait(30.0)
        super().write_raw(*args, **kwargs)


@pytest.mark.parametrize(("timeout_s", "text"), [(0.25, "0.25"), (1.0, "1")])
def test_close_gives_a_stuck_thread_the_time_asked_then_says_so(
    tmp_path: Path, timeout_s: float, text: str
) -> None:
    writer = _Stuck(tmp_path / "stuck.mcap")
    sink = LogSink(writer, drain_interval_s=0.01)
    try:
        sink.offer(_raw(1))
        assert writer.entered.wait(5.0)
        t0 = time.monotonic()
        assert sink.close(timeout_s) is False
        waited = time.monotonic() - t0
        assert timeout_s - 0.05 <= waited < timeout_s + 1.0
        assert sink.stuck and not sink.finished
        assert sink.last_error == f"log writer thread still busy after {text} s"
        assert not writer.closed
    finally:
        writer.release.set()
    assert until(lambda: sink.finished)  # the disk came back: the thread finished the file
    assert writer.closed


def test_close_waits_ten_seconds_for_a_stuck_thread_by_default(tmp_path: Path) -> None:
    writer = _Stuck(tmp_path / "stuck10.mcap")
    sink = LogSink(writer, drain_interval_s=0.01)
    try:
        sink.offer(_raw(1))
        assert writer.entered.wait(5.0)
        t0 = time.monotonic()
        assert sink.close() is False
        waited = time.monotonic() - t0
        assert 9.9 <= waited < 11.0
        assert sink.last_error == "log writer thread still busy after 10 s"
    finally:
        writer.release.set()
    assert until(lambda: sink.finished)


HUNG_SCRIPT = """
import sys, threading, time
from pathlib import Path
from navkf.logs import LogWriter
from navkf.service.log_sink import LogSink

class Hung(LogWriter):
    def write_raw(self, *args, **kwargs):
        threading.Event().wait()  # a disk that never comes back

sink = LogSink(Hung(Path(sys.argv[1])), drain_interval_s=0.01)
sink.offer(("/navkf/accel", b"{}", 1, 1))
time.sleep(0.2)
print(sink.close(0.1), sink.stuck, flush=True)
"""


def test_a_writer_hung_for_good_never_keeps_the_process_from_exiting(tmp_path: Path) -> None:
    """close gives up on a writer that never returns, and the process still exits."""
    writer = _Stuck(tmp_path / "here.mcap")
    sink = LogSink(writer, drain_interval_s=0.01)
    try:
        sink.offer(_raw(1))
        assert writer.entered.wait(5.0)
        assert sink.close(0.1) is False and sink.stuck
    finally:
        writer.release.set()
    # the same in a process of its own, whose writer never comes back: it exits all the same
    t0 = time.monotonic()
    done = run_python(HUNG_SCRIPT, str(tmp_path / "hung.mcap"))
    assert (done.returncode, done.stdout) == (0, "False True\n"), done.stderr
    assert time.monotonic() - t0 < 10.0
