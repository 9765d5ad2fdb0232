"""The seed's four approaches: one interface, streaming equals arrays, trials vectorize."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from navkf.estimator import (
    APPROACHES,
    ClosedLoopKF,
    DirectIntegration,
    ErrorStateModel,
    FilteredInput,
    OpenLoopKF,
    make_approach,
    run_arrays,
)
from navkf.estimator.approaches import DiscreteModelCache
from navkf.sim import SimBlock, SimConfig, simulate

NAMES = ["direct", "filtered", "open_loop", "closed_loop"]


@pytest.fixture(scope="module")
def block() -> SimBlock:
    return simulate(40.0, SimConfig(seed=11, aid_rate_hz=1.0))


@pytest.fixture(scope="module")
def trials_block() -> SimBlock:
    return simulate(20.0, SimConfig(seed=12, aid_rate_hz=10.0, trials=4))


def test_registry_is_in_the_seeds_order() -> None:
    assert list(APPROACHES) == NAMES
    assert APPROACHES["closed_loop"] is ClosedLoopKF
    assert isinstance(make_approach("filtered", cutoff_hz=2.0), FilteredInput)
    with pytest.raises(ValueError, match=r"unknown approach 'kalman'.*closed_loop"):
        make_approach("kalman")


@pytest.mark.parametrize("name", NAMES)
def test_all_four_run_on_the_same_samples(name: str, block: SimBlock) -> None:
    tr = run_arrays(name, block.accel_meas_mps2, 0.01, block.aid_position_m)
    n = len(block.stamp_ns)
    assert tr.approach == name
    assert tr.position_m.shape == tr.velocity_mps.shape == tr.accel_bias_mps2.shape == (n,)
    assert tr.std.shape == (n, 3) and tr.covariance.shape == (n, 3, 3)
    assert np.all(np.isfinite(tr.position_m)) and np.all(np.isfinite(tr.velocity_mps))
    kf = name in ("open_loop", "closed_loop")
    assert np.all(np.isfinite(tr.std)) == kf and np.all(np.isnan(tr.std)) != kf
    np.testing.assert_array_equal(np.isfinite(tr.nis), block.aid_mask if kf else False)
    if kf:
        np.testing.assert_allclose(tr.std**2, np.diagonal(tr.covariance, axis1=1, axis2=2))
        np.testing.assert_array_equal(tr.covariance, np.swapaxes(tr.covariance, 1, 2))


def step_by_step(name: str, block: SimBlock, **kwargs: Any) -> np.ndarray:
    """The streaming path: one call per sample, as the service does."""
    est = make_approach(name, ErrorStateModel(), **kwargs)
    out = []
    for k in range(len(block.stamp_ns)):
        if k:
            est.propagate(float(block.accel_meas_mps2[k]), 0.01)
        if block.aid_mask[k]:
            est.correct(float(block.aid_position_m[k]), 2.5)
        out.append((est.position_m, est.velocity_mps, est.accel_bias_mps2, *est.stds()))
    return np.array(out)


@pytest.mark.parametrize("name", NAMES)
def test_streaming_equals_run_arrays(name: str, block: SimBlock) -> None:
    tr = run_arrays(name, block.accel_meas_mps2, 0.01, block.aid_position_m)
    streamed = step_by_step(name, block)
    arrays = np.column_stack([tr.position_m, tr.velocity_mps, tr.accel_bias_mps2, tr.std])
    np.testing.assert_array_equal(streamed, arrays)


@pytest.mark.parametrize("name", NAMES)
def test_trials_axis_equals_one_run_per_trial(name: str, trials_block: SimBlock) -> None:
    b = trials_block
    many = run_arrays(name, b.accel_meas_mps2, 0.01, b.aid_position_m)
    assert many.position_m.shape == b.accel_meas_mps2.shape
    for m in range(b.accel_meas_mps2.shape[1]):
        one = run_arrays(name, b.accel_meas_mps2[:, m], 0.01, b.aid_position_m[:, m])
        np.testing.assert_allclose(many.position_m[:, m], one.position_m, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            many.velocity_mps[:, m], one.velocity_mps, rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(
            many.accel_bias_mps2[:, m], one.accel_bias_mps2, rtol=1e-12, atol=1e-15
        )
        np.testing.assert_allclose(many.nis[:, m], one.nis, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(many.std, one.std)


def test_per_trial_initial_state(trials_block: SimBlock) -> None:
    b = trials_block
    p0 = np.array([1.0, -2.0, 3.0, 0.5])
    tr = run_arrays("direct", b.accel_meas_mps2, 0.01, position0_m=p0, velocity0_mps=0.25)
    np.testing.assert_array_equal(tr.position_m[0], p0)
    np.testing.assert_array_equal(tr.velocity_mps[0], 0.25)
    with pytest.raises(ValueError, match="aid_position_m shape"):
        run_arrays("closed_loop", b.accel_meas_mps2, 0.01, b.aid_position_m[:, 0])


def test_direct_integration_is_exact_for_constant_acceleration() -> None:
    est = DirectIntegration(position_m=1.0, velocity_mps=2.0)
    for _ in range(100):
        est.propagate(0.5, 0.01)
    assert est.position_m == pytest.approx(1.0 + 2.0 * 1.0 + 0.5 * 0.5 * 1.0**2, rel=1e-12)
    assert est.velocity_mps == pytest.approx(2.5, rel=1e-12)
    assert est.correct(3.0, 1.0) is None
    assert all(math.isnan(s) for s in est.stds())


def test_filtered_input_is_a_first_order_low_pass(rng: np.random.Generator) -> None:
    with pytest.raises(ValueError, match="cutoff_hz"):
        FilteredInput(cutoff_hz=0.0)
    est = FilteredInput(cutoff_hz=1.0)
    est.propagate(1.0, 0.01)  # first sample initialises the filter
    est.propagate(0.0, 0.01)
    alpha = 1.0 - math.exp(-2.0 * math.pi * 1.0 * 0.01)
    assert est._filtered == pytest.approx(1.0 - alpha, rel=1e-12)
    # White noise is attenuated (equivalent noise bandwidth π f_c/2 vs F_s/2) ...
    noise = rng.normal(0.0, 0.1, 20_000)
    est = FilteredInput(cutoff_hz=1.0)
    out = []
    for a in noise:
        est.propagate(float(a), 0.01)
        out.append(est._filtered)
    ratio = float(np.std(out[1000:]) / np.std(noise))
    assert ratio == pytest.approx(math.sqrt(alpha / (2.0 - alpha)), rel=0.05)
    # ... but a bias passes unchanged.
    est = FilteredInput(cutoff_hz=1.0)
    for _ in range(2000):
        est.propagate(0.07, 0.01)
    assert est._filtered == pytest.approx(0.07, rel=1e-9)


def test_open_and_closed_loop_are_the_same_filter(block: SimBlock) -> None:
    """Same gains and covariance; estimates differ only by the ½Δt² mechanization
    terms (measured max 0.6 mm here, against a position σ of ~1.4-1.7 m)."""
    o = run_arrays("open_loop", block.accel_meas_mps2, 0.01, block.aid_position_m)
    c = run_arrays("closed_loop", block.accel_meas_mps2, 0.01, block.aid_position_m)
    np.testing.assert_array_equal(o.covariance, c.covariance)
    assert np.abs(o.position_m - c.position_m).max() < 2e-3
    assert np.abs(o.velocity_mps - c.velocity_mps).max() < 1e-3
    assert np.abs(o.accel_bias_mps2 - c.accel_bias_mps2).max() < 1e-4
    np.testing.assert_allclose(o.nis, c.nis, rtol=1e-2, atol=1e-6)


def test_closed_loop_innovation_snapshot_restore() -> None:
    kf = ClosedLoopKF(position_m=1.0)
    for _ in range(50):
        kf.propagate(0.2, 0.01)
    z, s_m2 = kf.innovation(5.0, 2.5)
    assert z == pytest.approx(5.0 - kf.position_m)
    assert s_m2 == pytest.approx(kf.covariance()[0, 0] + 6.25)
    snap = kf.snapshot()
    nis = kf.correct(5.0, 2.5)
    assert nis == pytest.approx(z * z / s_m2)
    after = kf.snapshot()
    kf.restore(snap)
    for _ in range(20):  # pending propagation is discarded by restore
        kf.propagate(0.2, 0.01)
    kf.restore(snap)
    assert kf.correct(5.0, 2.5) == pytest.approx(nis, rel=1e-15)
    assert kf.snapshot() == after


def test_closed_loop_resets_the_error_and_decays_the_bias() -> None:
    model = ErrorStateModel()
    kf = ClosedLoopKF(model, accel_bias_mps2=0.05)
    kf.propagate(0.05, 0.01)  # the bias is removed from the accelerometer before use
    assert kf.velocity_mps == 0.0 and kf.position_m == 0.0
    assert kf.accel_bias_mps2 == pytest.approx(0.05 * math.exp(-0.01 / 6.0), rel=1e-12)
    seed = ClosedLoopKF(ErrorStateModel(discretization="first_order"), accel_bias_mps2=0.05)
    seed.propagate(0.05, 0.01)
    assert seed.accel_bias_mps2 == pytest.approx(0.05 * (1.0 - 0.01 / 6.0), rel=1e-12)
    kf.set_covariance(np.diag([1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(kf.covariance(), np.eye(3))


@pytest.mark.parametrize("bad_dt", [0.0, -0.01, math.nan, math.inf, 4e-10])
def test_bad_step_is_rejected_and_leaves_the_filter_intact(bad_dt: float) -> None:
    """4e-10 s rounds to a 0-ns step, which the discretization rejects."""
    good, hit = ClosedLoopKF(), ClosedLoopKF()
    for k in range(300):
        good.propagate(0.1, 0.01)
        hit.propagate(0.1, 0.01)
        if k == 150:
            with pytest.raises(ValueError, match="dt_s"):
                hit.propagate(0.1, bad_dt)
    assert hit.snapshot() == good.snapshot()


def test_open_loop_ins_integrates_the_raw_accelerometer() -> None:
    kf = OpenLoopKF()
    for _ in range(100):
        kf.propagate(0.1, 0.01)
    assert kf.ins.velocity_mps == pytest.approx(0.1, rel=1e-12)
    kf.correct(0.0, 2.5)
    assert kf.position_m == pytest.approx(kf.ins.position_m + kf.error[0])
    assert kf.velocity_mps == pytest.approx(kf.ins.velocity_mps + kf.error[1])
    assert kf.accel_bias_mps2 == kf.error[2]


@pytest.mark.parametrize("discretization", ["first_order", "van_loan"])
def test_discrete_cache_is_the_model_flat_and_bounded(discretization: str) -> None:
    model = ErrorStateModel(discretization=discretization)
    cache = DiscreteModelCache(model, max_entries=4)
    Phi, Qd = model.discrete(0.01)
    phi_flat, q_flat = cache.get(0.01)
    upper = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    assert phi_flat == tuple(Phi[i, j] for i, j in upper)
    assert q_flat == tuple(Qd[i, j] for i, j in upper)
    assert cache.get(0.01 + 1e-10) is cache.get(0.01)  # keyed to the nanosecond
    for k in range(6):  # bounded: the fifth new step length clears the cache
        cache.get(0.01 + k * 1e-6)
    assert 1 <= len(cache._cache) <= 4


def test_discrete_cache_refuses_a_model_that_overflows() -> None:
    class Overflowing:  # Q_d = inf, as a VRW beyond 1e154 m/s²/√Hz would give
        def discrete(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
            return np.eye(3), np.diag([0.0, math.inf, 1.0])

    with pytest.raises(ArithmeticError, match="not finite"):
        DiscreteModelCache(Overflowing()).get(0.01)  # type: ignore[arg-type]


def test_discrete_cache_rejects_a_non_triangular_model() -> None:
    class Coupled:
        def discrete(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
            return np.array([[1.0, dt_s, 0.0], [0.1, 1.0, 0.0], [0.0, 0.0, 1.0]]), np.eye(3)

    with pytest.raises(ValueError, match="upper-triangular"):
        DiscreteModelCache(Coupled()).get(0.01)  # type: ignore[arg-type]
