"""The driver base class: reader thread, counters, error mapping; the name registry."""

from __future__ import annotations

import itertools
import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from pathlib import Path

import pytest

import navkf
from navkf.core.bus import SampleBus
from navkf.core.samples import AccelSample, Sample
from navkf.drivers import DRIVERS, driver_class, make_driver
from navkf.drivers.base import Driver
from navkf.errors import ConfigError, DecodeError, DriverError


class ScriptedDriver(Driver):
    """Plays a script of frames: a number is a sample, 'bad' a decode error, 'io' an I/O error."""

    name = "scripted"
    idle_sleep_s = 0.0

    def __init__(self, script: list[object], source: str | None = None) -> None:
        super().__init__(source=source)
        self.script = list(script)
        self.closed = False

    def poll(self) -> Iterable[Sample] | None:
        if not self.script:
            return None
        frame = self.script.pop(0)
        self.counters["received"] += 1
        if frame == "bad":
            # a message that differs per frame: counted by its reason, one key, not N
            raise DecodeError(
                f"checksum mismatch in frame {self.counters['received']}", reason="bad_crc"
            )
        if frame == "io":
            raise DriverError("link down")
        assert isinstance(frame, int)
        return [AccelSample(frame, float(frame), self.source)]

    def close(self) -> None:
        self.closed = True


def _run(driver: Driver, bus: SampleBus) -> None:
    driver.start(bus)
    assert driver.finished.wait(5.0), "the reader thread did not end"
    driver.stop()


def test_counts_every_frame_and_keeps_going_after_bad_ones() -> None:
    bus = SampleBus(16)
    driver = ScriptedDriver([1, "bad", 2, "io", 3, "bad"], source="imu0")
    _run(driver, bus)
    samples = list(iter(lambda: bus.get(0.01), None))
    assert [s.stamp_ns for s in samples] == [1, 2, 3]
    assert all(s.source == "imu0" for s in samples)
    stats = driver.stats()
    assert stats["received"] == 6
    assert stats["decoded"] == 3
    assert stats["rejected"] == 2
    assert stats["rejected_by_reason"] == {"bad_crc": 2}
    assert stats["errors"] == 1
    assert stats["last_error"] == "link down"
    assert driver.closed


def test_a_full_bus_is_counted_as_dropped_by_the_driver() -> None:
    bus = SampleBus(2)
    driver = ScriptedDriver([1, 2, 3, 4])
    _run(driver, bus)
    assert driver.counters["decoded"] == 2
    assert driver.counters["dropped"] == 2
    assert bus.dropped == 2


def test_stop_ends_an_endless_source_promptly() -> None:
    class Endless(ScriptedDriver):
        def poll(self) -> Iterable[Sample] | None:
            time.sleep(0.001)
            return []

    driver = Endless([])
    driver.start(SampleBus(4))
    start = time.monotonic()
    driver.stop(timeout_s=2.0)
    assert time.monotonic() - start < 1.0
    assert driver.finished.is_set()


def test_starting_twice_is_an_error() -> None:
    driver = ScriptedDriver([])
    driver.start(SampleBus(4))
    with pytest.raises(DriverError, match="already started"):
        driver.start(SampleBus(4))
    driver.stop()


def test_registry_imports_drivers_by_name_and_names_the_known_ones() -> None:
    assert {"sim", "mcap"} <= set(DRIVERS)
    for name in DRIVERS:
        cls = driver_class(name)
        assert issubclass(cls, Driver)
        assert cls.name == name
    with pytest.raises(ConfigError, match=r"unknown driver 'mavlnk' \(known: .*sim"):
        make_driver("mavlnk")


def test_a_crashing_poll_ends_the_source_with_the_reason() -> None:
    class Buggy(ScriptedDriver):
        def poll(self) -> Iterable[Sample] | None:
            raise ZeroDivisionError("division by zero")

    driver = Buggy([])
    _run(driver, SampleBus(4))
    assert driver.counters["errors"] == 1
    assert driver.last_error == "ZeroDivisionError: division by zero"


def test_stop_reports_a_reader_thread_that_does_not_end() -> None:
    release = threading.Event()

    class Stuck(ScriptedDriver):
        def poll(self) -> Iterable[Sample] | None:
            release.wait(5.0)
            return None

    driver = Stuck([])
    driver.start(SampleBus(4))
    try:
        with pytest.raises(DriverError, match="did not end"):
            driver.stop(timeout_s=0.05)
        assert driver.closed, "the source is closed even so"
    finally:
        release.set()
    assert driver.finished.wait(5.0)


def test_start_opens_the_source_and_a_failed_open_starts_nothing() -> None:
    class Opening(ScriptedDriver):
        opened = 0
        fail = True

        def open(self) -> None:
            self.opened += 1
            if self.fail:
                raise DriverError("no such device")

    driver = Opening([1])
    with pytest.raises(DriverError, match="no such device"):
        driver.start(SampleBus(4))
    assert driver.opened == 1 and not driver.finished.is_set()
    driver.fail = False  # the link is back: the same driver can start now
    bus = SampleBus(4)
    _run(driver, bus)
    assert driver.opened == 2 and bus.get(0.01) is not None


def test_stopping_says_whether_stop_was_asked() -> None:
    driver = ScriptedDriver([])
    assert not driver.stopping
    driver.start(SampleBus(4))
    driver.stop()
    assert driver.stopping


def test_an_io_error_backs_off_before_polling_again() -> None:
    """A dead link must not be polled in a busy loop (0.1 s between attempts)."""
    polled: list[float] = []

    class Flaky(ScriptedDriver):
        def poll(self) -> Iterable[Sample] | None:
            polled.append(time.monotonic())
            return super().poll()

    driver = Flaky(["io", "io", "io", "io", 1])
    bus = SampleBus(4)
    _run(driver, bus)
    gaps = sorted(b - a for a, b in itertools.pairwise(polled[:5]))
    assert gaps[0] >= 0.1
    assert gaps[len(gaps) // 2] < 0.19  # the median: a loaded machine may stretch one
    assert driver.counters["errors"] == 4 and bus.get(0.01) is not None


def test_an_idle_source_sleeps_between_polls_and_a_busy_one_does_not() -> None:
    class Idle(ScriptedDriver):
        idle_sleep_s = 0.01
        polls = 0

        def poll(self) -> Iterable[Sample] | None:
            self.polls += 1
            return []

    idle = Idle([])
    idle.start(SampleBus(4))
    time.sleep(0.2)
    idle.stop()
    assert 2 <= idle.polls <= 21  # one poll per idle_sleep_s at most, not a spin

    class Busy(ScriptedDriver):
        idle_sleep_s = 0.05

    busy = Busy(list(range(20)))
    bus = SampleBus(32)
    start = time.monotonic()
    _run(busy, bus)
    assert time.monotonic() - start < 0.5  # 20 productive polls: no idle sleep after any
    assert busy.counters["decoded"] == 20


def test_a_crashing_poll_is_logged_with_its_source(caplog: pytest.LogCaptureFixture) -> None:
    class Buggy(ScriptedDriver):
        def poll(self) -> Iterable[Sample] | None:
            raise KeyError("frame")

    with caplog.at_level(logging.ERROR, logger="navkf.drivers"):
        _run(Buggy([], source="gps1"), SampleBus(4))
    records = [r for r in caplog.records if r.name == "navkf.drivers"]
    assert len(records) == 1
    assert records[0].getMessage() == "source gps1 failed and has ended"
    assert records[0].exc_info is not None and records[0].exc_info[0] is KeyError


def test_stats_of_a_clean_source_carry_only_its_counters() -> None:
    driver = ScriptedDriver([1, 2])
    _run(driver, SampleBus(4))
    assert driver.stats() == {"received": 2, "decoded": 2}
    assert driver.take_events() == []


def test_stop_waits_two_seconds_by_default_for_a_stuck_reader() -> None:
    release = threading.Event()

    class Stuck(ScriptedDriver):
        def poll(self) -> Iterable[Sample] | None:
            release.wait(10.0)
            return None

    driver = Stuck([])
    driver.start(SampleBus(4))
    start = time.monotonic()
    try:
        with pytest.raises(DriverError, match="did not end in 2 s"):
            driver.stop()
        assert 1.9 <= time.monotonic() - start < 3.5
    finally:
        release.set()
    assert driver.finished.wait(5.0)


def test_a_stuck_reader_thread_does_not_keep_the_process_alive() -> None:
    """The reader is a daemon thread: a source stuck in I/O cannot block the exit."""
    code = """
import threading
from navkf.core.bus import SampleBus
from navkf.drivers.base import Driver
class Stuck(Driver):
    def poll(self):
        threading.Event().wait(60)
Stuck().start(SampleBus(4))
print("started", flush=True)
"""
    start = time.monotonic()
    # the child imports the navkf this test runs (a scratch copy too), not whichever is installed
    env = {**os.environ, "PYTHONPATH": str(Path(navkf.__file__).parents[1])}
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=10,
        check=False,
        env=env,
    )
    assert proc.returncode == 0 and proc.stdout == "started\n", proc.stderr
    assert time.monotonic() - start < 10


def test_a_crash_after_good_frames_ends_the_source_there() -> None:
    """Nothing more is read or re-emitted once poll has crashed."""

    class CrashesOnce(ScriptedDriver):
        def poll(self) -> Iterable[Sample] | None:
            if self.script and self.script[0] == "crash":
                self.script.pop(0)
                raise ZeroDivisionError("division by zero")
            return super().poll()

    bus = SampleBus(8)
    driver = CrashesOnce([1, "crash", 2])
    _run(driver, bus)
    assert [s.stamp_ns for s in iter(lambda: bus.get(0.01), None)] == [1]
    assert driver.script == [2], "the source was polled after it crashed"
    assert driver.counters["errors"] == 1 and driver.counters["decoded"] == 1


def test_stop_before_start_just_closes() -> None:
    driver = ScriptedDriver([1])
    driver.stop()
    assert driver.closed and driver.stopping and not driver.finished.is_set()


def test_an_exhausted_source_ends_its_thread_cleanly(monkeypatch: pytest.MonkeyPatch) -> None:
    """End of source is not an error: nothing escapes the reader thread."""
    escaped: list[type[BaseException] | None] = []
    monkeypatch.setattr(threading, "excepthook", lambda args: escaped.append(args.exc_type))
    for script in ([], [1, 2]):
        driver = ScriptedDriver(list(script))
        _run(driver, SampleBus(4))
        assert driver.counters["decoded"] == len(script) and driver.last_error == ""
        assert driver._thread is not None and not driver._thread.is_alive()
    assert escaped == []


def test_the_reader_thread_is_a_daemon_named_after_its_source() -> None:
    """`navkf-<source>` is what a thread dump (py-spy, faulthandler) shows for each source."""
    seen: list[tuple[str, bool]] = []

    class Reporting(ScriptedDriver):
        def poll(self) -> Iterable[Sample] | None:
            thread = threading.current_thread()
            seen.append((thread.name, thread.daemon))
            return super().poll()

    _run(Reporting([1], source="fc"), SampleBus(4))
    assert seen and set(seen) == {("navkf-fc", True)}


def test_a_crash_after_io_errors_counts_each_of_them() -> None:
    class IoThenCrash(ScriptedDriver):
        def poll(self) -> Iterable[Sample] | None:
            if self.script == ["crash"]:
                raise KeyError("boom")
            return super().poll()

    driver = IoThenCrash(["io", "crash"])
    _run(driver, SampleBus(4))
    assert driver.counters["errors"] == 2
    assert driver.stats()["last_error"] == "KeyError: 'boom'"
