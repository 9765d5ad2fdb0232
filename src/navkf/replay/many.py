"""Many logs replayed at once: one job per log, for ``navkf replay A B ... -o DIR --jobs N``.

:func:`replay_to` is the job: a top-level function (picklable, for worker processes
and Dask) that replays one log into one output file exactly as ``navkf replay``
does for a single log, and returns what it would have printed rather than printing
it (jobs run elsewhere; the caller prints their text in the order given).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from navkf.errors import ConfigError, NavkfError
from navkf.logs.source import LogSource
from navkf.replay.engine import ReplayError, default_out_path, replay_log
from navkf.replay.filter_setup import resolve_filter
from navkf.replay.imports import prepared, require_mapped
from navkf.replay.smooth import smooth_log

__all__ = ["ReplayJob", "out_paths", "replay_to"]


@dataclass(frozen=True, slots=True)
class ReplayJob:
    """What one job did: ``ok`` and the lines for people (an error is one line)."""

    source: str
    target: str
    ok: bool
    text: str


def out_paths(sources: list[Path], out_dir: Path) -> list[Path]:
    """``DIR/<name>.replay.mcap`` per source; :class:`ConfigError` when two would collide."""
    targets = [out_dir / default_out_path(s).name for s in sources]
    seen: dict[Path, Path] = {}
    for s, t in zip(sources, targets, strict=True):
        if t in seen:
            raise ConfigError(f"{seen[t]} and {s} would both write {t}: rename one")
        seen[t] = s
    return targets


def replay_to(
    source: str,
    target: str,
    config_path: str | None,
    approach: str | None,
    smooth: bool,
    copy_truth: bool,
) -> ReplayJob:
    """Replay ``source`` into ``target`` (at max speed); never raises a NavkfError."""
    lines: list[str] = []
    try:
        with prepared(source, config_path) as (log_path, conversion):
            if conversion is not None:
                lines.append(conversion.describe(temporary=True))
                require_mapped(conversion)
            with LogSource(log_path) as log:
                log.require_inputs()
                setup = resolve_filter(config_path, log.metadata, approach)
            if smooth and setup.approach != "closed_loop":
                raise ReplayError(
                    f"--smooth smooths the closed-loop filter; the approach is {setup.approach}"
                )
            summary = replay_log(log_path, target, setup=setup, copy_truth=copy_truth, label=source)
        lines.append(summary.describe())
        if smooth:
            try:
                lines.append(smooth_log(target, setup).describe())
            except BaseException:
                Path(target).unlink(missing_ok=True)
                raise
        if summary.problem_counts:
            listed = ", ".join(f"{k} {n}" for k, n in summary.problem_counts.items())
            lines.append(f"  warning: problems in the log: {listed}")
    except ConfigError as exc:
        return ReplayJob(
            source, target, False, f"{source}: config error: {'; '.join(exc.problems)}"
        )
    except NavkfError as exc:
        return ReplayJob(source, target, False, f"{source}: error: {exc}")
    return ReplayJob(source, target, True, "\n".join(lines))
