"""The driver base class: reader thread, counters, error mapping; the name registry."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

import pytest

from navkf.bus import SampleBus
from navkf.drivers import DRIVERS, driver_class, make_driver
from navkf.drivers.base import Driver
from navkf.errors import ConfigError, DecodeError, DriverError
from navkf.samples import AccelSample, Sample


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
