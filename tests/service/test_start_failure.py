"""A source that cannot open at start: exit 1, one line naming it, and no log file.

`navkf run` as a subprocess, Zenoh on TCP loopback; the sources fail for real: a MAVLink
``udpin`` on a UDP port this test holds bound, a SocketCAN interface that does not exist
in this kernel's network namespace.
"""

from __future__ import annotations

import socket
import subprocess
from pathlib import Path

import pytest

from tests.conftest import daemon_env, free_port, free_udp_port, kill_process, navkf_argv


def _run(tmp_path: Path, source: str) -> tuple[subprocess.CompletedProcess[str], Path]:
    log_dir = tmp_path / "logs"
    config = tmp_path / "navkf.toml"
    config.write_text(
        f"""
[vehicle]
name = "startfail"
[sources.fc]
{source}
[zenoh]
listen = ["tcp/127.0.0.1:{free_port()}"]
[log]
dir = "{log_dir}"
""",
        encoding="utf-8",
    )
    done = subprocess.run(
        navkf_argv("run", "--config", config),
        capture_output=True,
        text=True,
        timeout=60,
        env=daemon_env(),
        check=False,
    )
    return done, log_dir


def _check(done: subprocess.CompletedProcess[str], log_dir: Path, *expected: str) -> None:
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("navkf: error:")]
    assert len(errors) == 1, done.stderr
    for text in expected:
        assert text in errors[0], errors[0]
    assert "log finished" not in done.stderr  # no log was made, none is announced


def test_a_mavlink_port_in_use_leaves_no_log(tmp_path: Path) -> None:
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", port))
        done, log_dir = _run(tmp_path, f'driver = "mavlink"\nurl = "udpin:127.0.0.1:{port}"')
    _check(done, log_dir, "mavlink source 'fc'", str(port), "in use")
    assert not log_dir.exists() or not any(log_dir.iterdir())


def test_a_can_interface_that_does_not_exist_leaves_no_log(tmp_path: Path) -> None:
    channel = "navkfnone0"
    if Path(f"/sys/class/net/{channel}").exists():
        pytest.skip(f"{channel} exists here")
    done, log_dir = _run(
        tmp_path, f'driver = "can"\ninterface = "socketcan"\nchannel = "{channel}"'
    )
    _check(done, log_dir, f"socketcan:{channel}", "cannot open")
    assert not log_dir.exists() or not any(log_dir.iterdir())


def test_a_second_daemon_on_the_first_ones_port_is_the_duplicate_exit_2(tmp_path: Path) -> None:
    """Same vehicle, same ``listen``: refused as a duplicate (exit 2), as when they meet.

    Another vehicle on that port is a plain port in use (exit 1): only the vehicle's
    own daemon behind the port makes it a duplicate.
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "first.toml"
    config.write_text(
        f'[vehicle]\nname = "dup1"\n[zenoh]\nlisten = ["{endpoint}"]\n[log]\nenabled = false\n',
        encoding="utf-8",
    )
    first = subprocess.Popen(
        navkf_argv("run", "--config", config, "--duration", "60"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=daemon_env(),
    )
    try:
        alive = subprocess.run(
            navkf_argv("health", "--connect", endpoint, "--vehicle", "dup1", "--timeout", "20"),
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert "navkf health: dup1 status" in alive.stdout + alive.stderr, alive.stderr
        args = ["run", "--config", config, "--log-dir", tmp_path / "second", "--duration", "5"]
        second = subprocess.run(
            navkf_argv(*args), capture_output=True, text=True, timeout=60, env=daemon_env()
        )
        other = subprocess.run(
            navkf_argv(*args, "--vehicle", "dup2"),
            capture_output=True,
            text=True,
            timeout=60,
            env=daemon_env(),
        )
        assert first.poll() is None  # the first one is untouched
    finally:
        kill_process(first)
    assert second.returncode == 2, second.stderr
    (line,) = second.stderr.strip().splitlines()
    assert line.startswith("navkf: config error: vehicle 'dup1' is already running: "), line
    assert f"navkf/dup1/alive and listens on {endpoint}" in line, line
    assert not (tmp_path / "second").exists()
    assert other.returncode == 1, other.stderr
    (line,) = other.stderr.strip().splitlines()
    assert "Address already in use" in line and "already running" not in line, line
