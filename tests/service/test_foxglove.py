"""The Foxglove live view: `navkf run --foxglove` watched by a real WebSocket client.

One daemon run (module fixture, a subprocess: the simulator, Zenoh on a free
loopback TCP port with multicast scouting off, the Foxglove server on another
free port) is watched with the ``websockets`` package speaking the Foxglove
WebSocket protocol: subprotocol ``foxglove.sdk.v1``, ``serverInfo`` and
``advertise`` (JSON text), ``subscribe``, then binary message frames
(opcode 0x01, subscription id u32, log time u64 ns, JSON payload, little
endian). After SIGTERM the estimates received are compared with the daemon's
own MCAP log, by seq, field by field, byte for byte and log time for log time.
Every wait is bounded; the daemon is killed in ``finally``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import websockets
from mcap.reader import make_reader

from navkf.config.foxglove import FoxgloveSettings
from navkf.config.service import Overrides, load_config
from navkf.core import wire
from navkf.core.samples import AccelSample, Estimate, Status
from navkf.core.topics import (
    ACCEL_TOPIC,
    ESTIMATE_TOPIC,
    POSITION_TOPIC,
    STATUS_TOPIC,
    TRUTH_TOPIC,
    VELOCITY_TOPIC,
)
from navkf.errors import ConfigError, TransportError
from navkf.logs import LogReader
from navkf.service.foxglove import SUBPROTOCOL, LiveView
from tests.conftest import REPO, free_port
from tests.conftest import daemon_env as _env

VEHICLE = "fx1"
COLLECT_S = 3.0
EST_SUB, STATUS_SUB = 3, 9  # subscription ids chosen by the client
_FRAME = struct.Struct("<BIQ")  # opcode, subscription id, log time (ns)
LOGGED = {ACCEL_TOPIC, POSITION_TOPIC, TRUTH_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC}
"""What the daemon logs (the simulator's truth included): what it must serve."""


@dataclass
class Frame:
    sub_id: int
    log_time_ns: int
    payload: bytes


@dataclass
class FoxRun:
    log_dir: Path
    ws_port: int
    legacy_refused: str = ""
    subprotocol: str | None = None
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    frames: list[Frame] = field(default_factory=list)
    other_opcodes: list[int] = field(default_factory=list)
    closed_by_server: bool = False
    rc: int | None = None
    stderr: str = ""


async def _connect(url: str, protocol: str, deadline: float) -> Any:
    """Connect once the daemon listens (it imports and opens Zenoh first)."""
    while True:
        try:
            return await websockets.connect(url, subprotocols=[protocol], open_timeout=5)  # type: ignore[list-item]
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


async def _watch(run: FoxRun, daemon: subprocess.Popen[bytes]) -> None:
    url = f"ws://127.0.0.1:{run.ws_port}"
    deadline = time.monotonic() + 30
    # the legacy subprotocol: refused at the handshake (the known facts)
    try:
        legacy = await _connect(url, "foxglove.websocket.v1", deadline)
    except websockets.InvalidStatus as exc:
        run.legacy_refused = f"HTTP {exc.response.status_code}"
    else:
        await legacy.close()
    ws = await _connect(url, SUBPROTOCOL, deadline)
    try:
        run.subprotocol = ws.subprotocol
        while not set(run.channels) >= LOGGED and time.monotonic() < deadline:
            message = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if message["op"] == "serverInfo":
                run.server_info = message
            elif message["op"] == "advertise":
                run.channels.update({c["topic"]: c for c in message["channels"]})
        subscriptions = [
            {"id": EST_SUB, "channelId": run.channels[ESTIMATE_TOPIC]["id"]},
            {"id": STATUS_SUB, "channelId": run.channels[STATUS_TOPIC]["id"]},
        ]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        stop_at = time.monotonic() + COLLECT_S
        end = stop_at + 20  # SIGTERM, then what the shutdown still sends, until the server closes
        stopped = False
        while time.monotonic() < end:
            if not stopped and time.monotonic() >= stop_at:
                daemon.send_signal(signal.SIGTERM)
                stopped = True
            try:
                data = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            except websockets.ConnectionClosed:
                run.closed_by_server = True
                break
            if isinstance(data, str):
                continue  # later control messages (none expected)
            opcode, sub_id, log_time_ns = _FRAME.unpack_from(data)
            if opcode != 0x01:
                run.other_opcodes.append(opcode)
                continue
            run.frames.append(Frame(sub_id, log_time_ns, bytes(data[_FRAME.size :])))
    finally:
        await ws.close()


@pytest.fixture(scope="module")
def fox_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FoxRun]:
    tmp = tmp_path_factory.mktemp("foxglove")
    log_dir = tmp / "logs"
    config = tmp / "navkf.toml"
    ws_port = free_port()
    config.write_text(
        f"""
        [vehicle]
        name = "{VEHICLE}"
        [sources.sim]
        driver = "sim"
        seed = 11
        aid_rate_hz = 2.0
        [zenoh]
        listen = ["tcp/127.0.0.1:{free_port()}"]
        [log]
        dir = "{log_dir}"
        [foxglove]
        listen = "127.0.0.1:{ws_port}"
        """,
        encoding="utf-8",
    )
    run = FoxRun(log_dir, ws_port)
    err_path = tmp / "stderr.txt"
    with open(err_path, "wb") as err:
        daemon = subprocess.Popen(
            [sys.executable, "-m", "navkf", "run", "--config", str(config), "--foxglove"],
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=_env(),
        )
    try:
        asyncio.run(asyncio.wait_for(_watch(run, daemon), 90))
        run.rc = daemon.wait(timeout=30)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait(timeout=10)
    run.stderr = err_path.read_text("utf-8", errors="replace")
    yield run


def _logged(run: FoxRun) -> tuple[Path, dict[str, list[tuple[int, bytes]]]]:
    (path,) = sorted(run.log_dir.glob("*.mcap"))
    by_topic: dict[str, list[tuple[int, bytes]]] = {}
    with LogReader(path) as reader:
        assert reader.finished and not reader.problems
        for topic, log_time_ns, data in reader.iter_raw():
            by_topic.setdefault(topic, []).append((log_time_ns, data))
    return path, by_topic


slow = pytest.mark.slow


@slow
def test_the_daemon_serves_foxglove_and_stops_cleanly(fox_run: FoxRun) -> None:
    assert fox_run.rc == 0, fox_run.stderr
    assert "Traceback" not in fox_run.stderr
    assert f"foxglove ws://127.0.0.1:{fox_run.ws_port}" in fox_run.stderr
    assert fox_run.closed_by_server  # the server went away with the daemon
    assert fox_run.other_opcodes == []


@slow
def test_only_the_sdk_subprotocol_is_accepted(fox_run: FoxRun) -> None:
    assert fox_run.legacy_refused == "HTTP 400"
    assert fox_run.subprotocol == "foxglove.sdk.v1"
    assert fox_run.server_info["name"] == f"navkf {VEHICLE}"


@slow
def test_advertised_channels_are_the_logs_with_its_schemas(fox_run: FoxRun) -> None:
    path, _ = _logged(fox_run)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    logged = {
        ch.topic: (ch.message_encoding, summary.schemas[ch.schema_id])
        for ch in summary.channels.values()
    }
    assert set(logged) == LOGGED
    # every input a source may send is advertised (a GNSS Doppler's too); the log declares a
    # channel at its first message, and the simulator sends no velocity aid
    assert set(fox_run.channels) == LOGGED | {VELOCITY_TOPIC}
    for topic, channel in fox_run.channels.items():
        assert channel["encoding"] == "json"
        assert channel["schemaEncoding"] == "jsonschema"
        assert channel["schemaName"] == wire.TOPICS[topic].schema_name
        assert channel["schema"].encode() == wire.schema_bytes(topic)
        if topic in logged:
            encoding, schema = logged[topic]
            assert (encoding, schema.encoding) == ("json", "jsonschema")
            assert (schema.name, schema.data) == (channel["schemaName"], channel["schema"].encode())


def _fields(estimate: Estimate) -> tuple[object, ...]:
    """The estimate's fields with NaN made comparable (NaN != NaN would fail an equal pair)."""
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in estimate)


@slow
def test_estimates_received_equal_the_log_by_seq_field_by_field(fox_run: FoxRun) -> None:
    _, logged = _logged(fox_run)
    log_by_seq: dict[int, tuple[int, bytes, Estimate]] = {}
    for log_time_ns, data in logged[ESTIMATE_TOPIC]:
        sample = wire.decode(ESTIMATE_TOPIC, data)
        assert isinstance(sample, Estimate)
        log_by_seq[sample.seq] = (log_time_ns, data, sample)
    frames = [f for f in fox_run.frames if f.sub_id == EST_SUB]
    received = [wire.decode(ESTIMATE_TOPIC, f.payload) for f in frames]
    assert all(isinstance(e, Estimate) for e in received)
    seqs = [e.seq for e in received if isinstance(e, Estimate)]
    # ~3 s at 100 Hz plus the shutdown: not a handful, and none skipped or repeated
    assert len(seqs) > 150
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert seqs[-1] == max(log_by_seq), "the last estimates before the stop never arrived"
    for frame, estimate in zip(frames, received, strict=True):
        assert isinstance(estimate, Estimate)
        log_time_ns, data, logged_estimate = log_by_seq[estimate.seq]
        # every field; an initializing estimate's unknown position is NaN on both sides
        assert _fields(estimate) == _fields(logged_estimate)
        assert frame.payload == data  # the very bytes Zenoh and the log carry
        assert frame.log_time_ns == log_time_ns  # and the log's time: one layout fits both
    moving = [
        e.position_m for e in received if isinstance(e, Estimate) and math.isfinite(e.position_m)
    ]
    assert max(moving) - min(moving) > 0.1  # a live filter, not one message repeated


@slow
def test_status_frames_count_the_subscriptions_and_no_drops(fox_run: FoxRun) -> None:
    _, logged = _logged(fox_run)
    frames = [f for f in fox_run.frames if f.sub_id == STATUS_SUB]
    statuses = [wire.decode(STATUS_TOPIC, f.payload) for f in frames]
    assert 2 <= len(statuses) <= 6  # 1 Hz over ~3 s, plus the shutdown's
    assert [(f.log_time_ns, f.payload) for f in frames] == logged[STATUS_TOPIC][-len(frames) :]
    last = statuses[-1]
    assert isinstance(last, Status)
    assert last.counters["foxglove_subscriptions"] == 2
    assert last.counters["foxglove_dropped"] == 0 and last.counters["foxglove_errors"] == 0
    # what was sent: the estimates and the statuses before this one, nothing of the
    # channels nobody subscribed to (accel, position, truth)
    # (the status is made before the publisher thread sent the last ≤ 20 ms of estimates)
    sent = last.counters["foxglove_sent"]
    n_est = sum(1 for f in fox_run.frames if f.sub_id == EST_SUB)
    assert n_est + len(frames) - 1 - 10 <= sent <= n_est + len(frames) - 1
    assert last.counters["foxglove_queued"] > 2.5 * sent > 0  # inputs and truth queued, not sent


# -- start-up failures and configuration --------------------------------------------------------


def test_a_port_in_use_is_one_line_exit_1_and_no_log(tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run(
            [sys.executable, "-m", "navkf", "run", "--quiet", "--vehicle", "fx2",
             "--listen", f"tcp/127.0.0.1:{free_port()}", "--log-dir", str(tmp_path / "logs"),
             "--foxglove-listen", f"127.0.0.1:{port}", "--duration", "5"],
            capture_output=True, text=True, timeout=60, env=_env(),
        )  # fmt: skip
    assert done.returncode == 1, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(
        f"navkf: error: cannot start the Foxglove server on 127.0.0.1:{port}"
    )
    assert "Address already in use" in lines[0]
    assert not list((tmp_path / "logs").glob("*.mcap"))  # refused before the log was created


@pytest.mark.parametrize(
    ("listen", "host", "port"),
    [("127.0.0.1:8765", "127.0.0.1", 8765), ("[::1]:9001", "::1", 9001),
     ("localhost:0", "localhost", 0), ("192.168.1.10:65535", "192.168.1.10", 65535)],
)  # fmt: skip
def test_listen_is_host_colon_port(listen: str, host: str, port: int) -> None:
    config = load_config(overrides=Overrides(foxglove_listen=listen))
    assert config.foxglove == FoxgloveSettings(True, host, port)
    assert config.table["foxglove"] == {"enabled": True, "listen": listen}


@pytest.mark.parametrize(
    ("listen", "why"),
    [("127.0.0.1", "expected HOST:PORT"), ("127.0.0.1:65536", "expected HOST:PORT"),
     ("::1:8765", "expected HOST:PORT"), ("127.0.0.1:-1", "expected HOST:PORT"),
     ("0.0.0.0:8765", "every interface"), ("[::]:8765", "every interface"),
     ("example.com:8765", "not an IP address")],
)  # fmt: skip
def test_bad_listen_values_are_config_errors(listen: str, why: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(overrides=Overrides(foxglove_listen=listen))
    (problem,) = err.value.problems
    assert problem.startswith(f"foxglove.listen: {listen!r}: ") and why in problem


def test_default_is_off_on_loopback_and_check_round_trips(tmp_path: Path) -> None:
    default = load_config()
    assert default.foxglove == FoxgloveSettings(False, "127.0.0.1", 8765)
    done = subprocess.run(
        [sys.executable, "-m", "navkf", "run", "--check", "--foxglove"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert '[foxglove]\nenabled = true\nlisten = "127.0.0.1:8765"\n' in done.stdout
    again = tmp_path / "effective.toml"
    again.write_text(done.stdout, encoding="utf-8")
    assert load_config(again).foxglove == FoxgloveSettings(True, "127.0.0.1", 8765)
    bad = subprocess.run(
        [sys.executable, "-m", "navkf", "run", "--check", "--foxglove-listen", "0.0.0.0:1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2
    assert bad.stderr.startswith("navkf: config error: foxglove.listen: '0.0.0.0:1'")
    assert "Traceback" not in bad.stderr


# -- the live view in-process: drops, encoding, nothing for nobody ------------------------------


def test_a_full_buffer_drops_new_messages_and_counts_them() -> None:
    # a drain interval longer than the test: nothing leaves the buffer before close()
    live = LiveView("127.0.0.1", 0, name="t", topics=[ACCEL_TOPIC], maxsize=3, drain_interval_s=60)
    try:
        accepted = [live.offer((AccelSample(i, 0.5, "s"), i)) for i in range(5)]
    finally:
        live.close()
    assert accepted == [True, True, True, False, False]
    counters = live.counters()
    assert counters["foxglove_queued"] == 3 and counters["foxglove_dropped"] == 2
    assert counters["foxglove_sent"] == 0  # nobody subscribed: nothing encoded or sent


def test_input_samples_go_out_encoded_as_the_log_encodes_them() -> None:
    live = LiveView("127.0.0.1", 0, name="t", topics=[ACCEL_TOPIC, ESTIMATE_TOPIC])
    samples = [AccelSample(1_000_000_000 + 10_000_000 * k, 0.25 * k - 1.0, "sim") for k in range(5)]

    async def exchange() -> list[Frame]:
        async with websockets.connect(
            f"ws://127.0.0.1:{live.port}",
            subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
            open_timeout=5,
        ) as ws:
            channels: dict[str, int] = {}
            while ACCEL_TOPIC not in channels:
                message = json.loads(await asyncio.wait_for(ws.recv(), 5))
                channels |= {c["topic"]: c["id"] for c in message.get("channels", [])}
            sub = {"id": 42, "channelId": channels[ACCEL_TOPIC]}
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            for _ in range(100):  # the subscription reaches the server's channel (≤ 5 s)
                if live.counters()["foxglove_subscriptions"] == 1:
                    break
                await asyncio.sleep(0.05)
            for k, sample in enumerate(samples):
                live.offer((sample, 7_000 + k))
            live.offer((ESTIMATE_TOPIC, b'{"unsubscribed":1}', 9_000, 0))
            frames = []
            for _ in samples:
                data = await asyncio.wait_for(ws.recv(), 5)
                assert isinstance(data, bytes)
                opcode, sub_id, log_time_ns = _FRAME.unpack_from(data)
                assert opcode == 0x01
                frames.append(Frame(sub_id, log_time_ns, data[_FRAME.size :]))
            return frames

    try:
        frames = asyncio.run(asyncio.wait_for(exchange(), 30))
    finally:
        live.close()
    assert [f.sub_id for f in frames] == [42] * 5
    assert [f.log_time_ns for f in frames] == [7_000 + k for k in range(5)]
    assert [f.payload for f in frames] == [wire.encode(s) for s in samples]
    assert [wire.decode(ACCEL_TOPIC, f.payload) for f in frames] == samples
    assert live.counters()["foxglove_sent"] == 5  # the estimate nobody subscribed to: not sent


def test_a_second_server_on_the_same_port_is_a_transport_error() -> None:
    first = LiveView("127.0.0.1", 0, name="a", topics=[ACCEL_TOPIC])
    try:
        with pytest.raises(TransportError, match=r"^cannot start the Foxglove server on 127\.0"):
            LiveView("127.0.0.1", first.port, name="b", topics=[ACCEL_TOPIC])
    finally:
        first.close()


# -- docs ---------------------------------------------------------------------------------------


def test_the_config_keys_are_documented() -> None:
    text = (REPO / "docs" / "service.md").read_text("utf-8")
    for key in ("foxglove.enabled", "foxglove.listen"):
        assert f"| `{key}` |" in text, key


def _panel_ids(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) == {"direction", "first", "second", "splitPercentage"}, node
    assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
    return _panel_ids(node["first"]) + _panel_ids(node["second"])


def test_the_layout_plots_fields_that_exist() -> None:
    """docs/foxglove-layout.json: every path names a served field or a script's output field.

    (Not loaded into Foxglove here: checked against the schemas and its own scripts.)
    """
    layout = json.loads((REPO / "docs" / "foxglove-layout.json").read_text("utf-8"))
    configs: dict[str, dict[str, Any]] = layout["configById"]
    ids = _panel_ids(layout["layout"])
    assert sorted(ids) == sorted(configs)  # every panel placed once, nothing dangling
    assert {i.split("!")[0] for i in ids} == {"Plot", "StateTransitions", "RawMessages"}
    scripts: dict[str, str] = {}  # output topic → source
    for node in layout["userNodes"].values():
        source = node["sourceCode"]
        inputs_decl = re.search(r"export const inputs = (\[.*?\]);", source)
        output_decl = re.search(r'export const output = "(/studio_script/\w+)";', source)
        assert inputs_decl is not None and output_decl is not None
        assert set(json.loads(inputs_decl[1])) <= LOGGED, inputs_decl[1]
        output = output_decl[1]
        scripts[output] = source
    paths = [path["value"] for c in configs.values() for path in c.get("paths", [])] + [
        c["topicPath"] for c in configs.values() if "topicPath" in c
    ]
    assert len(paths) > 20
    used = set()
    for path in paths:
        topic, _, leaf = path.partition(".")
        if topic in scripts:
            # a field of the script's output type, and one it assigns
            assert re.search(rf"^\s+{leaf}\??: number;$", scripts[topic], re.M), path
            used.add(topic)
        else:
            assert topic in LOGGED, path
            assert leaf == "" or leaf in wire.schema(topic)["properties"], path
    assert used == set(scripts)  # no script runs for nothing
    for panel in ("position", "velocity", "bias"):  # the ±σ bands of each state
        values = [p["value"] for p in configs[f"Plot!navkf-{panel}"]["paths"]]
        assert sum(v.startswith("/studio_script/navkf_sigma.") for v in values) == 2, values


def test_the_sdks_log_lines_are_rate_limited_and_reworded(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from navkf.service.foxglove import RateLimit

    monkeypatch.setattr(RateLimit, "PERIOD_S", 0.2)
    monkeypatch.setattr(RateLimit, "suppressed", 0)
    logger = logging.getLogger("test.foxglove.sdk")
    limit = RateLimit()
    logger.addFilter(limit)
    try:
        with caplog.at_level(logging.WARNING, logger="test.foxglove.sdk"):
            for i in range(60):  # a burst: a failed send per message to a dead client
                logger.warning("Error sending message: Broken pipe (%d)", i)
            time.sleep(0.25)
            logger.warning("Error sending message: Broken pipe (last)")
    finally:
        logger.removeFilter(limit)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == RateLimit.BURST + 1 == 6, lines
    assert lines[0] == "foxglove live view (library): Error sending message: Broken pipe (0)"
    assert lines[-1].endswith("(last) [55 similar line(s) suppressed before this one]")
    assert RateLimit.suppressed == 55
