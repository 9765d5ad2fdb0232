"""MAVLink messages → the filter's samples: accelerometer, attitude, position aid.

:class:`MavlinkMapper` is the one mapping behind the live driver, the tlog
importer and the emulator's tests, so a link and its log give the same samples.
Every frame, gravity and projection computation is :mod:`navkf.drivers.axis`.

Accelerometer (``accel``): ``HIGHRES_IMU`` (m/s²), ``SCALED_IMU``/``2``/``3``
(mG), ``RAW_IMU`` (LSB × ``accel_scale_mps2_per_lsb``), all body FRD specific
force. ``auto`` maps the best kind heard, in that order (autopilots send
several at once: mapping them all would duplicate every sample); a better one
heard later takes over (an event). Only IMU instance 0 (``id`` field) is used;
a ``HIGHRES_IMU`` whose ``fields_updated`` is set but without the accelerometer
bits is not a new accelerometer reading and is skipped. Accelerometer and position
each come from one component (the first one mapped), with stamps increasing
across kinds, so a takeover never steps back in time.

Attitude (``attitude``): ``auto`` rotates with the latest ``ATTITUDE_QUATERNION``
while one is fresh (heard within :data:`ATTITUDE_STALE_S`), else with the latest
``ATTITUDE``: a sender that stops its quaternions falls back to its Euler angles, and
back again when they return, each switch an event (the first
:data:`ATTITUDE_SWITCH_EVENTS`, then counted in ``attitude_switches`` only). Until
one is heard, and always with ``level``, the vehicle is taken as level (one event
says so).

Position (``position``): by ``axis``, ``up``/``down`` from an altitude or NED
``z``, ``north``/``east`` from latitude/longitude projected onto the line
through ``line_origin`` at ``line_bearing_deg`` (or from a local NED x/y, whose
origin is the autopilot's). ``auto`` prefers raw sensors (``GPS_RAW_INT``,
``GPS_INPUT``, ``VISION_POSITION_ESTIMATE``) and takes a fused estimate
(``ODOMETRY``, ``LOCAL_POSITION_NED``, ``GLOBAL_POSITION_INT``) only after
:data:`FUSED_GRACE_S` without any raw one; mapping a fused estimate raises an
event (it double-counts the autopilot's IMU). σ: the message's own accuracy
when it has one, else ``position_std_m``; clamped up to 1 mm, a σ above 10 km
is rejected (``inaccurate``). Body axes get no position aid.

Rejections, counted per message type and reason: ``non_finite``,
``absurd_value`` (|specific force| > :data:`MAX_SPECIFIC_FORCE_MPS2`,
|position| > :data:`MAX_ABS_POSITION_M`, latitude/longitude out of range,
angles beyond ±2π), ``bad_quaternion``, ``no_fix``, ``inaccurate``,
``bad_covariance``, ``unsupported_frame``, ``time_backwards`` (a stamp before
the previous one of the same type and component), ``time_repeated`` (the same stamp
again: a duplicated or resent message), ``time_jump`` (sensor
and arrival time disagree: :mod:`navkf.drivers.mavlink.timeline`), ``other_system``.
Messages that are well formed but not the selected kind count as ``unselected``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Any

from navkf.core.samples import AccelSample, PositionFix, VelocityFix
from navkf.drivers.axis import (
    LEVEL,
    Dcm,
    dcm_from_euler,
    dcm_from_quaternion,
    kinematic_accel_mps2,
    line_position_m,
    ned_along_axis,
    pressure_altitude_m,
)
from navkf.drivers.mavlink import dialect
from navkf.drivers.mavlink.options import (
    ACCEL_KINDS,
    FUSED_POSITION_KINDS,
    MG_MPS2,
    POSITION_KINDS,
    MavlinkOptions,
)
from navkf.drivers.mavlink.timeline import EPOCH_MIN_US, RESYNC_AFTER, TimeMapper
from navkf.drivers.mavlink.vehicle import VehicleSelector

__all__ = [
    "FUSED_GRACE_S",
    "MAX_ABS_POSITION_M",
    "MAX_SPECIFIC_FORCE_MPS2",
    "Mapped",
    "MavlinkMapper",
]

Mapped = AccelSample | PositionFix | VelocityFix

MAX_SPECIFIC_FORCE_MPS2 = 1e4
"""≈ 1000 g: beyond any IMU's range (±16 g typical, 400 g for high-g parts)."""
MAX_ABS_POSITION_M = 1e8
"""Positions beyond this (250 × the Earth's radius) are corrupt."""
FUSED_GRACE_S = 2.0
"""``position = "auto"`` waits this long (arrival time) for a raw position before a fused one."""
MIN_STD_M = 1e-3
MAX_STD_M = 1e4
ATTITUDE_STALE_S = 1.0
"""An attitude older than this when an accelerometer sample is mapped is counted as stale;
an ``ATTITUDE_QUATERNION`` older than this (arrival time) gives way to ``ATTITUDE``."""
ATTITUDE_SWITCH_EVENTS = 10
"""Switches between attitude messages said as events; later ones are only counted
(a sender flapping between them must not grow the events without bound)."""
_MAX_ANGLE_RAD = 2 * math.pi + 0.01

_ACCEL_RANK = {kind: rank for rank, kind in enumerate(ACCEL_KINDS)}
_POSITION_RANK = {kind: rank for rank, kind in enumerate(POSITION_KINDS)}
_NED_FRAMES = frozenset(
    {dialect.MAV_FRAME_LOCAL_NED, 14, 16, 18}
)  # LOCAL, MOCAP, VISION, ESTIM NED
_FRD_FRAMES = frozenset({dialect.MAV_FRAME_LOCAL_FRD})
_FLU_FRAMES = frozenset({dialect.MAV_FRAME_LOCAL_FLU})
_IMU_ACCEL_BITS = 0b111  # HIGHRES_IMU.fields_updated: xacc, yacc, zacc
_IMU_PRESSURE_ALT_BIT = 0x800  # HIGHRES_IMU_UPDATED_PRESSURE_ALT
BARO_KINDS = ("HIGHRES_IMU", "SCALED_PRESSURE")
"""Baro altitude messages (aid ``baro``): the first one heard is used."""

_Handler = Callable[[Any, "Counter[str]", int, int], "Mapped | list[Mapped] | None"]


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class MavlinkMapper:
    """Maps decoded pymavlink messages to samples of ``source``; keeps the attitude.

    ``map(msg, arrival_ns)`` → ``[]`` or ``[sample]``. ``arrival_ns``: when the
    message arrived (wall-clock ns live, the tlog's time in a log), the
    timeline's reference (:mod:`navkf.drivers.mavlink.timeline`).

    Counters: ``counters`` (``mapped``, ``rejected``, ``attitude_stale``...),
    ``rejected_by_reason``, per message type ``messages[NAME]`` (``received``,
    ``mapped``, ``unselected``, ``rejected.<reason>``), the timeline's
    ``time.counters``. ``events``: notes a user must see, each raised once
    (level assumption, a fused-estimate aid, the system followed and any takeover,
    kinds picked). The vehicle followed: :mod:`navkf.drivers.mavlink.vehicle`.
    """

    def __init__(self, options: MavlinkOptions, source: str) -> None:
        self.options = options
        self.source = source
        self.counters: Counter[str] = Counter()
        self.rejected_by_reason: Counter[str] = Counter()
        self.messages: dict[str, Counter[str]] = {}
        self.events: list[str] = []
        self.time = TimeMapper(max(1, round(options.max_time_drift_s * 1e9)))
        self.vehicle = VehicleSelector(options.system_id, signed_only=bool(options.signing_key))
        self.system_id: int | None = self.vehicle.system_id
        self.accel_kind: str | None = None if options.accel == "auto" else options.accel
        self.position_kind: str | None = None if options.position == "auto" else options.position
        self.attitude_kind: str | None = "level" if options.attitude == "level" else None
        self._c_bn: Dcm = LEVEL
        self._attitude_ns: int | None = None
        self._quaternion_arrival_ns: int | None = None  # when the last one used arrived
        self._last_ns: dict[tuple[int, str], int] = {}
        self._backwards: dict[tuple[int, str], tuple[int, int]] = {}  # run, last stamp
        self._component: dict[str, int] = {}  # role (accel, position) → the component used
        self._first_arrival_ns: int | None = None
        self._raw_position_seen = False
        self._noted: set[str] = set()
        self._aids = options.aid
        self._gps = "gps" in options.aid
        self._baro = "baro" in options.aid
        self._velocity = "gps_velocity" in options.aid
        self.baro_kind: str | None = None
        self._axis = options.axis
        self._bearing = options.line_bearing_deg
        self._raw_scale = options.accel_scale_mps2_per_lsb
        m = dialect
        self._handlers: dict[type, _Handler] = {
            m.MAVLink_highres_imu_message: self._highres_imu,
            m.MAVLink_scaled_imu_message: self._scaled_imu,
            m.MAVLink_scaled_imu2_message: self._scaled_imu,
            m.MAVLink_scaled_imu3_message: self._scaled_imu,
            m.MAVLink_raw_imu_message: self._raw_imu,
            m.MAVLink_attitude_quaternion_message: self._attitude_quaternion,
            m.MAVLink_attitude_message: self._attitude,
            m.MAVLink_gps_raw_int_message: self._gps_raw_int,
            m.MAVLink_gps_input_message: self._gps_input,
            m.MAVLink_global_position_int_message: self._global_position_int,
            m.MAVLink_local_position_ned_message: self._local_position_ned,
            m.MAVLink_odometry_message: self._odometry,
            m.MAVLink_vision_position_estimate_message: self._vision_position_estimate,
        }
        if self._baro:
            self._handlers[m.MAVLink_scaled_pressure_message] = self._scaled_pressure
        if self._velocity:
            self._handlers[m.MAVLink_hil_gps_message] = self._hil_gps
        if options.is_body_axis:
            self._note(
                "no_position",
                f"axis = {options.axis!r}: no position aid along a body axis "
                "(MAVLink positions are in the navigation frame); dead reckoning only",
            )
        elif self.position_kind in FUSED_POSITION_KINDS:
            self._note_fused(self.position_kind)
        if self.attitude_kind == "level":
            self._note(
                "level",
                "attitude = 'level': the accelerometer is taken as level, heading north "
                "(a tilt θ puts G·(1 − cos θ) of error on the vertical)",
            )

    # -- the entry point ----------------------------------------------------------------
    def map(self, msg: Any, arrival_ns: int, *, signed: bool = False) -> list[Mapped]:
        """The samples one message gives (``[]`` for most).

        ``signed``: the packet carried a valid signature (a signed link's
        vehicle is chosen from signed packets only: :mod:`.vehicle`).
        """
        name: str = msg._type
        counts = self.messages.get(name)
        if counts is None:
            counts = self.messages[name] = Counter()
        counts["received"] += 1
        header = msg._header
        system: int = header.srcSystem
        handler = self._handlers.get(type(msg))
        if handler is not None and not self.vehicle.fixed:
            self._offer_vehicle(system, signed, arrival_ns)
        if system != self.system_id:
            if handler is not None:
                if self.system_id is None:
                    counts["unselected"] += 1  # no vehicle chosen yet
                else:
                    self._reject(counts, "other_system")
            return []
        if handler is None:
            return []
        if self._first_arrival_ns is None:
            self._first_arrival_ns = arrival_ns
        try:
            sample = handler(msg, counts, header.srcComponent, arrival_ns)
        except (ValueError, OverflowError, TypeError, ZeroDivisionError):
            self._reject(counts, "absurd_value")  # a value no branch above foresaw
            return []
        if sample is None:
            return []
        if type(sample) is list:  # one message, two aids (or an accelerometer and a baro)
            counts["mapped"] += len(sample)
            self.counters["mapped"] += len(sample)
            return sample
        counts["mapped"] += 1
        self.counters["mapped"] += 1
        return [sample]  # type: ignore[list-item]

    def reject(self, name: str, reason: str, *, total: bool = True) -> None:
        """Count a message of type ``name`` rejected before mapping (by signing, say).

        ``total=False``: per type only (the caller counts it in its own totals).
        """
        counts = self.messages.get(name)
        if counts is None:
            counts = self.messages[name] = Counter()
        counts["received"] += 1
        if total:
            self._reject(counts, reason)
        else:
            counts[f"rejected.{reason}"] += 1

    def stats(self) -> dict[str, Any]:
        """The mapping for the status: kinds picked, counters, per-type counts."""
        out: dict[str, Any] = {
            "system_id": self.system_id,
            "accel_message": self.accel_kind,
            "position_message": None if self.options.is_body_axis else self.position_kind,
            "attitude_message": self.attitude_kind or "level (none heard)",
            "mapped": self.counters["mapped"],
        }
        # called from the status thread while the reader thread counts: iterate only over
        # copies made in one C call (dict(), list()), never over the live containers
        counters = dict(self.counters)
        counters.pop("mapped", None)
        out.update(counters)
        out.update(self.time.counters)
        messages = list(self.messages.items())
        out["messages"] = {name: _type_stats(dict(c)) for name, c in sorted(messages)}
        return out

    @property
    def all_events(self) -> list[str]:
        """The mapper's events then the timeline's, in the order raised per kind."""
        return [*self.events, *self.time.events]

    # -- helpers ------------------------------------------------------------------------
    def _reject(self, counts: Counter[str], reason: str) -> None:
        counts[f"rejected.{reason}"] += 1
        self.counters["rejected"] += 1
        self.rejected_by_reason[reason] += 1

    def _note(self, key: str, text: str) -> None:
        if key not in self._noted:
            self._noted.add(key)
            self.events.append(f"{self.source}: {text}")

    def _note_fused(self, kind: str) -> None:
        self._note(
            f"fused:{kind}",
            f"position aid from {kind}, the autopilot's own fused estimate: fusing it "
            "double-counts the IMU (over-confident estimates); prefer GPS_RAW_INT",
        )

    def _offer_vehicle(self, system: int, signed: bool, arrival_ns: int) -> None:
        """Tell the selector of a sensor message; follow the system it picks."""
        vehicle = self.vehicle
        before = len(vehicle.events)
        if vehicle.offer(system, signed, arrival_ns):
            self._follow(vehicle.system_id)
        for text in vehicle.events[before:]:
            self.events.append(f"{self.source}: {text}")

    def _follow(self, system: int | None) -> None:
        """A new vehicle: nothing of the previous one's stream carries over."""
        first = self.system_id is None
        self.system_id = system
        self.counters["vehicle_switches"] = self.vehicle.switches
        if first:
            return
        options = self.options
        self.accel_kind = None if options.accel == "auto" else options.accel
        self.position_kind = None if options.position == "auto" else options.position
        if options.attitude != "level":
            self.attitude_kind = None
            self._c_bn = LEVEL
            self._attitude_ns = None
            self._quaternion_arrival_ns = None  # the new vehicle's attitude sources anew
        self._last_ns.clear()
        self._backwards.clear()
        self._component.clear()
        self._first_arrival_ns = None
        self._raw_position_seen = False

    def _stamp(
        self, comp: int, name: str, sensor_ns: int, epoch: bool, arrival_ns: int
    ) -> int | str:
        """The message's stamp, or why it has none: ``time_jump``, ``time_backwards``,
        ``time_repeated``."""
        stamp = self.time.stamp_ns(self.system_id or 0, comp, sensor_ns, arrival_ns, epoch=epoch)
        if stamp is None:
            return "time_jump"
        key = (comp, name)
        last = self._last_ns.get(key)
        if last is not None and stamp <= last:
            # RESYNC_AFTER in a row, increasing among themselves: the previous stamp was
            # the outlier (a corrupt time within the drift bound), not these
            run, previous = self._backwards.get(key, (0, 0))
            run = run + 1 if stamp > previous else 1
            if run < RESYNC_AFTER:
                self._backwards[key] = (run, stamp)
                # the same stamp again is a repeated (resent, duplicated) message, not time
                # going back: counted apart so that a clock fault is not hidden among repeats
                return "time_repeated" if stamp == last else "time_backwards"
            self.time.counters["time_resyncs"] += 1
        self._backwards.pop(key, None)
        self._last_ns[key] = stamp
        return stamp

    # -- accelerometers -----------------------------------------------------------------
    def _select_accel(self, kind: str, counts: Counter[str], comp: int) -> bool:
        current = self.accel_kind
        if current == kind:
            return self._same_component("accel", comp, counts)
        if self.options.accel == "auto" and (
            current is None or _ACCEL_RANK[kind] < _ACCEL_RANK[current]
        ):
            self.accel_kind = kind
            self._component["accel"] = comp
            if current is None:
                self._note(f"accel:{kind}", f"accelerometer from {kind}")
            else:
                self._note(f"accel:{kind}", f"accelerometer from {kind} (better than {current})")
            return True
        counts["unselected"] += 1
        return False

    def _accel(
        self,
        kind: str,
        counts: Counter[str],
        comp: int,
        arrival_ns: int,
        sensor_ns: int,
        epoch: bool,
        fx: float,
        fy: float,
        fz: float,
    ) -> AccelSample | None:
        if not self._select_accel(kind, counts, comp):
            return None
        if not _finite(fx, fy, fz):
            self._reject(counts, "non_finite")
            return None
        if fx * fx + fy * fy + fz * fz > MAX_SPECIFIC_FORCE_MPS2**2:
            self._reject(counts, "absurd_value")
            return None
        stamp = self._stamp(comp, "accel", sensor_ns, epoch, arrival_ns)  # across kinds
        if isinstance(stamp, str):
            self._reject(counts, stamp)
            return None
        if self._attitude_ns is None:
            if self.attitude_kind is None:
                self._note(
                    "level",
                    "no attitude heard (ATTITUDE_QUATERNION, ATTITUDE): the accelerometer is "
                    "taken as level until one is (a tilt θ puts G·(1 − cos θ) of error on the "
                    "vertical)",
                )
        elif stamp - self._attitude_ns > ATTITUDE_STALE_S * 1e9:
            self.counters["attitude_stale"] += 1
        accel = kinematic_accel_mps2((fx, fy, fz), self._c_bn, self._axis, self._bearing)
        return AccelSample(stamp, accel, self.source)

    def _highres_imu(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | list[Mapped] | None:
        updated = msg.fields_updated
        usec = msg.time_usec
        baro = None
        if self._baro and msg.id == 0 and (not updated or updated & _IMU_PRESSURE_ALT_BIT):
            baro = self._baro_fix(
                "HIGHRES_IMU", counts, comp, arrival_ns, usec * 1000, usec >= EPOCH_MIN_US,
                msg.pressure_alt,
            )  # fmt: skip
        if msg.id != 0 or (updated and not updated & _IMU_ACCEL_BITS):
            counts["unselected"] += 1  # another IMU instance, or no new accelerometer reading
            return baro
        accel = self._accel(
            "HIGHRES_IMU", counts, comp, arrival_ns, usec * 1000, usec >= EPOCH_MIN_US,
            msg.xacc, msg.yacc, msg.zacc,
        )  # fmt: skip
        if baro is None:
            return accel
        return [baro] if accel is None else [accel, baro]

    # -- baro and GNSS velocity (the aid option) ----------------------------------------
    def _baro_fix(
        self,
        kind: str,
        counts: Counter[str],
        comp: int,
        arrival_ns: int,
        sensor_ns: int,
        epoch: bool,
        alt_m: float,
    ) -> PositionFix | None:
        """A baro altitude as the ``baro`` aid (σ ``baro_std_m``); the first kind heard is used."""
        if self.baro_kind is None:
            self.baro_kind = kind
            self._component["baro"] = comp
            self._note(f"baro:{kind}", f"baro aid from {kind}")
        elif self.baro_kind != kind:
            counts["unselected"] += 1
            return None
        elif not self._same_component("baro", comp, counts):
            return None  # counted as unselected there, once
        if not _finite(alt_m):
            self._reject(counts, "non_finite")
            return None
        if abs(alt_m) > 1e5:
            self._reject(counts, "absurd_value")
            return None
        stamp = self._stamp(comp, "baro", sensor_ns, epoch, arrival_ns)
        if isinstance(stamp, str):
            self._reject(counts, stamp)
            return None
        position = alt_m if self._axis == "up" else -alt_m
        return PositionFix(stamp, position, self.options.baro_std_m, self.source, "baro")

    def _scaled_pressure(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | None:
        alt = pressure_altitude_m(msg.press_abs * 100.0)  # hPa
        return self._baro_fix(
            "SCALED_PRESSURE", counts, comp, arrival_ns, msg.time_boot_ms * 1_000_000, False, alt
        )

    def _velocity_fix(
        self,
        counts: Counter[str],
        comp: int,
        arrival_ns: int,
        sensor_ns: int,
        epoch: bool,
        v_down_mps: float,
        std_mps: float,
    ) -> VelocityFix | None:
        """A GNSS NED down velocity as the ``gps_velocity`` aid, up-positive along ``up``."""
        if not _finite(v_down_mps):
            self._reject(counts, "non_finite")
            return None
        if abs(v_down_mps) > 1e3:
            self._reject(counts, "absurd_value")
            return None
        std = std_mps if math.isfinite(std_mps) and std_mps > 0 else self.options.velocity_std_mps
        stamp = self._stamp(comp, "velocity", sensor_ns, epoch, arrival_ns)
        if isinstance(stamp, str):
            self._reject(counts, stamp)
            return None
        velocity = -v_down_mps if self._axis == "up" else v_down_mps
        return VelocityFix(stamp, velocity, max(std, 1e-3), self.source)

    def _hil_gps(self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int) -> Mapped | None:
        if msg.fix_type < 3:
            self._reject(counts, "no_fix")
            return None
        usec = msg.time_usec
        return self._velocity_fix(
            counts, comp, arrival_ns, usec * 1000, usec >= EPOCH_MIN_US, msg.vd * 0.01, math.nan
        )  # vd in cm/s, no accuracy field

    def _scaled_imu(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | None:
        return self._accel(
            msg._type, counts, comp, arrival_ns, msg.time_boot_ms * 1_000_000, False,
            msg.xacc * MG_MPS2, msg.yacc * MG_MPS2, msg.zacc * MG_MPS2,
        )  # fmt: skip

    def _raw_imu(self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int) -> Mapped | None:
        if msg.id != 0:
            counts["unselected"] += 1
            return None
        s = self._raw_scale
        usec = msg.time_usec
        return self._accel(
            "RAW_IMU", counts, comp, arrival_ns, usec * 1000, usec >= EPOCH_MIN_US,
            msg.xacc * s, msg.yacc * s, msg.zacc * s,
        )  # fmt: skip

    # -- attitude -----------------------------------------------------------------------
    def _use_attitude(
        self, kind: str, counts: Counter[str], comp: int, arrival_ns: int, sensor_ns: int, c_bn: Dcm
    ) -> None:
        stamp = self._stamp(comp, kind, sensor_ns, False, arrival_ns)
        if isinstance(stamp, str):
            self._reject(counts, stamp)
            return
        if self.attitude_kind != kind:
            self._switch_attitude(kind, arrival_ns)
        if kind == "ATTITUDE_QUATERNION":
            self._quaternion_arrival_ns = arrival_ns
        self._c_bn = c_bn
        self._attitude_ns = stamp
        counts["used"] += 1

    def _quaternion_fresh(self, arrival_ns: int) -> bool:
        """An ``ATTITUDE_QUATERNION`` arrived within :data:`ATTITUDE_STALE_S` of ``arrival_ns``."""
        last = self._quaternion_arrival_ns
        return last is not None and arrival_ns - last <= ATTITUDE_STALE_S * 1e9

    def _switch_attitude(self, kind: str, arrival_ns: int) -> None:
        """The attitude now comes from ``kind``: the first time and every fallback, an event."""
        previous = self.attitude_kind
        self.attitude_kind = kind
        first_quaternion = kind == "ATTITUDE_QUATERNION" and self._quaternion_arrival_ns is None
        if previous is None or previous == "level" or first_quaternion:
            self._note(f"attitude:{kind}", f"attitude from {kind}")
            return
        self.counters["attitude_switches"] += 1
        n = self.counters["attitude_switches"]
        if n > ATTITUDE_SWITCH_EVENTS:
            return
        if kind == "ATTITUDE":
            last = self._quaternion_arrival_ns or arrival_ns
            why = f"no ATTITUDE_QUATERNION for {(arrival_ns - last) / 1e9:.1f} s"
        else:
            why = "heard again"
        more = (
            "; further switches are counted in attitude_switches only"
            if n == ATTITUDE_SWITCH_EVENTS
            else ""
        )
        self.events.append(f"{self.source}: attitude from {kind} ({why}{more})")

    def _attitude_quaternion(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | None:
        if self.options.attitude == "level":
            counts["unselected"] += 1
            return None
        q = (msg.q1, msg.q2, msg.q3, msg.q4)
        if not _finite(*q):
            self._reject(counts, "non_finite")
            return None
        norm = math.sqrt(sum(v * v for v in q))
        if not 0.9 <= norm <= 1.1:
            self._reject(counts, "bad_quaternion")
            return None
        c_bn = dcm_from_quaternion(*q)
        self._use_attitude(
            "ATTITUDE_QUATERNION", counts, comp, arrival_ns, msg.time_boot_ms * 1_000_000, c_bn
        )
        return None

    def _attitude(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | None:
        if self.options.attitude == "level" or self._quaternion_fresh(arrival_ns):
            counts["unselected"] += 1
            return None
        angles = (msg.roll, msg.pitch, msg.yaw)
        if not _finite(*angles):
            self._reject(counts, "non_finite")
            return None
        if max(abs(a) for a in angles) > _MAX_ANGLE_RAD:
            self._reject(counts, "absurd_value")
            return None
        c_bn = dcm_from_euler(*angles)
        self._use_attitude("ATTITUDE", counts, comp, arrival_ns, msg.time_boot_ms * 1_000_000, c_bn)
        return None

    # -- positions ----------------------------------------------------------------------
    def _select_position(self, kind: str, counts: Counter[str], arrival_ns: int, comp: int) -> bool:
        if self.options.is_body_axis or not self._gps:
            counts["unselected"] += 1
            return False
        fused = kind in FUSED_POSITION_KINDS
        if not fused:
            self._raw_position_seen = True
        current = self.position_kind
        if current == kind:
            return self._same_component("position", comp, counts)
        if self.options.position != "auto" or (
            current is not None and _POSITION_RANK[kind] > _POSITION_RANK[current]
        ):
            counts["unselected"] += 1
            return False
        if fused and (
            self._raw_position_seen
            or self._first_arrival_ns is None
            or arrival_ns - self._first_arrival_ns < FUSED_GRACE_S * 1e9
        ):
            counts["unselected"] += 1  # a raw position may still come
            return False
        self.position_kind = kind
        self._component["position"] = comp
        better = "" if current is None else f" (better than {current})"
        self._note(f"position:{kind}", f"position aid from {kind}{better}")
        return True

    def _same_component(self, role: str, comp: int, counts: Counter[str]) -> bool:
        """One component per role: a second IMU or GNSS of the same kind is not mixed in."""
        locked = self._component.setdefault(role, comp)
        if locked == comp:
            return True
        counts["unselected"] += 1
        return False

    def _position(
        self,
        kind: str,
        counts: Counter[str],
        comp: int,
        arrival_ns: int,
        sensor_ns: int,
        epoch: bool,
        position_m: float,
        std_m: float,
    ) -> PositionFix | None:
        if not _finite(position_m, std_m):
            self._reject(counts, "non_finite")
            return None
        if abs(position_m) > MAX_ABS_POSITION_M:
            self._reject(counts, "absurd_value")
            return None
        if std_m > MAX_STD_M or std_m < 0:
            self._reject(counts, "inaccurate")
            return None
        stamp = self._stamp(comp, "position", sensor_ns, epoch, arrival_ns)  # across kinds
        if isinstance(stamp, str):
            self._reject(counts, stamp)
            return None
        if kind in FUSED_POSITION_KINDS:
            self._note_fused(kind)
        return PositionFix(stamp, position_m, max(std_m, MIN_STD_M), self.source)

    def _geodetic(
        self, counts: Counter[str], lat_deg: float, lon_deg: float, alt_m: float
    ) -> float | None:
        """Position along the axis of a GNSS fix, or None (rejected)."""
        if not _finite(lat_deg, lon_deg, alt_m):
            self._reject(counts, "non_finite")
            return None
        if abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0:
            self._reject(counts, "absurd_value")
            return None
        position = line_position_m(
            lat_deg, lon_deg, alt_m, self._axis, self.options.origin, self._bearing
        )
        if self._axis in ("north", "east") and abs(position) > 100e3:
            self._note(
                "far",
                f"the vehicle is {abs(position) / 1e3:.0f} km from line_origin "
                f"{list(self.options.origin)} along the line: set line_origin near it",
            )
        return position

    @property
    def _vertical(self) -> bool:
        return self._axis in ("up", "down")

    def _gps_raw_int(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | None:
        if not self._select_position("GPS_RAW_INT", counts, arrival_ns, comp):
            return None
        if msg.fix_type < (3 if self._vertical else 2):
            self._reject(counts, "no_fix")
            return None
        position = self._geodetic(counts, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        if position is None:
            return None
        accuracy_mm = msg.v_acc if self._vertical else msg.h_acc
        std = accuracy_mm * 1e-3 if accuracy_mm > 0 else self.options.position_std_m
        usec = msg.time_usec
        return self._position(
            "GPS_RAW_INT",
            counts,
            comp,
            arrival_ns,
            usec * 1000,
            usec >= EPOCH_MIN_US,
            position,
            std,
        )

    def _gps_input(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | list[Mapped] | None:
        velocity = None
        ignore = msg.ignore_flags
        if (
            self._velocity
            and msg.fix_type >= 3
            and not ignore & dialect.GPS_INPUT_IGNORE_FLAG_VEL_VERT
        ):
            no_speed_accuracy = ignore & dialect.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY
            usec = msg.time_usec
            velocity = self._velocity_fix(
                counts, comp, arrival_ns, usec * 1000, usec >= EPOCH_MIN_US, msg.vd,
                math.nan if no_speed_accuracy else msg.speed_accuracy,
            )  # fmt: skip
        position = self._gps_input_position(msg, counts, comp, arrival_ns) if self._gps else None
        if velocity is None:
            return position
        return [velocity] if position is None else [position, velocity]

    def _gps_input_position(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> PositionFix | None:
        if not self._select_position("GPS_INPUT", counts, arrival_ns, comp):
            return None
        ignore = msg.ignore_flags
        if msg.fix_type < (3 if self._vertical else 2) or (
            self._vertical and ignore & dialect.GPS_INPUT_IGNORE_FLAG_ALT
        ):
            self._reject(counts, "no_fix")
            return None
        position = self._geodetic(counts, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt)
        if position is None:
            return None
        if self._vertical:
            accuracy = msg.vert_accuracy
            ignored = ignore & dialect.GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY
        else:
            accuracy = msg.horiz_accuracy
            ignored = ignore & dialect.GPS_INPUT_IGNORE_FLAG_HORIZONTAL_ACCURACY
        std = accuracy if accuracy > 0 and not ignored else self.options.position_std_m
        usec = msg.time_usec
        return self._position(
            "GPS_INPUT", counts, comp, arrival_ns, usec * 1000, usec >= EPOCH_MIN_US, position, std
        )

    def _global_position_int(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | None:
        if not self._select_position("GLOBAL_POSITION_INT", counts, arrival_ns, comp):
            return None
        if not self._vertical and msg.lat == 0 and msg.lon == 0:
            self._reject(counts, "no_fix")  # what autopilots send before they have a position
            return None
        position = self._geodetic(counts, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        if position is None:
            return None
        return self._position(
            "GLOBAL_POSITION_INT", counts, comp, arrival_ns, msg.time_boot_ms * 1_000_000, False,
            position, self.options.position_std_m,
        )  # fmt: skip

    def _local(
        self, counts: Counter[str], x: float, y: float, z: float, frame: int
    ) -> float | None:
        """Position along the axis of a local-frame point (``frame``: a MAV_FRAME), or None."""
        if not _finite(x, y, z):
            self._reject(counts, "non_finite")
            return None
        if frame in _FLU_FRAMES:
            if not self._vertical:
                self._reject(counts, "unsupported_frame")
                return None
            z = -z
        elif frame in _FRD_FRAMES:
            if not self._vertical:
                self._reject(counts, "unsupported_frame")  # x/y follow the vehicle's first heading
                return None
        elif frame not in _NED_FRAMES:
            self._reject(counts, "unsupported_frame")
            return None
        return ned_along_axis(x, y, z, self._axis, self._bearing)

    def _covariance_std(self, counts: Counter[str], cov: list[float]) -> float | None:
        """σ along the axis from a 21-element upper-triangular pose covariance (or default)."""
        if not cov or math.isnan(cov[0]) or not any(cov[:12]):
            return self.options.position_std_m  # NaN first element / all zero: unknown
        if not _finite(cov[0], cov[1], cov[6], cov[11]):
            self._reject(counts, "bad_covariance")
            return None
        if self._vertical:
            variance = cov[11]
        else:
            b = math.radians(self._bearing + (90.0 if self._axis == "east" else 0.0))
            un, ue = math.cos(b), math.sin(b)
            variance = un * un * cov[0] + 2 * un * ue * cov[1] + ue * ue * cov[6]
        if not variance > 0.0:
            if variance == 0.0:
                return self.options.position_std_m
            self._reject(counts, "bad_covariance")
            return None
        return math.sqrt(variance)

    def _local_position_ned(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | None:
        if not self._select_position("LOCAL_POSITION_NED", counts, arrival_ns, comp):
            return None
        position = self._local(counts, msg.x, msg.y, msg.z, dialect.MAV_FRAME_LOCAL_NED)
        if position is None:
            return None
        return self._position(
            "LOCAL_POSITION_NED", counts, comp, arrival_ns, msg.time_boot_ms * 1_000_000, False,
            position, self.options.position_std_m,
        )  # fmt: skip

    def _odometry(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | None:
        if not self._select_position("ODOMETRY", counts, arrival_ns, comp):
            return None
        position = self._local(counts, msg.x, msg.y, msg.z, msg.frame_id)
        if position is None:
            return None
        std = self._covariance_std(counts, msg.pose_covariance)
        if std is None:
            return None
        usec = msg.time_usec
        return self._position(
            "ODOMETRY", counts, comp, arrival_ns, usec * 1000, usec >= EPOCH_MIN_US, position, std
        )

    def _vision_position_estimate(
        self, msg: Any, counts: Counter[str], comp: int, arrival_ns: int
    ) -> Mapped | None:
        if not self._select_position("VISION_POSITION_ESTIMATE", counts, arrival_ns, comp):
            return None
        position = self._local(counts, msg.x, msg.y, msg.z, dialect.MAV_FRAME_LOCAL_NED)
        if position is None:
            return None
        std = self._covariance_std(counts, msg.covariance)
        if std is None:
            return None
        usec = msg.usec
        return self._position(
            "VISION_POSITION_ESTIMATE", counts, comp, arrival_ns, usec * 1000,
            usec >= EPOCH_MIN_US, position, std,
        )  # fmt: skip


def _type_stats(counts: dict[str, int]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    rejected: dict[str, int] = {}
    for key, value in counts.items():
        if key.startswith("rejected."):
            rejected[key[9:]] = value
        else:
            out[key] = value
    if rejected:
        out["rejected"] = rejected
    return out
