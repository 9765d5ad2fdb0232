"""ArrivalClock: sensor rhythm back from bursty receive times (closed-form inputs)."""

from __future__ import annotations

import bisect

import numpy as np

from navkf.drivers.dejitter import MAX_LAG_NS, RESTART_AFTER_NS, ArrivalClock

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
