"""Monte Carlo: the closed-loop filter is consistent, optimal and better than the others.

M = 200 seeded trials of the seed's scenario (sinusoid, 100 Hz accelerometer,
position aid at 1 Hz or 100 Hz), vectorized over trials: one ``simulate`` and
one ``run_arrays`` call of shape (N, M). Each trial starts with an initial
error drawn from the filter's own ``P₀`` (the simulator already draws
``b₀ ~ N(0, σ_BI²)``), so the filter's claim is true from t = 0.

Consistency over t ≥ 10 s is judged by :mod:`tests.estimator._consistency`:
time averages over ~11 000 strongly correlated steps get bands from batch
means over the independent trials (NEES 3 ± ~0.15, not the one-step χ² band
[2.670, 3.349], which is ~10× too wide for such an average); the NIS mean gets
the exact χ²(n)/n band; RMS error / RMS σ must be 1.00 ± 0.03.
``tests/estimator/test_mistuning.py`` shows that mistuned filters fail them.

Per time index, ``M ε̄_k = Σ_trials ε`` is χ²(3M) for a consistent filter: its
two-sided 95 % interval for ε̄_k is ``[χ²₀.₀₂₅(3M), χ²₀.₉₇₅(3M)] / M`` =
[2.670, 3.349] for M = 200 — the right band for ONE step, used as such below.
"""

from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.linalg import solve_discrete_are
from scipy.stats import chi2

from navkf.estimator import ClosedLoopKF, ErrorStateModel, Trajectory
from navkf.sim import SimConfig
from tests.estimator._consistency import (
    MonteCarlo,
    consistency,
    errors,
    monte_carlo,
    nees_per_step,
)

Array = NDArray[np.float64]
TRIALS = 200
LO, HI = chi2.ppf([0.025, 0.975], 3 * TRIALS) / TRIALS


@pytest.fixture(scope="module", params=[1.0, 100.0], ids=["aid_1Hz", "aid_100Hz"])
def mc(request: pytest.FixtureRequest) -> MonteCarlo:
    return monte_carlo(SimConfig(trials=TRIALS, seed=1, aid_rate_hz=float(request.param)))


@pytest.fixture(scope="module")
def mc_1hz() -> MonteCarlo:
    return monte_carlo(SimConfig(trials=TRIALS, seed=1, aid_rate_hz=1.0))


def test_chi2_interval_is_the_documented_one() -> None:
    assert (round(LO, 3), round(HI, 3)) == (2.670, 3.349)


def test_closed_loop_is_consistent(mc: MonteCarlo) -> None:
    tr = mc.run()
    result = consistency(mc.block, tr, mc.window)
    print(f"aid {mc.config.aid_rate_hz:g} Hz, t >= {mc.settle_s:g} s:\n{result}")
    assert result.failed == []
    # The band is sized for the average: far narrower than the one-step χ² band.
    nees = result.get("NEES")
    assert nees.hi - nees.lo < 0.5 * (HI - LO)
    # Per time index (every 10 ms sample, t ≥ 0) ε̄_k is χ²(3M)/M: nominally 5 %
    # fall outside [LO, HI]; consecutive ε̄_k are correlated, so the fraction
    # fluctuates (measured 1-10 % over seeds 0-2); more than 15 % is inconsistent.
    per_step = nees_per_step(errors(mc.block, tr), tr.covariance).mean(axis=1)
    outside = float(np.mean((per_step < LO) | (per_step > HI)))
    print(f"per-step NEES outside [{LO:.3f}, {HI:.3f}]: {outside:.1%}")
    assert 0.0 < outside < 0.15


def test_closed_loop_beats_direct_filtered_and_the_raw_aid(mc_1hz: MonteCarlo) -> None:
    b, w = mc_1hz.block, mc_1hz.window

    def rms(tr: Trajectory) -> float:
        return math.sqrt(float(np.mean((tr.position_m - b.position_m[:, None])[w] ** 2)))

    closed = rms(mc_1hz.run())
    aided = w & b.aid_mask
    raw_aid = math.sqrt(float(np.mean((b.aid_position_m - b.position_m[:, None])[aided] ** 2)))
    direct, filtered = rms(mc_1hz.run(approach="direct")), rms(mc_1hz.run(approach="filtered"))
    print(
        f"position RMS: closed loop {closed:.3f} m, raw aid {raw_aid:.3f} m, "
        f"direct {direct:.1f} m, filtered {filtered:.1f} m"
    )
    # Measured: closed 1.53 m, raw aid 2.51 m, direct 87 m, filtered 93 m.
    assert raw_aid == pytest.approx(2.5, rel=0.05)
    assert closed < 0.7 * raw_aid
    assert closed < 0.05 * direct
    assert closed < 0.05 * filtered


def test_open_loop_equals_closed_loop_but_its_ins_drifts(mc_1hz: MonteCarlo) -> None:
    """For this linear model open and closed loop are the same estimator (same P,
    same gains; the outputs differ by the ½Δt² mechanization terms), so neither
    beats the other. What closed loop buys: its INS stays near truth, while the
    open-loop INS (raw accelerometer integrated) drifts without bound, leaving the
    error-state filter to carry a large and growing error — fatal once the error
    model is linearized about the INS, as in any real INS."""
    b, w = mc_1hz.block, mc_1hz.window
    truth = b.position_m[:, None]
    open_loop = mc_1hz.run(approach="open_loop")
    closed_loop = mc_1hz.run()
    np.testing.assert_array_equal(open_loop.covariance, closed_loop.covariance)

    def rms(x: Array, sel: NDArray[np.bool_]) -> float:
        return math.sqrt(float(np.mean(x[sel] ** 2)))

    closed_rms = rms(closed_loop.position_m - truth, w)
    open_rms = rms(open_loop.position_m - truth, w)
    assert closed_rms <= open_rms * (1.0 + 1e-3)
    assert open_rms <= closed_rms * (1.0 + 1e-3)
    # The open loop's INS is DirectIntegration of the raw accelerometer.
    ins = mc_1hz.run(approach="direct").position_m - truth
    closed = closed_loop.position_m - truth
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


ESTIMATOR_DOC = Path(__file__).resolve().parents[2] / "docs" / "estimator.md"


def docs_dare_rows() -> dict[tuple[str, str], list[str]]:
    """docs/estimator.md's *Steady state = DARE* table: (aid, discretization) → its cells."""
    text = ESTIMATOR_DOC.read_text(encoding="utf-8")
    table = re.search(r"\| aid \| discretization \| max rel\. diff.*\n\|[-|]+\n((?:\|.*\n)+)", text)
    assert table is not None, "docs/estimator.md: the DARE table is missing or reformatted"
    rows = {}
    for line in table[1].splitlines():
        aid, discretization, *cells = (c.strip() for c in line.strip("|").split("|"))
        rows[aid, discretization] = cells
    return rows


def report_dare(aid: str, discretization: str, prior: Array, X: Array, post: Array) -> None:
    """Print the figures and check that docs/estimator.md's DARE table quotes them."""
    worst = float(np.max(np.abs(prior - X) / np.abs(X)))
    before, after = (", ".join(f"{s:.4f}" for s in np.sqrt(np.diag(P))) for P in (prior, post))
    print(
        f"aid {aid}, {discretization}: max |P⁻ - X|/|X| = {worst:.1e}; "
        f"σ (p, v, b) before aid {before}, after {after}"
    )
    quoted, *sigmas = docs_dare_rows()[aid, discretization]
    assert sigmas == [before, after], "docs/estimator.md DARE table drifted"
    # the residual is round-off: its digits move with the BLAS build and the CPU (7.8e-13 on
    # one machine, 8.0e-13 on the next), its decade does not; a real disagreement is >= 1e-9
    assert worst < 1e-10 and abs(math.log10(worst / float(quoted))) < 1.0, (
        f"docs/estimator.md DARE table: rel. diff {worst:.1e} against {quoted} quoted"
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
