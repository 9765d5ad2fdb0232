"""The one path from input samples to estimates, shared by the live service and replay.

``Pipeline.feed(sample)`` takes an :class:`~navkf.samples.AccelSample` or
:class:`~navkf.samples.PositionFix` and returns the :class:`Estimate` it
produced (one per filter step) or ``None``. ``status(now_ns)`` summarises
health and counters. Pure: no clocks, no I/O; callers pass sensor time.

FIRST VERSION (to be hardened): closed loop via Navigator only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from navkf.estimator.navigator import Navigator, NavigatorConfig
from navkf.samples import AccelSample, Estimate, InputSample, PositionFix, Status

__all__ = ["Pipeline", "PipelineConfig"]


@dataclass(frozen=True, slots=True)
class PipelineConfig:
    approach: str = "closed_loop"
    navigator: NavigatorConfig = field(default_factory=NavigatorConfig)


class Pipeline:
    def __init__(self, config: PipelineConfig | None = None) -> None:
        self.config = config or PipelineConfig()
        self.navigator = Navigator(self.config.navigator)

    def feed(self, sample: InputSample) -> Estimate | None:
        if isinstance(sample, AccelSample):
            _, estimate = self.navigator.on_accel(sample.stamp_ns, sample.accel_mps2)
            return estimate
        if isinstance(sample, PositionFix):
            self.navigator.on_position(sample.stamp_ns, sample.position_m, sample.std_m)
            return None
        raise TypeError(f"not an input sample: {sample!r}")

    def status(self, now_ns: int) -> Status:
        return Status(now_ns, self.navigator.health(now_ns), dict(self.navigator.counters))
