"""Figures and accuracy tables from one MCAP log (``navkf report``).

:func:`write_report` reads a log once (:func:`load_log`; a log without
estimates is replayed in memory), writes PNG figures (states with ±1σ,
innovations and NIS, health and counters) and, when the log holds simulator
truth, the errors with ±1σ, the four approaches over the same inputs (all
started the same way, :func:`~navkf.report.accuracy.common_start`) and the
RMS table (``rms.md``, ``rms.csv``: :mod:`navkf.util.metrics`, the same as
``navkf demo``'s).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navkf.core.samples import VelocityFix
from navkf.report.accuracy import common_start, rms_rows, run_approaches
from navkf.report.figures import (
    plot_approaches,
    plot_errors,
    plot_innovations,
    plot_reference,
    plot_states,
    plot_status,
)
from navkf.report.load import LoadedLog, load_log
from navkf.report.reference import (
    ReferenceRow,
    format_reference_table,
    read_references,
    reference_rows,
)
from navkf.report.series import EstimateSeries, LogSeries
from navkf.util.metrics import RmsRow, format_rms_table, write_rms_tables

ZOOM_S = 60.0
"""Logs longer than twice this also get ``states_zoom.png`` of their last ``ZOOM_S`` seconds."""

__all__ = [
    "EstimateSeries",
    "LoadedLog",
    "LogSeries",
    "ReportResult",
    "default_report_dir",
    "load_log",
    "write_report",
]


@dataclass(frozen=True, slots=True)
class ReportResult:
    """What :func:`write_report` wrote; ``rms`` is empty without truth."""

    log: LoadedLog
    out_dir: Path
    figures: list[Path]
    tables: list[Path] = field(default_factory=list)
    rms: list[RmsRow] = field(default_factory=list)
    settle_s: float = 0.0
    reference: list[ReferenceRow] = field(default_factory=list)
    """A flight log's estimators against its GNSS Doppler (:mod:`navkf.report.reference`)."""

    def table(self) -> str:
        return format_rms_table(self.rms, self.settle_s) if self.rms else ""

    def reference_table(self) -> str:
        if not self.reference:
            return ""
        fused = any(type(s) is VelocityFix for _, s in self.log.inputs)
        return format_reference_table(self.reference, self.settle_s, doppler_fused=fused)


def default_report_dir(path: str | os.PathLike[str]) -> Path:
    """``run.mcap`` → ``run_report/`` beside it."""
    p = Path(path)
    return p.with_name(f"{p.stem if p.suffix else p.name}_report")


def write_report(
    path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str] | None = None,
    *,
    settle_s: float = 20.0,
    name: str | None = None,
    config_path: str | os.PathLike[str] | None = None,
) -> ReportResult:
    """Render the report of ``path`` into ``out_dir`` (default :func:`default_report_dir`).

    ``settle_s`` is where the RMS window starts (clamped to half the log);
    ``name`` titles the figures (default the file's name; the foreign log a
    temporary MCAP was converted from); ``config_path``: a TOML whose
    ``[filter]`` configures every filter run, as for ``navkf replay --config``.
    """
    log = load_log(path, config_path=config_path)
    out = Path(out_dir) if out_dir is not None else default_report_dir(path)
    out.mkdir(parents=True, exist_ok=True)
    name = name or log.path.name
    series = log.series
    figures = [plot_states(series, name, out / "states.png", replayed=log.replayed)]
    if series.duration_s > 2 * ZOOM_S:  # a whole long log is a blur: add the last minute
        end = series.duration_s
        figures.append(
            plot_states(
                series,
                name,
                out / "states_zoom.png",
                replayed=log.replayed,
                span_s=(end - ZOOM_S, end),
            )
        )
    figures += [
        plot_innovations(series, name, out / "innovations.png"),
        plot_status(series, name, out / "status.png"),
    ]
    settle = min(settle_s, 0.5 * series.duration_s)
    references = read_references(path)
    reference: list[ReferenceRow] = []
    reference_tables: list[Path] = []
    if references:
        figures.append(plot_reference(series, references, name, out / "reference.png", settle))
        from_ns = series.t0_ns + round(settle * 1e9)
        reference = reference_rows(series.estimates, references, from_ns)
        if reference:
            table_path = out / "reference.md"
            fused = any(type(s) is VelocityFix for _, s in log.inputs)
            table = format_reference_table(reference, settle, doppler_fused=fused)
            table_path.write_text(table + "\n")
            reference_tables.append(table_path)
    if series.truth is None:
        _remove_stale(out, [*figures, *reference_tables])
        return ReportResult(
            log, out, figures, reference_tables, settle_s=settle, reference=reference
        )
    figures.append(plot_errors(series, name, out / "errors.png"))
    by_approach = run_approaches(log.inputs, log.setup.pipeline)
    window_s = max(2.0, series.duration_s / 300.0)  # ~300 independent windows across the log
    figures.append(
        plot_approaches(
            series,
            by_approach,
            name,
            out / "approaches.png",
            settle,
            window_s,
            start=common_start(log.inputs, log.setup.pipeline),
            note=_rerun_note(log, by_approach),
        )
    )
    scored = dict(by_approach)
    if series.smoothed is not None:
        scored[series.smoothed.approach] = series.smoothed
    rows = rms_rows(scored, series, series.truth, settle)
    tables = [*write_rms_tables(rows, settle, out), *reference_tables]
    _remove_stale(out, [*figures, *tables])
    return ReportResult(log, out, figures, tables, rows, settle, reference)


REPORT_FILES = (
    "states.png",
    "states_zoom.png",
    "innovations.png",
    "status.png",
    "errors.png",
    "approaches.png",
    "reference.png",
    "reference.md",
    "rms.md",
    "rms.csv",
)
"""Every file a report may write: one it did not write this time is an earlier log's."""


def _remove_stale(out: Path, written: list[Path]) -> None:
    """Remove the report files of an earlier run that this run did not write (``--force``)."""
    keep = {p.name for p in written}
    for name in REPORT_FILES:
        if name not in keep:
            (out / name).unlink(missing_ok=True)


def _rerun_note(log: LoadedLog, by_approach: dict[str, EstimateSeries]) -> str:
    """Whether the re-run of the log's own approach reproduces its recorded estimates."""
    if log.replayed:
        return ""
    recorded = log.series.estimates
    rerun = by_approach.get(recorded.approach)
    if rerun is None:
        return ""
    n = len(recorded)
    if len(rerun) == n and all(
        np.array_equal(a, b, equal_nan=True)
        for a, b in (
            (recorded.stamp_ns, rerun.stamp_ns),
            (recorded.position_m, rerun.position_m),
            (recorded.velocity_mps, rerun.velocity_mps),
        )
    ):
        return f"{recorded.approach}: the re-run reproduces all {n} recorded estimates"
    return (
        f"{recorded.approach}: the re-run differs from the {n} recorded estimates "
        f"({len(rerun)} re-run): check the log's configuration record"
    )
