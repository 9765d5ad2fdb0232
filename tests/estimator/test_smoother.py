"""The RTS smoother: FilterPy's ``rts_smoother`` to 1e-9, the recorder equal to the filter,
and a Monte Carlo of the smoothed closed-loop filter (RMS below the filter's, NEES in band)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter, rts_smoother

from navkf.core.pipeline import PipelineConfig
from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.estimator.model import ErrorStateModel
from navkf.estimator.smoother import rts_smooth
from navkf.replay.smooth import StepRecorder
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples

from ._consistency import batch_mean_check

# -- the pure function against FilterPy ------------------------------------------------------


def _filterpy_run(
    Fs: np.ndarray,
    Qs: np.ndarray,
    H: np.ndarray,
    R: np.ndarray,
    zs: list[np.ndarray | None],
    x0: np.ndarray,
    P0: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """FilterPy's KF over the steps; the stored priors and posteriors (step 0: no predict)."""
    n = x0.size
    kf = KalmanFilter(dim_x=n, dim_z=H.shape[0])
    kf.x, kf.P, kf.H, kf.R = x0.reshape(n, 1).copy(), P0.copy(), H, R  # FilterPy: x (n, 1)
    xp, Pp, xf, Pf = [], [], [], []
    for k, z in enumerate(zs):
        if k:
            kf.F, kf.Q = Fs[k], Qs[k]
            kf.predict()
        xp.append(kf.x.ravel().copy())
        Pp.append(kf.P.copy())
        if z is not None:
            kf.update(z)
        xf.append(kf.x.ravel().copy())
        Pf.append(kf.P.copy())
    return np.array(xp), np.array(Pp), np.array(xf), np.array(Pf)


def test_equals_filterpy_on_the_seed_model() -> None:
    """The seed's model (exact Φ, Q_d at 100 Hz, an aid every 100 steps), FilterPy's filter:
    our smoother on its stored steps equals ``rts_smoother`` to 1e-9 (states and covariances)
    over 9000 steps, which crosses the blocks in which the gains are computed."""
    model = ErrorStateModel()
    rng = np.random.default_rng(14)
    n_steps = 9000  # > 2 blocks of the gains (smoother._BLOCK = 4096)
    Phi, Qd = model.discrete()
    Fs = np.repeat(Phi[None], n_steps, axis=0)
    Qs = np.repeat(Qd[None], n_steps, axis=0)
    x = rng.multivariate_normal(np.zeros(3), model.P0())
    zs: list[np.ndarray | None] = []
    for k in range(n_steps):
        if k:
            x = Phi @ x + rng.multivariate_normal(np.zeros(3), Qd)
        zs.append(model.H() @ x + rng.normal(0, 2.5, 1) if k % 100 == 0 else None)
    xp, Pp, xf, Pf = _filterpy_run(Fs, Qs, model.H(), model.R(), zs, np.zeros(3), model.P0())
    ours_x, ours_P = rts_smooth(xp, Pp, xf, Pf, Fs)
    ref_x, ref_P, _, _ = rts_smoother(xf.reshape(n_steps, 3, 1), Pf, Fs, Qs)  # Φ constant
    ref_x = ref_x.reshape(n_steps, 3)
    scale_x = np.abs(ref_x).max(axis=0)
    scale_P = np.abs(ref_P).max(axis=0)
    assert np.all(np.abs(ours_x - ref_x) <= 1e-9 * scale_x)
    assert np.all(np.abs(ours_P - ref_P) <= 1e-9 * scale_P)
    # and it did smooth: the first step moved, the last did not, every σ shrank or stayed
    assert np.abs(ours_x[0] - xf[0]).max() > 1e-3
    assert np.array_equal(ours_x[-1], xf[-1])
    assert np.all(
        np.diagonal(ours_P, axis1=1, axis2=2) <= np.diagonal(Pf, axis1=1, axis2=2) + 1e-15
    )


def test_equals_filterpy_on_a_time_varying_model() -> None:
    """Four states, Φ and Q changing every step, vector measurements at random steps."""
    rng = np.random.default_rng(7)
    n_steps, n = 500, 4
    Fs = np.eye(n) + 0.05 * rng.normal(size=(n_steps, n, n))
    A = rng.normal(size=(n_steps, n, n)) * 0.1
    Qs = A @ np.swapaxes(A, 1, 2) + 1e-4 * np.eye(n)
    H = rng.normal(size=(2, n))
    R = np.diag([0.5, 2.0])
    zs = [rng.normal(size=2) if rng.random() < 0.3 else None for _ in range(n_steps)]
    xp, Pp, xf, Pf = _filterpy_run(Fs, Qs, H, R, zs, np.zeros(n), np.eye(n))
    ours_x, ours_P = rts_smooth(xp, Pp, xf, Pf, Fs)
    # FilterPy's Fs[k], Qs[k] take step k to k+1 (ours: into step k), hence the shift
    ref_x, ref_P, _, _ = rts_smoother(
        xf.reshape(n_steps, n, 1), Pf, np.roll(Fs, -1, axis=0), np.roll(Qs, -1, axis=0)
    )
    np.testing.assert_allclose(ours_x, ref_x.reshape(n_steps, n), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours_P, ref_P, rtol=1e-9, atol=1e-12)
    # a Φ off by one step (Φ_k instead of Φ_{k+1}) is a plausible bug; it must show
    shifted_x, _ = rts_smooth(xp, Pp, xf, Pf, np.roll(Fs, 1, axis=0))
    assert np.abs(shifted_x - ref_x.reshape(n_steps, n)).max() > 1e-3


def test_shapes_are_checked_and_one_step_is_the_filter() -> None:
    x = np.zeros((5, 3))
    P = np.repeat(np.eye(3)[None], 5, axis=0)
    with pytest.raises(ValueError, match="P_pred must have shape"):
        rts_smooth(x, P[:4], x, P, P)
    xs, Ps = rts_smooth(x[:1] + 1.0, P[:1], x[:1] + 2.0, P[:1] * 3.0, P[:1])
    assert np.array_equal(xs, x[:1] + 2.0) and np.array_equal(Ps, P[:1] * 3.0)


# -- the recorder equals the closed-loop filter ----------------------------------------------


def _record(samples: list, config: PipelineConfig | None = None) -> tuple[StepRecorder, list]:
    recorder = StepRecorder(config)
    estimates = [e for s in samples if (e := recorder.feed(s)) is not None]
    return recorder, estimates


def _inputs(duration_s: float, seed: int, aid_rate_hz: float = 1.0) -> tuple[list, list]:
    block = simulate(duration_s, SimConfig(seed=seed, aid_rate_hz=aid_rate_hz))
    items = list(block_samples(block))
    return [s for s in items if not isinstance(s, Truth)], [
        s for s in items if isinstance(s, Truth)
    ]


def test_recorded_predictions_are_the_filters_estimates() -> None:
    """Every step's re-computed prediction x⁻, √diag P⁻ is the estimate the filter emitted,
    bit for bit (the aid of a step comes after its estimate, so the estimate is x⁻)."""
    inputs, _ = _inputs(60.0, seed=3)
    recorder, estimates = _record(inputs)
    assert recorder.mismatches == 0
    assert len(recorder) == len(estimates) == 6001
    x_pred, P_pred, x_filt, _, _ = recorder.arrays()
    for k, est in enumerate(estimates):
        assert recorder.seq[k] == est.seq
        if not math.isnan(est.position_m):
            assert x_pred[k, 0] == est.position_m
            assert math.sqrt(P_pred[k, 0, 0]) == est.position_std_m
        assert (x_pred[k, 1], x_pred[k, 2]) == (est.velocity_mps, est.accel_bias_mps2)
        assert math.sqrt(P_pred[k, 2, 2]) == est.accel_bias_std_mps2
    # x⁺ differs from x⁻ exactly at the 60 accepted aids after the initialising one
    updated = np.flatnonzero(np.any(x_filt != x_pred, axis=1))
    assert updated.tolist() == list(range(100, 6001, 100))


def test_delayed_and_early_aids_and_a_reset_make_segments() -> None:
    """Aids 0.3 s late (fused in the past), one 0.2 s early (buffered, released by an accel
    sample) and a burst of outliers (a reset): no mismatch, a new segment at the reset, and
    the smoother still beats the filter."""
    inputs, truth = _inputs(60.0, seed=5)
    accel = [s for s in inputs if isinstance(s, AccelSample)]
    aids = [s for s in inputs if isinstance(s, PositionFix)]
    moved = []
    for i, aid in enumerate(aids):
        if 20 <= i < 26:  # six outliers in a row: gate rejections, then a reset
            aid = aid._replace(position_m=aid.position_m + 500.0)
        arrival = aid.stamp_ns + (-200_000_000 if i == 40 else 300_000_000)
        moved.append((arrival, 1, aid))
    stream = sorted([(s.stamp_ns, 0, s) for s in accel] + moved, key=lambda r: (r[0], r[1]))
    recorder, estimates = _record([s for _, _, s in stream])
    assert recorder.mismatches == 0
    starts = np.flatnonzero(np.frombuffer(recorder.start, dtype=np.int8))
    counters = recorder.pipeline.counters
    assert counters["aid_reset"] == 2  # to the outliers, then back to the true aids
    assert counters["aid_buffered"] == 1 and counters["aid_accepted"] >= 50
    # segments: the first sample; the initialising aid (it arrives 0.3 s = 30 steps late);
    # each reset, at the step its aid arrived (24 s + 0.3 s, and 30 s + 0.3 s)
    assert starts.tolist() == [0, 30, 2430, 3030]
    smoothed = recorder.smooth()
    t = {s.stamp_ns: s for s in truth}
    late = smoothed.stamp_ns >= 40_000_000_000  # after the reset to the outliers and back
    err_s = smoothed.x[late, 0] - [t[s].position_m for s in smoothed.stamp_ns[late]]
    est = [e for e in estimates if e.stamp_ns >= 40_000_000_000]
    err_f = np.array([e.position_m - t[e.stamp_ns].position_m for e in est])
    assert np.sqrt(np.mean(err_s**2)) < 0.8 * np.sqrt(np.mean(err_f**2))


def test_only_the_closed_loop_filter_is_smoothed() -> None:
    with pytest.raises(ValueError, match="closed-loop"):
        StepRecorder(PipelineConfig(approach="open_loop"))


# -- Monte Carlo -----------------------------------------------------------------------------

TRIALS = 160
DURATION_S = 120.0
SETTLE_S = 20.0


def _trial(seed: int, aid_rate_hz: float) -> tuple[float, float, float]:
    """(filter position MSE, smoothed position MSE, smoothed mean NEES) over t ≥ SETTLE_S."""
    inputs, truth = _inputs(DURATION_S, seed, aid_rate_hz)
    recorder, estimates = _record(inputs)
    assert recorder.mismatches == 0
    sm = recorder.smooth()
    true = np.array([[s.position_m, s.velocity_mps, s.accel_bias_mps2] for s in truth])
    stamps = np.array([s.stamp_ns for s in truth])
    assert np.array_equal(stamps, sm.stamp_ns)
    window = stamps >= SETTLE_S * 1e9
    filt = np.array([[e.position_m] for e in estimates])[:, 0]
    e_f = filt[window] - true[window, 0]
    e_s = sm.x[window] - true[window]
    # NEES with the full smoothed covariance: recompute it (the recorder keeps only σ)
    x_pred, P_pred, x_filt, P_filt, phi = recorder.arrays()
    lo = int(np.flatnonzero(np.frombuffer(recorder.start, dtype=np.int8))[-1])
    _, Ps = rts_smooth(x_pred[lo:], P_pred[lo:], x_filt[lo:], P_filt[lo:], phi[lo:])
    Ps = Ps[window[lo:]][:, :3, :3]  # [p, v, b] (the offset state is unused here)
    nees = np.einsum("ki,ki->k", e_s, np.linalg.solve(Ps, e_s[:, :, None])[:, :, 0])
    return float(np.mean(e_f**2)), float(np.mean(e_s[:, 0] ** 2)), float(np.mean(nees))


@pytest.mark.slow
@pytest.mark.parametrize("aid_rate_hz", [1.0, 10.0])
def test_monte_carlo_smoothed_rms_and_nees(aid_rate_hz: float) -> None:
    """160 seeded trials × 120 s of the seed's scenario through the real pipeline.

    * RMS position error (t ≥ 20 s, pooled over trials): smoothed / filter in (0.3, 0.6) at
      1 Hz and 10 Hz aiding (measured 0.462 and 0.452, docs/estimator.md): a smoother that
      does nothing gives 1, one that chases the aids' noise cannot go far below.
    * mean NEES of the smoothed [p, v, b] in its two-sided 99.9 % batch-means band around 3
      (``_consistency.batch_mean_check``; each trial's time average is one batch mean).
    """
    results = np.array([_trial(1000 + i, aid_rate_hz) for i in range(TRIALS)])
    ratio = math.sqrt(results[:, 1].mean() / results[:, 0].mean())
    print(f"aid {aid_rate_hz:g} Hz: smoothed/filter position RMS {ratio:.3f}")
    assert 0.3 < ratio < 0.6
    check = batch_mean_check("smoothed NEES", results[:, 2], 3.0)
    print(check)
    assert check.resolved and check.inside, str(check)
