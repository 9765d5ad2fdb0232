"""The daemon's ROS 2 face (``navkf.service.ros2``) on a real Zenoh session, heard by another.

In process: the face on a "daemon" peer session listening on a free TCP port of 127.0.0.1,
and a "viewer" peer session connecting to it (multicast scouting off: navkf's default
config), which subscribes to the data keys and the liveliness tokens as a ROS 2 tool on
rmw_zenoh would. What the viewer checks is written from rmw_zenoh's design doc, not from
:mod:`navkf.ros2.graph`: keys and tokens as literal strings, the attachment unpacked with
``struct`` (``<qqB16s``), the GID as XXH3-128 of the publisher's token, the CDR payloads
decoded with rosbags' own (Jazzy) typestore. Every wait is bounded in time and count, every
session and face is closed by the test that opened it; no fixture outlives a test.
"""

from __future__ import annotations

import contextlib
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import pytest
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore

from navkf.config.zenoh import ZenohSettings, open_session
from navkf.core.samples import Estimate, Status
from navkf.errors import TransportError
from navkf.service.ros2 import PUBLISHER_QOS, Ros2Face, Ros2Names
from tests.conftest import free_port, until

pytestmark = pytest.mark.timeout(60)

TS = get_typestore(Stores.ROS2_JAZZY)  # independent of navkf's (Kilted) store
DOMAIN = 7
NAMES = Ros2Names(DOMAIN, "/r2/sub", "navkf", "odom", "imu_link")
HARDWARE = "car-7"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
BIAS_TYPE = "geometry_msgs/msg/Vector3Stamped"
STATUS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"
# RIHS01 hashes as ROS 2's rosidl generator writes them (see tests/ros2/test_messages.py)
HASH = {
    ODOMETRY_TYPE: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    BIAS_TYPE: "RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a",
    STATUS_TYPE: "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
}
DDS = {
    ODOMETRY_TYPE: "nav_msgs::msg::dds_::Odometry_",
    BIAS_TYPE: "geometry_msgs::msg::dds_::Vector3Stamped_",
    STATUS_TYPE: "diagnostic_msgs::msg::dds_::DiagnosticArray_",
}
ODOMETRY_KEY = f"7/r2/sub/navkf/odometry/{DDS[ODOMETRY_TYPE]}/{HASH[ODOMETRY_TYPE]}"
BIAS_KEY = f"7/r2/sub/navkf/accel_bias/{DDS[BIAS_TYPE]}/{HASH[BIAS_TYPE]}"
STATUS_KEY = f"7/r2/sub/navkf/status/{DDS[STATUS_TYPE]}/{HASH[STATUS_TYPE]}"
QOS = "::,10:,:,:,,"  # RELIABLE, VOLATILE, KEEP_LAST 10 in rmw_zenoh's qos_to_keyexpr
ZERO = (
    "ros2_odometry_put",
    "ros2_accel_bias_put",
    "ros2_status_put",
    "ros2_put_errors",
    "ros2_encode_errors",
)
ESTIMATE = Estimate(1_766_500_000_123_456_789, 41, 12.5, -0.75, 0.031, 2.25, 0.125, 0.004, "ok")
STATUS = Status(
    1_766_500_001_000_000_007,
    "degraded",
    counters={"aid_rejected_gate": 3, "accel_in": 100},
    aid_age_s=0.5,
    accel_age_s=None,
    nis_mean=1.25,
    sources={"sim": {"rate_hz": 50.0}},
    events=["gps lost"],
)


@dataclass
class Heard:
    key: str
    payload: bytes
    attachment: bytes | None
    express: bool
    congestion_control: Any


@dataclass
class Viewer:
    """The other end: a peer session on the daemon's port and what it heard."""

    session: zenoh.Session
    heard: list[Heard] = field(default_factory=list)
    tokens: list[tuple[str, str]] = field(default_factory=list)  # ("put"/"delete", key)
    lock: threading.Lock = field(default_factory=threading.Lock)
    _declared: list[Any] = field(default_factory=list, repr=False)

    def on(self, key: str) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            heard = Heard(
                str(sample.key_expr),
                sample.payload.to_bytes(),
                att,
                sample.express,
                sample.congestion_control,
            )
            with self.lock:
                self.heard.append(heard)

        subscriber = self.session.declare_subscriber(key, on_sample)
        self._declared.append(subscriber)
        return subscriber

    def watch_tokens(self) -> None:
        def on_token(sample: zenoh.Sample) -> None:
            kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
            with self.lock:
                self.tokens.append((kind, str(sample.key_expr)))

        self._declared.append(
            self.session.liveliness().declare_subscriber("@ros2_lv/**", on_token, history=True)
        )

    def of(self, key: str) -> list[Heard]:
        with self.lock:
            return [h for h in self.heard if h.key == key]

    def token_events(self) -> list[tuple[str, str]]:
        with self.lock:
            return list(self.tokens)


@dataclass
class Link:
    daemon: zenoh.Session
    viewer: Viewer
    zid: str


@pytest.fixture
def link() -> Iterator[Link]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    daemon = open_session(ZenohSettings(listen=(endpoint,)))
    try:
        viewer = open_session(ZenohSettings(listen=(), connect=(endpoint,)))
        try:
            zid = str(daemon.info.zid())
            assert until(lambda: zid in {str(z) for z in viewer.info.peers_zid()})
            yield Link(daemon, Viewer(viewer), zid)
        finally:
            viewer.close()  # type: ignore[no-untyped-call]
    finally:
        daemon.close()  # type: ignore[no-untyped-call]


@contextlib.contextmanager
def _face(link: Link, names: Ros2Names = NAMES) -> Iterator[Ros2Face]:
    face = Ros2Face(link.daemon, names, HARDWARE)
    try:
        yield face
    finally:
        face.close()


def _known_to_daemon(link: Link, key: str) -> None:
    """Wait until the daemon's session knows the viewer's subscriber on ``key``."""
    probe = link.daemon.declare_publisher(key)
    try:
        assert until(lambda: bool(getattr(probe.matching_status, "matching", False)))
    finally:
        probe.undeclare()  # type: ignore[no-untyped-call]


def _subscribed(link: Link, *keys: str) -> None:
    for key in keys:
        link.viewer.on(key)
    for key in keys:
        _known_to_daemon(link, key)


def _attachment(heard: Heard) -> tuple[int, int, int, bytes]:
    assert heard.attachment is not None
    assert len(heard.attachment) == 33
    seq, stamp, size, gid = struct.unpack("<qqB16s", heard.attachment)
    return seq, stamp, size, gid


def _decode(payload: bytes, msgtype: str) -> Any:
    return TS.deserialize_cdr(payload, msgtype)


def _gid(token: str) -> bytes:
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


def _node_token(zid: str) -> str:
    return f"@ros2_lv/7/{zid}/0/0/NN/%/%r2%sub/navkf"


def _publisher_token(zid: str, entity: int, topic: str, msgtype: str) -> str:
    return (
        f"@ros2_lv/7/{zid}/0/{entity}/MP/%/%r2%sub/navkf/%r2%sub%navkf%{topic}/"
        f"{DDS[msgtype]}/{HASH[msgtype]}/{QOS}"
    )


def _counters(**nonzero: int) -> dict[str, int]:
    return {name: nonzero.get(name, 0) for name in ZERO}


# -- names ----------------------------------------------------------------------------------------


def test_the_node_fqn_joins_namespace_and_node_with_one_slash() -> None:
    assert Ros2Names(0, "/", "navkf", "odom", "base").node_fqn == "/navkf"
    assert Ros2Names(0, "/a/b", "n_1", "odom", "base").node_fqn == "/a/b/n_1"
    assert NAMES.topic("~/odometry") == "/r2/sub/navkf/odometry"
    assert NAMES.topic("rel") == "/r2/sub/rel"
    assert Ros2Names(3, "/", "navkf", "o", "c").topic("~/status") == "/navkf/status"


def test_the_publishers_qos_is_reliable_volatile_keep_last_10() -> None:
    assert (PUBLISHER_QOS.reliability, PUBLISHER_QOS.durability) == (1, 2)
    assert (PUBLISHER_QOS.history, PUBLISHER_QOS.depth) == (1, 10)


# -- the graph ------------------------------------------------------------------------------------


def test_keys_tokens_and_gids_are_rmw_zenohs(link: Link) -> None:
    zid = link.zid
    with _face(link) as face:
        assert face.names == NAMES
        assert face.node_token_key == _node_token(zid)
        expected = [
            (face.odometry, "/r2/sub/navkf/odometry", ODOMETRY_KEY, 1, "odometry", ODOMETRY_TYPE),
            (face.accel_bias, "/r2/sub/navkf/accel_bias", BIAS_KEY, 2, "accel_bias", BIAS_TYPE),
            (face.status, "/r2/sub/navkf/status", STATUS_KEY, 3, "status", STATUS_TYPE),
        ]
        assert face.endpoints == (face.odometry, face.accel_bias, face.status)
        for endpoint, topic, key, entity, relative, msgtype in expected:
            token = _publisher_token(zid, entity, relative, msgtype)
            assert endpoint.topic == topic
            assert endpoint.key == key
            assert str(endpoint.publisher.key_expr) == key
            assert endpoint.token_key == token
            assert endpoint.gid == _gid(token)
            assert endpoint.sequence_number == 0
        assert len({e.gid for e in face.endpoints}) == 3


def test_the_node_and_its_publishers_are_on_the_graph_until_close(link: Link) -> None:
    zid = link.zid
    node = _node_token(zid)
    publishers = [
        _publisher_token(zid, 1, "odometry", ODOMETRY_TYPE),
        _publisher_token(zid, 2, "accel_bias", BIAS_TYPE),
        _publisher_token(zid, 3, "status", STATUS_TYPE),
    ]
    viewer = link.viewer
    viewer.watch_tokens()
    face = Ros2Face(link.daemon, NAMES, HARDWARE)
    try:
        assert until(lambda: len(viewer.token_events()) >= 4)
        time.sleep(0.1)  # nothing more comes
        assert sorted(viewer.token_events()) == sorted(("put", k) for k in [node, *publishers])
        # a liveliness get (what `ros2 node list` does on rmw_zenoh) answers the same 4 keys
        got = sorted(
            str(r.ok.key_expr)
            for r in link.viewer.session.liveliness().get("@ros2_lv/7/**", timeout=2.0)
            if r.ok is not None
        )
        assert got == sorted([node, *publishers])
    finally:
        face.close()
    assert until(lambda: len(viewer.token_events()) >= 8)
    # tokens last declared go first, the node's last: a tool never sees a publisher without node
    assert viewer.token_events()[4:] == [("delete", k) for k in [*reversed(publishers), node]]
    # the publishers are gone too, and a second close changes nothing
    for endpoint in face.endpoints:
        with pytest.raises(zenoh.ZError):
            endpoint.publisher.put(b"x")
    face.close()
    time.sleep(0.1)
    assert len(viewer.token_events()) == 8


def test_close_withdraws_what_is_left_when_zenoh_already_dropped_a_token_or_publisher(
    link: Link,
) -> None:
    zid = link.zid
    viewer = link.viewer
    viewer.watch_tokens()
    face = Ros2Face(link.daemon, NAMES, HARDWARE)
    try:
        assert until(lambda: len(viewer.token_events()) >= 4)
        # the odometry publisher's token is already gone, and the bias publisher
        face.odometry.token.undeclare()
        face.accel_bias.publisher.undeclare()  # type: ignore[no-untyped-call]
        assert until(lambda: len(viewer.token_events()) >= 5)
    finally:
        face.close()  # raises nothing
    assert until(lambda: len(viewer.token_events()) >= 8)
    time.sleep(0.05)
    assert viewer.token_events()[4:] == [
        ("delete", _publisher_token(zid, 1, "odometry", ODOMETRY_TYPE)),
        ("delete", _publisher_token(zid, 3, "status", STATUS_TYPE)),
        ("delete", _publisher_token(zid, 2, "accel_bias", BIAS_TYPE)),
        ("delete", _node_token(zid)),
    ]
    for endpoint in face.endpoints:
        with pytest.raises(zenoh.ZError):
            endpoint.publisher.put(b"x")


def test_a_face_on_a_closed_session_is_a_transport_error() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(ZenohSettings(listen=(endpoint,)))
    session.close()  # type: ignore[no-untyped-call]
    with pytest.raises(TransportError) as raised:
        Ros2Face(session, NAMES, HARDWARE)
    assert str(raised.value) == "cannot declare the ROS 2 publishers: session closed"


def test_the_publishers_are_reliable_drop_odometry_express_only(link: Link) -> None:
    with _face(link) as face:
        for endpoint in face.endpoints:
            assert endpoint.publisher.reliability == zenoh.Reliability.RELIABLE
            assert endpoint.publisher.congestion_control == zenoh.CongestionControl.DROP
        _subscribed(link, ODOMETRY_KEY, BIAS_KEY, STATUS_KEY)
        assert until(lambda: all(e.matched for e in face.endpoints))
        face.publish_estimate(ESTIMATE)
        face.publish_status(STATUS)
        viewer = link.viewer
        assert until(lambda: len(viewer.heard) >= 3)
        (odometry,), (bias,), (status,) = (
            viewer.of(k) for k in (ODOMETRY_KEY, BIAS_KEY, STATUS_KEY)
        )
        assert odometry.express is True
        assert bias.express is False
        assert status.express is False
        for heard in (odometry, bias, status):
            assert heard.congestion_control == zenoh.CongestionControl.DROP


# -- what is published ----------------------------------------------------------------------------


def test_estimates_arrive_as_odometry_and_bias_numbered_from_one(link: Link) -> None:
    _subscribed(link, ODOMETRY_KEY, BIAS_KEY)
    viewer = link.viewer
    estimates = [
        ESTIMATE,
        ESTIMATE._replace(stamp_ns=5, position_m=-3.0, velocity_mps=0.5, accel_bias_mps2=-0.2),
        ESTIMATE._replace(stamp_ns=2_000_000_001, position_std_m=0.5, velocity_std_mps=3.0),
    ]
    with _face(link) as face:
        # the subscriber matched before the face existed: message 1 is already sent
        before = time.time_ns()
        for estimate in estimates:
            face.publish_estimate(estimate)
        after = time.time_ns()
        assert face.counters == _counters(ros2_odometry_put=3, ros2_accel_bias_put=3)
        assert face.odometry.sequence_number == 3
        assert face.accel_bias.sequence_number == 3
        assert face.status.sequence_number == 0
        assert until(lambda: len(viewer.heard) >= 6)
        time.sleep(0.05)
        odometry, bias = viewer.of(ODOMETRY_KEY), viewer.of(BIAS_KEY)
        assert len(odometry) == 3
        assert len(bias) == 3
        assert len(viewer.heard) == 6
        for n, (estimate, o, b) in enumerate(zip(estimates, odometry, bias, strict=True), 1):
            for heard, endpoint in ((o, face.odometry), (b, face.accel_bias)):
                seq, stamp, size, gid = _attachment(heard)
                assert seq == n
                assert before <= stamp <= after
                assert size == 16
                assert gid == _gid(endpoint.token_key)
            msg = _decode(o.payload, ODOMETRY_TYPE)
            sec, nanosec = divmod(estimate.stamp_ns, 1_000_000_000)
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
            assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "imu_link")
            assert msg.pose.pose.position.x == estimate.position_m
            assert msg.twist.twist.linear.x == estimate.velocity_mps
            assert msg.pose.covariance[0] == estimate.position_std_m**2
            assert msg.twist.covariance[0] == estimate.velocity_std_mps**2
            assert np.all(msg.pose.covariance[7::7] == 1e9)
            v = _decode(b.payload, BIAS_TYPE)
            assert (v.header.stamp.sec, v.header.stamp.nanosec) == (sec, nanosec)
            assert v.header.frame_id == "imu_link"
            assert (v.vector.x, v.vector.y, v.vector.z) == (estimate.accel_bias_mps2, 0.0, 0.0)


def test_status_arrives_as_one_diagnostic_status_named_by_the_node(link: Link) -> None:
    _subscribed(link, STATUS_KEY)
    viewer = link.viewer
    with _face(link) as face:
        before = time.time_ns()
        face.publish_status(STATUS)
        face.publish_status(Status(3_000_000_000, "ok"))
        after = time.time_ns()
        assert face.counters == _counters(ros2_status_put=2)
        assert until(lambda: len(viewer.heard) >= 2)
        first, second = viewer.of(STATUS_KEY)
        for n, heard in enumerate((first, second), 1):
            seq, stamp, size, gid = _attachment(heard)
            assert (seq, size, gid) == (n, 16, _gid(face.status.token_key))
            assert before <= stamp <= after
        msg = _decode(first.payload, STATUS_TYPE)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_766_500_001, 7)
        assert msg.header.frame_id == "odom"
        (entry,) = msg.status
        assert entry.level == 1
        assert entry.name == "/r2/sub/navkf"
        assert entry.message == "degraded: gps lost"
        assert entry.hardware_id == HARDWARE
        assert [(kv.key, kv.value) for kv in entry.values] == [
            ("accel_in", "100"),
            ("aid_rejected_gate", "3"),
            ("aid_age_s", "0.5"),
            ("accel_age_s", ""),
            ("nis_mean", "1.25"),
            ("source.sim.rate_hz", "50.0"),
        ]
        (entry,) = _decode(second.payload, STATUS_TYPE).status
        assert (entry.level, entry.message, entry.name) == (0, "ok", "/r2/sub/navkf")


def test_the_status_of_a_node_in_the_root_namespace_is_named_slash_node(link: Link) -> None:
    key = f"5/navkf/status/{DDS[STATUS_TYPE]}/{HASH[STATUS_TYPE]}"
    _subscribed(link, key)
    with _face(link, Ros2Names(5, "/", "navkf", "map", "base_link")) as face:
        assert face.status.token_key == (
            f"@ros2_lv/5/{link.zid}/0/3/MP/%/%/navkf/%navkf%status/"
            f"{DDS[STATUS_TYPE]}/{HASH[STATUS_TYPE]}/{QOS}"
        )
        face.publish_status(Status(1, "invalid"))
        assert until(lambda: len(link.viewer.heard) >= 1)
        msg = _decode(link.viewer.of(key)[0].payload, STATUS_TYPE)
        assert msg.header.frame_id == "map"
        assert (msg.status[0].name, msg.status[0].level) == ("/navkf", 2)


# -- who listens ----------------------------------------------------------------------------------


def test_an_unwatched_topic_numbers_its_messages_and_sends_nothing(link: Link) -> None:
    viewer = link.viewer
    with _face(link) as face:
        time.sleep(0.1)
        assert not any(e.matched for e in face.endpoints)
        # not even encoded: an estimate that cannot be encoded counts no encoding error
        broken = ESTIMATE._replace(position_m=cast(float, "not a number"))
        for estimate in (ESTIMATE, broken, ESTIMATE):
            face.publish_estimate(estimate)
        face.publish_status(STATUS)
        face.publish_status(Status(1, "ok", nis_mean=cast(float, "bad")))
        assert face.counters == _counters()
        assert [e.sequence_number for e in face.endpoints] == [3, 3, 2]
        # a subscriber to the odometry alone: the odometry goes on from number 4, nothing else
        _subscribed(link, ODOMETRY_KEY)
        assert until(lambda: face.odometry.matched)
        face.publish_estimate(ESTIMATE)
        face.publish_status(STATUS)
        assert face.counters == _counters(ros2_odometry_put=1)
        assert [e.sequence_number for e in face.endpoints] == [4, 4, 3]
        assert until(lambda: len(viewer.heard) >= 1)
        time.sleep(0.05)
        (heard,) = viewer.heard
        assert heard.key == ODOMETRY_KEY
        assert _attachment(heard)[0] == 4


def test_a_subscriber_that_leaves_stops_the_sending(link: Link) -> None:
    viewer = link.viewer
    with _face(link) as face:
        subscriber = viewer.on(BIAS_KEY)
        assert until(lambda: face.accel_bias.matched)
        face.publish_estimate(ESTIMATE)
        assert face.counters == _counters(ros2_accel_bias_put=1)
        assert until(lambda: len(viewer.heard) >= 1)
        subscriber.undeclare()
        assert until(lambda: not face.accel_bias.matched)
        face.publish_estimate(ESTIMATE)
        assert face.counters == _counters(ros2_accel_bias_put=1)
        assert face.accel_bias.sequence_number == 2
        assert [_attachment(h)[0] for h in viewer.heard] == [1]


# -- failures -------------------------------------------------------------------------------------


class _RefusingPublisher:
    """A publisher whose puts Zenoh refuses."""

    def __init__(self, real: zenoh.Publisher) -> None:
        self.real = real
        self.puts = 0

    def put(self, payload: bytes, **_: Any) -> None:
        self.puts += 1
        raise zenoh.ZError("put refused")

    def undeclare(self) -> None:
        self.real.undeclare()  # type: ignore[no-untyped-call]


def test_a_refused_put_is_counted_and_the_rest_goes_on(
    link: Link, monkeypatch: pytest.MonkeyPatch
) -> None:
    _subscribed(link, ODOMETRY_KEY, BIAS_KEY, STATUS_KEY)
    with _face(link) as face:
        assert until(lambda: all(e.matched for e in face.endpoints))
        refusing = _RefusingPublisher(face.odometry.publisher)
        monkeypatch.setattr(face.odometry, "publisher", refusing)
        face.publish_estimate(ESTIMATE)
        assert face.counters == _counters(ros2_accel_bias_put=1, ros2_put_errors=1)
        assert refusing.puts == 1
        monkeypatch.setattr(
            face.accel_bias, "publisher", _RefusingPublisher(face.accel_bias.publisher)
        )
        monkeypatch.setattr(face.status, "publisher", _RefusingPublisher(face.status.publisher))
        face.publish_estimate(ESTIMATE)
        face.publish_status(STATUS)
        assert face.counters == _counters(ros2_accel_bias_put=1, ros2_put_errors=4)
        assert [e.sequence_number for e in face.endpoints] == [2, 2, 1]
        assert until(lambda: len(link.viewer.heard) >= 1)
        time.sleep(0.05)
        assert [h.key for h in link.viewer.heard] == [BIAS_KEY]


def test_a_message_that_cannot_be_built_is_counted_and_not_sent(link: Link) -> None:
    _subscribed(link, ODOMETRY_KEY, BIAS_KEY, STATUS_KEY)
    viewer = link.viewer
    with _face(link) as face:
        assert until(lambda: all(e.matched for e in face.endpoints))
        face.publish_estimate(ESTIMATE._replace(position_m=cast(float, "not a number")))
        assert face.counters == _counters(ros2_accel_bias_put=1, ros2_encode_errors=1)
        face.publish_estimate(ESTIMATE._replace(velocity_std_mps=cast(float, None)))
        assert face.counters == _counters(ros2_accel_bias_put=2, ros2_encode_errors=2)
        face.publish_estimate(ESTIMATE._replace(accel_bias_mps2=cast(float, None)))
        assert face.counters == _counters(
            ros2_odometry_put=1, ros2_accel_bias_put=2, ros2_encode_errors=3
        )
        face.publish_status(Status(1, "ok", nis_mean=cast(float, "bad")))
        assert face.counters == _counters(
            ros2_odometry_put=1, ros2_accel_bias_put=2, ros2_encode_errors=4
        )
        face.publish_status(STATUS)
        assert face.counters == _counters(
            ros2_odometry_put=1, ros2_accel_bias_put=2, ros2_status_put=1, ros2_encode_errors=4
        )
        assert until(lambda: len(viewer.heard) >= 4)
        time.sleep(0.05)
        # the numbers of the messages not built are missing (as rmw_zenoh numbers every publish)
        assert [_attachment(h)[0] for h in viewer.of(ODOMETRY_KEY)] == [3]
        assert [_attachment(h)[0] for h in viewer.of(BIAS_KEY)] == [1, 2]
        assert [_attachment(h)[0] for h in viewer.of(STATUS_KEY)] == [2]
        assert len(viewer.heard) == 4


def test_a_stamp_out_of_range_is_an_encode_error_not_an_exception(link: Link) -> None:
    _subscribed(link, ODOMETRY_KEY, BIAS_KEY, STATUS_KEY)
    with _face(link) as face:
        assert until(lambda: all(e.matched for e in face.endpoints))
        face.publish_estimate(ESTIMATE._replace(stamp_ns=2**31 * 1_000_000_000))
        face.publish_status(Status(2**31 * 1_000_000_000, "ok"))
        assert face.counters == _counters(ros2_encode_errors=3)
