"""Each aid kind's latency from the log itself: the ``delay_s`` its innovations like best.

A GNSS solution describes an instant 0.1-0.2 s before it is stamped; fused at its stamp it
drags the estimate behind the motion. For each aid kind present in a log, the same
:class:`~navkf.core.pipeline.Pipeline` the replay runs is re-run with
``[filter.aids.<kind>] delay_s`` on a grid, and the negative log-likelihood of that kind's
accepted innovations (the prediction-error decomposition, ``Σ log S + ν²/S`` per aid,
normalised by the count) is compared: ``navkf report`` prints the best delay as advice when
it beats the configured one by more than the grid's noise. Pure: inputs in, numbers out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

from navkf.core.pipeline import Pipeline, PipelineConfig
from navkf.core.samples import AID_KINDS, InputSample, PositionFix, VelocityFix
from navkf.estimator.navigator import AID_CODES

__all__ = ["DELAY_GRID_S", "LatencyAdvice", "latency_advice"]

DELAY_GRID_S: tuple[float, ...] = tuple(round(0.05 * i, 2) for i in range(7))
"""The delays tried [s]: 0 .. 0.3 s in 50 ms steps."""
MIN_AIDS = 20  # fewer accepted aids of a kind: no advice
MIN_GAIN = 0.01  # nats per aid the best delay must gain over the configured one


@dataclass(frozen=True, slots=True)
class LatencyAdvice:
    """The delay grid's mean NLL per aid of one kind, and the best delay."""

    kind: str
    configured_s: float
    best_s: float
    nll_per_aid: dict[float, float]
    aids: int

    @property
    def worth_it(self) -> bool:
        """The best delay beats the configured one by more than :data:`MIN_GAIN` per aid."""
        here = self.nll_per_aid.get(self.configured_s, math.inf)
        return self.best_s != self.configured_s and here - self.nll_per_aid[self.best_s] > (
            MIN_GAIN
        )

    def describe(self) -> str:
        return (
            f"[filter.aids.{self.kind}] delay_s = {self.best_s:g} "
            f"(innovation likelihood over {DELAY_GRID_S[0]:g}-{DELAY_GRID_S[-1]:g} s, "
            f"{self.aids} aids: {self.nll_per_aid[self.best_s]:.3f} nats per aid at "
            f"{self.best_s:g} s, {self.nll_per_aid.get(self.configured_s, math.nan):.3f} at "
            f"{self.configured_s:g} s)"
        )


def _kind(sample: InputSample) -> str | None:
    if type(sample) is PositionFix:
        return sample.kind
    if type(sample) is VelocityFix:
        return "gps_velocity"
    return None


def _nll(samples: Sequence[InputSample], config: PipelineConfig, code: int) -> tuple[float, int]:
    pipeline = Pipeline(config)
    navigator = pipeline.navigator
    assert navigator is not None
    innovations: list[tuple[int, float, float]] = []
    navigator.innovation_log = innovations
    feed = pipeline.feed
    for sample in samples:
        feed(sample)
    total, count = 0.0, 0
    for kind, nu, S in innovations:
        if kind == code and S > 0.0:
            total += math.log(2.0 * math.pi * S) + nu * nu / S
            count += 1
    return 0.5 * total, count


def latency_advice(
    samples: Sequence[InputSample], config: PipelineConfig | None = None
) -> list[LatencyAdvice]:
    """For each aid kind in ``samples`` (closed-loop filter only), the delay grid's verdict."""
    config = config or PipelineConfig()
    if config.approach != "closed_loop":
        return []
    present = {k for k in map(_kind, samples) if k is not None}
    out = []
    for kind in AID_KINDS:
        if kind not in present:
            continue
        aids_config = config.navigator.aids
        configured = getattr(aids_config, kind).delay_s
        nll: dict[float, float] = {}
        counts: list[int] = []
        limit = config.navigator.max_aid_delay_s
        for delay in sorted({*DELAY_GRID_S, configured}):
            if delay > limit:
                continue
            aid = dataclasses.replace(getattr(aids_config, kind), delay_s=delay)
            navigator = dataclasses.replace(
                config.navigator, aids=dataclasses.replace(aids_config, **{kind: aid})
            )
            value, count = _nll(
                samples, dataclasses.replace(config, navigator=navigator), AID_CODES[kind]
            )
            if count >= MIN_AIDS:
                nll[delay] = value / count
                counts.append(count)
        if nll:
            best = min(nll, key=lambda d: (nll[d], d))
            out.append(LatencyAdvice(kind, configured, best, nll, min(counts)))
    return out
