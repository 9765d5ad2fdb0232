"""An MCAP log read as a stream of records in log-time order, decoded where asked.

:class:`LogSource` yields a log's messages in log-time order (= the processing
order of the run that wrote it), decoded into samples where asked; messages
that do not decode are counted and skipped. The replay engine, ``--verify``,
the report and the ``mcap`` driver (:mod:`navkf.drivers.mcap_source`) read
logs through it.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Collection, Generator, Iterator, Mapping
from pathlib import Path

from navkf.core import wire
from navkf.core.samples import Sample
from navkf.core.topics import ACCEL_TOPIC, INPUT_TOPICS, POSITION_TOPIC, REQUIRED_INPUT_TOPICS
from navkf.errors import DecodeError, LogError
from navkf.logs.reader import LogReader
from navkf.util.closing import Closing

__all__ = ["LogSource", "Record", "Refusal"]

_MAX_DECODE_REPORTS = 20

Record = tuple[int, str, bytes, Sample | None]
"""``(log_time_ns, topic, data, sample)``; ``sample`` is None for topics not decoded."""


class Refusal:
    """Messages of one topic refused for one ``DecodeError.reason``: how many, and the first."""

    __slots__ = ("count", "first_log_time_ns", "first_why")

    def __init__(self, log_time_ns: int, why: str) -> None:
        self.count = 0
        self.first_log_time_ns = log_time_ns
        self.first_why = why


class LogSource(Closing):
    """An open log read as a stream of records in log-time order.

    Raises :class:`~navkf.errors.LogError` if the file cannot be opened and
    :class:`~navkf.errors.LogFormatError` if it is not an MCAP file. Problems
    inside the file are counted by the :class:`~navkf.logs.LogReader`
    (:attr:`reader`); messages that do not decode are counted here as
    ``decode_error``. :attr:`counters` and :meth:`problems` merge both.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.reader = LogReader(self.path)
        self.decode_errors: list[str] = []
        self.decode_reasons: Counter[str] = Counter()
        """Messages that did not decode, by ``DecodeError.reason`` (a counter name)."""
        self.refused: dict[str, dict[str, Refusal]] = {}
        """topic → ``DecodeError.reason`` → :class:`Refusal` (count and first offender)."""
        self._decode_count = 0

    # -- what is in the file ----------------------------------------------------------------
    @property
    def topics(self) -> frozenset[str]:
        """Topics with a channel in the file."""
        return frozenset(self.reader.topics)

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        return self.reader.metadata

    def time_range_ns(self) -> tuple[int, int] | None:
        """First and last log time of the file's chunks (None without chunks)."""
        chunks = self.reader.chunks
        if not chunks:
            return None
        return min(c.message_start_ns for c in chunks), max(c.message_end_ns for c in chunks)

    def require_inputs(self) -> None:
        """:class:`LogError` unless the file has an accel or position channel."""
        if not self.topics & INPUT_TOPICS:
            found = ", ".join(sorted(self.topics)) or "no channels"
            problems = ", ".join(f"{kind} {n}" for kind, n in self.problem_counts().items())
            raise LogError(
                f"{self.path}: no estimator inputs ({ACCEL_TOPIC} or {POSITION_TOPIC}) in the log "
                f"(found: {found}" + (f"; problems: {problems})" if problems else ")")
            )

    # -- messages ---------------------------------------------------------------------------
    def records(
        self, topics: Collection[str], decode: Collection[str] | None = None
    ) -> Generator[Record, None, None]:
        """``(log_time_ns, topic, data, sample)`` of ``topics``, in log-time order.

        Messages of the topics in ``decode`` (default: all of ``topics``) are
        decoded with :func:`navkf.core.wire.decode`; one that does not decode is
        counted and skipped. The others carry ``sample=None`` and their bytes
        untouched (for copying).
        """
        wanted = frozenset(decode if decode is not None else topics)
        decoder = wire.decode
        for topic, log_time, data in self.reader.iter_raw(topics):
            if topic in wanted:
                try:
                    sample = decoder(topic, data)
                except DecodeError as exc:
                    self.decode_failed(topic, log_time, exc)
                    continue
                yield log_time, topic, data, sample
            else:
                yield log_time, topic, data, None

    def samples(self, topics: Collection[str] = INPUT_TOPICS) -> Iterator[tuple[int, Sample]]:
        """``(log_time_ns, sample)`` of ``topics``, decoded, in log-time order."""
        for log_time, _, _, sample in self.records(topics):
            assert sample is not None
            yield log_time, sample

    def decode_failed(self, topic: str, log_time_ns: int, exc: DecodeError) -> None:
        """Count one message that did not decode (for loops that decode themselves)."""
        self._decode_count += 1
        self.decode_reasons[exc.reason] += 1
        by_reason = self.refused.setdefault(topic, {})
        refusal = by_reason.get(exc.reason)
        if refusal is None:
            why = str(exc).removeprefix(f"{topic}: ")
            refusal = by_reason[exc.reason] = Refusal(log_time_ns, why)
        refusal.count += 1
        if len(self.decode_errors) < _MAX_DECODE_REPORTS:
            self.decode_errors.append(f"{topic} at log time {log_time_ns} ns: {exc}")

    def refusal_report(
        self, accepted: Mapping[str, int], topics: Collection[str] = INPUT_TOPICS
    ) -> str:
        """Why ``topics`` gave no (or few) samples, per channel, for an error message.

        ``accepted`` counts the messages of each topic that did decode. One
        clause per topic: ``6000 of 6000 /navkf/accel messages refused: missing
        field 'accel_mps2' (first at log time 1000.000 s)`` (several reasons:
        each with its count and first offender), ``no /navkf/position channel``,
        ``no /navkf/position messages`` (a channel, nothing readable on it), or
        ``N /navkf/accel messages read`` when nothing was refused.
        """
        clauses = []
        for topic in sorted(topics):
            ok = accepted.get(topic, 0)
            by_reason = self.refused.get(topic, {})
            refused = sum(r.count for r in by_reason.values())
            if refused:
                parts = [
                    ("" if len(by_reason) == 1 else f"{r.count} ")
                    + f"{r.first_why} (first at log time {r.first_log_time_ns * 1e-9:.3f} s)"
                    for r in sorted(by_reason.values(), key=lambda r: -r.count)
                ]
                clauses.append(
                    f"{refused} of {refused + ok} {topic} messages refused: " + "; ".join(parts)
                )
            elif ok:
                clauses.append(f"{ok} {topic} messages read")
            elif topic in self.topics:
                clauses.append(f"no {topic} messages")
            elif topic in REQUIRED_INPUT_TOPICS:
                clauses.append(f"no {topic} channel")
        problems = [
            f"{k} {v}"
            for k, v in sorted(self.reader.counters.items())
            if v and k not in ("messages", "chunks")
        ]
        if problems:
            clauses.append("file problems: " + ", ".join(problems))
        return "; ".join(clauses)

    # -- what went wrong --------------------------------------------------------------------
    @property
    def counters(self) -> Counter[str]:
        """The reader's problem counters (plus ``messages``, ``chunks``) and ``decode_error``.

        ``decode_error`` counts every message that did not decode;
        ``decode_error.<reason>`` (``decode_error.stamp_out_of_range``...) splits it by reason.
        """
        out = Counter(self.reader.counters)
        if self._decode_count:
            out["decode_error"] += self._decode_count
            for reason, n in self.decode_reasons.items():
                out[f"decode_error.{reason}"] += n
        return out

    def problem_counts(self) -> dict[str, int]:
        """Problems by kind (counters other than ``messages`` and ``chunks``)."""
        return {
            k: v for k, v in sorted(self.counters.items()) if k not in ("messages", "chunks") and v
        }

    def problems(self) -> list[str]:
        """The first few problems of each kind, one line each."""
        return [str(p) for p in self.reader.problems] + list(self.decode_errors)

    def close(self) -> None:
        self.reader.close()
