"""``navkf sim --to mavlink:TARGET``: the simulated vehicle as an autopilot's MAVLink stream.

What an ArduPilot or PX4 flight controller sends a companion computer, from
the seed scenario's samples (MAVLink 2, dialect ``ardupilotmega``, system 1,
component 1 = ``MAV_COMP_ID_AUTOPILOT1``):

* ``HIGHRES_IMU`` per accelerometer sample: body-frame (FRD) specific force
  ``f_b = C_bnᵀ (a·u − g)``, ``a`` the simulated measured acceleration along
  the line ``u``, ``g = (0, 0, G)`` NED. Level and vertical by default, so
  ``zacc = −(a + G)`` and a driver that adds gravity back gets ``a`` to
  float32 precision. Gyro = the body rates of the emulated motion.
* ``ATTITUDE_QUATERNION`` at the same stamp, just before each ``HIGHRES_IMU``
  (or every ``rate_hz / attitude_rate_hz`` samples).
* ``GPS_RAW_INT`` per position aid: ``alt`` (mm) = the aid for ``up`` (its
  negative for ``down``), ``lat``/``lon`` at ``line_origin`` (moved along the
  line for ``north``/``east``), ``h_acc``/``v_acc`` (mm) = the aid's σ, a 3-D
  fix; or ``LOCAL_POSITION_NED`` (no accuracy field) with ``position=``.
* ``HEARTBEAT`` once per simulated second, the first with the first sample:
  a quadrotor, ``MAV_AUTOPILOT_ARDUPILOTMEGA`` (or ``PX4``), active.

Times are time since the autopilot's boot: the simulated stamp plus
:data:`BOOT_S` (``boot_s``), in µs for ``time_usec`` and ms for
``time_boot_ms``. Truth samples are not sent:
an autopilot does not know them.

Test-only keywords (no CLI flag): ``tilt_deg`` (a roll), ``spin_dps`` (a
turn about the body's own, tilted, z axis: the tilt from the vertical stays
``tilt_deg`` while the specific force turns round in the body frame, so the
attitude must be applied sample by sample), ``heading_deg``, ``axis``,
``position``, ``autopilot``, ``attitude_rate_hz``, ``line_origin``,
``line_bearing_deg``, ``system_id``, ``baud``, ``boot_s``.

Signing (``sign=KEYFILE``, read as the driver reads ``signing_key``): every
packet carries a MAVLink 2 signature with the 32-byte secret; its timestamp
follows the wall clock (10 µs since 2015-01-01), one tick more per packet
when packets come faster, as the protocol asks of a sender with a clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from pymavlink import mavutil  # the package's __init__, run first, has set MAVLINK20=1

from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.drivers.axis import (
    G_MPS2,
    Dcm,
    Vec3,
    axis_unit_ned,
    dcm_from_quaternion,
    geodetic_from_ned_deg,
    quaternion_from_euler,
)
from navkf.drivers.emulator import Emulator
from navkf.drivers.mavlink import dialect as mavlink2
from navkf.drivers.mavlink.signing import load_key, signing_timestamp
from navkf.errors import ConfigError, DriverError

__all__ = ["BOOT_S", "EMULATED_AXES", "MavlinkEmulator"]

EMULATED_AXES = ("up", "down", "north", "east")
"""Axes the emulator can put the line on (a body axis has no GPS position to send)."""

_AUTOPILOTS = {
    "ardupilot": mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
    "px4": mavlink2.MAV_AUTOPILOT_PX4,
}
_POSITIONS = ("GPS_RAW_INT", "LOCAL_POSITION_NED")
_LOG_SUFFIXES = frozenset({".tlog", ".bin", ".log", ".mavlink", ".raw", ".ulg", ".mcap"})
_UNKNOWN_U16 = 65535  # GPS_RAW_INT: eph, epv, vel, cog not known
_IMU_FIELDS_ACCEL_GYRO = 0b111111  # HIGHRES_IMU fields_updated: x/y/z acc and gyro
_HEARTBEAT_NS = 1_000_000_000
BOOT_S = 5.0
"""Time since the autopilot's boot at simulated t = 0: it streams after booting, and a
sensor time of 0 reads as "no time" to many receivers (navkf's driver among them)."""


def _qmul(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    """Hamilton product ``a ⊗ b`` (rotation ``b`` first, then ``a``)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _transpose_times(c_bn: Dcm, v_ned: Vec3) -> Vec3:
    """``C_bnᵀ v``: a NED vector in the body frame."""
    r0, r1, r2 = c_bn
    return (
        r0[0] * v_ned[0] + r1[0] * v_ned[1] + r2[0] * v_ned[2],
        r0[1] * v_ned[0] + r1[1] * v_ned[1] + r2[1] * v_ned[2],
        r0[2] * v_ned[0] + r1[2] * v_ned[1] + r2[2] * v_ned[2],
    )


class MavlinkEmulator(Emulator):
    """An autopilot's MAVLink stream to ``target`` (any pymavlink connection string)."""

    scheme = "mavlink"

    def __init__(
        self,
        target: str,
        sign: Path | None = None,
        protocol: str | None = None,
        rate_hz: float = 100.0,
        *,
        axis: Literal["up", "down", "north", "east"] = "up",
        position: Literal["GPS_RAW_INT", "LOCAL_POSITION_NED"] = "GPS_RAW_INT",
        tilt_deg: float = 0.0,
        spin_dps: float = 0.0,
        heading_deg: float = 0.0,
        attitude_rate_hz: float | None = None,
        autopilot: Literal["ardupilot", "px4"] = "ardupilot",
        line_origin: Sequence[float] = (0.0, 0.0),
        line_bearing_deg: float = 0.0,
        system_id: int = 1,
        boot_s: float = BOOT_S,
        baud: int = 57600,
    ) -> None:
        super().__init__(target)
        problems = []
        if protocol is not None:
            problems.append(f"--protocol {protocol} applies to --to can:... only")
        if axis not in EMULATED_AXES:
            problems.append(f"axis {axis!r}: expected one of {', '.join(EMULATED_AXES)}")
        if position not in _POSITIONS:
            problems.append(f"position {position!r}: expected one of {', '.join(_POSITIONS)}")
        if autopilot not in _AUTOPILOTS:
            problems.append(f"autopilot {autopilot!r}: expected one of {', '.join(_AUTOPILOTS)}")
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            problems.append(f"rate_hz must be > 0, got {rate_hz!r}")
        attitude_hz = rate_hz if attitude_rate_hz is None else attitude_rate_hz
        if not (math.isfinite(attitude_hz) and 0 < attitude_hz <= rate_hz):
            problems.append(f"attitude_rate_hz must be in (0, rate_hz], got {attitude_hz!r}")
        if not 1 <= system_id <= 255:
            problems.append(f"system_id must be in 1..255, got {system_id!r}")
        if not (math.isfinite(boot_s) and 0 <= boot_s < 86400):
            problems.append(f"boot_s must be in [0, 86400), got {boot_s!r}")
        if len(line_origin) != 2:
            problems.append(f"line_origin must be [lat, lon], got {list(line_origin)!r}")
        if Path(target).suffix.lower() in _LOG_SUFFIXES or Path(target).is_file():
            problems.append(f"--to mavlink:{target}: a file, not a link (write logs with -o)")
        if problems:
            raise ConfigError(problems)
        key = None if sign is None else load_key(sign)

        self.axis = axis
        self.position = position
        self.tilt_rad = math.radians(tilt_deg)
        self.spin_rad_s = math.radians(spin_dps)
        self.heading_rad = math.radians(heading_deg)
        self._tilt_q = quaternion_from_euler(self.tilt_rad, 0.0, 0.0)
        self.line_origin = (float(line_origin[0]), float(line_origin[1]))
        self.line_bearing_deg = line_bearing_deg
        self.boot_ns = round(boot_s * 1e9)
        self.signed = key is not None
        self._line_ned = axis_unit_ned(axis, line_bearing_deg)
        self._autopilot = _AUTOPILOTS[autopilot]
        self._attitude_every = max(1, round(rate_hz / attitude_hz))
        self._imu_n = 0
        self._next_heartbeat_ns: int | None = None
        self._closed = False
        try:
            self._link: Any = mavutil.mavlink_connection(
                target, baud=baud, source_system=system_id, source_component=1, input=False
            )
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--to mavlink:{target}: cannot open ({exc})") from exc
        # MAVLink 2 whatever MAVLINK20 said when pymavlink was first imported
        self._mav: Any = mavlink2.MAVLink(self._link, srcSystem=system_id, srcComponent=1)
        self._link.mav = self._mav
        if key is not None:
            self._link.setup_signing(key.secret, sign_outgoing=True)

    # -- the vehicle's motion --------------------------------------------------------------
    def quaternion(self, stamp_ns: int) -> tuple[float, float, float, float]:
        """Body-to-NED attitude at ``stamp_ns``: heading, then the tilt (roll), then the spin
        about the body's own z axis, ``q = q_z(heading) ⊗ q_x(tilt) ⊗ q_z(spin · t)``."""
        spin = self.spin_rad_s * stamp_ns * 1e-9
        q = _qmul(quaternion_from_euler(0.0, 0.0, self.heading_rad), self._tilt_q)
        return _qmul(q, quaternion_from_euler(0.0, 0.0, spin))

    def c_bn(self, stamp_ns: int) -> Dcm:
        """Body-to-NED rotation at ``stamp_ns`` (of :meth:`quaternion`)."""
        return dcm_from_quaternion(*self.quaternion(stamp_ns))

    def specific_force_body(self, stamp_ns: int, accel_mps2: float) -> Vec3:
        """What a body-fixed accelerometer reads for ``accel_mps2`` along the line."""
        u = self._line_ned
        f_ned = (accel_mps2 * u[0], accel_mps2 * u[1], accel_mps2 * u[2] - G_MPS2)
        return _transpose_times(self.c_bn(stamp_ns), f_ned)

    def _body_rates(self) -> Vec3:
        # heading and tilt are constant: the only rotation is the spin about body z
        return (0.0, 0.0, self.spin_rad_s)

    def _boot_us(self, stamp_ns: int) -> int:
        return (stamp_ns + self.boot_ns) // 1000

    def _boot_ms(self, stamp_ns: int) -> int:
        return (stamp_ns + self.boot_ns) // 1_000_000

    # -- Emulator ------------------------------------------------------------------------
    def send(self, sample: AccelSample | PositionFix | Truth) -> None:
        try:
            if isinstance(sample, AccelSample):
                self._send_accel(sample)
            elif isinstance(sample, PositionFix):
                self._send_position(sample)
        except OSError as exc:
            raise DriverError(f"--to mavlink:{self.target}: {exc.strerror or exc}") from exc

    def _sent(self, name: str) -> None:
        self.counters[name] += 1

    def _sign_clock(self) -> None:
        if self.signed:
            now = signing_timestamp(time.time_ns())
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, now)

    def _send_accel(self, sample: AccelSample) -> None:
        stamp_ns = sample.stamp_ns
        if self._next_heartbeat_ns is None or stamp_ns >= self._next_heartbeat_ns:
            self._sign_clock()
            self._mav.heartbeat_send(
                mavlink2.MAV_TYPE_QUADROTOR,
                self._autopilot,
                mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                0,
                mavlink2.MAV_STATE_ACTIVE,
            )
            self._sent("HEARTBEAT")
            self._next_heartbeat_ns = stamp_ns + _HEARTBEAT_NS
        rates = self._body_rates()
        if self._imu_n % self._attitude_every == 0:
            w, x, y, z = self.quaternion(stamp_ns)
            self._sign_clock()
            self._mav.attitude_quaternion_send(self._boot_ms(stamp_ns), w, x, y, z, *rates)
            self._sent("ATTITUDE_QUATERNION")
        self._imu_n += 1
        fx, fy, fz = self.specific_force_body(stamp_ns, sample.accel_mps2)
        self._sign_clock()
        self._mav.highres_imu_send(
            self._boot_us(stamp_ns),
            fx,
            fy,
            fz,
            *rates,
            0.0,
            0.0,
            0.0,  # no magnetometer
            0.0,
            0.0,
            0.0,  # nor pressures
            25.0,
            _IMU_FIELDS_ACCEL_GYRO,
        )
        self._sent("HIGHRES_IMU")

    def _position_ned(self, position_m: float) -> Vec3:
        u = self._line_ned
        return (position_m * u[0], position_m * u[1], position_m * u[2])

    def _send_position(self, fix: PositionFix) -> None:
        north, east, down = self._position_ned(fix.position_m)
        self._sign_clock()
        if self.position == "LOCAL_POSITION_NED":
            self._mav.local_position_ned_send(
                self._boot_ms(fix.stamp_ns), north, east, down, 0.0, 0.0, 0.0
            )
            self._sent("LOCAL_POSITION_NED")
            return
        lat, lon = geodetic_from_ned_deg(north, east, *self.line_origin)
        alt_mm = round(-down * 1000.0)
        acc_mm = round(fix.std_m * 1000.0)
        self._mav.gps_raw_int_send(
            self._boot_us(fix.stamp_ns),
            mavlink2.GPS_FIX_TYPE_3D_FIX,
            round(lat * 1e7),
            round(lon * 1e7),
            alt_mm,
            _UNKNOWN_U16,
            _UNKNOWN_U16,
            _UNKNOWN_U16,
            _UNKNOWN_U16,
            12,  # satellites
            alt_mm,  # alt_ellipsoid: no geoid in a simulation
            acc_mm,  # h_acc
            acc_mm,  # v_acc
        )
        self._sent("GPS_RAW_INT")

    def describe(self) -> str:
        return super().describe() + (" (signed)" if self.signed else "")

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._link.close()
