"""Time bookkeeping of the live loop: sensor "now" and per-source rate and age.

The pipeline is pure and needs the *sensor* time for ``status(now_ns)``.
:class:`SensorClock` extrapolates it from the last input: its stamp plus the
monotonic time elapsed since it arrived, so sources with any epoch (wall
clock, boot time, t = 0 simulation) work. :class:`SourceMeter` gives each
source's input rate over the last status period and the age of its last sample.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

__all__ = ["SensorClock", "SourceMeter"]


class SensorClock:
    """Sensor time "now", from the latest sample and the monotonic clock."""

    def __init__(self) -> None:
        self._stamp_ns: int | None = None
        self._mono_ns = 0

    def observe(self, stamp_ns: int, mono_ns: int) -> None:
        if self._stamp_ns is None or stamp_ns >= self._stamp_ns:
            self._stamp_ns = stamp_ns
            self._mono_ns = mono_ns

    def now_ns(self, mono_ns: int | None = None) -> int:
        """Extrapolated sensor time; wall time before the first sample."""
        if self._stamp_ns is None:
            return time.time_ns()
        mono = time.monotonic_ns() if mono_ns is None else mono_ns
        return self._stamp_ns + (mono - self._mono_ns)


@dataclass(slots=True)
class SourceMeter:
    """Input counts of one source; ``snapshot`` reports and restarts the rate window."""

    count: int = 0
    last_mono_ns: int | None = None
    _window_accel: int = 0
    _window_position: int = 0
    _window_start_ns: int = field(default_factory=time.monotonic_ns)

    def add(self, is_accel: bool, mono_ns: int) -> None:
        """Count one input (accelerometer sample or position fix) arriving at ``mono_ns``."""
        self.count += 1
        if is_accel:
            self._window_accel += 1
        else:
            self._window_position += 1
        self.last_mono_ns = mono_ns

    def snapshot(self, mono_ns: int) -> dict[str, Any]:
        """``rate_hz`` (all inputs), ``accel_rate_hz``, ``position_rate_hz``, ``age_s``, totals."""
        span_s = max((mono_ns - self._window_start_ns) * 1e-9, 1e-9)
        accel, position = self._window_accel, self._window_position
        out: dict[str, Any] = {
            "rate_hz": round((accel + position) / span_s, 3),
            "accel_rate_hz": round(accel / span_s, 3),
            "position_rate_hz": round(position / span_s, 3),
            "age_s": None
            if self.last_mono_ns is None
            else round((mono_ns - self.last_mono_ns) * 1e-9, 6),
            "samples": self.count,
        }
        self._window_accel = self._window_position = 0
        self._window_start_ns = mono_ns
        return out
