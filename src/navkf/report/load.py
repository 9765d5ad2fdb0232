"""Reading a log for a report: its samples, and estimates replayed when it has none.

A log written by ``navkf run`` or ``navkf replay`` holds estimates: the report
shows those. A raw input log (``navkf sim``) has none: its inputs are
replayed in memory with the filter configuration of
:func:`navkf.replay.resolve_filter` (``--config``'s ``[filter]``, else the
log's own record, else the defaults), and the report says so. Either way the
inputs are re-run once more to learn each aid's outcome
(:func:`navkf.report.outcomes.aid_outcomes`), which the log does not record.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path

from navkf.core import wire
from navkf.core.samples import AccelSample, Estimate, InputSample, PositionFix, Sample, VelocityFix
from navkf.core.topics import SMOOTHED_TOPIC
from navkf.logs.source import LogSource
from navkf.replay.engine import ReplayError, replay_samples
from navkf.replay.filter_setup import FilterSetup, resolve_filter
from navkf.report.outcomes import aid_outcomes
from navkf.report.series import SMOOTHED_NAME, EstimateSeries, LogSeries

__all__ = ["LoadedLog", "load_log"]


@dataclass(frozen=True, slots=True)
class LoadedLog:
    """A log's series, its inputs (for re-running approaches) and what the reader found."""

    path: Path
    series: LogSeries
    inputs: list[tuple[int, InputSample]]
    setup: FilterSetup
    replayed: bool
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    problem_counts: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)


def load_log(
    path: str | os.PathLike[str],
    setup: FilterSetup | None = None,
    *,
    config_path: str | os.PathLike[str] | None = None,
) -> LoadedLog:
    """Read every ``/navkf/...`` sample of ``path`` in log-time order (one pass).

    The filter: ``setup``, else :func:`~navkf.replay.resolve_filter` of
    ``config_path`` (its ``[filter]``, exactly as ``navkf replay --config``)
    and the log's own record.

    :class:`~navkf.replay.ReplayError` if the log has no readable inputs.
    """
    source = Path(path)
    with LogSource(source) as log:
        log.require_inputs()
        records: list[tuple[int, Sample]] = []
        smoothed: list[Estimate] = []
        for log_time, topic, _, sample in log.records(wire.TOPICS):
            if topic == SMOOTHED_TOPIC:  # same type as the filter's estimates: kept apart
                smoothed.append(sample)  # type: ignore[arg-type]
            else:
                records.append((log_time, sample))  # type: ignore[arg-type]
        has_estimates = any(type(s) is Estimate for _, s in records)
        setup = setup or resolve_filter(config_path, log.metadata)
        inputs: list[tuple[int, InputSample]] = [
            (t, s) for t, s in records if isinstance(s, AccelSample | PositionFix | VelocityFix)
        ]
        if not inputs:  # e.g. truncated inside the first chunk: empty plots would say nothing
            raise ReplayError(f"{source}: no readable inputs: {log.refusal_report({})}")
        stream = records if has_estimates else list(replay_samples(records, setup.pipeline))
        series = LogSeries.from_records(stream)
        outcomes = aid_outcomes(inputs, setup.pipeline)
        if len(outcomes) == series.aid_stamp_ns.size:
            series = dataclasses.replace(series, aid_outcome=tuple(outcomes))
        if smoothed and has_estimates:
            smooth = EstimateSeries.from_estimates(smoothed, SMOOTHED_NAME)
            series = dataclasses.replace(series, smoothed=smooth)
        return LoadedLog(
            source,
            series,
            inputs,
            setup,
            not has_estimates,
            dict(log.metadata),
            log.problem_counts(),
            log.problems(),
        )
