"""More than one aid: GNSS altitude, a barometer with an offset state, GNSS velocity.

The oracle is the seed's closed loop written with the generic
:class:`~navkf.estimator.kalman.KalmanFilter` on the augmented model that
:func:`~navkf.estimator.augment.augment_measurement_noise` builds (seed eqs. 13-15):
an independent implementation of the unrolled four-state arithmetic.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numpy.typing import NDArray

from navkf.estimator import ErrorStateModel, KalmanFilter, NavigatorConfig
from navkf.estimator.augment import augment_measurement_noise, gauss_markov
from navkf.estimator.config import AidConfig, AidsConfig, BaroConfig
from navkf.estimator.navigator import BARO, GPS, GPS_VELOCITY, Navigator

T = 10_000_000  # 100 Hz [ns]
S = 1_000_000_000
TAU_C, STD_C = 120.0, 3.0

Array = NDArray[np.float64]


def _config(**aids: AidConfig) -> NavigatorConfig:
    base = AidsConfig(baro=BaroConfig(offset_std_m=STD_C, offset_tau_s=TAU_C))
    return NavigatorConfig(
        nis_gate=math.inf, initial_position_m=0.0, aids=dataclasses.replace(base, **aids)
    )


def _scenario(
    rng: np.random.Generator, n: int = 3000
) -> tuple[Array, dict[int, tuple[int, float, float]]]:
    """A 0.2 Hz sinusoid's accelerations; aids by step: GNSS 1 Hz, baro 10 Hz, velocity 5 Hz."""
    t = np.arange(n) * 0.01
    accel = 2.0 * np.sin(2 * np.pi * 0.2 * t) + 0.05 + rng.normal(0, 0.1, n)
    aids: dict[int, tuple[int, float, float]] = {}
    for k in range(1, n):
        if k % 100 == 50:
            aids[k] = (GPS, float(rng.normal(0, 2.5)), 2.5)
        elif k % 10 == 3:
            aids[k] = (BARO, float(40.0 + rng.normal(0, 0.3)), 0.3)
        elif k % 20 == 7:
            aids[k] = (GPS_VELOCITY, float(rng.normal(0, 0.2)), 0.2)
    return accel, aids


def _oracle(
    model: ErrorStateModel, accel: Array, aids: dict[int, tuple[int, float, float]]
) -> Array:
    """``(p, v, b, c)`` after each step, the closed loop on generic matrices."""
    F1, G1, Q1 = model.F(), model.G(), model.Qc()
    F2, G2, Q2 = gauss_markov(TAU_C, STD_C)
    rows = {GPS: [1.0, 0, 0, 0], BARO: [1.0, 0, 0, 1.0], GPS_VELOCITY: [0, 1.0, 0, 0]}
    system = augment_measurement_noise(F1, G1, Q1, model.H(), F2, G2, Q2, np.eye(1))
    kf = KalmanFilter(np.zeros(4), np.zeros((4, 4)))
    kf.P[:3, :3] = model.P0()
    x = np.zeros(4)  # nominal p, v, b, c
    baro = False
    mean = 0.0  # the offset's datum (its first fix): the Gauss-Markov part wanders about it
    out = []
    for k in range(len(accel)):
        if k:
            Phi, Qd = system.discrete(0.01)
            a = accel[k] - x[2]
            x = np.array(
                [
                    x[0] + x[1] * 0.01 + 0.5 * a * 1e-4,
                    x[1] + a * 0.01,
                    Phi[2, 2] * x[2],
                    mean + Phi[3, 3] * (x[3] - mean),
                ]
            )
            if not baro:  # no offset state yet: its row and column stay zero
                Qd[3, :] = Qd[:, 3] = 0.0
            kf.predict(Phi, Qd)
        if k in aids:
            kind, z, std = aids[k]
            if kind == BARO and not baro:
                baro = True
                x[3] = mean = z - x[0]
                P = kf.P
                P[3, :3] = P[:3, 3] = -P[0, :3]
                P[3, 3] = P[0, 0] + std**2
            else:
                H = np.array([rows[kind]])
                kf.update([z - float(H[0] @ x)], H, np.array([[std**2]]))
                x = x + kf.x
                kf.x = np.zeros(4)
        out.append(x.copy())
    return np.array(out)


def test_three_aids_are_the_augmented_filter_of_seed_eqs_13_to_15(rng: np.random.Generator) -> None:
    accel, aids = _scenario(rng)
    config = _config()
    nav = Navigator(config)
    got = []
    for k, a in enumerate(accel):
        nav.on_accel(k * T, float(a))
        if k in aids:
            kind, z, std = aids[k]
            assert nav.on_aid(k * T, z, std, kind).value in ("accepted", "initialized")
        p, v, b, _ = nav.state
        offset = nav.baro_state
        got.append((p, v, b, 0.0 if offset is None else offset[0]))
    want = _oracle(config.model, accel, aids)
    np.testing.assert_allclose(np.array(got), want, rtol=1e-9, atol=1e-9)
    # the offset is learnt (40 m ± its σ) and the velocity aids hold the velocity
    offset_m, offset_std_m = nav.baro_state  # type: ignore[misc]
    assert abs(offset_m - 40.0) < 3 * offset_std_m and 0.05 < offset_std_m < 1.5
    assert nav.counters["aid_baro_accepted"] == sum(1 for a in aids.values() if a[0] == BARO) - 1
    assert nav.counters["aid_gps_velocity_accepted"] == sum(
        1 for a in aids.values() if a[0] == GPS_VELOCITY
    )


def _run(
    nav: Navigator, accel: Array, aids: dict[int, tuple[int, int, float, float]]
) -> list[tuple[float, ...]]:
    out = []
    for k, a in enumerate(accel):
        _, est = nav.on_accel(k * T, float(a))
        for stamp, kind, z, std in [aids[k]] if k in aids else []:
            nav.on_aid(stamp, z, std, kind)
        assert est is not None or k == 0
        if est is not None:
            out.append(est[2:8])
    return out


def test_delay_s_fuses_each_aid_at_the_instant_it_describes(rng: np.random.Generator) -> None:
    accel, aids = _scenario(rng, 1500)
    # every aid describes the instant of its step but arrives (and is stamped) 120 ms later
    late = {k + 12: (k * T + 120_000_000, *a) for k, a in aids.items()}
    on_time = {k + 12: (k * T, *a) for k, a in aids.items()}
    delayed = AidConfig(delay_s=0.12)
    with_delay = _config(
        gps=delayed,
        baro=BaroConfig(delay_s=0.12, offset_std_m=STD_C, offset_tau_s=TAU_C),
        gps_velocity=delayed,
    )
    a = _run(Navigator(with_delay), accel, late)
    b = _run(Navigator(_config()), accel, on_time)
    assert a == b
    # without the delay the same stamps give another (wrong-instant) solution
    assert _run(Navigator(_config()), accel, late) != b


def test_an_aid_scored_and_not_fused_is_judged_as_its_fusion_would_be(
    rng: np.random.Generator,
) -> None:
    # a held-out fix (navkf tune) is scored at the instant it describes: 120 ms back in the
    # history, its σ scaled; scoring leaves the filter as it was
    accel, aids = _scenario(rng, 1500)
    late = {k + 12: (k * T + 120_000_000, *a) for k, a in aids.items()}
    config = _config(
        gps=AidConfig(delay_s=0.12, std_scale=0.5),
        baro=BaroConfig(delay_s=0.12, std_scale=2.0, offset_std_m=STD_C, offset_tau_s=TAU_C),
        gps_velocity=AidConfig(delay_s=0.12, std_scale=0.3),
    )
    nav = Navigator(config)
    log: list[tuple[int, float, float]] = []
    nav.innovation_log = log
    scored = {GPS: 0, BARO: 0, GPS_VELOCITY: 0}
    for k, a in enumerate(accel):
        nav.on_accel(k * T, float(a))
        if k not in late:
            continue
        stamp, kind, z, std = late[k]
        before = nav.estimate()
        got = nav.score_aid(stamp, z, std, kind)
        assert nav.estimate() == before
        nav.on_aid(stamp, z, std, kind)
        if got is None:
            assert not log
            continue
        assert len(log) == 1 and log[0][0] == kind
        assert got == pytest.approx(log.pop()[1:], rel=1e-12, abs=1e-12)
        scored[kind] += 1
    # every aid but the first barometer (it starts the offset) and one arriving after the end
    assert scored == {GPS: 15, BARO: 148, GPS_VELOCITY: 75}
    # none before the filter knows where it is, nor further back than its history
    fresh = Navigator(config)
    assert fresh.score_aid(0, 1.0, 1.0, GPS) is None
    fresh.on_accel(0, 0.0)
    assert fresh.score_aid(0, 1.0, 1.0, GPS) is None
    assert nav.score_aid(1500 * T - 600_000_000, 0.0, 1.0, GPS) is None
    # ahead of the accelerometer: moved back along the velocity, nothing fused
    ahead = nav.score_aid(1499 * T + 120_000_000 + 50_000_000, 3.0, 1.0, GPS)
    assert ahead is not None
    moved = 3.0 - nav.kf.velocity_mps * 0.05
    assert ahead[0] == pytest.approx(moved - nav.kf.position_m, rel=1e-12)
    assert ahead[1] == pytest.approx(nav.kf.innovation_var(GPS, 0.25), rel=1e-12)


def test_std_scale_multiplies_the_sigma_of_that_kind_only(rng: np.random.Generator) -> None:
    accel, aids = _scenario(rng, 1500)
    scaled = {k: (k * T, kind, z, std) for k, (kind, z, std) in aids.items()}
    wider = {
        k: (k * T, kind, z, std * (0.5 if kind == GPS else 1.0))
        for k, (kind, z, std) in aids.items()
    }
    a = _run(Navigator(_config(gps=AidConfig(std_scale=0.5))), accel, scaled)
    b = _run(Navigator(_config()), accel, wider)
    assert a == b
    assert _run(Navigator(_config()), accel, scaled) != b


def test_a_barometer_before_gnss_is_the_datum_then_gnss_moves_it() -> None:
    nav = Navigator(NavigatorConfig())
    nav.on_accel(0, 0.0)
    assert nav.on_position(0, 120.0, 0.5, BARO).value == "initialized"
    assert nav.estimate().position_m == 120.0 and nav.baro_state == (0.0, 0.0)
    for k in range(1, 101):
        nav.on_accel(k * T, 0.0)
    # GNSS says 437 m: the position moves there, the offset takes the difference
    assert nav.on_position(100 * T, 437.0, 3.0, GPS).value == "initialized"
    p, _, _, _ = nav.state
    offset, offset_std = nav.baro_state  # type: ignore[misc]
    assert p == pytest.approx(437.0) and offset == pytest.approx(120.0 - 437.0, abs=1e-6)
    assert 3.0 < offset_std < 4.0  # the GNSS σ and the baro datum's
    assert any("moved to the GNSS datum by 317.000 m" in e for e in nav.drain_events())
    # and a barometer reading of 120 m now agrees: fused, not rejected
    assert nav.on_position(100 * T, 120.1, 0.5, BARO).value == "accepted"


def test_a_first_barometer_fix_with_a_known_position_starts_its_offset() -> None:
    nav = Navigator(NavigatorConfig(initial_position_m=430.0))
    nav.on_accel(0, 0.0)
    assert nav.on_position(0, 12.0, 0.5, BARO).value == "initialized"
    offset, offset_std = nav.baro_state  # type: ignore[misc]
    assert offset == pytest.approx(12.0 - 430.0)
    assert offset_std == pytest.approx(math.hypot(2.5, 0.5))  # P00 (2.5 m) and the fix's σ


def test_a_velocity_aid_alone_holds_the_velocity_not_the_position() -> None:
    nav = Navigator(NavigatorConfig(initial_position_m=0.0))
    for k in range(1000):  # a 0.2 m/s² bias the model does not know
        nav.on_accel(k * T, 0.2)
        if k % 20 == 0 and k:
            assert nav.on_velocity(k * T, 0.0, 0.05).value == "accepted"
    est = nav.estimate()
    assert abs(est.velocity_mps) < 3 * est.velocity_std_mps < 0.3
    assert est.accel_bias_mps2 == pytest.approx(0.2, abs=0.06)  # learnt from the velocity
    # velocity aids do not count as position aids: dead reckoning after aid_timeout_s
    assert est.status == "dead_reckoning" and nav.last_aid_ns == 0


def test_delay_beyond_the_history_is_refused() -> None:
    with pytest.raises(ValueError, match=r"aids.gps.delay_s \(0.6\) must be <= max_aid_delay_s"):
        NavigatorConfig(aids=AidsConfig(gps=AidConfig(delay_s=0.6)))


def test_decimated_samples_add_the_unobserved_motion_as_process_noise(
    rng: np.random.Generator,
) -> None:
    """8.6 Hz samples, each a 3.2 ms average: the velocity σ must cover what no sample saw."""
    dt_ns = 116_000_000
    accel = rng.normal(0.0, 8.0, 200)
    full = Navigator(NavigatorConfig(initial_position_m=0.0))
    short = Navigator(NavigatorConfig(initial_position_m=0.0))
    for k, a in enumerate(accel):
        full.on_accel(k * dt_ns, float(a))
        short.on_accel(k * dt_ns, float(a), 0.0032)
        if k == 60:
            before = short.kf.P[3]
    # the last step: σ_e² ≈ 64 (m/s²)² measured, u = 1 - 3.2/116, σ_m = 1 m/s² (default):
    # the sample weighs λ = σ_m² / (σ_m² + u σ_e²) and adds Δt² σ_m² u σ_e² / (σ_m² + u σ_e²)
    noise = short._noise_var
    assert 0.5 * 64 < noise < 2 * 64
    u = 1 - 0.0032 / 0.116
    assert short.step_accel_var == pytest.approx(u * noise / (1 + u * noise), rel=1e-12)
    assert short.kf.P[3] > before
    # the vibration is not integrated: the full-coverage reading of the same samples drifts
    v_full, v_short = full.estimate().velocity_mps, short.estimate().velocity_mps
    assert abs(v_short) < 0.5 < 1.0 < abs(v_full)
    sv_full, sv_short = full.estimate().velocity_std_mps, short.estimate().velocity_std_mps
    # ≈ 200 steps of Δt² σ_m² (the vibration dwarfs σ_m): the added velocity variance
    added = sv_short**2 - sv_full**2
    assert 0.7 * 200 * 0.116**2 < added < 1.3 * 200 * 0.116**2
    events = short.drain_events()
    assert sum("accelerometer samples cover 3% of the time" in e for e in events) == 1


def test_a_reset_after_a_diverging_streak_raises_the_velocity_sigma_to_the_drift() -> None:
    nav = Navigator(NavigatorConfig(initial_position_m=0.0))
    nav.on_accel(0, 0.0)
    nav.on_position(0, 0.0, 0.05)
    outcomes = []
    for k in range(1, 3001):  # the accelerometer says still; 10 Hz aids climb at 5 m/s from 5 s
        nav.on_accel(k * T, 0.0)
        if k % 10 == 0:
            outcomes.append(nav.on_position(k * T, max(0.0, 5.0 * (k / 100 - 5)), 0.05).value)
            if outcomes[-1] == "reset":
                break
    assert outcomes.count("rejected_gate") == 4 and outcomes[-1] == "reset"
    # the reset keeps the INS velocity (≈ 0, wrong by 5 m/s); its σ covers what the streak showed
    est = nav.estimate()
    assert abs(est.velocity_mps) < 0.5
    assert 4.5 < est.velocity_std_mps < 5.5
    assert any("consecutive gate rejections" in e for e in nav.drain_events())


def _claimed(
    rng: np.random.Generator, true_std: float, claimed_std: float, window: int
) -> Navigator:
    nav = Navigator(_config(gps=AidConfig(adapt_window=window)))
    for k in range(30_000):  # 300 s of the sinusoid, a GNSS fix at 10 Hz
        nav.on_accel(k * T, float(2.0 * math.sin(2 * math.pi * 0.05 * k / 100)))
        if k % 10 == 5:
            w, t = 2 * math.pi * 0.05, k / 100  # a = 2 sin(wt), v(0) = 0, p(0) = 0
            truth = 2.0 / w * t - 2.0 / w**2 * math.sin(w * t)
            nav.on_aid(k * T, truth + float(rng.normal(0, true_std)), claimed_std, GPS)
    return nav


def test_the_innovation_check_of_sigma_corrects_a_receiver_ten_times_too_wide(
    rng: np.random.Generator,
) -> None:
    """adapt_window: a σ claimed 10× too wide is re-estimated from the innovations."""
    nav = _claimed(rng, 0.3, 3.0, 100)
    assert 0.07 < nav.r_scale[GPS] < 0.14
    assert any("gps aid σ ×" in e for e in nav.drain_events())


def test_the_innovation_check_leaves_a_right_sigma_exactly_alone(
    rng: np.random.Generator,
) -> None:
    assert _claimed(rng, 0.3, 0.3, 100).r_scale[GPS] == 1.0  # inside its 3σ band: untouched
    assert _claimed(rng, 0.3, 3.0, 0).r_scale[GPS] == 1.0  # off (the default)
