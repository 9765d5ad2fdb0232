"""A module's ``time`` under the test's hand: the CAN driver's and emulator's edge tests
set the monotonic clock, read a fixed wall clock and record the sleeps, so nothing waits."""

from __future__ import annotations

WALL_S = 1_700_000_000.0  # the wall clock (exact in binary: so are WALL_S +- 10.0)
WALL_NS = 1_700_000_123_000_000_000  # time_ns(): "when navkf read the frame"


class FakeTime:
    """Stands in for the ``time`` module: ``monotonic``, ``sleep`` (recorded), ``time``,
    ``time_ns``."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.sleeps: list[float] = []
        self.wall_reads = 0

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)

    def time(self) -> float:
        self.wall_reads += 1
        return WALL_S

    def time_ns(self) -> int:
        return WALL_NS
