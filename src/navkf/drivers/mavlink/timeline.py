"""Sensor time of MAVLink messages onto one monotonic timeline, per source.

A message carries sensor time (``time_usec``, ``time_boot_ms``) on the clock
of the component that sent it: time since its boot, or UNIX time (MAVLink's
convention: a ``time_usec`` of at least :data:`EPOCH_MIN_US` is UNIX time).
Each ``(system, component, base)`` is one *stream* with its own anchor: its
first message maps to its arrival time, the following ones to ``anchor +
(sensor time - first sensor time)``. A stream keeps the sensor's spacing
(jitter-free; the same arrivals give the same stamps, so replays are exact),
and all streams share the arrival clock (wall-clock ns live, the tlog's times
offline).

Sensor time wins. Arrival time is the fallback for a message without one
(a 0 field, counted as ``no_sensor_time``), and the judge of the others: a
message whose mapped time is more than ``max_drift_ns`` from its arrival time
(a corrupt time field, a reboot, a clock that jumped or drifted) is counted
(``time_drift``) and rejected, until :data:`RESYNC_AFTER` such messages in a
row agree with each other; then the stream is re-anchored at the last of them
(after a boot time that went back: ``reboots``, else ``time_resyncs``; an event
either way), never behind the stream's last stamp, so stamps keep increasing.
One corrupt time field costs that message; a reboot costs ``RESYNC_AFTER - 1``.

The bound must exceed the link's delivery jitter: a ground station's radio
link delivers telemetry in bursts (the tlog under ``tests/drivers/mavlink``
shows arrival times -1 .. +3.8 s around sensor time), hence the 5 s default.
Pure: no I/O, no clock reads.
"""

from __future__ import annotations

from collections import Counter

__all__ = ["EPOCH_MIN_US", "RESYNC_AFTER", "TimeMapper"]

EPOCH_MIN_US = 10**15
"""``time_usec`` at or above this (2001-09-09) is UNIX time, below it time since boot."""

RESYNC_AFTER = 10
"""Consecutive messages agreeing on a new time that re-anchor their stream."""


class _Stream:
    __slots__ = ("cand_count", "cand_offset_ns", "last_stamp_ns", "latest_sensor_ns", "offset_ns")

    def __init__(self, sensor_ns: int, arrival_ns: int) -> None:
        self.offset_ns = arrival_ns - sensor_ns
        self.latest_sensor_ns = sensor_ns
        self.last_stamp_ns = arrival_ns
        self.cand_offset_ns = 0
        self.cand_count = 0


class TimeMapper:
    """``stamp_ns(system, component, sensor_ns, arrival_ns, epoch=)`` for every message.

    Returns the stamp, or ``None`` for a message whose sensor time disagrees
    with its arrival (reject it). ``counters``: ``time_drift``,
    ``no_sensor_time``, ``reboots``, ``time_resyncs``; ``events``: one line
    per re-anchoring.
    """

    def __init__(self, max_drift_ns: int) -> None:
        if max_drift_ns <= 0:
            raise ValueError(f"max_drift_ns must be > 0, got {max_drift_ns}")
        self.max_drift_ns = max_drift_ns
        self.counters: Counter[str] = Counter()
        self.events: list[str] = []
        self._streams: dict[tuple[int, int, bool], _Stream] = {}

    def stamp_ns(
        self, system: int, component: int, sensor_ns: int, arrival_ns: int, *, epoch: bool = False
    ) -> int | None:
        """The timeline stamp of one message (``sensor_ns`` 0 = none), None to reject it."""
        if sensor_ns <= 0:
            self.counters["no_sensor_time"] += 1
            return arrival_ns
        key = (system, component, epoch)
        s = self._streams.get(key)
        if s is None:
            self._streams[key] = _Stream(sensor_ns, arrival_ns)
            return arrival_ns
        bound = self.max_drift_ns
        stamp = sensor_ns + s.offset_ns
        drift = arrival_ns - stamp
        if -bound <= drift <= bound:
            s.cand_count = 0
            if sensor_ns > s.latest_sensor_ns:
                s.latest_sensor_ns = sensor_ns
            if stamp > s.last_stamp_ns:
                s.last_stamp_ns = stamp
            return stamp
        self.counters["time_drift"] += 1
        offset = arrival_ns - sensor_ns
        agrees = s.cand_count and -bound <= offset - s.cand_offset_ns <= bound
        s.cand_count = s.cand_count + 1 if agrees else 1
        if not agrees:
            s.cand_offset_ns = offset
        if s.cand_count < RESYNC_AFTER:
            return None
        where = f"system {system} component {component}"
        if sensor_ns < s.latest_sensor_ns and not epoch:
            self.counters["reboots"] += 1
            self.events.append(
                f"{where}: boot time went back from {s.latest_sensor_ns * 1e-9:.3f} s to "
                f"{sensor_ns * 1e-9:.3f} s (autopilot reboot): its timeline re-initialised"
            )
        else:
            self.counters["time_resyncs"] += 1
            self.events.append(
                f"{where}: sensor time {-drift * 1e-9:+.3f} s off its arrival time for "
                f"{RESYNC_AFTER} messages in a row: its timeline re-anchored"
            )
        stamp = max(arrival_ns, s.last_stamp_ns + 1)
        s.offset_ns = stamp - sensor_ns
        s.latest_sensor_ns = sensor_ns
        s.last_stamp_ns = stamp
        s.cand_count = 0
        return stamp
