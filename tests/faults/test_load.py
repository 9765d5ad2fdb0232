"""Load: an accelerometer at 10× its rate for 10 s into `navkf run` over MAVLink UDP.

A stationary vehicle at 100 m streams HIGHRES_IMU at 100 Hz, then at 1 kHz for
10 s (the burst), then 100 Hz again, with GPS_RAW_INT at 5 Hz throughout; the
filter runs at the sensor's rate (``filter_rate_hz = 1000``), so the daemon
estimates, publishes and logs 1000 estimates a second during the burst. Nothing
may be lost without a counter saying so: every packet received, every sample
logged and fed, consecutive ``seq`` in the log and at a subscriber, no bus or
log-queue drop. Latency is printed, never asserted (benchmarks/soak.py
measures it properly). Neighbours: ``tests/drivers/mavlink/test_driver.py``
(a 2000-packet burst into the driver alone), ``tests/service/test_stress.py``
(a stop with a whole burst on the bus).
"""

from __future__ import annotations

import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from navkf.client import Client, Message
from navkf.core.samples import AccelSample, Estimate, PositionFix
from tests.conftest import free_port, free_udp_port
from tests.drivers.mavlink.packets import G, Sender
from tests.faults._daemon import (
    Daemon,
    encoded,
    estimates_of,
    log_records,
    seq_gaps,
    statuses_of,
    write_config,
)

pytestmark = pytest.mark.slow  # ≈ 16 s

VEHICLE = "load"
ALT_M = 100.0
PHASES = ((2.0, 100), (10.0, 1000), (1.0, 100))  # (seconds, IMU rate Hz)
BOOT_US = 60_000_000


def test_a_10x_burst_for_10_s_loses_no_estimate(tmp_path: Path) -> None:
    udp_port = free_udp_port()
    port = free_port()
    log_dir = tmp_path / "logs"
    config = write_config(
        tmp_path / "navkf.toml",
        vehicle=VEHICLE,
        source={"driver": "mavlink", "url": f"udpin:127.0.0.1:{udp_port}"},
        log_dir=log_dir,
        zenoh={"listen": [f"tcp/127.0.0.1:{port}"]},
        extra="[filter]\nfilter_rate_hz = 1000.0\n",
    )
    s = Sender(system=1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    latency_ms: list[float] = []
    received: list[Estimate] = []
    lock = threading.Lock()

    def on_estimate(message: Message) -> None:
        if isinstance(message.sample, Estimate):
            with lock:
                received.append(message.sample)
                latency_ms.append((message.received_ns - message.sample.stamp_ns) * 1e-6)

    sent = {"imu": 0, "gps": 0}
    with Daemon(config) as daemon, Client(f"tcp/127.0.0.1:{port}") as client:
        assert client.wait_alive(VEHICLE, 30.0), daemon.stderr
        sub = client.subscribe(VEHICLE, callback=on_estimate)
        time.sleep(0.5)  # the subscription reaches the daemon before the first estimate
        t0 = time.monotonic_ns()
        t_ns, next_gps_ns = 0, 0
        for duration_s, rate_hz in PHASES:
            end_ns = t_ns + round(duration_s * 1e9)
            period_ns = round(1e9 / rate_hz)
            while t_ns < end_ns:
                delay = t0 + t_ns - time.monotonic_ns()
                if delay > 0:
                    time.sleep(delay * 1e-9)
                tx.sendto(
                    s.highres_imu(BOOT_US + t_ns // 1000, (0.0, 0.0, -G)),
                    ("127.0.0.1", udp_port),
                )
                sent["imu"] += 1
                if t_ns >= next_gps_ns:
                    tx.sendto(
                        s.gps_raw_int(BOOT_US + t_ns // 1000, 47.0, 8.0, ALT_M, v_acc_mm=800),
                        ("127.0.0.1", udp_port),
                    )
                    sent["gps"] += 1
                    next_gps_ns += 200_000_000
                t_ns += period_ns
        behind_s = (time.monotonic_ns() - t0 - t_ns) * 1e-9
        time.sleep(1.0)
        rc = daemon.signal(signal.SIGTERM)
        time.sleep(0.2)
        missed = sub.missed
    tx.close()
    assert rc == 0, daemon.stderr
    assert behind_s < 2.0, f"the sender fell {behind_s:.1f} s behind: not a 10x burst"
    records = log_records(sorted(log_dir.glob("*.mcap"))[0])
    final = statuses_of(records)[-1]
    c, src = final.counters, final.sources["src"]
    assert src["messages"]["HIGHRES_IMU"]["received"] == sent["imu"], src["messages"]
    assert src["messages"]["GPS_RAW_INT"]["received"] == sent["gps"]
    assert src["rejected"] == 0, src.get("rejected_by_reason")
    # bounded queues: none overflowed (their counters would say so)
    assert c["bus_dropped"] == 0 and c["log_dropped"] == 0 and c["log_errors"] == 0, c
    logged_inputs = [x for _, x in records if isinstance(x, AccelSample | PositionFix)]
    assert len(logged_inputs) == sent["imu"] + sent["gps"] == c["inputs"]
    logged = estimates_of(records)
    assert seq_gaps(e.seq for e in logged) == [] and logged[0].seq == 1
    assert len(logged) == c["estimates"] >= sent["imu"] - 2
    # the subscriber got every estimate, in order
    assert missed == 0 and seq_gaps(e.seq for e in received) == []
    assert encoded(received) == encoded(logged[received[0].seq - 1 : received[-1].seq])
    assert len(received) >= len(logged) - 5
    assert {e.status for e in logged[-50:]} == {"ok"}
    assert [e.position_m for e in logged[-50:]] == pytest.approx([ALT_M] * 50, abs=2.0)
    lat = np.array(latency_ms)
    print(
        f"burst: {sent['imu']} IMU packets ({PHASES[1][1]} Hz for {PHASES[1][0]:g} s), "
        f"{len(logged)} estimates logged, {len(received)} received, 0 lost; "
        f"sensor stamp → subscriber p50 {np.percentile(lat, 50):.2f} ms, "
        f"p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.1f} ms"
    )
