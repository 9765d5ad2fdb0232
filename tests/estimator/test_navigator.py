"""Navigator: configuration, exact status transitions, delayed/future aids, resets, time bases."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from navkf.estimator.approaches import ClosedLoopKF
from navkf.estimator.config import AccelOutcome, AidOutcome, Health, NavigatorConfig
from navkf.estimator.model import ErrorStateModel
from navkf.estimator.navigator import Navigator
from navkf.estimator.run import run_arrays
from navkf.sim import SimConfig, simulate

T = 10_000_000  # 100 Hz step [ns]
S = 1_000_000_000


def feed(nav: Navigator, k0: int, k1: int, accel: float = 0.0) -> list[Any]:
    """Accelerometer samples at steps k0..k1-1 (stamps k·T); returns the estimates."""
    out = []
    for k in range(k0, k1):
        _, est = nav.on_accel(k * T, accel)
        if est is not None:
            out.append(est)
    return out


# -- configuration ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "bad"),
    [
        ("nis_gate", 0.0),
        ("nis_gate", math.nan),
        ("reset_after_rejections", 0),
        ("reset_after_rejections", 2.5),
        ("reset_after_s", -1.0),
        ("reset_velocity_std_mps", -0.1),
        ("reinit_velocity_std_mps", 0.0),
        ("max_aid_delay_s", -0.5),
        ("max_aid_lead_s", math.inf),
        ("max_pending_aids", -1),
        ("accel_timeout_s", 0.0),
        ("max_time_jump_s", "1"),
        ("reinit_after_samples", True),
        ("reinit_after_samples", 0),
        ("max_abs_accel_mps2", -1.0),
        ("max_abs_position_m", 0.0),
        ("max_abs_position_m", math.nan),
        ("aid_timeout_s", 1e300),
        ("max_dead_reckoning_s", 0.0),
        ("degraded_hold_s", -1.0),
        # finite but absurd: these passed once and overflowed inside the filter (issue 8)
        ("max_dead_reckoning_s", 1e300),
        ("reset_after_s", 1e300),
        ("max_aid_delay_s", 1e300),
        ("degraded_hold_s", 1e300),
        ("max_time_jump_s", 1e300),
        ("max_abs_position_m", 1e300),
        ("initial_position_m", math.nan),
        ("initial_velocity_mps", math.inf),
        ("nis_window", 0),
        ("max_events", 0),
        ("model", None),
    ],
)
def test_config_rejects_bad_values_naming_the_key(key: str, bad: Any) -> None:
    with pytest.raises(ValueError, match=key):
        NavigatorConfig(**{key: bad})


def test_config_cross_checks() -> None:
    with pytest.raises(ValueError, match=r"max_time_jump_s .* accel_timeout_s"):
        NavigatorConfig(accel_timeout_s=2.0, max_time_jump_s=1.0)
    with pytest.raises(ValueError, match=r"max_dead_reckoning_s .* aid_timeout_s"):
        NavigatorConfig(aid_timeout_s=10.0, max_dead_reckoning_s=5.0)
    # every field documented: the service maps TOML keys onto them
    assert NavigatorConfig(max_dead_reckoning_s=math.inf).max_dead_reckoning_s == math.inf


# -- clean operation --------------------------------------------------------------------


@pytest.mark.parametrize("discretization", ["van_loan", "first_order"])
def test_clean_run_equals_the_plain_closed_loop_filter_bit_for_bit(discretization: str) -> None:
    # The Navigator's float filter restates ClosedLoopKF's mechanization for the compiled
    # hot path: every number of every step must be the same, state and covariance.
    blk = simulate(30.0, SimConfig(seed=3))
    model = ErrorStateModel(discretization=discretization)
    nav = Navigator(NavigatorConfig(model=model, initial_position_m=0.0))
    rows, nis = [], []
    for k, stamp in enumerate(blk.stamp_ns.tolist()):
        nav.on_accel(stamp, float(blk.accel_meas_mps2[k]))
        if blk.aid_mask[k]:
            assert nav.on_position(stamp, float(blk.aid_position_m[k]), 2.5) is AidOutcome.ACCEPTED
            assert nav.last_nis is not None
            nis.append(nav.last_nis)
        e = nav.estimate()
        rows.append(
            (
                e.position_m,
                e.velocity_mps,
                e.accel_bias_mps2,
                e.position_std_m,
                e.velocity_std_mps,
                e.accel_bias_std_mps2,
            )
        )
    ref = run_arrays("closed_loop", blk.accel_meas_mps2, 0.01, blk.aid_position_m, 2.5, model=model)
    got = np.array(rows)
    np.testing.assert_array_equal(got[:, 0], ref.position_m)
    np.testing.assert_array_equal(got[:, 1], ref.velocity_mps)
    np.testing.assert_array_equal(got[:, 2], ref.accel_bias_mps2)
    np.testing.assert_array_equal(got[:, 3:], ref.std)
    np.testing.assert_array_equal(nis, ref.nis[blk.aid_mask])
    assert nav.nis_mean() == pytest.approx(np.mean(nis[-20:]), rel=1e-15)


def test_initializing_until_the_first_aid_sets_the_position() -> None:
    nav = Navigator()
    assert nav.health(0) is Health.INVALID
    with pytest.raises(ValueError, match="before the first accelerometer sample"):
        nav.estimate()
    outcome, est = nav.on_accel(0, 0.0)
    assert outcome is AccelOutcome.INITIALIZED
    assert est is not None and est.seq == 1 and est.status == "initializing"
    assert math.isnan(est.position_m) and math.isnan(est.position_std_m)
    assert est.velocity_std_mps == pytest.approx(0.1)  # model.initial_velocity_std_mps
    ests = feed(nav, 1, 50)
    assert {e.status for e in ests} == {"initializing"}
    assert nav.on_position(49 * T, 123.0, 2.0) is AidOutcome.INITIALIZED
    est = nav.estimate()
    assert (est.position_m, est.position_std_m, est.status) == (123.0, 2.0, "ok")
    assert nav.counters["aid_initialized"] == 1
    assert any("position initialized to 123.000 m" in e for e in nav.drain_events())
    assert nav.drain_events() == []


def test_configured_initial_position_is_ok_at_once() -> None:
    nav = Navigator(NavigatorConfig(initial_position_m=5.0, initial_velocity_mps=1.0))
    _, est = nav.on_accel(0, 0.0)
    assert est is not None and (est.status, est.position_m, est.velocity_mps) == ("ok", 5.0, 1.0)
    # the configured position counts as an aid at the first sample: dead reckoning after 3 s
    ests = feed(nav, 1, 302)
    assert ests[-2].status == "ok" and ests[-2].stamp_ns == 300 * T
    assert ests[-1].status == "dead_reckoning"


# -- status transitions -----------------------------------------------------------------


def test_status_transitions_at_the_configured_limits() -> None:
    nav = Navigator()
    feed(nav, 0, 101)  # 0 .. 1.00 s
    nav.on_position(100 * T, 0.0, 2.5)  # initializes at 1 s
    last_accel = 100 * T
    # accelerometer timeout 0.2 s: invalid strictly after it
    assert nav.health(last_accel + 200_000_000) is Health.OK
    assert nav.health(last_accel + 200_000_001) is Health.INVALID
    # with the accelerometer running: dead reckoning strictly after aid_timeout_s = 3 s ...
    ests = feed(nav, 101, 3102)  # to 31.01 s, no aid since 1 s
    status = {e.stamp_ns: e.status for e in ests}
    assert status[400 * T] == "ok" and status[401 * T] == "dead_reckoning"
    # ... and invalid strictly after max_dead_reckoning_s = 30 s
    assert status[3100 * T] == "dead_reckoning" and status[3101 * T] == "invalid"
    events = nav.drain_events()
    assert [e for e in events if "status" in e] == [
        "t=0.000s status invalid -> initializing",
        "t=1.010s status initializing -> ok",
        "t=4.010s status ok -> dead_reckoning",
        "t=31.010s status dead_reckoning -> invalid",
    ]
    # recovery: an aid brings it back (σ is large, the gate accepts it)
    assert nav.on_position(3101 * T, 0.0, 2.5) is AidOutcome.ACCEPTED
    assert nav.health(3101 * T) is Health.OK


def test_degraded_after_a_gate_rejection_for_exactly_the_hold_time() -> None:
    nav = Navigator(NavigatorConfig(degraded_hold_s=2.0))
    feed(nav, 0, 11)
    nav.on_position(10 * T, 0.0, 1.0)
    for k in range(11, 1000, 50):  # aids every 0.5 s keep it ok
        feed(nav, k, k + 50)
        assert nav.on_position((k + 49) * T, 0.0, 1.0) is AidOutcome.ACCEPTED
    t = 1010 * T
    feed(nav, 1000, 1011)
    assert nav.health(t) is Health.OK
    assert nav.on_position(t, 50.0, 1.0) is AidOutcome.REJECTED_GATE
    assert nav.health(t) is Health.DEGRADED
    ests = feed(nav, 1011, 1250)  # no aid: dead reckoning would start 3 s after t
    status = {e.stamp_ns: e.status for e in ests}
    assert {status[x] for x in range(t + T, t + 2 * S, T)} == {"degraded"}
    assert status[t + 2 * S] == "ok"
    assert nav.counters["aid_rejected_gate"] == 1


def test_accelerometer_dropout_marks_degraded_and_recovers() -> None:
    nav = Navigator()
    feed(nav, 0, 101)
    nav.on_position(100 * T, 0.0, 2.5)
    outcome, est = nav.on_accel(150 * T, 0.0)  # 0.5 s gap
    assert outcome is AccelOutcome.STEP and est is not None
    assert est.status == "degraded" and est.seq == 102
    assert nav.counters["accel_dropouts"] == 1
    ests = []
    for k in range(151, 700):
        ests += feed(nav, k, k + 1)
        if k % 100 == 0:
            assert nav.on_position(k * T, 0.0, 2.5) is AidOutcome.ACCEPTED
    status = {e.stamp_ns: e.status for e in ests}
    assert {status[x] for x in range(151 * T, 650 * T, T)} == {"degraded"}  # 5 s from 1.5 s
    assert {status[x] for x in range(650 * T, 700 * T, T)} == {"ok"}


# -- time base --------------------------------------------------------------------------


@pytest.mark.parametrize("needed", [1, 5, 20])
def test_time_jump_reinitialises_once_the_new_timeline_persists(needed: int) -> None:
    nav = Navigator(NavigatorConfig(reinit_after_samples=needed))
    feed(nav, 0, 101, accel=1.0)
    nav.on_position(100 * T, 0.0, 2.5)
    v_before = nav.kf.velocity_mps
    start = 100 * T + 5 * S  # the sensor is back 5 s later: off the timeline
    outcomes = [nav.on_accel(start + k * T, 1.0) for k in range(needed)]
    assert [o for o, _ in outcomes[:-1]] == [AccelOutcome.REJECTED_JUMP] * (needed - 1)
    outcome, est = outcomes[-1]
    assert outcome is AccelOutcome.REINITIALIZED
    assert est is not None and est.stamp_ns == start + (needed - 1) * T
    assert est.status == "initializing" and math.isnan(est.position_m)
    assert est.velocity_mps == v_before and est.velocity_std_mps == 10.0
    c = nav.counters
    assert (c["reinitialisations"], c["accel_rejected_jump"]) == (1, needed - 1)
    assert c["accel_in"] == c["accel_accepted"] + needed - 1
    now = start + (needed - 1) * T
    assert nav.on_position(now, 7.0, 2.5) is AidOutcome.INITIALIZED
    assert nav.health(now) is Health.DEGRADED  # like a reset
    assert nav.counters["aid_initialized"] == 2
    assert any("re-initialised: time jump 5." in e for e in nav.drain_events())


@pytest.mark.parametrize("offset_s", [5.0, -5.0, 1e12])  # future, past, absurd
def test_one_bad_stamp_either_way_costs_one_sample(offset_s: float) -> None:
    nav = Navigator()
    clean = Navigator()
    for n in (nav, clean):
        feed(n, 0, 101, accel=0.3)
        n.on_position(100 * T, 1.0, 2.5)
    bad = 150 * T + round(offset_s * 1e9)
    expect = AccelOutcome.REJECTED_JUMP if offset_s > 0 else AccelOutcome.REJECTED_BACKWARDS
    assert nav.on_accel(bad, 99.0) == (expect, None)
    got = feed(nav, 101, 400, accel=0.3)
    want = feed(clean, 101, 400, accel=0.3)
    assert got == want  # nothing else changed: no re-initialisation, same estimates
    c = nav.counters
    assert c["reinitialisations"] == 0
    assert c["accel_rejected_jump" if offset_s > 0 else "accel_rejected_backwards"] == 1
    assert c["accel_in"] == clean.counters["accel_in"] + 1
    events = nav.drain_events()
    assert any("the timeline" in e for e in events)
    assert all(len(e) < 120 for e in events)  # numbers formatted for people


def test_a_burst_of_stale_samples_below_the_threshold_is_only_rejected() -> None:
    nav = Navigator(NavigatorConfig(reinit_after_samples=20))
    feed(nav, 1000, 1100)
    outcomes = [nav.on_accel(k * T, 0.0)[0] for k in range(1080, 1099)]  # 19 re-sent
    assert outcomes == [AccelOutcome.REJECTED_BACKWARDS] * 19
    assert nav.on_accel(1100 * T, 0.0)[0] is AccelOutcome.STEP
    assert nav.counters["reinitialisations"] == 0


def test_clock_reset_restarts_when_the_new_timeline_persists() -> None:
    nav = Navigator(NavigatorConfig(reinit_after_samples=50))
    feed(nav, 1000, 1100)
    outcomes = [nav.on_accel(k * T, 0.0)[0] for k in range(0, 50)]
    assert outcomes[:49] == [AccelOutcome.REJECTED_BACKWARDS] * 49
    assert outcomes[49] is AccelOutcome.REINITIALIZED
    assert nav.stamp_ns == 49 * T
    assert nav.on_accel(50 * T, 0.0)[0] is AccelOutcome.STEP
    c = nav.counters
    assert (c["accel_rejected_backwards"], c["reinitialisations"]) == (49, 1)
    assert c["accel_in"] == c["accel_accepted"] + 49
    assert any("clock went back 10.500 s" in e for e in nav.drain_events())


def test_backward_samples_that_do_not_continue_each_other_never_reinitialise() -> None:
    # random stale stamps are not a timeline: 200 of them are all rejected
    nav = Navigator(NavigatorConfig(reinit_after_samples=5))
    feed(nav, 1000, 1100)
    for k in range(200):
        assert nav.on_accel(((k * 37) % 900) * T + 1, 0.0)[0] is not AccelOutcome.REINITIALIZED
    assert nav.counters["reinitialisations"] == 0


def test_a_single_backward_or_duplicate_sample_is_only_counted() -> None:
    nav = Navigator()
    feed(nav, 0, 10)
    assert nav.on_accel(9 * T, 5.0) == (AccelOutcome.REJECTED_DUPLICATE, None)
    assert nav.on_accel(3 * T, 5.0) == (AccelOutcome.REJECTED_BACKWARDS, None)
    assert nav.on_accel(10 * T, 0.0)[0] is AccelOutcome.STEP
    for bad in (math.nan, math.inf, -math.inf, 1001.0):
        assert nav.on_accel(11 * T, bad) == (AccelOutcome.REJECTED_INVALID, None)
    c = nav.counters
    assert (c["accel_in"], c["accel_accepted"], c["estimates"]) == (17, 11, 11)
    assert (c["accel_rejected_duplicate"], c["accel_rejected_backwards"]) == (1, 1)
    assert c["accel_rejected_invalid"] == 4


# -- delayed and future aids ------------------------------------------------------------


def run_with_aid(aid_stamp_ns: int, deliver_after_k: int | None, **cfg: Any) -> Navigator:
    """Moving at 20 m/s, accelerating 0.5 m/s²; one aid of 30 m (plus one at the start)."""
    nav = Navigator(NavigatorConfig(initial_velocity_mps=20.0, **cfg))
    nav.on_accel(0, 0.5)
    nav.on_position(0, 0.0, 2.5)
    for k in range(1, 200):
        nav.on_accel(k * T, 0.5)
        if deliver_after_k == k:
            nav.on_position(aid_stamp_ns, 30.0, 2.5)
    return nav


def test_aid_between_steps_is_fused_at_its_own_time() -> None:
    tau_s = 0.0037
    nav = run_with_aid(150 * T + round(tau_s * 1e9), deliver_after_k=170)
    # independent oracle: the plain filter with its step split at the aid's time
    # (initializing from the aid of 0 m, σ 2.5 m, leaves the prior P0 as it is)
    ref = ClosedLoopKF(nav.config.model, position_m=0.0, velocity_mps=20.0)
    for k in range(1, 200):
        if k == 151:
            ref.propagate(0.5, tau_s)
            ref.correct(30.0, 2.5)
            ref.propagate(0.5, 0.01 - tau_s)
        else:
            ref.propagate(0.5, 0.01)
    # differs from the split by < one step of process noise in P (measured 5e-5 m);
    # ignoring the 3.7 ms (74 mm at 20 m/s) would be off by ~1e-2 m
    assert nav.kf.position_m == pytest.approx(ref.position_m, abs=1e-3)
    assert nav.kf.velocity_mps == pytest.approx(ref.velocity_mps, abs=1e-3)
    unshifted = run_with_aid(150 * T, deliver_after_k=170)
    assert abs(unshifted.kf.position_m - ref.position_m) > 5e-3


def test_future_aid_is_buffered_then_fused_like_on_time() -> None:
    on_time = run_with_aid(150 * T, deliver_after_k=150)
    early = Navigator(NavigatorConfig(initial_velocity_mps=20.0))
    early.on_accel(0, 0.5)
    early.on_position(0, 0.0, 2.5)
    for k in range(1, 200):
        if k == 140:
            assert early.on_position(150 * T, 30.0, 2.5) is AidOutcome.BUFFERED
            assert early.pending_aids == 1
        early.on_accel(k * T, 0.5)
        if k == 150:
            assert early.released == [AidOutcome.ACCEPTED]
        elif k != 151:
            assert early.released == []
    assert early.state == on_time.state
    c = early.counters
    assert (c["aid_buffered"], c["aid_accepted"], early.pending_aids) == (1, 1, 0)


def test_aids_too_far_ahead_or_beyond_the_buffer_are_rejected_early() -> None:
    nav = Navigator(NavigatorConfig(max_aid_lead_s=0.5, max_pending_aids=2))
    feed(nav, 0, 10)
    now = 9 * T
    assert nav.on_position(now + 500_000_001, 0.0, 1.0) is AidOutcome.REJECTED_EARLY
    assert nav.on_position(now + 10 * T, 0.0, 1.0) is AidOutcome.BUFFERED
    assert nav.on_position(now + 20 * T, 0.0, 1.0) is AidOutcome.BUFFERED
    assert nav.on_position(now + 30 * T, 0.0, 1.0) is AidOutcome.REJECTED_EARLY
    c = nav.counters
    assert (c["aid_rejected_early"], c["aid_buffered"]) == (2, 2)
    assert sum("aid rejected" in e for e in nav.drain_events()) == 2


def test_aids_before_the_first_sample_wait_for_it() -> None:
    nav = Navigator()
    assert nav.on_position(-T, 1.0, 1.0) is AidOutcome.BUFFERED  # older than the history
    assert nav.on_position(0, 2.0, 1.0) is AidOutcome.BUFFERED
    outcome, est = nav.on_accel(0, 0.0)
    assert outcome is AccelOutcome.INITIALIZED
    assert nav.released == [AidOutcome.REJECTED_LATE, AidOutcome.INITIALIZED]
    assert est is not None and est.position_m == 2.0 and est.status == "ok"


def test_late_aids_beyond_the_history_are_rejected() -> None:
    nav = Navigator(NavigatorConfig(max_aid_delay_s=0.3, initial_position_m=0.0))
    feed(nav, 0, 200)
    assert nav.on_position(199 * T - 300_000_000, 0.0, 2.5) is AidOutcome.ACCEPTED
    assert nav.on_position(199 * T - 300_000_001, 0.0, 2.5) is AidOutcome.REJECTED_LATE
    assert nav.counters["aid_rejected_late"] == 1


def test_out_of_order_aids_give_the_in_order_solution() -> None:
    def run(order: list[int]) -> tuple[Any, ...]:
        nav = Navigator(NavigatorConfig(initial_velocity_mps=3.0, initial_position_m=0.0))
        feed(nav, 0, 131, accel=0.2)
        aids = {100: 4.0, 110: 2.9, 120: 4.5}  # truth 3.1, 3.42, 3.74 m
        for k in order:
            assert nav.on_position(k * T, aids[k], 2.5) is AidOutcome.ACCEPTED
        feed(nav, 131, 200, accel=0.2)
        return nav.state

    in_order = run([100, 110, 120])
    assert run([120, 100, 110]) == in_order
    assert run([110, 120, 100]) == in_order


def test_reset_at_the_aid_time_drops_older_history() -> None:
    nav = Navigator(NavigatorConfig(reset_after_rejections=2, initial_position_m=0.0))
    feed(nav, 0, 100)
    assert nav.on_position(90 * T, 100.0, 2.0) is AidOutcome.REJECTED_GATE
    assert nav.on_position(95 * T, 100.0, 2.0) is AidOutcome.RESET
    # the position was reset at 0.95 s and carried forward (static, accel 0)
    assert nav.kf.position_m == pytest.approx(100.0, abs=1e-9)
    p_var = nav.kf.P
    assert p_var[3] == pytest.approx(1.0, abs=0.01)  # reset_velocity_std_mps²
    assert nav.on_position(92 * T, 100.0, 2.0) is AidOutcome.REJECTED_LATE  # before the reset
    c = nav.counters
    assert (c["resets"], c["aid_reset"], c["aid_rejected_gate"]) == (1, 1, 1)
    assert nav.health(99 * T) is Health.DEGRADED


def test_rejection_long_after_the_last_accepted_aid_resets_at_once() -> None:
    nav = Navigator(NavigatorConfig(reset_after_s=10.0))
    nav.on_accel(0, 0.0)
    assert nav.on_position(0, 0.0, 2.5) is AidOutcome.INITIALIZED  # last aid at stamp 0
    feed(nav, 1, 1001)
    assert nav.on_position(1000 * T, 5000.0, 2.5) is AidOutcome.RESET  # 10 s later, NIS huge
    assert nav.kf.position_m == 5000.0
    assert any("no accepted gps aid for 10.000 s" in e for e in nav.drain_events())


def test_events_are_bounded_and_drops_counted() -> None:
    nav = Navigator(NavigatorConfig(max_events=3, initial_position_m=0.0))
    feed(nav, 0, 10)
    nav.drain_events()
    for _ in range(5):
        nav.on_position(9 * T, math.nan, 1.0)
    events = nav.drain_events()
    assert len(events) == 3 and all("invalid" in e for e in events)
    assert nav.counters["events_dropped"] == 2
    assert nav.counters["aid_rejected_invalid"] == 5


def test_config_is_frozen_and_replaceable() -> None:
    cfg = NavigatorConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.nis_gate = 1.0  # type: ignore[misc]
    assert dataclasses.replace(cfg, nis_gate=9.0).nis_gate == 9.0


@pytest.mark.parametrize(
    ("origin_ns", "outcome"),
    [(5 * S, "aid_rejected_late"), (5 * T, "aid_rejected_early")],  # jump ahead / clock reset
)
def test_buffered_aids_on_a_new_time_base(origin_ns: int, outcome: str) -> None:
    # an aid buffered ahead of the filter at 1.2 s, then the timeline moves: after a jump to
    # 5 s the aid is judged against the new history (too old: late); after a clock reset to
    # 0.05 s it lies ahead of the new time base (early)
    nav = Navigator(NavigatorConfig(reinit_after_samples=1))
    feed(nav, 0, 101)
    nav.on_position(100 * T, 0.0, 2.5)
    assert nav.on_position(120 * T, 0.0, 2.5) is AidOutcome.BUFFERED
    assert nav.on_accel(origin_ns, 0.0)[0] is AccelOutcome.REINITIALIZED
    c = nav.counters
    assert c[outcome] == 1 and nav.pending_aids == 0
    other = "aid_rejected_early" if outcome == "aid_rejected_late" else "aid_rejected_late"
    assert c[other] == 0
