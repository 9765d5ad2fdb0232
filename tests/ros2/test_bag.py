"""ROS 2 bags written by ``--ros2``, read back with rosbags' AnyReader and the mcap reader.

Real files end to end: ``navkf sim`` writes a log, ``navkf replay --ros2-bag``
and ``navkf log convert --ros2`` write bags (subprocesses); every message is
decoded with ``rosbags.highlevel.AnyReader`` and compared with the navkf log's
own records. The layout is checked against what rosbag2's MCAP storage plugin
writes (``rosbag2_storage_mcap/src/mcap_storage.cpp``): profile ``ros2``,
``ros2msg`` schemas, ``cdr`` channels with ``offered_qos_profiles`` and
``topic_type_hash``, a ``rosbag2`` metadata record. No ``ros2 bag`` exists here.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from navkf.core import wire
from navkf.core.samples import AccelSample, Estimate, PositionFix, Status
from navkf.core.topics import ACCEL_TOPIC, ESTIMATE_TOPIC, POSITION_TOPIC, STATUS_TOPIC
from navkf.logs import LogReader
from navkf.ros2.messages import definition, type_hash
from tests.conftest import run_navkf

SIM_S = 12
TOPICS = {
    "/navkf/odometry": "nav_msgs/msg/Odometry",
    "/navkf/accel_bias": "geometry_msgs/msg/Vector3Stamped",
    "/navkf/status": "diagnostic_msgs/msg/DiagnosticArray",
    "/navkf/imu": "sensor_msgs/msg/Imu",
    "/navkf/position": "geometry_msgs/msg/PointStamped",
}


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the replay's navkf log, the bag written beside it by --ros2-bag)."""
    tmp = tmp_path_factory.mktemp("bag")
    sim = tmp / "sim.mcap"
    done = run_navkf("sim", "--duration", str(SIM_S), "--seed", "3", "-o", sim)
    assert done.returncode == 0, done.stderr
    out, bag = tmp / "replay.mcap", tmp / "out.mcap"
    done = run_navkf("replay", sim, "-o", out, "--ros2-bag", bag)
    assert done.returncode == 0, done.stderr
    assert f"ROS 2 bag {bag}" in done.stdout
    return out, bag


def same(a: float, b: float) -> bool:
    """Equal as floats, NaN equal to NaN (an initializing filter's first estimate)."""
    return a == b or (math.isnan(a) and math.isnan(b))


def navkf_records(path: Path) -> dict[str, list[tuple[int, object]]]:
    records: dict[str, list[tuple[int, object]]] = {}
    with LogReader(path) as reader:
        for topic, log_time, data in reader.iter_raw(
            [ACCEL_TOPIC, POSITION_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC]
        ):
            records.setdefault(topic, []).append((log_time, wire.decode(topic, data)))
    return records


def bag_messages(bag: Path) -> dict[str, list[tuple[int, object]]]:
    out: dict[str, list[tuple[int, object]]] = {}
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=typestore) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        for connection, timestamp, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)  # raises if one does not decode
            out.setdefault(connection.topic, []).append((timestamp, msg))
    return out


def test_every_message_decodes_to_the_logs_numbers(replayed: tuple[Path, Path]) -> None:
    log, bag = replayed
    records = navkf_records(log)
    msgs = bag_messages(bag)
    estimates = records[ESTIMATE_TOPIC]
    assert len(estimates) == SIM_S * 100 + 1
    assert len(msgs["/navkf/odometry"]) == len(msgs["/navkf/accel_bias"]) == len(estimates)
    for (log_time, est), (t_odo, odo), (t_bias, bias) in zip(
        estimates, msgs["/navkf/odometry"], msgs["/navkf/accel_bias"], strict=True
    ):
        assert isinstance(est, Estimate)
        assert t_odo == t_bias == log_time  # the bag's log time is navkf's
        stamp = odo.header.stamp  # type: ignore[attr-defined]
        assert stamp.sec * 1_000_000_000 + stamp.nanosec == est.stamp_ns
        assert same(odo.pose.pose.position.x, est.position_m)  # type: ignore[attr-defined]
        assert same(odo.twist.twist.linear.x, est.velocity_mps)  # type: ignore[attr-defined]
        assert same(odo.pose.covariance[0], est.position_std_m**2)  # type: ignore[attr-defined]
        assert same(odo.twist.covariance[0], est.velocity_std_mps**2)  # type: ignore[attr-defined]
        assert same(bias.vector.x, est.accel_bias_mps2)  # type: ignore[attr-defined]
    finite = [e for _, e in estimates if isinstance(e, Estimate) and math.isfinite(e.position_m)]
    assert len(finite) >= len(estimates) - 5  # the comparison above is mostly of numbers
    accels = records[ACCEL_TOPIC]
    assert len(msgs["/navkf/imu"]) == len(accels)
    for (log_time, sample), (t, imu) in zip(accels, msgs["/navkf/imu"], strict=True):
        assert isinstance(sample, AccelSample)
        assert t == log_time
        assert imu.linear_acceleration.x == sample.accel_mps2  # type: ignore[attr-defined]
    fixes = records[POSITION_TOPIC]
    assert len(msgs["/navkf/position"]) == len(fixes) == SIM_S + 1
    for (_, fix), (_, point) in zip(fixes, msgs["/navkf/position"], strict=True):
        assert isinstance(fix, PositionFix)
        assert point.point.x == fix.position_m  # type: ignore[attr-defined]
    statuses = records[STATUS_TOPIC]
    assert len(msgs["/navkf/status"]) == len(statuses) >= SIM_S
    for (_, status), (_, diag) in zip(statuses, msgs["/navkf/status"], strict=True):
        assert isinstance(status, Status)
        (entry,) = diag.status  # type: ignore[attr-defined]
        assert entry.message.split(":")[0] == status.status
        values = {kv.key: kv.value for kv in entry.values}
        assert int(values["estimates"]) == status.counters["estimates"]


def test_layout_is_rosbag2s_mcap(replayed: tuple[Path, Path]) -> None:
    _, bag = replayed
    with bag.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        sequences = {
            (msg.sequence, msg.log_time == msg.publish_time) for _, _, msg in reader.iter_messages()
        }
    assert header.profile == "ros2"
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == set(TOPICS.values())
    for name, schema in schemas.items():
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == definition(name)
    assert schemas["nav_msgs/msg/Odometry"].data.startswith(b"std_msgs/Header header\n")
    assert b"\nMSG: geometry_msgs/PoseWithCovariance\n" in schemas["nav_msgs/msg/Odometry"].data
    for channel in summary.channels.values():
        msgtype = TOPICS[channel.topic]
        assert channel.message_encoding == "cdr"
        assert schemas[msgtype].id == channel.schema_id
        assert channel.metadata["topic_type_hash"] == type_hash(msgtype)
        (qos,) = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert (qos["reliability"], qos["durability"], qos["history"], qos["depth"]) == (
            "reliable",
            "volatile",
            "keep_last",
            10,
        )
        assert qos["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert sequences == {(0, True)}  # as rosbag2 writes: sequence 0, publish = log time
    info = yaml.safe_load(metadata["rosbag2"]["serialized_metadata"])
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == [bag.name]
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
    }
    stats = summary.statistics
    assert stats is not None
    by_channel = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
    assert counts == by_channel
    assert info["message_count"] == stats.message_count == sum(counts.values())
    assert info["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
    assert info["duration"]["nanoseconds"] == stats.message_end_time - stats.message_start_time
    types = {
        t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]
    }
    assert types["/navkf/odometry"]["type_description_hash"] == type_hash("nav_msgs/msg/Odometry")
    assert types["/navkf/odometry"]["serialization_format"] == "cdr"


def test_log_convert_ros2_of_a_navkf_log_equals_the_replays_bag(
    replayed: tuple[Path, Path], tmp_path: Path
) -> None:
    log, bag = replayed
    again = tmp_path / "again.mcap"
    done = run_navkf("log", "convert", log, "-o", again, "--ros2")
    assert done.returncode == 0, done.stderr
    first, second = bag_messages(bag), bag_messages(again)
    assert {t: len(m) for t, m in first.items()} == {t: len(m) for t, m in second.items()}
    xs = [m.pose.pose.position.x for _, m in first["/navkf/odometry"]]  # type: ignore[attr-defined]
    again_xs = [m.pose.pose.position.x for _, m in second["/navkf/odometry"]]  # type: ignore[attr-defined]
    assert all(same(a, b) for a, b in zip(xs, again_xs, strict=True))
    refused = run_navkf("log", "convert", log, "-o", again, "--ros2")
    assert refused.returncode == 2
    assert "already exists" in refused.stderr


def test_log_convert_ros2_of_a_flight_log_holds_its_inputs(
    shared_data: Path, tmp_path: Path
) -> None:
    ulog = shared_data / "px4_fmuv5_roboto.ulg"
    bag = tmp_path / "flight.mcap"
    done = run_navkf("log", "convert", ulog, "-o", bag, "--ros2")
    assert done.returncode == 0, done.stderr
    msgs: dict[str, int] = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, _, raw in reader.messages():
            reader.deserialize(raw, connection.msgtype)
            msgs[connection.topic] = msgs.get(connection.topic, 0) + 1
    # a foreign log has inputs, no estimates: those come from `navkf replay --ros2-bag`
    assert set(msgs) == {"/navkf/imu", "/navkf/position"}
    assert msgs["/navkf/imu"] > 1000
    assert msgs["/navkf/position"] > 10
