"""Signing on a running daemon: counts in ``navkf echo --key 'navkf/*/status'``; the key nowhere.

``navkf run`` (subprocess) with a signed mavlink source on UDP 127.0.0.1 gets a
signed stream plus unsigned, wrongly signed and replayed packets; a ``navkf
echo`` subprocess reads its status over Zenoh (TCP loopback). The key's bytes
must not appear in that status, the daemon's stderr, or its MCAP log.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from navkf.client import Client
from navkf.drivers.mavlink.signing import signing_timestamp
from tests.conftest import free_port, free_udp_port
from tests.drivers.mavlink.packets import G, Sender

pytestmark = pytest.mark.slow  # ~8 s

VEHICLE = "signed"
KEY = bytes.fromhex("5a" * 4 + "c3" * 4 + "17" * 8 + "e8" * 16)


def test_signed_stream_accepted_the_rest_counted_in_the_status(tmp_path: Path) -> None:
    key_file = tmp_path / "fc.key"
    key_file.write_text(KEY.hex() + "\n")
    udp_port = free_udp_port()
    zenoh_port = free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    log_dir = tmp_path / "logs"
    config = tmp_path / "navkf.toml"
    config.write_text(
        f"""
        [vehicle]
        name = "{VEHICLE}"
        [sources.fc]
        driver = "mavlink"
        url = "udpin:127.0.0.1:{udp_port}"
        signing_key = "{key_file}"
        allow_unsigned = ["HEARTBEAT"]
        [zenoh]
        listen = ["{endpoint}"]
        [log]
        dir = "{log_dir}"
        """,
        encoding="utf-8",
    )
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "wb") as err:
        daemon = subprocess.Popen(
            [sys.executable, "-m", "navkf", "run", "--config", str(config)],
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=env,
        )
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = ("127.0.0.1", udp_port)
    now = signing_timestamp(time.time_ns())
    signed = Sender(key=KEY, timestamp=now)
    forger = Sender(key=bytes(32), timestamp=now + 1000)
    plain = Sender()
    status: dict[str, object] = {}
    try:
        with Client(endpoint) as nk:
            assert nk.watch(VEHICLE).wait(VEHICLE, True, timeout_s=30), "daemon never became alive"
        kept: list[bytes] = []
        t0 = time.monotonic()
        for k in range(200):  # 2 s at 100 Hz
            time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))
            t_us = 50_000_000 + k * 10_000
            packet = signed.highres_imu(t_us, (0.0, 0.0, -G))
            kept.append(packet)
            tx.sendto(packet, target)
            if k % 10 == 0:
                tx.sendto(plain.heartbeat(), target)  # allowed unsigned
                tx.sendto(plain.highres_imu(t_us + 1, (0.0, 0.0, -G - 5.0)), target)
                tx.sendto(forger.highres_imu(t_us + 2, (0.0, 0.0, -G - 5.0)), target)
                tx.sendto(kept[k // 2], target)  # an old signed packet, replayed
        echo = subprocess.run(
            [sys.executable, "-m", "navkf", "echo", "--connect", endpoint,
             "--key", "navkf/*/status", "--count", "2", "--json"],
            capture_output=True, text=True, timeout=30, env=env, check=False,
        )  # fmt: skip
        daemon.send_signal(signal.SIGTERM)
        rc = daemon.wait(timeout=30)
    finally:
        tx.close()
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait(timeout=10)
    assert echo.returncode == 0, echo.stderr
    status = json.loads(echo.stdout.splitlines()[-1])
    fc = status["sources"]["fc"]  # type: ignore[index]
    assert fc["signing"] is True
    assert fc["rejected_by_reason"] == {"unsigned": 20, "bad_signature": 20, "replayed": 20}
    assert fc["signed_accepted"] == 200 and fc["unsigned_allowed"] == 20
    assert fc["messages"]["HIGHRES_IMU"]["mapped"] == 200
    assert rc == 0
    stderr = err_path.read_text("utf-8", errors="replace")
    (log,) = sorted(log_dir.glob("*.mcap"))
    blob = log.read_bytes() + stderr.encode() + echo.stdout.encode()
    for form in (KEY, KEY.hex().encode(), KEY.hex().upper().encode()):
        assert form not in blob
    assert str(key_file).encode() in log.read_bytes()  # the config is logged: its path, not the key
