"""From a vehicle's 3-D sensors to the filter's one line: frames, gravity, projections.

Shared by every driver and log importer that reads a 3-axis accelerometer and
an absolute position (MAVLink, PX4 ULog, ArduPilot DataFlash, DroneCAN), so
they all mean the same by ``axis``:

* ``up`` / ``down``: the local vertical (NED ``-z`` / ``z``);
* ``north`` / ``east``: a horizontal line through ``line_origin`` whose
  direction is ``line_bearing_deg`` clockwise from true north for ``north``
  and ``line_bearing_deg + 90`` for ``east`` (bearing 0 = the true axes);
* ``body_x`` / ``body_y`` / ``body_z``: a body axis (FRD), i.e. a vehicle on
  rails or a wheel odometer's line.

An accelerometer measures specific force ``f`` in the body frame. The 1-D
model wants kinematic acceleration ``a`` along the line:
``a_ned = C_bn · f_b + g_ned`` with ``g_ned = (0, 0, +G)`` (NED, z down), then
the component along the axis. Without attitude the vehicle is taken as level
with heading north (``C_bn = I``); the error that makes is what the tilt
predicts (``G·(1 - cos θ)`` on the vertical for a tilt ``θ``).

Positions: GNSS latitude/longitude go onto the line in a local tangent plane
at ``line_origin`` (WGS-84 radii of curvature there; < 1 mm error within a few
km of the origin, plenty for a 1-D aid with metre-level σ); NED positions
(``LOCAL_POSITION_NED``, odometry) are projected directly.

Pure functions of floats: no I/O, no state.
"""

from __future__ import annotations

import math
from typing import Literal, get_args

__all__ = [
    "AXES",
    "G_MPS2",
    "ISA_P0_PA",
    "LEVEL",
    "Axis",
    "Dcm",
    "Vec3",
    "axis_unit_ned",
    "body_axis_index",
    "dcm_from_euler",
    "dcm_from_quaternion",
    "geodetic_from_ned_deg",
    "geodetic_to_ned_m",
    "kinematic_accel_mps2",
    "line_position_m",
    "ned_along_axis",
    "pressure_altitude_m",
    "quaternion_from_euler",
]

G_MPS2 = 9.80665
"""Standard gravity (the value autopilots use to convert g to m/s²)."""

Axis = Literal["up", "down", "north", "east", "body_x", "body_y", "body_z"]
AXES: tuple[str, ...] = get_args(Axis)

Vec3 = tuple[float, float, float]
Dcm = tuple[Vec3, Vec3, Vec3]
"""Rows of the body-to-NED rotation ``C_bn`` (``v_ned = C_bn · v_body``)."""

LEVEL: Dcm = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

# WGS-84
_A_M = 6378137.0
_E2 = 6.69437999014e-3


ISA_P0_PA = 101_325.0
"""Sea-level pressure of the standard atmosphere [Pa]."""


def pressure_altitude_m(pressure_pa: float) -> float:
    """The standard atmosphere's altitude of a static pressure (the troposphere formula) [m]."""
    if not pressure_pa > 0.0:  # also NaN
        return math.nan
    return 44_330.77 * (1.0 - float((pressure_pa / ISA_P0_PA) ** 0.190_263))


def dcm_from_quaternion(w: float, x: float, y: float, z: float) -> Dcm:
    """``C_bn`` of the body-to-NED quaternion ``(w, x, y, z)`` (MAVLink/PX4 convention).

    Normalised first (telemetry quaternions drift off unit length by rounding).
    ``ValueError`` for a zero or non-finite quaternion.
    """
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"quaternion ({w}, {x}, {y}, {z}) has no direction")
    w, x, y, z = w / n, x / n, y / n, z / n
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def dcm_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Dcm:
    """``C_bn`` of aerospace Euler angles (yaw, then pitch, then roll: ZYX, as MAVLink ATTITUDE)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        (cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy),
        (cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy),
        (-sp, sr * cp, cr * cp),
    )


def quaternion_from_euler(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """Body-to-NED quaternion ``(w, x, y, z)`` of ZYX Euler angles (same rotation as
    :func:`dcm_from_euler`; what an emulated autopilot sends as ATTITUDE_QUATERNION)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def body_axis_index(axis: str) -> int | None:
    """0, 1, 2 for ``body_x/y/z``; None for a navigation-frame axis."""
    return {"body_x": 0, "body_y": 1, "body_z": 2}.get(axis)


def axis_unit_ned(axis: str, line_bearing_deg: float = 0.0) -> Vec3:
    """Unit vector of a navigation-frame axis in NED. ``ValueError`` for a body axis."""
    if axis == "up":
        return (0.0, 0.0, -1.0)
    if axis == "down":
        return (0.0, 0.0, 1.0)
    if axis in ("north", "east"):
        bearing = math.radians(line_bearing_deg + (90.0 if axis == "east" else 0.0))
        return (math.cos(bearing), math.sin(bearing), 0.0)
    raise ValueError(f"axis {axis!r} is not a navigation-frame axis (known: {', '.join(AXES)})")


def kinematic_accel_mps2(
    f_body_mps2: Vec3, c_bn: Dcm, axis: str, line_bearing_deg: float = 0.0
) -> float:
    """Kinematic acceleration along ``axis`` from body specific force and attitude.

    ``a_ned = C_bn f_b + (0, 0, G)``; a body axis gets the same vector rotated
    back (``a_b = f_b + C_bnᵀ (0, 0, G)``), so a level vehicle at rest reads 0
    on every axis.
    """
    fx, fy, fz = f_body_mps2
    r0, r1, r2 = c_bn
    a_n = r0[0] * fx + r0[1] * fy + r0[2] * fz
    a_e = r1[0] * fx + r1[1] * fy + r1[2] * fz
    a_d = r2[0] * fx + r2[1] * fy + r2[2] * fz + G_MPS2
    index = body_axis_index(axis)
    if index is not None:
        # C_bnᵀ a_ned, one component: column `index` of C_bn
        return r0[index] * a_n + r1[index] * a_e + r2[index] * a_d
    un, ue, ud = axis_unit_ned(axis, line_bearing_deg)
    return un * a_n + ue * a_e + ud * a_d


def ned_along_axis(
    north_m: float, east_m: float, down_m: float, axis: str, line_bearing_deg: float = 0.0
) -> float:
    """A NED vector's component along a navigation-frame axis (positions, offsets)."""
    un, ue, ud = axis_unit_ned(axis, line_bearing_deg)
    return un * north_m + ue * east_m + ud * down_m


def _radii_m(lat_rad: float) -> tuple[float, float]:
    """WGS-84 meridian and prime-vertical radii of curvature at a latitude."""
    s2 = math.sin(lat_rad) ** 2
    return _A_M * (1 - _E2) / (1 - _E2 * s2) ** 1.5, _A_M / math.sqrt(1 - _E2 * s2)


def geodetic_to_ned_m(
    lat_deg: float, lon_deg: float, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[float, float]:
    """North, east offsets (m) of a point from the origin, in the origin's tangent plane."""
    phi0 = math.radians(origin_lat_deg)
    meridian_m, prime_vertical_m = _radii_m(phi0)
    dlon = (lon_deg - origin_lon_deg + 180.0) % 360.0 - 180.0  # across the antimeridian
    north = math.radians(lat_deg - origin_lat_deg) * meridian_m
    east = math.radians(dlon) * prime_vertical_m * math.cos(phi0)
    return north, east


def geodetic_from_ned_deg(
    north_m: float, east_m: float, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[float, float]:
    """Latitude, longitude (deg) of a tangent-plane offset; inverse of :func:`geodetic_to_ned_m`."""
    phi0 = math.radians(origin_lat_deg)
    meridian_m, prime_vertical_m = _radii_m(phi0)
    lat = origin_lat_deg + math.degrees(north_m / meridian_m)
    lon = origin_lon_deg + math.degrees(east_m / (prime_vertical_m * math.cos(phi0)))
    return lat, (lon + 180.0) % 360.0 - 180.0


def line_position_m(
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    axis: str,
    line_origin: tuple[float, float] = (0.0, 0.0),
    line_bearing_deg: float = 0.0,
) -> float:
    """Position along ``axis`` of a GNSS fix: altitude for up/down, else the horizontal line."""
    if axis == "up":
        return alt_m
    if axis == "down":
        return -alt_m
    north, east = geodetic_to_ned_m(lat_deg, lon_deg, line_origin[0], line_origin[1])
    return ned_along_axis(north, east, 0.0, axis, line_bearing_deg)
