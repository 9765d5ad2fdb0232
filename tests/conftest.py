"""Shared fixtures: the public test data folder, free loopback ports, seeded RNG.

Also says which estimator hot path the suite runs (compiled by mypyc, or pure Python:
``setup.py``), and refuses to run a compiled module older than its source.
"""

from __future__ import annotations

import ast
import fcntl
import importlib
import os
import pty
import select
import signal
import socket
import struct
import subprocess
import sys
import termios
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import navkf

REPO = Path(__file__).resolve().parents[1]


def _shared_data_dir() -> Path:
    env = os.environ.get("NAVKF_SHARED_DATA")
    if env:
        return Path(env)
    # CI clones the repo beside a copy of shared/, as /work/main stands beside /work/shared.
    return REPO.parent / "shared" / "data"


SHARED_DATA = _shared_data_dir()


def _hot_path_modules() -> list[str]:
    """The module names setup.py compiles (its HOT_PATH list, read without running it)."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "HOT_PATH":
            paths: list[str] = ast.literal_eval(node.value)
            return [p.removeprefix("src/").removesuffix(".py").replace("/", ".") for p in paths]
    raise AssertionError("setup.py has no HOT_PATH")


def _hot_path() -> tuple[str, list[str]]:
    """``("compiled"|"pure"|"mixed", problems)`` of the imported hot-path modules."""
    files = [Path(str(importlib.import_module(m).__file__)) for m in _hot_path_modules()]
    compiled = [f for f in files if f.suffix != ".py"]
    problems = []
    if compiled:
        # the modules are shims: the code is in one shared library beside the package
        # (src/navkf/estimator/x.so → src/<hash>__mypyc.so)
        root = Path(str(importlib.import_module("navkf").__file__)).parents[1]
        built = max((lib.stat().st_mtime for lib in root.glob("*__mypyc*.so")), default=0.0)
        problems = [
            f"the compiled hot path is older than {f.with_suffix('').stem}.py: run `make native`"
            for f in compiled
            if f.with_name(f.name.split(".")[0] + ".py").stat().st_mtime > built
        ]
    mode = "pure" if not compiled else "compiled" if len(compiled) == len(files) else "mixed"
    if mode == "mixed":
        problems.append("only some hot-path modules are compiled: run `make native`")
    if os.environ.get("NAVKF_EXPECT_PURE") and mode != "pure":
        problems.append(f"NAVKF_EXPECT_PURE is set but {[f.name for f in compiled]} are compiled")
    return mode, problems


def pytest_report_header() -> str:
    mode, _ = _hot_path()
    return f"navkf estimator hot path: {mode} ({'mypyc' if mode == 'compiled' else 'Python'})"


def pytest_sessionstart(session: pytest.Session) -> None:
    _, problems = _hot_path()
    if problems:
        pytest.exit("; ".join(problems), returncode=3)


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data`` (public third-party files); skips with the reason when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"public test data folder not found at {SHARED_DATA}")
    return SHARED_DATA


def navkf_argv(*args: str | Path) -> list[str]:
    """The argv of ``python -m navkf ARGS`` (this interpreter, this checkout)."""
    return [sys.executable, "-m", "navkf", *map(str, args)]


def daemon_env() -> dict[str, str]:
    """This environment without ``NOTIFY_SOCKET``: a daemon under test never notifies our init."""
    env = dict(os.environ)
    env.pop("NOTIFY_SOCKET", None)
    return env


def kill_process(proc: subprocess.Popen[bytes]) -> None:
    """SIGKILL ``proc`` if it still runs and reap it (a test's last-resort teardown)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


def run_navkf(*args: str | Path, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    """``python -m navkf ARGS`` as a subprocess, output captured, bounded in time."""
    return subprocess.run(
        navkf_argv(*args),
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def run_python(
    script: str, *args: str, timeout_s: float = 20.0
) -> subprocess.CompletedProcess[str]:
    """``python -c SCRIPT ARGS`` importing the navkf this test imports (under mutation testing:
    the mutated copy), output captured, bounded in time."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(navkf.__file__).resolve().parents[1])
    return subprocess.run(
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
        check=False,
    )


def on_a_terminal(args: list[str], timeout_s: float = 120.0, columns: int = 120) -> tuple[int, str]:
    """Run navkf with stdout and stderr on a pseudo-terminal; exit code and all it printed."""
    pid, fd = pty.fork()
    if pid == 0:  # child
        fcntl.ioctl(1, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
        os.execv(sys.executable, [sys.executable, "-m", "navkf", *args])
    chunks: list[bytes] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 1.0)
        if not ready:
            continue
        try:
            data = os.read(fd, 4096)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    if time.monotonic() >= deadline:
        os.kill(pid, signal.SIGKILL)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status), b"".join(chunks).decode("utf-8", "replace")


def terminal_sigint() -> None:
    """``preexec_fn``: SIGINT as a terminal's Ctrl-C sees it.

    A shell without job control starts background jobs with SIGINT ignored, and a child
    inherits that (CI may run so): a test that sends SIGINT restores the default first.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def until(condition: Callable[[], bool], timeout_s: float = 5.0, poll_s: float = 0.005) -> bool:
    """Whether ``condition()`` came true within ``timeout_s`` (polled every ``poll_s``)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll_s)
    return True


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (the daemon binds it next)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@pytest.fixture
def tcp_port() -> int:
    return free_port()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)
