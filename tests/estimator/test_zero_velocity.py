"""Zero-velocity updates: fused at rest, never in a steady climb the accelerometer cannot see.

The at-rest verdict (``[filter.zero_velocity]``): three quiet accelerometer windows in a row,
and the position aids not agreeing that the vehicle moves — a climb at constant speed is as
quiet to the accelerometer as the ground (ArduCopter 3.4's flight had six false rests in
climbs: ``tests/report/test_flights.py``). The vehicle's motion is the oracle: the aids are made
from it, so each case knows whether it is at rest.
"""

from __future__ import annotations

import numpy as np
import pytest

from navkf.estimator import NavigatorConfig
from navkf.estimator.config import ZeroVelocityConfig
from navkf.estimator.navigator import BARO, GPS, Navigator

T = 10_000_000  # 100 Hz [ns]
SECONDS = 20


def _run(
    rng: np.random.Generator,
    *,
    gps_rate_mps: float,
    baro_rate_mps: float,
    noise_m: float = 0.05,
    baro: bool = True,
    std_mps: float = 0.05,
) -> tuple[Navigator, float]:
    """A quiet accelerometer (white, 0.02 m/s²) for 20 s; GNSS at 5 Hz and baro at 10 Hz
    moving at the given rates (noise σ ``noise_m``). Returns the navigator and its velocity."""
    cfg = NavigatorConfig(initial_position_m=0.0, zero_velocity=ZeroVelocityConfig(std_mps=std_mps))
    nav = Navigator(cfg)
    for k in range(SECONDS * 100 + 1):
        stamp = k * T
        nav.on_accel(stamp, float(rng.normal(0.0, 0.02)))
        t = k / 100
        if k % 20 == 5:
            nav.on_position(stamp, gps_rate_mps * t + float(rng.normal(0, noise_m)), 0.5, GPS)
        if baro and k % 10 == 7:
            z = 40.0 + baro_rate_mps * t + float(rng.normal(0, noise_m))
            nav.on_position(stamp, z, 0.5, BARO)
    return nav, nav.estimate().velocity_mps


def test_at_rest_a_zero_velocity_update_every_window(rng: np.random.Generator) -> None:
    nav, v = _run(rng, gps_rate_mps=0.0, baro_rate_mps=0.0)
    # the first after three 0.5 s windows, then one per window: (20 - 1.5) / 0.5 + 1 = 38
    assert 36 <= nav.counters["zero_velocity_updates"] <= 38
    assert nav.at_rest and abs(v) < 0.02


def test_a_steady_climb_with_a_quiet_accelerometer_is_not_rest(rng: np.random.Generator) -> None:
    nav, v = _run(rng, gps_rate_mps=1.0, baro_rate_mps=1.0)
    assert nav.counters["zero_velocity_updates"] == 0
    assert not nav.at_rest
    assert v == pytest.approx(1.0, abs=0.1)


def test_one_aid_alone_drifting_is_not_motion(rng: np.random.Generator) -> None:
    # a GNSS receiver still converging after start-up drifts while the baro holds
    nav, _ = _run(rng, gps_rate_mps=0.8, baro_rate_mps=0.0)
    assert nav.counters["zero_velocity_updates"] >= 30
    # and the other way round
    nav, _ = _run(rng, gps_rate_mps=0.0, baro_rate_mps=0.8)
    assert nav.counters["zero_velocity_updates"] >= 30


def test_one_aid_kind_alone_is_no_evidence_of_motion(rng: np.random.Generator) -> None:
    # GNSS only, drifting at 0.8 m/s as a converging receiver does: the accelerometer's
    # quiet decides (the known limit, docs/estimator.md: a GNSS-only or baro-only vehicle
    # in a steady climb is not told from rest)
    nav, _ = _run(rng, gps_rate_mps=0.8, baro_rate_mps=0.0, baro=False)
    assert nav.counters["zero_velocity_updates"] >= 30


@pytest.mark.parametrize(
    ("rate_mps", "std_mps", "at_rest"),
    [
        # noiseless aids: the rate against 3 x std_mps alone
        (0.12, 0.05, True),  # 2.4σ: a rate the zero-velocity update explains
        (0.18, 0.05, False),  # 3.6σ
        (0.18, 0.1, True),  # 1.8σ with a wider update
    ],
)
def test_the_rate_is_weighed_against_the_update_sigma(
    rng: np.random.Generator, rate_mps: float, std_mps: float, at_rest: bool
) -> None:
    nav, _ = _run(rng, gps_rate_mps=rate_mps, baro_rate_mps=rate_mps, noise_m=0.0, std_mps=std_mps)
    updates = nav.counters["zero_velocity_updates"]
    assert (updates >= 30) if at_rest else (updates == 0), updates


def test_scattered_fixes_need_a_larger_rate(rng: np.random.Generator) -> None:
    # 0.3 m/s over 1.5 s of fixes scattered by 0.5 m: not significant, the vehicle may rest
    # (the filter's own velocity gate still stops updates once it knows the vehicle moves)
    noisy, _ = _run(rng, gps_rate_mps=0.3, baro_rate_mps=0.3, noise_m=0.5)
    clean, _ = _run(rng, gps_rate_mps=0.3, baro_rate_mps=0.3, noise_m=0.01)
    assert noisy.counters["zero_velocity_updates"] > 0
    assert clean.counters["zero_velocity_updates"] == 0


def test_without_position_aids_the_accelerometer_decides(rng: np.random.Generator) -> None:
    cfg = NavigatorConfig(initial_position_m=0.0)
    nav = Navigator(cfg)
    for k in range(1001):  # 10 s: the first update at 1.5 s, then one per 0.5 s window
        nav.on_accel(k * T, float(rng.normal(0.0, 0.02)))
    assert 17 <= nav.counters["zero_velocity_updates"] <= 18


def test_after_the_clock_goes_back_the_windows_start_again(rng: np.random.Generator) -> None:
    cfg = NavigatorConfig(initial_position_m=0.0)
    nav = Navigator(cfg)
    back_ns = 100 * 1_000_000_000
    for k in range(1001):  # 10 s at rest, then the clock goes back 100 s, 10 s more at rest
        stamp = k * T + back_ns if k < 500 else (k - 500) * T
        nav.on_accel(stamp, float(rng.normal(0.0, 0.02)))
        if k % 10 == 7:
            nav.on_position(stamp, float(rng.normal(0, 0.05)), 0.5, GPS)
            nav.on_position(stamp, 40.0 + float(rng.normal(0, 0.05)), 0.5, BARO)
    counts = nav.counters
    assert counts["reinitialisations"] == 1
    # (5 - 1.5) / 0.5 + 1 = 8 windows before, at least as many again on the new timeline
    assert 14 <= counts["zero_velocity_updates"] <= 16
    assert nav.at_rest
