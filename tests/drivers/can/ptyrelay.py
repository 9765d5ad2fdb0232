"""Two pseudo-terminals joined back to back: a null-modem cable for ``slcan`` tests.

This machine has no SocketCAN, so a cross-process CAN bus is python-can's
``slcan`` interface (an ASCII serial protocol, as CANable adapters speak) on
both ends of a byte link. :class:`PtyRelay` opens two pty pairs and a thread
copies what one master reads to the other master, both ways: a process
opening ``relay.a`` and one opening ``relay.b`` talk as over a serial cable.

Bounded: each direction buffers at most ``max_pending`` bytes (a side that
stops reading loses the excess, counted in ``dropped``); the thread wakes at
least every 50 ms and :meth:`stop` joins it (also on ``with`` exit). The
relay keeps the slave ends open itself, so a process closing its side (or
dying) does not end the link for the next one.

    with PtyRelay() as relay:
        subprocess.Popen([... "navkf", "sim", "--to", f"can:slcan:{relay.a}"])
        subprocess.Popen([... "navkf", "run", ...])  # channel = relay.b
"""

from __future__ import annotations

import contextlib
import errno
import os
import pty
import select
import threading
import tty
from collections import Counter
from types import TracebackType

__all__ = ["PtyRelay"]

_CHUNK = 65536
_WAKE_S = 0.05


class PtyRelay:
    """Two pty slave paths, ``a`` and ``b``, whose masters are joined by a copying thread."""

    def __init__(self, *, max_pending: int = 8 << 20) -> None:
        self.max_pending = max_pending
        self.counters: Counter[str] = Counter()
        """``a_to_b``, ``b_to_a`` (bytes relayed), ``dropped`` (bytes over ``max_pending``)."""
        self._fds: list[int] = []
        masters, self._paths = [], []
        try:
            for _ in range(2):
                master, slave = pty.openpty()
                self._fds += [master, slave]
                tty.setraw(slave)  # no echo, no CR/LF translation: bytes pass unchanged
                os.set_blocking(master, False)
                masters.append(master)
                self._paths.append(os.ttyname(slave))
        except BaseException:
            self._close_fds()
            raise
        self._masters = masters
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pty-relay", daemon=True)

    @property
    def a(self) -> str:
        """The first serial device (``/dev/pts/N``)."""
        return self._paths[0]

    @property
    def b(self) -> str:
        """The second serial device."""
        return self._paths[1]

    def start(self) -> PtyRelay:
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise RuntimeError("pty relay thread did not stop")
        self._close_fds()

    def __enter__(self) -> PtyRelay:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _close_fds(self) -> None:
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self._fds = []

    def _run(self) -> None:
        a, b = self._masters
        peer = {a: b, b: a}
        name = {a: "a_to_b", b: "b_to_a"}
        pending: dict[int, bytearray] = {a: bytearray(), b: bytearray()}  # keyed by destination
        while not self._stop.is_set():
            writers = [fd for fd, buf in pending.items() if buf]
            try:
                readable, writable, _ = select.select([a, b], writers, [], _WAKE_S)
            except (OSError, ValueError):
                return
            for fd in readable:
                try:
                    data = os.read(fd, _CHUNK)
                except BlockingIOError:
                    continue
                except OSError as exc:
                    if exc.errno == errno.EIO:  # no slave open: cannot happen, we hold one
                        continue
                    return
                buf = pending[peer[fd]]
                room = self.max_pending - len(buf)
                if len(data) > room:
                    self.counters["dropped"] += len(data) - room
                    data = data[:room]
                buf += data
                self.counters[name[fd]] += len(data)
            for fd in writable:
                buf = pending[fd]
                try:
                    n = os.write(fd, buf)
                except BlockingIOError:
                    continue
                except OSError:
                    return
                del buf[:n]
