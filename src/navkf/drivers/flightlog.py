"""What the autopilot flight-log importers (PX4 ULog, ArduPilot DataFlash) share.

Both logs hold the same things — a 3-axis accelerometer (body frame, specific
force), an attitude estimate, GNSS fixes and a barometric altitude — so both
importers take the same mapping options (:class:`FlightLogOptions`, the
MAVLink driver's vocabulary: ``axis``, ``attitude``, ``position_std_m``,
``line_origin``, ``line_bearing_deg``; plus ``aid``, ``baro_std_m`` and
``velocity_std_mps``) and
map through one :class:`LineMapper`, which holds the latest attitude and the
line's origin and calls :mod:`navkf.drivers.axis` for every number. Only the
reading of each file format differs (:mod:`navkf.drivers.ulog`,
:mod:`navkf.drivers.dataflash`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import orjson

from navkf.config.ranges import check_fields
from navkf.core.samples import AID_KINDS, AccelSample, PositionFix, VelocityFix
from navkf.drivers.axis import (
    AXES,
    LEVEL,
    Axis,
    Dcm,
    body_axis_index,
    dcm_from_euler,
    dcm_from_quaternion,
    kinematic_accel_mps2,
    line_position_m,
)
from navkf.drivers.importer import RawTopic

if TYPE_CHECKING:
    from navkf.drivers.importer import LogImporter

__all__ = [
    "DEFAULT_VERTICAL_AIDS",
    "FlightLogOptions",
    "LineMapper",
    "aid_kinds",
    "json_raw_topic",
    "resolve_aids",
]

DEFAULT_VERTICAL_AIDS: tuple[str, ...] = AID_KINDS
"""The aids mapped on a vertical axis when ``aid`` is unset: every kind the log has
(issue 19). A horizontal axis maps GNSS alone."""
VERTICAL_ONLY = ("baro", "gps_velocity")
"""Aid kinds that measure the vertical only (an altitude, a vertical velocity)."""


def aid_kinds(value: str | tuple[str, ...] | list[str] | None) -> tuple[str, ...] | None:
    """The ``aid`` option as a tuple of kinds (``None``: the default), or ``ValueError``.

    One kind or a list of them, each exactly one of :data:`~navkf.core.samples.AID_KINDS`.
    """
    if value is None:
        return None
    kinds = (value,) if isinstance(value, str) else tuple(value)
    allowed = ", ".join(repr(k) for k in AID_KINDS)
    bad = [k for k in kinds if k not in AID_KINDS]
    if not kinds or bad:
        what = "an empty list" if not kinds else ", ".join(repr(k) for k in bad)
        raise ValueError(
            f"aid must be one of {allowed}, or a list of them; {what} is not an aid kind"
        )
    if len(set(kinds)) != len(kinds):
        raise ValueError(f"aid lists a kind twice: {list(kinds)!r}")
    return kinds


def resolve_aids(
    options: FlightLogOptions, available: set[str]
) -> tuple[tuple[str, ...], list[str]]:
    """``(the aid kinds to map, notes)`` for a log holding the ``available`` kinds.

    Default (``aid`` unset): :data:`DEFAULT_VERTICAL_AIDS` for a vertical axis,
    GNSS alone for a horizontal one. A kind asked for but absent is a note.
    """
    vertical = options.axis in ("up", "down")
    if options.aid is None:
        wanted = DEFAULT_VERTICAL_AIDS if vertical else ("gps",)
        return tuple(k for k in wanted if k in available), []
    kinds = aid_kinds(options.aid) or ()
    notes = [f"aid {k!r} asked for, but the log has none" for k in kinds if k not in available]
    return tuple(k for k in kinds if k in available), notes


@dataclass(frozen=True, slots=True)
class FlightLogOptions:
    """Mapping options common to the flight-log importers (a ``[sources.<name>]`` table).

    ``line_origin`` unset: the first valid GNSS fix (north/east/body axes only).
    ``aid``: one of ``"gps"``, ``"baro"``, ``"gps_velocity"`` or a list of
    them; unset: :data:`DEFAULT_VERTICAL_AIDS` (vertical axes; GNSS only otherwise).
    """

    axis: Axis = "up"
    attitude: Literal["auto", "level"] = "auto"
    aid: str | tuple[str, ...] | None = None
    position_std_m: float = 2.5
    baro_std_m: float = 2.0
    velocity_std_mps: float = 0.5
    line_origin: tuple[float, float] | None = None
    line_bearing_deg: float = 0.0
    raw: Literal["read", "all", "none"] = "read"

    def __post_init__(self) -> None:
        check_fields(self)  # position_std_m: navkf.config.ranges.RANGES
        problems = []
        if self.axis not in AXES:  # a Literal is checked by options.build, not by the class
            problems.append(f"axis must be one of {', '.join(AXES)}, got {self.axis!r}")
        if not (math.isfinite(self.baro_std_m) and 1e-3 <= self.baro_std_m <= 1e4):
            problems.append(f"baro_std_m must be in 0.001 .. 1e+04 m, got {self.baro_std_m!r}")
        if not (math.isfinite(self.velocity_std_mps) and 1e-3 <= self.velocity_std_mps <= 1e3):
            problems.append(
                f"velocity_std_mps must be in 0.001 .. 1e+03 m/s, got {self.velocity_std_mps!r}"
            )
        kinds: tuple[str, ...] | None = None
        try:
            kinds = aid_kinds(self.aid)
        except ValueError as exc:
            problems.append(str(exc))
        else:
            object.__setattr__(self, "aid", kinds)  # one form: a tuple of kinds, or None
        if not (math.isfinite(self.line_bearing_deg) and -360 <= self.line_bearing_deg <= 360):
            problems.append(
                f"line_bearing_deg must be in -360 .. 360 deg, got {self.line_bearing_deg!r}"
            )
        if self.line_origin is not None:
            lat, lon = (*self.line_origin, math.nan)[:2]
            if len(self.line_origin) != 2 or not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                problems.append(
                    f"line_origin must be [lat, lon] in degrees (|lat| <= 90, |lon| <= 180), "
                    f"got {list(self.line_origin)!r}"
                )
        vertical_only = [k for k in kinds or () if k in VERTICAL_ONLY]
        if vertical_only and self.axis not in ("up", "down"):
            problems.append(
                f"aid {', '.join(repr(k) for k in vertical_only)} measures the vertical: "
                f"axis must be up or down, not {self.axis!r}"
            )
        if problems:
            raise ValueError("; ".join(problems))


def json_raw_topic(topic: str, schema_name: str, fields: list[str]) -> RawTopic:
    """A raw channel of JSON objects with numeric ``fields`` (a permissive JSON Schema)."""
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": schema_name,
        "type": "object",
        "properties": {name: {"type": ["number", "string", "null"]} for name in fields},
    }
    return RawTopic(topic, schema_name, orjson.dumps(schema), "jsonschema", "json")


class LineMapper:
    """Body specific force + attitude → kinematic acceleration on the line; fixes → positions.

    ``has_attitude``: the log holds an attitude stream. Then (``attitude =
    "auto"``) accelerometer samples before its first message are rejected
    (``no_attitude_yet``) rather than rotated with a guess; without one the
    vehicle is taken as level (one event says so). Rejections and events go
    to the importer's counters.
    """

    def __init__(self, options: FlightLogOptions, importer: LogImporter, has_attitude: bool):
        self.options = options
        self.importer = importer
        self.axis = options.axis
        self.bearing = options.line_bearing_deg
        self.origin = options.line_origin
        self.level = options.attitude == "level" or not has_attitude
        self.c_bn: Dcm | None = LEVEL if self.level else None
        # body axes: the aid is the line at line_bearing_deg (a vehicle on rails)
        self.aid_axis = "north" if body_axis_index(self.axis) is not None else self.axis
        if options.attitude == "level":
            importer.events.append("attitude = 'level': the vehicle is taken as level")
        elif not has_attitude:
            importer.events.append(
                "no attitude in the log: the vehicle is taken as level "
                "(the vertical then reads G·(1 - cos tilt) too little when tilted)"
            )

    # -- attitude ---------------------------------------------------------------------------
    def quaternion(self, w: float, x: float, y: float, z: float) -> None:
        if self.level:
            return
        try:
            self.c_bn = dcm_from_quaternion(w, x, y, z)
        except ValueError:
            self.importer.reject("bad_attitude")

    def euler_deg(self, roll_deg: float, pitch_deg: float, yaw_deg: float) -> None:
        if self.level:
            return
        if not (math.isfinite(roll_deg) and math.isfinite(pitch_deg) and math.isfinite(yaw_deg)):
            self.importer.reject("bad_attitude")
            return
        self.c_bn = dcm_from_euler(
            math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg)
        )

    # -- samples ----------------------------------------------------------------------------
    def accel(
        self, stamp_ns: int, fx: float, fy: float, fz: float, span_s: float = 0.0
    ) -> AccelSample | None:
        """The sample of one body specific-force reading (m/s², FRD), or None (counted).

        ``span_s``: how long the reading averages (0: the whole interval since the last).
        """
        if self.c_bn is None:
            self.importer.reject("no_attitude_yet")
            return None
        a = kinematic_accel_mps2((fx, fy, fz), self.c_bn, self.axis, self.bearing)
        if not math.isfinite(a):
            self.importer.reject("nonfinite_accel")
            return None
        self.importer.counters["mapped"] += 1
        return AccelSample(stamp_ns, a, self.importer.source, span_s)

    def gnss(
        self,
        stamp_ns: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        v_std_m: float,
        h_std_m: float,
    ) -> PositionFix | None:
        """The aid of one GNSS fix (σ ≤ 0 or NaN: ``position_std_m``), or None (counted)."""
        vertical = self.aid_axis in ("up", "down")
        if not all(math.isfinite(v) for v in ((alt_m,) if vertical else (lat_deg, lon_deg))):
            self.importer.reject("nonfinite_fix")
            return None
        if not vertical and self.origin is None:
            self.origin = (lat_deg, lon_deg)
            self.importer.events.append(
                f"line_origin set to the first fix: [{lat_deg:.7f}, {lon_deg:.7f}]"
            )
        std = v_std_m if vertical else h_std_m
        if not (math.isfinite(std) and std > 0.0):
            std = self.options.position_std_m
            self.importer.counters["std_default"] += 1
        position = line_position_m(
            lat_deg, lon_deg, alt_m, self.aid_axis, self.origin or (0.0, 0.0), self.bearing
        )
        self.importer.counters["mapped"] += 1
        self.importer.counters["aid.gps"] += 1
        return PositionFix(stamp_ns, position, std, self.importer.source)

    def baro(self, stamp_ns: int, alt_m: float) -> PositionFix | None:
        """The aid of one barometric altitude (σ = ``baro_std_m``), or None (counted)."""
        if not math.isfinite(alt_m):
            self.importer.reject("nonfinite_baro")
            return None
        self.importer.counters["mapped"] += 1
        self.importer.counters["aid.baro"] += 1
        position = alt_m if self.axis == "up" else -alt_m
        return PositionFix(
            stamp_ns, position, self.options.baro_std_m, self.importer.source, "baro"
        )

    def velocity(self, stamp_ns: int, v_down_mps: float, std_mps: float) -> VelocityFix | None:
        """The aid of one GNSS vertical velocity (NED down-positive, as both logs hold it).

        Up-positive along ``up``; σ ≤ 0 or NaN: ``velocity_std_mps``. None (counted) if NaN.
        """
        if not math.isfinite(v_down_mps):
            self.importer.reject("nonfinite_velocity")
            return None
        if not (math.isfinite(std_mps) and std_mps > 0.0):
            std_mps = self.options.velocity_std_mps
            self.importer.counters["velocity_std_default"] += 1
        self.importer.counters["mapped"] += 1
        self.importer.counters["aid.gps_velocity"] += 1
        velocity = -v_down_mps if self.axis == "up" else v_down_mps
        return VelocityFix(stamp_ns, velocity, std_mps, self.importer.source)
