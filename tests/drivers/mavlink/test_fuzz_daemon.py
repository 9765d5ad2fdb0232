"""≥ 100 000 mutated packets at a running ``navkf run`` with a mavlink source, then good ones.

The daemon is a real subprocess listening on UDP 127.0.0.1; a seeded sender
streams a stationary vehicle at 100 m (HIGHRES_IMU 100 Hz, GPS_RAW_INT 5 Hz,
paced in real time, sensor time = the sender's clock) and, during the fuzz
phase, about 110 mutated packets between consecutive IMU packets: random bytes,
bit flips, truncations, wrong CRCs, unknown ids, absurd values (NaN, ±inf,
1e30, latitudes out of range) and times going backwards. Afterwards only good
packets for 3 s, then SIGTERM. The daemon's own MCAP log is the evidence: the
rejects counted by reason in its status, and estimates from after the fuzz at
the vehicle's altitude.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from navkf.client import Client
from navkf.core.samples import Estimate, Status
from navkf.logs import LogReader
from tests.conftest import free_port, free_udp_port
from tests.drivers.mavlink.packets import G, Sender

VEHICLE = "fuzz"
ALT_M = 100.0
MUTATED = 110_000
FUZZ_S = 10.0
TAIL_S = 3.0
pytestmark = pytest.mark.slow  # ~15 s

KINDS = ("random", "bitflip", "truncate", "crc", "unknown_id", "absurd", "backwards")


def mutated_packets(
    rng: np.random.Generator, s: Sender, n: int
) -> tuple[list[bytes], dict[str, int]]:
    """``n`` bad packets of the seven kinds, round robin, and how many of each."""
    template = s.highres_imu(1_000_000, (0.0, 0.0, -G))
    absurd = [
        s.highres_imu(1_000_000, (float("nan"), 0.0, -G)),
        s.highres_imu(1_000_000, (0.0, float("inf"), -G)),
        s.highres_imu(1_000_000, (0.0, 0.0, -float("inf"))),
        s.highres_imu(1_000_000, (1e30, 0.0, -G)),
        s.gps_raw_int(1_000_000, 95.0, 8.0, ALT_M),  # latitude out of range
    ]
    out: list[bytes] = []
    counts = dict.fromkeys(KINDS, 0)
    for k in range(n):
        kind = KINDS[k % len(KINDS)]
        counts[kind] += 1
        if kind == "random":
            packet = bytearray(rng.bytes(int(rng.integers(1, 280))))
        elif kind == "bitflip":
            packet = bytearray(template)
            for _ in range(int(rng.integers(1, 6))):
                i = int(rng.integers(0, len(packet)))
                packet[i] ^= 1 << int(rng.integers(0, 8))
        elif kind == "truncate":
            packet = bytearray(template[: int(rng.integers(1, len(template)))])
        elif kind == "crc":
            packet = bytearray(template)
            packet[-2] ^= int(rng.integers(1, 256))
        elif kind == "unknown_id":
            packet = bytearray(template)
            packet[7:10] = int(rng.integers(60_000, 2**24)).to_bytes(3, "little")
        elif kind == "absurd":
            packet = bytearray(absurd[k // len(KINDS) % len(absurd)])
        else:
            packet = bytearray(b"")  # filled in at send time: needs the current sensor time
        out.append(bytes(packet))
    return out, counts


def test_a_daemon_survives_100k_mutated_packets_and_still_estimates(tmp_path: Path) -> None:
    rng = np.random.default_rng(20260909)
    s = Sender(system=1)
    bad, counts = mutated_packets(rng, s, MUTATED)
    assert sum(counts.values()) >= 100_000
    udp_port = free_udp_port()
    zenoh_port = free_port()
    log_dir = tmp_path / "logs"
    config = tmp_path / "navkf.toml"
    config.write_text(
        f"""
        [vehicle]
        name = "{VEHICLE}"
        [sources.fc]
        driver = "mavlink"
        url = "udpin:127.0.0.1:{udp_port}"
        [zenoh]
        listen = ["tcp/127.0.0.1:{zenoh_port}"]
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
    sent_good = 0
    try:
        with Client(f"tcp/127.0.0.1:{zenoh_port}") as nk:
            assert nk.watch(VEHICLE).wait(VEHICLE, True, timeout_s=30), "daemon never became alive"
        t0 = time.monotonic()
        boot_us = 300_000_000
        per_tick = MUTATED // round(FUZZ_S * 100) + 1
        next_bad = 0
        fuzz_end_wall_ns = 0
        k = 0
        while True:
            elapsed = time.monotonic() - t0
            if elapsed > FUZZ_S + TAIL_S + 5.0 or (
                next_bad >= MUTATED and elapsed > FUZZ_S + TAIL_S
            ):
                break
            due = t0 + k * 0.01
            if due > time.monotonic():
                time.sleep(due - time.monotonic())
            t_us = boot_us + k * 10_000
            tx.sendto(s.highres_imu(t_us, (0.0, 0.0, -G)), target)
            sent_good += 1
            if k % 20 == 0:
                tx.sendto(s.gps_raw_int(t_us, 47.0, 8.0, ALT_M, v_acc_mm=800), target)
                sent_good += 1
            for packet in bad[next_bad : next_bad + per_tick]:
                if not packet:  # time going backwards, by up to a second, and valid otherwise
                    back_us = int(rng.integers(1, 100)) * 10_000
                    packet = s.highres_imu(t_us - back_us, (0.0, 0.0, -G - 3.0))
                tx.sendto(packet, target)
            next_bad += per_tick
            if next_bad >= MUTATED and not fuzz_end_wall_ns:
                fuzz_end_wall_ns = time.time_ns()
            k += 1
        assert fuzz_end_wall_ns, "the sender could not send the mutated packets in time"
        daemon.send_signal(signal.SIGTERM)
        rc = daemon.wait(timeout=30)
    finally:
        tx.close()
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait(timeout=10)
    stderr = err_path.read_text("utf-8", errors="replace")
    assert rc == 0, stderr
    assert "Traceback" not in stderr
    (path,) = sorted(log_dir.glob("*.mcap"))
    with LogReader(path) as reader:
        records = list(reader.iter_samples())
    statuses = [x for _, x in records if isinstance(x, Status)]
    assert all(not st.sources["fc"]["finished"] for st in statuses[:-1])  # ended by SIGTERM only
    fc = statuses[-1].sources["fc"]
    reasons = fc["rejected_by_reason"]
    # every mutated packet the kernel delivered was rejected, none crashed the reader
    assert fc.get("errors", 0) == 0 and fc["link"] == "connected" and "last_error" not in fc
    assert fc["rejected"] >= 0.97 * MUTATED, reasons
    for reason in (
        "garbage",
        "truncated",
        "bad_crc",
        "unknown_id",
        "non_finite",
        "absurd_value",
        "time_backwards",
    ):
        assert reasons.get(reason, 0) > 0, (reason, reasons)
    assert reasons["unknown_id"] >= 0.97 * counts["unknown_id"]
    assert reasons["non_finite"] + reasons["absurd_value"] >= 0.97 * counts["absurd"]
    assert reasons["time_backwards"] >= 0.97 * counts["backwards"]
    # the mapping's notes reached the status events, each once
    events = [e for st in statuses for e in st.events]
    assert sum("fc: following MAVLink system 1" in e for e in events) == 1, events
    assert sum("taken as level" in e for e in events) == 1
    # the good packets all got through, and nothing accepted was a mutated one
    assert fc["messages"]["HIGHRES_IMU"]["mapped"] >= 0.97 * (sent_good * 20 // 21)
    # estimation went on: estimates logged after the fuzz, at the vehicle's altitude
    after = [
        x for t, x in records if isinstance(x, Estimate) and t > fuzz_end_wall_ns + 500_000_000
    ]
    assert len(after) >= 0.8 * 100 * (TAIL_S - 0.5)
    assert {e.status for e in after[-50:]} == {"ok"}
    assert [e.position_m for e in after[-50:]] == pytest.approx([ALT_M] * 50, abs=2.0)
    assert max(abs(e.velocity_mps) for e in after[-50:]) < 0.5
