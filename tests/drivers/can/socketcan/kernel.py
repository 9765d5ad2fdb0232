"""Kernel-side helpers of the SocketCAN tests: interfaces, can-utils, frame files.

Everything here drives real tools (``ip``, ``candump``, ``canplayer``,
``cangen``, ``slcand``) on a real kernel CAN stack, bounded in time; every
process started is stopped by the context manager that started it.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import can

from navkf.core.samples import AccelSample, Estimate, PositionFix
from navkf.core.topics import ESTIMATE_TOPIC
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.options import parse_can_options
from navkf.logs import LogReader

__all__ = [
    "candump",
    "encode",
    "logged_estimates",
    "netns",
    "read_candump",
    "receivers",
    "sh",
    "vcan",
    "wait_for",
]


def sh(*argv: str, timeout_s: float = 30.0, check: bool = True) -> str:
    """Run a command; its stdout (AssertionError with its stderr when it fails)."""
    done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s, check=False)
    if check and done.returncode != 0:
        raise AssertionError(f"{' '.join(argv)}: exit {done.returncode}: {done.stderr.strip()}")
    return done.stdout


def wait_for(what: str, ready: object, timeout_s: float = 20.0) -> None:
    """Poll ``ready()`` every 50 ms until true; AssertionError naming ``what`` after the bound."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if ready():  # type: ignore[operator]
            return
        time.sleep(0.05)
    raise AssertionError(f"{what}: not within {timeout_s:g} s")


@contextlib.contextmanager
def vcan(name: str, *, mtu: int = 16) -> Iterator[str]:
    """A ``vcan`` interface ``name`` (MTU 16: classic CAN, 72: CAN FD), up; deleted after."""
    sh("ip", "link", "add", "dev", name, "type", "vcan")
    try:
        sh("ip", "link", "set", name, "mtu", str(mtu))
        sh("ip", "link", "set", "up", name)
        yield name
    finally:
        sh("ip", "link", "del", name, check=False)


@contextlib.contextmanager
def netns(*names: str) -> Iterator[None]:
    """Network namespaces ``names`` (``ip netns``), each with ``lo`` up; deleted after."""
    made: list[str] = []
    try:
        for name in names:
            sh("ip", "netns", "add", name)
            made.append(name)
            sh("ip", "-n", name, "link", "set", "lo", "up")
        yield
    finally:
        for name in made:
            sh("ip", "netns", "del", name, check=False)


def receivers(iface: str) -> int:
    """Raw CAN sockets bound to ``iface`` (the kernel's ``/proc/net/can/rcvlist_all``)."""
    try:
        text = Path("/proc/net/can/rcvlist_all").read_text()
    except OSError:
        return 0
    return sum(1 for line in text.splitlines() if line.split()[:1] == [iface])


@contextlib.contextmanager
def candump(iface: str, path: Path, *, prefix: Sequence[str] = ()) -> Iterator[Path]:
    """``candump -L iface > path`` for the block (started once its socket is bound)."""
    before = receivers(iface)
    with open(path, "wb") as out:
        proc = subprocess.Popen([*prefix, "candump", "-L", iface], stdout=out)
    try:
        if not prefix:  # another namespace: its /proc/net/can is not ours to read
            wait_for("candump bound", lambda: receivers(iface) > before or proc.poll() is not None)
        else:
            time.sleep(1.0)
        assert proc.poll() is None, f"candump {iface} exited {proc.returncode}"
        yield path
    finally:
        time.sleep(0.3)  # the last frames reach its socket
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def logged_estimates(mcap: Path) -> list[Estimate]:
    """The estimates of a daemon's MCAP log (what it computed, whatever a subscriber got)."""
    with LogReader(mcap) as reader:
        return [s for _, s in reader.iter_samples([ESTIMATE_TOPIC]) if isinstance(s, Estimate)]


def read_candump(path: Path) -> list[can.Message]:
    """The frames of a ``candump -L`` file (python-can's reader of that format)."""
    return list(can.CanutilsLogReader(path))


def encode(
    protocol: str, samples: Sequence[AccelSample | PositionFix]
) -> list[tuple[int, can.Message]]:
    """(sensor stamp, frame) of each sample, as navkf's emulator would send them."""
    codec = make_codec(parse_can_options({"protocol": protocol}, "emu"), "emu")
    return [(s.stamp_ns, f) for s in samples for f in codec.encode(s)]
