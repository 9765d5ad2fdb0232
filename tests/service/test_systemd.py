"""The systemd notify protocol: a datagram per state, and never a stalled loop."""

from __future__ import annotations

import os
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


def test_an_at_sign_names_an_abstract_socket(monkeypatch: pytest.MonkeyPatch) -> None:
    name = f"navkf-test-notify-{os.getpid()}-{time.monotonic_ns()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as receiver:
        receiver.bind("\0" + name)  # the abstract namespace: no file, "@name" in $NOTIFY_SOCKET
        receiver.settimeout(2.0)
        monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
        assert systemd.notify("READY=1") is True
        assert receiver.recv(64) == b"READY=1"
    assert systemd.notify("READY=1") is False  # nobody bound to that name any more


def test_notify_is_false_when_nobody_listens_or_the_variable_is_empty(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / "absent.sock"))
    assert systemd.notify("READY=1") is False
    monkeypatch.setenv("NOTIFY_SOCKET", "")
    assert systemd.notify("READY=1") is False


@pytest.mark.parametrize(
    ("usec", "pid", "expected"),
    [
        ("3000000", None, 1.5),  # half the period: two pings per WatchdogSec=
        ("20000000", None, 10.0),
        ("1", None, 5e-7),
        ("3000000", "self", 1.5),  # for this process
        ("3000000", "", 1.5),  # an empty WATCHDOG_PID: not restricted to another process
        ("3000000", "other", None),  # for another process (a parent, say): not for us
        (None, None, None),  # no watchdog
        (None, "self", None),
        ("", None, None),
        ("3s", None, None),  # not a number of microseconds
    ],
)
def test_watchdog_interval_is_half_the_period_for_this_process_only(
    usec: str | None, pid: str | None, expected: float | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name, value in (("WATCHDOG_USEC", usec), ("WATCHDOG_PID", pid)):
        if value is None:
            monkeypatch.delenv(name, raising=False)
        else:
            own = str(os.getpid())
            monkeypatch.setenv(name, {"self": own, "other": str(os.getpid() + 1)}.get(value, value))
    got = systemd.watchdog_interval_s()
    if expected is None:
        assert got is None
    else:
        assert got is not None
        assert expected * (1 - 1e-12) <= got <= expected * (1 + 1e-12)
