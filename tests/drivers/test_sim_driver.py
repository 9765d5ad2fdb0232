"""The real-time simulator source: same stream as the offline simulator, paced, delayed aids."""

from __future__ import annotations

import itertools
import time

import pytest

from navkf.core.bus import SampleBus
from navkf.core.samples import AccelSample, PositionFix, Sample, Truth
from navkf.drivers import driver_class, make_driver
from navkf.drivers.sim import SimDriver
from navkf.errors import ConfigError
from navkf.sim import SimConfig, Simulator
from navkf.sim.stream import block_samples


def run_to_end(driver: SimDriver, timeout_s: float = 20.0) -> list[tuple[int, Sample]]:
    """Start, collect (monotonic receive ns, sample) until the driver ends."""
    bus = SampleBus(100_000)
    t0 = time.monotonic_ns()
    driver.start(bus)
    out: list[tuple[int, Sample]] = []
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            sample = bus.get(0.05)
            if sample is not None:
                out.append((time.monotonic_ns() - t0, sample))
            elif driver.finished.is_set() and not bus.qsize():
                break
        assert driver.finished.is_set(), "driver did not end in time"
    finally:
        driver.stop()
    return out


def test_registered_as_sim() -> None:
    assert driver_class("sim") is SimDriver


def test_stream_equals_the_offline_simulator_across_blocks() -> None:
    # 1.5 s at 100 Hz = two driver blocks (100 + 50); the oracle draws all 150 at once
    driver = make_driver("sim", source="s", seed=11, aid_rate_hz=2.0, duration_s=1.5, epoch="zero")
    got = [sample for _, sample in run_to_end(driver)]
    config = SimConfig(seed=11, aid_rate_hz=2.0)
    expected = list(block_samples(Simulator(config).generate(150), "s"))
    assert got == expected
    assert sum(isinstance(s, AccelSample) for s in got) == 150
    assert sum(isinstance(s, PositionFix) for s in got) == 3


def test_paced_by_the_clock_never_early() -> None:
    driver = SimDriver(source="sim", duration_s=0.5, epoch="zero")
    received = run_to_end(driver)
    # each sample reaches the bus no earlier than its stamp after start (sim t = 0)
    assert all(recv_ns >= sample.stamp_ns for recv_ns, sample in received)
    assert received[-1][0] >= 490_000_000


def test_wall_epoch_stamps_are_real_time() -> None:
    before = time.time_ns()
    received = run_to_end(SimDriver(source="sim", duration_s=0.2))
    after = time.time_ns()
    accel = [s for _, s in received if isinstance(s, AccelSample)]
    assert before <= accel[0].stamp_ns <= after
    assert {b.stamp_ns - a.stamp_ns for a, b in itertools.pairwise(accel)} == {10_000_000}
    assert accel[-1].stamp_ns <= after


def test_delayed_aid_arrives_after_newer_accel_samples() -> None:
    driver = SimDriver(source="sim", duration_s=0.3, aid_latency_s=0.05, epoch="zero", truth=False)
    stream = [s for _, s in run_to_end(driver)]
    assert not any(isinstance(s, Truth) for s in stream)
    fix_at = next(i for i, s in enumerate(stream) if isinstance(s, PositionFix))
    fix = stream[fix_at]
    assert fix.stamp_ns == 0
    before = [s.stamp_ns for s in stream[:fix_at]]
    assert before == [k * 10_000_000 for k in range(5)]  # accel 0..40 ms came first


def test_runs_forever_until_stopped() -> None:
    driver = SimDriver(source="sim")
    bus = SampleBus(10_000)
    driver.start(bus)
    try:
        deadline = time.monotonic() + 10
        while bus.qsize() < 20 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert bus.qsize() >= 20
    finally:
        driver.stop(timeout_s=2.0)
    assert driver.finished.is_set()
    assert driver.counters["decoded"] == driver.counters["received"] >= 20


def test_bad_options_report_every_problem() -> None:
    with pytest.raises(ConfigError) as info:
        SimDriver(source="a", seed="x", colour="red", epoch="mars")
    problems = info.value.problems
    assert len(problems) == 3, problems
    assert any(p.startswith("sources.a.seed: expected an integer") for p in problems)
    assert any(p.startswith("sources.a.colour: unknown key") for p in problems)
    assert any(p.startswith("sources.a.epoch:") for p in problems)
    with pytest.raises(ConfigError, match="must divide"):
        SimDriver(aid_rate_hz=3.0)
    with pytest.raises(ConfigError, match="duration_s: must be > 0"):
        SimDriver(duration_s=0)
    with pytest.raises(ConfigError, match="profile"):
        SimDriver(profile="teleport")
