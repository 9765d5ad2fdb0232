"""A real UDP loopback receiver for emulator tests, and an independent MAVLink 2 signature check.

:class:`UdpSink` binds 127.0.0.1 on a free port and drains it from a thread
(``--max`` bursts would overflow the kernel buffer otherwise), recording each
datagram with its arrival time. :func:`decode` parses datagrams with
pymavlink; :func:`signature_ok` recomputes a packet's signature from the
MAVLink 2 specification (SHA-256 of key, header, payload, CRC, link id and
timestamp, first 6 bytes), without pymavlink.
"""

from __future__ import annotations

import hashlib
import os
import socket
import threading
import time
from types import TracebackType
from typing import Any, Self

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
HEADER = 10
SIGNATURE = 13


class UdpSink:
    """Datagrams received on ``127.0.0.1:port`` until :meth:`close` (at most ``limit``)."""

    def __init__(self, limit: int = 1_000_000) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:  # root may exceed rmem_max: a burst of a --max run fits whole
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUFFORCE, 8 << 20)
        except (OSError, AttributeError):
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port: int = self.sock.getsockname()[1]
        self.datagrams: list[bytes] = []
        self.arrival_s: list[float] = []
        self._limit = limit
        self._running = True
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def _drain(self) -> None:
        while self._running and len(self.datagrams) < self._limit:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                break
            self.arrival_s.append(time.monotonic())
            self.datagrams.append(data)

    def wait_quiet(self, quiet_s: float = 0.3, timeout_s: float = 30.0) -> None:
        """Return once nothing arrived for ``quiet_s`` (or after ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        seen = -1
        while time.monotonic() < deadline:
            if len(self.datagrams) == seen:
                return
            seen = len(self.datagrams)
            time.sleep(quiet_s)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=5)
        self.sock.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def decode(datagrams: list[bytes], key: bytes | None = None) -> list[Any]:
    """Every message pymavlink parses from the datagrams (``BAD_DATA`` included), in order.

    With ``key``, pymavlink checks each signature (and refuses unsigned packets).
    """
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
    out: list[Any] = []
    for data in datagrams:
        out.extend(mav.parse_buffer(data) or [])
    return out


def is_signed(packet: bytes) -> bool:
    return packet[0] == MAGIC_V2 and bool(packet[2] & IFLAG_SIGNED)


def signature_fields(packet: bytes) -> tuple[int, int, bytes]:
    """``(link_id, timestamp, signature)`` of one signed MAVLink 2 packet."""
    sig = packet[-SIGNATURE:]
    return sig[0], int.from_bytes(sig[1:7], "little"), sig[7:]


def signature_ok(packet: bytes, key: bytes) -> bool:
    """The spec's check: ``sha256(key + packet up to the timestamp)[:6]`` is the signature."""
    if not is_signed(packet) or len(packet) != HEADER + packet[1] + 2 + SIGNATURE:
        return False
    return hashlib.sha256(key + packet[:-6]).digest()[:6] == packet[-6:]
