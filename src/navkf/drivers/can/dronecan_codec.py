"""DroneCAN (UAVCAN v0) frames ⇄ samples: ``ahrs.RawIMU``, ``gnss.Fix2`` (and ``ahrs.Solution``).

Frames are reassembled into transfers here, one transfer in progress per CAN
id (priority, data type, source node), and the complete transfer is checked
and decoded by the ``dronecan`` package's DSDL types
(``dronecan.transport.Transfer.from_frames``: tail bytes, transfer CRC,
payload). The package's own ``TransferManager`` keys transfers by transfer
id, so a truncated transfer stays pending until its id comes round again 32
transfers later, and it stamps with the wall clock; a per-id state machine
tells a truncated transfer when the next one starts and keeps log time.

What is mapped (axis vocabulary and gravity: :mod:`navkf.drivers.axis`):

* ``uavcan.equipment.ahrs.RawIMU`` (1003) → :class:`AccelSample`: the body
  specific force is ``accelerometer_integral / integration_interval`` (the
  mean over the interval, float32) when ``integration_interval > 0``, else
  ``accelerometer_latest`` (float16: see *quantisation* below), rotated by
  the latest ``Solution`` of the node (``attitude = "auto"``) or taken as
  level (one event says so), gravity added, projected on ``axis``;
* ``uavcan.equipment.gnss.Fix2`` (1063) → :class:`PositionFix`: ``up``/``down``
  use ``height_msl_mm`` (what ArduPilot and PX4 take as GNSS altitude, and
  MAVLink's ``GPS_RAW_INT.alt``), horizontal axes the latitude/longitude on
  the line; σ² = ``uᵀ P u`` of the NED position covariance ``P`` and the
  axis's unit vector ``u`` (covariance of 1, 6, 21 or 36 float16 elements:
  the UAVCAN convention of scalar, diagonal, upper triangle, full); no
  covariance → ``position_std_m``. A fix needs ``status`` 3D (vertical) or
  at least 2D (horizontal). A body axis's aid is the line through
  ``line_origin`` at ``line_bearing_deg`` (``body_y``: + 90°), ``body_z`` the
  depth (``down``);
* with ``aid`` holding ``"gps_velocity"``: ``Fix2.ned_velocity`` (NED, m/s)
  → :class:`VelocityFix`, up-positive on ``up`` (``down``: as sent); σ² from
  the velocity block (elements 3..5) of the same covariance, else
  ``velocity_std_mps``. ``RawIMU.integration_interval`` becomes
  ``AccelSample.span_s`` where it is shorter than 0.8 × the time since the
  node's previous sample (a decimated stream), else 0 (the whole interval);
* ``uavcan.equipment.ahrs.Solution`` (1000): the node's attitude
  (``orientation_xyzw``, body → NED), held until the next one.

Stamps: ``stamp_signal = ""`` → the first frame's arrival time (bus receive
time, or log time); any other value → the message's ``timestamp`` field
(µs, the bus's shared time base; 0 means "not available" and is rejected,
reason ``no_timestamp``).

Quantisation: float16 has 11 significant bits, so near 1 g (8 ≤ |f| < 16
m/s²) ``accelerometer_latest`` moves in steps ``q = 2⁻⁷ = 7.8 mm/s²``. With a
sensor noise well above ``q`` the rounding is a white, uniform error of
variance ``q²/12`` (σ = 2.26 mm/s²) per sample, i.e. an extra velocity random
walk ``q / √(12 f_s)``: 0.023 mg/√Hz at 100 Hz, which adds 0.03 % to the
default 1 mg/√Hz (:func:`effective_vrw_mg_per_rthz`). The first float16
sample emits an event with the figures.

Rejections (``DecodeError.reason``): ``empty_frame``, ``toggle``,
``transfer_id`` (a frame of another transfer inside one), ``missing_start``,
``truncated_transfer`` (a new transfer began before the last one ended),
``transfer_too_long``, ``crc``, ``malformed_transfer``, ``no_timestamp``,
``out_of_range``, ``no_fix``, ``bad_covariance``, ``bad_attitude``. Counters:
``ignored.<kind>`` (standard ids, services, anonymous frames, other data
types ``dtid_<n>``, other nodes ``node_<n>``), ``lost_transfers`` (transfer id
gaps), ``discarded_frames`` (the rest of a transfer already rejected),
``messages.<Type>``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import dronecan
from dronecan.transport import Frame, Transfer, TransferError

from navkf.core.samples import AccelSample, PositionFix, Truth, VelocityFix
from navkf.drivers.axis import (
    G_MPS2,
    LEVEL,
    Dcm,
    Vec3,
    axis_unit_ned,
    body_axis_index,
    dcm_from_quaternion,
    geodetic_from_ned_deg,
    kinematic_accel_mps2,
    line_position_m,
)
from navkf.drivers.can.codec import CodecOutput, FrameCodec
from navkf.drivers.can.options import CanOptions
from navkf.errors import DecodeError

__all__ = [
    "EMULATOR_NODE_ID",
    "FIX2_DTID",
    "MAX_TRANSFER_FRAMES",
    "RAW_IMU_DTID",
    "SOLUTION_DTID",
    "DronecanCodec",
    "effective_vrw_mg_per_rthz",
    "float16_step",
]

RAW_IMU_DTID = 1003
FIX2_DTID = 1063
SOLUTION_DTID = 1000

EMULATOR_NODE_ID = 42
"""Source node of the emulator's transfers when ``node_id = 0`` (any)."""

MAX_TRANSFER_FRAMES = 64
"""Longest transfer accepted (a full-covariance Fix2 with ECEF needs ≈ 30 frames)."""

_PRIORITY = 16  # "medium": what sensor nodes commonly use
_FLOAT16_MAX = 65504.0  # saturated float16 fields clip here: treated as out of range
_STATUS_2D_FIX = 2
_STATUS_3D_FIX = 3

_RawImu: Any = dronecan.uavcan.equipment.ahrs.RawIMU
_Fix2: Any = dronecan.uavcan.equipment.gnss.Fix2
_TYPE_NAMES = {RAW_IMU_DTID: "RawIMU", FIX2_DTID: "Fix2", SOLUTION_DTID: "Solution"}

# WGS-84, for the emulator's inverse of navkf.drivers.axis.geodetic_to_ned_m


def float16_step(value: float) -> float:
    """Spacing of float16 numbers at ``value`` (its quantisation step ``q``).

    ``2^(e - 10)`` for a normal number in ``[2^e, 2^(e+1))``; ``2^-24`` below
    the normal range.
    """
    magnitude = abs(value)
    if magnitude < 2.0**-14:
        return 2.0**-24
    return 2.0 ** (math.floor(math.log2(magnitude)) - 10)


def effective_vrw_mg_per_rthz(vrw_mg_per_rthz: float, step_mps2: float, rate_hz: float) -> float:
    """VRW with the quantisation noise of step ``q`` added: ``√(VRW² + q²/(12 f_s))``.

    Rounding to a step ``q`` adds white noise of variance ``q²/12`` per
    sample; as a velocity random walk at ``f_s`` samples per second that is a
    density of ``q²/(12 f_s)`` (m/s²)²/Hz, in mg/√Hz after dividing by g.
    """
    extra_mg = step_mps2 / math.sqrt(12.0 * rate_hz) / G_MPS2 * 1e3
    return math.hypot(vrw_mg_per_rthz, extra_mg)


@dataclass(slots=True)
class _Partial:
    """A multi-frame transfer in progress on one CAN id."""

    transfer_id: int
    arrival_ns: int
    frames: list[Frame] = field(default_factory=list)
    failed: bool = False  # rejected already: swallow its remaining frames

    @property
    def next_toggle(self) -> int:
        return 0x20 if len(self.frames) % 2 else 0


_SPAN_SHORT = 0.8
"""An integral below this share of the time since the node's last sample is a short average."""


def _symmetric_3x3(cov: Sequence[float], start: int = 0) -> list[list[float]] | None:
    """A 3x3 block of a 6x6 covariance in UAVCAN's encodings (None: unknown size).

    ``start`` 0: the position block; 3: the velocity block.
    """
    n = len(cov)
    full: list[list[float]]
    if n == 1:
        return [[cov[0] if i == j else 0.0 for j in range(3)] for i in range(3)]
    if n == 6:
        return [[cov[start + i] if i == j else 0.0 for j in range(3)] for i in range(3)]
    if n == 21:  # upper triangle of the 6x6, row by row
        full = [[0.0] * 6 for _ in range(6)]
        k = 0
        for i in range(6):
            for j in range(i, 6):
                full[i][j] = full[j][i] = cov[k]
                k += 1
        return [row[start : start + 3] for row in full[start : start + 3]]
    if n == 36:
        return [[cov[6 * (start + i) + start + j] for j in range(3)] for i in range(3)]
    return None


def _line_unit_ned(axis: str, line_bearing_deg: float) -> Vec3:
    """The NED direction the aid is measured along (body axes: the track, see module doc)."""
    if axis == "body_x":
        return axis_unit_ned("north", line_bearing_deg)
    if axis == "body_y":
        return axis_unit_ned("east", line_bearing_deg)
    if axis == "body_z":
        return axis_unit_ned("down")
    return axis_unit_ned(axis, line_bearing_deg)


def _line_axis(axis: str) -> str:
    return {"body_x": "north", "body_y": "east", "body_z": "down"}.get(axis, axis)


class DronecanCodec(FrameCodec):
    """DroneCAN sensor transfers of one node (or any: ``node_id = 0``) for one source."""

    protocol = "dronecan"

    def __init__(self, options: CanOptions, source: str) -> None:
        super().__init__(options, source)
        self._axis = options.axis
        self._line_axis = _line_axis(options.axis)
        self._unit_ned = _line_unit_ned(options.axis, options.line_bearing_deg)
        self._use_message_stamp = bool(options.stamp_signal)
        self._partial: dict[int, _Partial] = {}
        self._last_transfer_id: dict[tuple[int, int], int] = {}
        self._attitude: dict[int, Dcm] = {}  # latest Solution by source node
        self._noted_level = False
        self._velocity = "gps_velocity" in options.aid
        self._position = "gps" in options.aid
        self._last_imu_ns: dict[int, int] = {}  # previous RawIMU stamp by node (span_s)
        self._noted_float16 = False
        # emulator side
        self._tx_node_id = options.node_id or EMULATOR_NODE_ID
        self._tx_transfer_id: dict[int, int] = {}

    # -- decode -----------------------------------------------------------------
    def decode_frame(self, msg: can.Message, arrival_ns: int) -> CodecOutput:
        if not msg.is_extended_id:
            return self.ignore("standard_id")
        can_id = msg.arbitration_id
        if can_id & 0x80:
            return self.ignore("service")
        node = can_id & 0x7F
        if node == 0:
            return self.ignore("anonymous")
        dtid = (can_id >> 8) & 0xFFFF
        if dtid not in _TYPE_NAMES:
            return self.ignore(f"dtid_{dtid}")
        if self.options.node_id and node != self.options.node_id:
            return self.ignore(f"node_{node}")
        data = bytes(msg.data)
        if not data:
            raise DecodeError(
                f"DroneCAN frame 0x{can_id:08x} without a tail byte", reason="empty_frame"
            )
        frame = Frame(can_id, data, canfd=bool(msg.is_fd))
        tail = data[-1]
        start, end, toggle, transfer_id = tail & 0x80, tail & 0x40, tail & 0x20, tail & 0x1F
        pending = self._partial.get(can_id)
        if start:
            if pending is not None and not pending.failed:
                # the previous transfer never ended: this one replaces it, the old one is
                # counted; a new transfer whole in this one frame (CAN FD) still gives samples
                why = (
                    f"{_TYPE_NAMES[dtid]} transfer {pending.transfer_id} from node {node} "
                    f"truncated after {len(pending.frames)} frames"
                )
                out = self._begin(can_id, frame, transfer_id, arrival_ns, end, toggle)
                if out:
                    self.reject_beside("truncated_transfer")
                    return out
                raise DecodeError(why, reason="truncated_transfer")
            self._partial.pop(can_id, None)
            return self._begin(can_id, frame, transfer_id, arrival_ns, end, toggle)
        if pending is None:
            if not end:  # the rest of this transfer is counted with this frame
                self._partial[can_id] = _Partial(transfer_id, arrival_ns, [], failed=True)
            raise DecodeError(
                f"{_TYPE_NAMES[dtid]} frame from node {node} without its transfer's first frame",
                reason="missing_start",
            )
        if transfer_id != pending.transfer_id:
            raise DecodeError(
                f"{_TYPE_NAMES[dtid]} frame with transfer id {transfer_id} inside transfer "
                f"{pending.transfer_id} from node {node}",
                reason="transfer_id",
            )
        if pending.failed:
            self.counters["discarded_frames"] += 1
            if end:
                del self._partial[can_id]
            return []
        if toggle != pending.next_toggle:
            pending.failed = True
            self.counters["discarded_frames"] += len(pending.frames)
            if end:
                del self._partial[can_id]
            raise DecodeError(
                f"{_TYPE_NAMES[dtid]} transfer {transfer_id} from node {node}: toggle bit wrong "
                f"on frame {len(pending.frames)}",
                reason="toggle",
            )
        pending.frames.append(frame)
        if not end:
            if len(pending.frames) >= MAX_TRANSFER_FRAMES:
                pending.failed = True
                raise DecodeError(
                    f"{_TYPE_NAMES[dtid]} transfer {transfer_id} from node {node} longer than "
                    f"{MAX_TRANSFER_FRAMES} frames",
                    reason="transfer_too_long",
                )
            return []
        del self._partial[can_id]
        return self._complete(pending.frames, dtid, node, transfer_id, pending.arrival_ns)

    def _begin(
        self, can_id: int, frame: Frame, transfer_id: int, arrival_ns: int, end: int, toggle: int
    ) -> CodecOutput:
        dtid, node = (can_id >> 8) & 0xFFFF, can_id & 0x7F
        if toggle:
            if not end:  # swallow the rest of this transfer
                self._partial[can_id] = _Partial(transfer_id, arrival_ns, [frame], failed=True)
            raise DecodeError(
                f"{_TYPE_NAMES[dtid]} transfer {transfer_id} from node {node}: toggle bit set "
                "on its first frame",
                reason="toggle",
            )
        if end:
            return self._complete([frame], dtid, node, transfer_id, arrival_ns)
        self._partial[can_id] = _Partial(transfer_id, arrival_ns, [frame])
        return []

    def _complete(
        self, frames: list[Frame], dtid: int, node: int, transfer_id: int, arrival_ns: int
    ) -> CodecOutput:
        name = _TYPE_NAMES[dtid]
        transfer = Transfer()
        try:
            transfer.from_frames(frames)
        except TransferError as exc:
            reason = "crc" if "CRC" in str(exc) else "malformed_transfer"
            raise DecodeError(f"{name} from node {node}: {exc}", reason=reason) from exc
        except Exception as exc:  # the DSDL unpacker on a payload too short for its type
            raise DecodeError(
                f"{name} from node {node}: payload does not decode ({type(exc).__name__}: {exc})",
                reason="malformed_transfer",
            ) from exc
        self._count_gap(dtid, node, transfer_id)
        self.counters[f"messages.{name}"] += 1
        payload = transfer.payload
        if dtid == RAW_IMU_DTID:
            return [self._accel(payload, node, arrival_ns)]
        if dtid == FIX2_DTID:
            out: CodecOutput = [self._fix(payload, node, arrival_ns)] if self._position else []
            if self._velocity:
                out.append(self._fix_velocity(payload, node, arrival_ns))
            return out
        self._solution(payload, node)
        return []

    def _count_gap(self, dtid: int, node: int, transfer_id: int) -> None:
        key = (dtid, node)
        last = self._last_transfer_id.get(key)
        self._last_transfer_id[key] = transfer_id
        gap = 0 if last is None or transfer_id == last else (transfer_id - last - 1) % 32
        if gap:
            self.counters["lost_transfers"] += gap
            self.missed = gap

    def _stamp_ns(self, payload: Any, name: str, arrival_ns: int) -> int:
        if not self._use_message_stamp:
            return arrival_ns
        usec = int(payload.timestamp.usec)
        if usec == 0:
            raise DecodeError(
                f"{name} without a timestamp (0: not synchronised)", reason="no_timestamp"
            )
        return usec * 1000

    def _accel(self, payload: Any, node: int, arrival_ns: int) -> AccelSample:
        stamp_ns = self._stamp_ns(payload, "RawIMU", arrival_ns)
        interval_s = float(payload.integration_interval)
        f_body: Vec3
        if interval_s > 0.0 and math.isfinite(interval_s):
            ix, iy, iz = (float(v) for v in payload.accelerometer_integral)
            f_body = (ix / interval_s, iy / interval_s, iz / interval_s)
        else:
            fx, fy, fz = (float(v) for v in payload.accelerometer_latest)
            f_body = (fx, fy, fz)
            if not self._noted_float16:
                self._noted_float16 = True
                q = float16_step(max(abs(fx), abs(fy), abs(fz), G_MPS2))
                self.events.append(
                    f"{self.source}: RawIMU acceleration is float16 (accelerometer_latest): steps "
                    f"of {q * 1e3:.2f} mm/s² near 1 g, quantisation noise σ = q/√12 = "
                    f"{q / math.sqrt(12) * 1e3:.2f} mm/s² per sample"
                )
        if not all(math.isfinite(v) and abs(v) < _FLOAT16_MAX for v in f_body):
            raise DecodeError(f"RawIMU acceleration {f_body} not finite", reason="out_of_range")
        c_bn = self._attitude.get(node) if self.options.attitude == "auto" else None
        if c_bn is None:
            c_bn = LEVEL
            if not self._noted_level:
                self._noted_level = True
                why = (
                    'attitude = "level"'
                    if self.options.attitude == "level"
                    else "no uavcan.equipment.ahrs.Solution from the node yet"
                )
                self.events.append(
                    f"{self.source}: RawIMU mapped to {self._axis} with the vehicle taken as "
                    f"level ({why})"
                )
        accel = kinematic_accel_mps2(f_body, c_bn, self._axis, self.options.line_bearing_deg)
        previous = self._last_imu_ns.get(node)
        self._last_imu_ns[node] = stamp_ns
        span_s = 0.0
        if (
            interval_s > 0.0
            and previous is not None
            and stamp_ns > previous
            and interval_s < _SPAN_SHORT * (stamp_ns - previous) * 1e-9
        ):
            span_s = interval_s  # one short average of a longer interval
        return AccelSample(stamp_ns, accel, self.source, span_s)

    def _fix(self, payload: Any, node: int, arrival_ns: int) -> PositionFix:
        stamp_ns = self._stamp_ns(payload, "Fix2", arrival_ns)
        vertical = self._line_axis in ("up", "down")
        status = int(payload.status)
        if status < (_STATUS_3D_FIX if vertical else _STATUS_2D_FIX):
            raise DecodeError(
                f"Fix2 from node {node} has status {status}: no {'3D' if vertical else '2D'} fix",
                reason="no_fix",
            )
        lat = int(payload.latitude_deg_1e8) * 1e-8
        lon = int(payload.longitude_deg_1e8) * 1e-8
        alt_m = int(payload.height_msl_mm) * 1e-3
        position = line_position_m(
            lat,
            lon,
            alt_m,
            self._line_axis,
            self.options.line_origin,
            self.options.line_bearing_deg,
        )
        cov = [float(v) for v in payload.covariance]
        if not cov:
            return PositionFix(stamp_ns, position, self.options.position_std_m, self.source)
        block = _symmetric_3x3(cov)
        if block is None:
            raise DecodeError(
                f"Fix2 covariance of {len(cov)} elements (expected 0, 1, 6, 21 or 36)",
                reason="bad_covariance",
            )
        u = self._unit_ned
        var = sum(u[i] * block[i][j] * u[j] for i in range(3) for j in range(3))
        if not (var > 0.0 and math.isfinite(var)):
            raise DecodeError(
                f"Fix2 position variance {var} along {self._axis}", reason="bad_covariance"
            )
        return PositionFix(stamp_ns, position, math.sqrt(var), self.source)

    def _fix_velocity(self, payload: Any, node: int, arrival_ns: int) -> VelocityFix:
        stamp_ns = self._stamp_ns(payload, "Fix2", arrival_ns)
        if int(payload.status) < _STATUS_3D_FIX:
            raise DecodeError(
                f"Fix2 from node {node} has status {int(payload.status)}: no 3D fix",
                reason="no_fix",
            )
        v_down = float(payload.ned_velocity[2])
        if not (math.isfinite(v_down) and abs(v_down) < 1e3):
            raise DecodeError(f"Fix2 vertical velocity {v_down} m/s", reason="out_of_range")
        cov = [float(v) for v in payload.covariance]
        std = self.options.velocity_std_mps
        if cov:
            block = _symmetric_3x3(cov, 3)
            if block is None:
                raise DecodeError(
                    f"Fix2 covariance of {len(cov)} elements (expected 0, 1, 6, 21 or 36)",
                    reason="bad_covariance",
                )
            var = block[2][2]
            if not (var > 0.0 and math.isfinite(var)):
                raise DecodeError(f"Fix2 velocity variance {var} (down)", reason="bad_covariance")
            std = math.sqrt(var)
        velocity = -v_down if self._line_axis == "up" else v_down
        return VelocityFix(stamp_ns, velocity, std, self.source)

    def _solution(self, payload: Any, node: int) -> None:
        x, y, z, w = (float(v) for v in payload.orientation_xyzw)
        try:
            self._attitude[node] = dcm_from_quaternion(w, x, y, z)
        except ValueError as exc:
            raise DecodeError(f"Solution from node {node}: {exc}", reason="bad_attitude") from exc

    # -- encode (emulator) ------------------------------------------------------
    def encode(self, sample: AccelSample | PositionFix | Truth) -> list[can.Message]:
        """RawIMU for an :class:`AccelSample`, Fix2 for a :class:`PositionFix`, nothing for truth.

        The vehicle is level: the body specific force is the one that maps
        back to ``accel_mps2`` on ``axis`` (``f = a·u − g``). RawIMU carries
        point samples only (``integration_interval = 0``, float16, as many IMU
        nodes send); Fix2 a 3D fix with ``height_msl_mm = height_ellipsoid_mm``
        and the diagonal covariance ``σ²`` on every position axis. Both
        carry ``timestamp = stamp`` (µs); the frames' ``timestamp`` is the
        stamp in seconds (what a log writer records).
        """
        if isinstance(sample, AccelSample):
            payload = self._raw_imu(sample)
            dtid = RAW_IMU_DTID
        elif isinstance(sample, PositionFix):
            payload = self._fix2(sample)
            dtid = FIX2_DTID
        else:
            return []
        transfer_id = self._tx_transfer_id.get(dtid, 0)
        self._tx_transfer_id[dtid] = (transfer_id + 1) % 32
        transfer = Transfer(
            transfer_id=transfer_id,
            source_node_id=self._tx_node_id,
            payload=payload,
            transfer_priority=_PRIORITY,
        )
        stamp_s = sample.stamp_ns / 1e9
        return [
            can.Message(
                timestamp=stamp_s,
                arbitration_id=frame.message_id,
                is_extended_id=True,
                data=bytes(frame.bytes),
            )
            for frame in transfer.to_frames()
        ]

    def _raw_imu(self, sample: AccelSample) -> Any:
        a = sample.accel_mps2
        index = body_axis_index(self._axis)
        u: Vec3 = (
            axis_unit_ned(self._axis, self.options.line_bearing_deg)
            if index is None
            else (
                1.0 if index == 0 else 0.0,
                1.0 if index == 1 else 0.0,
                1.0 if index == 2 else 0.0,
            )
        )
        f_body = [a * u[0], a * u[1], a * u[2] - G_MPS2]
        msg = _RawImu()
        msg.timestamp.usec = sample.stamp_ns // 1000
        msg.integration_interval = 0.0
        msg.accelerometer_latest = f_body
        return msg

    def _fix2(self, sample: PositionFix) -> Any:
        lat0, lon0 = self.options.line_origin
        lat, lon, alt_m = lat0, lon0, 0.0
        p = sample.position_m
        if self._line_axis == "up":
            alt_m = p
        elif self._line_axis == "down":
            alt_m = -p
        else:
            un, ue, _ = self._unit_ned
            lat, lon = geodetic_from_ned_deg(p * un, p * ue, lat0, lon0)
        msg = _Fix2()
        msg.timestamp.usec = sample.stamp_ns // 1000
        msg.latitude_deg_1e8 = round(lat * 1e8)
        msg.longitude_deg_1e8 = round(lon * 1e8)
        msg.height_msl_mm = msg.height_ellipsoid_mm = round(alt_m * 1e3)
        msg.status = _STATUS_3D_FIX
        msg.sats_used = 12
        var = sample.std_m * sample.std_m
        msg.covariance = [var, var, var, 0.01, 0.01, 0.01]
        return msg
