"""An accelerometer dropout bridged by one step: its σ covers what the vehicle did unseen.

The step after a gap integrates the one reading that ends it over the whole gap; what the
vehicle did meanwhile is unknown by ``unobserved_accel_std_mps2`` (σ_m): an acceleration
error held over the step, ``[T⁴/4, T³/2; T³/2, T²]·σ_m²`` on position and velocity. Oracles:
the covariance in closed form from the model's own (Φ, Q_d) in NumPy, and the truth of a
manoeuvre nobody saw.
"""

from __future__ import annotations

import numpy as np
import pytest

from navkf.estimator import ErrorStateModel
from navkf.estimator.config import AidOutcome, NavigatorConfig
from navkf.estimator.navigator import Navigator

STEP_NS = 10_000_000  # 100 Hz
S = 1_000_000_000


def _config(**kw: float) -> NavigatorConfig:
    return NavigatorConfig(
        model=ErrorStateModel(), initial_position_m=0.0, max_time_jump_s=5.0, **kw
    )


def _matrix(P: tuple[float, ...]) -> np.ndarray:
    p00, p01, p02, p11, p12, p22 = P
    return np.array([[p00, p01, p02], [p01, p11, p12], [p02, p12, p22]])


def _at_rest(nav: Navigator, rng: np.random.Generator, until_s: float) -> int:
    """Still vehicle, noisy readings, GNSS at 5 Hz; returns the last stamp [ns]."""
    k = 0
    stamp = 0
    while stamp < until_s * S:
        stamp = k * STEP_NS
        nav.on_accel(stamp, float(rng.normal(0.0, 0.02)))
        if k % 20 == 0:
            outcome = nav.on_position(stamp, float(rng.normal(0.0, 0.3)), 0.3)
            assert outcome in (AidOutcome.ACCEPTED, AidOutcome.INITIALIZED)
        k += 1
    return stamp


@pytest.mark.parametrize(("gap_s", "std_mps2"), [(3.0, 1.0), (0.5, 1.0), (3.0, 0.25)])
def test_the_bridging_step_adds_an_acceleration_error_held_over_the_gap(
    gap_s: float, std_mps2: float
) -> None:
    nav = Navigator(_config(unobserved_accel_std_mps2=std_mps2))
    last = _at_rest(nav, np.random.default_rng(5), 10.0)
    before = _matrix(nav.kf.P)
    nav.on_accel(last + round(gap_s * S), 0.0)
    assert nav.counters["accel_dropouts"] == 1
    phi, q = nav.config.model.discrete(gap_s)
    T, w = gap_s, std_mps2**2
    unseen = w * np.array([[T**4 / 4, T**3 / 2, 0.0], [T**3 / 2, T**2, 0.0], [0.0, 0.0, 0.0]])
    expected = phi @ before @ phi.T + q + unseen
    np.testing.assert_allclose(_matrix(nav.kf.P), expected, rtol=1e-9, atol=1e-15)


def test_a_short_step_of_a_missing_sample_is_no_dropout_and_adds_nothing() -> None:
    nav = Navigator(_config())
    last = _at_rest(nav, np.random.default_rng(6), 5.0)
    before = _matrix(nav.kf.P)
    nav.on_accel(last + 2 * STEP_NS, 0.0)  # one sample lost: 20 ms, below accel_timeout_s
    assert nav.counters["accel_dropouts"] == 0
    phi, q = nav.config.model.discrete(0.02)
    np.testing.assert_allclose(_matrix(nav.kf.P), phi @ before @ phi.T + q, rtol=1e-9)


def test_a_manoeuvre_nobody_saw_stays_within_3_sigma_and_the_next_fixes_are_taken() -> None:
    # +1.5 m/s² for the 3 s the accelerometer is silent, coasting after: the filter cannot
    # know the 4.5 m/s and 6.75 m, and must say so rather than refuse the fixes that show it
    rng = np.random.default_rng(7)
    nav = Navigator(_config())
    last = _at_rest(nav, rng, 20.0)
    gap_ns = 3 * S
    v_true, p_true = 4.5, 0.5 * 1.5 * 3.0**2
    nav.on_accel(last + gap_ns, 0.0)
    e = nav.estimate()
    assert abs(e.velocity_mps - v_true) <= 3 * e.velocity_std_mps
    assert abs(e.position_m - p_true) <= 3 * e.position_std_m
    assert e.velocity_std_mps < 2.0 * 3.0 * 1.0  # not wider than twice σ_m·T either
    outcomes = []
    for k in range(1, 301):  # 3 s of coasting, GNSS at 5 Hz
        stamp = last + gap_ns + k * STEP_NS
        nav.on_accel(stamp, float(rng.normal(0.0, 0.02)))
        if k % 20 == 0:
            z = p_true + v_true * k * STEP_NS / S + float(rng.normal(0.0, 0.3))
            outcomes.append(nav.on_position(stamp, z, 0.3))
    assert outcomes == [AidOutcome.ACCEPTED] * 15
    e = nav.estimate()
    assert abs(e.velocity_mps - v_true) < 0.5
    assert abs(e.velocity_mps - v_true) <= 3 * e.velocity_std_mps
