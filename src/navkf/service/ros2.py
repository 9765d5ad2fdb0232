"""The daemon's ROS 2 face (``[ros2] enabled``): one rmw_zenoh node on the daemon's own session.

Alongside the ``navkf/<vehicle>/...`` keys, on the same Zenoh session, the
daemon declares what an ``rmw_zenoh_cpp`` node with three publishers would
(:mod:`navkf.ros2.graph` has the formats)::

    @ros2_lv/<domain>/<zid>/0/0/NN/%/<ns>/<node>                      the node
    @ros2_lv/<domain>/<zid>/0/<1..3>/MP/%/<ns>/<node>/<topic>/...     one per publisher
    <domain>/<ns>/<node>/odometry/nav_msgs::msg::dds_::Odometry_/RIHS01_...      every estimate
    <domain>/<ns>/<node>/accel_bias/geometry_msgs::msg::dds_::Vector3Stamped_/...  every estimate
    <domain>/<ns>/<node>/status/diagnostic_msgs::msg::dds_::DiagnosticArray_/...   1 Hz

QoS: RELIABLE, VOLATILE, KEEP_LAST 10 (``::,10:,:,:,,``) — a Zenoh reliable
publisher with congestion control DROP, as rmw_zenoh maps that profile. The
odometry publisher is ``express`` (no batching), like the native estimate key;
that changes latency, not what is on the wire. The bias and status publishers
are not: they may share a batch (fewer system calls per step).

``publish_*`` never raise: a failed put is counted (``ros2_put_errors``), a
message that cannot be built too (``ros2_encode_errors``). A publisher with no
matching subscriber (Zenoh's matching status) numbers its messages but neither
encodes nor sends them: an unwatched topic costs nothing.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from typing import Any, Final

import zenoh

from navkf.config.zenoh import zenoh_errors
from navkf.core.samples import Estimate, Status
from navkf.core.topics import ROS2_ACCEL_BIAS, ROS2_ODOMETRY, ROS2_STATUS
from navkf.ros2 import graph
from navkf.ros2.messages import (
    ACCEL_BIAS_TYPE,
    DIAGNOSTICS_TYPE,
    ODOMETRY_TYPE,
    MessageBuilder,
    dds_type_name,
    type_hash,
)

__all__ = ["PUBLISHER_QOS", "Ros2Face", "Ros2Names"]

PUBLISHER_QOS: Final = graph.Qos(depth=10)
"""RELIABLE, VOLATILE, KEEP_LAST 10: what ``rclcpp`` gives a publisher created with depth 10."""
NODE_ID: Final = 0


@dataclass(frozen=True, slots=True)
class Ros2Names:
    """The node's identity on the graph (validated by the config)."""

    domain_id: int
    namespace: str  # absolute: "/" or "/a/b"
    node: str
    frame_id: str
    child_frame_id: str

    @property
    def node_fqn(self) -> str:
        """``/<ns>/<node>``: what ``ros2 node list`` shows."""
        return f"{self.namespace.rstrip('/')}/{self.node}"

    def topic(self, relative: str) -> str:
        return graph.fully_qualified(self.namespace, self.node, relative)


class _Endpoint:
    """One publisher: its data key, liveliness token, GID and sequence numbers."""

    def __init__(
        self,
        session: zenoh.Session,
        names: Ros2Names,
        zid: str,
        entity_id: int,
        relative: str,
        msgtype: str,
        *,
        express: bool,
    ) -> None:
        self.topic = names.topic(relative)
        dds, rihs = dds_type_name(msgtype), type_hash(msgtype)
        self.key = graph.data_key(names.domain_id, self.topic, dds, rihs)
        self.token_key = graph.publisher_token(
            names.domain_id,
            zid,
            NODE_ID,
            entity_id,
            names.namespace,
            names.node,
            self.topic,
            dds,
            rihs,
            PUBLISHER_QOS,
        )
        self.gid = graph.gid_of(self.token_key)
        self.sequence_number = 0
        self.publisher = session.declare_publisher(
            self.key,
            reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.DROP,
            express=express,
        )
        self.token: Any = None  # declared once every publisher exists (see Ros2Face)
        # Zenoh says when a subscriber matches (through routers too): until one does, a
        # message is numbered but neither encoded nor put (rmw_zenoh numbers every publish)
        self.matched = False
        self._matching = self.publisher.declare_matching_listener(self._on_matching)
        status = self.publisher.matching_status  # a MatchingStatus (the stub says bool)
        self.matched = self.matched or bool(getattr(status, "matching", status))

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        self.matched = status.matching

    def skip(self) -> bool:
        """Number one message; ``True`` if nobody would receive it (then it is not sent)."""
        self.sequence_number += 1  # rmw_zenoh's first message is number 1
        return not self.matched

    def put(self, payload: bytes) -> None:
        """Put the message :meth:`skip` numbered."""
        self.publisher.put(
            payload,
            attachment=graph.attachment(self.sequence_number, time.time_ns(), self.gid),
        )

    def undeclare(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._matching.undeclare()  # type: ignore[no-untyped-call]
        with contextlib.suppress(zenoh.ZError):
            self.publisher.undeclare()  # type: ignore[no-untyped-call]


class Ros2Face:
    """The node and its three publishers on ``session`` (which the caller owns and closes)."""

    def __init__(self, session: zenoh.Session, names: Ros2Names, hardware_id: str) -> None:
        self.names = names
        self.counters: dict[str, int] = {
            "ros2_odometry_put": 0,
            "ros2_accel_bias_put": 0,
            "ros2_status_put": 0,
            "ros2_put_errors": 0,
            "ros2_encode_errors": 0,
        }
        self._builder = MessageBuilder(names.frame_id, names.child_frame_id, hardware_id)
        self._closed = False
        self._tokens: list[Any] = []
        with zenoh_errors("cannot declare the ROS 2 publishers"):
            zid = str(session.info.zid())
            self.node_token_key = graph.node_token(
                names.domain_id, zid, NODE_ID, names.namespace, names.node
            )
            self.odometry = _Endpoint(
                session, names, zid, 1, ROS2_ODOMETRY, ODOMETRY_TYPE, express=True
            )
            self.accel_bias = _Endpoint(
                session, names, zid, 2, ROS2_ACCEL_BIAS, ACCEL_BIAS_TYPE, express=False
            )
            self.status = _Endpoint(
                session, names, zid, 3, ROS2_STATUS, DIAGNOSTICS_TYPE, express=False
            )
            self.endpoints = (self.odometry, self.accel_bias, self.status)
            # publishers first, then the tokens: a ROS tool that sees the topic can subscribe
            liveliness = session.liveliness()
            self._tokens.append(liveliness.declare_token(self.node_token_key))
            for endpoint in self.endpoints:
                endpoint.token = liveliness.declare_token(endpoint.token_key)
                self._tokens.append(endpoint.token)

    def _put(self, endpoint: _Endpoint, payload: bytes, counter: str) -> None:
        try:
            endpoint.put(payload)
            self.counters[counter] += 1
        except zenoh.ZError:
            self.counters["ros2_put_errors"] += 1

    def publish_estimate(self, estimate: Estimate) -> None:
        """The odometry, then the bias: the odometry leaves before the bias is even encoded.

        Called after the native estimate is put: enabling [ros2] never delays the native
        key; the odometry follows it by its encoding and one put (benchmarks/bench_ros2.py).
        A topic nobody subscribes to costs a counter increment.
        """
        builder = self._builder
        if not self.odometry.skip():
            try:
                odometry = builder.odometry_cdr(estimate)
            except (ValueError, TypeError, OverflowError, KeyError):  # e.g. a stamp out of range
                self.counters["ros2_encode_errors"] += 1
            else:
                self._put(self.odometry, odometry, "ros2_odometry_put")
        if not self.accel_bias.skip():
            try:
                bias = builder.accel_bias_cdr(estimate)
            except (ValueError, TypeError, OverflowError, KeyError):
                self.counters["ros2_encode_errors"] += 1
            else:
                self._put(self.accel_bias, bias, "ros2_accel_bias_put")

    def publish_status(self, status: Status) -> None:
        if self.status.skip():
            return
        try:
            payload = self._builder.diagnostics_cdr(status, self.names.node_fqn)
        except (ValueError, TypeError, OverflowError, KeyError):
            self.counters["ros2_encode_errors"] += 1
            return
        self._put(self.status, payload, "ros2_status_put")

    def close(self) -> None:
        """Tokens first (ROS tools see the node go), then the publishers."""
        if self._closed:
            return
        self._closed = True
        for token in reversed(self._tokens):
            with contextlib.suppress(zenoh.ZError):
                token.undeclare()
        for endpoint in self.endpoints:
            endpoint.undeclare()
