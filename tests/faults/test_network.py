"""Network faults: the Zenoh router restarts; a subscriber stops reading.

Both with `navkf run` as a subprocess and Zenoh on TCP loopback only. The
router is ``tests/deploy/router_main.py`` in its own process (the suite's
router, ``tests.deploy.conftest.Router``); the daemon and this process's
subscriber are its clients. Timings are printed, never asserted: what is
asserted is that estimation never stopped (consecutive ``seq`` in the log)
and that the other subscriber kept receiving. Neighbour: the same outages on
network namespaces as root in ``tests/deploy/test_multihost.py``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from navkf.client import Client, Message
from navkf.core.samples import Estimate
from tests.conftest import free_port
from tests.deploy.conftest import Router
from tests.faults._daemon import (
    Daemon,
    encoded,
    env,
    estimates_of,
    log_records,
    seq_gaps,
    statuses_of,
    write_config,
)

pytestmark = pytest.mark.slow

VEHICLE = "net"


class Collector:
    def __init__(self) -> None:
        self.estimates: list[Estimate] = []
        self.arrival_ns: list[int] = []
        self._lock = threading.Lock()

    def __call__(self, message: Message) -> None:
        if isinstance(message.sample, Estimate):
            with self._lock:
                self.estimates.append(message.sample)
                self.arrival_ns.append(message.received_ns)

    def wait(self, n: int, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(self.estimates) < n:
            time.sleep(0.02)
        return len(self.estimates) >= n


def test_router_restart_publishing_resumes_and_estimation_never_stopped(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = Router(endpoint, None)
    log_dir = tmp_path / "logs"
    config = write_config(
        tmp_path / "navkf.toml",
        vehicle=VEHICLE,
        source={"driver": "sim", "seed": 2},
        log_dir=log_dir,
        zenoh={"mode": "client", "connect": [endpoint], "listen": []},
    )
    router.start()
    try:
        with Daemon(config) as daemon, Client(endpoint, mode="client") as client:
            rx = Collector()
            client.subscribe(VEHICLE, callback=rx)
            assert rx.wait(200, 40.0), daemon.stderr
            router.stop()
            stopped = time.monotonic()
            n_before = len(rx.estimates)
            last_seq = rx.estimates[-1].seq
            time.sleep(1.5)
            assert daemon.proc.poll() is None, daemon.stderr
            router.start()
            restarted = time.monotonic()
            resumed = rx.wait(n_before + 200, 30.0)
            after = rx.estimates[n_before:]
            assert resumed, f"no estimates after the router restart: {daemon.stderr}"
            first_after = rx.arrival_ns[n_before] * 1e-9 - (time.time() - time.monotonic())
            rc = daemon.signal(signal.SIGTERM)
    finally:
        router.stop()
    assert rc == 0, daemon.stderr
    assert "Traceback" not in daemon.stderr
    assert after[0].seq > last_seq + 100  # 1.5 s without a router: those were not delivered
    assert seq_gaps(e.seq for e in after) == []
    records = log_records(sorted(log_dir.glob("*.mcap"))[0])
    logged = estimates_of(records)
    assert seq_gaps(e.seq for e in logged) == [], "estimation stopped during the outage"
    assert encoded(after) == encoded(logged[after[0].seq - 1 : after[-1].seq])
    final = statuses_of(records)[-1].counters
    assert final["zenoh_router_losses"] >= 1 and final["zenoh_router_outage_ms"] >= 1000, final
    print(
        f"router down {restarted - stopped:.2f} s; first estimate {first_after - restarted:+.2f} s "
        f"after its restart (seq {after[0].seq}; {after[0].seq - last_seq - 1} not delivered "
        f"while down); log gap-free; outage in status {final['zenoh_router_outage_ms']} ms"
    )


STALL_S = 8.0


def test_a_subscriber_that_stops_reading_never_blocks_the_service(tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_dir = tmp_path / "logs"
    config = write_config(
        tmp_path / "navkf.toml",
        vehicle=VEHICLE,
        # 1000 estimates/s (≈ 0.4 MB/s): the stalled reader's TCP buffers fill within seconds
        source={"driver": "sim", "seed": 3, "rate_hz": 1000.0, "aid_rate_hz": 10.0},
        log_dir=log_dir,
        zenoh={"listen": [endpoint]},
        extra="[filter]\nfilter_rate_hz = 1000.0\n",
    )
    echo_out = tmp_path / "echo.jsonl"
    with Daemon(config) as daemon, Client(endpoint) as client:
        rx = Collector()
        sub = client.subscribe(VEHICLE, callback=rx)
        assert rx.wait(500, 40.0), daemon.stderr
        with open(echo_out, "wb") as out:
            echo = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "navkf",
                    "echo",
                    "--connect",
                    endpoint,
                    "--json",
                    "--vehicle",
                    VEHICLE,
                    "--timeout",
                    "0",
                ],
                stdout=out,
                stderr=subprocess.DEVNULL,
                env=env(),
            )
        try:
            deadline = time.monotonic() + 20.0
            while echo_out.stat().st_size < 10_000 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert echo_out.stat().st_size >= 10_000, "echo never received"
            time.sleep(2.0)
            n_stall = len(rx.estimates)
            echo.send_signal(signal.SIGSTOP)  # it stops reading: its sockets fill up
            time.sleep(STALL_S)
            n_resume = len(rx.estimates)
            echo.send_signal(signal.SIGCONT)
            time.sleep(2.0)
        finally:
            echo.kill()
            echo.wait(timeout=10)
        rc = daemon.signal(signal.SIGTERM)
        time.sleep(0.2)
        missed = sub.missed
    assert rc == 0, daemon.stderr
    logged = estimates_of(log_records(sorted(log_dir.glob("*.mcap"))[0]))
    assert seq_gaps(e.seq for e in logged) == [], "the service stalled or lost estimates"
    during = rx.estimates[n_stall:n_resume]
    # the other subscriber kept receiving all along, at the full rate
    assert len(during) >= 0.8 * 1000 * STALL_S, len(during)
    assert seq_gaps(e.seq for e in during) == []
    lat = (np.array(rx.arrival_ns) - np.array([e.stamp_ns for e in rx.estimates])) * 1e-6
    before, stalled = lat[:n_stall][-4000:], lat[n_stall:n_resume]
    echo_seqs = [json.loads(line)["seq"] for line in echo_out.read_text().splitlines() if line]
    echo_lost = sum(b - a - 1 for a, b in seq_gaps(echo_seqs) if b > a)
    print(
        f"stalled reader {STALL_S:g} s at 1000 estimates/s: other subscriber p50/p99 "
        f"{np.percentile(before, 50):.2f}/{np.percentile(before, 99):.2f} ms before, "
        f"{np.percentile(stalled, 50):.2f}/{np.percentile(stalled, 99):.2f} ms during; "
        f"missed {missed}; the stalled reader lost {echo_lost} of its estimates "
        f"(dropped for its link only); log gap-free ({len(logged)} estimates)"
    )
