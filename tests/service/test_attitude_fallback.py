"""MAVLink attitude: a sender that stops its quaternions and goes on with ATTITUDE only.

An independent sender (pymavlink's own ``mavutil`` connection and generated encoder,
none of navkf's helpers) plays an autopilot over UDP to ``navkf run`` (a subprocess,
Zenoh on TCP loopback): a vehicle at rest, first level with ``ATTITUDE_QUATERNION``
(1, 0, 0, 0), then rolled 5° and reporting it with ``ATTITUDE`` only, as a sender
that switched streams does. The oracle is closed form: at rest the vertical
kinematic acceleration is 0 when the roll is applied, and −G·(1 − cos 5°) = −0.0373
m/s² when the stale level quaternion is kept (what navkf did before: the quaternion
was used forever once heard).
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

from navkf.core.samples import AccelSample, Status
from tests.conftest import daemon_env, free_port, free_udp_port, kill_process, navkf_argv
from tests.faults._daemon import log_records

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported (the brief)
from pymavlink import mavutil

G = 9.80665
ROLL_RAD = math.radians(5.0)
LEVEL_S = 2.0  # quaternions (and level) this long
ROLLED_S = 4.0  # then ATTITUDE only, rolled
RATE_HZ = 100
TILT_ERROR_MPS2 = -G * (1 - math.cos(ROLL_RAD))  # the level assumption's error, closed form
TOL_MPS2 = 2e-5  # float32 specific force and angles

pytestmark = pytest.mark.slow


def _wait_bound(port: int, timeout_s: float = 30.0) -> None:
    """Until the daemon holds ``port`` (binding it here fails)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                return
        time.sleep(0.1)
    raise AssertionError(f"the daemon never bound UDP {port}")


def _send(port: int) -> float:
    """The autopilot, paced in real time; returns the boot time [s] of the first ATTITUDE."""
    link = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1
    )
    mav = link.mav
    c, s = math.cos(ROLL_RAD), math.sin(ROLL_RAD)
    start = time.monotonic()
    switch_s = LEVEL_S
    n = round((LEVEL_S + ROLLED_S) * RATE_HZ)
    for i in range(n):
        t_s = 0.5 + i / RATE_HZ  # boot time
        due = start + i / RATE_HZ
        time.sleep(max(0.0, due - time.monotonic()))
        if i % RATE_HZ == 0:
            mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                0, 0, 0,
            )  # fmt: skip
        t_ms = round(t_s * 1000)
        rolled = i >= LEVEL_S * RATE_HZ
        if rolled:
            # body FRD specific force at rest, rolled φ: C_bnᵀ·(0, 0, −G) = (0, −G sin φ, −G cos φ)
            fx, fy, fz = 0.0, -G * s, -G * c
            if i % 2 == 0:
                mav.attitude_send(t_ms, ROLL_RAD, 0.0, 0.0, 0.0, 0.0, 0.0)
        else:
            fx, fy, fz = 0.0, 0.0, -G
            mav.attitude_quaternion_send(t_ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        mav.highres_imu_send(
            round(t_s * 1e6), fx, fy, fz, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0, 20.0, 0b111, 0
        )
    link.close()
    return 0.5 + switch_s


def test_attitude_falls_back_to_attitude_when_quaternions_stop(tmp_path: Path) -> None:
    uport, zport = free_udp_port(), free_port()
    log_dir = tmp_path / "logs"
    config = tmp_path / "navkf.toml"
    config.write_text(
        f"""
[vehicle]
name = "attfb"
[sources.fc]
driver = "mavlink"
url = "udpin:127.0.0.1:{uport}"
[zenoh]
listen = ["tcp/127.0.0.1:{zport}"]
[log]
dir = "{log_dir}"
""",
        encoding="utf-8",
    )
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "wb") as err:
        daemon = subprocess.Popen(
            navkf_argv("run", "--config", config),
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=daemon_env(),
        )
    try:
        _wait_bound(uport)
        switch_boot_s = _send(uport)
        time.sleep(1.5)  # a status period after the last packet
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(timeout=30) == 0, err_path.read_text()
    finally:
        kill_process(daemon)
    (log,) = sorted(log_dir.glob("*.mcap"))
    records = log_records(log)
    accel = [s for _, s in records if isinstance(s, AccelSample)]
    assert len(accel) == round((LEVEL_S + ROLLED_S) * RATE_HZ)
    t0 = accel[0].stamp_ns
    boot0_s = 0.5

    def at(lo_s: float, hi_s: float) -> list[float]:
        return [a.accel_mps2 for a in accel if lo_s <= boot0_s + (a.stamp_ns - t0) / 1e9 < hi_s]

    level = at(0.0, switch_boot_s)
    # the quaternion's 1 s of grace: still fresh, still level, the tilt error in full
    grace = at(switch_boot_s + 0.05, switch_boot_s + 0.95)
    # (the grace runs on arrival time: 0.5 s of margin for a loaded machine's late reads)
    after = at(switch_boot_s + 1.5, switch_boot_s + ROLLED_S)
    assert len(level) == LEVEL_S * RATE_HZ and len(grace) >= 85 and len(after) >= 240
    assert max(abs(a) for a in level) < TOL_MPS2
    assert all(abs(a - TILT_ERROR_MPS2) < TOL_MPS2 for a in grace), (min(grace), max(grace))
    # falls back to ATTITUDE: the roll is applied, no vertical error left (was −0.0373)
    assert max(abs(a) for a in after) < TOL_MPS2, (min(after), max(after))

    statuses = [s for _, s in records if isinstance(s, Status)]
    events = [e for st in statuses for e in st.events]
    fallback = [e for e in events if "attitude from ATTITUDE (" in e]
    assert fallback == ["fc: attitude from ATTITUDE (no ATTITUDE_QUATERNION for 1.0 s)"], events
    fc = statuses[-1].sources["fc"]
    assert fc["attitude_message"] == "ATTITUDE"
    assert fc["attitude_switches"] == 1
    used = fc["messages"]["ATTITUDE"]
    # at 50 Hz for 4 s, of which about 1 s inside the grace (unselected)
    assert 130 <= used["used"] <= 160 and used["used"] + used["unselected"] == 200, used
