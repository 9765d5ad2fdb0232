"""Fixtures of the deployment tests: a PKI, routers in their own processes, navkf processes.

Every process started here is stopped in a finalizer (SIGTERM, then SIGKILL
after a bounded wait), whatever the test did.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from navkf.config.zenoh import TlsFiles
from tests.conftest import REPO
from tests.deploy.pki import Pki, make_pki

READY_TIMEOUT_S = 20.0


def navkf_cmd(*args: str | Path) -> list[str]:
    return [sys.executable, "-m", "navkf", *map(str, args)]


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("NOTIFY_SOCKET", None)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    return env


def stop_process(proc: subprocess.Popen[bytes], timeout_s: float = 15.0) -> int:
    """SIGTERM, wait at most ``timeout_s``, then SIGKILL. The exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    return proc.returncode


@dataclass
class Router:
    """A router process (tests/deploy/router_main.py); ``prefix`` runs it elsewhere (netns)."""

    endpoint: str
    tls: TlsFiles | None
    prefix: Sequence[str] = ()
    proc: subprocess.Popen[bytes] | None = None
    starts: int = 0
    log: list[bytes] = field(default_factory=list)
    extra_listen: list[str] = field(default_factory=list)

    def start(self) -> None:
        args = [*self.prefix, sys.executable, "-m", "tests.deploy.router_main"]
        for endpoint in (self.endpoint, *self.extra_listen):
            args += ["--listen", endpoint]
        if self.tls is not None:
            args += ["--tls", *map(str, (self.tls.root_ca, self.tls.cert, self.tls.key))]
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=child_env(),
            cwd=REPO,
        )
        assert self.proc.stdout is not None
        deadline = time.monotonic() + READY_TIMEOUT_S
        line = b""
        while time.monotonic() < deadline and self.proc.poll() is None:
            line = self.proc.stdout.readline()
            if line.startswith(b"ready"):
                self.starts += 1
                return
            self.log.append(line)
        self.stop()
        raise AssertionError(f"router did not start: {b''.join(self.log)!r} {line!r}")

    def stop(self) -> None:
        if self.proc is not None:
            with contextlib.suppress(OSError):
                assert self.proc.stdin is not None
                self.proc.stdin.close()
            stop_process(self.proc)
            self.proc = None


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    return make_pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture
def processes() -> Iterator[list[subprocess.Popen[bytes]]]:
    """Append every process the test starts; all are stopped afterwards."""
    started: list[subprocess.Popen[bytes]] = []
    yield started
    for proc in started:
        stop_process(proc)
