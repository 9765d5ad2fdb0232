"""Replaying a log's inputs through the pipeline, to a new log or in memory.

:class:`~navkf.replay.replayer.Replayer` is the whole estimation side of a
replay (one pipeline, one status per second of sensor time).
:func:`replay_log` drives it from a log in log-time order (the processing
order of the run that wrote the log) and writes a self-contained output log:
the inputs (bytes copied unchanged), the simulator truth, every estimate and
the statuses, each with the log time of the input that produced it, so the
output replays to the same numbers. :func:`replay_samples` is the in-memory
path (report, verify).

Determinism: nothing here reads a clock or a random source to compute; the
same inputs in the same order with the same :class:`PipelineConfig` give the
same estimates, bit for bit (the JSON wire form round-trips floats exactly).
Pacing (:mod:`navkf.util.pacing`) only decides *when* an input is processed.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from navkf import __version__
from navkf.core.pipeline import PipelineConfig
from navkf.core.samples import Sample, Status
from navkf.errors import NavkfError
from navkf.logs import LogWriter
from navkf.logs.source import LogSource
from navkf.replay.filter_setup import REPLAY_METADATA, FilterSetup, resolve_filter
from navkf.replay.replayer import Progress, Replayer, merged_samples, run_log
from navkf.util.pacing import Pacer

__all__ = [
    "ReplayError",
    "ReplaySummary",
    "default_out_path",
    "replay_log",
    "replay_samples",
]

_WRITER_META = "navkf"  # the LogWriter's own record: every file gets a fresh one


class ReplayError(NavkfError):
    """A log that cannot be replayed (no inputs...)."""


def replay_samples(
    records: Iterable[tuple[int, Sample]], config: PipelineConfig | None = None
) -> Iterator[tuple[int, Sample]]:
    """In memory: ``(log_time_ns, sample)`` of each record followed by its outputs.

    Inputs (accel, position, velocity) go through one :class:`Replayer`
    (:func:`~navkf.replay.replayer.replay_records`, the loop of every replay); each is yielded,
    then the estimate and status it produced (same log time). Other samples
    (truth...) pass through unchanged; recorded estimates and statuses are
    dropped (they would be mistaken for the new ones). Ends with the closing
    status: the merged stream a replayed log holds.
    """
    return merged_samples(records, config)


@dataclass(slots=True)
class ReplaySummary:
    """What a replay did; ``problems`` are the reader's (by kind) and decode errors."""

    source: Path
    out: Path | None
    approach: str
    config_origin: str
    speed: float | None
    inputs: dict[str, int] = field(default_factory=dict)
    estimates: int = 0
    statuses: int = 0
    truth: int = 0
    log_span_s: float = 0.0
    wall_s: float = 0.0
    paced_s: float = 0.0
    max_late_s: float = 0.0
    problem_counts: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    final_status: Status | None = None

    @property
    def speedup(self) -> float:
        """Log time replayed per second of wall time."""
        return self.log_span_s / self.wall_s if self.wall_s > 0 else float("inf")

    def describe(self) -> str:
        counts = ", ".join(f"{n} {t.rsplit('/', 1)[-1]}" for t, n in sorted(self.inputs.items()))
        pace = "max speed" if self.speed is None else f"speed {self.speed:g}x"
        lines = [
            f"replayed {self.source}: {self.log_span_s:.3f} s of log ({counts}) in "
            f"{self.wall_s:.3f} s ({pace}; {self.speedup:.1f}x real time)",
            f"  approach {self.approach}, filter config from {self.config_origin}",
            f"  {self.estimates} estimates, {self.statuses} statuses"
            + (f", {self.truth} truth copied" if self.truth else ""),
        ]
        if self.out is not None:
            lines.append(f"  wrote {self.out}")
        status = self.final_status
        if status is not None:
            lines.append(f"  final status: {status.status}")
        return "\n".join(lines)


def default_out_path(source: str | os.PathLike[str], approach: str | None = None) -> Path:
    """``run.mcap`` → ``run.replay.mcap`` (``run.replay-open_loop.mcap`` with an approach)."""
    path = Path(source)
    stem = path.stem if path.suffix == ".mcap" else path.name
    tag = "replay" if approach is None else f"replay-{approach}"
    return path.with_name(f"{stem}.{tag}.mcap")


def _metadata(
    log: LogSource, setup: FilterSetup, speed: float | None, label: Path
) -> dict[str, dict[str, str]]:
    out = {name: dict(values) for name, values in log.metadata.items() if name != _WRITER_META}
    out[REPLAY_METADATA] = {
        "source": str(label),
        "approach": setup.approach,
        "filter_origin": setup.origin,
        "filter_toml": setup.toml(),
        "speed": "max" if speed is None else repr(float(speed)),
        "navkf_version": __version__,
    }
    return out


def replay_log(
    source: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    setup: FilterSetup | None = None,
    speed: float | None = None,
    progress: Callable[[int, int], Progress] | None = None,
    copy_truth: bool = True,
    label: str | os.PathLike[str] | None = None,
) -> ReplaySummary:
    """Replay the inputs of ``source`` into the log ``out`` (default :func:`default_out_path`).

    ``setup`` defaults to :func:`~navkf.replay.filter_setup.resolve_filter` of the
    log's metadata. ``speed`` ``None`` runs as fast as possible, else paces
    log time at ``speed`` × real time. ``progress(start_ns, end_ns)`` may
    return a callback fed the log time reached. Raises :class:`LogError` for
    a missing or unreadable file and :class:`ReplayError` if it has no inputs;
    problems inside the file are counted in the summary. ``label`` names the
    source in the summary and metadata (the foreign log a temporary MCAP was
    converted from; default ``source``).
    """
    source_path = Path(source)
    shown = Path(label) if label is not None else source_path
    with LogSource(source_path) as log:
        log.require_inputs()
        setup = setup or resolve_filter(metadata=log.metadata)
        out_path = Path(out) if out is not None else default_out_path(source_path)
        if out_path.exists() and out_path.resolve() == source_path.resolve():
            raise ReplayError(f"{out_path}: the output would overwrite the log being replayed")
        pacer = Pacer(speed)
        span = log.time_range_ns()
        tick: Progress | None = None
        if progress is not None and span is not None:
            tick = progress(*span)
        summary = ReplaySummary(shown, out_path, setup.approach, setup.origin, speed)
        replayer = Replayer(setup.pipeline)
        started = time.perf_counter()
        try:
            # at max speed chunks close by size only (a 1 MiB chunk fills in milliseconds;
            # a failed replay deletes its output anyway): no clock read per message
            flush_s = None if speed is None else 1.0
            with LogWriter(
                out_path, metadata=_metadata(log, setup, speed, shown), flush_interval_s=flush_s
            ) as writer:
                done = run_log(log, writer, replayer, pacer, tick, copy_truth)
        except BaseException:
            out_path.unlink(missing_ok=True)  # never leave a half-written output behind
            raise
        summary.wall_s = time.perf_counter() - started
        summary.inputs, summary.truth, summary.log_span_s, summary.final_status = done
        summary.estimates = replayer.estimates
        summary.statuses = replayer.statuses
        summary.max_late_s = pacer.max_late_ns * 1e-9
        summary.paced_s = pacer.paced_ns * 1e-9
        summary.problem_counts = log.problem_counts()
        summary.problems = log.problems()
    if not sum(summary.inputs.values()):
        out_path.unlink(missing_ok=True)
        raise ReplayError(f"{shown}: no readable inputs: {log.refusal_report(summary.inputs)}")
    return summary
