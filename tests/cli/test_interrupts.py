"""Ctrl-C in the middle of writing: nothing claimed that is not there, nothing half left.

Real subprocesses and a real SIGINT, sent when the command is seen (on disk) to be in
the phase under test; each test bounds its wait and kills what it started.
"""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from navkf.sim.stream import write_sim_log
from tests.conftest import free_port, kill_process, navkf_argv, terminal_sigint

pytestmark = pytest.mark.slow


def _interrupt_when(
    args: list[str], ready: Callable[[], bool], cwd: Path, timeout_s: float = 120.0
) -> tuple[int, str, str]:
    """Start navkf ``args``, SIGINT it as soon as ``ready()``; exit code, stdout, stderr."""
    proc = subprocess.Popen(
        navkf_argv(*args),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        preexec_fn=terminal_sigint,
    )
    try:
        deadline = time.monotonic() + timeout_s
        while not ready():
            assert proc.poll() is None, f"ended before the phase under test: {proc.stderr.read()}"  # type: ignore[union-attr]
            assert time.monotonic() < deadline, "the phase under test never came"
            time.sleep(0.005)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        return proc.returncode, out, err
    finally:
        kill_process(proc)  # type: ignore[arg-type]


def test_ctrl_c_while_smoothing_says_no_wrote_and_leaves_no_file(tmp_path: Path) -> None:
    log = tmp_path / "in.mcap"
    write_sim_log(log, 300.0)
    out = tmp_path / "hs.mcap"
    smoothing = tmp_path / ".hs.mcap.smooth.tmp"  # smooth_log's output, written after replay
    rc, stdout, stderr = _interrupt_when(
        ["replay", str(log), "--smooth", "--max", "-o", str(out)], smoothing.exists, tmp_path
    )
    assert rc == 130, stderr
    assert "Traceback" not in stderr
    assert not out.exists() and not smoothing.exists()
    # it never said it wrote what is not there (was: "wrote …/hs.mcap", then removed)
    assert "wrote" not in stdout and str(out) not in stdout, stdout


def test_ctrl_c_while_demo_writes_its_figures_leaves_no_partial_folder(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    args = ["demo", "--duration", "60", "--settle", "10", "-o", str(out)]
    rc, _, stderr = _interrupt_when(args, lambda: any(out.glob("*.png")), tmp_path)
    assert rc == 130, stderr
    assert "Traceback" not in stderr
    assert not out.exists(), sorted(out.iterdir())  # was: the PNGs written so far
    # so the same command runs again without --force
    again = subprocess.run(
        navkf_argv(*args), capture_output=True, text=True, timeout=300, cwd=tmp_path, check=False
    )
    assert again.returncode == 0, again.stderr
    assert len(list(out.glob("*.png"))) == 9


def test_ctrl_c_in_demo_keeps_what_the_folder_held(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n", encoding="utf-8")
    args = ["demo", "--duration", "60", "--settle", "10", "-o", str(out), "--force"]
    rc, _, stderr = _interrupt_when(args, lambda: any(out.glob("*.png")), tmp_path)
    assert rc == 130, stderr
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_ctrl_c_stops_health_while_it_waits_for_the_service(tmp_path: Path) -> None:
    """Nobody at the endpoint: health would wait its whole --timeout (30 s) for a session.

    Zenoh retries the connection inside Rust, where Python's Ctrl-C handler cannot run
    (the signal lands on one of zenoh's threads): it used to be held until the timeout.
    The bound below is a sixth of that wait, not a performance figure.
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        navkf_argv("health", "--connect", endpoint, "--timeout", "30"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        preexec_fn=terminal_sigint,
    )
    try:
        time.sleep(2.0)  # past the imports: inside the session's open
        assert proc.poll() is None
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        took_s = time.monotonic() - sent
    finally:
        kill_process(proc)  # type: ignore[arg-type]
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["navkf: aborted"], err
    assert took_s < 5.0, took_s  # was ≈ 28 s: the rest of --timeout
