"""The byte transports under a MAVLink source, each on a real loopback socket or pyserial's
``loop://`` device: what a read returns, when it waits, what it sends, how a loss is said."""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from navkf.drivers.mavlink import link
from navkf.drivers.mavlink.link import (
    LinkLostError,
    LinkUrl,
    SerialLink,
    TcpInLink,
    TcpLink,
    UdpLink,
    open_link,
    parse_url,
)
from navkf.errors import ConfigError, DriverError
from tests.conftest import free_port, free_udp_port

HOST = "127.0.0.1"


# -- connection strings -----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:127.0.0.1:14550", LinkUrl("udpin", HOST, 14550)),
        ("udp:127.0.0.1:14550", LinkUrl("udpin", HOST, 14550)),
        ("  udpout:10.0.0.2:14555 \n", LinkUrl("udpout", "10.0.0.2", 14555)),
        ("tcp:localhost:5760", LinkUrl("tcp", "localhost", 5760)),
        ("tcpin:0.0.0.0:1", LinkUrl("tcpin", "0.0.0.0", 1)),
        ("tcpin:127.0.0.1:65535", LinkUrl("tcpin", HOST, 65535)),
        ("udpin:::1:14550", LinkUrl("udpin", "::1", 14550)),  # the port after the last colon
        ("flight.TLOG", LinkUrl("tlog", device="flight.TLOG")),
        ("/dev/ttyACM0", LinkUrl("serial", device="/dev/ttyACM0")),
        ("COM3", LinkUrl("serial", device="COM3")),
    ],
)
def test_a_connection_string_names_its_kind_and_target(url: str, expected: LinkUrl) -> None:
    assert parse_url(url) == expected


def test_a_link_prints_as_its_connection_string() -> None:
    assert str(LinkUrl("udpout", HOST, 14555)) == "udpout:127.0.0.1:14555"
    assert str(LinkUrl("serial", device="/dev/ttyUSB0")) == "/dev/ttyUSB0"
    assert str(LinkUrl("tlog", device="a.tlog")) == "a.tlog"


@pytest.mark.parametrize(
    "url",
    ["udpin:127.0.0.1:0", "udpin:127.0.0.1:65536", "udpin:127.0.0.1", "udpin::14550",
     "tcp:host:port", "tcp:host:-1", "udpout:h:"],
)  # fmt: skip
def test_a_network_url_needs_a_host_and_a_port_1_to_65535(url: str) -> None:
    with pytest.raises(ConfigError, match=r"expected \w+:HOST:PORT with a port 1\.\.65535"):
        parse_url(url)


@pytest.mark.parametrize(
    "url",
    ["mcast:239.0.0.1:14550", "udpbcast:10.0.0.255:14550", "ws:h:1", "wsserver:h:1",
     "uds:/tmp/s", "udsin:/tmp/s", "http://example.org"],
)  # fmt: skip
def test_a_scheme_this_driver_does_not_read_is_refused(url: str) -> None:
    with pytest.raises(ConfigError, match="not a link this driver reads"):
        parse_url(url)


def test_open_link_opens_each_live_kind_and_refuses_a_tlog(tmp_path: Path) -> None:
    port = free_udp_port()
    for kind, cls in (("udpin", UdpLink), ("udpout", UdpLink)):
        opened = open_link(LinkUrl(kind, HOST, port), 57600)
        assert type(opened) is cls and opened.datagram
        opened.close()
    tcp = open_link(LinkUrl("tcpin", HOST, free_port()), 57600)
    assert type(tcp) is TcpInLink and not tcp.datagram
    tcp.close()
    serial_link = open_link(LinkUrl("serial", device="loop://"), 921600)
    assert type(serial_link) is SerialLink and serial_link.port.baudrate == 921600
    serial_link.close()
    with pytest.raises(DriverError, match=r"a\.tlog: not a live link"):
        open_link(LinkUrl("tlog", device="a.tlog"), 57600)


# -- UDP -------------------------------------------------------------------------------------
@pytest.fixture
def udpin() -> Iterator[UdpLink]:
    opened = UdpLink(LinkUrl("udpin", HOST, free_udp_port()))
    yield opened
    opened.close()


def _send(port: int, *datagrams: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        for d in datagrams:
            out.sendto(d, (HOST, port))


def test_udpin_returns_every_datagram_waiting_in_order_with_its_arrival(udpin: UdpLink) -> None:
    datagrams = [bytes([i]) * (i + 1) for i in range(5)]
    before = time.time_ns()
    _send(udpin.url.port, *datagrams)
    got: list[tuple[bytes, int]] = []
    for _ in range(50):
        got += udpin.read(0.1)
        if len(got) >= 5:
            break
    after = time.time_ns()
    assert [d for d, _ in got] == datagrams
    stamps = [t for _, t in got]
    assert before <= stamps[0] and stamps == sorted(stamps) and stamps[-1] <= after
    assert udpin.read(0.05) == []  # drained: nothing else waits


def test_a_read_waits_up_to_its_timeout_for_the_first_datagram(udpin: UdpLink) -> None:
    started = time.monotonic()
    assert udpin.read(0.3) == []
    assert 0.25 < time.monotonic() - started < 3.0  # it waited, and it came back
    _send(udpin.url.port, b"late")
    assert [d for d, _ in udpin.read(2.0)] == [b"late"]


def test_one_read_takes_at_most_max_batch_datagrams(
    udpin: UdpLink, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(link, "MAX_BATCH", 4)
    _send(udpin.url.port, *(bytes([i]) for i in range(7)))
    time.sleep(0.2)  # all seven in the kernel buffer
    first = udpin.read(1.0)
    assert [d for d, _ in first] == [bytes([i]) for i in range(4)]
    assert [d for d, _ in udpin.read(1.0)] == [bytes([i]) for i in range(4, 7)]


def test_udp_asks_for_a_large_kernel_buffer(udpin: UdpLink) -> None:
    cap = int(Path("/proc/sys/net/core/rmem_max").read_text())
    got = udpin.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    assert got == 2 * min(link.UDP_RCVBUF_BYTES, cap)  # Linux doubles what it grants
    assert link.UDP_RCVBUF_BYTES == 4 << 20


def test_udpin_on_a_port_in_use_says_so() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind((HOST, 0))
        port = taken.getsockname()[1]
        with pytest.raises(DriverError, match=rf"cannot listen on udpin:127\.0\.0\.1:{port}: "):
            UdpLink(LinkUrl("udpin", HOST, port))


def _heartbeats(sock: socket.socket, wait_s: float) -> list[Any]:
    sock.settimeout(wait_s)
    parser = mavlink2.MAVLink(None)
    out = []
    try:
        while True:
            data, _ = sock.recvfrom(65535)
            out += parser.parse_buffer(data) or []
            sock.settimeout(0.05)
    except TimeoutError:
        return out


def test_udpout_sends_a_gcs_heartbeat_once_a_period_and_reads_the_replies(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as autopilot:
        autopilot.bind((HOST, 0))
        out = UdpLink(LinkUrl("udpout", HOST, autopilot.getsockname()[1]))
        try:
            assert out.read(0.01) == []
            beats = _heartbeats(autopilot, 1.0)
            assert len(beats) == 1
            beat = beats[0]
            assert beat.get_type() == "HEARTBEAT"
            assert beat.type == mavlink2.MAV_TYPE_GCS
            assert beat.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
            assert beat.get_srcSystem() == 255
            assert beat.get_srcComponent() == mavlink2.MAV_COMP_ID_MISSIONPLANNER
            # within the period: no second one
            out.read(0.01)
            assert _heartbeats(autopilot, 0.1) == []
            # the autopilot answers where the heartbeat came from
            autopilot.sendto(b"stream", out.sock.getsockname())
            assert [d for d, _ in out.read(1.0)] == [b"stream"]
            # a period later: the next heartbeat
            monkeypatch.setattr(link, "HEARTBEAT_PERIOD_S", 0.05)
            out._next_heartbeat = time.monotonic()
            out.read(0.01)
            assert len(_heartbeats(autopilot, 1.0)) == 1
        finally:
            out.close()


def test_udpout_to_nobody_is_no_loss_of_the_link() -> None:
    # the heartbeat's ICMP "port unreachable" comes back as a refused receive
    out = UdpLink(LinkUrl("udpout", HOST, free_udp_port()))
    try:
        for _ in range(5):
            assert out.read(0.05) == []
    finally:
        out.close()


def test_udpin_does_not_send_heartbeats(udpin: UdpLink) -> None:
    assert udpin._heartbeat == b""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind((HOST, 0))
        peer.sendto(b"x", (HOST, udpin.url.port))
        assert [d for d, _ in udpin.read(1.0)] == [b"x"]
        assert _heartbeats(peer, 0.2) == []


def test_a_link_closed_under_a_read_is_lost(udpin: UdpLink) -> None:
    udpin.sock.close()
    with pytest.raises(LinkLostError, match="link closed"):
        udpin.read(0.05)


# -- TCP -------------------------------------------------------------------------------------
@pytest.fixture
def server() -> Iterator[socket.socket]:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        s.listen(2)
        s.settimeout(5.0)
        yield s


def _read_until(opened: TcpLink | TcpInLink, n_bytes: int) -> bytes:
    got = b""
    for _ in range(100):
        got += b"".join(d for d, _ in opened.read(0.05))
        if len(got) >= n_bytes:
            break
    return got


def test_tcp_reads_the_stream_and_says_when_the_peer_closes(server: socket.socket) -> None:
    url = LinkUrl("tcp", HOST, server.getsockname()[1])
    client = TcpLink(url)
    try:
        assert client.sock is not None
        assert client.sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
        peer, _ = server.accept()
        peer.sendall(b"abc" * 1000)
        assert _read_until(client, 3000) == b"abc" * 1000
        # bytes then EOF: the bytes first, the loss on the next read
        peer.sendall(b"last")
        peer.close()
        time.sleep(0.2)
        assert b"".join(d for d, _ in client.read(1.0)) == b"last"
        with pytest.raises(LinkLostError, match=r"tcp:127\.0\.0\.1:\d+: closed by the peer"):
            client.read(1.0)
        # reconnect: a new connection to the same server
        client.reconnect()
        again, _ = server.accept()
        again.sendall(b"back")
        assert _read_until(client, 4) == b"back"
        again.close()
    finally:
        client.close()
    assert client.sock is None
    with pytest.raises(LinkLostError, match="not connected"):
        client.read(0.01)


def test_tcp_to_nobody_cannot_connect() -> None:
    port = free_port()
    with pytest.raises(DriverError, match=rf"cannot connect to tcp:127\.0\.0\.1:{port}: "):
        TcpLink(LinkUrl("tcp", HOST, port))


def test_tcpin_takes_one_client_then_the_next_after_it_leaves() -> None:
    server = TcpInLink(LinkUrl("tcpin", HOST, free_port()))
    try:
        assert server.read(0.05) == []  # nobody yet
        first = socket.create_connection((HOST, server.url.port), 2.0)
        assert server.read(2.0) == [] and server.client is not None  # accepted, nothing read
        first.sendall(b"one")
        assert _read_until(server, 3) == b"one"
        first.close()
        with pytest.raises(LinkLostError, match="closed by the peer"):
            for _ in range(100):
                server.read(0.05)
        assert server.client is None
        second = socket.create_connection((HOST, server.url.port), 2.0)
        for _ in range(100):
            server.read(0.05)
            if server.client is not None:
                break
        second.sendall(b"two")
        assert _read_until(server, 3) == b"two"
        second.close()
    finally:
        server.close()
    assert server.client is None and server.listener.fileno() == -1


def test_tcpin_on_a_port_in_use_says_so(server: socket.socket) -> None:
    port = server.getsockname()[1]
    with pytest.raises(DriverError, match=rf"cannot listen on tcpin:127\.0\.0\.1:{port}: "):
        TcpInLink(LinkUrl("tcpin", HOST, port))


# -- serial (pyserial's loop:// device: what is written is read back) ------------------------
def test_serial_reads_what_is_waiting_and_waits_up_to_its_timeout() -> None:
    port = SerialLink(LinkUrl("serial", device="loop://"), 115200)
    try:
        assert port.port.baudrate == 115200
        started = time.monotonic()
        assert port.read(0.2) == []
        assert 0.15 < time.monotonic() - started < 3.0
        port.port.write(b"\xfe\x09mavlink")
        got = port.read(1.0)
        assert len(got) == 1 and got[0][0] == b"\xfe\x09mavlink"
        assert abs(got[0][1] - time.time_ns()) < 5e9
    finally:
        port.close()
    assert port.port is None
    with pytest.raises(LinkLostError, match="loop://: not open"):
        port.read(0.01)


def test_a_serial_device_that_is_not_there_says_so(tmp_path: Path) -> None:
    missing = tmp_path / "ttyACM9"
    with pytest.raises(DriverError, match=f"cannot open serial device {missing}: "):
        SerialLink(LinkUrl("serial", device=str(missing)), 57600)


# -- what each failure says, and where nothing waits ------------------------------------------
class _FailingSocket:
    """A real UDP socket whose ``recvfrom``/``sendto`` fail as a network stack can (an
    interface gone, an ICMP error): those cannot be produced on loopback, so a fake."""

    def __init__(self, sock: socket.socket, recv_error: OSError | None, send_error: bool) -> None:
        self.sock, self.recv_error, self.send_error = sock, recv_error, send_error

    def fileno(self) -> int:
        return self.sock.fileno()

    def recvfrom(self, size: int) -> tuple[bytes, Any]:
        if self.recv_error is not None:
            raise self.recv_error
        return self.sock.recvfrom(size)

    def sendto(self, data: bytes, address: Any) -> int:
        if self.send_error:
            raise OSError(101, "Network is unreachable")
        return self.sock.sendto(data, address)

    def close(self) -> None:
        self.sock.close()


def _failing(opened: UdpLink, recv_error: OSError | None, send_error: bool = False) -> None:
    opened.sock = _FailingSocket(opened.sock, recv_error, send_error)  # type: ignore[assignment]


def test_a_udp_receive_error_is_a_lost_link_that_says_why(udpin: UdpLink) -> None:
    _send(udpin.url.port, b"x")
    time.sleep(0.1)
    _failing(udpin, OSError(100, "Network is down"))
    with pytest.raises(LinkLostError) as lost:
        udpin.read(1.0)
    assert str(lost.value) == f"udpin:127.0.0.1:{udpin.url.port}: Network is down"


@pytest.mark.parametrize("error", [ConnectionRefusedError(111, "refused"), BlockingIOError()])
def test_a_refused_or_empty_udp_receive_ends_the_batch_not_the_link(
    udpin: UdpLink, error: OSError
) -> None:
    _send(udpin.url.port, b"x")
    time.sleep(0.1)
    _failing(udpin, error)
    assert udpin.read(1.0) == []


def test_a_heartbeat_that_cannot_be_sent_is_tried_again_later() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as autopilot:
        autopilot.bind((HOST, 0))
        out = UdpLink(LinkUrl("udpout", HOST, autopilot.getsockname()[1]))
        try:
            _failing(out, None, send_error=True)
            assert out.read(0.01) == []  # no route yet: nothing raised
            assert isinstance(out.sock, _FailingSocket)
            out.sock.send_error = False  # the route is back
            out._next_heartbeat = time.monotonic()
            out.read(0.01)
            assert len(_heartbeats(autopilot, 1.0)) == 1
        finally:
            out.close()


def test_the_gcs_heartbeat_carries_no_mode_and_an_uninitialised_state() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as autopilot:
        autopilot.bind((HOST, 0))
        out = UdpLink(LinkUrl("udpout", HOST, autopilot.getsockname()[1]))
        try:
            out.read(0.01)
            (beat,) = _heartbeats(autopilot, 1.0)
        finally:
            out.close()
    assert (beat.base_mode, beat.custom_mode, beat.system_status) == (0, 0, 0)


def _reset(peer: socket.socket) -> None:
    """Close with an RST (SO_LINGER 0): the other end's next receive fails."""
    peer.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
    peer.close()


def test_a_tcp_reset_is_a_lost_link_that_says_why(server: socket.socket) -> None:
    port = server.getsockname()[1]
    client = TcpLink(LinkUrl("tcp", HOST, port))
    try:
        peer, _ = server.accept()
        assert client.read(0.1) == []  # connected, nothing sent: the read waits, then returns
        _reset(peer)
        time.sleep(0.1)
        with pytest.raises(LinkLostError) as lost:
            client.read(1.0)
        assert str(lost.value) == f"tcp:127.0.0.1:{port}: Connection reset by peer"
    finally:
        client.close()


def test_a_tcp_read_takes_the_stream_in_chunks_of_64_kib(server: socket.socket) -> None:
    client = TcpLink(LinkUrl("tcp", HOST, server.getsockname()[1]))
    try:
        peer, _ = server.accept()
        peer.setblocking(False)
        sent = 0
        with contextlib.suppress(BlockingIOError):
            while sent < 1 << 20:
                sent += peer.send(b"\x55" * 65536)
        time.sleep(0.2)
        sizes = [len(d) for d, _ in client.read(1.0)]
        assert max(sizes) == 1 << 16 and sum(sizes) <= sent
        peer.close()
    finally:
        client.close()


def test_tcp_messages_say_what_failed_and_where(server: socket.socket) -> None:
    port = free_port()
    with pytest.raises(DriverError) as refused:
        TcpLink(LinkUrl("tcp", HOST, port))
    assert str(refused.value) == f"cannot connect to tcp:127.0.0.1:{port}: Connection refused"
    taken = server.getsockname()[1]
    with pytest.raises(DriverError) as in_use:
        TcpInLink(LinkUrl("tcpin", HOST, taken))
    assert str(in_use.value) == f"cannot listen on tcpin:127.0.0.1:{taken}: Address already in use"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp_taken:
        udp_taken.bind((HOST, 0))
        udp_port = udp_taken.getsockname()[1]
        with pytest.raises(DriverError) as udp_in_use:
            UdpLink(LinkUrl("udpin", HOST, udp_port))
    assert str(udp_in_use.value) == (
        f"cannot listen on udpin:127.0.0.1:{udp_port}: Address already in use"
    )


def test_a_connect_to_a_server_that_does_not_answer_gives_up_after_its_timeout() -> None:
    # a listener whose accept queue is full drops further SYNs: the connect hangs
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as full:
        full.bind((HOST, 0))
        full.listen(0)
        port = full.getsockname()[1]
        pending = []
        for _ in range(3):
            c = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            c.setblocking(False)
            with contextlib.suppress(BlockingIOError):
                c.connect((HOST, port))
            pending.append(c)
        time.sleep(0.2)
        started = time.monotonic()
        try:
            with pytest.raises(DriverError) as gave_up:
                TcpLink(LinkUrl("tcp", HOST, port))
        finally:
            for c in pending:
                c.close()
    waited = time.monotonic() - started
    assert str(gave_up.value) == f"cannot connect to tcp:127.0.0.1:{port}: timed out"
    assert link.CONNECT_TIMEOUT_S - 0.5 < waited < 3 * link.CONNECT_TIMEOUT_S


def test_tcpin_says_which_link_a_client_left_and_waits_on_a_quiet_one() -> None:
    server = TcpInLink(LinkUrl("tcpin", HOST, free_port()))
    try:
        assert not server.listener.getblocking()  # a client gone before accept cannot hang it
        client = socket.create_connection((HOST, server.url.port), 2.0)
        for _ in range(100):
            server.read(0.05)
            if server.client is not None:
                break
        assert server.read(0.1) == []  # connected and quiet: waits, then returns
        _reset(client)
        time.sleep(0.1)
        with pytest.raises(LinkLostError) as lost:
            server.read(1.0)
        assert str(lost.value) == f"tcpin:127.0.0.1:{server.url.port}: Connection reset by peer"
        again = socket.create_connection((HOST, server.url.port), 2.0)
        for _ in range(100):
            server.read(0.05)
            if server.client is not None:
                break
        again.close()
        with pytest.raises(LinkLostError) as closed:
            for _ in range(100):
                server.read(0.05)
        assert str(closed.value) == f"tcpin:127.0.0.1:{server.url.port}: closed by the peer"
    finally:
        server.close()


class _FullListener:
    """A listening socket whose ``accept`` fails as a process out of file descriptors
    does (EMFILE): a real pending client makes it readable; the failure is faked."""

    def __init__(self, real: socket.socket) -> None:
        self.real = real

    def fileno(self) -> int:
        return self.real.fileno()

    def accept(self) -> tuple[socket.socket, Any]:
        raise OSError(24, "Too many open files")

    def close(self) -> None:
        self.real.close()


def test_tcpin_out_of_file_descriptors_is_a_lost_link_that_says_why() -> None:
    server = TcpInLink(LinkUrl("tcpin", HOST, free_port()))
    client = socket.create_connection((HOST, server.url.port), 2.0)
    try:
        server.listener = _FullListener(server.listener)  # type: ignore[assignment]
        with pytest.raises(LinkLostError) as lost:
            server.read(1.0)
        assert str(lost.value) == f"tcpin:127.0.0.1:{server.url.port}: Too many open files"
        assert server.client is None
    finally:
        client.close()
        server.close()


def test_a_scheme_refusal_names_what_the_driver_reads() -> None:
    with pytest.raises(ConfigError) as refused:
        parse_url("mcast:239.0.0.1:14550")
    assert str(refused.value) == (
        "url 'mcast:239.0.0.1:14550': not a link this driver reads (udpin:, udpout:, tcp:, "
        "tcpin:, a serial device, a .tlog file)"
    )
    # a device path may hold colons: it is a device, not a scheme
    by_path = "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0"
    assert parse_url(by_path) == LinkUrl("serial", device=by_path)


def test_a_serial_read_never_blocks_and_returns_as_soon_as_bytes_come() -> None:
    port = SerialLink(LinkUrl("serial", device="loop://"), 57600)
    try:
        assert port.port.timeout == 0  # a read takes what is waiting, nothing more
        writer = threading.Timer(0.05, port.port.write, (b"late",))
        started = time.monotonic()
        writer.start()
        got = port.read(3.0)
        took = time.monotonic() - started
        writer.join()
        assert [d for d, _ in got] == [b"late"] and took < 0.5  # polled, not slept through
    finally:
        port.close()


def test_a_serial_device_gone_under_a_read_is_a_lost_link() -> None:
    port = SerialLink(LinkUrl("serial", device="loop://"), 57600)
    port.port.close()  # pyserial refuses a closed port as a device unplugged
    with pytest.raises(LinkLostError) as lost:
        port.read(0.1)
    assert str(lost.value).startswith("loop://: ") and "not open" in str(lost.value)
    port.close()


def test_closing_a_serial_device_that_fails_to_close_still_lets_it_go() -> None:
    port = SerialLink(LinkUrl("serial", device="loop://"), 57600)
    real = port.port

    class Unplugged:  # a USB adapter pulled out: its close raises (no hardware here)
        def close(self) -> None:
            raise OSError(19, "No such device")

    port.port = Unplugged()
    port.close()
    assert port.port is None
    real.close()
