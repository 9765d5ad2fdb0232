"""The ``[sources.<name>]`` keys of the ``mavlink`` driver, validated.

:class:`MavlinkOptions` is built from the TOML table with
:func:`navkf.config.tables.build` (unknown keys, wrong types and every value out of
range each become one config problem). The keys shared with other tables
(``position_std_m``) take their range from :data:`navkf.config.ranges.RANGES`;
and so do the MAVLink-only numeric keys (``baud``, ``system_id``,
``accel_scale_mps2_per_lsb``, ``max_time_drift_s``), so each value out of
range is its own problem line and ``docs/service.md`` states the same text.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

from navkf.config.ranges import check_fields
from navkf.drivers.axis import AXES, G_MPS2, Axis
from navkf.drivers.flightlog import VERTICAL_ONLY, aid_kinds
from navkf.drivers.mavlink import MESSAGE_IDS

__all__ = [
    "ACCEL_KINDS",
    "ATTITUDE_KINDS",
    "FUSED_POSITION_KINDS",
    "POSITION_KINDS",
    "AccelKind",
    "AttitudeKind",
    "MavlinkOptions",
    "PositionKind",
]

AccelKind = Literal["auto", "HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU"]
AttitudeKind = Literal["auto", "level"]
PositionKind = Literal[
    "auto",
    "GPS_RAW_INT",
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "ODOMETRY",
    "VISION_POSITION_ESTIMATE",
    "GPS_INPUT",
]

#: accelerometer messages, best first: ``accel = "auto"`` maps the best one heard
ACCEL_KINDS: tuple[str, ...] = get_args(AccelKind)[1:]
ATTITUDE_KINDS: tuple[str, ...] = get_args(AttitudeKind)
#: position messages, raw sensors first: ``position = "auto"`` maps the best one heard
POSITION_KINDS: tuple[str, ...] = (
    "GPS_RAW_INT",
    "GPS_INPUT",
    "VISION_POSITION_ESTIMATE",
    "ODOMETRY",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
)
#: an autopilot's own filter output: fusing it double-counts its IMU
FUSED_POSITION_KINDS: frozenset[str] = frozenset(
    {"GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "ODOMETRY"}
)

MG_MPS2 = G_MPS2 * 1e-3
"""One milli-g in m/s²: the ``SCALED_IMU`` unit and ``RAW_IMU``'s default scale."""


@dataclass(frozen=True, slots=True)
class MavlinkOptions:
    """Options of the ``mavlink`` driver (the ``[sources.<name>]`` table).

    ``url``: a pymavlink connection string (``udpin:HOST:PORT``,
    ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, a serial
    device such as ``/dev/ttyACM0`` or ``COM3``, or a ``.tlog`` path).
    ``max_time_drift_s``: how far a message's mapped sensor time may be from
    its arrival time before the arrival time is used and counted.
    ``aid``: the aid kinds mapped (``"gps"``, ``"baro"``, ``"gps_velocity"``, one
    or a list; default ``["gps"]``, the position aid ``position`` selects, as
    before): ``baro`` from ``SCALED_PRESSURE`` / ``HIGHRES_IMU.pressure_alt``
    (σ ``baro_std_m``), ``gps_velocity`` from ``GPS_INPUT`` / ``HIL_GPS`` ``vd``
    (σ ``speed_accuracy``, else ``velocity_std_mps``).
    ``signing_state``: the file keeping the key's signing timestamps across
    restarts (``""``: ``STATE_DIR/signing/<digest of the key>.json``).
    """

    url: str = "udpin:127.0.0.1:14550"
    baud: int = 57600
    system_id: int = 0
    accel: AccelKind = "auto"
    axis: Axis = "up"
    attitude: AttitudeKind = "auto"
    position: PositionKind = "auto"
    position_std_m: float = 2.5
    line_origin: tuple[float, ...] = (0.0, 0.0)
    line_bearing_deg: float = 0.0
    signing_key: str = ""
    allow_unsigned: tuple[str, ...] = ()
    signing_state: str = ""
    accel_scale_mps2_per_lsb: float = MG_MPS2
    max_time_drift_s: float = 5.0
    aid: str | tuple[str, ...] = ("gps",)
    baro_std_m: float = 2.0
    velocity_std_mps: float = 0.5

    def __post_init__(self) -> None:
        check_fields(self)  # numeric keys: navkf.config.ranges.RANGES
        if not self.url.strip():
            raise ValueError(
                "url must name a link (udpin:127.0.0.1:14550, /dev/ttyACM0, FILE.tlog)"
            )
        if self.axis not in AXES:  # build() checks the Literal; direct construction too
            raise ValueError(f"axis must be one of {', '.join(AXES)}, got {self.axis!r}")
        if len(self.line_origin) != 2:
            raise ValueError(
                f"line_origin must be [lat, lon] in degrees, got {list(self.line_origin)}"
            )
        lat, lon = self.line_origin
        if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
            raise ValueError(f"line_origin latitude must be within -90 .. 90 deg, got {lat}")
        if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
            raise ValueError(f"line_origin longitude must be within -180 .. 180 deg, got {lon}")
        if not (math.isfinite(self.line_bearing_deg) and -360.0 <= self.line_bearing_deg <= 360.0):
            raise ValueError(
                f"line_bearing_deg must be within -360 .. 360 deg, got {self.line_bearing_deg}"
            )
        unknown = [name for name in self.allow_unsigned if name not in MESSAGE_IDS]
        if unknown:
            raise ValueError(
                f"allow_unsigned: unknown MAVLink message name(s) {', '.join(map(repr, unknown))} "
                "(names as in the ardupilotmega/common dialect, e.g. 'HEARTBEAT', 'RADIO_STATUS')"
            )
        kinds = aid_kinds(self.aid) or ()
        object.__setattr__(self, "aid", kinds)  # one form: a tuple of kinds
        vertical_only = [k for k in kinds if k in VERTICAL_ONLY]
        if vertical_only and self.axis not in ("up", "down"):
            raise ValueError(
                f"aid {', '.join(repr(k) for k in vertical_only)} measures the vertical: "
                f"axis must be up or down, not {self.axis!r}"
            )
        for name in ("baro_std_m", "velocity_std_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 1e-3 <= value <= 1e4):
                raise ValueError(f"{name} must be in 0.001 .. 1e+04, got {value!r}")
        if self.signing_state and not self.signing_key:
            raise ValueError("signing_state needs signing_key")
        if self.allow_unsigned and not self.signing_key:
            raise ValueError(
                "allow_unsigned needs signing_key: without signing every packet is accepted"
            )

    @property
    def origin(self) -> tuple[float, float]:
        return (self.line_origin[0], self.line_origin[1])

    @property
    def is_body_axis(self) -> bool:
        return self.axis.startswith("body_")
