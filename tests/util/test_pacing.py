"""navkf.util.pacing: arithmetic on a fake clock; real wall time (via a replay) in slow tests."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from navkf.replay import replay_log, resolve_filter
from navkf.sim import SimConfig
from navkf.sim.stream import write_sim_log
from navkf.util.pacing import Pacer


class FakeClock:
    """A monotonic clock that a sleep advances, by more than asked when ``oversleep_ns``."""

    def __init__(self, start_ns: int = 5_000_000_000, oversleep_ns: int = 0) -> None:
        self.now_ns = start_ns
        self.oversleep_ns = oversleep_ns
        self.sleeps: list[float] = []

    def clock(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now_ns += round(seconds * 1e9) + self.oversleep_ns


def test_deadlines_are_absolute_from_the_first_log_time() -> None:
    fake = FakeClock()
    pacer = Pacer(10.0, clock=fake.clock, sleep=fake.sleep)
    log0 = 1_700_000_000_000_000_000  # wall-clock-like log times
    assert pacer.deadline_ns(log0) == 5_000_000_000
    assert pacer.deadline_ns(log0 + 1_000_000_000) == 5_100_000_000  # 1 s of log at 10x
    assert pacer.deadline_ns(log0 + 3_600_000_000_000) == 5_000_000_000 + 360_000_000_000


def test_oversleeping_does_not_accumulate() -> None:
    fake = FakeClock(oversleep_ns=3_000_000)  # every sleep lasts 3 ms too long
    pacer = Pacer(1.0, clock=fake.clock, sleep=fake.sleep)
    for k in range(1001):  # 10 s of 100 Hz log time
        pacer.wait(k * 10_000_000)
    # each wait ends at most one oversleep after its own deadline, never 1000 of them
    assert fake.now_ns - 5_000_000_000 == pytest.approx(10_000_000_000, abs=3_000_000)
    assert pacer.max_late_ns <= 3_000_000
    assert pacer.paced_ns == fake.now_ns - 5_000_000_000


def test_late_samples_do_not_sleep() -> None:
    fake = FakeClock()
    pacer = Pacer(2.0, clock=fake.clock, sleep=fake.sleep)
    pacer.wait(0)
    fake.now_ns += 10_000_000_000  # the consumer stalled for 10 s
    for k in range(1, 11):
        pacer.wait(k * 1_000_000_000)  # deadlines 0.5 .. 5 s: all already past
    assert fake.sleeps == []
    assert pacer.max_late_ns == 9_500_000_000


def test_unpaced_never_sleeps_and_speed_is_validated() -> None:
    fake = FakeClock()
    pacer = Pacer(None, clock=fake.clock, sleep=fake.sleep)
    for k in range(100):
        pacer.wait(k * 1_000_000_000)
    assert not pacer.paced and fake.sleeps == [] and pacer.due_in_ns(10**12) == 0
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="speed"):
            Pacer(bad)


@pytest.mark.slow
@pytest.mark.parametrize(("duration_s", "speed"), [(10.0, 1.0), (60.0, 10.0)])
def test_paced_replay_takes_log_time_over_speed_within_one_percent(
    tmp_path: Path, duration_s: float, speed: float
) -> None:
    """Issue requirement: wall time = log span / speed, ±1 %, on the real monotonic clock.

    The paced part (first to last input) is held to 1 %; the whole
    ``replay_log`` call may add a fixed start-up/finish cost (opening and
    finishing files, < 0.25 s) but is never early. Lateness of single samples
    does not accumulate (fake-clock test above), so one late wake-up on a
    loaded machine only bounds ``max_late_s`` loosely.
    """
    source = tmp_path / "sim.mcap"
    write_sim_log(source, duration_s, SimConfig())
    setup = resolve_filter()  # validating the config is start-up, not replay: keep it out
    started = time.monotonic()
    summary = replay_log(source, tmp_path / "out.mcap", setup=setup, speed=speed)
    elapsed = time.monotonic() - started
    expected = duration_s / speed
    assert summary.log_span_s == pytest.approx(duration_s)
    assert abs(summary.paced_s - expected) <= 0.01 * expected, (summary.paced_s, expected)
    assert expected * 0.99 <= elapsed <= expected * 1.01 + 0.25, (elapsed, expected)
    assert summary.max_late_s < 0.25
