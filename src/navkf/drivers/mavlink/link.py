"""The byte transports under a MAVLink source: UDP, TCP, serial.

:func:`parse_url` reads a pymavlink connection string (checked when the
config is read); :func:`open_link` opens it. A :class:`Link` is read with
``read(timeout_s)``: every datagram or chunk available now (waiting at most
``timeout_s`` for the first), each with its wall-clock arrival time. Reads drain
the socket completely each time (up to :data:`MAX_BATCH` datagrams), and UDP
sockets ask for a :data:`UDP_RCVBUF_BYTES` kernel buffer, so a burst is not
dropped by the kernel while the driver maps the previous one.

:class:`LinkLostError` means the link went away (peer closed, reset, serial device
unplugged); :meth:`Link.reconnect` re-establishes it (the driver retries once a
second and counts). ``udpout:`` sends a ground-station ``HEARTBEAT`` once a
second so that the autopilot (or router) learns where to send its stream, as
QGroundControl and MAVProxy do; the other kinds send nothing.
"""

from __future__ import annotations

import contextlib
import select
import socket
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import serial

from navkf.drivers.mavlink import dialect
from navkf.errors import ConfigError, DriverError

__all__ = [
    "MAX_BATCH",
    "UDP_RCVBUF_BYTES",
    "Link",
    "LinkLostError",
    "LinkUrl",
    "open_link",
    "parse_url",
]

MAX_BATCH = 4096
"""Datagrams (or chunks) one ``read`` takes at most before the driver maps them."""
UDP_RCVBUF_BYTES = 4 << 20
"""Kernel receive buffer asked for (Linux caps it at ``net.core.rmem_max``)."""
HEARTBEAT_PERIOD_S = 1.0
CONNECT_TIMEOUT_S = 2.0


class LinkLostError(DriverError):
    """The link went away; :meth:`Link.reconnect` may bring it back."""


@dataclass(frozen=True, slots=True)
class LinkUrl:
    """A parsed connection string: ``kind`` (udpin, udpout, tcp, tcpin, serial, tlog) and target."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""

    def __str__(self) -> str:
        if self.kind in ("serial", "tlog"):
            return self.device
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str) -> LinkUrl:
    """``udpin:H:P`` (or ``udp:``), ``udpout:``, ``tcp:``, ``tcpin:``, ``X.tlog``, a device.

    :class:`ConfigError` for a network URL without a valid host:port, or a
    pymavlink scheme this driver does not read (multicast, websocket, ...).
    """
    url = url.strip()
    scheme, sep, rest = url.partition(":")
    kinds = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}
    if url.lower().endswith(".tlog"):
        return LinkUrl("tlog", device=url)
    if sep and scheme in kinds:
        host, sep2, port_text = rest.rpartition(":")
        if not sep2 or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
            raise ConfigError(f"url {url!r}: expected {scheme}:HOST:PORT with a port 1..65535")
        return LinkUrl(kinds[scheme], host=host, port=int(port_text))
    if (sep and scheme in ("mcast", "udpbcast", "ws", "wsserver", "uds", "udsin")) or "://" in url:
        raise ConfigError(
            f"url {url!r}: not a link this driver reads (udpin:, udpout:, tcp:, tcpin:, "
            "a serial device, a .tlog file)"
        )
    return LinkUrl("serial", device=url)


class Link(ABC):
    """One open transport."""

    #: every read is whole packets (UDP): a packet never spans two reads
    datagram: bool = False

    @abstractmethod
    def read(self, timeout_s: float) -> list[tuple[bytes, int]]:
        """``[(bytes, arrival wall-clock ns), ...]``; ``[]`` if nothing came in ``timeout_s``."""

    def reconnect(self) -> None:  # noqa: B027 - links that cannot be lost need nothing
        """Re-establish a lost link (:class:`DriverError` if it cannot be, yet)."""

    @abstractmethod
    def close(self) -> None:
        """Release the transport."""


def _wait_readable(sock: Any, timeout_s: float) -> bool:
    try:
        readable, _, _ = select.select([sock], [], [], timeout_s)
    except (OSError, ValueError) as exc:  # closed under us by stop()
        raise LinkLostError(f"link closed ({exc})") from None
    return bool(readable)


def _gcs_heartbeat() -> bytes:
    mav = dialect.MAVLink(None, srcSystem=255, srcComponent=dialect.MAV_COMP_ID_MISSIONPLANNER)
    msg = mav.heartbeat_encode(dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    return bytes(msg.pack(mav))


class UdpLink(Link):
    """``udpin``: bound to HOST:PORT; ``udpout``: sends heartbeats to HOST:PORT, reads replies."""

    datagram = True

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            with contextlib.suppress(OSError):
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
            if url.kind == "udpin":
                self.sock.bind((url.host, url.port))
            self.sock.setblocking(False)
        except OSError as exc:
            self.sock.close()
            raise DriverError(f"cannot listen on {url}: {exc.strerror or exc}") from None
        self._heartbeat = _gcs_heartbeat() if url.kind == "udpout" else b""
        self._next_heartbeat = 0.0

    def read(self, timeout_s: float) -> list[tuple[bytes, int]]:
        if self._heartbeat:
            now = time.monotonic()
            if now >= self._next_heartbeat:
                self._next_heartbeat = now + HEARTBEAT_PERIOD_S
                with contextlib.suppress(OSError):  # nobody listening yet: try again later
                    self.sock.sendto(self._heartbeat, (self.url.host, self.url.port))
        if not _wait_readable(self.sock, timeout_s):
            return []
        out: list[tuple[bytes, int]] = []
        recv = self.sock.recvfrom
        for _ in range(MAX_BATCH):
            try:
                data, _addr = recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # udpout: an ICMP "port unreachable" of a heartbeat
                break
            except OSError as exc:
                raise LinkLostError(f"{self.url}: {exc.strerror or exc}") from None
            out.append((data, time.time_ns()))
        return out

    def close(self) -> None:
        self.sock.close()


class TcpLink(Link):
    """``tcp``: a client of HOST:PORT (an autopilot's or router's TCP server)."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self.sock: socket.socket | None = None
        self.reconnect()

    def reconnect(self) -> None:
        self.close()
        try:
            sock = socket.create_connection((self.url.host, self.url.port), CONNECT_TIMEOUT_S)
        except OSError as exc:
            raise DriverError(f"cannot connect to {self.url}: {exc.strerror or exc}") from None
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock

    def read(self, timeout_s: float) -> list[tuple[bytes, int]]:
        if self.sock is None:
            raise LinkLostError(f"{self.url}: not connected")
        return _read_stream(self.sock, timeout_s, str(self.url))

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


def _read_stream(sock: socket.socket, timeout_s: float, where: str) -> list[tuple[bytes, int]]:
    if not _wait_readable(sock, timeout_s):
        return []
    out: list[tuple[bytes, int]] = []
    for _ in range(MAX_BATCH):
        try:
            data = sock.recv(1 << 16)
        except (BlockingIOError, InterruptedError):
            break
        except OSError as exc:
            raise LinkLostError(f"{where}: {exc.strerror or exc}") from None
        if not data:
            if out:
                break  # deliver what came first; the next read sees the EOF again
            raise LinkLostError(f"{where}: closed by the peer")
        out.append((data, time.time_ns()))
    return out


class TcpInLink(Link):
    """``tcpin``: listens on HOST:PORT and reads one client at a time."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self.client: socket.socket | None = None
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind((url.host, url.port))
            self.listener.listen(1)
            self.listener.setblocking(False)
        except OSError as exc:
            self.listener.close()
            raise DriverError(f"cannot listen on {url}: {exc.strerror or exc}") from None

    def read(self, timeout_s: float) -> list[tuple[bytes, int]]:
        if self.client is None:
            if not _wait_readable(self.listener, timeout_s):
                return []
            try:
                client, _addr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return []
            except OSError as exc:
                raise LinkLostError(f"{self.url}: {exc.strerror or exc}") from None
            client.setblocking(False)
            self.client = client
            return []
        try:
            return _read_stream(self.client, timeout_s, str(self.url))
        except LinkLostError:
            self.client.close()
            self.client = None  # the next read waits for the next client
            raise

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        self.listener.close()


class SerialLink(Link):
    """A serial device (``/dev/ttyACM0``, ``COM3``) at ``baud``, through pyserial."""

    def __init__(self, url: LinkUrl, baud: int) -> None:
        self.url = url
        self.baud = baud
        self.port: Any = None
        self.reconnect()

    def reconnect(self) -> None:
        self.close()
        try:
            self.port = serial.serial_for_url(self.url.device, baudrate=self.baud, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DriverError(f"cannot open serial device {self.url.device}: {exc}") from None

    def read(self, timeout_s: float) -> list[tuple[bytes, int]]:
        port = self.port
        if port is None:
            raise LinkLostError(f"{self.url.device}: not open")
        deadline = time.monotonic() + timeout_s
        try:
            while True:
                waiting = port.in_waiting
                if waiting:
                    return [(bytes(port.read(waiting)), time.time_ns())]
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return []
                time.sleep(min(remaining, 0.002))
        except (serial.SerialException, OSError) as exc:
            raise LinkLostError(f"{self.url.device}: {exc}") from None

    def close(self) -> None:
        if self.port is not None:
            with contextlib.suppress(Exception):
                self.port.close()
            self.port = None


def open_link(url: LinkUrl, baud: int) -> Link:
    """Open ``url`` (not a tlog). :class:`DriverError` with the reason if it cannot be."""
    if url.kind in ("udpin", "udpout"):
        return UdpLink(url)
    if url.kind == "tcp":
        return TcpLink(url)
    if url.kind == "tcpin":
        return TcpInLink(url)
    if url.kind == "serial":
        return SerialLink(url, baud)
    raise DriverError(f"{url}: not a live link")
