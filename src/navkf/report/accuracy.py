"""Errors against simulator truth, and the RMS table of the four approaches.

Each approach (direct, filtered, open_loop, closed_loop) is run over the
*same* recorded inputs through the replay engine in memory
(:func:`navkf.replay.replay_samples`, i.e. the production
:class:`~navkf.core.pipeline.Pipeline`), and all four start the same way
(:func:`common_start`): from the first position aid and the configured
initial velocity, never from the simulator's true start, which a real
vehicle does not know. ``closed_loop`` is the production Navigator (χ²
gating, resets, delayed aids); the other three are the seed's bare
approaches. RMS errors (:func:`navkf.util.metrics.rms`) are taken over estimates
with ``t ≥ settle_s`` (the filters' start-up prior would dominate otherwise),
like ``navkf demo``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from navkf.core.pipeline import PipelineConfig
from navkf.core.samples import Estimate, InputSample, PositionFix
from navkf.estimator.approaches import APPROACHES
from navkf.replay.engine import replay_samples
from navkf.report.series import EstimateSeries, LogSeries, TruthSeries
from navkf.util.metrics import RmsRow, format_rms_table, rms, write_rms_tables

__all__ = [
    "Errors",
    "Start",
    "common_start",
    "errors_against",
    "format_rms_table",
    "rms_rows",
    "run_approaches",
    "write_rms_table",
]

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Errors:
    """``estimate − truth`` at each estimate stamp (NaN where truth is not covered)."""

    stamp_ns: NDArray[np.int64]
    position_m: Array
    velocity_mps: Array
    accel_bias_mps2: Array


def errors_against(estimates: EstimateSeries, truth: TruthSeries) -> Errors:
    p, v, b = truth.at(estimates.stamp_ns)
    return Errors(
        estimates.stamp_ns,
        estimates.position_m - p,
        estimates.velocity_mps - v,
        estimates.accel_bias_mps2 - b,
    )


@dataclass(frozen=True, slots=True)
class Start:
    """How every approach of :func:`run_approaches` starts.

    ``aid_index`` is the input that gave ``position_m`` (None when the
    configuration sets a known ``initial_position_m``, which all four use).
    """

    position_m: float
    velocity_mps: float
    aid_index: int | None
    aid_stamp_ns: int | None


def common_start(
    inputs: Sequence[tuple[int, InputSample]], config: PipelineConfig | None = None
) -> Start | None:
    """The closed loop's starting information, for every approach; None without a usable aid.

    The Navigator waits for the first valid aid and takes its position (unless
    ``initial_position_m`` is configured) with the configured initial velocity
    from the first accelerometer sample. The seed's approaches cannot wait:
    they start at the first accelerometer sample from that same aid's
    position (so they know it up to one aid period early) and do not fuse it again.
    """
    nav = (config or PipelineConfig()).navigator
    if nav.initial_position_m is not None:
        return Start(float(nav.initial_position_m), nav.initial_velocity_mps, None, None)
    for index, (_, sample) in enumerate(inputs):
        if (
            type(sample) is PositionFix
            and math.isfinite(sample.position_m)
            and math.isfinite(sample.std_m)
            and sample.std_m > 0
        ):
            return Start(sample.position_m, nav.initial_velocity_mps, index, sample.stamp_ns)
    return None


def run_approaches(
    inputs: Sequence[tuple[int, InputSample]],
    config: PipelineConfig | None = None,
    approaches: Sequence[str] = tuple(APPROACHES),
) -> dict[str, EstimateSeries]:
    """Every approach over the same inputs and from the same :func:`common_start`."""
    base = config or PipelineConfig()
    start = common_start(inputs, base)
    out: dict[str, EstimateSeries] = {}
    for name in approaches:
        cfg = dataclasses.replace(base, approach=name)
        feed = inputs
        if name != "closed_loop" and start is not None and start.aid_index is not None:
            nav = dataclasses.replace(cfg.navigator, initial_position_m=start.position_m)
            cfg = dataclasses.replace(cfg, navigator=nav)
            feed = [r for i, r in enumerate(inputs) if i != start.aid_index]
        estimates = [s for _, s in replay_samples(feed, cfg) if type(s) is Estimate]
        out[name] = EstimateSeries.from_estimates(estimates, name)
    return out


def rms_rows(
    series: dict[str, EstimateSeries], log: LogSeries, truth: TruthSeries, settle_s: float
) -> list[RmsRow]:
    """One row per approach, plus ``raw_aid`` (aid − truth), over ``t ≥ settle_s``.

    The bias column is NaN for approaches that do not estimate a bias (no σ).
    """
    rows: list[RmsRow] = []
    for name, est in series.items():
        err = errors_against(est, truth)
        window = log.t_s(est.stamp_ns) >= settle_s
        bias = rms(err.accel_bias_mps2[window]) if est.has_std else math.nan
        rows.append(RmsRow(name, rms(err.position_m[window]), rms(err.velocity_mps[window]), bias))
    aid_truth, _, _ = truth.at(log.aid_stamp_ns)
    window = log.t_s(log.aid_stamp_ns) >= settle_s
    rows.append(
        RmsRow("raw_aid", rms((log.aid_position_m - aid_truth)[window]), math.nan, math.nan)
    )
    return rows


def write_rms_table(rows: list[RmsRow], settle_s: float, out_dir: Path) -> list[Path]:
    """``rms.md`` and ``rms.csv`` in ``out_dir`` (:func:`navkf.util.metrics.write_rms_tables`)."""
    return write_rms_tables(rows, settle_s, out_dir)
