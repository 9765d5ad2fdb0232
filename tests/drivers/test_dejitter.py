"""ArrivalClock: sensor rhythm back from bursty receive times (closed-form inputs)."""

from __future__ import annotations

import bisect

import numpy as np

from navkf.drivers.dejitter import LEAD, MAX_LAG_NS, RESTART_AFTER_NS, WINDOW, ArrivalClock

P_NS = 10_000_000  # a 100 Hz sensor


def bursty(n: int, seed: int = 1, gap_ms: tuple[float, float] = (1.0, 48.0)) -> list[int]:
    """Receive times of samples sent at k·P, handed over at random instants (20 µs apart)."""
    rng = np.random.default_rng(seed)
    deliveries = np.cumsum(rng.uniform(gap_ms[0] * 1e6, gap_ms[1] * 1e6, n + 10))
    out, last, j = [], -1, 0
    for k in range(n):
        d = int(deliveries[bisect.bisect_left(deliveries, k * P_NS)])
        j = j + 1 if d == last else 0
        last = d
        out.append(d + j * 20_000)
    return out


def test_regular_arrivals_keep_their_times_exactly() -> None:
    clock = ArrivalClock()
    arrivals = [1_000_000_000 + k * P_NS + (k % 7) * 1000 for k in range(3000)]  # ±µs noise
    assert [clock.stamp(a) for a in arrivals] == arrivals
    assert clock.max_lateness_ns == 0


def test_bursty_arrivals_get_the_sensor_rhythm_back() -> None:
    arrivals = bursty(3000)
    latency_ms = (np.array(arrivals) - np.arange(3000) * P_NS) / 1e6
    assert latency_ms.max() > 40 and np.diff(arrivals).min() < 0.1e6  # really bursty
    clock = ArrivalClock()
    stamps = np.array([clock.stamp(a) for a in arrivals])
    assert (stamps <= np.array(arrivals)).all()  # never after its frame arrived
    err_ms = (stamps - np.arange(3000) * P_NS) / 1e6
    dt_ms = np.diff(stamps) / 1e6
    # after the first second (the period is then averaged over ≥ 100 intervals)
    assert err_ms[100:].min() > -7.0 and err_ms[100:].max() < 8.0
    assert dt_ms[100:].min() > 4.0 and dt_ms[100:].max() < 10.5
    # the receive times alone: intervals of 0.02..48 ms
    assert np.diff(arrivals)[100:].max() > 40e6
    assert 40.0 < clock.max_lateness_ns / 1e6 < 60.0
    # over any 10 s the stamps advance as the sensor did (rate within 0.5 %)
    span = (stamps[2999] - stamps[999]) / 2000
    assert abs(span / P_NS - 1) < 0.005


def test_a_known_loss_advances_by_its_periods() -> None:
    clock = ArrivalClock()
    times = [k * P_NS for k in range(200) if k != 150]
    stamps = [clock.stamp(t, missed=1 if t == 151 * P_NS else 0) for t in times]
    assert stamps == times  # the sample after the gap keeps its own time
    unknown = ArrivalClock()
    lagged = [unknown.stamp(t) for t in times]
    # not told of the loss: the sample at 151 P is stamped one mean period after 149 P,
    # ~1 period early, and the stamps catch up with the receive times in < 64 samples
    assert lagged[150] == 149 * P_NS + round(151 * P_NS / 150 * (1 + 1 / 64))
    assert all(s <= t for s, t in zip(lagged, times, strict=True))
    assert lagged[160] < times[160] and lagged[150 + 48] == times[150 + 48]


def test_lag_is_bounded_and_a_pause_restarts() -> None:
    clock = ArrivalClock()
    # a burst of 30 samples delivered together after a first on-time one: period looks tiny
    stamps = [clock.stamp(0)] + [clock.stamp(300_000_000 + j * 1000) for j in range(30)]
    assert all(300_000_000 + j * 1000 - s <= MAX_LAG_NS for j, s in enumerate(stamps[1:]))
    later = 300_000_000 + RESTART_AFTER_NS + 1_000_000
    assert clock.stamp(later) == later  # long silence: start again at the receive time
    assert clock.stamp(later - 5) == later - 5  # a receive clock that went back: likewise


def test_period_is_the_mean_of_exactly_the_last_window_intervals() -> None:
    # 100 intervals of 20 ms, then 10 ms ones; the late frame's window of WINDOW intervals
    # holds exactly the last two 20 ms ones, the 1021 10 ms ones and its own 40 ms
    slow, fast = 20_000_000, 10_000_000
    arrivals = [k * slow for k in range(101)]
    arrivals += [arrivals[-1] + k * fast for k in range(1, WINDOW - 3 + 1)]
    late = arrivals[-1] + fast + 30_000_000
    clock = ArrivalClock()
    stamps = [clock.stamp(a) for a in [*arrivals, late]]
    assert stamps[:-1] == arrivals  # a period that only shrinks keeps the receive times
    mean = (40_000_000 + (WINDOW - 3) * fast + 2 * slow) / WINDOW
    assert mean == 10_048_828.125
    assert stamps[-1] == arrivals[-1] + round(mean * (1 + LEAD))
    assert stamps[-1] == arrivals[-1] + 10_205_841
    assert clock.max_lateness_ns == late - stamps[-1] == 29_794_159


def test_a_gap_of_exactly_restart_after_continues_one_ns_longer_restarts() -> None:
    arrivals = [k * P_NS for k in range(10)]
    kept, restarted = ArrivalClock(), ArrivalClock()
    assert [kept.stamp(a) for a in arrivals] == arrivals
    assert [restarted.stamp(a) for a in arrivals] == arrivals
    # the gap is averaged in (mean 59 ms): the stamp is held back by the lag bound
    gap_end = arrivals[-1] + RESTART_AFTER_NS
    assert kept.stamp(gap_end) == gap_end - MAX_LAG_NS
    assert kept.max_lateness_ns == MAX_LAG_NS
    # one ns longer: a new start at the receive time, with a period of its own
    start = arrivals[-1] + RESTART_AFTER_NS + 1
    assert restarted.stamp(start) == start
    assert restarted.stamp(start + P_NS) == start + P_NS
    late = start + 2 * P_NS + 30_000_000
    # the mean over the new start's two intervals only: 25 ms
    assert restarted.stamp(late) == start + P_NS + round(25e6 * (1 + LEAD))
    assert restarted.max_lateness_ns == P_NS + 30_000_000 - 25_390_625


def test_a_custom_restart_after_is_used_on_both_sides() -> None:
    arrivals = [k * P_NS for k in range(10)]
    kept = ArrivalClock(restart_after_ns=50_000_000)
    restarted = ArrivalClock(restart_after_ns=50_000_000)
    for a in arrivals:
        kept.stamp(a)
        restarted.stamp(a)
    # mean of 9 × 10 ms and one 50 ms interval: 14 ms
    assert kept.stamp(arrivals[-1] + 50_000_000) == arrivals[-1] + round(14e6 * (1 + LEAD))
    assert restarted.stamp(arrivals[-1] + 50_000_001) == arrivals[-1] + 50_000_001


def test_two_frames_received_at_the_same_instant_are_two_samples() -> None:
    clock = ArrivalClock()
    arrivals = [k * P_NS for k in range(100)]
    assert [clock.stamp(a) for a in arrivals] == arrivals
    # sample 100 is handed over with sample 99: same stamp, and the window goes on
    assert clock.stamp(99 * P_NS) == 99 * P_NS
    # sample 101 on time: one mean period (101 P / 101 intervals) after the duplicate
    assert clock.stamp(101 * P_NS) == 99 * P_NS + round(P_NS * (1 + LEAD))
    assert clock.max_lateness_ns == 2 * P_NS - 10_156_250


def test_a_stamp_is_held_exactly_max_lag_before_its_arrival() -> None:
    # ten frames 1 ns apart (the period looks like 1 ns), then one at 300 ms: the advance
    # of one mean period (30 ms) is far behind, the lag bound holds the stamp
    burst = list(range(10))
    default, tight = ArrivalClock(), ArrivalClock(max_lag_ns=50_000_000)
    assert [default.stamp(a) for a in burst] == burst
    assert [tight.stamp(a) for a in burst] == burst
    assert default.stamp(300_000_000) == 300_000_000 - MAX_LAG_NS == 200_000_000
    assert default.max_lateness_ns == MAX_LAG_NS
    assert tight.stamp(300_000_000) == 250_000_000
    assert tight.max_lateness_ns == 50_000_000


def test_a_known_loss_among_default_calls_keeps_the_period_exact() -> None:
    clock = ArrivalClock()
    times = [k * P_NS for k in range(200) if k not in (150, 151)]
    stamps = [clock.stamp(t, missed=2) if t == 152 * P_NS else clock.stamp(t) for t in times]
    assert stamps == times
    # the mean period is still exactly P: a frame 30 ms late is stamped P (1 + LEAD)
    # after its predecessor (the mean over 200 intervals, its delay included)
    late = 200 * P_NS + 30_000_000
    stamp = clock.stamp(late)
    assert stamp == 199 * P_NS + round(late / 200 * (1 + LEAD)) == 2_000_308_594
    assert clock.max_lateness_ns == late - stamp == 29_691_406
