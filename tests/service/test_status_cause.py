"""Why the status word is what it is: an event on every change, and health/echo say it.

End to end: `navkf run` as a subprocess (a MAVLink ``udpin`` source, Zenoh on TCP
loopback); an independent autopilot (pymavlink's own ``mavutil``, none of navkf's
helpers) sends a vehicle at rest for a few seconds and then stops, as a vehicle
switched off does; `navkf health` and `navkf echo` are asked as a user asks them,
as subprocesses. The rules themselves, on hand-made statuses: test_cause.py.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest

from navkf.core.samples import Status
from tests.conftest import daemon_env, free_port, free_udp_port, kill_process, navkf_argv
from tests.faults._daemon import log_records

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported (the brief)
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

G = 9.80665


# -- end to end -------------------------------------------------------------------------------
VEHICLE = "why1"
SEND_S = 4.0


def _send_then_stop(port: int) -> None:
    """An autopilot at rest: HIGHRES_IMU 100 Hz, GPS_RAW_INT 5 Hz, heartbeat 1 Hz; then silence."""
    link = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1
    )
    # MAVLink 2 whatever dialect mavutil was left on by a module imported earlier in the run
    mav = mavlink2.MAVLink(link, srcSystem=1, srcComponent=1)
    start = time.monotonic()
    for i in range(round(SEND_S * 100)):
        time.sleep(max(0.0, start + i / 100 - time.monotonic()))
        t_us = 1_000_000 + i * 10_000
        if i % 100 == 0:
            mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0
            )
        mav.highres_imu_send(t_us, 0, 0, -G, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0, 20.0, 0b111, 0)
        if i % 20 == 0:
            mav.gps_raw_int_send(
                t_us, 3, 473_977_000, 85_456_000, 500_000, 100, 100, 0, 0, 10, 0, 0, 2500
            )
    link.close()


def _wait_bound(port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                return
        time.sleep(0.1)
    raise AssertionError(f"the daemon never bound UDP {port}")


def _navkf(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        navkf_argv(*args), capture_output=True, text=True, timeout=60, check=False
    )


AGE = re.compile(r"no accelerometer for (\d+(?:\.\d)?) s")


@pytest.mark.slow
def test_every_change_of_word_is_an_event_and_health_and_echo_say_why(tmp_path: Path) -> None:
    uport, zport = free_udp_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    log_dir = tmp_path / "logs"
    config = tmp_path / "navkf.toml"
    config.write_text(
        f"""
[vehicle]
name = "{VEHICLE}"
[sources.fc]
driver = "mavlink"
url = "udpin:127.0.0.1:{uport}"
[zenoh]
listen = ["{endpoint}"]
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
        time.sleep(1.5)  # a status or two before any sender
        before = _navkf("health", "--connect", endpoint, "--vehicle", VEHICLE)
        _send_then_stop(uport)
        stopped = time.monotonic()
        time.sleep(5.0)  # past the link timeout (3 s)
        # the accelerometer's age the answers can give: from when each was asked (less a
        # status period, 1 s, and the accelerometer's last 10 ms) to when each returned
        health_from_s = time.monotonic() - stopped - 1.2
        health = _navkf("health", "--connect", endpoint, "--vehicle", VEHICLE)
        health_age_s = time.monotonic() - stopped
        echo_from_s = time.monotonic() - stopped + 2.0 - 1.2  # echo asks after its 2 s
        echo = _navkf("echo", "--connect", endpoint, "--vehicle", VEHICLE, "--timeout", "2")
        echo_age_s = time.monotonic() - stopped
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(timeout=30) == 0, err_path.read_text()
    finally:
        kill_process(daemon)

    # before any sender: invalid, and why (was: "status invalid (no event given)")
    assert before.returncode == 1
    assert before.stderr.strip().splitlines() == [
        f"navkf: error: health: {VEHICLE} status invalid: no accelerometer yet; no position aid "
        f"yet; source fc: nothing heard yet (since {_since(before.stderr)})"
    ], before.stderr

    # after the vehicle stopped: its age, the lost link
    assert health.returncode == 1
    (line,) = health.stderr.strip().splitlines()
    assert line.startswith(f"navkf: error: health: {VEHICLE} status invalid: "), line
    assert "; source fc: link lost, no packet for 3 s (since " in line, line
    age = float(AGE.search(line).group(1))  # type: ignore[union-attr]
    # the daemon's last status is at most a period (1 s) old; the accelerometer's age then
    # (printed to a tenth below 10 s, to the second above: ±0.5 s)
    assert health_from_s - 0.5 <= age <= health_age_s + 0.5, (health_from_s, age, health_age_s)

    # echo: estimates stopped, the status flows: it says what the status says
    assert echo.returncode == 1
    (line,) = [x for x in echo.stderr.splitlines() if x.startswith("navkf: error:")]
    assert "is `navkf run` reachable" not in line
    assert line.startswith(
        f"navkf: error: nothing on 'navkf/{VEHICLE}/estimate' for 2 s; `navkf run` at "
        f"{endpoint} answers: {VEHICLE} status invalid: no accelerometer for "
    ), line
    assert "source fc: link lost" in line
    age = float(AGE.search(line).group(1))  # type: ignore[union-attr]
    assert echo_from_s - 0.5 <= age <= echo_age_s + 0.5, (echo_from_s, age, echo_age_s)

    # the log: one event on every change of word, none otherwise, each with its cause
    (log,) = sorted(log_dir.glob("*.mcap"))
    statuses = [s for _, s in log_records(log) if isinstance(s, Status)]
    words = [s.status for s in statuses]
    previous: str | None = None
    changes = []
    for status in statuses:
        said = [e for e in status.events if re.match(r"status \w+( \(was \w+\))?: ", e)]
        if status.status != previous:
            was = "" if previous is None else f" (was {previous})"
            assert len(said) == 1 and said[0].startswith(f"status {status.status}{was}: "), said
            changes.append(said[0])
        else:
            assert said == [], said
        previous = status.status
    # the journey: waiting (invalid), then estimating (initializing, ok or degraded...),
    # then the vehicle gone (invalid), as the accelerometer stops
    assert words[0] == "invalid" and words[-1] == "invalid"
    assert any(w not in ("invalid",) for w in words)
    assert changes[0] == "status invalid: no accelerometer yet; no position aid yet; " + (
        "source fc: nothing heard yet"
    )
    last = changes[-1]
    assert last.startswith("status invalid (was ") and "no accelerometer for " in last, last
    gone_age = float(AGE.search(last).group(1))  # type: ignore[union-attr]
    # said at the first status after the stop: past accel_timeout_s (0.2 s, printed to a
    # tenth) and within a status period of it (1 s; some slack for a loaded machine)
    assert 0.2 <= gone_age <= 1.5


def _since(text: str) -> str:
    found = re.search(r"\(since (\d\d:\d\d:\d\dZ)\)", text)
    assert found, text
    return found.group(1)
