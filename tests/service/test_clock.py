"""The live loop's time bookkeeping: SensorClock's sensor "now" and SourceMeter's rates and ages.

Every monotonic time is passed in explicitly (except where the default clocks themselves
are the subject), so the values are exact and nothing waits.
"""

from __future__ import annotations

import time

from navkf.service.clock import SensorClock, SourceMeter

S = 1_000_000_000  # ns per second


# -- SensorClock --------------------------------------------------------------------------------


def test_first_sample_anchors_the_clock_at_its_stamp() -> None:
    clock = SensorClock()
    clock.observe(stamp_ns=7 * S, mono_ns=3 * S)
    assert clock.now_ns(3 * S) == 7 * S
    assert clock.now_ns(4 * S + 5) == 8 * S + 5
    assert clock.now_ns(2 * S) == 6 * S  # an instant before the sample arrived


def test_a_sample_with_the_same_stamp_re_anchors_at_its_arrival() -> None:
    """An equal stamp is not late: "now" follows the newest arrival of that stamp."""
    clock = SensorClock()
    clock.observe(stamp_ns=10 * S, mono_ns=1 * S)
    clock.observe(stamp_ns=10 * S, mono_ns=3 * S)
    assert clock.now_ns(3 * S) == 10 * S
    assert clock.now_ns(4 * S) == 11 * S


def test_a_late_sample_leaves_the_anchor_where_it_was() -> None:
    clock = SensorClock()
    clock.observe(stamp_ns=10 * S, mono_ns=1 * S)
    clock.observe(stamp_ns=10 * S - 1, mono_ns=2 * S)
    assert clock.now_ns(2 * S) == 11 * S
    clock.observe(stamp_ns=10 * S + 1, mono_ns=2 * S)  # newer by 1 ns: taken
    assert clock.now_ns(2 * S) == 10 * S + 1


def test_a_stamp_of_zero_anchors_like_any_other() -> None:
    """A t = 0 simulation: stamp 0 is a sample, not the absence of one."""
    clock = SensorClock()
    clock.observe(stamp_ns=0, mono_ns=5 * S)
    assert clock.now_ns(6 * S) == 1 * S
    clock.observe(stamp_ns=0, mono_ns=6 * S)
    assert clock.now_ns(6 * S) == 0


def test_before_any_sample_now_is_the_wall_clock_whatever_monotonic_time_is_given() -> None:
    clock = SensorClock()
    for mono in (None, 0, 123 * S):
        before = time.time_ns()
        now = clock.now_ns(mono)
        after = time.time_ns()
        assert before <= now <= after


def test_without_a_monotonic_time_now_reads_the_monotonic_clock() -> None:
    clock = SensorClock()
    start = time.monotonic_ns()
    clock.observe(stamp_ns=1_000 * S, mono_ns=start)
    elapsed = clock.now_ns() - 1_000 * S
    assert 0 <= elapsed <= time.monotonic_ns() - start


# -- SourceMeter --------------------------------------------------------------------------------


def test_a_new_meter_has_counted_nothing() -> None:
    meter = SourceMeter()
    assert meter.count == 0
    assert meter.last_mono_ns is None
    meter.snapshot(0)  # a window from 0 ...
    assert meter.snapshot(2 * S) == {  # ... to 2 s with nothing in it
        "rate_hz": 0.0,
        "accel_rate_hz": 0.0,
        "position_rate_hz": 0.0,
        "age_s": None,
        "samples": 0,
    }


def test_the_first_window_starts_when_the_meter_is_made() -> None:
    before = time.monotonic_ns()
    meter = SourceMeter()
    after = time.monotonic_ns()
    for _ in range(10):
        meter.add(True, after)
    rate = meter.snapshot(after + 2 * S)["accel_rate_hz"]
    # 10 samples over a window of 2 s plus the (short) time it took to make the meter
    assert 10 / (2 + (after - before) * 1e-9) - 1e-3 <= rate <= 5.0


def test_snapshot_gives_each_rate_over_the_window_and_the_age_of_the_last_input() -> None:
    meter = SourceMeter()
    meter.snapshot(10 * S)  # the window opens at 10 s
    for i in range(6):
        meter.add(True, 10 * S + i)
    for i in range(2):
        meter.add(False, 11 * S + 1_000 * i)
    assert meter.count == 8
    assert meter.last_mono_ns == 11 * S + 1_000
    assert meter.snapshot(12 * S) == {
        "rate_hz": 4.0,  # 8 inputs in 2 s
        "accel_rate_hz": 3.0,
        "position_rate_hz": 1.0,
        "age_s": 0.999999,  # 12 s - (11 s + 1 µs)
        "samples": 8,
    }


def test_rates_are_rounded_to_millihertz_and_ages_to_microseconds() -> None:
    meter = SourceMeter()
    meter.snapshot(0)
    meter.add(True, 0)
    meter.add(False, 1_765_432)
    out = meter.snapshot(3 * S)
    assert out["rate_hz"] == 0.667  # 2 / 3 s
    assert out["accel_rate_hz"] == 0.333
    assert out["position_rate_hz"] == 0.333
    assert out["age_s"] == 2.998235  # 3 s - 1.765432 ms, to the microsecond


def test_snapshot_restarts_the_window_but_keeps_the_totals() -> None:
    meter = SourceMeter()
    meter.snapshot(0)
    meter.add(True, 1 * S)
    meter.add(False, 1 * S)
    meter.snapshot(2 * S)
    # the next window runs from 2 s and holds only what came after
    meter.add(False, 3 * S)
    out = meter.snapshot(6 * S)
    assert out == {
        "rate_hz": 0.25,
        "accel_rate_hz": 0.0,
        "position_rate_hz": 0.25,
        "age_s": 3.0,
        "samples": 3,
    }
    assert meter.count == 3


def test_an_empty_or_backward_window_counts_as_one_nanosecond() -> None:
    """A snapshot at (or, with a stale clock, before) the window's start divides by 1 ns."""
    meter = SourceMeter()
    meter.snapshot(5 * S)
    meter.add(True, 5 * S)
    meter.add(False, 5 * S)
    out = meter.snapshot(5 * S)
    assert (out["rate_hz"], out["accel_rate_hz"], out["position_rate_hz"]) == (2e9, 1e9, 1e9)
    assert out["age_s"] == 0.0
    meter.add(True, 5 * S)
    out = meter.snapshot(4 * S)
    assert (out["rate_hz"], out["accel_rate_hz"], out["position_rate_hz"]) == (1e9, 1e9, 0.0)
    assert out["age_s"] == -1.0  # the stale clock shows, it is not hidden
