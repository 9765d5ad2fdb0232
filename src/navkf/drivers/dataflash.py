"""ArduPilot DataFlash (``.bin``, or Mission Planner's text ``.log``) as a log source.

Driver ``"dataflash"``, read with pymavlink (``DFReader_binary``, or
``DFReader_text`` for a file whose first line is a text ``FMT`` record).

Mapping (defaults: the vertical channel, no configuration needed):

* accelerometer: ``IMU`` ``AccX/Y/Z`` of instance ``imu_instance`` (the ``I``
  column; logs before ArduPilot 4.0 name the instances ``IMU``, ``IMU2``,
  ``IMU3``): body FRD specific force, rotated by the latest attitude and
  gravity-compensated through :mod:`navkf.drivers.axis` (as every driver);
* attitude: ``ATT`` (``attitude_message = "auto"``, else ``AHR2`` when the log
  has no ``ATT``), Euler angles in degrees, yaw-pitch-roll;
* aid ``gps``: ``GPS`` of instance ``gps_instance`` with ``Status`` ≥ 3 (3-D
  fix; others rejected as ``no_3d_fix``): ``Alt`` for up/down, ``Lat/Lng`` onto
  the line otherwise; σ = ``VAcc`` / ``HAcc`` of the ``GPA`` record that
  follows it (same instance and ``TimeUS``), else the last one seen, else
  ``position_std_m``; aid ``baro``: ``BARO`` ``Alt`` (instance
  ``baro_instance``), σ = ``baro_std_m`` (default 2 m, ArduPilot's
  ``EK3_ALT_M_NSE``); aid ``gps_velocity``: ``GPS.VZ`` (NED, down-positive;
  negated along ``up``), σ = ``GPA.SAcc``, else ``velocity_std_mps`` (0.7
  m/s, ``EK3_VELD_M_NSE``); ``aid`` unset: every kind the log has (vertical);
* time: ``TimeUS`` (µs since boot) is the sensor time; ArduCopter ≤ 3.2 stamps
  records ``TimeMS`` (ms since boot) instead, and its ``GPS`` record's
  ``TimeMS`` is the GNSS time of week (it has a ``Week`` column), so the boot
  time of that record is its ``T`` column (ms). The log time is the sensor
  time too, never going backwards (file order is ArduPilot's write order). A
  record of a mapped type without any time field is counted
  (``no_time_field``) and said once per type in :attr:`events`.

Damage: pymavlink resynchronises on the next record header after bad bytes
and stops at a record cut by the end of the file; both are counted
(``corrupt_bytes``, ``truncated_bytes``) and said in :attr:`events`, and every
valid record is used. A damaged ``FMT`` record (a column list that does not
match its format characters, or a mapped type without the columns it needs:
one flipped bit turns ``Status`` into ``Stauus``) makes that record type
unreadable: its records are counted (``damaged_format``) and not used, the
damage is said in :attr:`events` and :attr:`damage`, and the other types are
read as usual.

Raw topics (``raw = "read"``, default): every record of the types read, plus
the autopilot's own estimate (``XKF1``/``NKF1``, ``POS``) for comparison
(never fused) and the text messages (``MSG``, ``ERR``, ``EV``, ``MODE``), as
JSON on ``/dataflash/<NAME>``; ``"all"``: every record type; ``"none"``.
Parameters (``PARM``) go to the ``navkf.import`` metadata.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported (the MAVLink driver's rule)

import orjson
from pymavlink import DFReader

from navkf.config.tables import build
from navkf.core.samples import PositionFix, VelocityFix
from navkf.drivers.flightlog import FlightLogOptions, LineMapper, json_raw_topic, resolve_aids
from navkf.drivers.importer import (
    SNIFF_BYTES,
    ImportRecord,
    LogImporter,
    RawRecord,
    RawTopic,
    is_dataflash_text,
    quiet_library,
)
from navkf.errors import ConfigError, LogFormatError

__all__ = ["DataflashImporter", "DataflashOptions"]

_HEADER = b"\xa3\x95"
_FMT_TYPE = 0x80
_FMT_LEN = 89
_REFERENCE = ("XKF1", "NKF1", "POS")
"""The autopilot's own estimate, copied raw for comparison; never fused."""
_TEXT = ("MSG", "ERR", "EV", "MODE")
_OLD_INSTANCE_NAMES = {"IMU": ("IMU", "IMU2", "IMU3"), "BARO": ("BARO", "BAR2", "BAR3")}
_NEEDS: dict[str, tuple[str, ...]] = {
    **dict.fromkeys(_OLD_INSTANCE_NAMES["IMU"], ("AccX", "AccY", "AccZ")),
    **dict.fromkeys(_OLD_INSTANCE_NAMES["BARO"], ("Alt",)),
    "GPS": ("Status", "Lat", "Lng", "Alt"),
    "GPA": ("VAcc", "HAcc"),
    "ATT": ("Roll", "Pitch", "Yaw"),
    "AHR2": ("Roll", "Pitch", "Yaw"),
}
"""The columns each mapped record type must have (a damaged FMT record lacks one)."""


def _time_column(colhash: dict[str, int]) -> tuple[str, int] | None:
    """The boot-time column of a record type and its nanoseconds per unit, or None.

    ``TimeUS`` (µs); before ArduCopter 3.3 ``TimeMS`` (ms), except in the
    ``GPS`` record, where ``TimeMS`` is the GNSS time of week (beside ``Week``)
    and the boot time is ``T`` (ms).
    """
    if "TimeUS" in colhash:
        return "TimeUS", 1_000
    if "TimeMS" in colhash:
        if "Week" in colhash:
            return ("T", 1_000_000) if "T" in colhash else None
        return "TimeMS", 1_000_000
    return None


@dataclass(frozen=True, slots=True)
class DataflashOptions(FlightLogOptions):
    """Options of the ``dataflash`` importer (the ``[sources.<name>]`` table of ``--config``)."""

    imu_instance: int = 0
    attitude_message: Literal["auto", "ATT", "AHR2"] = "auto"
    gps_instance: int = 0
    baro_instance: int = 0
    baro_std_m: float = 2.0  # ArduPilot EK3_ALT_M_NSE default
    velocity_std_mps: float = 0.7  # ArduPilot EK3_VELD_M_NSE default

    def __post_init__(self) -> None:
        FlightLogOptions.__post_init__(self)
        for name in ("imu_instance", "gps_instance", "baro_instance"):
            if not 0 <= getattr(self, name) <= 2:
                raise ValueError(f"{name} must be 0, 1 or 2, got {getattr(self, name)!r}")


def _instance(m: Any, name: str) -> int:
    """The record's instance: its ``I`` column, else the old numbered name (``IMU2`` → 1)."""
    value = getattr(m, "I", None) if "I" in m.fmt.colhash else None
    if value is not None:
        return int(value)
    family = "IMU" if name.startswith("IMU") else "BARO" if name.startswith("BAR") else ""
    names = _OLD_INSTANCE_NAMES.get(family, ())
    return names.index(name) if name in names else 0


class DataflashImporter(LogImporter):
    """An ArduPilot ``.bin`` file as samples (see the module doc for the mapping)."""

    driver: ClassVar[str] = "dataflash"

    def __init__(self, path: Any, *, source: str = "", **options: Any) -> None:
        super().__init__(path, source=source, **options)
        problems: list[str] = []
        opts = build(DataflashOptions, options, f"sources.{self.source}", problems)
        if problems or opts is None:
            raise ConfigError(problems)
        self.df_options = opts
        try:
            with open(self.path, "rb") as f:
                head = f.read(max(3 + _FMT_LEN, SNIFF_BYTES))  # as importer_class sniffs
        except OSError as exc:
            raise LogFormatError(
                f"cannot open: {exc.strerror or exc}", path=str(self.path)
            ) from exc
        self.text = is_dataflash_text(head)
        if not self.text and (head[:3] != _HEADER + bytes([_FMT_TYPE]) or len(head) < _FMT_LEN):
            raise LogFormatError(
                f"not an ArduPilot DataFlash log (it must start with a FMT record: bytes "
                f"A3 95 80, or a text line 'FMT, ...'; got {head[:3].hex(' ') or 'an empty file'})",
                path=str(self.path),
                offset=0,
            )
        self._chatter = io.StringIO()  # pymavlink prints every bad header to stderr
        kind = DFReader.DFReader_text if self.text else DFReader.DFReader_binary
        try:
            with quiet_library(self._chatter):
                self._reader = kind(str(self.path), zero_time_base=True)
        except Exception as exc:  # wrapped: a damaged file is a user problem
            raise LogFormatError(
                f"not a readable DataFlash log ({type(exc).__name__}: {exc})",
                path=str(self.path),
            ) from exc
        present = self._present()
        self._time_of, self._unreadable = self._check_formats(present)
        if not any(n in present for n in _OLD_INSTANCE_NAMES["IMU"]):
            self.close()  # refused: the reader's file is released now, not by the GC
            raise LogFormatError(
                "no accelerometer (IMU records) in this DataFlash log "
                f"(records: {', '.join(sorted(present)) or 'none'})",
                path=str(self.path),
            )
        if opts.attitude == "level":
            self.attitude_name = ""
        elif opts.attitude_message == "auto":
            usable = present - self._unreadable  # a damaged ATT: AHR2, else level
            self.attitude_name = next((n for n in ("ATT", "AHR2") if n in usable), "")
        else:
            self.attitude_name = opts.attitude_message
        self.mapper = LineMapper(opts, self, self.attitude_name in present - self._unreadable)
        usable = present - self._unreadable
        available = set()
        if "GPS" in usable:
            available.add("gps")
            if "VZ" in self._format("GPS").colhash:
                available.add("gps_velocity")
        if usable & set(_OLD_INSTANCE_NAMES["BARO"]):
            available.add("baro")
        self.aids, notes = resolve_aids(opts, available)
        self.events += notes
        if "GPS" not in present and (opts.aid is None or "gps" in opts.aid):
            self.events.append("no GPS records in the log")
        self._gpa_sacc = "GPA" in usable and "SAcc" in self._format("GPA").colhash
        self.present = present
        g, b = opts.gps_instance, opts.baro_instance
        vertical = opts.axis in ("up", "down")
        mapped_aids = {
            "gps": f"GPS[{g}].Alt (+GPA.VAcc)" if vertical else f"GPS[{g}].Lat/Lng (+GPA.HAcc)",
            "baro": f"BARO[{b}].Alt",
            "gps_velocity": f"GPS[{g}].VZ (+GPA.SAcc)",
        }
        self.mapping = {
            "accel": f"IMU[{opts.imu_instance}]",
            "attitude": self.attitude_name or "level",
            **{k: v for k, v in mapped_aids.items() if k in self.aids},
        }
        read = {*_OLD_INSTANCE_NAMES["IMU"], self.attitude_name}
        if opts.aid is None or {"gps", "gps_velocity"} & set(opts.aid):
            read |= {"GPS", "GPA"}  # copied raw even when damaged or unused: nothing lost
        if "baro" in self.aids:
            read |= set(_OLD_INSTANCE_NAMES["BARO"])
        self._raw_names = (
            set()
            if opts.raw == "none"
            else set(present) - {"FMT", "FMTU", "UNIT", "MULT", "PARM"}
            if opts.raw == "all"
            else (read | set(_REFERENCE) | set(_TEXT)) & set(present)
        )
        self.parameters: dict[str, float] = {}

    def _present(self) -> set[str]:
        """Record names with at least one record (the reader's index)."""
        counts = getattr(self._reader, "counts", None)
        out = set()
        for name, type_id in self._reader.name_to_id.items():
            if isinstance(counts, dict):  # the text reader counts by name
                if counts.get(name):
                    out.add(name)
            elif isinstance(counts, list | tuple) and type_id < len(counts):
                if counts[type_id]:
                    out.add(name)
            else:
                out.add(name)
        return out

    def _format(self, name: str) -> Any:
        """The reader's format of record type ``name`` (the text reader keys them by name)."""
        formats = self._reader.formats
        return formats[name] if self.text else formats[self._reader.name_to_id[name]]

    def _check_formats(self, present: set[str]) -> tuple[dict[str, tuple[str, int]], set[str]]:
        """``(time column and ns per unit by type, the types not to read)`` from the FMT records.

        A type whose column list does not match its format characters, or a
        mapped type without a column it needs, is damaged (one event each).
        A mapped type without a time column is said once; its records are then
        counted ``no_time_field`` as they come.
        """
        time_of: dict[str, tuple[str, int]] = {}
        unreadable: set[str] = set()
        for name in sorted(present):
            fmt = self._format(name)
            columns = list(fmt.columns)
            needed = _NEEDS.get(name, ())
            lost = [c for c in needed if c not in fmt.colhash]
            if len(columns) != len(fmt.msg_fmts) or len(set(columns)) != len(columns):
                why = (
                    f"its FMT lists {len(columns)} columns for {len(fmt.msg_fmts)} fields "
                    f"({','.join(columns)[:120]})"
                )
            elif lost:
                why = f"no column {', '.join(lost)} (columns: {','.join(columns)[:120]})"
            else:
                why = ""
            if why:
                unreadable.add(name)
                self.damage.append(
                    f"FMT of {name} damaged: {why}; its {self._count(name)} records are not used"
                )
                continue
            found = _time_column(fmt.colhash)
            if found is not None:
                time_of[name] = found
            elif name in _NEEDS:
                self.events.append(
                    f"{name} records carry no time field (TimeUS, TimeMS): not used "
                    "(counted as no_time_field)"
                )
        return time_of, unreadable

    def _count(self, name: str) -> int:
        counts = self._reader.counts
        if isinstance(counts, dict):
            return int(counts.get(name, 0))
        return int(counts[self._reader.name_to_id[name]])

    @property
    def raw_topics(self) -> tuple[RawTopic, ...]:
        out = []
        for name in sorted(self._raw_names):
            fmt = self._format(name)
            out.append(json_raw_topic(f"/dataflash/{name}", f"dataflash.{name}", list(fmt.columns)))
        return tuple(out)

    # -- the samples ------------------------------------------------------------------------
    def records(self) -> Iterator[ImportRecord]:
        reader = self._reader
        o = self.df_options
        mapper = self.mapper
        counters = self.counters
        raw_names = self._raw_names
        attitude_name = self.attitude_name
        time_of = self._time_of
        unreadable = self._unreadable
        want_gnss = bool({"gps", "gps_velocity"} & set(self.aids))
        want_baro = "baro" in self.aids
        log_ns = 0
        pending: Any = None  # a GPS record waiting for the GPA that follows it
        nan = float("nan")
        accuracy: tuple[float, float, float] = (nan, nan, nan)  # last (VAcc, HAcc, SAcc)
        start = 0
        with quiet_library(self._chatter):
            reader.rewind()
            while True:
                start = reader.offset
                m = reader.recv_msg()
                if m is None:
                    break
                name = m.get_type()
                if not self.text:  # a text line has no fixed length
                    skipped = reader.offset - start - m.fmt.len
                    if skipped > 0:
                        self._corrupt(skipped, start)
                counters["received"] += 1
                counters[f"messages.{name}"] += 1
                if name in unreadable:
                    self.reject("damaged_format")
                    continue
                if pending is not None and not (
                    name == "GPA" and _instance(m, name) == o.gps_instance
                ):  # no GPA of its own: the fix goes with the last accuracy known
                    for fix in self._gnss(pending, accuracy):
                        yield log_ns, fix
                    pending = None
                timing = time_of.get(name)
                stamp_ns = -1
                if timing is not None:
                    stamp_ns = int(getattr(m, timing[0])) * timing[1]
                    log_ns = max(log_ns, stamp_ns)
                if name == "PARM":
                    self.parameters[str(m.Name)] = float(m.Value)
                    continue
                if name in raw_names:
                    body = m.to_dict()
                    del body["mavpackettype"]
                    yield log_ns, RawRecord(f"/dataflash/{name}", orjson.dumps(body))
                if stamp_ns < 0:
                    if name in _NEEDS:
                        self.reject("no_time_field")
                    continue
                if name == attitude_name:
                    mapper.euler_deg(m.Roll, m.Pitch, m.Yaw)
                elif name in _OLD_INSTANCE_NAMES["IMU"]:
                    if _instance(m, name) == o.imu_instance:
                        sample = mapper.accel(stamp_ns, m.AccX, m.AccY, m.AccZ)
                        if sample is not None:
                            yield log_ns, sample
                elif want_gnss and name == "GPS":
                    if _instance(m, name) == o.gps_instance:
                        pending = (stamp_ns, m)
                elif want_gnss and name == "GPA":
                    if _instance(m, name) == o.gps_instance:
                        s_acc = float(m.SAcc) if self._gpa_sacc else nan
                        accuracy = (float(m.VAcc), float(m.HAcc), s_acc)
                        if pending is not None:
                            for fix in self._gnss(pending, accuracy):
                                yield log_ns, fix
                            pending = None
                elif (
                    want_baro
                    and name in _OLD_INSTANCE_NAMES["BARO"]
                    and _instance(m, name) == o.baro_instance
                ):
                    aid = mapper.baro(stamp_ns, float(m.Alt))
                    if aid is not None:
                        yield log_ns, aid
            if pending is not None:
                for fix in self._gnss(pending, accuracy):
                    yield log_ns, fix
            # from the end of the last whole record: a cut record, or bad bytes up to the end
            left = 0 if self.text else reader.data_len - start
            if left > 0:
                counters["truncated_bytes"] += left
                self.events.append(
                    f"{self.path}: the log ends inside a record ({left} bytes at offset "
                    f"{start} cut off): truncated; everything before it is used"
                )

    def _gnss(
        self, pending: tuple[int, Any], accuracy: tuple[float, float, float]
    ) -> list[PositionFix | VelocityFix]:
        """The aids of one GPS record: its position and its vertical velocity, as asked for."""
        stamp_ns, m = pending
        if int(m.Status) < 3:
            self.reject("no_3d_fix")
            return []
        v_acc_m, h_acc_m, s_acc_mps = accuracy
        out: list[PositionFix | VelocityFix] = []
        if "gps" in self.aids:
            fix = self.mapper.gnss(
                stamp_ns, float(m.Lat), float(m.Lng), float(m.Alt), v_acc_m, h_acc_m
            )
            if fix is not None:
                out.append(fix)
        if "gps_velocity" in self.aids:
            velocity = self.mapper.velocity(stamp_ns, float(m.VZ), s_acc_mps)  # VZ: NED down
            if velocity is not None:
                out.append(velocity)
        return out

    def _corrupt(self, skipped: int, offset: int) -> None:
        self.counters["corrupt_bytes"] += skipped
        self.counters["corrupt_spans"] += 1
        if self.counters["corrupt_spans"] <= 5:
            self.events.append(
                f"{self.path}: {skipped} unreadable bytes at offset {offset} skipped "
                "(corrupt: no record header there); reading resumed at the next record"
            )

    # -- reports ----------------------------------------------------------------------------
    def describe(self) -> list[str]:
        lines = [
            "ArduPilot DataFlash: "
            + ", ".join(
                f"{n} {self.counters[f'messages.{n}']}"
                for n in sorted(self.present)
                if self.counters[f"messages.{n}"]
            ),
            "mapped: "
            + ", ".join(f"{k} <- {v}" for k, v in self.mapping.items())
            + f"; axis {self.df_options.axis}",
        ]
        return lines

    def metadata(self) -> dict[str, str]:
        out = super().metadata()
        out.update(
            {
                "format": "ardupilot_dataflash",
                "options": orjson.dumps(
                    {f.name: getattr(self.df_options, f.name) for f in fields(DataflashOptions)}
                ).decode(),
                "mapping": orjson.dumps(self.mapping).decode(),
                "parameters": orjson.dumps(self.parameters).decode(),
                "corrupt_bytes": str(self.counters["corrupt_bytes"]),
                "truncated_bytes": str(self.counters["truncated_bytes"]),
            }
        )
        return out

    def close(self) -> None:
        reader = getattr(self, "_reader", None)
        if reader is not None:
            with contextlib.suppress(Exception):
                reader.data_map.close()
                reader.filehandle.close()
