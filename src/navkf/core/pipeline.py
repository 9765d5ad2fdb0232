"""The one path from input samples to estimates, shared by the live service and replay.

``Pipeline.feed(sample)`` takes an :class:`~navkf.core.samples.AccelSample` or
:class:`~navkf.core.samples.PositionFix` and returns the :class:`Estimate` it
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

from dataclasses import dataclass, field
from typing import Protocol

from navkf.config.ranges import check_fields
from navkf.core.samples import AccelSample, Estimate, InputSample, PositionFix, Status, VelocityFix
from navkf.estimator.approaches import APPROACHES
from navkf.estimator.config import AccelOutcome, AidOutcome, Health, NavigatorConfig
from navkf.estimator.navigator import AID_CODES, ApproachRunner, Navigator

__all__ = ["Pipeline", "PipelineConfig", "Runner"]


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
        check_fields(self, ("filter_rate_hz", "filtered_cutoff_hz"))  # navkf.config.ranges.RANGES


_KIND = AID_CODES  # PositionFix.kind -> the navigator's aid code


class Runner(Protocol):
    """What the pipeline drives: :class:`Navigator` or :class:`ApproachRunner`."""

    approach: str
    released: list[AidOutcome]
    last_accel_ns: int | None
    last_aid_ns: int | None

    def on_accel(
        self, stamp_ns: int, accel_mps2: float, span_s: float = 0.0
    ) -> tuple[AccelOutcome, Estimate | None]: ...

    def on_position(
        self, stamp_ns: int, position_m: float, std_m: float, kind: int = 0
    ) -> AidOutcome: ...

    def on_velocity(self, stamp_ns: int, velocity_mps: float, std_mps: float) -> AidOutcome: ...

    def health(self, now_ns: int) -> Health: ...

    @property
    def counters(self) -> dict[str, int]: ...

    def nis_mean(self) -> float | None: ...

    def drain_events(self) -> list[str]: ...

    def contain(self, stamp_ns: int, exc: BaseException) -> None: ...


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
        self._on_velocity = self.runner.on_velocity
        self.last_outcome: AccelOutcome | AidOutcome | None = None
        """What the last fed sample did."""
        self.deferred_outcomes: list[AidOutcome] = self.runner.released
        """Final outcomes of earlier buffered aids that the last fed sample released
        (usually empty; the list is reused: copy it to keep it)."""

    @property
    def approach(self) -> str:
        return self.config.approach

    def feed(self, sample: InputSample) -> Estimate | None:
        """Process one input sample; the estimate of the filter step it completed, or None.

        A numerical failure inside the filter (``ArithmeticError``, ``ValueError``)
        is contained: counted as ``filter_failures``, the filter restarts at the
        next sample (outcome ``failed``); it never reaches the caller.
        """
        try:
            if type(sample) is AccelSample:
                outcome, estimate = self._on_accel(
                    sample.stamp_ns, sample.accel_mps2, sample.span_s
                )
                self.last_outcome = outcome
                return estimate
            if type(sample) is PositionFix:
                self.last_outcome = self._on_position(
                    sample.stamp_ns, sample.position_m, sample.std_m, _KIND[sample.kind]
                )
                return None
            if type(sample) is VelocityFix:
                self.last_outcome = self._on_velocity(
                    sample.stamp_ns, sample.velocity_mps, sample.std_mps
                )
                return None
        except (ArithmeticError, ValueError) as exc:
            self.runner.contain(sample.stamp_ns, exc)
            self.last_outcome = (
                AccelOutcome.FAILED if type(sample) is AccelSample else AidOutcome.FAILED
            )
            return None
        raise TypeError(
            f"not an input sample (AccelSample, PositionFix or VelocityFix): {sample!r}"
        )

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
