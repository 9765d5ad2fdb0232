"""Discretization: the seed's first order (eqs. 27, 29) against exact Van Loan.

Oracles: the closed-form transition matrix of the seed's ``F`` and ``Q_d`` by
numerical quadrature of ``∫₀^Δt Φ(s) G Q Gᵀ Φ(s)ᵀ ds`` (scipy.integrate).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.integrate import quad_vec
from scipy.linalg import expm

from navkf.estimator import ErrorStateModel, discretize, first_order, van_loan
from navkf.estimator.discretize import seed_exact

MODEL = ErrorStateModel()
TC = MODEL.accel.bias_tau_s


def phi_closed_form(t: float, tc: float = TC) -> NDArray[np.float64]:
    """e^{F t} for F = [[0,1,0],[0,0,-1],[0,0,-1/T_c]], solved by hand.

    b(t) = e^{-t/T_c} b₀; δv(t) = δv₀ - T_c(1 - e^{-t/T_c}) b₀;
    δp(t) = δp₀ + δv₀ t - (T_c t - T_c²(1 - e^{-t/T_c})) b₀.
    """
    one_minus_decay = -math.expm1(-t / tc)
    return np.array(
        [
            [1.0, t, -(tc * t - tc * tc * one_minus_decay)],
            [0.0, 1.0, -tc * one_minus_decay],
            [0.0, 0.0, math.exp(-t / tc)],
        ]
    )


def qd_quadrature(dt_s: float) -> NDArray[np.float64]:
    GQG = MODEL.G() @ MODEL.Qc() @ MODEL.G().T
    value, _ = quad_vec(
        lambda s: phi_closed_form(s) @ GQG @ phi_closed_form(s).T, 0.0, dt_s, epsrel=1e-13
    )
    return np.asarray(value)


def rel_err(a: NDArray[np.float64], b: NDArray[np.float64]) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_first_order_is_eqs_27_and_29_literally() -> None:
    dt = 0.01
    F, G, Q = MODEL.F(), MODEL.G(), MODEL.Qc()
    Phi, Qd = first_order(F, G, Q, dt)
    np.testing.assert_array_equal(Phi, np.eye(3) + F * dt)  # eq. 27
    expected = 0.5 * (Phi @ G @ Q @ G.T @ Phi.T + G @ Q @ G.T) * dt  # eq. 29
    np.testing.assert_allclose(Qd, expected, rtol=1e-15, atol=0.0)
    np.testing.assert_array_equal(Qd, Qd.T)


@pytest.mark.parametrize("dt_s", [0.01, 1.0, 6.0, 30.0])
def test_van_loan_matches_closed_form_phi_and_quadrature_qd(dt_s: float) -> None:
    Phi, Qd = van_loan(MODEL.F(), MODEL.G(), MODEL.Qc(), dt_s)
    # expm leaves rounding (~1e-15) in the structurally zero lower triangle.
    np.testing.assert_allclose(Phi, phi_closed_form(dt_s), rtol=1e-11, atol=1e-13)
    oracle = qd_quadrature(dt_s)
    np.testing.assert_allclose(Qd, oracle, rtol=1e-9, atol=1e-12 * np.abs(oracle).max())
    assert np.all(np.linalg.eigvalsh(Qd) > -1e-15 * np.abs(Qd).max())


def test_van_loan_on_a_generic_system_matches_expm_quadrature(rng: np.random.Generator) -> None:
    n, p = 4, 2
    F = rng.normal(size=(n, n))
    G = rng.normal(size=(n, p))
    A = rng.normal(size=(p, p))
    Q = A @ A.T
    dt = 0.7
    Phi, Qd = van_loan(F, G, Q, dt)
    np.testing.assert_allclose(Phi, expm(F * dt), rtol=1e-12)
    value, _ = quad_vec(lambda s: expm(F * s) @ G @ Q @ G.T @ expm(F * s).T, 0.0, dt, epsrel=1e-12)
    np.testing.assert_allclose(Qd, value, rtol=1e-9, atol=1e-12)


def test_first_order_agrees_with_van_loan_at_100_hz() -> None:
    Phi1, Qd1 = ErrorStateModel(discretization="first_order").discrete()
    Phi2, Qd2 = van_loan(MODEL.F(), MODEL.G(), MODEL.Qc(), 0.01)
    # Measured 2.9e-5 for both: ‖½F²Δt²‖, i.e. the ½Δt² bias-to-position term.
    assert rel_err(Phi1, Phi2) < 5e-5
    assert rel_err(Qd1, Qd2) < 5e-5
    np.testing.assert_allclose(np.diag(Phi1), np.diag(Phi2), rtol=2e-6)
    # Q₁₁ differs by q_b Δt³/6 (first order: ½ q_b Δt³, exact: q_b Δt³/3): 2.7e-4.
    np.testing.assert_allclose(Qd1[1:, 1:], Qd2[1:, 1:], rtol=5e-4)
    # Stationary bias variance Q₂₂/(1 - Φ₂₂²) of the first-order model vs σ_BI².
    b_var = Qd1[2, 2] / (1.0 - Phi1[2, 2] ** 2)
    assert b_var == pytest.approx(MODEL.accel.bias_instability_mps2**2, rel=1e-3)


def test_first_order_error_is_second_order_in_dt() -> None:
    def err(dt: float) -> float:
        Phi1, _ = first_order(MODEL.F(), MODEL.G(), MODEL.Qc(), dt)
        return rel_err(Phi1, phi_closed_form(dt))

    ratio = err(0.1) / err(0.01)
    assert 90.0 < ratio < 110.0  # ∝ Δt²: the dropped ½F²Δt² term


def test_first_order_breaks_down_for_steps_comparable_to_tc() -> None:
    F, G, Q = MODEL.F(), MODEL.G(), MODEL.Qc()
    print("Δt [s]  ‖ΔΦ‖/‖Φ‖  ‖ΔQd‖/‖Qd‖  Φ₂₂ first order / exact")
    for dt in (0.01, 0.1, 1.0, 3.0, 6.0, 12.0, 15.0):
        (P1, Q1), (P2, Q2) = first_order(F, G, Q, dt), van_loan(F, G, Q, dt)
        print(
            f"{dt:6g}  {rel_err(P1, P2):9.1e}  {rel_err(Q1, Q2):10.1e}  "
            f"{P1[2, 2]:+.3f} / {P2[2, 2]:.3f}"
        )
    # Δt = T_c/2 = 3 s: Φ₂₂ = 1 - Δt/T_c = 0.5 instead of e^{-0.5} = 0.607 (-18 %),
    # Φ (Frobenius) 69 % off and Q_d 94 % off (misses the bias in δp, δv).
    Phi1, Qd1 = first_order(F, G, Q, 3.0)
    Phi2, Qd2 = van_loan(F, G, Q, 3.0)
    assert Phi1[2, 2] == pytest.approx(0.5)
    assert Phi2[2, 2] == pytest.approx(math.exp(-0.5), rel=1e-12)
    assert (Phi2[2, 2] - Phi1[2, 2]) / Phi2[2, 2] > 0.15
    assert rel_err(Phi1, Phi2) > 0.5
    assert rel_err(Qd1, Qd2) > 0.5
    # Δt > T_c: Φ₂₂ < 0, the bias flips sign every step; Δt > 2 T_c: |Φ₂₂| > 1,
    # the propagated bias variance diverges while the exact one stays at σ_BI².
    assert first_order(F, G, Q, 10.0)[0][2, 2] < 0.0
    dt = 15.0
    Phi1, Qd1 = first_order(F, G, Q, dt)
    Phi2, Qd2 = van_loan(F, G, Q, dt)
    assert abs(Phi1[2, 2]) > 1.0
    var1 = var2 = MODEL.accel.bias_instability_mps2**2
    for _ in range(20):
        var1 = Phi1[2, 2] ** 2 * var1 + Qd1[2, 2]
        var2 = Phi2[2, 2] ** 2 * var2 + Qd2[2, 2]
    assert var2 == pytest.approx(MODEL.accel.bias_instability_mps2**2, rel=1e-9)
    assert var1 > 1e6 * var2


def test_model_discrete_uses_its_method_and_step() -> None:
    vl = ErrorStateModel(discretization="van_loan")
    Phi, _ = vl.discrete(2.0)
    np.testing.assert_allclose(Phi, phi_closed_form(2.0), rtol=1e-12, atol=1e-15)
    Phi_fo, _ = ErrorStateModel(discretization="first_order").discrete()
    np.testing.assert_array_equal(Phi_fo, np.eye(3) + MODEL.F() * 0.01)


def test_discretize_rejects_bad_arguments() -> None:
    F, G, Q = MODEL.F(), MODEL.G(), MODEL.Qc()
    with pytest.raises(ValueError, match="dt_s"):
        discretize(F, G, Q, 0.0)
    with pytest.raises(ValueError, match="unknown discretization"):
        discretize(F, G, Q, 0.01, method="tustin")
    Phi, _ = discretize(F, G, Q, 0.5, method="van_loan")
    np.testing.assert_array_equal(Phi, van_loan(F, G, Q, 0.5)[0])


@pytest.mark.parametrize("dt_s", [0.01, 0.0125, 0.1, 0.2, 0.5, 1.0])
def test_the_default_is_exact_for_every_step_the_pipeline_takes(dt_s: float) -> None:
    # steps of the filter period, of slower sensors, and dropouts up to max_time_jump_s (1 s)
    default = ErrorStateModel()
    assert default.discretization == "van_loan"
    Phi, Qd = default.discrete(dt_s)
    assert rel_err(Phi, phi_closed_form(dt_s)) < 1e-12
    assert rel_err(Qd, qd_quadrature(dt_s)) < 1e-9
    # the seed's first order, for contrast: fine at 100 Hz, far off over the longest step
    Phi1, _ = ErrorStateModel(discretization="first_order").discrete(dt_s)
    err = rel_err(Phi1, phi_closed_form(dt_s))  # ‖ΔΦ‖/‖Φ‖, measured 2.9e-5 at 0.01 s
    assert (err < 1e-4) if dt_s <= 0.0125 else (err > 2e-3)
    if dt_s == 1.0:
        assert 0.2 < err < 0.25  # the 22 % of docs/estimator.md


@pytest.mark.parametrize("dt_s", [1e-6, 1e-3, 0.01, 0.0125, 0.1, 1.0, 6.0, 30.0, 600.0])
def test_seed_exact_matches_the_closed_form_and_quadrature_oracles(dt_s: float) -> None:
    # what ErrorStateModel.discrete runs for "van_loan": no matrix exponential
    Phi, Qd = seed_exact(TC, MODEL.accel.white_psd, MODEL.accel.bias_psd, dt_s)
    assert rel_err(Phi, phi_closed_form(dt_s)) < 1e-14
    # quad_vec's tolerance is relative to the whole matrix: its tiny elements (Q₀₂ ∝ Δt³)
    # are checked elementwise against Van Loan in the next test
    assert rel_err(Qd, qd_quadrature(dt_s)) < 1e-12
    np.testing.assert_allclose(Qd, Qd.T, rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(Qd) > -1e-18 * np.max(np.abs(Qd)))  # PSD to rounding


def test_seed_exact_equals_van_loan_where_the_matrix_exponential_works() -> None:
    for dt_s in (1e-6, 0.001, 0.01, 0.25, 1.0, 6.0):
        Phi, Qd = seed_exact(TC, MODEL.accel.white_psd, MODEL.accel.bias_psd, dt_s)
        Phi_vl, Qd_vl = van_loan(MODEL.F(), MODEL.G(), MODEL.Qc(), dt_s)
        assert rel_err(Phi, Phi_vl) < 1e-14
        # elementwise: Q₀₂ at 1e-6 s is -2.6e-22, checked to 1e-12 of itself
        np.testing.assert_allclose(Qd, Qd_vl, rtol=1e-12, atol=0)
    # ... which stops working for steps of many T_c (e^{+Δt/T_c} in the Van Loan matrix):
    # the closed form does not
    with np.errstate(all="ignore"):
        _, Qd_vl = van_loan(MODEL.F(), MODEL.G(), MODEL.Qc(), 600.0)
    _, Qd = seed_exact(TC, MODEL.accel.white_psd, MODEL.accel.bias_psd, 600.0)
    assert not rel_err(Qd_vl, qd_quadrature(600.0)) < 1e-6
    assert rel_err(Qd, qd_quadrature(600.0)) < 1e-12


def test_the_model_runs_seed_exact_for_van_loan() -> None:
    model = ErrorStateModel()  # van_loan, the default
    Phi, Qd = model.discrete(0.01)
    Phi_x, Qd_x = seed_exact(TC, model.accel.white_psd, model.accel.bias_psd, 0.01)
    np.testing.assert_array_equal(Phi, Phi_x)
    np.testing.assert_array_equal(Qd, Qd_x)
    with pytest.raises(ValueError, match="dt_s"):
        seed_exact(TC, 1.0, 1.0, 0.0)
