"""`navkf run` with [ros2] enabled, heard by a ROS 2 subscriber written from rmw_zenoh's design doc.

No ROS 2 installation exists here, so the ROS 2 side is played by a peer built
in this file from rmw_zenoh's ``docs/design.md`` alone — not from navkf.ros2:

* data: a subscriber on ``<domain>/<topic>/*/*`` (any type, any hash); the key's
  last two chunks must be the DDS type name and the RIHS01 hash rosbags computes;
* attachment: ``struct.unpack("<qqB16s")`` — int64 sequence number, int64
  source timestamp, GID length 16, GID;
* payload: CDR decoded with ``rosbags`` (its Jazzy typestore);
* graph: a liveliness get on ``@ros2_lv/<domain>/**``, each token split on ``/``
  and read field by field (entity kinds ``NN``/``MP``, ``%`` for ``/``, the QoS
  string split as rmw_zenoh's ``keyexpr_to_qos`` does);
* the GID: XXH3-128 of the publisher's token (the value's low 64 bits first).

The same peer subscribes to the native ``navkf/<vehicle>/estimate`` key (its
JSON read with ``json``): every odometry must carry that estimate's numbers.
The daemon is a subprocess on a free loopback port, Zenoh over TCP; every wait is
bounded and the daemon is killed in ``finally``.
"""

from __future__ import annotations

import itertools
import json
import signal
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore

from navkf.client import Client
from tests.conftest import daemon_env, free_port, kill_process, navkf_argv
from tests.deploy.conftest import Router

VEHICLE = "r2"
DOMAIN = 7
COLLECT_S = 5.0
ODOMETRY = "/r2/navkf/odometry"
BIAS = "/r2/navkf/accel_bias"
STATUS = "/r2/navkf/status"
TYPES = {
    ODOMETRY: "nav_msgs/msg/Odometry",
    BIAS: "geometry_msgs/msg/Vector3Stamped",
    STATUS: "diagnostic_msgs/msg/DiagnosticArray",
}
TS = get_typestore(Stores.ROS2_JAZZY)


def dds_name(msgtype: str) -> str:
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


@dataclass
class Heard:
    key: str
    payload: bytes
    attachment: bytes | None
    received_ns: int


@dataclass
class Ros2Run:
    heard: dict[str, list[Heard]] = field(default_factory=dict)
    native: list[dict[str, object]] = field(default_factory=list)
    native_status: list[dict[str, object]] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)
    daemon_zids: list[str] = field(default_factory=list)
    gone: set[str] = field(default_factory=set)
    echo_lines: list[str] = field(default_factory=list)
    client_graph: list[tuple[str, str, str]] = field(default_factory=list)
    client_received: int = 0
    client_missed: int = -1
    rc: int | None = None
    stderr: str = ""


def peer_session(port: int) -> zenoh.Session:
    config = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "peer",
                "listen": {"endpoints": []},
                "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    return zenoh.open(config)


@pytest.fixture(scope="module")
def ros2_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Ros2Run]:
    tmp = tmp_path_factory.mktemp("ros2")
    port = free_port()
    config = tmp / "navkf.toml"
    config.write_text(
        f"""
        [vehicle]
        name = "{VEHICLE}"
        [sources.sim]
        driver = "sim"
        seed = 11
        aid_rate_hz = 2.0
        [zenoh]
        listen = ["tcp/127.0.0.1:{port}"]
        [log]
        enabled = false
        [ros2]
        domain_id = {DOMAIN}
        frame_id = "odom"
        child_frame_id = "imu_link"
        """,
        encoding="utf-8",
    )
    run = Ros2Run()
    lock = threading.Lock()
    err_path = tmp / "stderr.txt"
    with open(err_path, "wb") as err:
        daemon = subprocess.Popen(
            navkf_argv("run", "--config", config, "--ros2"),
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=daemon_env(),
        )
    session = peer_session(port)
    try:

        def on_data(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            key = str(sample.key_expr)
            att = sample.attachment.to_bytes() if sample.attachment is not None else None
            with lock:
                run.heard.setdefault(key, []).append(
                    Heard(key, sample.payload.to_bytes(), att, now)
                )

        def on_native(sample: zenoh.Sample) -> None:
            with lock:
                run.native.append(json.loads(sample.payload.to_bytes()))

        def on_native_status(sample: zenoh.Sample) -> None:
            with lock:
                run.native_status.append(json.loads(sample.payload.to_bytes()))

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                with lock:
                    run.gone.add(str(sample.key_expr))

        subs = [session.declare_subscriber(f"{DOMAIN}{topic}/*/*", on_data) for topic in TYPES]
        subs.append(session.declare_subscriber(f"navkf/{VEHICLE}/estimate", on_native))
        subs.append(session.declare_subscriber(f"navkf/{VEHICLE}/status", on_native_status))
        lv_sub = session.liveliness().declare_subscriber(f"@ros2_lv/{DOMAIN}/**", on_token)
        # wait for the graph to show up (at most 30 s: a loaded machine imports slowly)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(run.tokens) < 4:
            replies = session.liveliness().get(f"@ros2_lv/{DOMAIN}/**", timeout=1.0)
            run.tokens = sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)
            time.sleep(0.1)
        assert len(run.tokens) == 4, f"tokens: {run.tokens}"
        run.daemon_zids = [str(z) for z in session.info.peers_zid()]
        with lock:
            run.heard.clear()  # from here on: a window of everything, gap-free
            run.native.clear()
        time.sleep(COLLECT_S)
        # the public client and `navkf echo --ros2`, on the same graph
        endpoint = f"tcp/127.0.0.1:{port}"
        with Client(endpoint) as nk:
            run.client_graph = [(e.kind, e.node, e.topic) for e in nk.ros2_graph(DOMAIN, 5.0)]
            with nk.subscribe_ros2(ODOMETRY, domain_id=DOMAIN) as sub:
                t0 = time.monotonic()
                while time.monotonic() - t0 < 1.5:
                    sub.get(0.1)
                run.client_received, run.client_missed = sub.received, sub.missed
        echo = subprocess.run(
            navkf_argv(
                "echo",
                "--connect",
                endpoint,
                "--ros2",
                ODOMETRY,
                "--domain-id",
                str(DOMAIN),
                "--count",
                "3",
                "--json",
            ),
            capture_output=True,
            text=True,
            timeout=60,
            env=daemon_env(),
            check=False,
        )
        assert echo.returncode == 0, echo.stderr
        run.echo_lines = echo.stdout.splitlines()
        with lock:
            heard = {k: list(v) for k, v in run.heard.items()}
            native = list(run.native)
        daemon.send_signal(signal.SIGTERM)
        run.rc = daemon.wait(timeout=30)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(run.gone) < 4:
            time.sleep(0.05)
        run.heard, run.native = heard, native
        lv_sub.undeclare()
        for sub in subs:
            sub.undeclare()
    finally:
        kill_process(daemon)
        session.close()  # type: ignore[no-untyped-call]
    run.stderr = err_path.read_text("utf-8", errors="replace")
    yield run


def heard_on(run: Ros2Run, topic: str) -> list[Heard]:
    keys = [k for k in run.heard if k.startswith(f"{DOMAIN}{topic}/")]
    assert len(keys) == 1, f"one data key expected for {topic}: {keys}"
    return run.heard[keys[0]]


slow = pytest.mark.slow


@slow
def test_daemon_exits_cleanly(ros2_run: Ros2Run) -> None:
    assert ros2_run.rc == 0, ros2_run.stderr
    assert "Traceback" not in ros2_run.stderr
    assert f"ROS 2 node /{VEHICLE}/navkf on domain {DOMAIN}" in ros2_run.stderr


@slow
def test_data_keys_name_the_type_and_its_rihs01_hash(ros2_run: Ros2Run) -> None:
    for topic, msgtype in TYPES.items():
        (key,) = {h.key for h in heard_on(ros2_run, topic)}
        chunks = key.split("/")
        assert chunks[0] == str(DOMAIN)
        assert "/" + "/".join(chunks[1:-2]) == topic
        assert chunks[-2] == dds_name(msgtype)
        assert chunks[-1] == TS.hash_rihs01(msgtype)


@slow
def test_odometry_at_100hz_without_a_sequence_gap(ros2_run: Ros2Run) -> None:
    heard = heard_on(ros2_run, ODOMETRY)
    assert len(heard) >= 0.6 * 100 * COLLECT_S  # real time on a loaded machine: loose
    fields = [struct.unpack("<qqB16s", h.attachment or b"") for h in heard]
    seqs = [f[0] for f in fields]
    assert all(b - a == 1 for a, b in itertools.pairwise(seqs)), "a sequence number was skipped"
    assert {f[2] for f in fields} == {16}
    assert len({f[3] for f in fields}) == 1  # one publisher GID
    # source timestamps: the wall clock at publication, before arrival, in order
    for h, f in zip(heard, fields, strict=True):
        assert 0 <= h.received_ns - f[1] < 1_000_000_000
    assert all(b[1] > a[1] for a, b in itertools.pairwise(fields))


@slow
def test_odometry_carries_the_navkf_estimate(ros2_run: Ros2Run) -> None:
    by_stamp = {
        e["stamp"]["sec"] * 1_000_000_000 + e["stamp"]["nsec"]: e  # type: ignore[index]
        for e in ros2_run.native
    }
    heard = heard_on(ros2_run, ODOMETRY)
    biases = {}
    for h in heard_on(ros2_run, BIAS):
        msg = TS.deserialize_cdr(h.payload, TYPES[BIAS])
        assert msg.header.frame_id == "imu_link"
        biases[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = msg.vector
    matched = with_bias = 0
    for h in heard:
        assert h.payload[:4] == b"\x00\x01\x00\x00"  # CDR little-endian
        msg = TS.deserialize_cdr(h.payload, TYPES[ODOMETRY])
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        est = by_stamp.get(stamp)
        if est is None:
            continue  # the native key's window began a message later or earlier
        matched += 1
        assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "imu_link")
        assert msg.pose.pose.position.x == est["position_m"]
        assert msg.twist.twist.linear.x == est["velocity_mps"]
        assert msg.pose.covariance[0] == est["position_std_m"] ** 2  # type: ignore[operator]
        assert msg.twist.covariance[0] == est["velocity_std_mps"] ** 2  # type: ignore[operator]
        assert msg.pose.covariance[7] > 1e6  # y: not estimated, a large variance
        bias = biases.get(stamp)
        if bias is not None:  # the window's last odometry may have come before its bias
            assert bias.x == est["accel_bias_mps2"]
            with_bias += 1
    assert matched >= len(heard) - 5
    assert with_bias >= matched - 2


@slow
def test_status_as_diagnostics(ros2_run: Ros2Run) -> None:
    heard = heard_on(ros2_run, STATUS)
    assert len(heard) >= 3  # 1 Hz over the window
    seqs = [struct.unpack("<qqB16s", h.attachment or b"")[0] for h in heard]
    assert all(b - a == 1 for a, b in itertools.pairwise(seqs))
    levels = {"ok": 0, "degraded": 1, "dead_reckoning": 1, "initializing": 1, "invalid": 2}
    native = {
        s["stamp"]["sec"] * 1_000_000_000 + s["stamp"]["nsec"]: s  # type: ignore[index]
        for s in ros2_run.native_status
    }
    checked = 0
    for h in heard:
        msg = TS.deserialize_cdr(h.payload, TYPES[STATUS])
        (entry,) = msg.status
        assert entry.name == f"/{VEHICLE}/navkf"
        assert entry.hardware_id == VEHICLE
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        status = native.get(stamp)
        if status is None:
            continue
        checked += 1
        assert entry.level == levels[str(status["status"])]
        values = {kv.key: kv.value for kv in entry.values}
        counters = status["counters"]
        assert isinstance(counters, dict)
        assert int(values["inputs"]) == counters["inputs"]
        assert int(values["ros2_odometry_put"]) == counters["ros2_odometry_put"] > 0
        assert counters["ros2_put_errors"] == counters["ros2_encode_errors"] == 0
    assert checked >= 2


def split_qos(text: str) -> dict[str, str]:
    """rmw_zenoh's keyexpr_to_qos: 6 ':' parts, history/deadline/lifespan/liveliness by ','."""
    parts = text.split(":")
    assert len(parts) == 6
    history, deadline, lifespan, liveliness = (p.split(",") for p in parts[2:6])
    assert (len(history), len(deadline), len(lifespan), len(liveliness)) == (2, 2, 2, 3)
    return {
        "reliability": parts[0],
        "durability": parts[1],
        "history": history[0],
        "depth": history[1],
        "deadline": ",".join(deadline),
        "lifespan": ",".join(lifespan),
        "liveliness": ",".join(liveliness),
    }


@slow
def test_liveliness_tokens_field_by_field(ros2_run: Ros2Run) -> None:
    (zid,) = ros2_run.daemon_zids  # the peer's only peer is the daemon
    nodes, publishers = [], []
    for token in ros2_run.tokens:
        chunks = token.split("/")
        assert chunks[0] == "@ros2_lv"
        assert chunks[1] == str(DOMAIN)
        assert chunks[2] == zid
        assert chunks[3] == "0"  # the node's id in its context
        assert chunks[6] == "%"  # no SROS2 enclave: "/" mangled
        assert chunks[7] == f"%{VEHICLE}"  # namespace "" → "/<vehicle>", mangled
        assert chunks[8] == "navkf"
        (nodes if chunks[5] == "NN" else publishers).append(chunks)
    (node,) = nodes
    assert len(node) == 9 and node[4] == "0"
    assert {p[5] for p in publishers} == {"MP"}
    assert len({p[4] for p in publishers}) == 3  # distinct entity ids
    by_topic = {p[9].replace("%", "/"): p for p in publishers}
    assert set(by_topic) == set(TYPES)
    for topic, chunks in by_topic.items():
        assert len(chunks) == 13
        assert chunks[10] == dds_name(TYPES[topic])
        assert chunks[11] == TS.hash_rihs01(TYPES[topic])
        qos = split_qos(chunks[12])
        # RELIABLE and VOLATILE and KEEP_LAST are rmw_zenoh's defaults (empty); depth 10
        assert qos == {
            "reliability": "",
            "durability": "",
            "history": "",
            "depth": "10",
            "deadline": ",",
            "lifespan": ",",
            "liveliness": ",,",
        }


@slow
def test_attachment_gid_is_the_hash_of_the_publishers_token(ros2_run: Ros2Run) -> None:
    for topic in TYPES:
        publishers = [t for t in ros2_run.tokens if t.split("/")[5] == "MP"]
        (token,) = [t for t in publishers if t.split("/")[9].replace("%", "/") == topic]
        value = int.from_bytes(xxhash.xxh3_128_digest(token.encode()), "big")
        gid = (value & (2**64 - 1)).to_bytes(8, "little") + (value >> 64).to_bytes(8, "little")
        (attached,) = {
            struct.unpack("<qqB16s", h.attachment or b"")[3] for h in heard_on(ros2_run, topic)
        }
        assert attached == gid


@slow
def test_tokens_are_withdrawn_at_shutdown(ros2_run: Ros2Run) -> None:
    assert ros2_run.gone == set(ros2_run.tokens)


@slow
def test_client_and_echo_see_the_graph(ros2_run: Ros2Run) -> None:
    assert sorted(ros2_run.client_graph) == sorted(
        [("NN", "navkf", ""), *(("MP", "navkf", t) for t in TYPES)]
    )
    assert ros2_run.client_received >= 50  # 1.5 s at 100 Hz, loosely
    assert ros2_run.client_missed == 0
    assert len(ros2_run.echo_lines) == 3
    lines = [json.loads(line) for line in ros2_run.echo_lines]
    assert {line["type"] for line in lines} == {"nav_msgs/msg/Odometry"}
    assert {line["topic"] for line in lines} == {ODOMETRY}
    seqs = [line["sequence_number"] for line in lines]
    assert all(b == a + 1 for a, b in itertools.pairwise(seqs))
    assert lines[0]["message"]["header"]["frame_id"] == "odom"
    assert len(lines[0]["message"]["pose"]["covariance"]) == 36
    assert len(bytes.fromhex(lines[0]["publisher_gid"])) == 16


def test_echo_refuses_a_topic_that_is_not_fully_qualified() -> None:
    done = subprocess.run(
        navkf_argv("echo", "--ros2", "odometry", "--connect", "tcp/127.0.0.1:1"),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2
    assert "--ros2" in done.stderr and "fully qualified topic" in done.stderr
    assert "Traceback" not in done.stderr


@slow
@pytest.mark.parametrize("topology", ["router", "peer"])
def test_a_late_subscriber_is_served_and_unwatched_topics_cost_nothing(
    topology: str, tmp_path: Path
) -> None:
    """A ROS 2 subscriber that joins while the daemon runs, alone on ``~/odometry``.

    ``router``: rmw_zenoh's topology — a router, the daemon a peer of it, the
    subscriber the router's client. ``peer``: the subscriber connects to the
    daemon. Either way it is served from when it joins, without a sequence gap,
    and Zenoh's matching status holds through the router too: before anyone
    subscribes nothing is sent, and ``~/accel_bias``, never subscribed, never is.
    """
    daemon_endpoint = f"tcp/127.0.0.1:{free_port()}"
    router_endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = f'["{router_endpoint}"]' if topology == "router" else "[]"
    config = tmp_path / "navkf.toml"
    config.write_text(
        f"""
        [vehicle]
        name = "{VEHICLE}"
        [zenoh]
        listen = ["{daemon_endpoint}"]
        connect = {connect}
        [log]
        enabled = false
        [ros2]
        enabled = true
        namespace = "/via/{topology}"
        """,
        encoding="utf-8",
    )
    router = Router(router_endpoint, None)
    if topology == "router":
        router.start()
    daemon = subprocess.Popen(
        navkf_argv("run", "--config", config, "--duration", "40"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=daemon_env(),
    )
    seqs: list[int] = []
    statuses: list[dict[str, object]] = []
    before: dict[str, int] = {}
    try:
        mode, endpoint = (
            ("client", router_endpoint)
            if topology == "router"
            else (
                "peer",
                daemon_endpoint,
            )
        )
        session = zenoh.open(
            zenoh.Config.from_json5(
                json.dumps(
                    {
                        "mode": mode,
                        "listen": {"endpoints": []},
                        "connect": {"endpoints": [endpoint]},
                        "scouting": {"multicast": {"enabled": False}},
                    }
                )
            )
        )
        try:
            # the daemon is up (its native status flows) before the ROS subscriber joins
            status_sub = session.declare_subscriber(
                f"navkf/{VEHICLE}/status",
                lambda s: statuses.append(json.loads(s.payload.to_bytes())),
            )
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and len(statuses) < 2:
                time.sleep(0.05)
            assert len(statuses) >= 2, f"no status from the daemon ({topology})"
            counters = statuses[-1]["counters"]
            assert isinstance(counters, dict)
            before = dict(counters)
            sub = session.declare_subscriber(
                f"0/via/{topology}/navkf/odometry/{dds_name(TYPES[ODOMETRY])}/*",
                lambda s: seqs.append(struct.unpack("<q", s.attachment.to_bytes()[:8])[0]),
            )
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and len(seqs) < 200:
                time.sleep(0.05)
            statuses.clear()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and not statuses:
                time.sleep(0.05)
            sub.undeclare()
            status_sub.undeclare()
        finally:
            session.close()  # type: ignore[no-untyped-call]
    finally:
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(timeout=30)
        finally:
            kill_process(daemon)
            router.stop()
    assert len(seqs) >= 200, f"{len(seqs)} odometry messages ({topology})"
    assert seqs[0] > 100, seqs[:3]  # numbered from the daemon's start, heard from the subscriber's
    gaps = [(a, b) for a, b in itertools.pairwise(seqs) if b - a != 1]
    assert not gaps, f"sequence gaps {gaps[:5]} in {len(seqs)} from {seqs[0]}"
    after = statuses[-1]["counters"]
    assert isinstance(after, dict)
    ros2_before = {k: v for k, v in before.items() if k.startswith("ros2_")}
    ros2_after = {k: v for k, v in after.items() if k.startswith("ros2_")}
    why = f"{topology}: before {ros2_before}, after {ros2_after}"
    assert after["ros2_odometry_put"] >= before["ros2_odometry_put"] + 200, why
    assert after["ros2_put_errors"] == 0, why
    assert before["ros2_odometry_put"] == 0, why  # nobody listened yet: nothing sent
    assert after["ros2_accel_bias_put"] == 0, why  # never subscribed: never encoded nor sent
