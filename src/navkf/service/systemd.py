"""The two lines of the systemd notify protocol the daemon needs (no libsystemd).

``notify("READY=1")`` when estimates flow, ``"STOPPING=1"`` on shutdown and
``"WATCHDOG=1"`` from the estimation loop when ``WatchdogSec=`` is set. Outside
systemd (no ``$NOTIFY_SOCKET``) every call is a no-op.
"""

from __future__ import annotations

import os
import socket

__all__ = ["notify", "watchdog_interval_s"]


def notify(state: str) -> bool:
    """Send ``state`` to ``$NOTIFY_SOCKET``; ``False`` if not under systemd or it failed.

    Never blocks: a receiver that does not read (its queue holds only
    ``net.unix.max_dgram_qlen`` datagrams, 10 on some kernels) would otherwise stall
    the estimation loop that sends the watchdog pings. A ping dropped then is
    followed by the next one half a watchdog period later.
    """
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):
        address = "\0" + address[1:]  # abstract namespace socket
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            sock.setblocking(False)
            sock.connect(address)
            sock.send(state.encode())
    except OSError:  # BlockingIOError included: the receiver's queue is full
        return False
    return True


def watchdog_interval_s() -> float | None:
    """Half of systemd's ``WATCHDOG_USEC`` (ping twice per period), if it is for us."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        return int(usec) / 2e6
    except ValueError:
        return None
