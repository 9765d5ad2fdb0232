"""What the autopilot flight-log importers (PX4 ULog, ArduPilot DataFlash) share.

Both logs hold the same things — a 3-axis accelerometer (body frame, specific
force), an attitude estimate, GNSS fixes and a barometric altitude — so both
importers take the same mapping options (:class:`FlightLogOptions`, the
MAVLink driver's vocabulary: ``axis``, ``attitude``, ``position_std_m``,
``line_origin``, ``line_bearing_deg``; plus ``aid`` and ``baro_std_m``) and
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
from navkf.samples import AccelSample, PositionFix
from navkf.validation import check_fields

if TYPE_CHECKING:
    from navkf.drivers.importer import LogImporter

__all__ = ["FlightLogOptions", "LineMapper", "json_raw_topic"]


@dataclass(frozen=True, slots=True)
class FlightLogOptions:
    """Mapping options common to the flight-log importers (a ``[sources.<name>]`` table).

    ``line_origin`` unset: the first valid GNSS fix (north/east/body axes only).
    """

    axis: Axis = "up"
    attitude: Literal["auto", "level"] = "auto"
    aid: Literal["gps", "baro"] = "gps"
    position_std_m: float = 2.5
    baro_std_m: float = 2.0
    line_origin: tuple[float, float] | None = None
    line_bearing_deg: float = 0.0
    raw: Literal["read", "all", "none"] = "read"

    def __post_init__(self) -> None:
        check_fields(self)  # position_std_m: navkf.validation.RANGES
        problems = []
        if self.axis not in AXES:  # a Literal is checked by options.build, not by the class
            problems.append(f"axis must be one of {', '.join(AXES)}, got {self.axis!r}")
        if not (math.isfinite(self.baro_std_m) and 1e-3 <= self.baro_std_m <= 1e4):
            problems.append(f"baro_std_m must be in 0.001 .. 1e+04 m, got {self.baro_std_m!r}")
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
        if self.aid == "baro" and self.axis not in ("up", "down"):
            problems.append(
                f"aid = 'baro' is an altitude: axis must be up or down, not {self.axis!r}"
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
    def accel(self, stamp_ns: int, fx: float, fy: float, fz: float) -> AccelSample | None:
        """The sample of one body specific-force reading (m/s², FRD), or None (counted)."""
        if self.c_bn is None:
            self.importer.reject("no_attitude_yet")
            return None
        a = kinematic_accel_mps2((fx, fy, fz), self.c_bn, self.axis, self.bearing)
        if not math.isfinite(a):
            self.importer.reject("nonfinite_accel")
            return None
        self.importer.counters["mapped"] += 1
        return AccelSample(stamp_ns, a, self.importer.source)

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
        return PositionFix(stamp_ns, position, std, self.importer.source)

    def baro(self, stamp_ns: int, alt_m: float) -> PositionFix | None:
        """The aid of one barometric altitude (σ = ``baro_std_m``), or None (counted)."""
        if not math.isfinite(alt_m):
            self.importer.reject("nonfinite_baro")
            return None
        self.importer.counters["mapped"] += 1
        position = alt_m if self.axis == "up" else -alt_m
        return PositionFix(stamp_ns, position, self.options.baro_std_m, self.importer.source)
