"""The systemd notify protocol: a datagram per state, and never a stalled loop."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from navkf.service import systemd


def test_notify_sends_one_datagram_per_state(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as receiver:
        receiver.bind(str(path))
        receiver.settimeout(2.0)
        monkeypatch.setenv("NOTIFY_SOCKET", str(path))
        assert systemd.notify("READY=1") is True
        assert systemd.notify("WATCHDOG=1") is True
        assert [receiver.recv(64), receiver.recv(64)] == [b"READY=1", b"WATCHDOG=1"]
    monkeypatch.delenv("NOTIFY_SOCKET")
    assert systemd.notify("READY=1") is False  # not under systemd: a no-op


def test_notify_never_blocks_on_a_receiver_that_does_not_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the kernel queues net.unix.max_dgram_qlen datagrams (10 on this machine): a blocking
    # send would stall the estimation loop, and its SIGTERM handling, from the 11th ping on
    path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as receiver:
        receiver.bind(str(path))
        monkeypatch.setenv("NOTIFY_SOCKET", str(path))
        started = time.monotonic()
        sent = [systemd.notify("WATCHDOG=1") for _ in range(2000)]
        elapsed = time.monotonic() - started
    assert elapsed < 10.0  # bounded: a blocking send would hang here until the test timeout
    assert sent[0] is True
    assert sent[-1] is False  # the queue filled and the rest were dropped, not waited for
    qlen = int(Path("/proc/sys/net/unix/max_dgram_qlen").read_text())
    if qlen < 2000:
        assert 1 <= sum(sent) <= qlen + 1
