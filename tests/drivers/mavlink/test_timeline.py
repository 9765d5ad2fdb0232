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


MS = 10**6
RUN_STEP = 10 * MS  # the sensor and arrival step of the outlier runs below


def anchored(bound: int = S) -> TimeMapper:
    """A mapper whose stream (1, 1) maps boot time 100 s to ``A0``."""
    tm = TimeMapper(bound)
    assert tm.stamp_ns(1, 1, 100 * S, A0) == A0
    return tm


def outliers(tm: TimeMapper, shifts: list[int], first: int = 1) -> list[int | None]:
    """Messages k = first.. 10 ms apart whose arrival is 5 s + shift after the stream's map."""
    return [
        tm.stamp_ns(1, 1, 100 * S + k * RUN_STEP, A0 + k * RUN_STEP + 5 * S + d)
        for k, d in enumerate(shifts, start=first)
    ]


def test_a_one_ns_bound_is_valid_and_zero_or_negative_is_refused_with_its_value() -> None:
    tm = TimeMapper(1)
    assert tm.stamp_ns(1, 1, 100, A0) == A0
    assert tm.stamp_ns(1, 1, 200, A0 + 101) == A0 + 100  # 1 ns late: kept
    assert tm.stamp_ns(1, 1, 300, A0 + 202) is None  # 2 ns late: rejected
    assert tm.counters == {"time_drift": 1}
    for bad in (0, -5):
        with pytest.raises(ValueError) as info:
            TimeMapper(bad)
        assert str(info.value) == f"max_drift_ns must be > 0, got {bad}"


def test_a_drift_of_exactly_the_bound_is_kept_on_both_sides_one_ns_more_is_not() -> None:
    tm = anchored()
    assert tm.stamp_ns(1, 1, 101 * S, A0 + 2 * S) == A0 + S  # arrived 1 s late
    assert tm.stamp_ns(1, 1, 102 * S, A0 + S) == A0 + 2 * S  # arrived 1 s early
    assert tm.stamp_ns(1, 1, 103 * S, A0 + 4 * S + 1) is None
    assert tm.stamp_ns(1, 1, 104 * S, A0 + 3 * S - 1) is None
    assert tm.counters == {"time_drift": 2}
    assert tm.events == []


def test_every_message_without_sensor_time_is_counted_and_one_ns_is_a_time() -> None:
    tm = TimeMapper(S)
    assert [tm.stamp_ns(1, 1, t, A0 + t + 7) for t in (0, 0, -1)] == [A0 + 7, A0 + 7, A0 + 6]
    assert tm.counters == {"no_sensor_time": 3}
    # 1 ns after boot anchors the stream (a later message keeps the sensor's spacing)
    assert tm.stamp_ns(1, 1, 1, A0) == A0
    assert tm.stamp_ns(1, 1, 1 + S, A0 + S + 5) == A0 + S
    assert tm.counters == {"no_sensor_time": 3}


def test_outliers_agree_within_the_bound_of_the_runs_first_inclusive() -> None:
    tm = anchored()
    # the 2nd exactly 1 s after the 1st, the 3rd exactly 1 s before it: one run of 10
    out = outliers(tm, [0, S, -S] + [0] * (RESYNC_AFTER - 3))
    assert out == [None] * (RESYNC_AFTER - 1) + [A0 + RESYNC_AFTER * RUN_STEP + 5 * S]
    assert tm.counters == {"time_drift": RESYNC_AFTER, "time_resyncs": 1}
    for shift in (S + 1, -S - 1):
        tm = anchored()
        # the 2nd 1 ns too far from the 1st: it starts the run, which re-anchors at the 11th
        out = outliers(tm, [0] + [shift] * RESYNC_AFTER)
        last = A0 + (RESYNC_AFTER + 1) * RUN_STEP + 5 * S + shift
        assert out == [None] * RESYNC_AFTER + [last]
        assert tm.counters == {"time_drift": RESYNC_AFTER + 1, "time_resyncs": 1}


def test_outliers_in_a_row_that_disagree_never_reanchor() -> None:
    tm = anchored()
    out = outliers(tm, [k * 2 * S for k in range(3 * RESYNC_AFTER)])  # each 2 s from the last
    assert out == [None] * (3 * RESYNC_AFTER)
    assert tm.counters == {"time_drift": 3 * RESYNC_AFTER}
    assert tm.events == []
    assert tm.stamp_ns(1, 1, 101 * S, A0 + S) == A0 + S  # the old anchor still holds


def test_a_kept_message_ends_a_run_the_next_one_counts_from_one() -> None:
    tm = anchored()
    assert outliers(tm, [0] * 5) == [None] * 5
    assert tm.stamp_ns(1, 1, 100 * S + 6 * RUN_STEP, A0 + 6 * RUN_STEP) == A0 + 6 * RUN_STEP
    out = outliers(tm, [0] * RESYNC_AFTER, first=7)
    assert out == [None] * (RESYNC_AFTER - 1) + [A0 + 16 * RUN_STEP + 5 * S]
    assert tm.counters == {"time_drift": 5 + RESYNC_AFTER, "time_resyncs": 1}


def test_after_a_reanchoring_a_new_run_needs_resync_after_messages_of_its_own() -> None:
    tm = anchored()
    # a run whose 1st is 0.9 s from the others: re-anchored at the 10th (5 s late)
    first = outliers(tm, [9 * S // 10] + [0] * (RESYNC_AFTER - 1))
    assert first == [None] * (RESYNC_AFTER - 1) + [A0 + RESYNC_AFTER * RUN_STEP + 5 * S]
    # then 1.5 s later again (0.6 s from that run's 1st): a run of its own, from one
    second = outliers(tm, [3 * S // 2] * RESYNC_AFTER, first=RESYNC_AFTER + 1)
    last = A0 + 2 * RESYNC_AFTER * RUN_STEP + 5 * S + 3 * S // 2
    assert second == [None] * (RESYNC_AFTER - 1) + [last]
    assert tm.counters == {"time_drift": 2 * RESYNC_AFTER, "time_resyncs": 2}


def test_a_boot_time_that_stalls_is_a_resync_not_a_reboot() -> None:
    tm = anchored()
    assert tm.stamp_ns(1, 1, 101 * S, A0 + S) == A0 + S
    # the boot time stays at 101 s (not back), the arrivals go on 4 s later
    out = [tm.stamp_ns(1, 1, 101 * S, A0 + 5 * S + k * MS) for k in range(1, RESYNC_AFTER + 1)]
    assert out == [None] * (RESYNC_AFTER - 1) + [A0 + 5 * S + RESYNC_AFTER * MS]
    assert tm.counters == {"time_drift": RESYNC_AFTER, "time_resyncs": 1}
    assert tm.events == [
        "system 1 component 1: sensor time -4.010 s off its arrival time for "
        "10 messages in a row: its timeline re-anchored"
    ]


def test_every_reanchoring_is_counted_and_described_exactly() -> None:
    tm = TimeMapper(S)
    assert tm.stamp_ns(3, 7, 600 * S, A0) == A0
    assert tm.stamp_ns(3, 7, 601 * S, A0 + S) == A0 + S

    def run(sensor_s: int, arrival_s: int) -> list[int | None]:
        return [
            tm.stamp_ns(3, 7, sensor_s * S + k * RUN_STEP, A0 + arrival_s * S + k * RUN_STEP)
            for k in range(RESYNC_AFTER)
        ]

    tail = (RESYNC_AFTER - 1) * RUN_STEP
    nones = [None] * (RESYNC_AFTER - 1)
    assert run(2, 10) == [*nones, A0 + 10 * S + tail]  # reboot
    assert run(1, 20) == [*nones, A0 + 20 * S + tail]  # another reboot
    assert run(500, 30) == [*nones, A0 + 30 * S + tail]  # sensor time jumped ahead
    assert run(900, 40) == [*nones, A0 + 40 * S + tail]  # and again
    assert run(901, 60) == [*nones, A0 + 60 * S + tail]  # arrivals 19 s later than it
    # the new anchor keeps the sensor's spacing: 1 s of sensor time on, 0.5 s late
    assert tm.stamp_ns(3, 7, 902 * S + tail, A0 + 61 * S + tail + S // 2) == A0 + 61 * S + tail
    assert tm.counters == {"time_drift": 5 * RESYNC_AFTER, "reboots": 2, "time_resyncs": 3}
    where = "system 3 component 7: "
    resync = " off its arrival time for 10 messages in a row: its timeline re-anchored"
    assert tm.events == [
        where + "boot time went back from 601.000 s to 2.090 s (autopilot reboot): "
        "its timeline re-initialised",
        where + "boot time went back from 2.090 s to 1.090 s (autopilot reboot): "
        "its timeline re-initialised",
        where + "sensor time +489.000 s" + resync,
        where + "sensor time +390.000 s" + resync,
        where + "sensor time -19.000 s" + resync,
    ]


def test_a_reanchoring_before_the_last_stamp_goes_one_ns_after_it() -> None:
    tm = anchored()
    # the sensor clock leads: this stamp is 0.9 s after its arrival (within the bound)
    assert tm.stamp_ns(1, 1, 110 * S + 900 * MS, A0 + 10 * S) == A0 + 10 * S + 900 * MS
    # a reboot whose messages arrive before that stamp
    out = [tm.stamp_ns(1, 1, 2 * S + k * MS, A0 + 10 * S + k * MS) for k in range(1, 11)]
    assert out == [None] * (RESYNC_AFTER - 1) + [A0 + 10 * S + 900 * MS + 1]
    assert tm.stamp_ns(1, 1, 2 * S + 11 * MS, A0 + 10 * S + 11 * MS) == A0 + 10 * S + 901 * MS + 1
    assert tm.counters == {"time_drift": RESYNC_AFTER, "reboots": 1}


def test_a_unix_time_stream_anchored_on_a_wrong_first_time_reanchors() -> None:
    tm = TimeMapper(S)
    # the first UNIX time is 3 s ahead; the following ones are right (2 ms of latency)
    assert tm.stamp_ns(1, 1, A0 + 3 * S, A0, epoch=True) == A0
    out = [
        tm.stamp_ns(1, 1, A0 + k * 100 * MS, A0 + k * 100 * MS + 2 * MS, epoch=True)
        for k in range(1, RESYNC_AFTER + 1)
    ]
    assert out == [None] * (RESYNC_AFTER - 1) + [A0 + S + 2 * MS]
    # UNIX time that went back is not a reboot
    assert tm.counters == {"time_drift": RESYNC_AFTER, "time_resyncs": 1}
    assert tm.events == [
        "system 1 component 1: sensor time -3.002 s off its arrival time for "
        "10 messages in a row: its timeline re-anchored"
    ]
    assert tm.stamp_ns(1, 1, A0 + 11 * 100 * MS, A0 + 1_150 * MS, epoch=True) == A0 + 1_102 * MS
