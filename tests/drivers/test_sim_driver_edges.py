"""The real-time simulator source on a fake clock: when each sample is pushed, when blocks are
drawn, the epoch, the options it passes on and the ones it refuses."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from typing import Any

import pytest

import navkf.drivers.sim as sim_module
from navkf.core.samples import AccelSample, PositionFix, Sample, Truth
from navkf.drivers.sim import SimDriver, SimOptions
from navkf.errors import ConfigError
from navkf.estimator.model import AccelErrorModel
from navkf.sim import SimConfig, Simulator
from navkf.sim.stream import block_samples

_MONO0 = 7_000_000_123  # the monotonic clock does not start at 0
_WALL0 = 1_800_000_000_000_000_000


class FakeClock:
    """``time`` as the driver uses it: sleeping advances both clocks by exactly that long."""

    def __init__(self) -> None:
        self.mono = _MONO0
        self.sleeps: list[float] = []

    def monotonic_ns(self) -> int:
        return self.mono

    def time_ns(self) -> int:
        return _WALL0 + (self.mono - _MONO0)

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0
        self.sleeps.append(seconds)
        self.mono += round(seconds * 1e9)

    @property
    def elapsed(self) -> int:
        return self.mono - _MONO0


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> FakeClock:
    fake = FakeClock()
    monkeypatch.setattr(sim_module, "time", fake)
    return fake


@pytest.fixture
def draws(monkeypatch: pytest.MonkeyPatch, clock: FakeClock) -> list[tuple[int, int]]:
    """(samples drawn, clock ns since start) of every block the simulator draws."""
    out: list[tuple[int, int]] = []
    generate = Simulator.generate

    def spy(self: Simulator, n: int) -> Any:
        out.append((n, clock.elapsed))
        return generate(self, n)

    monkeypatch.setattr(Simulator, "generate", spy)
    return out


def polls(driver: SimDriver, clock: FakeClock, limit: int = 100_000) -> Iterator[list[Sample]]:
    """What each poll returns (open first, as the driver's thread does) until it ends."""
    driver.open()
    for _ in range(limit):
        got = driver.poll()
        if got is None:
            return
        yield list(got)
    raise AssertionError("the driver did not end")


def offline(config: SimConfig, n: int, source: str) -> list[AccelSample | PositionFix | Truth]:
    return list(block_samples(Simulator(config).generate(n), source))


SimSample = AccelSample | PositionFix | Truth


def due_order(samples: Sequence[SimSample], latency_ns: int) -> list[tuple[int, SimSample]]:
    """(due ns, sample) in push order: by due time, ties in the simulator's order."""
    due = [
        (s.stamp_ns + (latency_ns if isinstance(s, PositionFix) else 0), i, s)
        for i, s in enumerate(samples)
    ]
    return [(d, s) for d, _, s in sorted(due)]


def test_every_sample_is_pushed_exactly_when_it_is_due(clock: FakeClock) -> None:
    driver = SimDriver(source="s", duration_s=0.25, aid_rate_hz=20.0, epoch="zero")
    pushed: list[tuple[int, Sample]] = []
    empty = 0
    for got in polls(driver, clock):
        empty += not got
        pushed += [(clock.elapsed, s) for s in got]
    expected = due_order(offline(SimConfig(aid_rate_hz=20.0), 25, "s"), 0)
    assert pushed == expected  # at its stamp to the ns, not before, not after
    assert empty == 0  # 10 ms apart: each poll sleeps once, never past a due sample
    assert driver.counters["received"] == len(expected) == 25 + 5 + 25
    assert all(0 < s <= 0.010 for s in clock.sleeps)


def test_a_poll_waits_at_most_50_ms_and_returns_an_empty_batch_until_due(
    clock: FakeClock,
) -> None:
    # 1 Hz: the second sample is due 1 s after the first; stop() must not wait that long
    driver = SimDriver(rate_hz=1.0, duration_s=3.0, epoch="zero", truth=False)
    batches = list(polls(driver, clock))
    assert clock.elapsed == 2_000_000_000  # sample 2 (t = 2 s) was the last one
    assert all(0 < s <= 0.050 for s in clock.sleeps)
    assert sum(clock.sleeps) == pytest.approx(2.0)
    assert len(clock.sleeps) == len(batches) - 1  # one sleep per poll after the first
    filled = [b for b in batches if b]
    assert [[type(s) for s in b] for b in filled] == [[AccelSample, PositionFix]] * 3
    assert [b[0].stamp_ns for b in filled] == [0, 1_000_000_000, 2_000_000_000]
    assert len(batches) == 3 + 2 * 19  # 19 empty polls of 50 ms, the 20th brings the sample
    assert driver.counters["received"] == 6


def test_a_delayed_aid_waits_behind_newer_accel_samples_across_blocks(clock: FakeClock) -> None:
    # a 1.5 s delay: the aid of t = 0 is due after samples of the next two blocks
    driver = SimDriver(source="g", duration_s=3.0, aid_latency_s=1.5, epoch="zero", truth=False)
    pushed = [(clock.elapsed, s) for got in polls(driver, clock) for s in got]
    stream = [s for s in offline(SimConfig(), 300, "g") if not isinstance(s, Truth)]
    assert pushed == due_order(stream, 1_500_000_000)
    fixes = [(t, s.stamp_ns) for t, s in pushed if isinstance(s, PositionFix)]
    assert fixes == [
        (1_500_000_000, 0),
        (2_500_000_000, 1_000_000_000),
        (3_500_000_000, 2_000_000_000),
    ]
    assert sum(isinstance(s, AccelSample) for _, s in pushed) == 300


def test_samples_of_later_blocks_due_before_a_queued_aid_come_first(clock: FakeClock) -> None:
    # 1 Hz, blocks of one sample, aids 2.5 s late: with only aids queued, the next blocks must be
    # drawn to find the accel samples due before them
    driver = SimDriver(
        rate_hz=1.0, duration_s=4.0, aid_latency_s=2.5, epoch="zero", truth=False, source="l"
    )
    pushed = [(clock.elapsed, type(s), s.stamp_ns) for got in polls(driver, clock) for s in got]
    s = 1_000_000_000
    assert pushed == [
        (0, AccelSample, 0),
        (s, AccelSample, s),
        (2 * s, AccelSample, 2 * s),
        (2 * s + s // 2, PositionFix, 0),
        (3 * s, AccelSample, 3 * s),
        (3 * s + s // 2, PositionFix, s),
        (4 * s + s // 2, PositionFix, 2 * s),
        (5 * s + s // 2, PositionFix, 3 * s),
    ]


def test_a_block_due_with_a_queued_aid_is_drawn_before_that_time(
    clock: FakeClock, monkeypatch: pytest.MonkeyPatch
) -> None:
    # drawing a block takes 1 ms here; an aid 1 s late is due with the next block's sample,
    # which must be drawn before then and pushed on time with it, not drawn after the aid
    generate = Simulator.generate

    def slow(self: Simulator, n: int) -> Any:
        clock.mono += 1_000_000
        return generate(self, n)

    monkeypatch.setattr(Simulator, "generate", slow)
    driver = SimDriver(rate_hz=1.0, duration_s=3.0, aid_latency_s=1.0, epoch="zero", truth=False)
    pushed = [(clock.elapsed, type(s), s.stamp_ns) for got in polls(driver, clock) for s in got]
    s = 1_000_000_000
    assert pushed == [
        (1_000_000, AccelSample, 0),  # the first block: nothing could be drawn before it
        (s, PositionFix, 0),
        (s, AccelSample, s),
        (2 * s, PositionFix, s),
        (2 * s, AccelSample, 2 * s),
        (3 * s, PositionFix, 2 * s),
    ]


def test_blocks_of_one_second_are_drawn_half_a_period_before_a_sample_is_due(
    clock: FakeClock, draws: list[tuple[int, int]]
) -> None:
    driver = SimDriver(duration_s=2.5, epoch="zero")
    pushed_at = sorted({clock.elapsed for got in polls(driver, clock) if got})
    assert pushed_at == [k * 10_000_000 for k in range(250)]
    assert [n for n, _ in draws] == [100, 100, 50]  # 2.5 s at 100 Hz, never more
    assert draws[0][1] == 0
    for _, at in draws[1:]:
        # drawn while idle: 5 ms after a push, 5 ms before the next, well before the queue ends
        assert at % 10_000_000 == 5_000_000
    assert 0 < draws[1][1] < 1_000_000_000 - 10_000_000
    assert 1_000_000_000 < draws[2][1] < 2_000_000_000 - 10_000_000


def test_a_block_is_one_sample_at_1_hz(clock: FakeClock, draws: list[tuple[int, int]]) -> None:
    driver = SimDriver(rate_hz=1.0, duration_s=3.0, epoch="zero", truth=False)
    assert sum(len(got) for got in polls(driver, clock)) == 6
    assert [n for n, _ in draws] == [1, 1, 1]
    # nothing can be drawn ahead: each second's sample is drawn once the previous is pushed
    assert [at for _, at in draws] == [0, 0, 1_000_000_000]


def test_the_wall_epoch_shifts_stamps_but_not_when_they_are_pushed(clock: FakeClock) -> None:
    driver = SimDriver(source="w", duration_s=0.1, aid_latency_s=0.02, aid_rate_hz=50.0)
    clock.mono += 3_000_000_000  # opened 3 s after the fake clocks' origin
    pushed = [(clock.elapsed, s) for got in polls(driver, clock) for s in got]
    epoch = _WALL0 + 3_000_000_000
    expected = [
        (d + 3_000_000_000, s._replace(stamp_ns=s.stamp_ns + epoch))
        for d, s in due_order(offline(SimConfig(aid_rate_hz=50.0), 10, "w"), 20_000_000)
    ]
    assert pushed == expected
    assert [type(s) for _, s in pushed[:4]] == [AccelSample, Truth, AccelSample, Truth]


def test_the_zero_epoch_keeps_the_simulator_time(clock: FakeClock) -> None:
    clock.mono += 3_000_000_000
    driver = SimDriver(source="z", duration_s=0.05, epoch="zero")
    pushed = [s for got in polls(driver, clock) for s in got]
    assert pushed == offline(SimConfig(), 5, "z")


def test_without_truth_only_accel_and_aids_are_pushed(clock: FakeClock) -> None:
    driver = SimDriver(source="t", duration_s=0.2, aid_rate_hz=10.0, epoch="zero", truth=False)
    pushed = [s for got in polls(driver, clock) for s in got]
    expected = [
        s for s in offline(SimConfig(aid_rate_hz=10.0), 20, "t") if not isinstance(s, Truth)
    ]
    assert pushed == expected
    assert len(expected) == 20 + 2


@pytest.mark.parametrize("until", [{}, {"duration_s": math.inf}])
def test_without_a_duration_it_runs_on(
    clock: FakeClock, draws: list[tuple[int, int]], until: dict[str, float]
) -> None:
    driver = SimDriver(source="f", epoch="zero", truth=False, **until)
    driver.open()
    pushed: list[Sample] = []
    while clock.elapsed < 3_500_000_000:
        got = driver.poll()
        assert got is not None
        pushed += got
    assert [n for n, _ in draws] == [100] * 4  # blocks of 1 s, one drawn ahead
    assert pushed == [s for s in offline(SimConfig(), 351, "f") if not isinstance(s, Truth)]


def test_the_stream_follows_every_scenario_option(clock: FakeClock) -> None:
    options: dict[str, Any] = {
        "profile": "start_stop",
        "seed": 1234,
        "rate_hz": 50.0,
        "aid_rate_hz": 5.0,
        "position_std_m": 0.75,
        "vrw_mg_per_rthz": 3.0,
        "bias_instability_mg": 11.0,
        "bias_tau_s": 2.0,
    }
    driver = SimDriver(source="o", duration_s=0.5, epoch="zero", **options)
    config = SimConfig(
        profile="start_stop",
        seed=1234,
        rate_hz=50.0,
        aid_rate_hz=5.0,
        position_std_m=0.75,
        accel=AccelErrorModel.from_datasheet(3.0, 11.0, 2.0),
    )
    assert driver.sim_config == config
    pushed = [s for got in polls(driver, clock) for s in got]
    assert pushed == offline(config, 25, "o")
    assert clock.elapsed == 24 * 20_000_000
    fixes = [s for s in pushed if isinstance(s, PositionFix)]
    assert [f.stamp_ns for f in fixes] == [0, 200_000_000, 400_000_000]
    assert {f.std_m for f in fixes} == {0.75}


def test_effective_options_are_every_option_with_its_value() -> None:
    defaults = {
        "profile": "sinusoid",
        "seed": 0,
        "rate_hz": 100.0,
        "aid_rate_hz": 1.0,
        "position_std_m": 2.5,
        "vrw_mg_per_rthz": 1.0,
        "bias_instability_mg": 7.0,
        "bias_tau_s": 6.0,
        "aid_latency_s": 0.0,
        "epoch": "wall",
        "truth": True,
    }
    assert SimDriver().effective_options() == defaults
    assert {f.name for f in dataclasses.fields(SimOptions)} == {*defaults, "duration_s"}
    got = SimDriver(seed=5, duration_s=2.0, truth=False).effective_options()
    assert got == {**defaults, "seed": 5, "duration_s": 2.0, "truth": False}


def test_a_scenario_the_simulator_refuses_is_one_problem_named_by_source() -> None:
    with pytest.raises(ConfigError) as info:
        SimDriver(source="nav", aid_rate_hz=3.0)
    assert info.value.problems == ["sources.nav: aid_rate_hz (3) must divide rate_hz (100)"]


def test_an_unknown_key_alone_is_refused() -> None:
    # build() still makes the options from the known keys: the unknown one must refuse them
    with pytest.raises(ConfigError) as info:
        SimDriver(colour="red")
    assert len(info.value.problems) == 1
    assert info.value.problems[0].startswith("sources.sim.colour: unknown key (known: ")


def test_the_source_names_the_samples_and_defaults_to_sim(clock: FakeClock) -> None:
    named = [s for got in polls(SimDriver(source="imu", duration_s=0.01), clock) for s in got]
    assert [s.source for s in named if isinstance(s, AccelSample)] == ["imu"]
    plain = [s for got in polls(SimDriver(duration_s=0.01), clock) for s in got]
    assert [s.source for s in plain if isinstance(s, (AccelSample, PositionFix))] == ["sim", "sim"]
