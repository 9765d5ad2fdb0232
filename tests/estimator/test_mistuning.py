"""The consistency checks have teeth: a mistuned filter fails them.

The simulator is left unchanged; only the FILTER's model is mistuned, one
parameter at a time, by ×2 and ×0.5. Each case names the checks of
:mod:`tests.estimator._consistency` that must fail and in which direction
(an over-cautious filter has too small errors for its σ, an over-confident
one too large), measured with M = 200 trials × 120 s, seed 1:

* seed scenario (VRW 1 mg/√Hz, BI 7 mg, T_c 6 s, σ_p 2.5 m, aid 1 Hz):
  mean NEES (band ≈ 3 ± 0.15) BI ×2 → 1.74, ×0.5 → 8.26; σ_p ×2 → 2.10,
  ×0.5 → 6.94; T_c ×2 → 3.68. T_c ×0.5 leaves the NEES at 2.97 (its errors
  trade between the states) but gives position RMS/σ 1.053, velocity 1.116
  and mean NIS 1.048 (band [0.969, 1.032]).
  VRW ×2 / ×0.5 → NEES 2.99 / 3.03: at these noise levels the bias, not the
  white noise, drives the error between 1 Hz aids, so no check can see VRW.
* VRW-dominated scenario (VRW 10 mg/√Hz, BI 0.5 mg, aid 10 Hz): VRW ×2 →
  NEES 2.26, ×0.5 → 5.93 (band ≈ 3 ± 0.11).
"""

from __future__ import annotations

import dataclasses

import pytest

from navkf.estimator import AccelErrorModel, ErrorStateModel
from navkf.sim import SimConfig
from tests.estimator._consistency import Consistency, MonteCarlo, monte_carlo

pytestmark = pytest.mark.slow

TRIALS = 200
VRW_DOMINATED = SimConfig(
    trials=TRIALS,
    seed=1,
    aid_rate_hz=10.0,
    accel=AccelErrorModel.from_datasheet(vrw_mg_per_rthz=10.0, bias_instability_mg=0.5),
)


@pytest.fixture(scope="module")
def seed_mc() -> MonteCarlo:
    return monte_carlo(SimConfig(trials=TRIALS, seed=1))


@pytest.fixture(scope="module")
def vrw_mc() -> MonteCarlo:
    return monte_carlo(VRW_DOMINATED)


def mistuned(model: ErrorStateModel, parameter: str, factor: float) -> ErrorStateModel:
    a = model.accel
    scale = {parameter: factor}
    accel = AccelErrorModel(
        vrw_mps2_per_rthz=a.vrw_mps2_per_rthz * scale.get("vrw", 1.0),
        bias_instability_mps2=a.bias_instability_mps2 * scale.get("bi", 1.0),
        bias_tau_s=a.bias_tau_s * scale.get("tc", 1.0),
    )
    return dataclasses.replace(
        model, accel=accel, position_std_m=model.position_std_m * scale.get("sigma_p", 1.0)
    )


def assert_fails(result: Consistency, low: list[str], high: list[str]) -> None:
    """``low`` checks below their band, ``high`` above it."""
    for name in low:
        check = result.get(name)
        assert check.value < check.lo, f"{check} should be below its band"
    for name in high:
        check = result.get(name)
        assert check.value > check.hi, f"{check} should be above its band"
    assert result.failed


def test_the_unmistuned_filter_passes(seed_mc: MonteCarlo, vrw_mc: MonteCarlo) -> None:
    """The control: the same checks on the true model pass in both scenarios."""
    for mc in (seed_mc, vrw_mc):
        result = mc.consistency()
        print(f"{mc.config.accel}, aid {mc.config.aid_rate_hz:g} Hz:\n{result}")
        assert result.failed == []


# (parameter, factor): (checks below their band, checks above their band)
SEED_CASES = {
    ("bi", 2.0): (["NEES", "bias RMS/σ"], ["bias within 1σ"]),
    ("bi", 0.5): (["bias within 1σ"], ["NEES", "NIS", "bias RMS/σ"]),
    ("sigma_p", 2.0): (["NEES", "NIS", "position RMS/σ"], ["position within 1σ"]),
    ("sigma_p", 0.5): (["position within 1σ"], ["NEES", "NIS", "position RMS/σ"]),
    ("tc", 2.0): (["bias within 1σ"], ["NEES", "bias RMS/σ"]),
    ("tc", 0.5): (["velocity within 1σ"], ["NIS", "position RMS/σ", "velocity RMS/σ"]),
}


@pytest.mark.parametrize(("parameter", "factor"), list(SEED_CASES), ids=lambda v: str(v))
def test_mistuned_filter_fails_consistency(
    seed_mc: MonteCarlo, parameter: str, factor: float
) -> None:
    result = seed_mc.consistency(mistuned(seed_mc.true_model, parameter, factor))
    print(f"{parameter} x{factor:g}: failed {result.failed}\n{result}")
    assert_fails(result, *SEED_CASES[parameter, factor])


@pytest.mark.parametrize(
    ("factor", "low", "high"),
    [
        (2.0, ["NEES", "NIS", "velocity RMS/σ"], ["velocity within 1σ"]),
        (0.5, ["velocity within 1σ"], ["NEES", "NIS", "velocity RMS/σ"]),
    ],
)
def test_mistuned_vrw_fails_where_vrw_dominates(
    vrw_mc: MonteCarlo, factor: float, low: list[str], high: list[str]
) -> None:
    result = vrw_mc.consistency(mistuned(vrw_mc.true_model, "vrw", factor))
    print(f"vrw x{factor:g}: failed {result.failed}\n{result}")
    assert_fails(result, low, high)
