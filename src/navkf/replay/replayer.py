"""The estimation side of a replay and its per-message loop (compiled by mypyc, setup.py).

:class:`Replayer` is one :class:`~navkf.pipeline.Pipeline` fed input samples in
order, plus one :class:`~navkf.samples.Status` per second of *sensor* time (at
the first input at or after each whole second, and after the last input).
:func:`run_log` is :func:`~navkf.replay.engine.replay_log`'s loop over a log: it
runs ~10⁶ times per hour of log, hence its own module, compiled with the hot path.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from navkf import wire
from navkf.errors import DecodeError
from navkf.logs import LogWriter
from navkf.logs.source import LogSource
from navkf.pacing import Pacer
from navkf.pipeline import Pipeline, PipelineConfig
from navkf.samples import Estimate, InputSample, Status
from navkf.topics import (
    ACCEL_TOPIC,
    ESTIMATE_TOPIC,
    INPUT_TOPICS,
    POSITION_TOPIC,
    STATUS_TOPIC,
    TRUTH_TOPIC,
    VELOCITY_TOPIC,
)

__all__ = ["STATUS_PERIOD_NS", "LoopResult", "Progress", "Replayer", "run_log"]

STATUS_PERIOD_NS = 1_000_000_000
"""A status per second of sensor time."""

Progress = Callable[[int], None]
"""Called with the log time (ns) reached, about once per second of log time."""


class LoopResult(NamedTuple):
    """What :func:`run_log` counted."""

    inputs: dict[str, int]
    truth: int
    log_span_s: float
    final_status: Status | None


class Replayer:
    """One pipeline fed in order; statuses once per second of sensor time.

    ``feed`` returns ``(estimate or None, status or None)`` for one input. A
    status is due at the first input stamped at or after the next whole
    second; a stamp more than one period *before* the last status (sensor
    time restarted) re-anchors the schedule at once, while a delayed aid a
    fraction of a second back does not.
    """

    def __init__(
        self, config: PipelineConfig | None = None, *, status_period_ns: int = STATUS_PERIOD_NS
    ) -> None:
        self.pipeline = Pipeline(config)
        self.status_period_ns = status_period_ns
        self.inputs = 0
        self.estimates = 0
        self.statuses = 0
        self.last_stamp_ns: int | None = None
        """Stamp of the last input fed."""
        # no status while earliest_ns <= stamp < due_ns; the empty interval makes the first due
        self._earliest_ns = 1
        self._due_ns = 0
        self._inputs_at_status = 0

    def feed(self, sample: InputSample) -> tuple[Estimate | None, Status | None]:
        estimate = self.pipeline.feed(sample)
        self.inputs += 1
        if estimate is not None:
            self.estimates += 1
        stamp = self.last_stamp_ns = sample.stamp_ns
        if self._earliest_ns <= stamp < self._due_ns:
            return estimate, None
        return estimate, self._status(stamp)

    def finish(self) -> Status | None:
        """The closing status at the last stamp, unless no input came since the last one."""
        if self.last_stamp_ns is None or self.inputs == self._inputs_at_status:
            return None
        return self._status(self.last_stamp_ns)

    def _status(self, stamp_ns: int) -> Status:
        self.statuses += 1
        self._inputs_at_status = self.inputs
        period = self.status_period_ns
        self._earliest_ns = stamp_ns - period
        self._due_ns = (stamp_ns // period + 1) * period
        return self.pipeline.status(stamp_ns)


def run_log(
    log: LogSource,
    writer: LogWriter,
    replayer: Replayer,
    pacer: Pacer,
    tick: Progress | None,
    copy_truth: bool,
) -> LoopResult:
    """The hot loop of a replay: one pass over the log, one write per message."""
    topics = set(INPUT_TOPICS)
    if copy_truth:
        topics.add(TRUTH_TOPIC)
    # wire.* and replayer.feed called by name: compiled, those are direct C calls (a local
    # alias would make each a generic Python call); write_raw is interpreted either way
    write_raw = writer.write_raw
    wait = pacer.wait if pacer.paced else None
    accels = positions = velocities = truth = 0
    first_ns: int | None = None
    final: Status | None = None
    log_time = last_ns = 0
    # the reader's raw iterator, decoded inline: this loop runs ~10^6 times per hour of log
    for topic, log_time, data in log.reader.iter_raw(topics):
        if topic == TRUTH_TOPIC:  # copied as recorded, never decoded
            write_raw(topic, data, log_time)
            truth += 1
            continue
        try:
            sample = wire.decode(topic, data)
        except DecodeError as exc:
            log.decode_failed(topic, log_time, exc)
            continue
        if wait is not None:
            wait(log_time)
        if first_ns is None:
            first_ns = log_time
        last_ns = log_time
        if topic == ACCEL_TOPIC:
            accels += 1
        elif topic == POSITION_TOPIC:
            positions += 1
        else:
            velocities += 1
        write_raw(topic, data, log_time, sample.stamp_ns)
        estimate, status = replayer.feed(sample)  # type: ignore[arg-type]
        if estimate is not None:
            write_raw(ESTIMATE_TOPIC, wire.encode(estimate), log_time, estimate.stamp_ns)
        if status is not None:
            write_raw(STATUS_TOPIC, wire.encode(status), log_time, status.stamp_ns)
            final = status
            if tick is not None:
                tick(log_time)
    closing = replayer.finish()
    if closing is not None:
        write_raw(STATUS_TOPIC, wire.encode(closing), log_time, closing.stamp_ns)
        final = closing
    if tick is not None:
        tick(log_time)
    return LoopResult(
        {
            t: n
            for t, n in (
                (ACCEL_TOPIC, accels),
                (POSITION_TOPIC, positions),
                (VELOCITY_TOPIC, velocities),
            )
            if n
        },
        truth,
        0.0 if first_ns is None else (last_ns - first_ns) * 1e-9,
        final,
    )
