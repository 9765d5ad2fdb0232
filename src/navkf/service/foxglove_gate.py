"""The live view's front door: limits the Foxglove SDK's server does not have.

The SDK's WebSocket server accepts any number of connections, lets each one
hold a 64 MiB unfinished (fragmented) message, and keeps writing to a client
that stopped reading (logging every failed send). So navkf does not expose it:
the SDK listens on an ephemeral loopback port and :class:`Gate` (the
``websockets`` package, on its own asyncio thread) listens on the configured
address and relays each client to it, with

* at most :data:`MAX_CLIENTS` connections at once; one more is refused at the
  handshake (HTTP 503, ``foxglove_refused``);
* a client message (the whole message, fragments included) of at most
  :data:`MAX_MESSAGE_BYTES`; a bigger one closes that connection (1009,
  ``foxglove_too_big``; what arrives until the close completes, at most
  :data:`CLOSE_TIMEOUT_S`, is read and discarded). The protocol's client messages are JSON a few
  hundred bytes long (subscribe, unsubscribe);
* a client that falls :data:`CLIENT_BACKLOG` messages behind (≈ 5 s of a
  subscribe-all view's ~200 messages/s, behind a :data:`SEND_BUFFER_BYTES`
  kernel buffer) is disconnected (the TCP connection aborted: it
  reads nothing, not even a close frame; ``foxglove_slow_dropped``) instead of
  being buffered for;
* the handshake within :data:`OPEN_TIMEOUT_S`, a pong within 20 s.

Nothing of a client reaches the estimation loop: the gate's thread only
relays. ``foxglove_clients`` is the number connected now.
"""

from __future__ import annotations

import asyncio
import contextlib
import http
import logging
import os
import socket
import threading
from collections import Counter
from typing import Any

from websockets.asyncio.client import connect
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed, WebSocketException
from websockets.http11 import Request, Response

from navkf.errors import TransportError

__all__ = ["CLIENT_BACKLOG", "MAX_CLIENTS", "MAX_MESSAGE_BYTES", "OPEN_TIMEOUT_S", "Gate"]

MAX_CLIENTS = 8
"""Viewers connected at once."""
MAX_MESSAGE_BYTES = 64 * 1024
"""The largest message a viewer may send (fragments included)."""
CLIENT_BACKLOG = 1024
"""Messages queued for one viewer before it is dropped as too slow."""
SEND_BUFFER_BYTES = 64 * 1024
"""Each viewer's kernel send buffer (Linux autotunes it up to megabytes otherwise)."""
OPEN_TIMEOUT_S = 5.0
CLOSE_TIMEOUT_S = 2.0
"""A connection closed for a reason waits this long for the client's closing handshake."""
_STOP_TIMEOUT_S = 2.0

log = logging.getLogger("navkf.service")


class Gate:
    """Listens on ``host:port`` and relays every viewer to the SDK at ``127.0.0.1:upstream_port``.

    Construction binds (:class:`TransportError` if it cannot); :meth:`close` stops it.
    """

    def __init__(self, host: str, port: int, upstream_port: int, subprotocol: str) -> None:
        self.counters: Counter[str] = Counter()
        self._clients = 0
        self._upstream = f"ws://127.0.0.1:{upstream_port}"
        self._subprotocol = subprotocol
        self._loop = asyncio.new_event_loop()
        self._server: Server | None = None
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(host, port), daemon=True)
        self._thread.name = "navkf-foxglove-gate"
        self._thread.start()
        self._started.wait()
        server = self._listening()
        self.port: int = server.sockets[0].getsockname()[1]

    def _listening(self) -> Server:
        """The server the thread started, or its failure as :class:`TransportError`."""
        if self._server is None:
            self._thread.join(_STOP_TIMEOUT_S)
            error = self._error
            errno = getattr(error, "errno", None)
            raise TransportError(os.strerror(errno) if errno else str(error))
        return self._server

    # -- the asyncio thread -----------------------------------------------------------------
    def _run(self, host: str, port: int) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._server = self._loop.run_until_complete(self._serve(host, port))
        except Exception as exc:  # whatever stops the start (OverflowError for a port > 65535)
            self._error = exc  # the constructor waits on _started: it must be set
            self._started.set()
            self._loop.close()
            return
        self._started.set()
        try:
            self._loop.run_forever()
        finally:
            self._loop.close()

    async def _serve(self, host: str, port: int) -> Server:
        return await serve(
            self._relay,
            host,
            port,
            subprotocols=[self._subprotocol],  # type: ignore[list-item]
            process_request=self._admit,
            compression=None,
            max_size=MAX_MESSAGE_BYTES,
            max_queue=16,
            open_timeout=OPEN_TIMEOUT_S,
            close_timeout=CLOSE_TIMEOUT_S,
            logger=_QUIET,
        )

    def _admit(self, connection: ServerConnection, request: Request) -> Response | None:
        if self._clients >= MAX_CLIENTS:
            self.counters["foxglove_refused"] += 1
            return connection.respond(
                http.HTTPStatus.SERVICE_UNAVAILABLE, f"at most {MAX_CLIENTS} viewers at once\n"
            )
        return None

    async def _relay(self, client: ServerConnection) -> None:
        self._clients += 1
        self.counters["foxglove_connections"] += 1
        sock = client.transport.get_extra_info("socket")
        if sock is not None:  # no megabytes of kernel buffer hiding a viewer that stopped reading
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        try:
            async with connect(
                self._upstream,
                subprotocols=[self._subprotocol],  # type: ignore[list-item]
                compression=None,
                max_size=None,  # the SDK: our own server on loopback
                open_timeout=OPEN_TIMEOUT_S,
                logger=_QUIET,
            ) as upstream:
                queue: asyncio.Queue[Any] = asyncio.Queue(CLIENT_BACKLOG)
                tasks = [
                    asyncio.create_task(self._from_server(upstream, queue, client)),
                    asyncio.create_task(self._to_client(queue, client)),
                    asyncio.create_task(self._from_client(client, upstream)),
                ]
                try:
                    await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
                finally:
                    for task in tasks:
                        task.cancel()
                    await asyncio.gather(*tasks, return_exceptions=True)
                if tasks[0].done() and not tasks[0].cancelled() and tasks[0].result() == "slow":
                    client.transport.abort()  # it reads nothing: no closing handshake either
        except (OSError, WebSocketException, TimeoutError) as exc:
            self.counters["foxglove_gate_errors"] += 1
            log.debug("foxglove gate: upstream: %s", exc)
        finally:
            self._clients -= 1
            close = client.protocol.close_sent
            if close is not None and close.code == 1009:  # a message over max_size
                self.counters["foxglove_too_big"] += 1
            if client.close_code is None and not client.transport.is_closing():
                with contextlib.suppress(Exception):
                    await client.close()

    async def _from_server(
        self, upstream: Any, queue: asyncio.Queue[Any], client: ServerConnection
    ) -> str:
        with contextlib.suppress(ConnectionClosed):
            async for message in upstream:
                try:
                    queue.put_nowait(message)
                except asyncio.QueueFull:
                    self.counters["foxglove_slow_dropped"] += 1
                    return "slow"
        return "closed"

    async def _to_client(self, queue: asyncio.Queue[Any], client: ServerConnection) -> None:
        with contextlib.suppress(ConnectionClosed):
            while True:
                await client.send(await queue.get())

    async def _from_client(self, client: ServerConnection, upstream: Any) -> None:
        try:
            async for message in client:
                await upstream.send(message)
        except ConnectionClosed:
            pass

    # -- status and shutdown ----------------------------------------------------------------
    def stats(self) -> dict[str, int]:
        out = {
            key: self.counters[key]
            for key in ("foxglove_refused", "foxglove_too_big", "foxglove_slow_dropped")
        }
        out["foxglove_clients"] = self._clients
        return out

    def close(self) -> None:
        """Stop listening and close every connection (bounded); never raises."""
        server = self._server
        if server is None or self._loop.is_closed():
            return

        async def stop() -> None:
            server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(server.wait_closed(), _STOP_TIMEOUT_S)

        try:
            asyncio.run_coroutine_threadsafe(stop(), self._loop).result(_STOP_TIMEOUT_S + 1)
        except Exception as exc:
            log.warning("stopping the Foxglove gate: %s: %s", type(exc).__name__, exc)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(_STOP_TIMEOUT_S)


class _Quiet(logging.LoggerAdapter[logging.Logger]):
    """websockets' per-connection lines (handshake failures, ...) at DEBUG: counted, not logged."""

    def log(self, level: int, msg: object, *args: Any, **kwargs: Any) -> None:
        super().log(min(level, logging.DEBUG), msg, *args, **kwargs)


_QUIET = _Quiet(logging.getLogger("navkf.service.foxglove_gate"), {})
