"""Sample times of a periodic stream from the times its frames were received.

A sensor samples at a steady rate; its frames reach a reader late by a
varying delay: a USB adapter hands them over in packets, a busy kernel wakes
the reader every few tens of milliseconds and it drains a queue at once.
Stamped with their receive times, samples of a 100 Hz sensor arrive in bursts
(intervals of 1 ms, then 48 ms): each sample's delta-velocity is weighted by
its own arrival gap, and the filter, which steps at most once per sample and
once per period, steps about once per burst (half the output, status
``degraded``). :class:`ArrivalClock` gives the samples back their rhythm:

* ``s_k = min(a_k, s_{k-1} + P̂ (1 + ε))``: the stamp advances by the
  estimated period ``P̂`` and never passes the receive time ``a_k``, so it
  follows the *earliest* deliveries (the lower envelope of the receive times,
  the least delayed frames) and a frame never gets a stamp after it arrived.
  ``ε`` (:data:`LEAD`) makes it drift forward onto that envelope rather than
  fall behind it when ``P̂`` is a little short;
* ``P̂`` is the mean receive interval over the last :data:`WINDOW` samples
  (the delays cancel out over a long span);
* ``s_k ≥ a_k − max_lag_ns``: a stamp is never older than that on arrival,
  which bounds the error while ``P̂`` is still short (the first samples);
* a known loss (a rolling counter or a DroneCAN transfer id that skipped
  ``m`` messages) advances the stamp by ``m + 1`` periods;
* a receive gap longer than ``restart_after_ns`` (a dropout, an interface
  down) starts again from the receive time, with a new ``P̂``.

A stream that arrives regularly keeps its receive times unchanged. Pure and
deterministic (no clock of its own): the live driver and a log replay of the
same receive times give the same stamps. ``max_lateness_ns`` is the largest
``a_k − s_k`` seen: how late the frames were delivered.
"""

from __future__ import annotations

from collections import deque

__all__ = ["LEAD", "MAX_LAG_NS", "RESTART_AFTER_NS", "WINDOW", "ArrivalClock"]

WINDOW = 1024
"""Receive intervals the period is averaged over (≈ 10 s at 100 Hz)."""
LEAD = 1.0 / 64.0
"""``ε``: the stamp advances by ``P̂ (1 + ε)`` (then meets the next on-time arrival)."""
MAX_LAG_NS = 100_000_000
"""A stamp is at most this much older than its frame's receive time [ns]."""
RESTART_AFTER_NS = 500_000_000
"""A receive gap longer than this restarts the clock [ns]."""


class ArrivalClock:
    """Sample stamps of one periodic stream from receive times (see the module doc)."""

    __slots__ = (
        "_arrivals",
        "_index",
        "_last_ns",
        "max_lag_ns",
        "max_lateness_ns",
        "restart_after_ns",
    )

    def __init__(
        self, *, max_lag_ns: int = MAX_LAG_NS, restart_after_ns: int = RESTART_AFTER_NS
    ) -> None:
        self.max_lag_ns = max_lag_ns
        self.restart_after_ns = restart_after_ns
        self.max_lateness_ns = 0
        """Largest receive time minus stamp seen [ns]."""
        # (receive time, sample index: +1 per sample, + the known lost ones) of the window
        self._arrivals: deque[tuple[int, int]] = deque(maxlen=WINDOW + 1)
        self._index = 0
        self._last_ns: int | None = None  # the last stamp given

    def stamp(self, arrival_ns: int, missed: int = 0) -> int:
        """The sample time of a frame received at ``arrival_ns`` (non-decreasing input).

        ``missed``: samples of the stream known lost just before this one (a sequence
        gap): the stamp advances by their periods too.
        """
        arrivals = self._arrivals
        last = self._last_ns
        if (
            last is None
            or arrival_ns - arrivals[-1][0] > self.restart_after_ns
            or arrival_ns < last
        ):
            arrivals.clear()  # first sample, a pause, or a receive clock that went back
            self._index = 0
            arrivals.append((arrival_ns, 0))
            self._last_ns = arrival_ns
            return arrival_ns
        self._index += 1 + missed
        arrivals.append((arrival_ns, self._index))
        first_ns, first_index = arrivals[0]
        period = (arrival_ns - first_ns) / (self._index - first_index)
        stamp = min(arrival_ns, last + round(period * (1.0 + LEAD) * (1 + missed)))
        stamp = max(stamp, arrival_ns - self.max_lag_ns, last)  # same time: a duplicate
        lateness = arrival_ns - stamp
        if lateness > self.max_lateness_ns:
            self.max_lateness_ns = lateness
        self._last_ns = stamp
        return stamp
