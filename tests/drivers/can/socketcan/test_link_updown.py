"""``ip link set down`` / ``up`` under a running daemon: counted, reopened, estimates resume.

A python-can sender (not navkf: ``can.Bus.send`` of navkf.dbc frames, 100 Hz,
real time, 12 s) feeds ``navkf run`` on its own vcan; 2 s in, the interface goes
down for 1 s (the sender's frames fail meanwhile and are lost), then up.
The daemon counts the loss (``link_lost``), reopens the bus (``reconnects``,
``bus_state`` back to ``active``, a ``CAN bus reopened`` event and one
stderr line of its own), and estimates resume at the sensor rate. Nothing of
python-can's own logging (``Created a socket`` on every reopen) reaches its
stderr.
"""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import can
import pytest

from navkf.estimator.config import NavigatorConfig
from tests.drivers.can.bursty import sensor_samples
from tests.drivers.can.live import run_can_daemon
from tests.drivers.can.socketcan.kernel import encode, vcan

IFACE = "vcanud0"
DURATION_S = 12.0
DOWN_AT_S, DOWN_FOR_S = 2.0, 1.0
ACCEL_ID = 288  # navkf.dbc's NAVKF_ACCEL


@pytest.mark.slow
def test_interface_down_and_up_while_running(tmp_path: Path) -> None:
    samples = sensor_samples(DURATION_S, aid_rate_hz=1.0)
    frames = encode("dbc", samples)
    t0_ns = samples[0].stamp_ns
    sent: list[int] = []  # sensor stamps of the frames the kernel took
    sent_accel: list[int] = []
    failed_ns: list[int] = []
    failed = 0

    toggled: list[str] = []

    def toggle() -> None:
        # one small shell does both (a fork of this big, threaded process is slow in UML)
        script = (
            f"sleep {DOWN_AT_S}; ip link set down {IFACE} && echo down; "
            f"sleep {DOWN_FOR_S}; ip link set up {IFACE} && echo up"
        )
        done = subprocess.run(["sh", "-c", script], capture_output=True, text=True, timeout=60)
        toggled.extend([*done.stdout.split(), done.stderr.strip()])

    def feed() -> None:
        nonlocal failed
        flipper = threading.Thread(target=toggle)
        with can.Bus(interface="socketcan", channel=IFACE) as bus:
            start = time.monotonic()
            flipper.start()
            for stamp_ns, frame in frames:
                delay = start + (stamp_ns - t0_ns) / 1e9 - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                try:
                    bus.send(frame)
                    sent.append(stamp_ns)
                    if frame.arbitration_id == ACCEL_ID:
                        sent_accel.append(stamp_ns)
                except can.CanError:
                    failed += 1  # the interface is down: this frame is lost
                    failed_ns.append(stamp_ns)
        flipper.join(timeout=30)

    with vcan(IFACE):
        run = run_can_daemon(
            tmp_path,
            None,
            source={"stamp_signal": "TIMESTAMP"},
            sim_args=[],
            duration_s=DURATION_S,
            interface="socketcan",
            channel=IFACE,
            feed=feed,
        )
    assert run.daemon_rc == 0, run.daemon_stderr
    assert toggled[:2] == ["down", "up"], toggled
    # ≥ 1 s of 100 Hz frames could not be sent (more while `ip` starts on a busy UML)
    assert 80 <= failed <= 600, (failed, toggled)
    stats = [s.sources["can"] for s in run.statuses]
    final = stats[-1]
    assert final["link_lost"] >= 1 and final["reconnects"] >= 1, final
    # what the kernel took while the daemon was still backing off (0.1 s doubling while the
    # reopened bus still fails: up to about the outage again) is lost to it; nothing else
    backoff_frames = 2 * failed + 50
    assert len(sent) - backoff_frames <= final["decoded"] <= len(sent), (final, len(sent), failed)
    assert any(s["bus_state"] == "lost" for s in stats)
    assert stats[-2]["bus_state"] == "active", [
        (s["bus_state"], s.get("link_lost"), s.get("reconnects"), s.get("last_error"))
        for s in stats
    ]
    events = [e for s in run.statuses for e in s.events]
    assert any("CAN bus reopened" in e for e in events), events
    # estimates resume within the backoff, then every accelerometer sample (100 Hz: one
    # estimate each) is estimated to the end, on the sensor's clock (TIMESTAMP, its own
    # epoch: the first estimate is the first sample's)
    first_ns = run.estimates[0].stamp_ns
    down_ns = failed_ns[-1] - t0_ns
    after = [e.stamp_ns - first_ns for e in run.estimates if e.stamp_ns - first_ns > down_ns]
    assert after and after[0] - down_ns <= (backoff_frames * 10 + 500) * 1_000_000, after[:1]
    expected = sum(1 for s in sent_accel if s - t0_ns >= after[0])
    assert expected >= 100, (expected, toggled)
    assert expected - 2 <= len(after) <= expected, (len(after), expected)
    # the gap is bridged (a dropout) or, longer than max_time_jump_s, re-initialises the
    # filter (then initializing until the next aid): counted either way, never invalid
    counters = run.statuses[-1].counters
    assert counters["accel_dropouts"] + counters["reinitialisations"] == 1, counters
    resumed = [e for e in run.estimates if e.stamp_ns - first_ns >= after[0]]
    assert {e.status for e in resumed} <= {"initializing", "degraded", "ok"}
    hold_ns = round((NavigatorConfig().degraded_hold_s + 1.1) * 1e9)
    settled = [e.status for e in resumed if e.stamp_ns - resumed[0].stamp_ns > hold_ns]
    assert set(settled) <= {"ok"}
    # the daemon's own lines only
    assert "CAN bus reopened" in run.daemon_stderr
    assert "Created a socket" not in run.daemon_stderr
    assert all(
        line.startswith(("navkf", "source", "CAN bus")) for line in run.daemon_stderr.splitlines()
    ), run.daemon_stderr
