"""Which MAVLink system a source follows when ``system_id`` is not set.

A link may carry several systems: a ground station, a companion computer,
another vehicle, or an attacker's packets. Nothing that can be sent cheaply
selects the vehicle: a HEARTBEAT never does, nor does an unsigned packet on a
signed link (``signing_key`` set: only a *signed* sensor message counts,
whatever ``allow_unsigned`` lets through). The vehicle is the system whose
packets carry the sensor stream (the messages the mapper reads: accelerometer,
attitude, position):

* the first system heard with one is followed at once (no start-up delay);
* every :data:`WINDOW_S` of arrival time the streams are compared: a system
  with at least :data:`MIN_SWITCH_MESSAGES` sensor messages in the window and
  at least :data:`SWITCH_RATIO` times as many as the one followed takes over
  (an event names both and their counts; ``vehicle_switches`` counts). So
  one forged packet (or a short burst) captures nothing for long: the real
  50-400 Hz stream wins within one window.

Without signing, a sender that out-paces the vehicle's own stream can still
take over; that is what signing (or a fixed ``system_id``) is for, and the
event says so. With ``system_id`` set nothing changes: other systems are
``other_system``.
"""

from __future__ import annotations

from collections import Counter

__all__ = ["MIN_SWITCH_MESSAGES", "SWITCH_RATIO", "WINDOW_S", "VehicleSelector"]

WINDOW_S = 1.0
"""Arrival time over which the systems' sensor streams are compared."""
MIN_SWITCH_MESSAGES = 5
"""A takeover needs at least this many sensor messages in one window."""
SWITCH_RATIO = 2
"""... and this many times the followed system's count in that window."""


class VehicleSelector:
    """The system followed; :meth:`offer` is told of every sensor message heard."""

    def __init__(self, system_id: int, *, signed_only: bool) -> None:
        self.fixed = system_id != 0
        self.system_id: int | None = system_id or None
        self.signed_only = signed_only
        self.switches = 0
        self.events: list[str] = []
        self._window_end_ns: int | None = None
        self._counts: Counter[int] = Counter()

    def offer(self, system: int, signed: bool, arrival_ns: int) -> bool:
        """Count one sensor message of ``system``; ``True`` if the vehicle changed."""
        if self.fixed or (self.signed_only and not signed):
            return False
        if self.system_id is None:
            self.system_id = system
            why = "signed sensor stream" if self.signed_only else "sensor stream"
            self.events.append(f"following MAVLink system {system} (the first {why} heard)")
            self._window_end_ns = arrival_ns + int(WINDOW_S * 1e9)
            self._counts[system] += 1
            return True
        end = self._window_end_ns
        changed = False
        if end is not None and arrival_ns >= end:
            changed = self._compare()
            self._counts.clear()
            self._window_end_ns = arrival_ns + int(WINDOW_S * 1e9)
        self._counts[system] += 1
        return changed

    def _compare(self) -> bool:
        followed = self.system_id
        mine = self._counts.get(followed, 0) if followed is not None else 0
        best, count = max(self._counts.items(), key=lambda kv: (kv[1], -kv[0]), default=(0, 0))
        if best == followed or count < MIN_SWITCH_MESSAGES or count < SWITCH_RATIO * mine:
            return False
        self.system_id = best
        self.switches += 1
        kind = "signed " if self.signed_only else ""
        hint = "" if self.signed_only else "; set system_id (or signing_key) to pin the vehicle"
        self.events.append(
            f"now following MAVLink system {best} instead of {followed}: {count} {kind}"
            f"sensor messages in {WINDOW_S:g} s against {mine}{hint}"
        )
        return True
