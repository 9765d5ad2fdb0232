"""Pacing a replay against a monotonic clock: log time → absolute wall deadlines.

A :class:`Pacer` anchors the first log time it sees to the monotonic clock and
maps every later log time ``t`` to the deadline
``wall0 + (t - log0) / speed``. Deadlines are absolute, so oversleeping one
step is absorbed by the next (no drift accumulates) and a slow consumer simply
runs late until it catches up. ``speed=None`` means as fast as possible.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

__all__ = ["Pacer"]

Clock = Callable[[], int]
Sleep = Callable[[float], None]


class Pacer:
    """Waits until the wall-clock deadline of each log time.

    ``clock`` returns monotonic nanoseconds and ``sleep`` takes seconds; both
    are injectable so the arithmetic can be tested without waiting.
    """

    def __init__(
        self,
        speed: float | None = 1.0,
        *,
        clock: Clock = time.monotonic_ns,
        sleep: Sleep = time.sleep,
    ) -> None:
        if speed is not None and not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a finite number > 0 (or None for max), got {speed!r}")
        self.speed = speed
        self._clock = clock
        self._sleep = sleep
        self._log0_ns: int | None = None
        self._wall0_ns = 0
        #: largest lateness seen (ns): how far behind the deadline a sample was released
        self.max_late_ns = 0
        #: monotonic time at which the latest sample was released by :meth:`wait`
        self.last_release_ns: int | None = None

    @property
    def paced(self) -> bool:
        return self.speed is not None

    def deadline_ns(self, log_time_ns: int) -> int:
        """Monotonic-clock deadline of ``log_time_ns`` (anchors on the first call)."""
        if self._log0_ns is None:
            self._log0_ns = log_time_ns
            self._wall0_ns = self._clock()
        assert self.speed is not None
        # from the anchor, not the previous deadline: rounding never accumulates over an hour
        return self._wall0_ns + round((log_time_ns - self._log0_ns) / self.speed)

    def due_in_ns(self, log_time_ns: int) -> int:
        """Nanoseconds until the deadline of ``log_time_ns`` (<= 0: due; 0 if unpaced)."""
        if self.speed is None:
            return 0
        return self.deadline_ns(log_time_ns) - self._clock()

    def sleep(self, seconds: float) -> None:
        """Sleep on the pacer's clock (a fake one in tests)."""
        self._sleep(seconds)

    def wait(self, log_time_ns: int) -> None:
        """Return at (not before) the deadline of ``log_time_ns``; at once if unpaced."""
        if self.speed is None:
            return
        deadline = self.deadline_ns(log_time_ns)
        while True:
            now = self._clock()
            remaining = deadline - now
            if remaining <= 0:
                if -remaining > self.max_late_ns:
                    self.max_late_ns = -remaining
                self.last_release_ns = now
                return
            self._sleep(remaining * 1e-9)

    @property
    def paced_ns(self) -> int:
        """Wall time from the first to the latest sample released by :meth:`wait`."""
        if self.last_release_ns is None or self._log0_ns is None:
            return 0
        return self.last_release_ns - self._wall0_ns
