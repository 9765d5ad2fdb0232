"""The live view's gate: relays viewers to the SDK on loopback, within its limits.

A stand-in for the SDK (a websockets server on 127.0.0.1) behind a real :class:`Gate`, viewers
are websockets' sync clients: no Foxglove SDK, no daemon, everything on loopback.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager

import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus, WebSocketException
from websockets.sync.client import ClientConnection, connect
from websockets.sync.server import Server, ServerConnection, serve

from navkf.errors import TransportError
from navkf.service import foxglove_gate
from navkf.service.foxglove_gate import Gate
from tests.conftest import until

PROTOCOL = "navkf-test.v1"
VIEWERS = 8
"""The documented limits: viewers at once, the largest message a viewer may send, the backlog."""
MESSAGE_BYTES = 64 * 1024
BACKLOG = 1024

pytestmark = pytest.mark.timeout(10)  # each test takes well under a second: a hang is a failure


class Upstream:
    """The SDK's stand-in: echoes every message back, or runs ``script`` per connection."""

    def __init__(self, script: Callable[[ServerConnection], None] | None = None) -> None:
        self.script = script
        self.received: list[str | bytes] = []
        self.subprotocols: list[str | None] = []
        self.extensions: list[str | None] = []  # what the gate offered (compression, ...)
        self.server: Server = serve(
            self._handle,
            "127.0.0.1",
            0,
            subprotocols=[PROTOCOL],  # type: ignore[list-item]
            compression=None,
            max_size=None,
            logger=logging.getLogger("tests.upstream"),
        )
        self.port: int = self.server.socket.getsockname()[1]
        self._thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self._thread.start()

    def _handle(self, conn: ServerConnection) -> None:
        self.subprotocols.append(conn.subprotocol)
        assert conn.request is not None
        self.extensions.append(conn.request.headers.get("Sec-WebSocket-Extensions"))
        if self.script is not None:
            self.script(conn)
            return
        try:
            for message in conn:
                self.received.append(message)
                conn.send(message)
        except ConnectionClosed:
            pass

    def close(self) -> None:
        self.server.shutdown()
        self._thread.join(2.0)


@contextmanager
def _gate(
    script: Callable[[ServerConnection], None] | None = None,
) -> Iterator[tuple[Gate, Upstream]]:
    upstream = Upstream(script)
    gate = Gate("127.0.0.1", 0, upstream.port, PROTOCOL)
    try:
        yield gate, upstream
    finally:
        gate.close()
        upstream.close()


def _viewer(gate: Gate, compression: str | None = None) -> ClientConnection:
    return connect(
        f"ws://127.0.0.1:{gate.port}",
        subprotocols=[PROTOCOL],  # type: ignore[list-item]
        open_timeout=2.0,
        close_timeout=1.0,
        max_size=None,
        compression=compression,
        logger=logging.getLogger("tests.viewer"),
    )


def _closed_with(viewer: ClientConnection) -> int | None:
    """The close code the gate sent (``None``: the connection ended without a close frame)."""
    with pytest.raises(ConnectionClosed) as caught:
        viewer.recv(timeout=3.0)
    return None if caught.value.rcvd is None else caught.value.rcvd.code


def _nothing_counted(clients: int) -> dict[str, int]:
    return {
        "foxglove_refused": 0,
        "foxglove_too_big": 0,
        "foxglove_slow_dropped": 0,
        "foxglove_clients": clients,
    }


def test_messages_are_relayed_both_ways_with_the_subprotocol() -> None:
    with _gate() as (gate, upstream):
        assert 0 < gate.port < 65536
        assert gate._server is not None
        # only where it was told to listen (no other interface)
        assert [s.getsockname() for s in gate._server.sockets] == [("127.0.0.1", gate.port)]
        with _viewer(gate, compression="deflate") as viewer:  # Foxglove's browser offers it
            assert viewer.subprotocol == PROTOCOL
            assert viewer.response is not None
            assert "Sec-WebSocket-Extensions" not in viewer.response.headers  # not accepted
            viewer.send('{"op": "subscribe"}')
            assert viewer.recv(timeout=2.0) == '{"op": "subscribe"}'
            viewer.send(b"\x01\x02\x03")
            assert viewer.recv(timeout=2.0) == b"\x01\x02\x03"
            assert gate.stats() == _nothing_counted(1)
        assert upstream.subprotocols == [PROTOCOL]  # the gate asked the SDK for it too
        assert upstream.extensions == [None]  # and offered it no compression
        assert upstream.received == ['{"op": "subscribe"}', b"\x01\x02\x03"]
        assert until(lambda: gate.stats()["foxglove_clients"] == 0)
        assert gate.stats() == _nothing_counted(0)
        assert gate.counters["foxglove_connections"] == 1
        assert gate.counters["foxglove_gate_errors"] == 0


def test_the_upstream_closing_closes_the_viewer_normally() -> None:
    def hello_then_close(conn: ServerConnection) -> None:
        conn.send("hello")
        conn.close()

    with _gate(hello_then_close) as (gate, _), _viewer(gate) as viewer:
        assert viewer.recv(timeout=2.0) == "hello"
        assert _closed_with(viewer) == 1000
        assert until(lambda: gate.stats()["foxglove_clients"] == 0)
        assert gate.stats() == _nothing_counted(0)


def test_the_sdks_messages_are_relayed_whatever_their_size() -> None:
    big = bytes(range(256)) * (8 * 1024)  # 2 MiB: a viewer's limit is not the SDK's

    def send_big(conn: ServerConnection) -> None:
        conn.send(big)
        with contextlib.suppress(ConnectionClosed):
            conn.recv(timeout=3.0)

    with _gate(send_big) as (gate, _), _viewer(gate) as viewer:
        assert viewer.recv(timeout=3.0) == big
        assert gate.stats() == _nothing_counted(1)


def test_each_viewer_gets_a_small_kernel_send_buffer() -> None:
    with _gate() as (gate, _), _viewer(gate) as viewer:
        viewer.send("x")
        assert viewer.recv(timeout=2.0) == "x"  # the relay has started
        server = gate._server
        assert server is not None
        (connection,) = server.connections
        sock = connection.transport.get_extra_info("socket")
        # Linux reports twice what was set (socket(7)); autotuned it would be megabytes
        assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF) == 2 * 64 * 1024


def test_one_viewer_more_than_the_maximum_is_refused_at_the_handshake() -> None:
    with _gate() as (gate, _):
        with ExitStack() as stack:
            viewers = [stack.enter_context(_viewer(gate)) for _ in range(VIEWERS)]
            for i, viewer in enumerate(viewers):
                viewer.send(str(i))
                assert viewer.recv(timeout=2.0) == str(i)
            assert gate.stats()["foxglove_clients"] == VIEWERS
            for _ in range(2):
                with pytest.raises(InvalidStatus) as caught:
                    _viewer(gate)
                assert caught.value.response.status_code == 503
                assert caught.value.response.body == b"at most 8 viewers at once\n"
            assert gate.stats() == {
                **_nothing_counted(VIEWERS),
                "foxglove_refused": 2,
            }
            viewers.pop().close()  # one leaves: the next one is let in
            assert until(lambda: gate.stats()["foxglove_clients"] == VIEWERS - 1)
            viewers.append(stack.enter_context(_viewer(gate)))
            viewers[-1].send("again")
            assert viewers[-1].recv(timeout=2.0) == "again"
            assert gate.stats()["foxglove_clients"] == VIEWERS
            assert gate.counters["foxglove_connections"] == VIEWERS + 1
        assert until(lambda: gate.stats()["foxglove_clients"] == 0)
        assert gate.stats()["foxglove_refused"] == 2


def test_a_message_of_the_maximum_size_is_relayed() -> None:
    with _gate() as (gate, upstream), _viewer(gate) as viewer:
        viewer.send(b"m" * MESSAGE_BYTES)
        assert viewer.recv(timeout=2.0) == b"m" * MESSAGE_BYTES
        assert upstream.received == [b"m" * MESSAGE_BYTES]
        assert gate.stats() == _nothing_counted(1)


@pytest.mark.parametrize(
    "message",
    [
        [b"b" * (MESSAGE_BYTES + 1)],
        [b"f" * (MESSAGE_BYTES // 2), b"f" * (MESSAGE_BYTES // 2 + 1)],  # fragments
    ],
    ids=["whole", "fragmented"],
)
def test_a_bigger_message_closes_that_viewer_with_1009(message: list[bytes]) -> None:
    with _gate() as (gate, upstream):
        with _viewer(gate) as other, _viewer(gate) as viewer:
            viewer.send(message[0] if len(message) == 1 else iter(message))
            assert _closed_with(viewer) == 1009
            assert until(lambda: gate.stats()["foxglove_clients"] == 1)
            assert gate.stats() == {**_nothing_counted(1), "foxglove_too_big": 1}
            other.send("still here")  # the other viewer is not affected
            assert other.recv(timeout=2.0) == "still here"
            with _viewer(gate) as again:
                again.send(message[0] if len(message) == 1 else iter(message))
                assert _closed_with(again) == 1009
            assert until(lambda: gate.stats()["foxglove_too_big"] == 2)
            assert gate.stats() == {**_nothing_counted(1), "foxglove_too_big": 2}
        assert upstream.received == ["still here"]  # nothing of the big one reached the SDK


def _stalled(gate: Gate, monkeypatch: pytest.MonkeyPatch) -> None:
    """A viewer that reads nothing, behind no kernel buffer: the gate's queue holds all."""

    async def never_sends(queue: object, client: object) -> None:
        await asyncio.Event().wait()

    monkeypatch.setattr(gate, "_to_client", never_sends)


@pytest.mark.parametrize(("sent", "dropped"), [(BACKLOG, False), (BACKLOG + 1, True)])
def test_a_viewer_that_falls_the_backlog_behind_is_aborted(
    sent: int, dropped: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    def burst_then_close(conn: ServerConnection) -> None:
        for i in range(sent):
            conn.send(f"{i}")
        conn.close()

    with _gate(burst_then_close) as (gate, _):
        _stalled(gate, monkeypatch)
        for _ in range(2):
            with _viewer(gate) as viewer:
                code = _closed_with(viewer)
                assert until(lambda: gate.stats()["foxglove_clients"] == 0)
            if dropped:
                assert code is None  # aborted: not even a close frame
            else:
                assert code == 1000  # the SDK closed; every message fitted in the backlog
        assert gate.stats() == {**_nothing_counted(0), "foxglove_slow_dropped": 2 * dropped}


def test_an_unreachable_upstream_closes_the_viewer_and_is_counted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        closed_port = probe.getsockname()[1]  # bound, not listening: connecting is refused
        gate = Gate("127.0.0.1", 0, closed_port, PROTOCOL)
        try:
            with caplog.at_level(logging.DEBUG, logger="navkf.service"):
                for _ in range(2):
                    with _viewer(gate) as viewer:
                        assert _closed_with(viewer) == 1000
                        assert until(lambda: gate.stats()["foxglove_clients"] == 0)
            assert gate.counters["foxglove_gate_errors"] == 2
            assert gate.stats() == _nothing_counted(0)
        finally:
            gate.close()
    lines = [r.getMessage() for r in caplog.records if r.name == "navkf.service"]
    assert len(lines) == 2
    assert all(line.startswith("foxglove gate: upstream: ") for line in lines)
    assert all("Connect call failed" in line or "refused" in line.lower() for line in lines)


def test_a_port_in_use_is_a_transport_error_in_words() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(TransportError) as caught:
            Gate("127.0.0.1", port, 1, PROTOCOL)
    assert str(caught.value) == os.strerror(errno.EADDRINUSE)
    gate_threads = [t for t in threading.enumerate() if t.name == "navkf-foxglove-gate"]
    assert all(not t.is_alive() for t in gate_threads)


def test_a_start_that_fails_otherwise_is_a_transport_error_not_a_hang() -> None:
    # a port beyond 65535 raises OverflowError in the gate's thread, not OSError: the
    # constructor waited forever on the thread's start (the config refuses such a port)
    with pytest.raises(TransportError, match="65535"):
        Gate("127.0.0.1", 70000, 1, PROTOCOL)
    gate_threads = [t for t in threading.enumerate() if t.name == "navkf-foxglove-gate"]
    assert all(not t.is_alive() for t in gate_threads)


def test_close_stops_listening_closes_viewers_and_may_be_repeated() -> None:
    upstream = Upstream()
    try:
        gate = Gate("127.0.0.1", 0, upstream.port, PROTOCOL)
        assert gate._thread.name == "navkf-foxglove-gate"
        assert gate._thread.daemon
        with _viewer(gate) as viewer:
            viewer.send("x")
            assert viewer.recv(timeout=2.0) == "x"
            started = time.monotonic()
            gate.close()
            assert time.monotonic() - started < 2.0
            assert not gate._thread.is_alive()
            assert _closed_with(viewer) == 1001  # going away
        with pytest.raises(OSError), socket.create_connection(("127.0.0.1", gate.port), 1.0):
            pass
        gate.close()  # again: nothing to do, and no error
    finally:
        upstream.close()


def test_websockets_per_connection_lines_are_debug_only(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.DEBUG, logger="navkf.service.foxglove_gate"), _gate() as (gate, _):
        with socket.create_connection(("127.0.0.1", gate.port), 2.0) as raw:
            raw.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")  # not a WebSocket handshake
            raw.settimeout(2.0)
            assert raw.recv(64).startswith(b"HTTP/1.1 426")
        assert until(lambda: any(r.name.startswith("navkf.service.") for r in caplog.records))
    mine = [r for r in caplog.records if r.name == "navkf.service.foxglove_gate"]
    assert mine  # websockets said something about the failed handshake ...
    assert {r.levelno for r in mine} == {logging.DEBUG}  # ... at DEBUG only
    assert any(r.exc_info for r in mine)  # with what failed


def test_websockets_lines_of_both_sides_go_to_the_gates_logger_formatted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.DEBUG)
    with _gate() as (gate, _), _viewer(gate) as viewer:
        viewer.send("ping me")
        assert viewer.recv(timeout=2.0) == "ping me"
    gate_lines = [r for r in caplog.records if r.name == "navkf.service.foxglove_gate"]
    # the viewer's side and the SDK's side (the gate is a client there): one logger for both
    assert any(r.getMessage() == "> GET / HTTP/1.1" for r in gate_lines)  # the gate to the SDK
    assert any(r.getMessage() == "< GET / HTTP/1.1" for r in gate_lines)  # a viewer to the gate
    assert any(r.getMessage() == "< TEXT 'ping me' [7 bytes]" for r in gate_lines)
    # the test's own viewer and SDK log as tests.*: websockets' default loggers have nothing
    assert not [r.name for r in caplog.records if r.name.startswith("websockets.")]
    assert {r.levelno for r in gate_lines} == {logging.DEBUG}


def test_a_viewer_that_never_completes_the_handshake_is_cut_off(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(foxglove_gate, "OPEN_TIMEOUT_S", 0.2)  # 5 s in service
    with _gate() as (gate, _), socket.create_connection(("127.0.0.1", gate.port), 2.0) as raw:
        raw.settimeout(2.0)
        started = time.monotonic()
        assert raw.recv(64) == b""  # closed without a word: it sent no request
        assert 0.1 < time.monotonic() - started < 1.5
        assert gate.counters["foxglove_connections"] == 0


def test_an_upstream_that_never_answers_the_handshake_is_given_up(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(foxglove_gate, "OPEN_TIMEOUT_S", 0.2)
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()  # the kernel accepts the TCP connection; nobody answers on it
        gate = Gate("127.0.0.1", 0, silent.getsockname()[1], PROTOCOL)
        try:
            with _viewer(gate) as viewer:
                started = time.monotonic()
                assert _closed_with(viewer) == 1000
                assert 0.1 < time.monotonic() - started < 1.5
            assert gate.counters["foxglove_gate_errors"] == 1
            assert until(lambda: gate.stats()["foxglove_clients"] == 0)
        finally:
            gate.close()


def _raw_viewer(gate: Gate) -> socket.socket:
    """A viewer speaking the protocol by hand: it can leave a close frame unanswered."""
    raw = socket.create_connection(("127.0.0.1", gate.port), 2.0)
    raw.settimeout(2.0)
    raw.sendall(
        b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        b"Sec-WebSocket-Protocol: " + PROTOCOL.encode() + b"\r\n\r\n"
    )
    response = b""
    while b"\r\n\r\n" not in response:
        chunk = raw.recv(4096)
        assert chunk, response
        response += chunk
    assert response.startswith(b"HTTP/1.1 101 ")
    return raw


def test_a_frame_announced_too_big_is_refused_without_reading_it() -> None:
    with _gate() as (gate, upstream), _raw_viewer(gate) as raw:
        size = MESSAGE_BYTES + 1
        raw.sendall(b"\x82\xff" + size.to_bytes(8, "big") + b"\0\0\0\0")  # its header only
        received = b""
        while chunk := raw.recv(4096):
            received += chunk
        assert received[0] == 0x88  # a close frame (unmasked, its reason under 126 bytes) ...
        assert len(received) == 2 + received[1] >= 4  # ... and nothing after it
        assert int.from_bytes(received[2:4], "big") == 1009  # ... "message too big"
        # the end of the stream answered by the end of ours (an idle SDK sends nothing that
        # would make websockets enforce its close timeout: it would wait for its next ping)
        raw.shutdown(socket.SHUT_WR)
        assert until(lambda: gate.stats()["foxglove_clients"] == 0, 1.0)
        assert gate.stats() == {**_nothing_counted(0), "foxglove_too_big": 1}
        assert upstream.received == []


def test_a_viewer_that_leaves_the_close_unanswered_is_cut_off_after_the_close_timeout(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(foxglove_gate, "CLOSE_TIMEOUT_S", 0.3)  # 2 s in service

    def close_at_once(conn: ServerConnection) -> None:
        conn.close()  # the SDK goes: the gate closes the viewer, 1000

    with _gate(close_at_once) as (gate, _), _raw_viewer(gate) as raw:
        started = time.monotonic()
        received = b""
        while chunk := raw.recv(4096):
            if not received:
                started = time.monotonic()  # the close frame is here: the wait begins
            received += chunk
        elapsed = time.monotonic() - started
        assert received[0] == 0x88
        assert int.from_bytes(received[2:4], "big") == 1000
        assert 0.2 < elapsed < 1.5  # the gate waited CLOSE_TIMEOUT_S for the answer, no more
        assert until(lambda: gate.stats()["foxglove_clients"] == 0)
        assert gate.stats() == _nothing_counted(0)


def test_an_upstream_closing_with_an_error_closes_the_viewer_normally_uncounted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    def fail(conn: ServerConnection) -> None:
        conn.close(1011, "internal error")

    quiet = caplog.at_level(logging.DEBUG, logger="navkf.service.foxglove_gate")
    with quiet, _gate(fail) as (gate, _), _viewer(gate) as viewer:
        assert _closed_with(viewer) == 1000
        assert until(lambda: gate.stats()["foxglove_clients"] == 0)
        assert gate.counters["foxglove_gate_errors"] == 0
        assert gate.stats() == _nothing_counted(0)
    # the gate closed (it waits for the relays): each ended cleanly, none failed
    assert "connection handler failed" not in [r.getMessage() for r in caplog.records]


def test_close_waits_a_bounded_time_for_the_server_to_close(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(foxglove_gate, "_STOP_TIMEOUT_S", 0.1)  # 2 s in service
    upstream = Upstream()
    try:
        gate = Gate("127.0.0.1", 0, upstream.port, PROTOCOL)
        server = gate._server
        assert server is not None

        async def never_closed() -> None:
            await asyncio.Event().wait()

        monkeypatch.setattr(server, "wait_closed", never_closed)
        started = time.monotonic()
        with caplog.at_level(logging.WARNING, logger="navkf.service"):
            gate.close()
        assert 0.05 < time.monotonic() - started < 1.0  # waited _STOP_TIMEOUT_S, not more
        assert not gate._thread.is_alive()
        assert [r.getMessage() for r in caplog.records if r.name == "navkf.service"] == []
    finally:
        upstream.close()


def test_close_never_raises_and_says_what_failed(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    upstream = Upstream()
    try:
        gate = Gate("127.0.0.1", 0, upstream.port, PROTOCOL)
        server = gate._server
        assert server is not None
        real_close = server.close

        def close_then_fail(close_connections: bool = True) -> None:
            real_close(close_connections)
            raise RuntimeError("boom")

        monkeypatch.setattr(server, "close", close_then_fail)
        with caplog.at_level(logging.WARNING, logger="navkf.service"):
            gate.close()
        assert [r.getMessage() for r in caplog.records if r.name == "navkf.service"] == [
            "stopping the Foxglove gate: RuntimeError: boom"
        ]
        assert not gate._thread.is_alive()
    finally:
        upstream.close()


def test_a_failure_to_serve_without_an_errno_is_its_message(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    async def cannot_serve(self: Gate, host: str, port: int) -> None:
        raise WebSocketException("cannot serve here")

    monkeypatch.setattr(Gate, "_serve", cannot_serve)
    with pytest.raises(TransportError) as caught:
        Gate("127.0.0.1", 0, 1, PROTOCOL)
    assert str(caught.value) == "cannot serve here"
