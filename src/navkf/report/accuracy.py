"""Errors against simulator truth, and the RMS table of the four approaches.

Each approach (direct, filtered, open_loop, closed_loop) is run over the
*same* recorded inputs through the replay engine in memory
(:func:`navkf.replay.replay_samples`, i.e. the production
:class:`~navkf.pipeline.Pipeline`), so the table compares exactly what
``navkf replay --approach X`` would produce. RMS errors are taken over
estimates with ``t ≥ settle_s`` (the filters' start-up prior would dominate
otherwise), like ``navkf demo``.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from navkf.demo import RmsRow, format_table
from navkf.estimator.approaches import APPROACHES
from navkf.pipeline import PipelineConfig
from navkf.replay.engine import replay_samples
from navkf.report.series import EstimateSeries, LogSeries, TruthSeries
from navkf.samples import Estimate, InputSample

__all__ = [
    "Errors",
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


def run_approaches(
    inputs: Sequence[tuple[int, InputSample]],
    config: PipelineConfig | None = None,
    approaches: Sequence[str] = tuple(APPROACHES),
) -> dict[str, EstimateSeries]:
    """Every approach over the same inputs (``config`` with its approach replaced)."""
    base = config or PipelineConfig()
    out: dict[str, EstimateSeries] = {}
    for name in approaches:
        cfg = dataclasses.replace(base, approach=name)
        estimates = [s for _, s in replay_samples(inputs, cfg) if type(s) is Estimate]
        out[name] = EstimateSeries.from_estimates(estimates, name)
    return out


def _rms(x: Array) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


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
        bias = _rms(err.accel_bias_mps2[window]) if est.has_std else math.nan
        rows.append(
            RmsRow(name, _rms(err.position_m[window]), _rms(err.velocity_mps[window]), bias)
        )
    aid_truth, _, _ = truth.at(log.aid_stamp_ns)
    window = log.t_s(log.aid_stamp_ns) >= settle_s
    rows.append(
        RmsRow("raw_aid", _rms((log.aid_position_m - aid_truth)[window]), math.nan, math.nan)
    )
    return rows


def format_rms_table(rows: list[RmsRow], settle_s: float) -> str:
    """The Markdown table (the same layout as ``navkf demo``'s)."""
    return format_table(rows, settle_s)


def write_rms_table(rows: list[RmsRow], settle_s: float, out_dir: Path) -> list[Path]:
    """``rms.md`` and ``rms.csv`` in ``out_dir``."""
    md = out_dir / "rms.md"
    md.write_text(format_rms_table(rows, settle_s) + "\n", encoding="utf-8")
    path_csv = out_dir / "rms.csv"
    with path_csv.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            ["way", "position_rms_m", "velocity_rms_mps", "accel_bias_rms_mps2", "settle_s"]
        )
        for row in rows:
            writer.writerow(
                [row.name, row.position_m, row.velocity_mps, row.accel_bias_mps2, settle_s]
            )
    return [md, path_csv]
