"""The ``mcap`` driver's poll/close contract and its pacing, on hand-written MCAP logs.

The pacing checks run the driver's own :class:`~navkf.util.pacing.Pacer` on a fake monotonic
clock (the pacer's injectable ``clock``/``sleep``), so each release time is exact; one
check runs on the real clock, bounded on both sides.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from navkf.core.bus import SampleBus
from navkf.core.samples import AccelSample, Sample, Truth
from navkf.drivers import make_driver, mcap_source
from navkf.drivers.mcap_source import McapDriver
from navkf.errors import DriverError
from navkf.logs import LogWriter
from navkf.util.pacing import Pacer


def accel_log(path: Path, stamps_ns: list[int], bad: frozenset[int] = frozenset()) -> Path:
    """One accelerometer sample per stamp (log time = stamp); indices in ``bad`` undecodable."""
    with LogWriter(path) as writer:
        for k, stamp in enumerate(stamps_ns):
            if k in bad:
                writer.write_raw("/navkf/accel", b"[1, 2]", stamp, stamp)
            else:
                writer.write(AccelSample(stamp, 0.01 * k, "t"))
    return path


def driver(path: Path, **options: object) -> McapDriver:
    made = make_driver("mcap", source="log", path=str(path), **options)
    assert isinstance(made, McapDriver)
    return made


class FakeClock:
    """Monotonic nanoseconds that move only when the driver sleeps (by exactly that long)."""

    def __init__(self) -> None:
        self.now_ns = 1_000_000_000_000
        self.sleeps_s: list[float] = []

    def clock(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.sleeps_s.append(seconds)
        self.now_ns += round(seconds * 1e9)


@pytest.fixture
def fake_clock(monkeypatch: pytest.MonkeyPatch) -> FakeClock:
    fake = FakeClock()

    def pacer(speed: float | None = 1.0) -> Pacer:
        return Pacer(speed, clock=fake.clock, sleep=fake.sleep)

    monkeypatch.setattr(mcap_source, "Pacer", pacer)
    return fake


def test_poll_says_exhausted_before_open_after_the_end_and_after_close(tmp_path: Path) -> None:
    path = accel_log(tmp_path / "a.mcap", [k * 1_000_000 for k in range(3)])
    d = driver(path, speed=0.0)
    assert d.poll() is None  # not opened: nothing to read, no error
    d.open()
    got = d.poll()
    assert got is not None and [s.stamp_ns for s in got] == [0, 1_000_000, 2_000_000]
    assert d.poll() is None and d.poll() is None  # the end stays the end
    d.close()
    assert d.poll() is None
    d2 = driver(path, speed=0.0)
    d2.open()
    d2.close()  # closed before the end
    assert d2.poll() is None
    assert d2.counters["received"] == 0


def test_unpaced_poll_returns_at_most_one_batch(tmp_path: Path) -> None:
    n = 2 * McapDriver.batch + 88
    path = accel_log(tmp_path / "a.mcap", [k * 1_000 for k in range(n)])
    d = driver(path, speed=0.0)
    d.open()
    sizes = []
    stamps: list[int] = []
    while (got := d.poll()) is not None:
        sizes.append(len(got))
        stamps += [s.stamp_ns for s in got]
        assert len(sizes) <= 4
    d.close()
    assert McapDriver.batch == 256
    assert sizes == [256, 256, 88]
    assert stamps == [k * 1_000 for k in range(n)]
    assert d.counters["received"] == n


def test_rejected_counts_every_undecodable_message_once(tmp_path: Path) -> None:
    path = accel_log(tmp_path / "a.mcap", list(range(20)), bad=frozenset({2, 5, 11}))
    d = driver(path, speed=0.0)
    bus = SampleBus(maxsize=1000)
    d.start(bus)
    assert d.finished.wait(30.0)
    d.stop()
    d.stop()  # a second stop (close) is harmless and counts nothing again
    bus.close()
    stats = d.stats()
    assert stats["rejected"] == 3 and stats["rejected_by_reason"] == {"decode_error": 3}
    assert stats["received"] == stats["decoded"] == 17
    assert [s.stamp_ns for s in bus.drain(timeout_s=0.01)] == [
        k for k in range(20) if k not in {2, 5, 11}
    ]


def test_a_driver_whose_open_failed_closes_cleanly(tmp_path: Path) -> None:
    path = tmp_path / "truth_only.mcap"
    with LogWriter(path) as writer:
        writer.write(Truth(0, 0.0, 0.0, 0.0, 0.0))
    d = driver(path)
    with pytest.raises(DriverError, match=r"mcap driver 'log': .*found: /navkf/truth"):
        d.open()
    d.close()
    d.close()
    d.stop()  # what the daemon does with a source that failed to start
    assert d.poll() is None
    assert d.stats() == {}


def test_paced_samples_are_released_at_their_deadline_exactly(
    tmp_path: Path, fake_clock: FakeClock
) -> None:
    # log times: 0, 10 ms, 10 ms + 1 ns, 400 ms (a gap longer than max_wait_s), 400.5 ms
    stamps = [0, 10_000_000, 10_000_001, 400_000_000, 400_500_000]
    path = accel_log(tmp_path / "a.mcap", stamps)
    speed = 2.0
    d = driver(path, speed=speed)
    d.open()
    start = fake_clock.now_ns
    released: dict[int, int] = {}
    polls = 0
    while (got := d.poll()) is not None:
        polls += 1
        assert polls < 100
        for s in got:
            released[s.stamp_ns] = fake_clock.now_ns
        if not got:  # it waited (at most max_wait_s): poll again
            continue
        # one nanosecond before the next deadline: not due yet, whatever the rounding
        nxt = next((t for t in stamps if t not in released), None)
        if nxt is not None:
            due = start + round(nxt / speed)
            if due - fake_clock.now_ns > 1:
                fake_clock.now_ns = due - 1
    d.close()
    assert list(released) == stamps
    for stamp, at in released.items():
        assert at == start + round(stamp / speed), stamp  # not before, not after
    # each sleep is the time left to the deadline, never more than max_wait_s
    assert fake_clock.sleeps_s and max(fake_clock.sleeps_s) <= McapDriver.max_wait_s
    assert min(fake_clock.sleeps_s) == pytest.approx(1e-9)


def test_poll_returns_within_max_wait_when_the_next_sample_is_far(
    tmp_path: Path, fake_clock: FakeClock
) -> None:
    path = accel_log(tmp_path / "a.mcap", [0, 3_000_000_000])  # 3 s apart, at 1x
    d = driver(path, speed=1.0)
    d.open()
    first = d.poll()
    assert first is not None and [s.stamp_ns for s in first] == [0]
    waits = 0
    while True:
        before = fake_clock.now_ns
        got = d.poll()
        assert got is not None
        assert fake_clock.now_ns - before <= round(McapDriver.max_wait_s * 1e9)  # one short wait
        if got:
            break
        waits += 1
        assert waits < 100
    assert [s.stamp_ns for s in got] == [3_000_000_000]
    assert waits == 60  # 3 s in 50 ms waits, then the next poll releases it
    assert d.poll() is None
    d.close()


def test_stop_is_prompt_while_the_next_sample_is_seconds_away(tmp_path: Path) -> None:
    path = accel_log(tmp_path / "a.mcap", [0, 5_000_000_000])
    d = driver(path, speed=1.0)
    bus = SampleBus()
    d.start(bus)
    got: list[Sample] = []
    deadline = time.monotonic() + 10.0
    while not got and time.monotonic() < deadline:
        item = bus.get(0.05)
        if item is not None:
            got.append(item)
    assert [s.stamp_ns for s in got] == [0]
    started = time.monotonic()
    d.stop(timeout_s=2.0)
    took = time.monotonic() - started
    assert 0.0 <= took < 1.0  # max_wait_s is 0.05 s: not the 5 s to the next sample
    assert not any(t.name == "navkf-log" and t.is_alive() for t in threading.enumerate())
    assert d.counters["received"] == 1


def test_paced_playback_on_the_real_clock_is_neither_early_nor_late(tmp_path: Path) -> None:
    # 40 samples 10 ms apart at 1x: the last is due 0.39 s after the first
    path = accel_log(tmp_path / "a.mcap", [k * 10_000_000 for k in range(40)])
    d = driver(path, speed=1.0)
    bus = SampleBus()
    started = time.monotonic()
    d.start(bus)
    assert d.finished.wait(10.0)
    elapsed = time.monotonic() - started
    d.stop()
    bus.close()
    assert len(list(bus.drain(timeout_s=0.01))) == 40
    # each wait is the time left (not max_wait_s each time: 40 × 50 ms = 2 s)
    assert 0.39 <= elapsed < 1.2
