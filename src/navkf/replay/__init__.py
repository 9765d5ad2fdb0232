"""Replay of MCAP logs through the estimator, faster than real time, reproducibly.

* :func:`replay_log` — a log's inputs through the pipeline into a new,
  self-contained log (inputs, truth, estimates, statuses), paced or at max speed.
* :func:`replay_samples` — the same in memory, as a stream of samples.
* :func:`verify_log` — replay and compare with the estimates the log recorded.
* :func:`resolve_filter` — which ``[filter]`` configuration a replay runs.

The log is read through :class:`navkf.logs.source.LogSource` and paced by
:class:`navkf.util.pacing.Pacer`; ``docs/replay.md`` has the commands and numbers.
"""

from navkf.replay.engine import (
    ReplayError,
    ReplaySummary,
    default_out_path,
    replay_log,
    replay_samples,
)
from navkf.replay.filter_setup import FilterSetup, resolve_filter
from navkf.replay.replayer import Replayer
from navkf.replay.verify import (
    Mismatch,
    VerifyResult,
    first_mismatch,
    recorded_approach,
    verify_log,
)

__all__ = [
    "FilterSetup",
    "Mismatch",
    "ReplayError",
    "ReplaySummary",
    "Replayer",
    "VerifyResult",
    "default_out_path",
    "first_mismatch",
    "recorded_approach",
    "replay_log",
    "replay_samples",
    "resolve_filter",
    "verify_log",
]
