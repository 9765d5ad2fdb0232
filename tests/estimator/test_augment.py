"""State augmentation for coloured noise (seed eqs. 10-15).

Structure: the block matrices of eqs. 11-12 and 14-15 literally, and the seed's
own 3-state model recovered as eq. 11 applied to [δp, δv] with a Gauss-Markov
bias. Monte Carlo: on data whose noise is coloured, the filter on the augmented
model beats the one that ignores the colouring and is consistent (NEES).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.stats import chi2

from navkf.estimator import ErrorStateModel, KalmanFilter, run_arrays
from navkf.estimator.augment import (
    StateSpace,
    augment_measurement_noise,
    augment_process_noise,
    gauss_markov,
)
from navkf.sim import SimConfig, simulate

Array = NDArray[np.float64]
DT = 0.01


def test_gauss_markov_shaping_filter() -> None:
    F2, G2, Q2 = gauss_markov(2.0, 3.0)
    np.testing.assert_array_equal(F2, [[-0.5]])
    np.testing.assert_array_equal(G2, [[1.0]])
    np.testing.assert_array_equal(Q2, [[2.0 * 9.0 / 2.0]])
    # Exact discretization: Φ = e^{-Δt/τ}, Q_d keeps the stationary variance σ².
    ss = StateSpace(F2, G2, Q2, np.array([[1.0]]), np.zeros((1, 1)))
    Phi, Qd = ss.discrete(0.7)
    assert Phi[0, 0] == pytest.approx(math.exp(-0.35), rel=1e-13)
    assert Qd[0, 0] == pytest.approx(9.0 * (1.0 - math.exp(-0.7)), rel=1e-12)
    with pytest.raises(ValueError, match="tau_s"):
        gauss_markov(0.0, 1.0)


def test_process_noise_augmentation_is_eqs_11_12(rng: np.random.Generator) -> None:
    n1, p1, n2, p2, m = 3, 2, 2, 2, 1
    F1, G1, H1 = rng.normal(size=(n1, n1)), rng.normal(size=(n1, p1)), rng.normal(size=(m, n1))
    F2, G2, H2 = rng.normal(size=(n2, n2)), rng.normal(size=(n2, p2)), rng.normal(size=(p1, n2))
    Q2 = np.diag([0.3, 0.7])
    aug = augment_process_noise(F1, G1, H1, F2, G2, Q2, H2, R=[[0.5]])
    np.testing.assert_array_equal(aug.F[:n1, :n1], F1)
    np.testing.assert_array_equal(aug.F[:n1, n1:], G1 @ H2)
    np.testing.assert_array_equal(aug.F[n1:, :n1], np.zeros((n2, n1)))
    np.testing.assert_array_equal(aug.F[n1:, n1:], F2)
    np.testing.assert_array_equal(aug.G, np.vstack([np.zeros((n1, p2)), G2]))
    np.testing.assert_array_equal(aug.Q, Q2)
    np.testing.assert_array_equal(aug.H, np.hstack([H1, np.zeros((m, n2))]))
    np.testing.assert_array_equal(aug.R, [[0.5]])
    assert aug.state_dim == n1 + n2
    with pytest.raises(ValueError, match="G1 H2"):
        augment_process_noise(F1, G1, H1, F2, G2, Q2, np.ones((3, n2)))
    with pytest.raises(ValueError, match="both"):
        augment_process_noise(F1, G1, H1, F2, G2, Q2, H2, G1_white=G1)


def test_measurement_noise_augmentation_is_eqs_14_15(rng: np.random.Generator) -> None:
    n1, p1, n2, p2, m = 3, 2, 2, 1, 2
    F1, G1, H1 = rng.normal(size=(n1, n1)), rng.normal(size=(n1, p1)), rng.normal(size=(m, n1))
    F2, G2, H2 = rng.normal(size=(n2, n2)), rng.normal(size=(n2, p2)), rng.normal(size=(m, n2))
    Q1, Q2 = np.diag([1.0, 2.0]), np.array([[0.4]])
    aug = augment_measurement_noise(F1, G1, Q1, H1, F2, G2, Q2, H2)
    np.testing.assert_array_equal(aug.F[:n1, :n1], F1)
    np.testing.assert_array_equal(aug.F[n1:, n1:], F2)
    np.testing.assert_array_equal(aug.F[:n1, n1:], 0.0)
    np.testing.assert_array_equal(aug.F[n1:, :n1], 0.0)
    np.testing.assert_array_equal(aug.G[:n1, :p1], G1)
    np.testing.assert_array_equal(aug.G[n1:, p1:], G2)
    np.testing.assert_array_equal(aug.G[:n1, p1:], 0.0)
    np.testing.assert_array_equal(aug.G[n1:, :p1], 0.0)
    np.testing.assert_array_equal(aug.Q, np.diag([1.0, 2.0, 0.4]))
    np.testing.assert_array_equal(aug.H, np.hstack([H1, H2]))  # eq. 15
    np.testing.assert_array_equal(aug.R, np.zeros((m, m)))
    with pytest.raises(ValueError, match="same rows"):
        augment_measurement_noise(F1, G1, Q1, H1, F2, G2, Q2, H2[:1])
    with pytest.raises(ValueError, match="must have shape"):
        StateSpace(F1, G1, Q2, H1, np.zeros((m, m)))


def test_the_seeds_model_is_eq_11_applied_to_a_gauss_markov_bias() -> None:
    """[δp, δv] driven by ã's error (-b - w_a), with b Gauss-Markov, augments to
    exactly the seed's F (eq. 24) and G Q Gᵀ (eq. 25), H = [1 0 0] (eq. 28)."""
    model = ErrorStateModel()
    accel = model.accel
    F2, G2, Q2 = gauss_markov(accel.bias_tau_s, accel.bias_instability_mps2)
    aug = augment_process_noise(
        F1=[[0.0, 1.0], [0.0, 0.0]],
        G1=[[0.0], [-1.0]],  # the coloured part of δv̇ = -b - w_a ...
        H1=[[1.0, 0.0]],
        F2=F2,
        G2=G2,
        Q2=Q2,
        H2=[[1.0]],  # ... is w₁ = b
        R=model.R(),
        G1_white=[[0.0], [-1.0]],  # and the white part w_a
        Q1_white=[[accel.white_psd]],
    )
    np.testing.assert_allclose(aug.F, model.F(), rtol=1e-15)
    np.testing.assert_allclose(
        aug.G @ aug.Q @ aug.G.T, model.G() @ model.Qc() @ model.G().T, rtol=1e-15
    )
    np.testing.assert_array_equal(aug.H, model.H())
    for method in ("first_order", "van_loan"):
        np.testing.assert_allclose(
            aug.discrete(DT, method),
            ErrorStateModel(discretization=method).discrete(DT),
            rtol=1e-13,
            atol=1e-20,
        )


# --- Monte Carlo ---


def batch_kf(
    Phi: Array, Qd: Array, H: Array, R: Array, P0: Array, z: Array, aided: NDArray[np.bool_]
) -> tuple[Array, Array]:
    """The generic filter over M trials sharing one covariance (same aid schedule).

    :class:`KalmanFilter` carries ``P`` and gives the gain; the means of all
    trials, (n, M), are propagated and updated with that gain. ``z`` (N, M) is
    ``p_aid - p_INS`` (open-loop error-state form: the model has no input).
    Returns posterior means (N, n, M) and covariances (N, n, n).
    """
    n, (N, M) = Phi.shape[0], z.shape
    kf = KalmanFilter(np.zeros(n), P0)
    X = np.zeros((n, M))
    means, covs = np.empty((N, n, M)), np.empty((N, n, n))
    for k in range(N):
        if k:
            kf.predict(Phi, Qd)
            X = Phi @ X
        if aided[k]:
            kf.x = np.zeros(n)
            gain = kf.update(np.zeros(1), H, R).gain
            X = X + gain @ (z[k][None, :] - H @ X)
        means[k], covs[k] = X, kf.P
    return means, covs


def nees(errors: Array, covs: Array) -> Array:
    """Trial-averaged NEES per time index, (N,)."""
    out: Array = np.einsum("kim,kim->k", errors, np.linalg.solve(covs, errors)) / errors.shape[2]
    return out


def rms(x: Array) -> float:
    return math.sqrt(float(np.mean(x**2)))


def test_augmented_filter_wins_on_coloured_aid_noise() -> None:
    """Aid at 100 Hz whose noise is Gauss-Markov (σ 2.5 m, τ 2 s) plus white (0.5 m).

    Ignoring the colour: the seed's 3-state filter with R = 2.5² + 0.5² treats 100
    strongly correlated fixes per second as independent. Augmented (eqs. 14-15):
    4 states [δp, δv, b, n], H = [1 0 0 1], R = 0.5². Both use Van Loan and the
    same generic filter. M = 100 trials, 60 s, errors over t ≥ 20 s.
    """
    trials, tau_s, gm_std, white_std = 100, 2.0, 2.5, 0.5
    block = simulate(60.0, SimConfig(trials=trials, seed=21, aid_rate_hz=100.0))
    rng = np.random.default_rng(22)
    N = len(block.stamp_ns)
    phi = math.exp(-DT / tau_s)
    noise = np.empty((N, trials))
    noise[0] = rng.normal(0.0, gm_std, trials)
    drive = rng.normal(0.0, gm_std * math.sqrt(1.0 - phi * phi), (N, trials))
    for k in range(1, N):
        noise[k] = phi * noise[k - 1] + drive[k]
    aid = block.position_m[:, None] + noise + rng.normal(0.0, white_std, (N, trials))
    ins = run_arrays("direct", block.accel_meas_mps2, DT)  # open-loop INS, starts at truth
    z = aid - ins.position_m
    truth = np.stack(
        [
            block.position_m[:, None] - ins.position_m,
            block.velocity_mps[:, None] - ins.velocity_mps,
            block.accel_bias_mps2,
            noise,
        ],
        axis=1,
    )
    model = ErrorStateModel(discretization="van_loan")
    aided = np.ones(N, dtype=bool)

    Phi3, Qd3 = model.discrete(DT)
    R3 = np.array([[gm_std**2 + white_std**2]])
    X3, P3 = batch_kf(Phi3, Qd3, model.H(), R3, model.P0(), z, aided)

    F2, G2, Q2 = gauss_markov(tau_s, gm_std)
    aug = augment_measurement_noise(
        model.F(),
        model.G(),
        model.Qc(),
        model.H(),
        F2,
        G2,
        Q2,
        [[1.0]],
        R_white=[[white_std**2]],
    )
    np.testing.assert_array_equal(aug.H, [[1.0, 0.0, 0.0, 1.0]])
    Phi4, Qd4 = aug.discrete(DT)
    P0_4 = np.diag([*np.diag(model.P0()), gm_std**2])
    X4, P4 = batch_kf(Phi4, Qd4, aug.H, aug.R, P0_4, z, aided)

    w = block.time_s >= 20.0
    e3, e4 = (truth[:, :3] - X3)[w], (truth - X4)[w]
    nees3 = float(nees(truth[:, :3] - X3, P3)[w].mean())
    nees4 = float(nees(truth - X4, P4)[w].mean())
    print(
        f"coloured aid noise, ignored vs augmented: position {rms(e3[:, 0]):.3f} vs "
        f"{rms(e4[:, 0]):.3f} m, velocity {rms(e3[:, 1]):.3f} vs {rms(e4[:, 1]):.3f} m/s, "
        f"bias {rms(e3[:, 2]):.4f} vs {rms(e4[:, 2]):.4f} m/s², "
        f"NEES {nees3:.1f} (3 states) vs {nees4:.3f} (4 states)"
    )
    # Measured: position 2.56 vs 1.97 m, velocity 0.96 vs 0.39 m/s, bias 0.161 vs 0.066.
    assert rms(e4[:, 0]) < 0.85 * rms(e3[:, 0])
    assert rms(e4[:, 1]) < 0.6 * rms(e3[:, 1])
    assert rms(e4[:, 2]) < 0.6 * rms(e3[:, 2])
    # The augmented filter is consistent (4 states, 100 trials) ...
    lo, hi = chi2.ppf([0.025, 0.975], 4 * trials) / trials
    assert lo < nees4 < hi
    assert rms(e4[:, 0]) == pytest.approx(math.sqrt(float(P4[w, 0, 0].mean())), rel=0.15)
    # ... the one ignoring the colour claims σ_p ≈ 0.25 m and is far off (NEES ~ 10²).
    _, hi3 = chi2.ppf([0.025, 0.975], 3 * trials) / trials
    assert nees3 > 10.0 * hi3


def test_augmented_filter_on_coloured_process_noise() -> None:
    """The accelerometer error has a Gauss-Markov bias (the seed's data).

    Ignoring the colour: a 2-state [δp, δv] filter with the error treated as
    white, PSD VRW² + 2σ_BI²T_c (the bias's PSD at zero frequency: the fairest
    white stand-in). Augmented (eqs. 11-12): the seed's 3 states. Aid at 100 Hz;
    M = 100 trials, 90 s, errors over t ≥ 20 s.

    Honest result: over these time scales a T_c = 6 s bias is close to its white
    stand-in, so the augmented filter's RMS gain is modest (measured position
    0.238 vs 0.260 m, velocity 0.142 vs 0.172 m/s; at 1 Hz aid only 2-4 %).
    The stand-in is, however, inconsistent (NEES 1.1 for 2 states: it over-states
    its error) and estimates no bias; the augmented filter is consistent.
    """
    trials = 100
    block = simulate(90.0, SimConfig(trials=trials, seed=31, aid_rate_hz=100.0))
    ins = run_arrays("direct", block.accel_meas_mps2, DT)
    z = block.aid_position_m - ins.position_m
    truth = np.stack(
        [
            block.position_m[:, None] - ins.position_m,
            block.velocity_mps[:, None] - ins.velocity_mps,
            block.accel_bias_mps2,
        ],
        axis=1,
    )
    model = ErrorStateModel(discretization="van_loan")
    accel = model.accel
    F2, G2, Q2 = gauss_markov(accel.bias_tau_s, accel.bias_instability_mps2)
    F1, H1, G1 = [[0.0, 1.0], [0.0, 0.0]], [[1.0, 0.0]], [[0.0], [-1.0]]
    aug = augment_process_noise(
        F1,
        G1,
        H1,
        F2,
        G2,
        Q2,
        [[1.0]],
        R=model.R(),
        G1_white=G1,
        Q1_white=[[accel.white_psd]],
    )
    white_psd = accel.white_psd + 2.0 * accel.bias_instability_mps2**2 * accel.bias_tau_s
    white = StateSpace(np.array(F1), np.array(G1), np.array([[white_psd]]), np.array(H1), model.R())
    aided = block.aid_mask
    X3, P3 = batch_kf(*aug.discrete(DT), aug.H, aug.R, model.P0(), z, aided)
    X2, P2 = batch_kf(*white.discrete(DT), white.H, white.R, model.P0()[:2, :2], z, aided)

    w = block.time_s >= 20.0
    e3, e2 = (truth - X3)[w], (truth[:, :2] - X2)[w]
    nees3 = float(nees(truth - X3, P3)[w].mean())
    nees2 = float(nees(truth[:, :2] - X2, P2)[w].mean())
    print(
        f"coloured process noise, white stand-in vs augmented: position {rms(e2[:, 0]):.3f} "
        f"vs {rms(e3[:, 0]):.3f} m, velocity {rms(e2[:, 1]):.3f} vs {rms(e3[:, 1]):.3f} m/s, "
        f"NEES {nees2:.3f} (2 states) vs {nees3:.3f} (3 states)"
    )
    assert rms(e3[:, 0]) < 0.95 * rms(e2[:, 0])
    assert rms(e3[:, 1]) < 0.9 * rms(e2[:, 1])
    lo3, hi3 = chi2.ppf([0.025, 0.975], 3 * trials) / trials
    assert lo3 < nees3 < hi3
    lo2, _ = chi2.ppf([0.025, 0.975], 2 * trials) / trials
    assert nees2 < lo2
