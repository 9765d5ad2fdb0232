"""The seed's error-state model: defaults, SI conversions and eqs. 20, 24, 25, 28 literally."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navkf.estimator import STANDARD_GRAVITY_MPS2, AccelErrorModel, ErrorStateModel


def test_standard_gravity_is_the_conventional_value() -> None:
    assert STANDARD_GRAVITY_MPS2 == 9.80665


def test_defaults_are_the_seeds_datasheet_values_in_si() -> None:
    accel = AccelErrorModel()
    # VRW = 1 mg/√Hz, BI = 7 mg, Tc = 6 s (seed, "Accelerometer specs").
    assert accel.vrw_mps2_per_rthz == pytest.approx(1e-3 * 9.80665, rel=1e-15)
    assert accel.bias_instability_mps2 == pytest.approx(7e-3 * 9.80665, rel=1e-15)
    assert accel.bias_tau_s == 6.0
    assert accel == AccelErrorModel.from_datasheet()
    model = ErrorStateModel()
    assert model.position_std_m == 2.5
    assert model.rate_hz == 100.0
    assert model.dt_s == 0.01
    assert model.discretization == "van_loan"  # exact: right for every step length


def test_from_datasheet_converts_mg_with_the_given_gravity() -> None:
    accel = AccelErrorModel.from_datasheet(2.0, 3.0, 10.0, gravity_mps2=10.0)
    assert accel.vrw_mps2_per_rthz == pytest.approx(0.02, rel=1e-15)
    assert accel.bias_instability_mps2 == pytest.approx(0.03, rel=1e-15)
    assert accel.bias_tau_s == 10.0
    with pytest.raises(ValueError, match="gravity_mps2"):
        AccelErrorModel.from_datasheet(gravity_mps2=0.0)


def test_noise_densities_follow_eq_20_and_the_white_variance_fs_vrw2() -> None:
    accel = AccelErrorModel.from_datasheet(1.0, 7.0, 6.0)
    vrw = 1e-3 * 9.80665
    sigma_bi = 7e-3 * 9.80665
    assert accel.white_psd == pytest.approx(vrw**2, rel=1e-15)
    assert accel.bias_psd == pytest.approx(2.0 * sigma_bi**2 / 6.0, rel=1e-15)  # eq. 20
    # "w_a ... zero mean WGN with variance F_s · VRW²": per-sample std at 100 Hz.
    assert accel.white_std_mps2(100.0) == pytest.approx(math.sqrt(100.0 * vrw**2), rel=1e-15)
    assert accel.white_std_mps2(100.0) == pytest.approx(0.0980665, rel=1e-12)


def test_F_G_Q_H_R_are_eqs_24_25_28_literally() -> None:
    tc = 6.0
    vrw = 1e-3 * 9.80665
    sigma_bi = 7e-3 * 9.80665
    model = ErrorStateModel()
    np.testing.assert_array_equal(
        model.F(), [[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0 / tc]]
    )
    np.testing.assert_array_equal(model.G(), [[0.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(
        model.Qc(),
        [[0.0, 0.0, 0.0], [0.0, vrw**2, 0.0], [0.0, 0.0, 2.0 * sigma_bi**2 / tc]],
        rtol=1e-15,
        atol=0.0,
    )
    np.testing.assert_array_equal(model.H(), [[1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(model.R(), [[2.5**2]])
    np.testing.assert_array_equal(model.R(4.0), [[16.0]])


def test_error_dynamics_match_eqs_22_23() -> None:
    """ẋ = F x + G w reproduces δṗ = δv, δv̇ = -b - w_a, ḃ = -b/T_c + w_b."""
    model = ErrorStateModel()
    dp, dv, b, w_a, w_b = 0.3, -1.2, 0.05, 0.7, -0.02
    xdot = model.F() @ [dp, dv, b] + model.G() @ [0.0, w_a, w_b]
    np.testing.assert_allclose(xdot, [dv, -b - w_a, -b / 6.0 + w_b], rtol=1e-15)


def test_everything_is_overridable() -> None:
    accel = AccelErrorModel(vrw_mps2_per_rthz=0.5, bias_instability_mps2=0.2, bias_tau_s=3.0)
    model = ErrorStateModel(
        accel=accel,
        position_std_m=1.5,
        rate_hz=50.0,
        discretization="van_loan",
        initial_position_std_m=4.0,
        initial_velocity_std_mps=0.5,
        initial_bias_std_mps2=0.01,
    )
    assert model.dt_s == pytest.approx(0.02)
    assert model.F()[2, 2] == pytest.approx(-1.0 / 3.0)
    np.testing.assert_allclose(np.diag(model.Qc()), [0.0, 0.25, 2 * 0.04 / 3.0], rtol=1e-15)
    np.testing.assert_array_equal(model.R(), [[2.25]])
    np.testing.assert_allclose(model.P0(), np.diag([16.0, 0.25, 1e-4]), rtol=1e-15)
    Phi, _ = model.discrete()
    assert Phi[2, 2] == pytest.approx(math.exp(-0.02 / 3.0), rel=1e-13)  # van_loan selected


def test_initial_bias_prior_defaults_to_the_bias_instability() -> None:
    model = ErrorStateModel()
    np.testing.assert_allclose(
        model.P0(), np.diag([2.5**2, 0.1**2, (7e-3 * 9.80665) ** 2]), rtol=1e-15
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"vrw_mps2_per_rthz": 0.0},
        {"bias_instability_mps2": -1.0},
        {"bias_tau_s": math.inf},
        {"bias_tau_s": math.nan},
    ],
)
def test_accel_model_rejects_bad_values(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        AccelErrorModel(**kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"position_std_m": 0.0},
        {"rate_hz": -100.0},
        {"initial_velocity_std_mps": math.nan},
        {"discretization": "euler"},
        {"initial_bias_std_mps2": -0.1},
    ],
)
def test_error_state_model_rejects_bad_values(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        ErrorStateModel(**kwargs)  # type: ignore[arg-type]
