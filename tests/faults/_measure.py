"""The real CLI as a subprocess, bounded in time and address space, its peak memory measured."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tests.conftest import navkf_argv

AS_LIMIT_BYTES = 2 * 1024**3
"""RLIMIT_AS of every run: a bomb that slips through dies of MemoryError at 2 GiB, not the VM."""


@dataclass(frozen=True)
class Measured:
    rc: int
    """Exit code; -9 when killed at the deadline."""
    stdout: str
    stderr: str
    peak_rss_mb: float
    """The child's VmHWM (its own high-water RSS), sampled every 10 ms until it exits, MB.

    Not ``ru_maxrss``: Linux folds the parent's RSS at fork into it (the pre-exec copy)."""
    wall_s: float
    timed_out: bool

    def lines(self, prefix: str) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.startswith(prefix)]

    def figures(self) -> str:
        return f"exit {self.rc}, peak RSS {self.peak_rss_mb:.0f} MB, {self.wall_s:.2f} s"


def _limit(as_bytes: int) -> Callable[[], None]:
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (as_bytes, as_bytes))

    return apply


def _hwm_kb(pid: int) -> int:
    """VmHWM of a live process in kB (0 once it has exited or before it has an address space)."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


def run_measured(
    *args: str | Path,
    timeout_s: float = 120.0,
    as_bytes: int = AS_LIMIT_BYTES,
    env: dict[str, str] | None = None,
) -> Measured:
    """``python -m navkf ARGS``; killed at ``timeout_s``; its peak RSS sampled."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.monotonic()
        proc = subprocess.Popen(
            navkf_argv(*args),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=err,
            preexec_fn=_limit(as_bytes),
            env=env,
        )
        timed_out = False
        peak_kb = 0
        while True:
            peak_kb = max(peak_kb, _hwm_kb(proc.pid))
            pid, status = os.waitpid(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() - start > timeout_s:
                timed_out = True
                os.kill(proc.pid, signal.SIGKILL)
                _, status = os.waitpid(proc.pid, 0)
                break
            time.sleep(0.01)
        wall = time.monotonic() - start
        proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
        out.seek(0)
        err.seek(0)
        return Measured(
            proc.returncode,
            out.read().decode("utf-8", "replace"),
            err.read().decode("utf-8", "replace"),
            peak_kb / 1024,
            wall,
            timed_out,
        )
