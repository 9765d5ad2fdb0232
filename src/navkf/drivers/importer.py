"""Logs written by other tools (tlog, ULog, DataFlash, CAN logs) read as sample streams.

A :class:`LogImporter` reads one foreign log file and yields, in log-time
order, the samples it maps (:class:`~navkf.core.samples.AccelSample`,
:class:`~navkf.core.samples.PositionFix`) and the raw messages they came from
(:class:`RawRecord`, on the importer's own topics, so a converted log loses
nothing). It uses the same mapping code as the live driver of that protocol
(a tlog goes through the MAVLink driver's mapper), so a log and a live link
give the same samples.

Importers are found by file suffix in :data:`IMPORTERS`, like drivers by name:
``suffix → (module, class)``, imported on first use; where a suffix is shared
(``.log``: a candump CAN log, or an ArduPilot DataFlash text log as Mission
Planner writes it) the file's first bytes decide (:func:`importer_class`).
A ``[sources.<name>]`` table's ``driver`` names its importer in
:data:`DRIVER_IMPORTERS` and then wins over the file's type. ``navkf replay``,
``navkf report`` and ``navkf log convert`` take any of them
(:mod:`navkf.replay.imports`).
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

from navkf.core.samples import AccelSample, PositionFix, VelocityFix
from navkf.drivers.registry import lazy_class
from navkf.errors import ConfigError, LogFormatError
from navkf.util.closing import Closing

__all__ = [
    "DRIVER_IMPORTERS",
    "IMPORTERS",
    "MCAP_MAGIC",
    "SNIFF_BYTES",
    "ImportRecord",
    "LogImporter",
    "RawRecord",
    "RawTopic",
    "importer_class",
    "is_dataflash_text",
    "is_mcap",
    "open_importer",
    "quiet_library",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"

#: file suffix (lower case) → (module, class) of its importer
IMPORTERS: dict[str, tuple[str, str]] = {
    ".tlog": ("navkf.drivers.mavlink.tlog", "TlogImporter"),
    ".ulg": ("navkf.drivers.ulog", "UlogImporter"),
    ".bin": ("navkf.drivers.dataflash", "DataflashImporter"),
    ".log": ("navkf.drivers.can.logfile", "CanLogImporter"),
    ".asc": ("navkf.drivers.can.logfile", "CanLogImporter"),
    ".blf": ("navkf.drivers.can.logfile", "CanLogImporter"),
    ".trc": ("navkf.drivers.can.logfile", "CanLogImporter"),
}
#: a ``[sources.<name>]`` table's ``driver`` → (module, class) of the importer it configures
DRIVER_IMPORTERS: dict[str, tuple[str, str]] = {
    "mavlink": IMPORTERS[".tlog"],
    "ulog": IMPORTERS[".ulg"],
    "dataflash": IMPORTERS[".bin"],
    "can": IMPORTERS[".log"],
}
_TEXT_DATAFLASH = ".bin"
"""The importer of a ``.log`` whose content is an ArduPilot DataFlash text log."""
SNIFF_BYTES = 4096
"""How much of a file's start picks its importer where the suffix is ambiguous (``.log``)."""


@dataclass(frozen=True, slots=True)
class RawTopic:
    """A channel for an importer's raw messages (declared with ``LogWriter.add_topic``)."""

    topic: str
    schema_name: str
    schema_data: bytes = b""
    schema_encoding: str = ""
    message_encoding: str = "json"


class RawRecord(NamedTuple):
    """One raw message of the foreign log, already encoded for its :class:`RawTopic`."""

    topic: str
    data: bytes


ImportRecord = tuple[int, AccelSample | PositionFix | VelocityFix | RawRecord]
"""``(log_time_ns, item)``: a mapped input sample or a raw message."""


class LogImporter(Closing, ABC):
    """One foreign log file, read once, front to back.

    ``options`` are the keys of the matching ``[sources.<name>]`` table of a
    ``--config`` file (its ``url``/``path``/``channel`` replaced by the file),
    validated like the live driver's: :class:`~navkf.errors.ConfigError` for a
    bad option, :class:`~navkf.errors.LogError` (or ``LogFormatError``) for a
    file that cannot be read at all. Damage inside the file is counted in
    :attr:`counters` / :attr:`rejected_by_reason` and what is valid is kept.
    """

    #: the driver whose ``[sources.<name>]`` table configures this importer
    driver: ClassVar[str] = ""

    def __init__(self, path: str | os.PathLike[str], *, source: str = "", **options: Any) -> None:
        self.path = Path(path)
        self.source = source or self.driver
        self.options = options
        self.counters: Counter[str] = Counter()
        """``received`` (raw messages read), ``mapped`` (samples made), ``rejected``,
        and ``messages.<TYPE>`` per message type."""
        self.rejected_by_reason: Counter[str] = Counter()
        self.events: list[str] = []
        """Notes a user must see (a level assumption, a fused-estimate aid...)."""
        self.damage: list[str] = []
        """Damage in the file's own definitions (a header, a format record) that left a part
        of it unreadable, one line each; the rest is read. ``log info`` lists it,
        ``replay`` fails on it (exit 1) after replaying the rest."""

    @property
    @abstractmethod
    def raw_topics(self) -> tuple[RawTopic, ...]:
        """The channels :meth:`records` puts raw messages on."""

    @abstractmethod
    def records(self) -> Iterator[ImportRecord]:
        """Samples and raw messages in log-time order (one pass)."""

    def describe(self) -> list[str]:
        """What was read and mapped (for after :meth:`records`): one line each."""
        return []

    def metadata(self) -> dict[str, str]:
        """Recorded in the converted log (``navkf.import``): where it came from, how mapped."""
        return {"importer": type(self).__name__, "path": str(self.path), "source": self.source}

    def reject(self, reason: str) -> None:
        self.counters["rejected"] += 1
        self.rejected_by_reason[reason] += 1

    def close(self) -> None:
        """Release the file."""


def is_mcap(path: str | os.PathLike[str]) -> bool:
    """True when the file starts with the MCAP magic (whatever its name)."""
    try:
        with open(path, "rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


def is_dataflash_text(head: bytes) -> bool:
    """True when ``head`` (a file's first bytes) starts a DataFlash text log (``FMT, 128, …``)."""
    first = head.lstrip(b"\xef\xbb\xbf \t\r\n")  # a BOM or blank lines before the first record
    return first.startswith(b"FMT,") and first[4:].lstrip()[:1].isdigit()


def _head(path: str | os.PathLike[str]) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(SNIFF_BYTES)
    except OSError:
        return b""  # the importer says why it cannot open it


def importer_class(path: str | os.PathLike[str], driver: str | None = None) -> type[LogImporter]:
    """The importer of ``path``: the one of ``driver`` when given, else by suffix and content.

    :class:`LogFormatError` for an unknown type, :class:`ConfigError` for a
    driver that has no importer.
    """
    if driver is not None:
        if driver not in DRIVER_IMPORTERS:
            raise ConfigError(
                f"{path}: driver {driver!r} reads no log file (drivers with a log importer: "
                f"{', '.join(sorted(DRIVER_IMPORTERS))})"
            )
        by_driver: type[LogImporter] = lazy_class(DRIVER_IMPORTERS, driver, LogImporter)
        return by_driver
    suffix = Path(path).suffix.lower()
    if suffix not in IMPORTERS:
        known = ", ".join(["mcap", *sorted(s.lstrip(".") for s in IMPORTERS)])
        raise LogFormatError(
            f"{path}: not an MCAP file and no importer for {suffix or 'files without a suffix'!r} "
            f"(readable: {known})"
        )
    if suffix == ".log" and is_dataflash_text(_head(path)):
        suffix = _TEXT_DATAFLASH
    cls: type[LogImporter] = lazy_class(IMPORTERS, suffix, LogImporter)
    return cls


@contextlib.contextmanager
def quiet_library(sink: io.StringIO) -> Iterator[None]:
    """A parsing library's prints kept from the user, into ``sink``: Python's and C's.

    pyulog and pymavlink print what they find wrong on stdout or stderr, and
    pymavlink's compiled ``dfindexer`` writes to file descriptor 2 itself, so
    that is pointed at a scratch file for the duration (a CLI-side reader: no
    other thread is expected to write to stderr meanwhile). The importer says
    what matters in its own words (``events``, errors).
    """
    with tempfile.TemporaryFile() as scratch:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(scratch.fileno(), 2)
            with contextlib.redirect_stderr(sink), contextlib.redirect_stdout(sink):
                yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def open_importer(path: str | os.PathLike[str], table: dict[str, Any] | None = None) -> LogImporter:
    """The importer of ``path`` configured by a ``[sources.<name>]`` ``table`` (or defaults).

    A ``driver`` key in ``table`` chooses the importer, whatever the file's
    suffix (:class:`ConfigError` for a driver without one).
    """
    options = dict(table or {})
    driver = options.pop("driver", None)
    if driver is None or driver in DRIVER_IMPORTERS:
        cls = importer_class(path, None if driver is None else str(driver))
    else:  # an importer known by its suffix only (a plug-in)
        cls = importer_class(path)
        if driver != cls.driver:
            importer_class(path, str(driver))  # raises: the driver reads no log file
    source = str(options.pop("name", "") or "")
    return cls(path, source=source, **options)
