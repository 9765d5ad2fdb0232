"""Harness of the fault suite: `navkf run` as a subprocess, watched from this process.

:class:`Daemon` starts ``navkf run --config FILE`` (stderr to a file, no systemd
socket), stops it with a signal and a bounded wait, and is killed in
``close`` whatever happened. :func:`write_config` writes the TOML the tests
vary (one source table, Zenoh and log keys). :func:`log_records` reads a log
back; :func:`seq_gaps` is the check that no estimate was lost. Helpers of the
existing suites are reused, not copied: ``tests.conftest.free_port`` and
``run_navkf``, ``tests.drivers.can.live`` (TOML values, the CAN harness),
``tests.drivers.mavlink.packets.Sender`` (pymavlink packets),
``tests.deploy.conftest.Router`` (a zenoh router process).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from navkf.core import wire
from navkf.core.samples import Estimate, Sample, Status
from navkf.logs import LogReader
from tests.drivers.can.live import _toml_value

__all__ = [
    "Daemon",
    "encoded",
    "estimates_of",
    "log_records",
    "seq_gaps",
    "statuses_of",
    "write_config",
]

START_TIMEOUT_S = 30.0


def env() -> dict[str, str]:
    out = dict(os.environ)
    out.pop("NOTIFY_SOCKET", None)
    return out


def write_config(
    path: Path,
    *,
    vehicle: str,
    source: Mapping[str, Any],
    log_dir: Path | None,
    zenoh: Mapping[str, Any],
    log: Mapping[str, Any] | None = None,
    extra: str = "",
) -> Path:
    """A ``navkf run`` config with one source ``[sources.src]``."""
    lines = ["[vehicle]", f"name = {_toml_value(vehicle)}", "[sources.src]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in source.items()]
    lines += ["[zenoh]", *(f"{k} = {_toml_value(v)}" for k, v in zenoh.items())]
    log_table: dict[str, Any] = dict(log or {})
    if log_dir is None:
        log_table["enabled"] = False
    else:
        log_table["dir"] = str(log_dir)
    lines += ["[log]", *(f"{k} = {_toml_value(v)}" for k, v in log_table.items())]
    path.write_text("\n".join(lines) + "\n" + extra, encoding="utf-8")
    return path


class Daemon:
    """One ``navkf run --config CONFIG [ARGS]`` subprocess; ``close`` always kills it."""

    def __init__(self, config: Path, *args: str, name: str = "daemon") -> None:
        self.err_path = config.with_name(f"{name}.stderr")
        with open(self.err_path, "wb") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "navkf", "run", "--config", str(config), *args],
                stdout=subprocess.DEVNULL,
                stderr=err,
                env=env(),
            )
        self.stop_s: float | None = None

    @property
    def stderr(self) -> str:
        return self.err_path.read_text("utf-8", errors="replace")

    def signal(self, signum: int, timeout_s: float = 30.0) -> int:
        """Send ``signum``, wait (bounded) and return the exit code; ``stop_s`` = how long."""
        t0 = time.monotonic()
        self.proc.send_signal(signum)
        rc = self.proc.wait(timeout=timeout_s)
        self.stop_s = time.monotonic() - t0
        return rc

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def sigterm(daemon: Daemon) -> int:
    return daemon.signal(signal.SIGTERM)


def log_records(path: Path, *, finished: bool = True) -> list[tuple[int, Sample]]:
    """``(log_time_ns, sample)`` of a log, in log-time order; a finished, clean one by default."""
    with LogReader(path) as reader:
        if finished:
            assert reader.finished, f"{path} not finished"
            assert not reader.problems, reader.problems
        return list(reader.iter_samples())


def estimates_of(records: Iterable[tuple[int, Any]]) -> list[Estimate]:
    return [s for _, s in records if isinstance(s, Estimate)]


def statuses_of(records: Iterable[tuple[int, Any]]) -> list[Status]:
    return [s for _, s in records if isinstance(s, Status)]


def seq_gaps(seqs: Iterable[int]) -> list[tuple[int, int]]:
    """``(previous, next)`` wherever ``seq`` does not go up by exactly one."""
    out: list[tuple[int, int]] = []
    last: int | None = None
    for seq in seqs:
        if last is not None and seq != last + 1:
            out.append((last, seq))
        last = seq
    return out


def encoded(estimates: Iterable[Estimate]) -> list[bytes]:
    """The wire bytes (what Zenoh and the log carry): equality with NaN fields is exact."""
    return [wire.encode(e) for e in estimates]
