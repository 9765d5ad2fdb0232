"""Checking that a log's estimates are what its inputs replay to, field by field.

Two estimate streams are equal when they have the same length and every field
of every record is identical: integers and strings by value, floats bit for
bit (NaN equals NaN, ``-0.0`` differs from ``0.0``), which is what the JSON
wire form round-trips. :func:`verify_log` replays a log's inputs in one pass
(in memory, nothing written) and compares the estimates it produces with the
recorded ones in order; :func:`first_mismatch` compares any two streams.

A log that was cut (unfinished: the daemon was killed, or recovered from such
a file) may end with inputs whose estimates never reached the file: the
daemon logs an input before it feeds it, the estimate right after. Replayed
estimates *past the last recorded one* of such a log are therefore expected
and counted (``unrecorded``), not a mismatch; in a finished log they are one
(a lost estimate). A missing estimate anywhere before the end shifts every
later one and is found as a mismatch of ``seq``.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navkf.core import wire
from navkf.core.samples import Estimate
from navkf.core.topics import ESTIMATE_TOPIC, INPUT_TOPICS
from navkf.errors import DecodeError
from navkf.logs.recover import RECOVERED_METADATA
from navkf.logs.source import LogSource
from navkf.replay.engine import ReplayError
from navkf.replay.filter_setup import FilterSetup, resolve_filter
from navkf.replay.replayer import Replayer, replay_records

__all__ = [
    "ESTIMATE_FIELDS",
    "Mismatch",
    "VerifyResult",
    "compare_estimates",
    "first_mismatch",
    "recorded_approach",
    "same_value",
    "verify_log",
]

ESTIMATE_FIELDS: tuple[str, ...] = Estimate._fields
"""The fields compared, in declaration order (``stamp_ns`` and ``seq`` first)."""


@dataclass(frozen=True, slots=True)
class Mismatch:
    """The first difference between recorded (expected) and replayed (got) estimates.

    ``index`` counts estimates from 0. ``field`` is an :class:`Estimate` field
    name, or ``"count"`` when one stream ends early (``expected`` and ``got``
    are then the total number of estimates on each side). ``seq`` and
    ``stamp_ns`` are the recorded estimate's (the replayed one's if none).
    """

    index: int
    field: str
    seq: int | None
    stamp_ns: int | None
    expected: Any
    got: Any

    def describe(self) -> str:
        """One line for a person: where and what."""
        where = f"estimate #{self.index}"
        if self.seq is not None:
            stamp = "" if self.stamp_ns is None else f", stamp {self.stamp_ns * 1e-9:.9f} s"
            where += f" (seq {self.seq}{stamp})"
        if self.field == "count":
            return f"{where}: {self.expected} estimates recorded, {self.got} replayed"
        return f"{where}: {self.field} expected {self.expected!r}, got {self.got!r}"


def same_value(expected: Any, got: Any) -> bool:
    """Bitwise equality for floats (NaN == NaN, signed zeros differ), ``==`` otherwise."""
    if type(expected) is float and type(got) is float:
        if expected != expected or got != got:  # NaN
            return math.isnan(expected) and math.isnan(got)
        return expected == got and math.copysign(1.0, expected) == math.copysign(1.0, got)
    return type(expected) is type(got) and bool(expected == got)


def compare_estimates(index: int, want: Estimate, have: Estimate) -> Mismatch | None:
    """The first field where ``have`` differs from ``want``, as a :class:`Mismatch`."""
    for name in ESTIMATE_FIELDS:
        a, b = getattr(want, name), getattr(have, name)
        if not same_value(a, b):
            return Mismatch(index, name, want.seq, want.stamp_ns, a, b)
    return None


def _count(items: Iterable[Any]) -> int:
    return sum(1 for _ in items)


def first_mismatch(expected: Iterable[Estimate], got: Iterable[Estimate]) -> Mismatch | None:
    """The first difference of two estimate streams, or ``None`` if identical.

    Consumes both; when one ends early the mismatch is ``"count"``.
    """
    want_it, have_it = iter(expected), iter(got)
    index = 0
    for want in want_it:
        have = next(have_it, None)
        if have is None:
            total = index + 1 + _count(want_it)
            return Mismatch(index, "count", want.seq, want.stamp_ns, total, index)
        mismatch = compare_estimates(index, want, have)
        if mismatch is not None:
            return mismatch
        index += 1
    extra = next(have_it, None)
    if extra is not None:
        total = index + 1 + _count(have_it)
        return Mismatch(index, "count", extra.seq, extra.stamp_ns, index, total)
    return None


@dataclass(slots=True)
class VerifyResult:
    """Outcome of :func:`verify_log`: ``mismatch`` is None when every estimate matched."""

    source: Path
    approach: str
    config_origin: str
    recorded: int = 0
    replayed: int = 0
    inputs: int = 0
    unrecorded: int = 0
    """Replayed estimates past the last recorded one, in a cut log (not a mismatch)."""
    cut: bool = False
    """The log was never finished (or was recovered from an unfinished file)."""
    wall_s: float = 0.0
    mismatch: Mismatch | None = None
    problem_counts: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        return self.mismatch is None

    def describe(self) -> str:
        head = (
            f"verified {self.source}: {self.inputs} inputs replayed with approach "
            f"{self.approach} (filter config from {self.config_origin}) in {self.wall_s:.3f} s"
        )
        if self.mismatch is None:
            text = f"{head}\n  identical: all {self.recorded} recorded estimates reproduced"
            if self.unrecorded:
                s = "" if self.unrecorded == 1 else "s"
                text += (
                    f"\n  and {self.unrecorded} estimate{s} replayed from inputs logged after "
                    "the last recorded one: the log was cut before they were written "
                    "(expected after a kill)"
                )
            return text
        return f"{head}\n  MISMATCH at {self.mismatch.describe()}"


def recorded_approach(log: LogSource) -> str | None:
    """The ``approach`` of the first estimate ``log`` recorded (None: none that decodes).

    A look ahead: an estimate that does not decode is skipped without being counted, so
    the replay that follows counts it once.
    """
    # left early, the reader's generator is finalised on return (reference counting)
    for topic, _, data in log.reader.iter_raw([ESTIMATE_TOPIC]):
        try:
            sample = wire.decode(topic, data)
        except DecodeError:
            continue
        if isinstance(sample, Estimate):
            return sample.approach
    return None


def _was_cut(log: LogSource) -> bool:
    recovered = log.metadata.get(RECOVERED_METADATA, {})
    return not log.reader.finished or recovered.get("source_finished") == "false"


def verify_log(
    source: str | os.PathLike[str],
    *,
    setup: FilterSetup | None = None,
    config_path: str | os.PathLike[str] | None = None,
    approach: str | None = None,
) -> VerifyResult:
    """Replay ``source`` in memory and compare with its recorded ``/navkf/estimate``.

    Without ``setup`` the filter config is resolved from ``config_path`` or the
    log's metadata (:func:`~navkf.replay.filter_setup.resolve_filter`) and the
    approach is ``approach`` or the one the recorded estimates name. Stops at
    the first mismatch. :class:`ReplayError` if the log has no inputs or no
    estimates.
    """
    path = Path(source)
    with LogSource(path) as log:
        log.require_inputs()
        if ESTIMATE_TOPIC not in log.topics:
            raise ReplayError(f"{path}: no {ESTIMATE_TOPIC} in the log: nothing to verify")
        if setup is None:
            if approach is not None:
                setup = resolve_filter(config_path, log.metadata, approach)
            else:
                recorded = recorded_approach(log)
                setup = resolve_filter(config_path, log.metadata)
                if recorded is not None and recorded != setup.approach:
                    setup = resolve_filter(
                        config_path, log.metadata, recorded, approach_from="the recorded estimates"
                    )
        result = VerifyResult(path, setup.approach, setup.origin, cut=_was_cut(log))
        started = time.perf_counter()
        expected: deque[Estimate] = deque()
        got: deque[Estimate] = deque()
        index = 0
        fed = replay_records(
            Replayer(setup.pipeline),
            log.reader.iter_raw({*INPUT_TOPICS, ESTIMATE_TOPIC}),
            log.decode_failed,
            decode=(ESTIMATE_TOPIC,),
        )
        for _, topic, _, sample, estimate, _ in fed:
            if topic == ESTIMATE_TOPIC:
                expected.append(sample)  # type: ignore[arg-type]
                result.recorded += 1
            elif sample is None:  # the end
                break
            else:
                result.inputs += 1
                if estimate is None:
                    continue
                got.append(estimate)
                result.replayed += 1
            while expected and got:
                mismatch = compare_estimates(index, expected.popleft(), got.popleft())
                if mismatch is not None:
                    result.mismatch = mismatch
                    break
                index += 1
            if result.mismatch is not None:
                break
        if result.mismatch is None and got and not expected and result.cut:
            result.unrecorded = len(got)
        elif result.mismatch is None and (expected or got):
            ref = (expected or got)[0]
            result.mismatch = Mismatch(
                index, "count", ref.seq, ref.stamp_ns, result.recorded, result.replayed
            )
        result.wall_s = time.perf_counter() - started
        result.problem_counts = log.problem_counts()
        result.problems = log.problems()
    if result.recorded == 0:
        raise ReplayError(f"{path}: {ESTIMATE_TOPIC} has no readable estimates: nothing to verify")
    return result
