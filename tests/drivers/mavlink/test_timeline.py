"""Sensor time → one timeline: anchors, drift bound, reboots, resyncs, fallbacks."""

from __future__ import annotations

import pytest

from navkf.drivers.mavlink.timeline import RESYNC_AFTER, TimeMapper

S = 10**9
A0 = 1_700_000_000 * S  # first arrival


def test_sensor_spacing_is_kept_and_arrival_jitter_ignored() -> None:
    tm = TimeMapper(5 * S)
    jitter = [0, 3, -2, 40, 1]  # ms of arrival jitter (a bursty radio link)
    stamps = [
        tm.stamp_ns(1, 1, (100 + k) * S, A0 + k * S + j * 10**6) for k, j in enumerate(jitter)
    ]
    assert stamps == [A0 + k * S for k in range(5)]
    assert not tm.counters


def test_streams_are_per_component_and_per_time_base() -> None:
    tm = TimeMapper(S)
    assert tm.stamp_ns(1, 1, 5 * S, A0) == A0
    # a companion computer with its own boot clock, and a UNIX-time stream of the autopilot
    assert tm.stamp_ns(1, 197, 9000 * S, A0 + 10**6) == A0 + 10**6
    assert tm.stamp_ns(1, 1, 1_700_000_000 * S, A0 + 2 * 10**6, epoch=True) == A0 + 2 * 10**6
    assert tm.stamp_ns(1, 1, 6 * S, A0 + S) == A0 + S
    assert tm.stamp_ns(1, 197, 9001 * S, A0 + S + 10**6) == A0 + S + 10**6


def test_no_sensor_time_falls_back_to_arrival() -> None:
    tm = TimeMapper(S)
    assert tm.stamp_ns(1, 1, 0, A0 + 123) == A0 + 123
    assert tm.counters["no_sensor_time"] == 1


def test_one_corrupt_time_field_costs_one_message() -> None:
    tm = TimeMapper(S)
    assert tm.stamp_ns(1, 1, 10 * S, A0) == A0
    assert tm.stamp_ns(1, 1, 10**9 * S, A0 + S // 100) is None  # far future
    assert tm.stamp_ns(1, 1, 3 * S, A0 + 2 * S // 100) is None  # far back
    assert tm.stamp_ns(1, 1, 10 * S + S // 100 * 3, A0 + 3 * S // 100) == A0 + 3 * S // 100
    assert tm.counters == {"time_drift": 2}


def test_a_reboot_reinitialises_the_stream_after_resync_after_messages() -> None:
    tm = TimeMapper(S)
    period = S // 100
    for k in range(100):  # 1 s at 100 Hz, boot time 600 s
        assert tm.stamp_ns(1, 1, 600 * S + k * period, A0 + k * period) == A0 + k * period
    last = A0 + 99 * period
    # reboot: boot time restarts at 2 s, arriving 5 s later
    out = [tm.stamp_ns(1, 1, 2 * S + k * period, last + 5 * S + k * period) for k in range(30)]
    assert out[: RESYNC_AFTER - 1] == [None] * (RESYNC_AFTER - 1)
    first = RESYNC_AFTER - 1
    anchor = last + 5 * S + first * period
    assert out[first:] == [anchor + (k - first) * period for k in range(first, 30)]
    assert tm.counters["reboots"] == 1 and tm.counters["time_drift"] == RESYNC_AFTER
    assert "boot time went back from 600.990 s to 2.090 s" in tm.events[0]


def test_disagreeing_outliers_do_not_reanchor() -> None:
    """Corrupt times that do not agree with each other never count as a new clock."""
    tm = TimeMapper(S)
    tm.stamp_ns(1, 1, 100 * S, A0)
    for k in range(3 * RESYNC_AFTER):
        bogus = (10**6 + k * 1000) * S  # each one 1000 s from the previous
        assert tm.stamp_ns(1, 1, bogus, A0 + k * 10**6) is None
        ok = tm.stamp_ns(1, 1, 100 * S + (k + 1) * 10**6, A0 + (k + 1) * 10**6)
        assert ok == A0 + (k + 1) * 10**6
    assert tm.counters["time_resyncs"] == 0 and tm.counters["reboots"] == 0


def test_a_clock_that_jumped_forward_and_stays_is_reanchored_never_backwards() -> None:
    tm = TimeMapper(S)
    tm.stamp_ns(1, 1, 100 * S, A0)
    out = [
        tm.stamp_ns(1, 1, 200 * S + k * S // 10, A0 + (k + 1) * S // 10)
        for k in range(RESYNC_AFTER)
    ]
    assert out[:-1] == [None] * (RESYNC_AFTER - 1)
    assert out[-1] == A0 + RESYNC_AFTER * S // 10
    assert tm.counters["time_resyncs"] == 1


def test_slow_drift_within_the_bound_is_not_counted_beyond_it_is() -> None:
    tm = TimeMapper(S)
    # sensor clock 1 % fast: 0.5 s apart after 50 s, 1.5 s after 150 s
    for k in range(151):
        stamp = tm.stamp_ns(1, 1, k * S + k * S // 100 + 1, A0 + k * S)
        if k <= 100:
            assert stamp == A0 + k * S + k * S // 100
    assert 0 < tm.counters["time_drift"] <= 50


def test_bound_must_be_positive() -> None:
    with pytest.raises(ValueError):
        TimeMapper(0)
