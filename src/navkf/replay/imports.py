"""Foreign logs (tlog, ULog, DataFlash, CAN logs) into the sample-bus MCAP, and back out.

``navkf log convert`` writes what a :class:`~navkf.drivers.importer.LogImporter`
maps: the inputs on ``/navkf/accel`` and ``/navkf/position`` with the foreign
log's times as log times, the raw messages on the importer's own topics (so
nothing is lost), and a ``navkf.import`` metadata record (the file, the
importer, its options, what it mapped). ``navkf replay``, ``navkf report``
and ``navkf log info`` take a foreign file by converting it first to a
temporary MCAP (:func:`prepared`) and then read that like any navkf log: one
replay path for every source. The conversion reads no clock and draws no
random numbers, so replaying the same file twice gives identical estimates.

The mapping comes from the ``--config`` file's ``[sources.<name>]`` table
whose ``driver`` is the importer's (its ``url``/``path``/``channel`` keys are
the live link's and are replaced by the file); without one, the importer's
defaults (the vertical channel).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navkf import __version__
from navkf.config.sources import source_tables
from navkf.config.toml import read_toml
from navkf.core.samples import AID_KINDS, AccelSample, PositionFix
from navkf.core.topics import (
    ACCEL_TOPIC,
    IMPORT_ACCEL_RATE,
    IMPORT_METADATA,
    POSITION_TOPIC,
    VELOCITY_TOPIC,
)
from navkf.core.wire import STAMP_MAX_NS
from navkf.drivers.importer import (
    DRIVER_IMPORTERS,
    LogImporter,
    RawRecord,
    importer_class,
    is_mcap,
    open_importer,
)
from navkf.errors import ConfigError, LogError, LogFormatError
from navkf.logs import LogWriter
from navkf.replay.engine import ReplayError
from navkf.util.inputs import LOG, regular_file

__all__ = [
    "IMPORT_METADATA",
    "ConvertSummary",
    "convert_log",
    "damage_line",
    "file_table",
    "is_mcap",
    "prepared",
    "require_mapped",
    "source_table",
]

# keys of a live link's table that a log file replaces
_LINK_KEYS = ("url", "path", "interface", "channel", "bitrate", "baud")


@dataclass(slots=True)
class ConvertSummary:
    """What a conversion read and wrote."""

    source: Path
    out: Path
    importer: str
    config_origin: str
    inputs: dict[str, int] = field(default_factory=dict)
    aids: dict[str, int] = field(default_factory=dict)
    """Aids written, by kind (:data:`~navkf.core.samples.AID_KINDS`)."""
    raw: dict[str, int] = field(default_factory=dict)
    log_span_s: float = 0.0
    mapping: list[str] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    rejected_by_reason: dict[str, int] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)
    damage: list[str] = field(default_factory=list)
    """Parts of the file its own definitions left unreadable (a damaged header), one line each."""

    def describe(self, *, temporary: bool = False) -> str:
        """What was converted; ``temporary``: the output is a throw-away file, not named."""
        inputs = ", ".join(f"{n} {t.rsplit('/', 1)[-1]}" for t, n in sorted(self.inputs.items()))
        raw = sum(self.raw.values())
        target = "" if temporary else f" -> {self.out}"
        lines = [
            f"converted {self.source}{target}: {self.log_span_s:.3f} s of log, "
            f"{inputs or 'no inputs'}; {raw} raw messages on {len(self.raw)} topics",
            f"  read by {self.importer}, mapping from {self.config_origin}",
        ]
        lines += [f"  {line}" for line in self.mapping]
        if self.aids:
            kinds = ", ".join(f"{k} {self.aids[k]}" for k in AID_KINDS if k in self.aids)
            lines.append(f"  aids: {kinds}")
        if self.rejected_by_reason:
            why = ", ".join(f"{r} {n}" for r, n in sorted(self.rejected_by_reason.items()))
            lines.append(f"  rejected: {why}")
        lines += [f"  note: {event}" for event in self.events]
        lines += [f"  damaged: {line}" for line in self.damage]
        return "\n".join(lines)


def _tables(config_path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    path = Path(config_path)
    return source_tables(read_toml(path), str(path))


def _options(name: str, table: dict[str, Any]) -> dict[str, Any]:
    options = {k: v for k, v in table.items() if k not in _LINK_KEYS}
    options["name"] = name
    return options


def source_table(config_path: str | os.PathLike[str] | None, driver: str) -> dict[str, Any]:
    """The ``[sources.<name>]`` table of ``config_path`` with this ``driver`` ({} = defaults).

    The link keys (``url``, ``channel``...) are dropped: the file replaces them.
    :class:`ConfigError` when the file holds several such tables (which one is meant?).
    """
    if config_path is None:
        return {}
    found = [(n, t) for n, t in _tables(config_path).items() if t.get("driver") == driver]
    if not found:
        return {}
    if len(found) > 1:
        names = ", ".join(f"sources.{n}" for n, _ in found)
        raise ConfigError(
            f'{config_path}: several tables with driver = "{driver}" ({names}): keep one'
        )
    return _options(*found[0])


def file_table(config_path: str | os.PathLike[str] | None, source: Path) -> dict[str, Any]:
    """The ``[sources.<name>]`` table that maps the foreign log ``source`` ({} = defaults).

    The table whose driver reads this file's type (suffix, and content where a
    suffix is shared); else the one table for a file (no link key such as
    ``url``) whose driver has a log importer: its ``driver`` then wins over the
    file's type. A live link's table of another driver (a ``navkf run``
    config given for its ``[filter]``) is not applied to the file.
    """
    if config_path is None:
        return {}
    try:
        driver = importer_class(source).driver
    except LogFormatError:  # an unknown suffix: only a table's driver can read it
        driver = None
    if driver is not None:
        table = source_table(config_path, driver)
        if table:
            return table
    files = [
        (name, table)
        for name, table in _tables(config_path).items()
        if table.get("driver") in DRIVER_IMPORTERS and not any(k in table for k in _LINK_KEYS)
    ]
    if len(files) > 1:
        names = ", ".join(f"sources.{n}" for n, _ in files)
        raise ConfigError(
            f"{config_path}: several [sources] tables could read {source.name} ({names}): keep one"
        )
    return _options(*files[0]) if files else {}


def _open(source: Path, config_path: str | os.PathLike[str] | None) -> tuple[LogImporter, str]:
    table = file_table(config_path, source)
    origin = f"--config {config_path}" if table else "defaults"
    return open_importer(source, table), origin


def convert_log(
    source: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    config_path: str | os.PathLike[str] | None = None,
) -> ConvertSummary:
    """Write the sample-bus MCAP ``out`` of the foreign log ``source``.

    :class:`~navkf.errors.LogFormatError` for a file no importer reads,
    :class:`ConfigError` for a bad mapping; damage inside the file is counted
    (``rejected_by_reason``) and what is valid is kept. A failed conversion
    leaves no ``out`` behind.
    """
    source_path, out_path = Path(source), Path(out)
    importer, origin = _open(source_path, config_path)
    summary = ConvertSummary(source_path, out_path, type(importer).__name__, origin)
    inputs: Counter[str] = Counter()
    aids: Counter[str] = Counter()
    raw: Counter[str] = Counter()
    first_ns: int | None = None
    last_ns = 0
    accel_first_ns: int | None = None
    accel_last_ns = 0
    try:
        with importer, LogWriter(out_path, flush_interval_s=None) as writer:
            for topic in importer.raw_topics:
                writer.add_topic(
                    topic.topic,
                    topic.schema_name,
                    topic.schema_data,
                    schema_encoding=topic.schema_encoding,
                    message_encoding=topic.message_encoding,
                )
            for log_time_ns, item in importer.records():
                # a damaged time (a flipped byte in a foreign file) loses this record only
                if not 0 <= log_time_ns <= STAMP_MAX_NS or (
                    not isinstance(item, RawRecord) and not 0 <= item.stamp_ns <= STAMP_MAX_NS
                ):
                    importer.reject("time_out_of_range")
                    continue
                if type(item) is RawRecord:
                    writer.write_raw(item.topic, item.data, log_time_ns)
                    raw[item.topic] += 1
                    continue
                assert not isinstance(item, RawRecord)
                writer.write(item, log_time_ns)
                if type(item) is AccelSample:
                    inputs[ACCEL_TOPIC] += 1
                    if accel_first_ns is None:
                        accel_first_ns = item.stamp_ns
                    accel_last_ns = item.stamp_ns
                elif type(item) is PositionFix:
                    inputs[POSITION_TOPIC] += 1
                    aids[item.kind] += 1
                else:
                    inputs[VELOCITY_TOPIC] += 1
                    aids["gps_velocity"] += 1
                if first_ns is None:
                    first_ns = log_time_ns
                last_ns = log_time_ns
            summary.mapping = importer.describe()
            summary.counters = dict(importer.counters)
            summary.rejected_by_reason = dict(importer.rejected_by_reason)
            summary.events = list(importer.events)
            summary.damage = list(importer.damage)
            # the importer's own record wins (its effective options, defaults included)
            meta = {
                "options": json.dumps(importer.options, sort_keys=True, default=str),
                "mapping": "\n".join(summary.mapping),
                "events": "\n".join(summary.events),
                "damage": "\n".join(summary.damage),
                **importer.metadata(),
                "config_origin": origin,
                "navkf_version": __version__,
            }
            n = inputs[ACCEL_TOPIC]
            if accel_first_ns is not None and n > 1 and accel_last_ns > accel_first_ns:
                # the filter's rate follows a slow stream (replay.filter_setup)
                rate_hz = (n - 1) / ((accel_last_ns - accel_first_ns) * 1e-9)
                meta[IMPORT_ACCEL_RATE] = f"{rate_hz:.6g}"
            writer.add_metadata(IMPORT_METADATA, meta)
    except BaseException:
        out_path.unlink(missing_ok=True)
        raise
    summary.inputs = dict(inputs)
    summary.aids = {k: aids[k] for k in AID_KINDS if aids[k]}
    summary.raw = dict(raw)
    summary.log_span_s = 0.0 if first_ns is None else (last_ns - first_ns) * 1e-9
    return summary


def require_mapped(conversion: ConvertSummary) -> None:
    """:class:`~navkf.replay.ReplayError` when nothing of the log became an estimator input.

    A log whose header damage cost it every accelerometer sample says that instead.
    """
    if conversion.damage and ACCEL_TOPIC not in conversion.inputs:
        raise ReplayError(damage_line(conversion, "no accelerometer sample left to replay"))
    if conversion.inputs:
        return
    read = conversion.counters.get("received", 0)
    raise ReplayError(
        f"{conversion.source}: none of its {read} messages mapped to an accelerometer sample or "
        "a position fix (the mapping is printed above; --config with a [sources.<name>] table "
        "changes it)"
    )


def damage_line(conversion: ConvertSummary, outcome: str) -> str:
    """One line for a log whose own definitions are damaged: the first damage, then ``outcome``."""
    more = len(conversion.damage) - 1
    also = f" (and {more} more damaged definition{'s' if more > 1 else ''})" if more > 0 else ""
    return f"{conversion.source}: damaged header: {conversion.damage[0]}{also}; {outcome}"


@contextlib.contextmanager
def prepared(
    source: str | os.PathLike[str], config_path: str | os.PathLike[str] | None = None
) -> Iterator[tuple[Path, ConvertSummary | None]]:
    """``(mcap_path, conversion)``: an MCAP file as it is, a foreign log converted.

    The converted file lives in a temporary folder removed on exit.
    """
    path = regular_file(source, LOG, error=LogError)  # is_mcap and the importers open it
    if path.suffix.lower() == ".mcap" or is_mcap(path):  # a damaged .mcap: the reader says why
        yield path, None
        return
    with tempfile.TemporaryDirectory(prefix="navkf-import-") as folder:
        target = Path(folder) / f"{path.name}.mcap"
        yield target, convert_log(path, target, config_path=config_path)
