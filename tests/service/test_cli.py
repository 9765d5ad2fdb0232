"""`navkf run --check`, invalid configs and `navkf echo` edge cases, as real subprocesses."""

from __future__ import annotations

import select
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from navkf.config.zenoh import ZenohSettings, open_session
from navkf.core import wire
from navkf.core.samples import Estimate
from navkf.service.zenoh_io import ServiceTransport
from tests.conftest import free_port, terminal_sigint


def navkf(*args: str) -> list[str]:
    return [sys.executable, "-m", "navkf", *args]


def kill(proc: subprocess.Popen[bytes] | subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


def test_invalid_config_exits_2_with_one_line_per_problem(tmp_path: Path) -> None:
    log_dir = tmp_path / "never-created"
    config = tmp_path / "bad.toml"
    config.write_text(
        f"""
        [vehicle]
        name = "has space"
        [sources.sim]
        driver = "sim"
        rate_hz = -5
        [log]
        dir = "{log_dir}"
        queue_size = 0
        [bus]
        size = "big"
        [zenoh]
        mode = "satellite"
        """
    )
    done = subprocess.run(
        navkf("run", "--config", str(config)), capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 5, done.stderr
    assert all(line.startswith(f"navkf: config error: {config}: ") for line in lines)
    for key in ("vehicle.name", "sources.sim", "log.queue_size", "bus.size", "zenoh.mode"):
        assert sum(f": {key}" in line for line in lines) == 1, (key, lines)
    assert "Traceback" not in done.stderr
    assert not log_dir.exists(), "nothing may start before the config is valid"


def test_check_prints_the_effective_config_and_exits_0(tmp_path: Path) -> None:
    done = subprocess.run(
        navkf(
            "run",
            "--check",
            "--vehicle",
            "car",
            "--sim-seed",
            "3",
            "--listen",
            "tcp/127.0.0.1:7999",
        ),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    effective = tomllib.loads(done.stdout)
    assert effective["vehicle"]["name"] == "car"
    assert effective["sources"]["sim"]["seed"] == 3
    assert effective["zenoh"]["listen"] == ["tcp/127.0.0.1:7999"]
    assert "configuration OK" in done.stderr


def test_echo_says_what_it_waits_for_and_times_out_with_a_clear_error() -> None:
    port = free_port()  # nothing listens there
    started = time.monotonic()
    done = subprocess.run(
        navkf("echo", "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "2"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 2, done.stderr
    assert lines[0] == (
        f"navkf echo: waiting for 'navkf/*/estimate' from `navkf run` at tcp/127.0.0.1:{port} "
        "(gives up after 2 s; --timeout)"
    )
    assert lines[1].startswith("navkf: error: nothing on 'navkf/*/estimate' for 2 s")
    assert f"tcp/127.0.0.1:{port}" in lines[1]
    assert time.monotonic() - started >= 2.0


@pytest.mark.slow
def test_echo_gives_up_by_default() -> None:
    """No --timeout: it used to wait forever in silence; now 10 s, exit 1."""
    port = free_port()
    started = time.monotonic()
    done = subprocess.run(
        navkf("echo", "--connect", f"tcp/127.0.0.1:{port}", "--status"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    elapsed = time.monotonic() - started
    assert done.returncode == 1, done.stderr
    assert "waiting for 'navkf/*/status'" in done.stderr and "gives up after 10 s" in done.stderr
    assert "nothing on 'navkf/*/status' for 10 s" in done.stderr
    assert 10.0 <= elapsed < 40.0
    assert "Traceback" not in done.stderr


def test_echo_timeout_0_waits_until_interrupted() -> None:
    port = free_port()
    proc = subprocess.Popen(
        navkf("echo", "--connect", f"tcp/127.0.0.1:{port}", "--timeout", "0"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=terminal_sigint,
    )
    try:
        assert proc.stderr is not None
        ready = select.select([proc.stderr], [], [], 30)[0]
        assert ready, "echo said nothing while waiting"
        note = proc.stderr.readline()
        time.sleep(1.5)  # well past the 1 s note: still waiting, no error
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=20)
    finally:
        kill(proc)
    assert "waiting for 'navkf/*/estimate'" in note and "(no timeout; --timeout)" in note
    assert proc.returncode == 0 and "error" not in err, err


def test_echo_exits_cleanly_on_ctrl_c() -> None:
    port = free_port()
    transport = ServiceTransport(
        open_session(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",))), "car"
    )
    proc = subprocess.Popen(
        navkf("echo", "--connect", f"tcp/127.0.0.1:{port}", "--json"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=terminal_sigint,
    )
    try:
        # publish until echo prints a line: it is then past start-up, in its receive loop
        assert proc.stdout is not None
        printed = False
        deadline = time.monotonic() + 30
        seq = 0
        while not printed and time.monotonic() < deadline and proc.poll() is None:
            seq += 1
            transport.publish_estimate(
                wire.encode(Estimate(seq, seq, 0.0, 1.0, 0.0, 1.0, 0.0, 0.1, "ok"))
            )
            printed = bool(select.select([proc.stdout], [], [], 0.05)[0])
        assert printed, "echo printed nothing"
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=20)
    finally:
        kill(proc)
        transport.close()
    assert proc.returncode == 0, err
    assert b"Traceback" not in err


def test_zenoh_port_in_use_is_one_clear_error() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run(
            navkf("run", "--no-log", "--listen", f"tcp/127.0.0.1:{port}"),
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert done.returncode == 1
    errors = [line for line in done.stderr.splitlines() if line.startswith("navkf: error:")]
    assert len(errors) == 1 and "cannot open zenoh session" in errors[0], done.stderr
    assert "Address already in use" in errors[0]
    assert "Traceback" not in done.stderr


def test_sigint_stops_the_daemon_cleanly(tmp_path: Path) -> None:
    port = free_port()
    proc = subprocess.Popen(
        navkf("run", "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", str(tmp_path)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        while not list(tmp_path.glob("*.mcap")) and time.monotonic() < deadline:
            time.sleep(0.05)  # the log file exists once the service has started
        assert list(tmp_path.glob("*.mcap")), "the service did not start"
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        kill(proc)
    assert proc.returncode == 0, err
    assert "stop requested" in err and "log finished" in err
    assert "Traceback" not in err


def test_daemon_stops_by_itself_when_its_source_ends() -> None:
    done = subprocess.run(
        navkf("run", "--no-log", "--listen", f"tcp/127.0.0.1:{free_port()}", "--sim-duration", "1"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert "every source has ended" in done.stderr
    assert "Traceback" not in done.stderr
