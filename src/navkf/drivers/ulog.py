"""PX4 ULog (``.ulg``) as a log source (driver ``"ulog"``), read with pyulog.

Mapping (defaults: the vertical channel, no configuration needed):

* accelerometer: ``sensor_combined.accelerometer_m_s2`` (the average over
  ``accelerometer_integral_dt``, stamped ``timestamp +
  accelerometer_timestamp_relative``), or ``sensor_accel`` ``x, y, z``
  (instance ``accel_instance``; stamped ``timestamp_sample``); body FRD
  specific force, rotated by the latest ``vehicle_attitude`` quaternion and
  gravity-compensated through :mod:`navkf.drivers.axis` (as every driver);
* aid ``gps``: ``vehicle_gps_position`` (else ``sensor_gps``): MSL altitude
  with σ = ``epv`` for up/down, latitude/longitude onto the line with σ =
  ``eph`` otherwise; fixes with ``fix_type`` < 3 are rejected (``no_3d_fix``);
  aid ``baro``: ``vehicle_air_data.baro_alt_meter``, σ = ``baro_std_m``
  (default 3.5 m, PX4's ``EKF2_BARO_NOISE``);
* time: sensor time = the sample's own time in µs since boot
  (``timestamp_sample`` where the topic has it, else ``timestamp``); log time =
  ``timestamp`` (when PX4 published it), so a late GNSS fix reaches the
  filter after the newer accelerometer samples, as on the vehicle.

Raw topics (``raw = "read"``, default): every message of each topic read, plus
PX4's own estimate ``vehicle_local_position`` (for comparison, never fused) and
the logged text messages, as JSON on ``/ulog/<topic>`` (``/ulog/<topic>/<id>``
for instance ≥ 1) and ``/ulog/logging``; ``raw = "all"``: every topic of the
log; ``"none"``: no raw messages. Parameters and the log's info go to the
``navkf.import`` metadata.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterator
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal

import numpy as np
import orjson
from numpy.typing import NDArray
from pyulog import ULog  # type: ignore[import-untyped]

from navkf.drivers.flightlog import FlightLogOptions, LineMapper, json_raw_topic
from navkf.drivers.importer import ImportRecord, LogImporter, RawRecord, RawTopic, quiet_library
from navkf.errors import ConfigError, LogFormatError
from navkf.options import build

__all__ = ["UlogImporter", "UlogOptions"]

_REFERENCE_TOPICS = ("vehicle_local_position",)
"""PX4's own (EKF2) estimate, copied raw for comparison; never fused."""
_READ_TOPICS = (
    "sensor_combined",
    "sensor_accel",
    "vehicle_attitude",
    "vehicle_gps_position",
    "sensor_gps",
    "vehicle_air_data",
)
_RELATIVE_INVALID = 0x7FFFFFFF  # PX4 RELATIVE_TIMESTAMP_INVALID
_LOGGING_TOPIC = "/ulog/logging"
_MAX_SAID = 3
"""pyulog's distinct complaints passed on (a damaged file repeats itself)."""
_MAX_LISTED = 12


def _listing(names: list[str]) -> str:
    """Topic names for an error line: the first dozen, then how many more."""
    if not names:
        return "none"
    more = f", … {len(names) - _MAX_LISTED} more" if len(names) > _MAX_LISTED else ""
    return ", ".join(names[:_MAX_LISTED]) + more


@dataclass(frozen=True, slots=True)
class UlogOptions(FlightLogOptions):
    """Options of the ``ulog`` importer (the ``[sources.<name>]`` table of ``--config``)."""

    accel: Literal["auto", "sensor_combined", "sensor_accel"] = "auto"
    accel_instance: int = 0
    gps: Literal["auto", "vehicle_gps_position", "sensor_gps"] = "auto"
    gps_instance: int = 0
    baro_std_m: float = 3.5  # PX4 EKF2_BARO_NOISE default

    def __post_init__(self) -> None:
        FlightLogOptions.__post_init__(self)
        for name in ("accel_instance", "gps_instance"):
            if not 0 <= getattr(self, name) <= 255:
                raise ValueError(f"{name} must be in 0 .. 255, got {getattr(self, name)!r}")


def _raw_name(name: str, multi_id: int) -> str:
    return f"/ulog/{name}" if multi_id == 0 else f"/ulog/{name}/{multi_id}"


class _Stream:
    """One ULog dataset: its rows as columns, and what each row becomes."""

    def __init__(self, data: Any, kind: str, topic: str | None) -> None:
        self.name: str = data.name
        self.multi_id: int = data.multi_id
        self.columns: dict[str, NDArray[Any]] = data.data
        self.kind = kind  # "accel", "attitude", "gps", "baro" or "" (raw only)
        self.topic = topic  # raw channel, None when not copied
        self.log_time_us: NDArray[np.uint64] = self.columns["timestamp"]

    def col(self, name: str) -> list[Any] | None:
        values = self.columns.get(name)
        return None if values is None else values.tolist()

    def raw_rows(self) -> list[bytes]:
        names = list(self.columns)
        columns = [self.columns[n].tolist() for n in names]
        return [
            orjson.dumps(dict(zip(names, row, strict=True))) for row in zip(*columns, strict=True)
        ]


class UlogImporter(LogImporter):
    """A PX4 ``.ulg`` file as samples (see the module doc for the mapping)."""

    driver: ClassVar[str] = "ulog"

    def __init__(self, path: Any, *, source: str = "", **options: Any) -> None:
        super().__init__(path, source=source, **options)
        problems: list[str] = []
        opts = build(UlogOptions, options, f"sources.{self.source}", problems)
        if problems or opts is None:
            raise ConfigError(problems)
        self.ulog_options = opts
        chatter = io.StringIO()  # pyulog prints what it finds damaged on stdout
        try:
            # pyulog raises anything from struct.error to IndexError on a damaged header
            with quiet_library(chatter):
                definitions = ULog(str(self.path), None, True, True).message_formats
                damaged = self._damaged_definitions(definitions)
                wanted = [
                    name
                    for name in (
                        definitions if opts.raw == "all" else _READ_TOPICS + _REFERENCE_TOPICS
                    )
                    if name not in damaged
                ]
                self._ulog = ULog(str(self.path), wanted, True)  # parses only what it keeps
        except FileNotFoundError as exc:
            raise LogFormatError(f"cannot open: {exc.strerror}", path=str(self.path)) from exc
        except OSError as exc:
            raise LogFormatError(f"cannot read: {exc}", path=str(self.path)) from exc
        except Exception as exc:  # wrapped: a damaged file is a user problem
            raise LogFormatError(
                f"not a readable PX4 ULog file ({type(exc).__name__}: {exc})",
                path=str(self.path),
            ) from exc
        # each distinct line once, in pyulog's words: "File corruption detected ..."
        self.library_says = list(
            dict.fromkeys(filter(None, map(str.strip, chatter.getvalue().splitlines())))
        )
        self.events += [f"pyulog: {line}" for line in self.library_says[:_MAX_SAID]]
        self._data: list[Any] = list(self._ulog.data_list)
        self._streams = self._select()

    def _damaged_definitions(self, formats: dict[str, Any]) -> set[str]:
        """The topics whose format definition lost its ``timestamp`` field (a flipped bit).

        pyulog stops reading the whole file at the first message of such a
        topic (it looks for the time where there is none), so they are left
        out of the parse: their messages are lost, the rest of the file is
        read. A type used only inside others (no ``timestamp`` of its own) is
        not a topic. Topics navkf reads go to :attr:`damage`, others to
        :attr:`events`.
        """
        nested = {type_name for f in formats.values() for type_name, _, _ in f.fields}
        damaged = {
            name
            for name, f in formats.items()
            if name not in nested and not any(field == "timestamp" for _, _, field in f.fields)
        }
        read = set(_READ_TOPICS + _REFERENCE_TOPICS)
        for name in sorted(damaged):
            fields = ", ".join(field for _, _, field in formats[name].fields[:4])
            line = (
                f"format definition of {name} damaged: no 'timestamp' field (fields: {fields}, "
                "…); its messages are not read"
            )
            if name in read or self.ulog_options.raw == "all":
                self.damage.append(line)
            else:
                self.events.append(f"{line} (navkf does not use {name})")
        return damaged

    # -- what the log holds -----------------------------------------------------------------
    def _dataset(self, name: str, multi_id: int = 0) -> Any | None:
        for d in self._data:
            if d.name == name and d.multi_id == multi_id and len(d.data["timestamp"]):
                return d
        return None

    def _select(self) -> list[_Stream]:
        o = self.ulog_options
        with_data = sorted({str(d.name) for d in self._data if len(d.data["timestamp"])})
        accel = None
        if o.accel in ("auto", "sensor_combined"):
            accel = self._dataset("sensor_combined")
        if accel is None and o.accel in ("auto", "sensor_accel"):
            accel = self._dataset("sensor_accel", o.accel_instance)
        if accel is None and any(
            line.startswith(f"format definition of {t} ")
            for t in ("sensor_combined", "sensor_accel")
            for line in self.damage
        ):
            pass  # said in self.damage: the rest of the log is still read (log info lists it)
        elif accel is None:
            wanted = (
                "sensor_combined or sensor_accel"
                if o.accel == "auto"
                else f"{o.accel} (instance {o.accel_instance})"
                if o.accel == "sensor_accel"
                else o.accel
            )
            # a topic can be defined in the header and still hold no message: a cut file
            defined = [
                t for t in ("sensor_combined", "sensor_accel") if t in self._ulog.message_formats
            ]
            if not self._ulog.message_formats:
                why = "; it defines no topic at all: cut short in its header"
            elif defined and not any(t in with_data for t in defined):
                why = f"; {' and '.join(defined)} defined but never logged: truncated or damaged"
            else:
                why = ""
            said = (
                f" (pyulog: {'; '.join(self.library_says[:_MAX_SAID])})"
                if self.library_says
                else ""
            )
            raise LogFormatError(
                f"no accelerometer ({wanted}) in this ULog{why}{said}; topics read with data: "
                f"{_listing(with_data)}",
                path=str(self.path),
            )
        attitude = None if o.attitude == "level" else self._dataset("vehicle_attitude")
        aid = None
        if o.aid == "gps":
            if o.gps in ("auto", "vehicle_gps_position"):
                aid = self._dataset("vehicle_gps_position", o.gps_instance)
            if aid is None and o.gps in ("auto", "sensor_gps"):
                aid = self._dataset("sensor_gps", o.gps_instance)
            if aid is None:
                self.events.append("no GNSS fixes (vehicle_gps_position, sensor_gps) in the log")
        else:
            aid = self._dataset("vehicle_air_data")
            if aid is None:
                self.events.append("no barometric altitude (vehicle_air_data) in the log")
        self.mapper = LineMapper(o, self, attitude is not None)
        # tie order at equal log times: attitude, then the aid, then the accelerometer
        chosen: list[tuple[Any, str]] = [
            (d, kind)
            for d, kind in ((attitude, "attitude"), (aid, o.aid), (accel, "accel"))
            if d is not None
        ]
        streams = [
            _Stream(d, kind, None if o.raw == "none" else _raw_name(d.name, d.multi_id))
            for d, kind in chosen
        ]
        used = {(d.name, d.multi_id) for d, _ in chosen}
        if o.raw != "none":
            for d in self._data:
                key = (d.name, d.multi_id)
                if key in used or not len(d.data["timestamp"]):
                    continue
                if o.raw == "all" or d.name in _REFERENCE_TOPICS:
                    streams.append(_Stream(d, "", _raw_name(d.name, d.multi_id)))
                    used.add(key)
        self.mapping = {
            s.kind: f"{s.name}" + (f"[{s.multi_id}]" if s.multi_id else "")
            for s in streams
            if s.kind
        }
        return streams

    @property
    def raw_topics(self) -> tuple[RawTopic, ...]:
        out = [
            json_raw_topic(s.topic, f"ulog.{s.name}", list(s.columns))
            for s in self._streams
            if s.topic is not None
        ]
        if self.ulog_options.raw != "none":
            out.append(json_raw_topic(_LOGGING_TOPIC, "ulog.logging", ["level", "message", "tag"]))
        return tuple(out)

    # -- the samples ------------------------------------------------------------------------
    def records(self) -> Iterator[ImportRecord]:
        streams = self._streams
        times = np.concatenate([s.log_time_us.astype(np.int64) for s in streams])
        which = np.concatenate(
            [np.full(len(s.log_time_us), i, dtype=np.int64) for i, s in enumerate(streams)]
        )
        rows = np.concatenate([np.arange(len(s.log_time_us), dtype=np.int64) for s in streams])
        order = np.argsort(times, kind="stable")
        makers = [self._maker(s) for s in streams]
        raws = [s.raw_rows() if s.topic is not None else None for s in streams]
        logging = self._logged() if self.ulog_options.raw != "none" else []
        li = 0
        counters = self.counters
        for t_us, i, r in zip(
            times[order].tolist(), which[order].tolist(), rows[order].tolist(), strict=True
        ):
            log_ns = t_us * 1000
            while li < len(logging) and logging[li][0] <= log_ns:
                yield logging[li]
                li += 1
            stream = streams[i]
            counters["received"] += 1
            counters[f"messages.{stream.name}"] += 1
            raw = raws[i]
            if raw is not None:
                yield log_ns, RawRecord(stream.topic or "", raw[r])
            sample = makers[i](r)
            if sample is not None:
                yield log_ns, sample
        yield from logging[li:]

    def _logged(self) -> list[tuple[int, RawRecord]]:
        out = []
        for m in getattr(self._ulog, "logged_messages", []):
            body = {
                "level": m.log_level_str(),
                "message": m.message,
                "tag": getattr(m, "tag", None),
            }
            out.append((int(m.timestamp) * 1000, RawRecord(_LOGGING_TOPIC, orjson.dumps(body))))
        out.sort(key=lambda rec: rec[0])
        return out

    def _maker(self, s: _Stream) -> Any:
        """``row -> sample or None`` for the stream's kind (state updates return None)."""
        mapper = self.mapper
        t = s.col("timestamp") or []
        # the sample's own time; 0 where PX4 left it unset (a GNSS receiver without a fix)
        sample_t = s.col("timestamp_sample") or t
        stamps: list[int] = [int(ts or tp) * 1000 for ts, tp in zip(sample_t, t, strict=True)]

        def stamp_ns(r: int) -> int:
            return stamps[r]

        if s.kind == "attitude":
            q = [s.col(f"q[{k}]") or [] for k in range(4)]

            def attitude(r: int) -> None:
                mapper.quaternion(q[0][r], q[1][r], q[2][r], q[3][r])

            return attitude
        if s.kind == "accel":
            if s.name == "sensor_combined":
                fx, fy, fz = (s.col(f"accelerometer_m_s2[{k}]") or [] for k in range(3))
                rel = s.col("accelerometer_timestamp_relative") or [0] * len(t)

                def combined(r: int) -> Any:
                    if rel[r] == _RELATIVE_INVALID:
                        self.reject("accel_stamp_invalid")
                        return None
                    return mapper.accel((t[r] + rel[r]) * 1000, fx[r], fy[r], fz[r])

                return combined
            ax, ay, az = (s.col(k) or [] for k in ("x", "y", "z"))
            return lambda r: mapper.accel(stamp_ns(r), ax[r], ay[r], az[r])
        if s.kind == "gps":
            if s.col("latitude_deg") is not None:
                lat, lon, alt = (
                    s.col(k) or [] for k in ("latitude_deg", "longitude_deg", "altitude_msl_m")
                )
            else:  # PX4 before v1.14: 1e-7 degrees and millimetres
                lat = [v * 1e-7 for v in s.col("lat") or []]
                lon = [v * 1e-7 for v in s.col("lon") or []]
                alt = [v * 1e-3 for v in s.col("alt") or []]
            epv = s.col("epv") or [math.nan] * len(t)
            eph = s.col("eph") or [math.nan] * len(t)
            fix = s.col("fix_type")

            def gps(r: int) -> Any:
                if fix is not None and fix[r] < 3:
                    self.reject("no_3d_fix")
                    return None
                return mapper.gnss(stamp_ns(r), lat[r], lon[r], alt[r], epv[r], eph[r])

            return gps
        if s.kind == "baro":
            baro_alt = s.col("baro_alt_meter") or []
            return lambda r: mapper.baro(stamp_ns(r), baro_alt[r])
        return lambda r: None

    # -- reports ----------------------------------------------------------------------------
    def describe(self) -> list[str]:
        info = self._ulog.msg_info_dict
        lines = [
            f"PX4 ULog: {info.get('sys_name', '?')} {info.get('ver_hw', '')}, "
            f"software {str(info.get('ver_sw', '?'))[:12]}, "
            f"{(self._ulog.last_timestamp - self._ulog.start_timestamp) * 1e-6:.1f} s",
            "mapped: "
            + ", ".join(f"{k} <- {v}" for k, v in self.mapping.items())
            + f"; axis {self.ulog_options.axis}",
        ]
        if self._ulog.file_corruption:
            lines.append("the file is damaged: pyulog skipped the unreadable parts")
        if self._ulog.dropouts:
            total_ms = sum(d.duration for d in self._ulog.dropouts)
            lines.append(f"logger dropouts: {len(self._ulog.dropouts)} ({total_ms} ms in all)")
        return lines

    def metadata(self) -> dict[str, str]:
        out = super().metadata()
        info = {k: str(v) for k, v in self._ulog.msg_info_dict.items()}
        out.update(
            {
                "format": "px4_ulog",
                "options": orjson.dumps(
                    {f.name: getattr(self.ulog_options, f.name) for f in fields(UlogOptions)}
                ).decode(),
                "mapping": orjson.dumps(self.mapping).decode(),
                "info": orjson.dumps(info).decode(),
                # a damaged file may leave undecodable bytes in a value: shown, not fatal
                "parameters": orjson.dumps(self._ulog.initial_parameters, default=repr).decode(),
                "file_corruption": str(bool(self._ulog.file_corruption)).lower(),
            }
        )
        return out

    def close(self) -> None:
        """pyulog reads the whole file at open: nothing to release."""
