"""The estimation side of a replay and its per-message loop (compiled by mypyc, setup.py).

:class:`Replayer` is one :class:`~navkf.core.pipeline.Pipeline` fed input samples in
order, plus one :class:`~navkf.core.samples.Status` per second of *sensor* time (at
the first input at or after each whole second, and after the last input).
:func:`replay_records` is the one loop that feeds a Replayer from a log's records
(raw messages, decoded here, or samples decoded already) and yields each record
with the estimate and status its input made: :func:`run_log` (a replay to a new
log), :func:`~navkf.replay.engine.replay_samples` (in memory),
:func:`~navkf.replay.verify.verify_log`, the smoother's recorder
(:mod:`navkf.replay.smooth`) and :func:`~navkf.report.outcomes.aid_outcomes` all
run it. It runs ~10⁶ times per hour of log, hence its own module, compiled with
the hot path.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable, Iterator
from typing import Final, NamedTuple

from navkf.core import wire
from navkf.core.pipeline import Pipeline, PipelineConfig
from navkf.core.samples import (
    AccelSample,
    Estimate,
    InputSample,
    PositionFix,
    Sample,
    Status,
    VelocityFix,
)
from navkf.core.topics import (
    ACCEL_TOPIC,
    ESTIMATE_TOPIC,
    INPUT_TOPICS,
    POSITION_TOPIC,
    STATUS_TOPIC,
    TRUTH_TOPIC,
    VELOCITY_TOPIC,
)
from navkf.errors import DecodeError
from navkf.logs import LogWriter
from navkf.logs.source import LogSource
from navkf.util.pacing import Pacer

__all__ = [
    "END",
    "STATUS_PERIOD_NS",
    "DecodeFailed",
    "Fed",
    "Item",
    "LoopResult",
    "Progress",
    "Replayer",
    "merged_samples",
    "replay_records",
    "run_log",
    "sample_items",
]

STATUS_PERIOD_NS = 1_000_000_000
"""A status per second of sensor time."""

Progress = Callable[[int], None]
"""Called with the log time (ns) reached, about once per second of log time."""

Item = tuple[str, int, bytes | Sample]
"""``(topic, log_time_ns, payload)``: a raw message as ``LogReader.iter_raw`` yields it
(``payload`` its bytes), or a sample already decoded (``payload`` the sample; ``topic``
may then be ``""``)."""

Fed = tuple[int, str, bytes, Sample | None, Estimate | None, Status | None]
"""What :func:`replay_records` yields: a record, and the estimate and status its input made."""

DecodeFailed = Callable[[str, int, DecodeError], None]
"""Told ``(topic, log_time_ns, error)`` of an input that does not decode
(:meth:`~navkf.logs.source.LogSource.decode_failed`)."""

END: Final = ""
"""The topic of :func:`replay_records`' last item (no record has it): the end of the log."""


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


def replay_records(
    replayer: Replayer,
    records: Iterable[Item],
    failed: DecodeFailed | None = None,
    wait: Callable[[int], None] | None = None,
    decode: Collection[str] = (),
) -> Iterator[Fed]:
    """The one loop that feeds a :class:`Replayer` from a log's records, in their order.

    ``records`` are :data:`Item`: a log's raw messages (``LogReader.iter_raw``), or
    samples already decoded. An input (accel, position, velocity; decoded here
    from its bytes, one that does not decode told to ``failed`` and skipped) is
    fed, after ``wait(log_time_ns)`` if given. Yields, per record:

    * an input: ``(log_time_ns, topic, data, input, estimate or None, status or None)``;
    * any other: ``(log_time_ns, topic, data, sample, None, None)``, ``sample`` as given,
      or decoded if its topic is in ``decode``, else None (raw, e.g. truth to copy);
    * last, always: ``(log time of the last record, END, b"", None, None, the closing
      status or None)`` (:meth:`Replayer.finish`).

    ``data`` is the message's bytes (``b""`` for a sample given decoded).
    """
    log_time = 0
    sample: Sample
    # wire.decode and replayer.feed called by name: compiled, those are direct C calls
    for topic, log_time, payload in records:
        if type(payload) is bytes:
            data = payload
            if topic not in (ACCEL_TOPIC, POSITION_TOPIC, VELOCITY_TOPIC):
                other: Sample | None = None
                if topic in decode:
                    try:
                        other = wire.decode(topic, data)
                    except DecodeError as exc:
                        if failed is not None:
                            failed(topic, log_time, exc)
                        continue
                yield log_time, topic, data, other, None, None
                continue
            try:
                sample = wire.decode(topic, data)
            except DecodeError as exc:
                if failed is not None:
                    failed(topic, log_time, exc)
                continue
        else:
            data = b""
            sample = payload  # type: ignore[assignment]
        if (
            type(sample) is AccelSample
            or type(sample) is PositionFix
            or type(sample) is VelocityFix
        ):
            if wait is not None:
                wait(log_time)
            estimate, status = replayer.feed(sample)
            yield log_time, topic, data, sample, estimate, status
        else:
            yield log_time, topic, data, sample, None, None
    yield log_time, END, b"", None, None, replayer.finish()


def sample_items(records: Iterable[tuple[int, Sample]]) -> Iterator[Item]:
    """``(log_time_ns, sample)`` records as :func:`replay_records` takes them (compiled)."""
    for log_time, sample in records:
        yield "", log_time, sample


def merged_samples(
    records: Iterable[tuple[int, Sample]], config: PipelineConfig | None = None
) -> Iterator[tuple[int, Sample]]:
    """:func:`~navkf.replay.engine.replay_samples`' stream (its loop, compiled here)."""
    fed = replay_records(Replayer(config), sample_items(records))
    for log_time, _, _, sample, estimate, status in fed:
        if sample is None:  # the end
            if status is not None:
                yield log_time, status
        elif estimate is not None or status is not None:  # an input and its outputs
            yield log_time, sample
            if estimate is not None:
                yield log_time, estimate
            if status is not None:
                yield log_time, status
        elif not isinstance(sample, Estimate) and not isinstance(sample, Status):
            yield log_time, sample  # an input, or truth...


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
    # write_raw is interpreted either way (a local alias saves the attribute lookup)
    write_raw = writer.write_raw
    wait = pacer.wait if pacer.paced else None
    accels = positions = velocities = truth = 0
    first_ns: int | None = None
    final: Status | None = None
    last_ns = 0
    fed = replay_records(replayer, log.reader.iter_raw(topics), log.decode_failed, wait)
    for log_time, topic, data, sample, estimate, status in fed:
        if sample is None:
            if topic != END:  # truth: copied as recorded, never decoded
                write_raw(topic, data, log_time)
                truth += 1
                continue
            if status is not None:  # the closing status
                write_raw(STATUS_TOPIC, wire.encode(status), log_time, status.stamp_ns)
                final = status
            if tick is not None:
                tick(log_time)
            break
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
        if estimate is not None:
            write_raw(ESTIMATE_TOPIC, wire.encode(estimate), log_time, estimate.stamp_ns)
        if status is not None:
            write_raw(STATUS_TOPIC, wire.encode(status), log_time, status.stamp_ns)
            final = status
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
