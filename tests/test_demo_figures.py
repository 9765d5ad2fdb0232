"""``navkf demo``'s figure data: the INS of each KF, the low-pass lag, the RMS axis break."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from navkf.demo import DemoResult, integrated_accel, lag_s, run_demo, split_scale, write_figures


@pytest.fixture(scope="module")
def demo() -> DemoResult:
    return run_demo(120.0, seed=0, settle_s=20.0)


def test_open_loop_ins_drifts_and_closed_loop_ins_is_the_estimate(demo: DemoResult) -> None:
    blk = demo.block
    t = blk.time_s
    aid = blk.aid_mask
    open_ins, closed_ins = demo.ins["open_loop"], demo.ins["closed_loop"]
    # the open-loop INS integrates the raw accelerometer: exactly direct integration
    assert np.array_equal(open_ins.position_m, demo.trajectories["direct"].position_m)
    assert np.array_equal(open_ins.velocity_mps, demo.trajectories["direct"].velocity_mps)
    # the closed-loop INS is the estimate (run_arrays' output, bit for bit)
    closed = demo.trajectories["closed_loop"]
    assert np.array_equal(closed_ins.position_m, closed.position_m)
    late = t >= 60.0
    est_err = demo.trajectories["open_loop"].position_m - blk.position_m
    ins_err = open_ins.position_m - blk.position_m
    rms_est = math.sqrt(float(np.mean(est_err[late] ** 2)))
    rms_ins = math.sqrt(float(np.mean(ins_err[late] ** 2)))
    assert 0.5 < rms_est < 3.0  # bounded near the filter's σ (1.4 m over t ≥ 20 s)
    assert rms_ins > 20 * rms_est  # measured 58 m vs 1.4 m
    # the open-loop KF's error estimate carries the whole drift ...
    gap = demo.trajectories["open_loop"].position_m - open_ins.position_m
    assert abs(gap[-1]) > 20.0  # measured 61 m
    # ... while the closed loop's correction at each aid is K·z, of the order of σ
    jump = (closed.position_m - closed_ins.before_aid_position_m)[aid]
    assert np.isnan(closed_ins.before_aid_position_m[~aid]).all()
    assert 0.5 < float(np.max(np.abs(jump))) < 5.0  # measured 2.46 m
    assert 0.2 < math.sqrt(float(np.mean(jump**2))) < 2.0


def test_filtered_input_integrates_a_lagging_low_pass(demo: DemoResult) -> None:
    blk = demo.block
    dt = 0.01
    got = integrated_accel(demo.trajectories["filtered"], dt)
    alpha = 1.0 - math.exp(-2.0 * math.pi * 1.0 * dt)  # independent 1 Hz first-order low-pass
    y = np.full_like(blk.accel_meas_mps2, np.nan)
    y[1] = blk.accel_meas_mps2[1]  # sample 0 only sets the time origin (run_arrays)
    for k in range(2, y.size):
        y[k] = y[k - 1] + alpha * (blk.accel_meas_mps2[k] - y[k - 1])
    assert math.isnan(got[0])
    assert np.allclose(got[1:], y[1:], rtol=0, atol=1e-9)
    direct = integrated_accel(demo.trajectories["direct"], dt)
    assert np.allclose(direct[1:], blk.accel_meas_mps2[1:], rtol=0, atol=1e-9)
    # a 1 Hz first-order low-pass delays by ~1/(2π f_c) = 0.16 s (measured 0.16 s here)
    assert 0.13 <= lag_s(got, blk.accel_mps2, dt) <= 0.19
    assert lag_s(direct, blk.accel_mps2, dt) <= 0.01


def test_lag_of_a_shifted_sine() -> None:
    dt = 0.01
    t = np.arange(0.0, 40.0, dt)
    ref = np.sin(2 * np.pi * 0.1 * t)
    shifted = np.sin(2 * np.pi * 0.1 * (t - 0.25)) + 0.3  # constant offset: must not matter
    assert lag_s(shifted, ref, dt) == pytest.approx(0.25, abs=1e-9)
    assert lag_s(ref, ref, dt) == 0.0


def test_the_rms_axis_breaks_at_the_widest_gap_only() -> None:
    assert split_scale([48.5, 93.3, 1.396, 1.396, 2.534, math.nan]) == (2.534, 48.5)
    assert split_scale([0.617, 1.225, 0.322, 0.322, math.nan]) is None  # 3.8× apart: linear
    assert split_scale([0.05, 0.0536]) is None
    assert split_scale([1.0, 5.0], ratio=4.0) == (1.0, 5.0)
    assert split_scale([1.0, 3.9], ratio=4.0) is None


def test_write_figures_names_the_seed_figures(tmp_path: Path) -> None:
    result = run_demo(30.0, seed=1, settle_s=5.0)
    names = [p.name for p in write_figures(result, tmp_path)]
    assert names == [
        "01_accel.png",
        "02_position_aid.png",
        "03_direct_integration.png",
        "04_filtered.png",
        "05_open_loop.png",
        "06_closed_loop.png",
        "07_open_loop_error_bias.png",
        "08_closed_loop_error_bias.png",
        "09_rms_summary.png",
    ]
    import matplotlib.image

    for name in names:
        image = matplotlib.image.imread(tmp_path / name)
        assert image.shape[0] > 400 and image.shape[1] > 800
        assert float(np.std(image[..., :3])) > 0.05  # something was drawn
