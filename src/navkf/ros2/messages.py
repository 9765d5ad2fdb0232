"""navkf's records as standard ROS 2 messages: types, RIHS01 hashes, CDR (via ``rosbags``).

The message definitions, their CDR (little-endian, with the 4-byte encapsulation
header) and their RIHS01 type hashes all come from ``rosbags``' typestore of ROS 2
Kilted (the six types used here have the same definitions and hashes from Humble
to Lyrical). Nothing of CDR is written by hand.

The mapping (``docs/ros2.md``):

* navkf's line is the **x axis** of the frames: an :class:`Estimate` becomes a
  ``nav_msgs/msg/Odometry`` with ``pose.pose.position.x`` = ``position_m``,
  ``twist.twist.linear.x`` = ``velocity_mps``, the identity orientation, and in
  the 6×6 row-major covariances (x, y, z, rot x, rot y, rot z) element 0 =
  ``position_std_m²`` / ``velocity_std_mps²``; every component navkf does not
  estimate gets the variance :data:`UNKNOWN_VARIANCE` (the "large value"
  convention of ROS odometry consumers such as robot_localization; −1 is
  reserved by ROS for ``sensor_msgs`` "not provided" and is used there);
* the accelerometer bias becomes a ``geometry_msgs/msg/Vector3Stamped``
  (``vector.x``), in the body frame (``child_frame_id``): a bias belongs to the sensor;
* a :class:`Status` becomes a ``diagnostic_msgs/msg/DiagnosticArray`` with one
  ``DiagnosticStatus``: level OK for ``ok``, WARN for ``degraded``,
  ``dead_reckoning`` and ``initializing``, ERROR for ``invalid``; its counters,
  ages, NIS and per-source rates as key/values;
* inputs (bags only): an :class:`AccelSample` becomes a ``sensor_msgs/msg/Imu``
  with ``linear_acceleration.x`` only (orientation and angular velocity
  "not provided": covariance element 0 = −1), a :class:`PositionFix` a
  ``geometry_msgs/msg/PointStamped`` (``point.x``).

``header.stamp`` is the sample's ``stamp_ns`` (sensor time) split into
``sec``/``nanosec``.
"""

from __future__ import annotations

import dataclasses
import math
from functools import cache
from typing import Any, Final

import numpy as np
from rosbags.typesys import Stores, get_typestore

from navkf.core.samples import AccelSample, Estimate, PositionFix, Status
from navkf.errors import DecodeError

__all__ = [
    "ACCEL_BIAS_TYPE",
    "DIAGNOSTICS_TYPE",
    "IMU_TYPE",
    "LEVEL_OF_STATUS",
    "MESSAGE_TYPES",
    "NOT_PROVIDED",
    "ODOMETRY_TYPE",
    "POINT_TYPE",
    "UNKNOWN_VARIANCE",
    "MessageBuilder",
    "dds_type_name",
    "decode",
    "definition",
    "diagnostic_values",
    "encode",
    "to_plain",
    "type_hash",
    "typestore",
]


@cache
def typestore() -> Any:
    """``rosbags``' ROS 2 Kilted typestore, built on first use (0.2 s: not at import)."""
    return get_typestore(Stores.ROS2_KILTED)


class _Types:
    """``_T["nav_msgs/msg/Odometry"]``: the message classes of :func:`typestore`."""

    def __getitem__(self, msgtype: str) -> Any:
        return typestore().types[msgtype]

    def __contains__(self, msgtype: str) -> bool:
        return msgtype in typestore().types


_T: Final = _Types()

ODOMETRY_TYPE: Final = "nav_msgs/msg/Odometry"
ACCEL_BIAS_TYPE: Final = "geometry_msgs/msg/Vector3Stamped"
DIAGNOSTICS_TYPE: Final = "diagnostic_msgs/msg/DiagnosticArray"
IMU_TYPE: Final = "sensor_msgs/msg/Imu"
POINT_TYPE: Final = "geometry_msgs/msg/PointStamped"
MESSAGE_TYPES: tuple[str, ...] = (
    ODOMETRY_TYPE,
    ACCEL_BIAS_TYPE,
    DIAGNOSTICS_TYPE,
    IMU_TYPE,
    POINT_TYPE,
)

UNKNOWN_VARIANCE: Final = 1e9
"""Variance of a pose/twist component navkf does not estimate (m², rad², (m/s)², (rad/s)²)."""
NOT_PROVIDED: Final = -1.0
"""``sensor_msgs/msg/Imu``: covariance element 0 = −1 means "this field is not provided"."""

# DiagnosticStatus levels (diagnostic_msgs/msg/DiagnosticStatus: OK 0, WARN 1, ERROR 2)
LEVEL_OF_STATUS: dict[str, int] = {
    "ok": 0,
    "degraded": 1,
    "dead_reckoning": 1,
    "initializing": 1,
    "invalid": 2,
}
_NS: Final = 1_000_000_000


def dds_type_name(msgtype: str) -> str:
    """``nav_msgs/msg/Odometry`` → ``nav_msgs::msg::dds_::Odometry_`` (the name on the wire)."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


@cache
def type_hash(msgtype: str) -> str:
    """The RIHS01 type hash (REP-2016), ``RIHS01_<64 hex digits>``."""
    value: str = typestore().hash_rihs01(msgtype)
    return value


@cache
def definition(msgtype: str) -> str:
    """The concatenated ``.msg`` definition rosbag2 stores as a ``ros2msg`` schema."""
    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return str(text)


def encode(message: Any, msgtype: str) -> bytes:
    """CDR little-endian (encapsulation header ``00 01 00 00`` first)."""
    return bytes(typestore().serialize_cdr(message, msgtype))


def decode(data: bytes | memoryview, msgtype: str) -> Any:
    """A CDR payload as a ``rosbags`` message object; :class:`DecodeError` if it is not one."""
    if msgtype not in _T:
        raise DecodeError(f"unknown ROS 2 message type {msgtype!r}", reason="unknown_topic")
    try:
        return typestore().deserialize_cdr(data, msgtype)
    except Exception as exc:  # rosbags raises struct/index/unicode errors on bad input
        raise DecodeError(
            f"{msgtype}: {len(data)} bytes do not decode as CDR: {type(exc).__name__}: {exc}",
            reason="bad_field",
        ) from exc


def to_plain(message: Any) -> Any:
    """A ``rosbags`` message as plain JSON values: dicts, lists, numbers, strings.

    Non-finite floats become ``None`` (JSON ``null``), as in navkf's own wire form.
    """
    if isinstance(message, np.ndarray):
        return [to_plain(item) for item in message.tolist()]
    if isinstance(message, float):
        return message if math.isfinite(message) else None
    if dataclasses.is_dataclass(message) and not isinstance(message, type):
        # rosbags declares constants and __msgtype__ as ClassVar strings that dataclasses
        # lists among the fields: they are the type's, not the message's
        return {
            f.name: to_plain(getattr(message, f.name))
            for f in dataclasses.fields(message)
            if not str(f.type).startswith("ClassVar")
        }
    if isinstance(message, list | tuple):
        return [to_plain(item) for item in message]
    return message


_SEC_MIN, _SEC_MAX = -(2**31), 2**31 - 1  # builtin_interfaces/Time.sec is an int32


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a ROS ``Time``; ValueError past its int32 seconds (2038)."""
    sec = stamp_ns // _NS
    if not _SEC_MIN <= sec <= _SEC_MAX:
        raise ValueError(f"stamp {stamp_ns} ns is out of a ROS Time's int32 seconds")
    return sec, stamp_ns - sec * _NS


def _time(stamp_ns: int) -> Any:
    sec, nanosec = split_stamp(stamp_ns)
    return _T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(stamp_ns: int, frame_id: str) -> Any:
    return _T["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id=frame_id)


def _vector(x: float = 0.0) -> Any:
    return _T["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0)


def _covariance(first: float, unknown: float, size: int = 6) -> np.ndarray[Any, Any]:
    """Diagonal ``size``×``size`` (row-major, flat): ``first`` at [0], ``unknown`` elsewhere."""
    cov = np.zeros(size * size, dtype=np.float64)
    cov[:: size + 1] = unknown
    cov[0] = first
    return cov


def diagnostic_values(status: Status) -> list[tuple[str, str]]:
    """The key/values of a status' DiagnosticStatus: counters, ages, NIS, per-source figures."""
    values = [(name, str(value)) for name, value in sorted(status.counters.items())]
    for name, value in (
        ("aid_age_s", status.aid_age_s),
        ("accel_age_s", status.accel_age_s),
        ("nis_mean", status.nis_mean),
    ):
        values.append((name, "" if value is None else repr(float(value))))
    for source, figures in sorted(status.sources.items()):
        for key, value in sorted(figures.items()):
            values.append((f"source.{source}.{key}", str(value)))
    return values


class MessageBuilder:
    """Builds the ROS 2 messages of navkf's records (one set of mutable messages, reused).

    Used from one thread at a time (the daemon's estimation loop, a bag writer):
    each ``*_cdr`` call fills the same message objects and serializes them, so
    nothing is allocated per estimate beyond what ``rosbags`` needs.
    """

    def __init__(self, frame_id: str, child_frame_id: str, hardware_id: str) -> None:
        self.frame_id = frame_id
        self.child_frame_id = child_frame_id
        self.hardware_id = hardware_id
        point = _T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0)
        orientation = _T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        self._odometry: Any = _T[ODOMETRY_TYPE](
            header=_header(0, frame_id),
            child_frame_id=child_frame_id,
            pose=_T["geometry_msgs/msg/PoseWithCovariance"](
                pose=_T["geometry_msgs/msg/Pose"](position=point, orientation=orientation),
                covariance=_covariance(0.0, UNKNOWN_VARIANCE),
            ),
            twist=_T["geometry_msgs/msg/TwistWithCovariance"](
                twist=_T["geometry_msgs/msg/Twist"](linear=_vector(), angular=_vector()),
                covariance=_covariance(0.0, UNKNOWN_VARIANCE),
            ),
        )
        self._bias: Any = _T[ACCEL_BIAS_TYPE](header=_header(0, child_frame_id), vector=_vector())

    def odometry(self, estimate: Estimate) -> Any:
        msg = self._odometry
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = split_stamp(int(estimate.stamp_ns))
        msg.pose.pose.position.x = float(estimate.position_m)
        msg.pose.covariance[0] = float(estimate.position_std_m) ** 2
        msg.twist.twist.linear.x = float(estimate.velocity_mps)
        msg.twist.covariance[0] = float(estimate.velocity_std_mps) ** 2
        return msg

    def odometry_cdr(self, estimate: Estimate) -> bytes:
        return encode(self.odometry(estimate), ODOMETRY_TYPE)

    def accel_bias(self, estimate: Estimate) -> Any:
        msg = self._bias
        stamp = msg.header.stamp
        stamp.sec, stamp.nanosec = split_stamp(int(estimate.stamp_ns))
        msg.vector.x = float(estimate.accel_bias_mps2)
        return msg

    def accel_bias_cdr(self, estimate: Estimate) -> bytes:
        return encode(self.accel_bias(estimate), ACCEL_BIAS_TYPE)

    def diagnostics(self, status: Status, name: str) -> Any:
        """One DiagnosticStatus named ``name`` (e.g. the node's fully qualified name)."""
        key_value = _T["diagnostic_msgs/msg/KeyValue"]
        message = status.status
        if status.events:
            message += ": " + "; ".join(status.events)
        entry = _T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=LEVEL_OF_STATUS.get(status.status, 2),
            name=name,
            message=message,
            hardware_id=self.hardware_id,
            values=[key_value(key=k, value=v) for k, v in diagnostic_values(status)],
        )
        return _T[DIAGNOSTICS_TYPE](header=_header(status.stamp_ns, self.frame_id), status=[entry])

    def diagnostics_cdr(self, status: Status, name: str) -> bytes:
        return encode(self.diagnostics(status, name), DIAGNOSTICS_TYPE)

    def imu(self, sample: AccelSample) -> Any:
        not_provided = _covariance(NOT_PROVIDED, 0.0, 3)
        return _T[IMU_TYPE](
            header=_header(int(sample.stamp_ns), self.child_frame_id),
            orientation=_T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=not_provided,
            angular_velocity=_vector(),
            angular_velocity_covariance=not_provided.copy(),
            linear_acceleration=_vector(float(sample.accel_mps2)),
            # the sample carries no variance: 0 on x ("not given"), the other axes unknown
            linear_acceleration_covariance=_covariance(0.0, UNKNOWN_VARIANCE, 3),
        )

    def point(self, fix: PositionFix) -> Any:
        return _T[POINT_TYPE](
            header=_header(int(fix.stamp_ns), self.frame_id),
            point=_T["geometry_msgs/msg/Point"](x=float(fix.position_m), y=0.0, z=0.0),
        )
