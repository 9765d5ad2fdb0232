"""An MCAP log as a sample source for ``navkf run`` (driver ``"mcap"``).

:class:`McapDriver` is a thin :class:`~navkf.drivers.base.Driver` over
:class:`navkf.logs.source.LogSource`: it plays the log's inputs onto the bus
like any live source, paced by the log's timestamps on the monotonic clock
(:class:`navkf.util.pacing.Pacer`), or unpaced.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from navkf.config.ranges import check_fields
from navkf.config.tables import build
from navkf.core.samples import Sample
from navkf.core.topics import INPUT_TOPICS, TRUTH_TOPIC
from navkf.drivers.base import Driver
from navkf.errors import ConfigError, DriverError, LogError
from navkf.logs.source import LogSource, Record
from navkf.util.pacing import Pacer

__all__ = ["McapDriver", "McapOptions"]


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
        check_fields(self)  # speed: navkf.config.ranges.RANGES (0 = unpaced)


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
        self._pacer = Pacer(self.settings.speed or None)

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
                return out  # empty: the loop polls again, or stops if asked (max_wait_s)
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
