"""The closed-loop filter hardened for real data (gating, resets, timeouts, delayed aids).

FIRST VERSION (interface only hardened later): wraps :class:`ClosedLoopKF`.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from enum import StrEnum

from navkf.estimator.approaches import ClosedLoopKF
from navkf.estimator.model import ErrorStateModel
from navkf.samples import Estimate

__all__ = ["AccelOutcome", "AidOutcome", "Navigator", "NavigatorConfig"]


class AccelOutcome(StrEnum):
    """What one accelerometer sample did."""

    STEP = "step"
    INITIALIZED = "initialized"
    REJECTED_INVALID = "rejected_invalid"
    REJECTED_BACKWARDS = "rejected_backwards"
    REJECTED_DUPLICATE = "rejected_duplicate"
    REINITIALIZED = "reinitialized"


class AidOutcome(StrEnum):
    """What one position aid did."""

    ACCEPTED = "accepted"
    INITIALIZED = "initialized"
    REJECTED_GATE = "rejected_gate"
    REJECTED_LATE = "rejected_late"
    REJECTED_INVALID = "rejected_invalid"
    REJECTED_EARLY = "rejected_early"
    RESET = "reset"


@dataclass(frozen=True, slots=True)
class NavigatorConfig:
    """Robustness settings; the model is the seed's by default."""

    model: ErrorStateModel = field(default_factory=ErrorStateModel)


class Navigator:
    """Streaming closed-loop estimator for live and replayed samples."""

    def __init__(self, config: NavigatorConfig | None = None) -> None:
        self.config = config or NavigatorConfig()
        self.kf = ClosedLoopKF(self.config.model)
        self.counters: Counter[str] = Counter()
        self.stamp_ns: int | None = None
        self.seq = 0

    def on_accel(self, stamp_ns: int, accel_mps2: float) -> tuple[AccelOutcome, Estimate | None]:
        if not math.isfinite(accel_mps2):
            self.counters["accel_rejected_invalid"] += 1
            return AccelOutcome.REJECTED_INVALID, None
        if self.stamp_ns is None:
            self.stamp_ns = stamp_ns
            outcome = AccelOutcome.INITIALIZED
        else:
            if stamp_ns <= self.stamp_ns:
                self.counters["accel_rejected_backwards"] += 1
                return AccelOutcome.REJECTED_BACKWARDS, None
            self.kf.propagate(accel_mps2, (stamp_ns - self.stamp_ns) * 1e-9)
            self.stamp_ns = stamp_ns
            outcome = AccelOutcome.STEP
        self.counters["accel_accepted"] += 1
        return outcome, self.estimate()

    def on_position(self, stamp_ns: int, position_m: float, std_m: float) -> AidOutcome:
        if not (math.isfinite(position_m) and math.isfinite(std_m) and std_m > 0):
            self.counters["aid_rejected_invalid"] += 1
            return AidOutcome.REJECTED_INVALID
        self.kf.correct(position_m, std_m)
        self.counters["aid_accepted"] += 1
        return AidOutcome.ACCEPTED

    def estimate(self) -> Estimate:
        assert self.stamp_ns is not None
        sp, sv, sb = self.kf.stds()
        self.seq += 1
        return Estimate(
            self.stamp_ns,
            self.seq,
            self.kf.position_m,
            self.kf.velocity_mps,
            self.kf.accel_bias_mps2,
            sp,
            sv,
            sb,
            self.health(self.stamp_ns),
        )

    def health(self, now_ns: int) -> str:
        return "ok"
