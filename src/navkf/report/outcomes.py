"""What the filter did with each position aid of a log, by re-running its inputs.

A log records aids and estimates but not each aid's fate (accepted, rejected
by the gate, late, …). :func:`aid_outcomes` re-runs the inputs through the
production :class:`~navkf.core.pipeline.Pipeline` in memory (replay's loop,
:func:`~navkf.replay.replayer.replay_records`): the same inputs in the
same order with the same configuration give the same outcomes as the run
that wrote the log (replay is bit for bit). Buffered aids get their final
outcome when the accelerometer releases them (in stamp order, as the
Navigator fuses them); an aid still buffered when the log ends, or dropped
by a re-initialisation, is ``rejected_early`` (as the counters say); one still
buffered when the log ends stays ``buffered``.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence

from navkf.core.pipeline import PipelineConfig
from navkf.core.samples import AccelSample, InputSample, PositionFix, VelocityFix
from navkf.estimator.config import AidOutcome
from navkf.replay.replayer import Replayer, replay_records, sample_items

__all__ = ["FUSED", "aid_outcomes"]

FUSED = frozenset({AidOutcome.ACCEPTED.value})
"""Outcomes whose NIS enters the filter's running mean (the status ``nis_mean``)."""


def aid_outcomes(
    inputs: Sequence[tuple[int, InputSample]], config: PipelineConfig | None = None
) -> list[str]:
    """The final :class:`~navkf.estimator.navigator.AidOutcome` value of every aid, in order."""
    replayer = Replayer(config)
    pipeline = replayer.pipeline
    navigator = pipeline.navigator
    outcomes: list[str] = []
    waiting: list[tuple[int, int]] = []  # (stamp_ns, index) of buffered aids, by stamp
    for _, _, _, sample, _, _ in replay_records(replayer, sample_items(inputs)):
        if sample is None:  # the end
            break
        for outcome in pipeline.deferred_outcomes:  # released in stamp order
            _, index = waiting.pop(0)
            if index >= 0:
                outcomes[index] = outcome.value
        if type(sample) is PositionFix or type(sample) is VelocityFix:
            first = pipeline.last_outcome
            assert isinstance(first, AidOutcome)
            # a velocity aid is buffered like a position one, but has no place in the list
            index = len(outcomes) if type(sample) is PositionFix else -1
            if first is AidOutcome.BUFFERED:
                bisect.insort(waiting, (sample.stamp_ns, index))
            if index >= 0:
                outcomes.append(first.value)
        elif type(sample) is not AccelSample:  # as Pipeline.feed would have refused it
            raise TypeError(f"not an input sample: {sample!r}")
        if navigator is not None and len(waiting) > navigator.pending_aids:
            # a re-initialisation dropped the buffered aids ahead of its new time base
            for _, index in waiting[navigator.pending_aids :]:
                if index >= 0:
                    outcomes[index] = AidOutcome.REJECTED_EARLY.value
            del waiting[navigator.pending_aids :]
    for _, index in waiting:
        if index >= 0:
            outcomes[index] = AidOutcome.REJECTED_EARLY.value
    return outcomes
