"""Monte Carlo: the closed-loop filter is consistent, optimal and better than the others.

M = 200 seeded trials of the seed's scenario (sinusoid, 100 Hz accelerometer,
position aid at 1 Hz or 100 Hz), vectorized over trials: one ``simulate`` and
one ``run_arrays`` call of shape (N, M). Each trial starts with an initial
error drawn from the filter's own ``P₀`` (the simulator already draws
``b₀ ~ N(0, σ_BI²)``), so the filter's claim is true from t = 0.

NEES ``ε = eᵀ P⁻¹ e`` with ``e = [p - p̂, v - v̂, b - b̂]`` (state dim 3). At each
time index k, ``M ε̄_k = Σ_trials ε`` is χ²(3M) when the filter is consistent;
its two-sided 95 % interval for ε̄_k is ``[χ²₀.₀₂₅(3M), χ²₀.₉₇₅(3M)] / M`` =
[2.670, 3.349] for M = 200.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.linalg import solve_discrete_are
from scipy.stats import chi2

from navkf.estimator import ClosedLoopKF, ErrorStateModel, Trajectory, run_arrays
from navkf.sim import SimBlock, SimConfig, simulate

Array = NDArray[np.float64]
TRIALS = 200
DURATION_S = 120.0
SETTLE_S = 10.0
LO, HI = chi2.ppf([0.025, 0.975], 3 * TRIALS) / TRIALS


@dataclass(frozen=True)
class Run:
    aid_rate_hz: float
    block: SimBlock
    model: ErrorStateModel
    p0: Array
    v0: Array
    closed: Trajectory

    def run(self, approach: str, model: ErrorStateModel | None = None) -> Trajectory:
        return run_on(self.block, approach, model or self.model, self.p0, self.v0)

    def errors(self, tr: Trajectory) -> Array:
        """(N, 3, M): truth - estimate of position, velocity, bias."""
        b = self.block
        return np.stack(
            [
                b.position_m[:, None] - tr.position_m,
                b.velocity_mps[:, None] - tr.velocity_mps,
                b.accel_bias_mps2 - tr.accel_bias_mps2,
            ],
            axis=1,
        )

    @property
    def window(self) -> NDArray[np.bool_]:
        return self.block.time_s >= SETTLE_S


def run_on(
    block: SimBlock, approach: str, model: ErrorStateModel, p0: Array, v0: Array
) -> Trajectory:
    aid = block.aid_position_m if approach in ("open_loop", "closed_loop") else None
    return run_arrays(
        approach, block.accel_meas_mps2, 0.01, aid, model=model, position0_m=p0, velocity0_mps=v0
    )


def monte_carlo(aid_rate_hz: float, seed: int) -> Run:
    block = simulate(DURATION_S, SimConfig(trials=TRIALS, seed=seed, aid_rate_hz=aid_rate_hz))
    model = ErrorStateModel()
    rng = np.random.default_rng(seed + 1000)
    P0 = model.P0()
    p0 = block.position_m[0] + rng.normal(0.0, math.sqrt(P0[0, 0]), TRIALS)
    v0 = block.velocity_mps[0] + rng.normal(0.0, math.sqrt(P0[1, 1]), TRIALS)
    closed = run_on(block, "closed_loop", model, p0, v0)
    return Run(aid_rate_hz, block, model, p0, v0, closed)


@pytest.fixture(scope="module", params=[1.0, 100.0], ids=["aid_1Hz", "aid_100Hz"])
def mc(request: pytest.FixtureRequest) -> Run:
    return monte_carlo(float(request.param), seed=1)


@pytest.fixture(scope="module")
def mc_1hz() -> Run:
    return monte_carlo(1.0, seed=1)


def mean_nees(errors: Array, covariance: Array) -> Array:
    """ε̄_k, the NEES averaged over trials, shape (N,)."""
    solved = np.linalg.solve(covariance, errors)  # (N, 3, M)
    out: Array = np.einsum("kim,kim->k", errors, solved) / errors.shape[2]
    return out


def test_chi2_interval_is_the_documented_one() -> None:
    assert (round(LO, 3), round(HI, 3)) == (2.670, 3.349)


def test_closed_loop_nees_is_consistent(mc: Run) -> None:
    nees = mean_nees(mc.errors(mc.closed), mc.closed.covariance)
    # Per time index (every 10 ms sample, t ≥ 0): nominally 5 % fall outside the
    # interval; consecutive ε̄_k are correlated, so the fraction fluctuates
    # (measured 1-10 % over seeds 0-2); more than 15 % would be inconsistent.
    outside = float(np.mean((nees < LO) | (nees > HI)))
    time_avg = float(nees[mc.window].mean())
    nis = mc.closed.nis[mc.block.aid_mask & mc.window]
    print(
        f"aid {mc.aid_rate_hz:g} Hz: mean NEES over t >= {SETTLE_S:g} s "
        f"{time_avg:.3f}, per-time outside [{LO:.3f}, {HI:.3f}] {outside:.1%}, "
        f"mean NIS {np.mean(nis):.3f}"
    )
    assert outside < 0.15
    # Time average over t ≥ 10 s: its spread is at most that of one ε̄_k, so the
    # same interval is a conservative test. Measured 3.018 (1 Hz), 3.003 (100 Hz).
    assert LO < time_avg < HI
    # Each trial's aid innovations: NIS is χ²(1), mean 1.
    assert float(np.mean(nis)) == pytest.approx(1.0, abs=0.05)


def test_rms_errors_match_the_reported_sigma(mc: Run) -> None:
    e = mc.errors(mc.closed)[mc.window]
    std = mc.closed.std[mc.window]
    for i, name in enumerate(("position", "velocity", "bias")):
        rms = math.sqrt(float(np.mean(e[:, i] ** 2)))
        sigma = math.sqrt(float(np.mean(std[:, i] ** 2)))
        print(f"{name}: RMS error {rms:.4g}, RMS σ {sigma:.4g}, ratio {rms / sigma:.3f}")
        assert rms == pytest.approx(sigma, rel=0.15), name  # measured within 1 %


def test_a_mistuned_filter_fails_the_same_checks(mc_1hz: Run) -> None:
    """The checks have teeth: a filter that trusts the aid 4x too much fails them."""
    model = ErrorStateModel(position_std_m=1.25)
    tr = mc_1hz.run("closed_loop", model)
    nees = mean_nees(mc_1hz.errors(tr), tr.covariance)
    assert float(nees[mc_1hz.window].mean()) > HI
    e = mc_1hz.errors(tr)[mc_1hz.window, 0]
    rms = math.sqrt(float(np.mean(e**2)))
    sigma = math.sqrt(float(np.mean(tr.std[mc_1hz.window, 0] ** 2)))
    assert rms > 1.15 * sigma


def test_closed_loop_beats_direct_filtered_and_the_raw_aid(mc_1hz: Run) -> None:
    b, w = mc_1hz.block, mc_1hz.window

    def rms(tr: Trajectory) -> float:
        return math.sqrt(float(np.mean((tr.position_m - b.position_m[:, None])[w] ** 2)))

    closed = rms(mc_1hz.closed)
    aided = w & b.aid_mask
    raw_aid = math.sqrt(float(np.mean((b.aid_position_m - b.position_m[:, None])[aided] ** 2)))
    direct, filtered = rms(mc_1hz.run("direct")), rms(mc_1hz.run("filtered"))
    print(
        f"position RMS: closed loop {closed:.3f} m, raw aid {raw_aid:.3f} m, "
        f"direct {direct:.1f} m, filtered {filtered:.1f} m"
    )
    # Measured: closed 1.53 m, raw aid 2.51 m, direct 87 m, filtered 93 m.
    assert raw_aid == pytest.approx(2.5, rel=0.05)
    assert closed < 0.7 * raw_aid
    assert closed < 0.05 * direct
    assert closed < 0.05 * filtered


def test_open_loop_equals_closed_loop_but_its_ins_drifts(mc_1hz: Run) -> None:
    """For this linear model open and closed loop are the same estimator (same P,
    same gains; the outputs differ by the ½Δt² mechanization terms), so neither
    beats the other. What closed loop buys: its INS stays near truth, while the
    open-loop INS (raw accelerometer integrated) drifts without bound, leaving the
    error-state filter to carry a large and growing error — fatal once the error
    model is linearized about the INS, as in any real INS."""
    b, w = mc_1hz.block, mc_1hz.window
    truth = b.position_m[:, None]
    open_loop = mc_1hz.run("open_loop")
    np.testing.assert_array_equal(open_loop.covariance, mc_1hz.closed.covariance)

    def rms(x: Array, sel: NDArray[np.bool_]) -> float:
        return math.sqrt(float(np.mean(x[sel] ** 2)))

    closed_rms = rms(mc_1hz.closed.position_m - truth, w)
    open_rms = rms(open_loop.position_m - truth, w)
    assert closed_rms <= open_rms * (1.0 + 1e-3)
    assert open_rms <= closed_rms * (1.0 + 1e-3)
    # The open loop's INS is DirectIntegration of the raw accelerometer.
    ins = mc_1hz.run("direct").position_m - truth
    closed = mc_1hz.closed.position_m - truth
    t = b.time_s
    quarters = [(t >= lo) & (t < lo + 30.0) for lo in (0.0, 30.0, 60.0, 90.0)]
    ins_rms = [rms(ins, q) for q in quarters]
    closed_rms_q = [rms(closed, q) for q in quarters]
    print(
        f"position RMS closed {closed_rms:.4f} m, open {open_rms:.4f} m; per 30 s: "
        f"open-loop INS {[round(x, 1) for x in ins_rms]} m, "
        f"closed loop {[round(x, 2) for x in closed_rms_q]} m"
    )
    # Measured INS 9, 38, 83, 139 m: growing like t^1.5 (integrated Gauss-Markov bias).
    assert all(later > 1.5 * earlier for earlier, later in itertools.pairwise(ins_rms))
    assert ins_rms[-1] > 50.0
    # Closed-loop INS: 1.49, 1.51, 1.58, 1.51 m — flat.
    assert max(closed_rms_q) < 1.2 * min(closed_rms_q)
    assert max(closed_rms_q) < 2.0


# --- steady state = the discrete algebraic Riccati equation ---


def riccati_prior(Phi: Array, Qd: Array, H: Array, R: Array) -> Array:
    """Steady pre-update covariance X = Φ X Φᵀ - Φ X Hᵀ (H X Hᵀ + R)⁻¹ H X Φᵀ + Q."""
    X: Array = solve_discrete_are(Phi.T, H.T, Qd, R)
    return X


def posterior(P: Array, H: Array, R: Array) -> Array:
    PHt = P @ H.T
    out: Array = P - PHt @ np.linalg.solve(H @ PHt + R, PHt.T)
    return out


def report_dare(aid: str, discretization: str, prior: Array, X: Array, post: Array) -> None:
    worst = float(np.max(np.abs(prior - X) / np.abs(X)))
    before, after = (np.sqrt(np.diag(P)).round(4).tolist() for P in (prior, post))
    print(
        f"aid {aid}, {discretization}: max |P⁻ - X|/|X| = {worst:.1e}; "
        f"σ (p, v, b) before aid {before}, after {after}"
    )


@pytest.mark.parametrize("discretization", ["first_order", "van_loan"])
def test_steady_state_equals_dare_with_aid_at_100_hz(discretization: str) -> None:
    model = ErrorStateModel(discretization=discretization)
    Phi, Qd = model.discrete()
    H, R = model.H(), model.R()
    X = riccati_prior(Phi, Qd, H, R)
    kf = ClosedLoopKF(model)
    for _ in range(100 * 300):  # 300 s: the covariance is data independent
        kf.propagate(0.0, 0.01)
        kf.correct(0.0, 2.5)
    kf.propagate(0.0, 0.01)
    prior = kf.covariance()
    np.testing.assert_allclose(prior, X, rtol=1e-9)
    kf.correct(0.0, 2.5)
    np.testing.assert_allclose(kf.covariance(), posterior(X, H, R), rtol=1e-9)
    report_dare("100 Hz", discretization, prior, X, kf.covariance())


@pytest.mark.parametrize("discretization", ["first_order", "van_loan"])
def test_steady_state_equals_dare_of_the_lifted_system_with_aid_at_1_hz(
    discretization: str,
) -> None:
    """With one aid per 100 steps the filter is periodic; at the aid instants it is
    the time-invariant filter of the 1-s system Φ_L = Φ¹⁰⁰, Q_L = Σ_{j<100} Φʲ Q_d Φʲᵀ."""
    model = ErrorStateModel(discretization=discretization)
    Phi, Qd = model.discrete()
    H, R = model.H(), model.R()
    Phi_L, Q_L = np.eye(3), np.zeros((3, 3))
    for _ in range(100):
        Phi_L, Q_L = Phi @ Phi_L, Phi @ Q_L @ Phi.T + Qd
    np.testing.assert_allclose(Phi_L, np.linalg.matrix_power(Phi, 100), rtol=1e-12, atol=1e-15)
    X = riccati_prior(Phi_L, Q_L, H, R)
    kf = ClosedLoopKF(model)
    for _ in range(300):  # 300 aids
        for _ in range(100):
            kf.propagate(0.0, 0.01)
        kf.correct(0.0, 2.5)
    for _ in range(100):
        kf.propagate(0.0, 0.01)
    prior = kf.covariance()
    np.testing.assert_allclose(prior, X, rtol=1e-9)  # just before the aid
    kf.correct(0.0, 2.5)
    np.testing.assert_allclose(kf.covariance(), posterior(X, H, R), rtol=1e-9)
    report_dare("1 Hz", discretization, prior, X, kf.covariance())
