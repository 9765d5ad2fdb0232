"""Resampler: delta-velocity conservation, grid steps, pass-through, real PX4 250 Hz timestamps."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from navkf.estimator.resample import Resampler

PERIOD_NS = 10_000_000  # 100 Hz filter


def velocity(t_s: np.ndarray) -> np.ndarray:
    """A smooth velocity profile [m/s] whose mean accelerations the 'IMU' reports."""
    return 3.0 * np.sin(0.7 * t_s) + 0.5 * np.sin(5.0 * t_s)


def imu(stamps_ns: np.ndarray) -> list[tuple[int, float]]:
    """Delta-velocity samples: exact mean acceleration over each interval (first: origin)."""
    t = stamps_ns.astype(np.float64) * 1e-9
    v = velocity(t)
    mean = np.concatenate([[0.0], np.diff(v) / np.diff(t)])
    return [(int(s), float(a)) for s, a in zip(stamps_ns, mean, strict=True)]


def run(samples: list[tuple[int, float]], rate_hz: float = 100.0) -> list[tuple[int, float, int]]:
    rs = Resampler(rate_hz)
    rs.start(samples[0][0])
    out = []
    for stamp, accel in samples[1:]:
        if rs.push(stamp, accel):
            out.append((rs.stamp_ns, rs.accel_mps2, rs.dt_ns))
    return out


def check_conservation(samples: list[tuple[int, float]], steps: list[tuple[int, float, int]]):
    """Σ ā dt of the steps equals Σ ā dt of the inputs up to every step that ends on an input."""
    stamps = np.array([s for s, _ in samples])
    dv_in = np.concatenate(
        [
            [0.0],
            np.cumsum([a * (s - p) for (p, _), (s, a) in itertools.pairwise(samples)]),
        ]
    )
    dv_out = 0.0
    checked = 0
    prev = samples[0][0]
    for stamp, accel, dt in steps:
        assert stamp - dt == prev, "steps must tile time without gaps or overlaps"
        prev = stamp
        dv_out += accel * dt
        i = np.searchsorted(stamps, stamp)
        if i < len(stamps) and stamps[i] == stamp:
            assert dv_out == pytest.approx(dv_in[i], rel=1e-12, abs=1e-9)
            checked += 1
    return checked


@pytest.mark.parametrize("bad", [0.0, -100.0, math.nan, math.inf, "100", True])
def test_rejects_bad_rate(bad: object) -> None:
    with pytest.raises(ValueError, match="filter_rate_hz"):
        Resampler(bad)  # type: ignore[arg-type]


def test_aligned_filter_rate_passes_through_bit_for_bit() -> None:
    samples = imu(np.arange(0, 2001) * PERIOD_NS)
    steps = run(samples)
    assert [(s, a) for s, a, _ in steps] == samples[1:]
    assert {dt for _, _, dt in steps} == {PERIOD_NS}


def test_400hz_is_averaged_to_exact_100hz_means() -> None:
    stamps = np.arange(0, 4 * 1000 + 1) * 2_500_000
    steps = run(imu(stamps))
    assert len(steps) == 1000
    out_stamps = np.array([s for s, _, _ in steps])
    np.testing.assert_array_equal(out_stamps, np.arange(1, 1001) * PERIOD_NS)
    t_end = out_stamps * 1e-9
    expected = (velocity(t_end) - velocity(t_end - 0.01)) / 0.01  # closed-form mean over a step
    np.testing.assert_allclose([a for _, a, _ in steps], expected, rtol=0, atol=1e-9)


def test_250hz_lands_on_the_100hz_grid_and_conserves_delta_velocity() -> None:
    stamps = np.arange(0, 250 * 8 + 1) * 4_000_000  # 8 s
    samples = imu(stamps)
    steps = run(samples)
    assert len(steps) == 800
    assert [s for s, _, _ in steps] == [k * PERIOD_NS for k in range(1, 801)]
    assert {dt for _, _, dt in steps} == {PERIOD_NS}
    # every 20 ms a step ends on an input stamp: there Δv must match exactly
    assert check_conservation(samples, steps) == 400
    # in between, splitting a 4 ms sample assumes it constant: error ≤ max|jerk|·4 ms
    t_end = np.array([s for s, _, _ in steps]) * 1e-9
    exact = (velocity(t_end) - velocity(t_end - 0.01)) / 0.01
    max_jerk = 3.0 * 0.7**2 + 0.5 * 5.0**2
    assert np.max(np.abs(np.array([a for _, a, _ in steps]) - exact)) < max_jerk * 0.004


def test_slower_sensor_passes_through_at_its_own_dt() -> None:
    samples = imu(np.arange(0, 501) * 20_000_000)  # 50 Hz
    steps = run(samples)
    assert [(s, a, dt) for s, a, dt in steps] == [(s, a, 20_000_000) for s, a in samples[1:]]


def test_jittery_100hz_gets_regular_steps(rng: np.random.Generator) -> None:
    stamps = np.arange(0, 3001) * PERIOD_NS + rng.integers(-400_000, 400_000, 3001)
    stamps[0] = 0
    samples = imu(np.sort(stamps))
    steps = run(samples)
    assert {dt % PERIOD_NS for _, _, dt in steps} == {0}
    assert len(steps) <= len(samples) - 1  # at most one step per input: never up-sampling
    check_conservation(samples, steps)
    end = steps[-1][0]  # input after the last step is still pending
    assert 0 <= samples[-1][0] - end < PERIOD_NS
    dv_in = sum(a * (min(s, end) - p) for (p, _), (s, a) in itertools.pairwise(samples) if p < end)
    assert sum(a * dt for _, a, dt in steps) == pytest.approx(dv_in, rel=1e-12)


def test_dropout_in_a_fast_stream_becomes_one_long_step() -> None:
    # 400 Hz; samples 403..422 lost: 5 ms accumulated since the step at 1 s, then a 50 ms gap
    stamps = np.concatenate([np.arange(0, 403), np.arange(423, 801)]) * 2_500_000
    samples = imu(stamps)
    steps = run(samples)
    long = [(s, dt) for s, _, dt in steps if dt != PERIOD_NS]
    assert long == [(423 * 2_500_000, 23 * 2_500_000)]  # partial + gap merged into one step
    assert check_conservation(samples, steps) >= 190


def test_start_drops_the_partial_step() -> None:
    rs = Resampler(100.0)
    rs.start(0)
    assert not rs.push(2_500_000, 1.0)
    assert rs.pending_ns == 2_500_000
    rs.start(1_000_000_000)
    assert rs.pending_ns == 0
    assert not rs.push(1_002_500_000, 5.0)


def _px4_accel(shared_data: Path) -> list[tuple[int, float]]:
    pyulog = pytest.importorskip("pyulog", reason="pyulog (dev dependency) not installed")
    path = shared_data / "pyulog_sample_px4_events.ulg"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    data = pyulog.ULog(str(path), ["sensor_combined"]).get_dataset("sensor_combined").data
    stamps_ns = data["timestamp"].astype(np.int64) * 1000
    accel = data["accelerometer_m_s2[2]"].astype(np.float64)
    return [(int(s), float(a)) for s, a in zip(stamps_ns, accel, strict=True)]


def test_real_px4_250hz_accelerometer(shared_data: Path) -> None:
    samples = _px4_accel(shared_data)
    duration_ns = samples[-1][0] - samples[0][0]
    steps = run(samples)
    # sensor_combined is 250 Hz: every step is one 10 ms grid cell, Δv conserved exactly
    assert len(steps) == duration_ns // PERIOD_NS
    assert {dt for _, _, dt in steps} == {PERIOD_NS}
    assert check_conservation(samples, steps) >= len(steps) // 2 - 1
    # at rest the mean specific force is -g (NED z); the resampled stream keeps it
    first_5s = [a for s, a, _ in steps if s - samples[0][0] < 5_000_000_000]
    assert np.mean(first_5s) == pytest.approx(-9.80665, abs=0.05)


@pytest.mark.parametrize(("rate_hz", "period_ns"), [(100.0, 10_000_000), (400.0, 2_500_000)])
def test_pass_through_threshold_is_nine_eighths_of_the_period(
    rate_hz: float, period_ns: int
) -> None:
    """One nanosecond below 9/8 T an input is cut at the grid; at 9/8 T it passes through."""
    threshold_ns = period_ns + period_ns // 8
    below, at = Resampler(rate_hz), Resampler(rate_hz)
    assert below.passthrough_ns == threshold_ns
    for rs in (below, at):
        rs.start(0)
    assert below.push(threshold_ns - 1, 2.0)  # grid: a step of exactly T, the rest pending
    assert (below.stamp_ns, below.dt_ns, below.accel_mps2) == (period_ns, period_ns, 2.0)
    assert below.pending_ns == threshold_ns - 1 - period_ns
    assert at.push(threshold_ns, 2.0)  # pass-through: the step is the sample
    assert (at.stamp_ns, at.dt_ns, at.accel_mps2) == (threshold_ns, threshold_ns, 2.0)
    assert at.pending_ns == 0
    # the same after accumulated input: a short sample, then one just below / at 9/8 T
    for rs in (below, at):
        rs.start(0)
        assert not rs.push(period_ns // 4, 1.0)
    assert below.push(period_ns // 4 + threshold_ns - 1, 3.0)
    assert (below.stamp_ns, below.dt_ns) == (period_ns, period_ns)
    assert below.accel_mps2 == pytest.approx((1.0 * 0.25 + 3.0 * 0.75), rel=1e-12)
    assert at.push(period_ns // 4 + threshold_ns, 3.0)
    span = period_ns // 4 + threshold_ns
    assert (at.stamp_ns, at.dt_ns) == (span, span)
    assert at.accel_mps2 == pytest.approx((1.0 * period_ns / 4 + 3.0 * threshold_ns) / span)
