"""rosbag2-compatible MCAP: what ``ros2 bag record -s mcap`` writes, from a navkf log.

The file is one MCAP, as rosbag2's MCAP storage plugin lays it out
(``rosbag2_storage_mcap/src/mcap_storage.cpp``):

* header profile ``ros2``;
* one schema per message type: name ``nav_msgs/msg/Odometry``, encoding
  ``ros2msg``, data the concatenated ``.msg`` definition (``rosbags``);
* one channel per topic: message encoding ``cdr``, metadata
  ``offered_qos_profiles`` (the publisher's QoS, rosbag2's version-9 YAML) and
  ``topic_type_hash`` (RIHS01);
* messages with log time = the time navkf logged the record (its receive
  time), publish time the same, sequence 0 (as rosbag2);
* a ``rosbag2`` metadata record whose ``serialized_metadata`` is the bag's
  ``metadata.yaml`` content (version 9), so ``ros2 bag info/play OUT.mcap`` need
  no ``metadata.yaml`` beside it.

Topics (node ``/navkf``): ``/navkf/odometry``, ``/navkf/accel_bias`` (every
estimate), ``/navkf/status`` (every status), ``/navkf/imu`` and
``/navkf/position`` (the inputs). Truth and smoothed estimates are not written.
"""

from __future__ import annotations

import io
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from mcap.writer import CompressionType, Writer
from ruamel.yaml import YAML

from navkf import __version__
from navkf.core.samples import AccelSample, Estimate, PositionFix, Sample, Status
from navkf.core.topics import (
    ACCEL_TOPIC,
    ESTIMATE_TOPIC,
    POSITION_TOPIC,
    ROS2_ACCEL_BIAS,
    ROS2_BAG_NAMESPACE,
    ROS2_BAG_NODE,
    ROS2_IMU,
    ROS2_ODOMETRY,
    ROS2_POSITION,
    ROS2_STATUS,
    STATUS_TOPIC,
)
from navkf.errors import LogError
from navkf.logs import LogReader
from navkf.ros2 import graph
from navkf.ros2.messages import (
    ACCEL_BIAS_TYPE,
    DIAGNOSTICS_TYPE,
    IMU_TYPE,
    ODOMETRY_TYPE,
    POINT_TYPE,
    MessageBuilder,
    definition,
    encode,
    type_hash,
)

__all__ = ["BAG_QOS", "BAG_TOPICS", "BagSummary", "Ros2BagWriter", "convert_to_bag"]

BAG_QOS: Final = graph.Qos(depth=10)
"""The offered QoS recorded for every topic: the daemon's publishers' (RELIABLE, VOLATILE,
KEEP_LAST 10)."""
BAG_VERSION: Final = 9
"""rosbag2's metadata version (Jazzy, Kilted)."""


def _bag_topic(relative: str) -> str:
    return graph.fully_qualified(ROS2_BAG_NAMESPACE, ROS2_BAG_NODE, relative)


BAG_TOPICS: dict[str, str] = {
    _bag_topic(ROS2_ODOMETRY): ODOMETRY_TYPE,
    _bag_topic(ROS2_ACCEL_BIAS): ACCEL_BIAS_TYPE,
    _bag_topic(ROS2_STATUS): DIAGNOSTICS_TYPE,
    _bag_topic(ROS2_IMU): IMU_TYPE,
    _bag_topic(ROS2_POSITION): POINT_TYPE,
}
"""Topic → ROS 2 message type of everything a bag may hold."""
_ODOMETRY, _BIAS, _STATUS, _IMU, _POSITION = BAG_TOPICS
_INFINITE = {"sec": 9223372036, "nsec": 854775807}
_HISTORY = {1: "keep_last", 2: "keep_all"}
_RELIABILITY = {1: "reliable", 2: "best_effort"}
_DURABILITY = {1: "transient_local", 2: "volatile"}


def _qos_profiles(qos: graph.Qos) -> list[dict[str, Any]]:
    """rosbag2's version-9 QoS list (``rosbag2_storage/qos.cpp``), infinite durations as rmw's."""

    def duration(value: tuple[int, int]) -> dict[str, int]:
        return {"sec": value[0], "nsec": value[1]}

    return [
        {
            "history": _HISTORY[qos.history],
            "depth": qos.depth,
            "reliability": _RELIABILITY[qos.reliability],
            "durability": _DURABILITY[qos.durability],
            "deadline": duration(qos.deadline),
            "lifespan": duration(qos.lifespan),
            "liveliness": "automatic",
            "liveliness_lease_duration": duration(qos.liveliness_lease),
            "avoid_ros_namespace_conventions": False,
        }
    ]


def _yaml(value: Any) -> str:
    yaml = YAML(typ="safe")
    yaml.default_flow_style = False
    out = io.StringIO()
    yaml.dump(value, out)
    return out.getvalue()


@dataclass
class BagSummary:
    """What a conversion wrote."""

    path: Path
    counts: dict[str, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    source_problems: dict[str, int] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def describe(self) -> str:
        span = (
            f", {(self.end_ns - self.start_ns) * 1e-9:.3f} s"
            if self.start_ns is not None and self.end_ns is not None
            else ""
        )
        lines = [f"ROS 2 bag {self.path}: {self.messages} messages{span} (rosbag2 MCAP, cdr)"]
        lines += [
            f"    {topic} ({BAG_TOPICS[topic]}): {n}" for topic, n in self.counts.items() if n
        ]
        if self.source_problems:
            listed = ", ".join(f"{kind} {n}" for kind, n in sorted(self.source_problems.items()))
            lines.append(f"  problems in the source log: {listed}")
        return "\n".join(lines)


class Ros2BagWriter:
    """Writes navkf records as a rosbag2 MCAP file (never replaces an existing file).

    ``add(sample, log_time_ns)`` in log-time order; ``close()`` writes the
    ``rosbag2`` metadata and the summary. :class:`LogError` if the file cannot
    be created or written.
    """

    def __init__(
        self,
        path: Path,
        *,
        frame_id: str = "map",
        child_frame_id: str = "base_link",
        hardware_id: str = "navkf",
    ) -> None:
        self.path = Path(path)
        try:
            self._file = open(self.path, "xb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise LogError(f"{self.path}: cannot create bag: {exc.strerror or exc}") from exc
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library=f"navkf {__version__}")
        self._builder = MessageBuilder(frame_id, child_frame_id, hardware_id)
        self._status_name = f"{ROS2_BAG_NAMESPACE.rstrip('/')}/{ROS2_BAG_NODE}"  # the node's name
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.counts: Counter[str] = Counter({topic: 0 for topic in BAG_TOPICS})
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self._closed = False

    def _channel(self, topic: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            msgtype = BAG_TOPICS[topic]
            schema = self._schemas.get(msgtype)
            if schema is None:
                schema = self._writer.register_schema(
                    msgtype, "ros2msg", definition(msgtype).encode("utf-8")
                )
                self._schemas[msgtype] = schema
            channel = self._writer.register_channel(
                topic,
                "cdr",
                schema,
                {
                    "offered_qos_profiles": _yaml(_qos_profiles(BAG_QOS)),
                    "topic_type_hash": type_hash(msgtype),
                },
            )
            self._channels[topic] = channel
        return channel

    def _put(self, topic: str, message: Any, log_time_ns: int) -> None:
        data = encode(message, BAG_TOPICS[topic])
        self._writer.add_message(
            self._channel(topic), log_time=log_time_ns, data=data, publish_time=log_time_ns
        )
        self.counts[topic] += 1
        if self.start_ns is None or log_time_ns < self.start_ns:
            self.start_ns = log_time_ns
        if self.end_ns is None or log_time_ns > self.end_ns:
            self.end_ns = log_time_ns

    def add(self, sample: Sample, log_time_ns: int) -> bool:
        """Write one record's message(s); ``False`` for a record a bag does not hold (truth)."""
        builder = self._builder
        try:
            if isinstance(sample, Estimate):
                self._put(_ODOMETRY, builder.odometry(sample), log_time_ns)
                self._put(_BIAS, builder.accel_bias(sample), log_time_ns)
            elif isinstance(sample, Status):
                self._put(_STATUS, builder.diagnostics(sample, self._status_name), log_time_ns)
            elif isinstance(sample, AccelSample):
                self._put(_IMU, builder.imu(sample), log_time_ns)
            elif isinstance(sample, PositionFix):
                self._put(_POSITION, builder.point(sample), log_time_ns)
            else:
                return False
        except OSError as exc:
            raise LogError(f"{self.path}: cannot write bag: {exc.strerror or exc}") from exc
        return True

    def _metadata(self) -> str:
        start = self.start_ns or 0
        duration = (self.end_ns or 0) - start
        total = sum(self.counts.values())
        info = {
            "version": BAG_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": topic,
                        "type": BAG_TOPICS[topic],
                        "serialization_format": "cdr",
                        "offered_qos_profiles": _qos_profiles(BAG_QOS),
                        "type_description_hash": type_hash(BAG_TOPICS[topic]),
                    },
                    "message_count": self.counts[topic],
                }
                for topic in self._channels
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.path.name],
            "files": [
                {
                    "path": self.path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": total,
                }
            ],
            "custom_data": None,
            "ros_distro": "",
        }
        return _yaml(info)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.add_metadata("rosbag2", {"serialized_metadata": self._metadata()})
            self._writer.finish()  # type: ignore[no-untyped-call]
        except OSError as exc:
            raise LogError(f"{self.path}: cannot finish bag: {exc.strerror or exc}") from exc
        finally:
            self._file.close()

    def abort(self) -> None:
        """Close and remove the file (a conversion that failed leaves nothing half-written)."""
        self._closed = True
        self._file.close()
        self.path.unlink(missing_ok=True)

    def __enter__(self) -> Ros2BagWriter:
        return self

    def __exit__(self, kind: object, exc: object, tb: object) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


_SOURCE_TOPICS: Final = (ACCEL_TOPIC, POSITION_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC)


def convert_to_bag(
    source: Path,
    out: Path,
    *,
    frame_id: str = "map",
    child_frame_id: str = "base_link",
) -> BagSummary:
    """A navkf MCAP log's inputs, estimates and statuses as a rosbag2 MCAP ``out``.

    Records that do not decode are skipped and counted (the reader's problems);
    :class:`LogError` if ``source`` cannot be read or ``out`` written (``out`` is
    then removed).
    """
    vehicle = "navkf"
    with LogReader(source) as reader:
        vehicle = reader.metadata.get("navkf.service", {}).get("vehicle", vehicle)
        with Ros2BagWriter(
            out, frame_id=frame_id, child_frame_id=child_frame_id, hardware_id=vehicle
        ) as bag:
            for log_time, sample in reader.iter_samples(_SOURCE_TOPICS):
                bag.add(sample, log_time)
        problems = {
            kind: n
            for kind, n in reader.counters.items()
            if kind not in ("messages", "chunks") and n
        }
    return BagSummary(out, dict(bag.counts), bag.start_ns, bag.end_ns, problems)
