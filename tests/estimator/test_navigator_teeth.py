"""Navigator cases that survived mutations of the code: thresholds pinned from both
sides, the delayed-aid time shift under a ramping acceleration, the prior after a
re-initialisation. Public API only (``on_accel``, ``on_position``, ``estimate``,
``counters``, ``last_nis``); oracles are the plain :class:`ClosedLoopKF`.
"""

from __future__ import annotations

import math

import pytest

from navkf.estimator import ClosedLoopKF, ErrorStateModel
from navkf.estimator.config import AccelOutcome, AidOutcome, NavigatorConfig
from navkf.estimator.navigator import Navigator

T = 10_000_000  # 100 Hz step [ns]
S = 1_000_000_000


def steady(nav: Navigator, seconds: int, accel_mps2: float = 0.0, aid_std_m: float = 2.5) -> int:
    """Static truth at 0 m: accelerometer every step, an aid of 0 m every second."""
    k = 0
    for k in range(seconds * 100 + 1):
        nav.on_accel(k * T, accel_mps2)
        if k % 100 == 0:
            nav.on_position(k * T, 0.0, aid_std_m)
    return k


# -- the χ² gate -------------------------------------------------------------------------


@pytest.mark.parametrize("gate", [16.0, 9.0])
def test_gate_accepts_just_below_and_rejects_just_above(gate: float) -> None:
    """Aids with NIS = gate·(1 ± 2e-6) at the filter time: S = σ_p² + σ_aid² from the estimate."""
    nav = Navigator(NavigatorConfig(nis_gate=gate, initial_position_m=0.0))
    k = steady(nav, 20) + 1
    nav.on_accel(k * T, 0.0)
    est = nav.estimate()
    assert est.stamp_ns == k * T
    std_m = 2.0
    root_s = math.sqrt(est.position_std_m**2 + std_m**2)
    edge = math.sqrt(gate) * root_s  # |z| at which NIS = gate
    above = nav.on_position(k * T, est.position_m + edge * (1 + 1e-6), std_m)
    assert above is AidOutcome.REJECTED_GATE
    assert nav.estimate()[:8] == est[:8]  # a rejected aid changes no number (status: degraded)
    below = nav.on_position(k * T, est.position_m - edge * (1 - 1e-6), std_m)
    assert below is AidOutcome.ACCEPTED
    assert nav.last_nis == pytest.approx(gate * (1 - 1e-6) ** 2, rel=1e-9)
    c = nav.counters
    assert (c["aid_rejected_gate"], c["aid_accepted"], c["aid_reset"]) == (1, 22, 0)


# -- delayed aid between two steps, ramping acceleration --------------------------------


def ramp_mps2(k: int) -> float:
    """Mean acceleration of step k: a ramp of 4 m/s³, so consecutive steps differ."""
    return 4.0 * (k - 0.5) * 0.01


@pytest.mark.parametrize("tau_ns", [3_700_000, 9_999_000, 1_000])
def test_delayed_aid_between_steps_equals_an_independent_split_filter(tau_ns: int) -> None:
    """An aid stamped s_j + τ, delivered 0.2 s late while accelerating.

    Oracle: the plain filter stepped to s_j; a copy of it stepped on by τ with
    the acceleration of step j+1 gives the position at the aid's time, hence the
    residual r; the aid is applied at s_j with that residual and S = P₀₀(s_j) + R
    (the Navigator's documented choice), then the later steps are re-run.
    """
    model = ErrorStateModel()
    j, late, n = 120, 20, 200
    nav = Navigator(NavigatorConfig(model=model, initial_position_m=0.0, initial_velocity_mps=3.0))
    aid_stamp = j * T + tau_ns
    aid_m, std_m = 3.0 * 1.2 + 1.5, 2.0  # ~1.5 m off the INS
    nav.on_accel(0, 0.0)
    for k in range(1, n + 1):
        nav.on_accel(k * T, ramp_mps2(k))
        if k == j + late:
            assert nav.on_position(aid_stamp, aid_m, std_m) is AidOutcome.ACCEPTED

    ref = ClosedLoopKF(model, position_m=0.0, velocity_mps=3.0)
    for k in range(1, j + 1):
        ref.propagate(ramp_mps2(k), 0.01)
    split = ClosedLoopKF(model)
    split.restore(ref.snapshot())
    split.propagate(ramp_mps2(j + 1), tau_ns / 1e9)
    residual = aid_m - split.position_m
    s_m2 = ref.covariance()[0, 0] + std_m**2
    ref.correct(ref.position_m + residual, std_m)
    for k in range(j + 1, n + 1):
        ref.propagate(ramp_mps2(k), 0.01)

    assert nav.last_nis == pytest.approx(residual**2 / s_m2, rel=1e-9)
    est = nav.estimate()
    got = (est.position_m, est.velocity_mps, est.accel_bias_mps2)
    want = (ref.position_m, ref.velocity_mps, ref.accel_bias_mps2)
    assert got == pytest.approx(want, rel=1e-12, abs=1e-12)
    sigma = (est.position_std_m, est.velocity_std_mps, est.accel_bias_std_mps2)
    assert sigma == pytest.approx(ref.stds(), rel=1e-12)


# -- re-initialisation: the bias and its σ go back to the prior -------------------------


@pytest.mark.parametrize("initial_bias_std_mps2", [None, 0.02])
def test_reinitialisation_restores_the_bias_prior(initial_bias_std_mps2: float | None) -> None:
    """A converged bias (0.3 m/s², σ_b 0.043 m/s²) must not survive a new time base."""
    model = ErrorStateModel(initial_bias_std_mps2=initial_bias_std_mps2)
    prior = model.accel.bias_instability_mps2 if initial_bias_std_mps2 is None else 0.02
    nav = Navigator(NavigatorConfig(model=model, initial_position_m=0.0))
    for k in range(3001):  # 30 s at rest with a 0.3 m/s² bias; precise aids at 10 Hz
        nav.on_accel(k * T, 0.3)
        if k % 10 == 0:
            nav.on_position(k * T, 0.0, 0.05)
    before = nav.estimate()
    assert before.accel_bias_mps2 > 0.2  # 0.23: the Gauss-Markov prior pulls it towards 0
    assert abs(before.accel_bias_std_mps2 - prior) > 0.3 * prior
    # a new timeline 100 s later that persists: the filter re-initialises on it
    outcome, est = AccelOutcome.STEP, None
    k = 0
    for k in range(1, 201):
        outcome, est = nav.on_accel(3000 * T + 100 * S + k * T, 0.3)
        if outcome is AccelOutcome.REINITIALIZED:
            break
    assert outcome is AccelOutcome.REINITIALIZED and est is not None, f"no re-init in {k} samples"
    assert nav.counters["reinitialisations"] == 1
    assert est.accel_bias_mps2 == 0.0
    assert est.accel_bias_std_mps2 == pytest.approx(prior, rel=1e-12)
    assert math.isnan(est.position_m) and est.status == "initializing"
    assert est.velocity_std_mps == nav.config.reinit_velocity_std_mps
    # and the next steps start from there: no bias until an aid observes one
    _, after = nav.on_accel(3000 * T + 100 * S + (k + 1) * T, 0.3)
    assert after is not None and after.accel_bias_mps2 == 0.0
    fresh = ClosedLoopKF(model)  # a new filter one step on: σ_b depends on P₂₂ alone
    fresh.propagate(0.3, 0.01)
    assert after.accel_bias_std_mps2 == pytest.approx(fresh.stds()[2], rel=1e-12)
