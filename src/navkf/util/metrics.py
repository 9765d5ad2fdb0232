"""RMS errors and the RMS table: one definition for ``navkf demo`` and ``navkf report``.

:func:`rms` is the only RMS in the project. NaN means "no value here" (no
estimate yet, truth not covering the stamp, an approach that does not
estimate the quantity) and is left out; ±inf means a diverged estimate and
makes the RMS inf, so a blow-up is never hidden by the average. One table
layout (:func:`format_rms_table`) and one CSV layout (:data:`RMS_CSV_COLUMNS`,
:func:`write_rms_tables`) serve both tools.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "RMS_CSV_COLUMNS",
    "RmsRow",
    "format_rms_table",
    "rms",
    "write_rms_tables",
]

RMS_CSV_COLUMNS = (
    "way",
    "position_rms_m",
    "velocity_rms_mps",
    "accel_bias_rms_mps2",
    "settle_s",
)
"""Header of every ``rms.csv`` (NaN cells are written as ``nan``)."""


def rms(values: ArrayLike) -> float:
    """Root mean square of the non-NaN values; NaN if there are none; inf if any is ±inf."""
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[~np.isnan(x)]
    if not x.size:
        return math.nan
    if np.isinf(x).any():
        return math.inf
    scale = float(np.max(np.abs(x)))
    if scale == 0.0:
        return 0.0
    # scaled so that 1e200-sized errors do not overflow the squares
    return scale * float(np.sqrt(np.mean(np.square(x / scale))))


@dataclass(frozen=True, slots=True)
class RmsRow:
    """RMS errors of one way after the settling time (NaN where not estimated)."""

    name: str
    position_m: float
    velocity_mps: float
    accel_bias_mps2: float


def format_rms_table(rows: Sequence[RmsRow], settle_s: float) -> str:
    """A Markdown table of the RMS errors (``—`` where not estimated)."""

    def cell(value: float, digits: int) -> str:
        return "—" if math.isnan(value) else f"{value:.{digits}f}"

    lines = [
        f"RMS error for t ≥ {settle_s:g} s",
        "",
        "| way | position (m) | velocity (m/s) | accel bias (m/s²) |",
        "|---|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row.name} | {cell(row.position_m, 3)} | {cell(row.velocity_mps, 3)} "
            f"| {cell(row.accel_bias_mps2, 4)} |"
        )
    return "\n".join(lines)


def write_rms_tables(rows: Sequence[RmsRow], settle_s: float, out_dir: Path) -> list[Path]:
    """``rms.md`` (:func:`format_rms_table`) and ``rms.csv`` (:data:`RMS_CSV_COLUMNS`)."""
    md = out_dir / "rms.md"
    md.write_text(format_rms_table(rows, settle_s) + "\n", encoding="utf-8")
    path_csv = out_dir / "rms.csv"
    with path_csv.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(RMS_CSV_COLUMNS)
        for row in rows:
            writer.writerow(
                [row.name, row.position_m, row.velocity_mps, row.accel_bias_mps2, settle_s]
            )
    return [md, path_csv]
