"""Hostile input over links and the network (issue 25), each through the real daemon or CLI.

The attackers are independent of navkf's code: raw sockets (TCP, UDP) on
loopback, pymavlink packets built by hand, a raw WebSocket client. Every
process is killed in a ``finally`` (``Daemon``), every wait has a deadline.
Figures are printed (``-s``), never asserted; docs/reliability.md ("Hostile
input", "Links and network") holds them.
"""

from __future__ import annotations

import contextlib
import os
import pty
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from navkf.client import Client
from navkf.drivers.mavlink.signing import signing_timestamp
from tests.conftest import free_port, free_udp_port, on_a_terminal, run_navkf
from tests.drivers.mavlink.packets import G, Sender
from tests.faults._daemon import (
    Daemon,
    env,
    estimates_of,
    log_records,
    seq_gaps,
    statuses_of,
    write_config,
)

VEHICLE = "hostile"
SIM = {"driver": "sim", "seed": 3}


@pytest.fixture(autouse=True)
def _own_state_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Signing state (the daemons inherit the environment) in the test's folder, never $HOME."""
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))


def _wait(predicate: object, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.02)
    return False


def _reachable(host: str, port: int) -> bool:
    """A raw TCP connect: does anything accept on ``host:port``?"""
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


# -- item 2: a listen address in any spelling is loopback or one interface's ------------------

# spellings of "every interface" the resolver (inet_aton / getaddrinfo) accepts. Only ever
# handed to `navkf run --check`, which validates the config and returns before any session
# or socket exists: nothing in this file listens on them (or on the multicast one)
ZENOH_WILDCARDS = (
    "tcp/0:{port}",
    "tcp/0x0:{port}",
    "tcp/0000.0.0.0:{port}",
    "tcp/0.0.0.0:{port}",
    "tcp/[::ffff:0.0.0.0]:{port}",
    "tcp/[::ffff:0:0]:{port}",
    "tcp/[::]:{port}",
    "tcp/[0:0:0:0:0:0:0:0]:{port}",
    "tcp/224.0.0.1:{port}",  # multicast
    "tcp/255.255.255.255:{port}",  # broadcast
)
FOXGLOVE_WILDCARDS = (
    "[::ffff:0.0.0.0]:{port}",
    "[::ffff:0:0]:{port}",
    "[::]:{port}",
    "0.0.0.0:{port}",
    "0:{port}",
    "0x0:{port}",
)
ZENOH_LOOPBACK = ("tcp/127.0.0.1:{port}", "tcp/127.1:{port}", "tcp/localhost:{port}")


def _zenoh_config(tmp: Path, listen: str, *, foxglove: str | None = None) -> Path:
    extra = f'[foxglove]\nenabled = true\nlisten = "{foxglove}"\n' if foxglove else ""
    return write_config(
        tmp / "navkf.toml",
        vehicle=VEHICLE,
        source=SIM,
        log_dir=None,
        zenoh={"listen": [listen]},
        extra=extra,
    )


@pytest.mark.parametrize("spelling", ZENOH_WILDCARDS)
def test_zenoh_listen_on_every_interface_is_refused_in_any_spelling(
    tmp_path: Path, spelling: str
) -> None:
    port = free_port()
    endpoint = spelling.format(port=port)
    config = _zenoh_config(tmp_path, endpoint)
    done = run_navkf("run", "--check", "--config", config)
    assert done.returncode == 2, (endpoint, done.stdout, done.stderr)
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"navkf: config error: {config}: zenoh.listen[0]: "), line
    assert repr(endpoint) in line and "Traceback" not in done.stderr


@pytest.mark.parametrize("spelling", FOXGLOVE_WILDCARDS)
def test_foxglove_listen_on_every_interface_is_refused_in_any_spelling(
    tmp_path: Path, spelling: str
) -> None:
    zport, fport = free_port(), free_port()
    listen = spelling.format(port=fport)
    config = _zenoh_config(tmp_path, f"tcp/127.0.0.1:{zport}", foxglove=listen)
    done = run_navkf("run", "--check", "--config", config)
    assert done.returncode == 2, (listen, done.stdout, done.stderr)
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"navkf: config error: {config}: foxglove.listen: {listen!r}: "), line


@pytest.mark.parametrize("spelling", ZENOH_LOOPBACK)
def test_zenoh_listen_on_loopback_passes_in_any_spelling(tmp_path: Path, spelling: str) -> None:
    endpoint = spelling.format(port=free_port())
    done = run_navkf("run", "--check", "--config", _zenoh_config(tmp_path, endpoint))
    assert done.returncode == 0, (endpoint, done.stderr)


@pytest.mark.parametrize(
    ("zenoh", "foxglove"),
    [("tcp/0x0:{z}", None), ("tcp/127.0.0.1:{z}", "[::ffff:0:0]:{f}")],
    ids=["zenoh-0x0", "foxglove-mapped"],
)
def test_a_wildcard_spelling_never_binds_beyond_loopback(
    tmp_path: Path, zenoh: str, foxglove: str | None
) -> None:
    """The attacker's view: 127.0.0.2 reaches a wildcard bind, never a 127.0.0.1 one."""
    zport, fport = free_port(), free_port()
    listen = zenoh.format(z=zport)
    fox = foxglove.format(f=fport) if foxglove else None
    target = fport if fox else zport
    t0 = time.monotonic()
    with Daemon(_zenoh_config(tmp_path, listen, foxglove=fox)) as daemon:
        exited = _wait(lambda: daemon.proc.poll() is not None, 20.0)
        exposed = _reachable("127.0.0.2", target)
        rc = daemon.proc.poll()
        stderr = daemon.stderr
    print(f"{listen} {fox}: exit {rc} in {time.monotonic() - t0:.2f} s, 127.0.0.2 open {exposed}")
    assert not exposed, f"{listen} / {fox} reachable from 127.0.0.2"
    assert exited and rc == 2, stderr
    assert "navkf: config error:" in stderr and "Traceback" not in stderr


# -- item 5: SIGHUP (the terminal closed) is a stop that finishes the log ---------------------


def test_sighup_after_the_terminal_closed_finishes_the_log(tmp_path: Path) -> None:
    port = free_port()
    log_dir = tmp_path / "logs"
    config = write_config(
        tmp_path / "navkf.toml",
        vehicle=VEHICLE,
        source=SIM,
        log_dir=log_dir,
        zenoh={"listen": [f"tcp/127.0.0.1:{port}"]},
    )
    master, slave = pty.openpty()  # stderr on a terminal: the live status line is written
    seen: list[int] = []
    try:
        with Client(f"tcp/127.0.0.1:{port}") as client:
            client.subscribe(VEHICLE, callback=lambda m: seen.append(m.sample.seq))
            proc = subprocess.Popen(
                [sys.executable, "-m", "navkf", "run", "--config", str(config)],
                stdin=subprocess.DEVNULL,
                stdout=slave,
                stderr=slave,
                env=env(),
            )
            try:
                assert _wait(lambda: len(seen) >= 200, 40.0), "no estimates"
                peak = _vm(proc.pid, "VmHWM")
                os.close(master)  # the terminal goes away: writes to it now fail
                master = -1
                t0 = time.monotonic()
                proc.send_signal(signal.SIGHUP)
                rc = proc.wait(timeout=30)
                stop_s = time.monotonic() - t0
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(timeout=10)
    finally:
        os.close(slave)
        if master >= 0:
            os.close(master)
    print(f"SIGHUP → exit {rc} in {stop_s:.2f} s; daemon peak RSS {peak:.0f} MB")
    assert rc == 0, f"SIGHUP → {rc}"
    logs = sorted(log_dir.glob("*.mcap"))
    assert len(logs) == 1, logs
    logged = estimates_of(log_records(logs[0]))  # finished and clean, else it raises
    assert len(logged) >= 200 and logged[0].seq == 1
    assert seq_gaps(e.seq for e in logged) == []


# -- item 9: terminal escapes from the wire are shown escaped, never interpreted ---------------

HOSTILE_VEHICLE = "\x1b[31mred\x1b[0m"
HOSTILE_SOURCE = "\x1b]0;owned\x07imu\u202e"  # a window title, a bell, a bidi override


def _echo_on_a_terminal(port: int, *args: str) -> tuple[int, str]:
    return on_a_terminal(
        ["echo", "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "20", *args], timeout_s=60
    )


def test_echo_shows_escapes_from_the_wire_escaped_on_a_terminal(tmp_path: Path) -> None:
    """A raw zenoh peer (not navkf's client) publishes under a key made of escape codes."""
    import json
    import threading

    import zenoh

    from navkf.core import wire
    from navkf.core.samples import Status

    port = free_port()
    config = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "peer",
                "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    estimate = json.dumps(
        {
            "stamp": {"sec": 1, "nsec": 0},
            "seq": 7,
            "position_m": 1.0,
            "velocity_mps": 0.0,
            "accel_bias_mps2": 0.0,
            "position_std_m": 0.5,
            "velocity_std_mps": 0.1,
            "accel_bias_std_mps2": 0.01,
            "status": "ok",
            "approach": "closed_loop",
        }
    ).encode()
    status = wire.encode(
        Status(stamp_ns=1, status="ok", sources={HOSTILE_SOURCE: {"rate_hz": 100.0}})
    )
    session = zenoh.open(config)
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            session.put(f"navkf/{HOSTILE_VEHICLE}/estimate", estimate)
            session.put(f"navkf/{HOSTILE_VEHICLE}/status", status)
            stop.wait(0.05)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        rc, out = _echo_on_a_terminal(port, "--count", "3")
        rc_status, out_status = _echo_on_a_terminal(port, "--key", "navkf/*/status", "--count", "2")
        rc_json, out_json = _echo_on_a_terminal(port, "--count", "1", "--json")
    finally:
        stop.set()
        thread.join(timeout=5)
        session.close()
    assert rc == 0 and rc_status == 0 and rc_json == 0, (out, out_status, out_json)
    for text in (out, out_status, out_json):
        assert "\x1b[31m" not in text and "\x1b]0;" not in text and "\x07" not in text
        assert "\u202e" not in text
    # shown, escaped, on every line: the user sees what was sent, and nothing else moved
    assert out.count("\\x1b[31mred\\x1b[0m  #7  ") == 3, out
    assert out_status.count("\\x1b]0;owned\\x07imu\\u202e 100.0 Hz") == 2, out_status
    line = out_json.strip().splitlines()[-1]
    assert json.loads(line)["vehicle"] == HOSTILE_VEHICLE  # JSON-escaped, the value kept


# -- item 1: no cheap packet selects the MAVLink vehicle --------------------------------------

LAT, LON = 47.397742, 8.545594


def _mavlink_daemon_config(tmp: Path, udp_port: int, zport: int, **source: object) -> Path:
    return write_config(
        tmp / "navkf.toml",
        vehicle=VEHICLE,
        source={"driver": "mavlink", "url": f"udpin:127.0.0.1:{udp_port}", **source},
        log_dir=tmp / "logs",
        zenoh={"listen": [f"tcp/127.0.0.1:{zport}"]},
    )


def _wait_bound(daemon: Daemon, zport: int) -> None:
    """The daemon is up (its liveliness token seen): its UDP socket is bound by then."""
    with Client(f"tcp/127.0.0.1:{zport}") as client:
        assert client.wait_alive(VEHICLE, 30.0), daemon.stderr
    time.sleep(0.3)


def _stream_vehicle(tx: socket.socket, udp_port: int, sender: Sender, seconds: float) -> int:
    """A stationary vehicle in real time: HIGHRES_IMU 100 Hz, GPS_RAW_INT 5 Hz, HEARTBEAT 1 Hz."""
    n = round(seconds * 100)
    t0 = time.monotonic()
    for k in range(n):
        delay = t0 + k * 0.01 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        t_us = 5_000_000 + k * 10_000
        packets = [sender.highres_imu(t_us, (0.0, 0.0, -G))]
        if k % 20 == 0:
            packets.append(sender.gps_raw_int(t_us, LAT, LON, 100.0))
        if k % 100 == 0:
            packets.append(sender.heartbeat())
        for packet in packets:
            tx.sendto(packet, ("127.0.0.1", udp_port))
    return n


def _final_source(log_dir: Path) -> tuple[dict[str, Any], list[str], int]:
    (path,) = sorted(log_dir.glob("*.mcap"))
    records = log_records(path)
    statuses = statuses_of(records)
    events = [e for st in statuses for e in st.events]
    return statuses[-1].sources["src"], events, len(estimates_of(records))


def test_an_unsigned_heartbeat_first_does_not_capture_a_signed_link(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))  # signing state: not $HOME
    key = bytes(range(32))
    key_file = tmp_path / "key.bin"
    key_file.write_bytes(key)
    udp_port, zport = free_udp_port(), free_port()
    config = _mavlink_daemon_config(
        tmp_path,
        udp_port,
        zport,
        signing_key=str(key_file),
        allow_unsigned=["HEARTBEAT", "RADIO_STATUS"],  # the docs' own example
    )
    attacker, vehicle = Sender(system=99), Sender(system=1, key=key)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with Daemon(config) as daemon:
            _wait_bound(daemon, zport)
            for k in range(5):  # before the vehicle's first packet: heartbeats and an IMU
                tx.sendto(attacker.heartbeat(), ("127.0.0.1", udp_port))
                tx.sendto(
                    attacker.highres_imu(1_000 * (k + 1), (0, 0, -G)), ("127.0.0.1", udp_port)
                )
            t0 = time.monotonic()
            sent = _stream_vehicle(tx, udp_port, vehicle, 3.0)
            time.sleep(1.2)  # one more status
            peak = _vm(daemon.proc.pid, "VmHWM")
            rc = daemon.signal(signal.SIGTERM)
    finally:
        tx.close()
    assert rc == 0, daemon.stderr
    src, events, n_estimates = _final_source(tmp_path / "logs")
    imu = src["messages"]["HIGHRES_IMU"]
    print(
        f"signed link, unsigned HEARTBEAT first: system {src['system_id']}, "
        f"{imu.get('mapped')} of {sent} IMU mapped, {n_estimates} estimates, "
        f"{time.monotonic() - t0:.1f} s, peak RSS {peak:.0f} MB, exit {rc}"
    )
    assert src["system_id"] == 1, src
    assert "other_system" not in src.get("rejected_by_reason", {}), src["rejected_by_reason"]
    assert imu["rejected"] == {"unsigned": 5}, imu  # the attacker's, refused by signing
    assert imu["mapped"] >= sent - 5, imu  # every signed one (a few may be in flight)
    assert n_estimates >= 0.9 * sent
    assert (
        sum(
            "following MAVLink system 1 (the first signed sensor stream heard)" in e for e in events
        )
        == 1
    ), events


def test_a_few_forged_sensor_packets_first_lose_to_the_vehicle_within_a_second(
    tmp_path: Path,
) -> None:
    udp_port, zport = free_udp_port(), free_port()
    config = _mavlink_daemon_config(tmp_path, udp_port, zport)
    attacker, vehicle = Sender(system=99), Sender(system=1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with Daemon(config) as daemon:
            _wait_bound(daemon, zport)
            tx.sendto(attacker.heartbeat(), ("127.0.0.1", udp_port))
            for k in range(3):
                tx.sendto(
                    attacker.highres_imu(1_000 * (k + 1), (0, 0, -G)), ("127.0.0.1", udp_port)
                )
            sent = _stream_vehicle(tx, udp_port, vehicle, 4.0)
            time.sleep(1.2)
            peak = _vm(daemon.proc.pid, "VmHWM")
            rc = daemon.signal(signal.SIGTERM)
    finally:
        tx.close()
    assert rc == 0, daemon.stderr
    src, events, n_estimates = _final_source(tmp_path / "logs")
    imu = src["messages"]["HIGHRES_IMU"]
    lost = imu.get("rejected", {}).get("other_system", 0)
    print(
        f"no signing, 3 forged IMU first: system {src['system_id']}, switches "
        f"{src['vehicle_switches']}, vehicle IMU lost before the takeover {lost} of {sent}, "
        f"{n_estimates} estimates, peak RSS {peak:.0f} MB, exit {rc}"
    )
    assert src["system_id"] == 1 and src["vehicle_switches"] == 1, src
    # the takeover comes at the end of the first 1 s window: ≤ 100 of the vehicle's packets
    assert 50 <= lost <= 130, imu
    assert imu["mapped"] >= sent - lost - 5 and n_estimates >= 0.6 * sent
    takeover = [e for e in events if "now following MAVLink system 1 instead of 99" in e]
    assert len(takeover) == 1, events


# -- item 6: signing availability: the future capped, timestamps outlive a restart -------------

KEY = bytes.fromhex("6b" * 16 + "d2" * 16)
TEN_YEARS = 10 * 365 * 86400 * 100_000  # in signing units (10 µs)


def _signed_daemon(tmp: Path, udp_port: int, zport: int) -> Path:
    key_file = tmp / "fc.key"
    key_file.write_bytes(KEY)
    return _mavlink_daemon_config(tmp, udp_port, zport, signing_key=str(key_file))


def test_one_signed_packet_from_the_far_future_does_not_lock_the_stream_out(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))  # the default state file
    udp_port, zport = free_udp_port(), free_port()
    config = _signed_daemon(tmp_path, udp_port, zport)
    now = signing_timestamp(time.time_ns())
    # correctly signed (a ground station with a wrong clock, or a leaked key): 10 years ahead
    future = Sender(system=1, key=KEY, timestamp=now + TEN_YEARS)
    vehicle = Sender(system=1, key=KEY)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with Daemon(config) as daemon:
            _wait_bound(daemon, zport)
            tx.sendto(future.highres_imu(1_000, (0, 0, -G)), ("127.0.0.1", udp_port))
            sent = _stream_vehicle(tx, udp_port, vehicle, 3.0)
            time.sleep(1.2)
            peak = _vm(daemon.proc.pid, "VmHWM")
            rc = daemon.signal(signal.SIGTERM)
    finally:
        tx.close()
    assert rc == 0, daemon.stderr
    src, events, n_estimates = _final_source(tmp_path / "logs")
    reasons = src.get("rejected_by_reason", {})
    print(
        f"signed packet 10 years ahead first: rejected {reasons}, {n_estimates} estimates of "
        f"{sent} IMU sent, peak RSS {peak:.0f} MB, exit {rc}"
    )
    assert reasons == {"future": 1}, reasons
    assert src["messages"]["HIGHRES_IMU"]["mapped"] >= sent - 5
    assert n_estimates >= 0.9 * sent
    future_events = [e for e in events if "ahead of the local clock" in e]
    assert len(future_events) == 1 and "refused as `future`" in future_events[0], events


def test_packets_captured_before_a_restart_are_replays_after_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    state = tmp_path / "state"
    monkeypatch.setenv("XDG_STATE_HOME", str(state))
    udp_port, zport = free_udp_port(), free_port()
    config = _signed_daemon(tmp_path, udp_port, zport)
    vehicle = Sender(system=1, key=KEY)
    captured: list[bytes] = []

    class Tap:  # the attacker records every packet on the air
        def sendto(self, packet: bytes, address: tuple[str, int]) -> None:
            captured.append(packet)
            tx.sendto(packet, address)

    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with Daemon(config, name="first") as daemon:
            _wait_bound(daemon, zport)
            sent = _stream_vehicle(Tap(), udp_port, vehicle, 2.0)  # type: ignore[arg-type]
            time.sleep(0.3)
            assert daemon.signal(signal.SIGTERM) == 0, daemon.stderr
        for path in (tmp_path / "logs").glob("*.mcap"):
            path.rename(path.with_suffix(".first"))
        with Daemon(config, name="second") as daemon:  # restarted within the minute
            _wait_bound(daemon, zport)
            t0 = time.monotonic()
            for packet in captured:  # the replay, at the recorded pace
                tx.sendto(packet, ("127.0.0.1", udp_port))
                time.sleep(0.002)
            replay_s = time.monotonic() - t0
            fresh = _stream_vehicle(tx, udp_port, vehicle, 1.5)  # the vehicle goes on
            time.sleep(1.2)
            peak = _vm(daemon.proc.pid, "VmHWM")
            rc = daemon.signal(signal.SIGTERM)
    finally:
        tx.close()
    assert rc == 0, daemon.stderr
    src, _events, n_estimates = _final_source(tmp_path / "logs")
    reasons = src.get("rejected_by_reason", {})
    print(
        f"restart, {len(captured)} captured packets replayed in {replay_s:.1f} s: rejected "
        f"{reasons}, {n_estimates} estimates (from the {fresh} fresh IMU packets), "
        f"peak RSS {peak:.0f} MB, exit {rc}"
    )
    assert reasons == {"replayed": len(captured)}, reasons
    assert src["signing_state_loaded"] == 1
    (state_file,) = (state / "navkf" / "signing").glob("*.json")  # the default place
    assert KEY not in state_file.read_bytes() and KEY.hex() not in state_file.read_text()
    assert sent == 200 and src["messages"]["HIGHRES_IMU"]["mapped"] >= fresh - 5
    assert 0.9 * fresh <= n_estimates <= fresh + 5


# -- item 4: the Foxglove view bounds connections, message size and slow clients ---------------

WS_KEY = "dGhlIHNhbXBsZSBub25jZQ=="  # RFC 6455's sample nonce


def _foxglove_daemon(tmp: Path) -> tuple[Path, int, int]:
    zport, wport = free_port(), free_port()
    config = write_config(
        tmp / "navkf.toml",
        vehicle=VEHICLE,
        source=SIM,
        log_dir=tmp / "logs",
        zenoh={"listen": [f"tcp/127.0.0.1:{zport}"]},
        extra=f'[foxglove]\nenabled = true\nlisten = "127.0.0.1:{wport}"\n',
    )
    return config, zport, wport


def _raw_handshake(port: int, rcvbuf: int | None = None) -> socket.socket:
    """An HTTP upgrade by hand (no WebSocket library): the attacker's own client."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    sock.settimeout(10)
    sock.connect(("127.0.0.1", port))
    sock.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {WS_KEY}\r\n"
            "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = sock.recv(4096)
        if not chunk:
            break
        head += chunk
    status = head.split(b"\r\n", 1)[0]
    if b" 101 " not in status:
        sock.close()
        raise ConnectionRefusedError(status.decode(errors="replace"))
    return sock


def _masked_frame(payload: bytes, *, opcode: int, fin: bool, declared: int | None = None) -> bytes:
    """One client frame (RFC 6455 §5.2), masked with a zero key; ``declared``: a lying length."""
    length = len(payload) if declared is None else declared
    head = bytes([(0x80 if fin else 0) | opcode])
    if length < 126:
        head += bytes([0x80 | length])
    elif length < 1 << 16:
        head += bytes([0x80 | 126]) + length.to_bytes(2, "big")
    else:
        head += bytes([0x80 | 127]) + length.to_bytes(8, "big")
    return head + b"\0\0\0\0" + payload


def _close_code(sock: socket.socket) -> int | None:
    """The code of the server's close frame (unmasked, RFC 6455 §5.5.1), if one comes in 5 s."""
    sock.settimeout(5)
    data = b""
    try:
        while len(data) < 1 << 20:
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
            at = data.find(b"\x88\x02")
            if at < 0:
                at = data.find(b"\x88")
            if at >= 0 and len(data) >= at + 4 and data[at + 1] & 0x7F >= 2:
                return int.from_bytes(data[at + 2 : at + 4], "big")
    except OSError:
        pass
    return None


def _vm(pid: int, field: str) -> float:
    """``VmRSS`` / ``VmHWM`` of a process, MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise AssertionError(field)


def _status_of(zport: int) -> dict[str, Any]:
    from navkf.core.samples import Status

    with Client(f"tcp/127.0.0.1:{zport}") as client:
        status = client.latest(VEHICLE, "status", timeout_s=10)
    assert isinstance(status, Status)
    return status.counters


def test_foxglove_connections_and_unfinished_messages_are_bounded(tmp_path: Path) -> None:
    config, zport, wport = _foxglove_daemon(tmp_path)
    opened: list[socket.socket] = []
    with Daemon(config, "--foxglove") as daemon:
        try:
            assert _wait(lambda: _reachable("127.0.0.1", wport), 30), daemon.stderr
            rss0 = _vm(daemon.proc.pid, "VmRSS")
            refused = 0
            for _ in range(12):  # more than any viewer needs
                try:
                    opened.append(_raw_handshake(wport))
                except ConnectionRefusedError as exc:
                    assert "503" in str(exc), exc
                    refused += 1
            # every admitted connection starts a 60 MB text message, 64 kB per fragment
            t0 = time.monotonic()
            chunk = b"a" * 65536
            closed = 0
            for sock in opened:
                try:
                    sock.sendall(_masked_frame(chunk, opcode=0x1, fin=False))
                    for _ in range(60 * 16):
                        sock.sendall(_masked_frame(chunk, opcode=0x0, fin=False))
                except OSError:
                    pass  # the server aborted it: the rest never left
                closed += _close_code(sock) == 1009
            elapsed = time.monotonic() - t0
            rss1, peak = _vm(daemon.proc.pid, "VmRSS"), _vm(daemon.proc.pid, "VmHWM")
            for sock in opened:
                sock.close()
            time.sleep(1.5)  # a status with the counters
            counters = _status_of(zport)
            rc = daemon.signal(signal.SIGTERM)
        finally:
            for sock in opened:
                sock.close()
    print(
        f"foxglove: 12 connections → {len(opened)} admitted, {refused} refused (503); "
        f"{closed} 60 MB fragmented messages cut off in {elapsed:.2f} s; RSS {rss0:.0f} → "
        f"{rss1:.0f} MB (peak {peak:.0f} MB); counters "
        f"{ {k: v for k, v in counters.items() if k.startswith('foxglove_')} }; exit {rc}"
    )
    assert rss1 - rss0 < 50, (rss0, rss1)  # was 8 × 60 MB
    assert (len(opened), refused) == (8, 4)
    assert closed == 8 and counters.get("foxglove_too_big") == 8
    assert counters.get("foxglove_refused") == 4
    assert rc == 0, daemon.stderr
    assert "Traceback" not in daemon.stderr


def test_stalled_foxglove_clients_are_dropped_and_the_library_stays_quiet(tmp_path: Path) -> None:
    import json

    from websockets.sync.client import connect

    config, zport, wport = _foxglove_daemon(tmp_path)
    stalled = []
    with Daemon(config, "--foxglove") as daemon, contextlib.ExitStack() as viewers:
        try:
            assert _wait(lambda: _reachable("127.0.0.1", wport), 30), daemon.stderr
            for _ in range(8):  # subscribe to everything, then never read again
                sock = socket.create_connection(("127.0.0.1", wport), timeout=10)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
                ws = viewers.enter_context(
                    connect(
                        f"ws://127.0.0.1:{wport}",
                        sock=sock,
                        subprotocols=["foxglove.sdk.v1"],  # type: ignore[list-item]
                        max_queue=1,
                        open_timeout=10,
                        ping_interval=None,
                        close_timeout=0.1,
                    )
                )
                channels: list[int] = []
                deadline = time.monotonic() + 10
                while len(channels) < 4 and time.monotonic() < deadline:
                    message = json.loads(ws.recv(timeout=10))
                    if message["op"] == "advertise":
                        channels += [c["id"] for c in message["channels"]]
                subs = [{"id": i, "channelId": c} for i, c in enumerate(channels)]
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                stalled.append(ws)
            t0 = time.monotonic()
            dropped = _wait(lambda: _status_of(zport).get("foxglove_slow_dropped", 0) >= 8, 60)
            drop_s = time.monotonic() - t0
            for ws in stalled:  # what is left: gone at once, no goodbye (a killed viewer)
                with contextlib.suppress(OSError):
                    linger = b"\1\0\0\0\0\0\0\0"
                    ws.socket.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, linger)
                    ws.socket.close()
            time.sleep(2.0)
            counters = _status_of(zport)
            rc = daemon.signal(signal.SIGTERM)
        finally:
            for ws in stalled:
                with contextlib.suppress(OSError):
                    ws.socket.close()
    lines = daemon.stderr.strip().splitlines()
    print(
        f"foxglove: 8 stalled subscribe-all clients dropped in {drop_s:.1f} s "
        f"(foxglove_slow_dropped {counters.get('foxglove_slow_dropped')}, clients now "
        f"{counters.get('foxglove_clients')}); daemon stderr {len(lines)} lines; exit {rc}"
    )
    assert dropped, {k: v for k, v in counters.items() if k.startswith("foxglove_")}
    assert counters.get("foxglove_clients") == 0
    assert rc == 0, daemon.stderr
    assert len(lines) < 20, lines[:30]
    assert not any("Broken pipe" in line or "Error sending" in line for line in lines), lines
