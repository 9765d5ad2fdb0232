"""The one path from input samples to estimates, shared by the live service and replay.

``Pipeline.feed(sample)`` takes an :class:`~navkf.samples.AccelSample` or
:class:`~navkf.samples.PositionFix` and returns the :class:`Estimate` it
produced (one per filter step, ``seq`` +1 each) or ``None``; ``last_outcome``
says what the sample did. ``status(now_ns)`` summarises health, counters, ages,
the running NIS mean and the events since the previous call. Pure: no clocks,
no I/O; callers pass sensor time, so a replay reproduces a live run bit for bit.

``approach="closed_loop"`` runs the robust :class:`~navkf.estimator.navigator.Navigator`.
The seed's other approaches (``direct``, ``filtered``, ``open_loop``) run behind
:class:`ApproachRunner`, a thin wrapper for comparison in replay: the same input
validation and resampling, aids fused on arrival without gating or delay
handling, NaN σ where the approach estimates none, status ``ok`` or ``invalid``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

from navkf.estimator.approaches import APPROACHES, Approach, make_approach
from navkf.estimator.navigator import (
    ACCEL_COUNTERS,
    AID_COUNTERS,
    AccelOutcome,
    AidOutcome,
    Health,
    Navigator,
    NavigatorConfig,
)
from navkf.estimator.resample import Resampler
from navkf.samples import AccelSample, Estimate, InputSample, PositionFix, Status

__all__ = ["ApproachRunner", "Pipeline", "PipelineConfig", "Runner"]


@dataclass(frozen=True, slots=True)
class PipelineConfig:
    """What the pipeline runs. Keys = field names; ``ValueError`` names a bad one."""

    approach: str = "closed_loop"
    """Estimator: ``closed_loop`` (robust Navigator), ``open_loop``, ``filtered``, ``direct``."""
    navigator: NavigatorConfig = field(default_factory=NavigatorConfig)
    """Robustness settings and model (only timeouts, limits and the model apply to the others)."""
    filter_rate_hz: float = 100.0
    """Rate the accelerometer is resampled to [Hz]; slower sensors step at their own rate."""
    filtered_cutoff_hz: float = 1.0
    """Low-pass cutoff of the ``filtered`` approach [Hz]."""

    def __post_init__(self) -> None:
        if self.approach not in APPROACHES:
            raise ValueError(
                f"approach must be one of {', '.join(APPROACHES)}, got {self.approach!r}"
            )
        if not isinstance(self.navigator, NavigatorConfig):
            raise ValueError(f"navigator must be a NavigatorConfig, got {self.navigator!r}")
        for name in ("filter_rate_hz", "filtered_cutoff_hz"):
            value = getattr(self, name)
            if not (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
                and value > 0
            ):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


class Runner(Protocol):
    """What the pipeline drives: :class:`Navigator` or :class:`ApproachRunner`."""

    approach: str
    released: list[AidOutcome]
    last_accel_ns: int | None
    last_aid_ns: int | None

    def on_accel(
        self, stamp_ns: int, accel_mps2: float
    ) -> tuple[AccelOutcome, Estimate | None]: ...

    def on_position(self, stamp_ns: int, position_m: float, std_m: float) -> AidOutcome: ...

    def health(self, now_ns: int) -> Health: ...

    @property
    def counters(self) -> dict[str, int]: ...

    def nis_mean(self) -> float | None: ...

    def drain_events(self) -> list[str]: ...


class ApproachRunner:
    """A seed approach (``direct``, ``filtered``, ``open_loop``, ``closed_loop``) on a stream.

    No robustness beyond the input checks of :class:`Navigator` (invalid,
    duplicate, backward accelerometer samples; invalid aids) and its resampling:
    every gap is integrated through, aids are fused on arrival whatever their
    stamp, ``direct``/``filtered`` ignore them. Position starts at
    ``initial_position_m`` (0 if unset). Status: ``invalid`` before the first
    sample or after ``accel_timeout_s`` without one, else ``ok``.
    """

    def __init__(
        self,
        approach: str,
        config: NavigatorConfig | None = None,
        *,
        filter_rate_hz: float = 100.0,
        filtered_cutoff_hz: float = 1.0,
    ) -> None:
        cfg = self.config = config or NavigatorConfig()
        options = {"cutoff_hz": filtered_cutoff_hz} if approach == "filtered" else {}
        self.estimator: Approach = make_approach(
            approach,
            cfg.model,
            position_m=0.0 if cfg.initial_position_m is None else float(cfg.initial_position_m),
            velocity_mps=float(cfg.initial_velocity_mps),
            **options,
        )
        self.approach = approach
        self.resampler = Resampler(filter_rate_hz)
        self._lim = cfg.max_abs_accel_mps2
        self._timeout_ns = round(cfg.accel_timeout_s * 1e9)
        self._counts = dict.fromkeys(ACCEL_COUNTERS + AID_COUNTERS, 0)
        self._nis: deque[float] = deque(maxlen=cfg.nis_window)
        self.released: list[AidOutcome] = []  # never buffers: always empty
        self.seq = 0
        self.stamp_ns: int | None = None
        self.last_accel_ns: int | None = None
        self.last_aid_ns: int | None = None

    def on_accel(self, stamp_ns: int, accel_mps2: float) -> tuple[AccelOutcome, Estimate | None]:
        counts = self._counts
        counts["accel_in"] += 1
        if not -self._lim <= accel_mps2 <= self._lim:
            counts["accel_rejected_invalid"] += 1
            return AccelOutcome.REJECTED_INVALID, None
        last = self.last_accel_ns
        if last is None:
            self.last_accel_ns = self.stamp_ns = stamp_ns
            self.resampler.start(stamp_ns)
            counts["accel_accepted"] += 1
            return AccelOutcome.INITIALIZED, self._emit()
        if stamp_ns <= last:
            key = "duplicate" if stamp_ns == last else "backwards"
            counts["accel_rejected_" + key] += 1
            return AccelOutcome(f"rejected_{key}"), None
        if stamp_ns - last > self._timeout_ns:
            counts["accel_dropouts"] += 1
        self.last_accel_ns = stamp_ns
        counts["accel_accepted"] += 1
        rs = self.resampler
        if not rs.push(stamp_ns, accel_mps2):
            return AccelOutcome.ACCUMULATED, None
        self.estimator.propagate(rs.accel_mps2, rs.dt_ns / 1e9)
        self.stamp_ns = rs.stamp_ns
        return AccelOutcome.STEP, self._emit()

    def on_position(self, stamp_ns: int, position_m: float, std_m: float) -> AidOutcome:
        counts = self._counts
        counts["aid_in"] += 1
        if not (math.isfinite(position_m) and math.isfinite(std_m) and std_m > 0):
            counts["aid_rejected_invalid"] += 1
            return AidOutcome.REJECTED_INVALID
        nis = self.estimator.correct(position_m, std_m)
        if nis is None:
            counts["aid_ignored"] += 1
            return AidOutcome.IGNORED
        self._nis.append(float(nis))
        counts["aid_accepted"] += 1
        if self.last_aid_ns is None or stamp_ns > self.last_aid_ns:
            self.last_aid_ns = stamp_ns
        return AidOutcome.ACCEPTED

    def health(self, now_ns: int) -> Health:
        last = self.last_accel_ns
        if last is None or now_ns - last > self._timeout_ns:
            return Health.INVALID
        return Health.OK

    def _emit(self) -> Estimate:
        self.seq += 1
        est = self.estimator
        stamp: int = self.stamp_ns  # type: ignore[assignment]  # set before every call
        sp, sv, sb = est.stds()
        return Estimate(
            stamp,
            self.seq,
            float(est.position_m),
            float(est.velocity_mps),
            float(est.accel_bias_mps2),
            sp,
            sv,
            sb,
            self.health(stamp).value,
            self.approach,
        )

    @property
    def counters(self) -> dict[str, int]:
        out = dict(self._counts)
        out["estimates"] = self.seq
        return out

    def nis_mean(self) -> float | None:
        return sum(self._nis) / len(self._nis) if self._nis else None

    def drain_events(self) -> list[str]:
        return []


class Pipeline:
    """Samples in, estimates and status out (see module doc)."""

    def __init__(self, config: PipelineConfig | None = None) -> None:
        cfg = self.config = config or PipelineConfig()
        self.runner: Runner
        if cfg.approach == "closed_loop":
            self.navigator: Navigator | None = Navigator(
                cfg.navigator, filter_rate_hz=cfg.filter_rate_hz
            )
            self.runner = self.navigator
        else:
            self.navigator = None
            self.runner = ApproachRunner(
                cfg.approach,
                cfg.navigator,
                filter_rate_hz=cfg.filter_rate_hz,
                filtered_cutoff_hz=cfg.filtered_cutoff_hz,
            )
        self._on_accel = self.runner.on_accel
        self._on_position = self.runner.on_position
        self.last_outcome: AccelOutcome | AidOutcome | None = None
        """What the last fed sample did."""
        self.deferred_outcomes: list[AidOutcome] = self.runner.released
        """Final outcomes of earlier buffered aids that the last fed sample released
        (usually empty; the list is reused: copy it to keep it)."""

    @property
    def approach(self) -> str:
        return self.config.approach

    def feed(self, sample: InputSample) -> Estimate | None:
        """Process one input sample; the estimate of the filter step it completed, or None."""
        if type(sample) is AccelSample:
            outcome, estimate = self._on_accel(sample.stamp_ns, sample.accel_mps2)
            self.last_outcome = outcome
            return estimate
        if type(sample) is PositionFix:
            self.last_outcome = self._on_position(sample.stamp_ns, sample.position_m, sample.std_m)
            return None
        raise TypeError(f"not an input sample (AccelSample or PositionFix): {sample!r}")

    @property
    def counters(self) -> dict[str, int]:
        """Running totals (a fresh dict; names in ``docs/robustness.md``)."""
        return self.runner.counters

    def status(self, now_ns: int) -> Status:
        """Health at sensor time ``now_ns``, counters, ages [s], NIS mean, events (drained)."""
        runner = self.runner
        last_accel, last_aid = runner.last_accel_ns, runner.last_aid_ns
        return Status(
            now_ns,
            runner.health(now_ns).value,
            runner.counters,
            aid_age_s=None if last_aid is None else (now_ns - last_aid) / 1e9,
            accel_age_s=None if last_accel is None else (now_ns - last_accel) / 1e9,
            nis_mean=runner.nis_mean(),
            events=runner.drain_events(),
        )
