"""navkf's records as ROS 2 messages: hashes against ROS 2's own, CDR decoded by rosbags.

RIHS01 oracle: the hashes that ROS 2's type-description generator wrote into
the C sources it generates for these packages (``rosidl_generator_c``'s
``*__description.c`` / ``*__struct.h``, ``..._get_type_hash``), as found in
public ROS 2 workspaces that check their build folder in; the ROS 2 repositories
themselves (common_interfaces) hold only the ``.msg`` files, and the ``.json``
type descriptions are build products we could not find published. No ROS 2
installation exists here to compute them afresh.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from navkf.core.samples import AccelSample, Estimate, PositionFix, Status
from navkf.errors import DecodeError
from navkf.ros2 import messages

ROSIDL_HASHES = {
    # diagnostic_msgs/msg/detail/diagnostic_array__description.c
    "diagnostic_msgs/msg/DiagnosticArray": (
        "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"
    ),
    # nav_msgs__msg__Odometry__EXPECTED_HASH in a dependent package's description.c
    "nav_msgs/msg/Odometry": (
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    ),
    # geometry_msgs__msg__Vector3Stamped__EXPECTED_HASH (moveit_msgs' GripperTranslation)
    "geometry_msgs/msg/Vector3Stamped": (
        "RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a"
    ),
}
TS = get_typestore(Stores.ROS2_JAZZY)  # an independent store: Jazzy's definitions
ESTIMATE = Estimate(1_766_500_000_123_456_789, 41, 12.5, -0.75, 0.031, 2.25, 0.125, 0.004, "ok")


@pytest.mark.parametrize("msgtype", sorted(ROSIDL_HASHES))
def test_rihs01_hashes_are_ros2s(msgtype: str) -> None:
    assert messages.type_hash(msgtype) == ROSIDL_HASHES[msgtype]
    assert TS.hash_rihs01(msgtype) == ROSIDL_HASHES[msgtype]


def test_dds_type_names() -> None:
    assert messages.dds_type_name("nav_msgs/msg/Odometry") == "nav_msgs::msg::dds_::Odometry_"
    assert messages.dds_type_name("diagnostic_msgs/msg/DiagnosticArray") == (
        "diagnostic_msgs::msg::dds_::DiagnosticArray_"
    )


def builder() -> messages.MessageBuilder:
    return messages.MessageBuilder("map", "base_link", "t1")


def test_odometry_cdr_decodes_to_the_estimate() -> None:
    data = builder().odometry_cdr(ESTIMATE)
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
    msg = TS.deserialize_cdr(data, "nav_msgs/msg/Odometry")
    assert msg.header.stamp.sec == 1_766_500_000
    assert msg.header.stamp.nanosec == 123_456_789
    assert (msg.header.frame_id, msg.child_frame_id) == ("map", "base_link")
    p = msg.pose.pose
    assert (p.position.x, p.position.y, p.position.z) == (12.5, 0.0, 0.0)
    assert (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) == (0, 0, 0, 1)
    assert msg.twist.twist.linear.x == -0.75
    assert msg.twist.twist.angular.x == 0.0
    pose_cov = msg.pose.covariance.reshape(6, 6)
    twist_cov = msg.twist.covariance.reshape(6, 6)
    assert pose_cov[0, 0] == 2.25**2
    assert twist_cov[0, 0] == 0.125**2
    for cov in (pose_cov, twist_cov):
        assert np.all(np.diag(cov)[1:] == messages.UNKNOWN_VARIANCE)
        assert np.count_nonzero(cov - np.diag(np.diag(cov))) == 0  # nothing off the diagonal


LAST_NS = (2**31 - 1) * 1_000_000_000 + 999_999_999  # 2038-01-19T03:14:07.999999999Z
FIRST_NS = -(2**31) * 1_000_000_000


@pytest.mark.parametrize(
    ("stamp_ns", "sec", "nanosec"),
    [(LAST_NS, 2**31 - 1, 999_999_999), (FIRST_NS, -(2**31), 0), (-1, -1, 999_999_999)],
    ids=["last", "first", "just-before-the-epoch"],
)
def test_every_message_takes_the_stamps_of_a_ros_time(
    stamp_ns: int, sec: int, nanosec: int
) -> None:
    b = builder()
    at = ESTIMATE._replace(stamp_ns=stamp_ns)
    decoded = [
        TS.deserialize_cdr(b.odometry_cdr(at), "nav_msgs/msg/Odometry"),
        TS.deserialize_cdr(b.accel_bias_cdr(at), "geometry_msgs/msg/Vector3Stamped"),
        TS.deserialize_cdr(
            b.diagnostics_cdr(Status(stamp_ns, "ok"), "/navkf"),
            "diagnostic_msgs/msg/DiagnosticArray",
        ),
    ]
    for msg in decoded:
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)


@pytest.mark.parametrize("stamp_ns", [LAST_NS + 1, FIRST_NS - 1], ids=["after-2038", "before"])
def test_a_stamp_past_a_ros_times_int32_seconds_is_a_value_error(stamp_ns: int) -> None:
    b = builder()
    at = ESTIMATE._replace(stamp_ns=stamp_ns)
    builds = [
        lambda: b.odometry_cdr(at),
        lambda: b.accel_bias_cdr(at),
        lambda: b.diagnostics_cdr(Status(stamp_ns, "ok"), "/navkf"),
        lambda: b.imu(AccelSample(stamp_ns, 0.1)),
        lambda: b.point(PositionFix(stamp_ns, 1.0, 0.5)),
    ]
    for build in builds:
        with pytest.raises(ValueError, match=r"out of a ROS Time's int32 seconds"):
            build()


def test_builder_reuse_leaves_nothing_of_the_previous_estimate() -> None:
    b = builder()
    b.odometry_cdr(ESTIMATE)
    later = ESTIMATE._replace(stamp_ns=5, position_m=-3.0, position_std_m=0.5)
    msg = TS.deserialize_cdr(b.odometry_cdr(later), "nav_msgs/msg/Odometry")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 5)
    assert msg.pose.pose.position.x == -3.0
    assert msg.pose.covariance[0] == 0.25


def test_accel_bias_is_in_the_body_frame() -> None:
    msg = TS.deserialize_cdr(builder().accel_bias_cdr(ESTIMATE), "geometry_msgs/msg/Vector3Stamped")
    assert msg.header.frame_id == "base_link"
    assert (msg.vector.x, msg.vector.y, msg.vector.z) == (0.031, 0.0, 0.0)
    assert msg.header.stamp.nanosec == 123_456_789


@pytest.mark.parametrize(
    ("word", "level"),
    [("ok", 0), ("degraded", 1), ("dead_reckoning", 1), ("initializing", 1), ("invalid", 2)],
)
def test_diagnostics_level_follows_the_status_word(word: str, level: int) -> None:
    status = Status(
        2_000_000_001,
        word,
        {"accel_in": 100, "aid_rejected_gate": 2},
        0.25,
        0.01,
        None,
        {"sim": {"rate_hz": 100.0}},
        ["source sim ended"],
    )
    data = builder().diagnostics_cdr(status, "/t1/navkf")
    msg = TS.deserialize_cdr(data, "diagnostic_msgs/msg/DiagnosticArray")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 1)
    (entry,) = msg.status
    assert entry.level == level
    assert (entry.name, entry.hardware_id) == ("/t1/navkf", "t1")
    assert entry.message == f"{word}: source sim ended"
    values = {kv.key: kv.value for kv in entry.values}
    assert values["accel_in"] == "100"
    assert values["aid_rejected_gate"] == "2"
    assert float(values["aid_age_s"]) == 0.25
    assert values["nis_mean"] == ""
    assert float(values["source.sim.rate_hz"]) == 100.0


def test_imu_fills_only_the_known_axis() -> None:
    msg = builder().imu(AccelSample(1_000_000_000, -9.5, "sim"))
    data = messages.encode(msg, messages.IMU_TYPE)
    imu = TS.deserialize_cdr(data, "sensor_msgs/msg/Imu")
    assert imu.header.frame_id == "base_link"
    assert (imu.linear_acceleration.x, imu.linear_acceleration.y) == (-9.5, 0.0)
    assert imu.orientation_covariance[0] == -1.0  # ROS: "not provided"
    assert imu.angular_velocity_covariance[0] == -1.0
    cov = imu.linear_acceleration_covariance.reshape(3, 3)
    assert cov[0, 0] == 0.0
    assert cov[1, 1] == cov[2, 2] == messages.UNKNOWN_VARIANCE


def test_point_holds_the_aid() -> None:
    msg = builder().point(PositionFix(3_000_000_000, 101.5, 2.5, "sim"))
    point = TS.deserialize_cdr(messages.encode(msg, messages.POINT_TYPE), messages.POINT_TYPE)
    assert point.header.frame_id == "map"
    assert (point.point.x, point.header.stamp.sec) == (101.5, 3)


def test_decode_refuses_garbage_with_a_decode_error() -> None:
    with pytest.raises(DecodeError):
        messages.decode(b"\x00\x01\x00\x00\x01", "nav_msgs/msg/Odometry")
    with pytest.raises(DecodeError):
        messages.decode(b"", "no_msgs/msg/Nothing")


def test_to_plain_is_json_ready() -> None:
    plain = messages.to_plain(builder().odometry(ESTIMATE))
    assert plain["pose"]["pose"]["position"]["x"] == 12.5
    assert len(plain["pose"]["covariance"]) == 36
    assert plain["header"]["frame_id"] == "map"
    assert math.isclose(plain["twist"]["covariance"][0], 0.125**2)


def test_to_plain_writes_nan_as_null_and_leaves_out_constants() -> None:
    initializing = ESTIMATE._replace(position_m=math.nan, velocity_std_mps=math.inf)
    plain = messages.to_plain(builder().odometry(initializing))
    assert plain["pose"]["pose"]["position"]["x"] is None
    assert plain["twist"]["covariance"][0] is None
    assert plain["twist"]["covariance"][7] == messages.UNKNOWN_VARIANCE
    status = Status(0, "ok", {}, None, None, None, {}, [])
    (entry,) = messages.to_plain(builder().diagnostics(status, "/n"))["status"]
    assert set(entry) == {"level", "name", "message", "hardware_id", "values"}  # no OK/WARN...
