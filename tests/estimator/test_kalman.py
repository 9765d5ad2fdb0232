"""The generic Kalman filter against independent implementations.

Oracles: FilterPy's ``KalmanFilter`` (same model, same data), MATLAB's filtered
means and covariances shipped in pykalman's ``robot.mat``, and — for the
scalar-unrolled :class:`ClosedLoopKF` — the generic filter run as an
error-state filter with feedback and reset.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.io
from filterpy.kalman import KalmanFilter as FilterPyKF
from numpy.typing import NDArray

from navkf.estimator import ClosedLoopKF, ErrorStateModel, KalmanFilter
from navkf.estimator.kalman import predict, update
from navkf.sim import SimConfig, simulate
from tests.estimator._oracles import error_state_oracle

Array = NDArray[np.float64]


def simulate_linear(
    rng: np.random.Generator,
    Phi: Array,
    Qd: Array,
    H: Array,
    R: Array,
    x0: Array,
    n: int,
    B: Array | None = None,
    u: Array | None = None,
) -> Array:
    """Measurements z_k = H x_k + v_k of x_{k+1} = Φ x_k (+ B u_k) + w_k, shape (n, m)."""
    x = x0.copy()
    Lq = np.linalg.cholesky(Qd + 1e-30 * np.eye(len(x)))
    Lr = np.linalg.cholesky(R)
    zs = np.empty((n, H.shape[0]))
    for k in range(n):
        x = Phi @ x + Lq @ rng.normal(size=len(x))
        if B is not None and u is not None:
            x = x + B @ u[k]
        zs[k] = H @ x + Lr @ rng.normal(size=H.shape[0])
    return zs


def filterpy_filter(Phi: Array, Qd: Array, H: Array, R: Array, x0: Array, P0: Array) -> Any:
    f = FilterPyKF(dim_x=len(x0), dim_z=H.shape[0], dim_u=0)
    f.F, f.Q, f.H, f.R = Phi.copy(), Qd.copy(), H.copy(), R.copy()
    f.x = x0.reshape(-1, 1).copy()
    f.P = P0.copy()
    return f


def test_matches_filterpy_on_the_seed_model(rng: np.random.Generator) -> None:
    model = ErrorStateModel()
    Phi, Qd = model.discrete()
    H, R, P0 = model.H(), model.R(), model.P0()
    x0 = np.zeros(3)
    zs = simulate_linear(rng, Phi, Qd, H, R, rng.normal(size=3) * np.sqrt(np.diag(P0)), 3000)
    ours = KalmanFilter(x0, P0)
    theirs = filterpy_filter(Phi, Qd, H, R, x0, P0)
    updates = 0
    for k, z in enumerate(zs):
        ours.predict(Phi, Qd)
        theirs.predict()
        if k % 10 == 0:  # aid at 10 Hz
            inn = ours.update(z, H, R)
            theirs.update(z.reshape(-1, 1))
            updates += 1
            np.testing.assert_allclose(inn.residual, theirs.y.ravel(), rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(inn.covariance, theirs.S, rtol=1e-9)
            np.testing.assert_allclose(inn.gain, theirs.K, rtol=1e-9, atol=1e-15)
            assert inn.nis == pytest.approx(theirs.mahalanobis**2, rel=1e-9)
        np.testing.assert_allclose(ours.x, theirs.x.ravel(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ours.P, theirs.P, rtol=1e-9, atol=1e-15)
    assert updates == 300


def test_matches_filterpy_on_a_random_model_with_control(rng: np.random.Generator) -> None:
    n, m, k_in = 4, 2, 1
    Phi = np.eye(n) + 0.05 * rng.normal(size=(n, n))
    A = rng.normal(size=(n, n))
    Qd = 0.01 * A @ A.T
    H = rng.normal(size=(m, n))
    Rm = np.array([[0.5, 0.1], [0.1, 0.3]])
    B = rng.normal(size=(n, k_in))
    u = rng.normal(size=(400, k_in))
    x0 = rng.normal(size=n)
    P0 = np.diag(rng.uniform(0.5, 2.0, n))
    zs = simulate_linear(rng, Phi, Qd, H, Rm, x0, 400, B, u)
    ours = KalmanFilter(x0, P0)
    theirs = filterpy_filter(Phi, Qd, H, Rm, x0, P0)
    for k, z in enumerate(zs):
        ours.predict(Phi, Qd, B, u[k])
        theirs.predict(u=u[k].reshape(-1, 1), B=B)
        inn = ours.update(z, H, Rm)
        theirs.update(z.reshape(-1, 1))
        assert inn.nis == pytest.approx(theirs.mahalanobis**2, rel=1e-9)
        np.testing.assert_allclose(ours.x, theirs.x.ravel(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ours.P, theirs.P, rtol=1e-9, atol=1e-14)


def test_matches_matlab_filtered_moments_of_pykalman_robot(shared_data: Path) -> None:
    """pykalman's robot.mat: x_{t+1} = A x_t + b_t + w, y_t = C x_t + d + v.

    Conventions, found by inspection: column 0 of ``xfilt``/``Vfilt`` is the
    prior (x₀ = 0, V₀ = I); column k (1..500) is the mean after predicting with
    ``b[:, k-1]`` and updating with ``y[:, k-1]``.
    """
    data = scipy.io.loadmat(shared_data / "pykalman_robot.mat")
    A, C, Q, R = (np.asarray(data[key], dtype=float) for key in ("A", "C", "Q", "R"))
    b, d, y = np.asarray(data["b"], float), np.asarray(data["d"], float)[:, 0], data["y"]
    xfilt, vfilt = np.asarray(data["xfilt"], float), data["Vfilt"]
    x0 = np.asarray(data["x0"], float)[:, 0]
    P0 = np.asarray(data["V_0"], float)
    assert A.shape == (5, 5) and C.shape == (2, 5) and y.shape == (2, 500)
    np.testing.assert_array_equal(xfilt[:, 0], x0)
    np.testing.assert_array_equal(np.asarray(vfilt[0, 0], float), P0)
    kf = KalmanFilter(x0, P0)
    for k in range(1, 501):
        kf.predict(A, Q, np.eye(5), b[:, k - 1])
        kf.update(y[:, k - 1] - d, C, R)
        V = np.asarray(vfilt[0, k], float)
        np.testing.assert_allclose(kf.x, xfilt[:, k], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(kf.P, V, rtol=1e-9, atol=1e-9 * np.abs(V).max())


def test_joseph_update_equals_the_textbook_form_and_stays_symmetric(
    rng: np.random.Generator,
) -> None:
    A = rng.normal(size=(5, 5))
    P = A @ A.T + np.diag([1e6, 1e-6, 1.0, 1.0, 1.0])  # badly conditioned
    H = rng.normal(size=(2, 5))
    R = np.diag([1e-4, 2.0])
    x = rng.normal(size=5)
    z = rng.normal(size=2)
    x_new, P_new, inn = update(x, P, z, H, R)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(inn.covariance, S, rtol=1e-12)
    np.testing.assert_allclose(inn.gain, K, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(x_new, x + K @ (z - H @ x), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(P_new, (np.eye(5) - K @ H) @ P, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(inn.residual, z - H @ x)
    assert inn.nis == pytest.approx(float(inn.residual @ np.linalg.solve(S, inn.residual)))
    np.testing.assert_allclose(P_new, P_new.T, rtol=1e-12, atol=1e-12)
    assert np.linalg.eigvalsh(P_new).min() > 0.0


def test_predict_function_and_validation() -> None:
    Phi = np.array([[1.0, 0.1], [0.0, 1.0]])
    Qd = np.diag([0.0, 0.01])
    x, P = predict(np.array([1.0, 2.0]), np.eye(2), Phi, Qd, np.array([[0.5], [1.0]]), np.ones(1))
    np.testing.assert_allclose(x, [1.0 + 0.2 + 0.5, 3.0])
    np.testing.assert_allclose(P, Phi @ Phi.T + Qd)
    kf = KalmanFilter([0.0, 0.0], np.eye(2))
    assert kf.dim == 2
    inn = kf.update(1.0, np.array([[1.0, 0.0]]), np.array([[1.0]]))  # scalar z accepted
    assert inn.residual.shape == (1,)
    with pytest.raises(ValueError, match="P0 must have shape"):
        KalmanFilter([0.0, 0.0, 0.0], np.eye(2))


# --- ClosedLoopKF (scalar-unrolled) vs the generic filter as an error-state filter ---


@pytest.mark.parametrize(
    ("discretization", "aid_rate_hz", "read_every_step"),
    [("first_order", 1.0, True), ("van_loan", 10.0, True), ("first_order", 1.0, False)],
)
def test_closed_loop_kf_equals_generic_error_state_filter(
    discretization: str, aid_rate_hz: float, read_every_step: bool
) -> None:
    """Equal states, covariances and NIS to ~1e-9, also when the covariance is only
    read at the aids (the covariance must not depend on when it is read)."""
    block = simulate(60.0, SimConfig(seed=5, aid_rate_hz=aid_rate_hz))
    model = ErrorStateModel(discretization=discretization)
    n = len(block.stamp_ns)
    dt = np.full(n, 0.01)
    states, covs, nis = error_state_oracle(
        model, block.accel_meas_mps2, dt, block.aid_position_m, 2.5
    )
    kf = ClosedLoopKF(model)
    checked = 0
    for k in range(n):
        if k:
            kf.propagate(float(block.accel_meas_mps2[k]), 0.01)
        aided = bool(np.isfinite(block.aid_position_m[k]))
        if aided:
            assert kf.correct(float(block.aid_position_m[k]), 2.5) == pytest.approx(
                nis[k], rel=1e-9
            )
        got = (kf.position_m, kf.velocity_mps, kf.accel_bias_mps2)
        np.testing.assert_allclose(got, states[k], rtol=1e-9, atol=1e-9)
        if read_every_step or aided:
            np.testing.assert_allclose(kf.covariance(), covs[k], rtol=1e-9, atol=1e-18)
            checked += 1
    assert checked == (n if read_every_step else int(block.aid_mask.sum()))


def test_closed_loop_kf_equals_oracle_with_jittered_steps(rng: np.random.Generator) -> None:
    """Live timestamps: every step length differs (ns jitter) and there are gaps."""
    model = ErrorStateModel(discretization="van_loan")
    n = 1500
    dt = np.asarray(0.01 + rng.integers(-200_000, 200_000, n) * 1e-9, dtype=np.float64)
    dt[:250] = 0.01  # a regular stretch between aids
    dt[[300, 301, 900]] = [0.5, 0.01, 2.0]  # gaps in the accelerometer stream
    accel = 0.3 * np.sin(np.arange(n) * 0.01) + rng.normal(0.0, 0.1, n)
    aid = np.full(n, np.nan)
    aid[::50] = rng.normal(0.0, 2.5, len(aid[::50]))
    states, covs, _ = error_state_oracle(model, accel, dt, aid, 2.5)
    kf = ClosedLoopKF(model)
    for k in range(n):
        if k:
            kf.propagate(float(accel[k]), float(dt[k]))
        if np.isfinite(aid[k]):
            kf.correct(float(aid[k]), 2.5)
            np.testing.assert_allclose(kf.covariance(), covs[k], rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(
            (kf.position_m, kf.velocity_mps, kf.accel_bias_mps2), states[k], rtol=1e-9, atol=1e-9
        )
    np.testing.assert_allclose(kf.covariance(), covs[-1], rtol=1e-9, atol=1e-18)


# An ill-conditioned P (position σ 100 m, strongly correlated) and an aid far more
# precise than P₀₀: R/P₀₀ = 1e-12 and 1e-18 (below the float epsilon, so S == P₀₀
# in floating point). The simple form (I - KH)P then loses the posterior position
# variance (relative error 8e-5, and exactly 0 — a singular P — at 1e-18); the
# Joseph form keeps it at R·P₀₀/(P₀₀ + R).
ILL_CONDITIONED_P = np.array([[1e4, 60.0, 0.3], [60.0, 1.0, 0.004], [0.3, 0.004, 1e-4]])


def normalized_gap(P: Array, ref: Array) -> float:
    """max |P - ref| / √(ref_ii ref_jj): a relative error that also holds for tiny entries."""
    scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
    return float(np.max(np.abs(P - ref) / scale))


@pytest.mark.parametrize("std_m", [1e-4, 1e-7])
def test_scalar_joseph_update_survives_an_aid_far_more_precise_than_p(std_m: float) -> None:
    model = ErrorStateModel()
    P = ILL_CONDITIONED_P
    assert np.linalg.cond(P) > 1e8
    kf = ClosedLoopKF(model)
    kf.set_covariance(P)
    kf.correct(1.0, std_m)
    _, generic, _ = update(np.zeros(3), P, np.array([1.0]), model.H(), model.R(std_m))
    R = std_m**2
    got = kf.covariance()
    assert got[0, 0] == pytest.approx(R * P[0, 0] / (P[0, 0] + R), rel=1e-9)
    assert normalized_gap(got, generic) < 1e-9
    np.linalg.cholesky(got)  # positive definite, not merely rounded to singular
    # ... and over many cycles of propagate + update, against the generic filter
    ref = KalmanFilter(np.zeros(3), generic)
    Phi, Qd = model.discrete(0.01)
    worst = 0.0
    for _ in range(500):
        kf.propagate(0.0, 0.01)
        ref.predict(Phi, Qd)
        kf.correct(0.0, std_m)
        ref.update([0.0], model.H(), model.R(std_m))
        got = kf.covariance()
        worst = max(worst, normalized_gap(got, ref.P))
        np.linalg.cholesky(got)
    assert worst < 1e-8  # measured 2e-10
