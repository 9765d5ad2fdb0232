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
  aid ``baro``: ``vehicle_air_data.baro_alt_meter`` (else ``sensor_baro``
  through the standard atmosphere), σ = ``baro_std_m`` (default 3.5 m, PX4's
  ``EKF2_BARO_NOISE``); aid ``gps_velocity``: the GNSS topic's ``vel_d_m_s``
  (NED down, negated along ``up``; rows with ``vel_ned_valid``), σ =
  ``s_variance_m_s``, else ``velocity_std_mps`` (0.3 m/s); ``aid`` unset:
  every kind the log has (vertical axes); ``accelerometer_integral_dt`` →
  ``AccelSample.span_s`` where shorter than the sample interval;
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

from navkf.config.tables import build
from navkf.core.samples import PositionFix, VelocityFix
from navkf.drivers.axis import ISA_P0_PA
from navkf.drivers.flightlog import FlightLogOptions, LineMapper, json_raw_topic, resolve_aids
from navkf.drivers.importer import ImportRecord, LogImporter, RawRecord, RawTopic, quiet_library
from navkf.errors import ConfigError, LogFormatError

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
    "sensor_baro",
)
_RELATIVE_INVALID = 0x7FFFFFFF  # PX4 RELATIVE_TIMESTAMP_INVALID
_LOGGING_TOPIC = "/ulog/logging"
_SPAN_SHORT = 0.8
"""A sample averages part of its interval when its integral is below this share of it."""


def pressure_altitude_m(pressure: list[float]) -> list[float]:
    """The standard atmosphere's altitude of each static pressure (Pa; hPa before PX4 1.13).

    PX4 logged ``sensor_baro.pressure`` in millibar before v1.13 and in pascal
    since: a median under 2000 is millibar.
    """
    if not pressure:
        return []
    p = np.asarray(pressure, dtype=np.float64)
    if float(np.nanmedian(p)) < 2000.0:
        p = p * 100.0
    with np.errstate(invalid="ignore", divide="ignore"):
        alt: list[float] = (44_330.77 * (1.0 - (p / ISA_P0_PA) ** 0.190_263)).tolist()
    return alt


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
    velocity_std_mps: float = 0.3  # PX4 EKF2_GPS_V_NOISE default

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
        self.kind = kind  # "accel", "attitude", "gnss", "baro" or "" (raw only)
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
        gnss = None
        if o.gps in ("auto", "vehicle_gps_position"):
            gnss = self._dataset("vehicle_gps_position", o.gps_instance)
        if gnss is None and o.gps in ("auto", "sensor_gps"):
            gnss = self._dataset("sensor_gps", o.gps_instance)
        baro = self._dataset("vehicle_air_data")
        if baro is not None and "baro_alt_meter" not in baro.data:
            baro = None
        if baro is None:
            baro = self._dataset("sensor_baro")
        available = set()
        if gnss is not None:
            available.add("gps")
            if "vel_d_m_s" in gnss.data:
                available.add("gps_velocity")
        if baro is not None:
            available.add("baro")
        self.aids, notes = resolve_aids(o, available)
        self.events += notes
        if gnss is None and (o.aid is None or "gps" in o.aid):
            self.events.append("no GNSS fixes (vehicle_gps_position, sensor_gps) in the log")
        if baro is None and o.aid is not None and "baro" in o.aid:
            self.events.append("no barometric altitude (vehicle_air_data, sensor_baro) in the log")
        if not {"gps", "gps_velocity"} & set(self.aids):
            gnss = None
        if "baro" not in self.aids:
            baro = None
        self.mapper = LineMapper(o, self, attitude is not None)
        # tie order at equal log times: attitude, then the aids, then the accelerometer
        chosen: list[tuple[Any, str]] = [
            (d, kind)
            for d, kind in (
                (attitude, "attitude"),
                (gnss, "gnss"),
                (baro, "baro"),
                (accel, "accel"),
            )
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
        names = {
            s.kind: f"{s.name}" + (f"[{s.multi_id}]" if s.multi_id else "")
            for s in streams
            if s.kind
        }
        self.mapping = {k: v for k, v in names.items() if k != "gnss"}
        if "gps" in self.aids:
            self.mapping["gps"] = names["gnss"]
        if "gps_velocity" in self.aids:
            self.mapping["gps_velocity"] = f"{names['gnss']}.vel_d_m_s (+s_variance_m_s)"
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
            if sample is None:
                continue
            if type(sample) is list:  # a GNSS row: its position and its velocity
                for item in sample:
                    yield log_ns, item
            else:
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
                span = self._spans(s, rel)

                def combined(r: int) -> Any:
                    if rel[r] == _RELATIVE_INVALID:
                        self.reject("accel_stamp_invalid")
                        return None
                    return mapper.accel((t[r] + rel[r]) * 1000, fx[r], fy[r], fz[r], span[r])

                return combined
            ax, ay, az = (s.col(k) or [] for k in ("x", "y", "z"))
            return lambda r: mapper.accel(stamp_ns(r), ax[r], ay[r], az[r])
        if s.kind == "gnss":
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
            want_position = "gps" in self.aids
            want_velocity = "gps_velocity" in self.aids
            nan = math.nan
            vel_d = s.col("vel_d_m_s") or [nan] * len(t)
            vel_std = s.col("s_variance_m_s") or [nan] * len(t)  # a σ despite its name, m/s
            vel_ok = s.col("vel_ned_valid") or [True] * len(t)

            def gps(r: int) -> Any:
                if fix is not None and fix[r] < 3:
                    self.reject("no_3d_fix")
                    return None
                out: list[PositionFix | VelocityFix] = []
                if want_position:
                    position = mapper.gnss(stamp_ns(r), lat[r], lon[r], alt[r], epv[r], eph[r])
                    if position is not None:
                        out.append(position)
                if want_velocity:
                    if not vel_ok[r]:
                        self.reject("velocity_invalid")
                    else:
                        velocity = mapper.velocity(stamp_ns(r), vel_d[r], vel_std[r])
                        if velocity is not None:
                            out.append(velocity)
                return out

            return gps
        if s.kind == "baro":
            if s.name == "sensor_baro":  # pressure only: the standard atmosphere's altitude
                baro_alt = pressure_altitude_m(s.col("pressure") or [])
            else:
                baro_alt = s.col("baro_alt_meter") or []
            return lambda r: mapper.baro(stamp_ns(r), baro_alt[r])
        return lambda r: None

    def _spans(self, s: _Stream, rel: list[Any]) -> list[float]:
        """``span_s`` of each ``sensor_combined`` row: ``accelerometer_integral_dt`` (µs → s)
        where it is shorter than the interval since the previous sample (a decimated log
        keeps one short average of every few), else 0 (the whole interval)."""
        integral = s.columns.get("accelerometer_integral_dt")
        n = len(rel)
        if integral is None or n < 2:
            return [0.0] * n
        stamps_us = s.log_time_us.astype(np.float64) + np.asarray(rel, dtype=np.float64)
        interval_s = np.diff(stamps_us, prepend=stamps_us[0] - (stamps_us[1] - stamps_us[0]))
        interval_s *= 1e-6
        span_s = integral.astype(np.float64) * 1e-6
        covered = (span_s > 0) & (span_s < _SPAN_SHORT * interval_s)
        out: list[float] = np.where(covered, span_s, 0.0).tolist()
        return out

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
