"""An MCAP log as a sample source (driver ``"mcap"``).

:class:`LogSource` is the pure part: a generator of the log's messages in
log-time order (= the processing order of the run that wrote it), decoded
into samples where asked, undecodable ones counted and skipped. The replay
engine, ``--verify`` and the report consume it directly; :class:`McapDriver`
wraps it for ``navkf run`` like any live source, paced by the log's
timestamps on the monotonic clock (:class:`navkf.replay.pacing.Pacer`), or
unpaced.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Collection, Generator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from navkf import wire
from navkf.closing import Closing
from navkf.drivers.base import Driver
from navkf.errors import ConfigError, DecodeError, DriverError, LogError
from navkf.logs import LogReader
from navkf.options import build
from navkf.samples import Sample

if TYPE_CHECKING:
    from navkf.replay.pacing import Pacer

__all__ = [
    "ACCEL_TOPIC",
    "ESTIMATE_TOPIC",
    "INPUT_TOPICS",
    "POSITION_TOPIC",
    "STATUS_TOPIC",
    "TRUTH_TOPIC",
    "LogSource",
    "McapDriver",
    "McapOptions",
]

ACCEL_TOPIC = "/navkf/accel"
POSITION_TOPIC = "/navkf/position"
ESTIMATE_TOPIC = "/navkf/estimate"
STATUS_TOPIC = "/navkf/status"
TRUTH_TOPIC = "/navkf/truth"
INPUT_TOPICS: frozenset[str] = frozenset((ACCEL_TOPIC, POSITION_TOPIC))
"""What the estimator consumes."""

_MAX_DECODE_REPORTS = 20

Record = tuple[int, str, bytes, Sample | None]
"""``(log_time_ns, topic, data, sample)``; ``sample`` is None for topics not decoded."""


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
        decoded with :func:`navkf.wire.decode`; one that does not decode is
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
        if len(self.decode_errors) < _MAX_DECODE_REPORTS:
            self.decode_errors.append(f"{topic} at log time {log_time_ns} ns: {exc}")

    # -- what went wrong --------------------------------------------------------------------
    @property
    def counters(self) -> Counter[str]:
        """The reader's problem counters (plus ``messages``, ``chunks``) and ``decode_error``."""
        out = Counter(self.reader.counters)
        if self._decode_count:
            out["decode_error"] += self._decode_count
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


@dataclass(frozen=True, slots=True)
class McapOptions:
    """Options of the ``mcap`` driver (the ``[sources.<name>]`` table).

    ``speed`` is the pacing factor (1 = as recorded, 10 = ten times faster);
    0 replays as fast as the bus takes it (what does not fit is dropped and
    counted by the bus, so use ``navkf replay`` for exact offline runs).
    ``truth`` also emits the simulator truth of simulated logs.
    """

    path: str
    speed: float = 1.0
    truth: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed >= 0):
            raise ValueError(f"speed must be >= 0 (0 = unpaced), got {self.speed!r}")


class McapDriver(Driver):
    """Plays the inputs of an MCAP log onto the bus, in log-time order, paced.

    Options are the fields of :class:`McapOptions`. The samples keep their
    recorded stamps. Messages that do not decode are counted as rejected.
    """

    name: ClassVar[str] = "mcap"
    idle_sleep_s: ClassVar[float] = 0.0  # poll() itself sleeps until the next sample is due
    #: poll() returns at least this often so that stop() is prompt
    max_wait_s: ClassVar[float] = 0.05
    #: samples per poll() when unpaced
    batch: ClassVar[int] = 256

    def __init__(self, *, source: str | None = None, **options: Any) -> None:
        super().__init__(source=source)
        where = f"sources.{self.source}"
        problems: list[str] = []
        settings = build(McapOptions, options, where, problems)
        if problems or settings is None:
            raise ConfigError(problems or [f"{where}: invalid options"])
        self.settings = settings
        if not Path(self.settings.path).expanduser().is_file():
            raise ConfigError(f"mcap driver: path {self.settings.path!r} is not a readable file")
        self._log: LogSource | None = None
        self._records: Iterator[Record] | None = None
        self._next: Record | None = None
        # imported here: navkf.replay imports this module (its engine reads logs through LogSource)
        from navkf.replay.pacing import Pacer

        self._pacer: Pacer = Pacer(self.settings.speed or None)

    def effective_options(self) -> dict[str, Any]:
        s = self.settings
        return {"path": s.path, "speed": s.speed, "truth": s.truth}

    def open(self) -> None:
        try:
            self._log = LogSource(Path(self.settings.path).expanduser())
            self._log.require_inputs()
        except LogError as exc:
            if self._log is not None:
                self._log.close()
                self._log = None
            raise DriverError(f"mcap driver {self.source!r}: {exc}") from exc
        topics = set(INPUT_TOPICS)
        if self.settings.truth:
            topics.add(TRUTH_TOPIC)
        self._records = self._log.records(topics)

    def poll(self) -> list[Sample] | None:
        if self._records is None:
            return None
        out: list[Sample] = []
        pacer = self._pacer
        while True:
            if self._next is None:
                self._next = next(self._records, None)
                if self._next is None:
                    self._records = None
                    return out or None
            log_time = self._next[0]
            remaining_ns = pacer.due_in_ns(log_time)
            if remaining_ns > 0:
                if out:
                    return out
                pacer.sleep(min(remaining_ns * 1e-9, self.max_wait_s))
                continue
            sample = self._next[3]
            assert sample is not None
            self.counters["received"] += 1
            out.append(sample)
            self._next = None
            if len(out) >= self.batch:
                return out

    def close(self) -> None:
        if self._log is not None:
            counts = self._log.problem_counts()
            if counts.get("decode_error"):
                self.counters["rejected"] += counts["decode_error"]
                self.rejected_by_reason["decode_error"] += counts["decode_error"]
            self._log.close()
            self._log = None
        self._records = None
