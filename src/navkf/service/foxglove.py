"""The live view: the daemon's log channels over the Foxglove WebSocket protocol.

:class:`LiveView` runs a ``foxglove-sdk`` WebSocket server (subprotocol
``foxglove.sdk.v1``) advertising one channel per MCAP topic the log carries,
with the log's own schemas (``json`` messages, ``jsonschema`` from
``navkf/schemas/``, the same schema names), and sends each message with its
MCAP log time. So Foxglove shows a running service exactly as it later shows
its log, and one layout (``docs/foxglove-layout.json``) serves both.

The estimation loop never waits for it. ``offer`` is the log sink's
(:class:`~navkf.service.log_sink.LogSink`): an append to a bounded deque, no
lock, no wake-up; beyond ``maxsize`` queued messages a new one is dropped and
counted (``foxglove_dropped``). A publisher thread drains the deque every
``drain_interval_s``, encodes the input samples (estimates and status arrive
encoded: the bytes Zenoh and the log carry) and hands them to the SDK, whose
server runs on its own (Rust) threads; messages of a channel nobody subscribes
to are not even encoded. Viewers connect to navkf's gate
(:mod:`.foxglove_gate`: connection count, message size and slow clients
bounded), which relays them to the SDK's server on loopback; a slow client is
dropped there, never costing the daemon's time. The SDK's own log lines are
rate-limited (:class:`RateLimit`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

from navkf.core import wire
from navkf.errors import TransportError
from navkf.service.foxglove_gate import Gate
from navkf.service.log_sink import DropBuffer

__all__ = ["SUBPROTOCOL", "LiveView", "RateLimit"]

_LINGER_S = 0.3

log = logging.getLogger("navkf.service")

SUBPROTOCOL = "foxglove.sdk.v1"
"""The WebSocket subprotocol the server accepts (the SDK refuses ``foxglove.websocket.v1``)."""


class _Listener(ServerListener):
    """Counts subscriptions (the SDK calls this from its own threads; the rest: no-ops)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.subscriptions = 0

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            self.subscriptions += 1

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            self.subscriptions = max(self.subscriptions - 1, 0)


class LiveView:
    """A Foxglove WebSocket server fed from a bounded buffer by one thread.

    Construction starts the server; :class:`TransportError` (one line) if it
    cannot listen (port in use, address not local).
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        name: str,
        topics: Iterable[str],
        maxsize: int = 4096,
        drain_interval_s: float = 0.02,
    ) -> None:
        self.buffer = DropBuffer(
            maxsize, "foxglove live view behind: dropping (counted as foxglove_dropped)"
        )
        self.offer = self.buffer.offer
        """Buffer one message for the live view; ``False`` (counted) if the buffer is full."""
        self.sent = 0
        self.errors = 0
        self._kinds_reported: set[str] = set()
        self._listener = _Listener()
        # the SDK logs each start, client and stop at INFO: noise beside our own start line;
        # its warnings (a failed send per message to a dead client) at a bounded rate
        sdk_log = logging.getLogger("foxglove")
        sdk_log.setLevel(logging.WARNING)
        if not any(isinstance(f, RateLimit) for f in sdk_log.filters):
            sdk_log.addFilter(RateLimit())
        self._context = foxglove.Context()  # our channels only, never the SDK's global ones
        self._channels: dict[str, foxglove.Channel] = {
            topic: foxglove.Channel(
                topic,
                schema=foxglove.Schema(
                    name=wire.TOPICS[topic].schema_name,
                    encoding=wire.SCHEMA_ENCODING,
                    data=wire.schema_bytes(topic),
                ),
                message_encoding=wire.MESSAGE_ENCODING,
                context=self._context,
            )
            for topic in topics
        }
        where = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
        try:
            # the SDK's server on loopback only, behind the gate (:mod:`.foxglove_gate`)
            self._server = foxglove.start_server(
                name=name,
                host="127.0.0.1",
                port=0,
                context=self._context,
                server_listener=self._listener,
            )
        except RuntimeError as exc:  # the SDK's FoxgloveError, e.g. "Failed to bind port: ..."
            reason = str(exc).removeprefix("FoxgloveError: ")
            for channel in self._channels.values():
                channel.close()
            raise TransportError(f"cannot start the Foxglove server on {where}: {reason}") from exc
        try:
            self._gate = Gate(host, port, self._server.port, SUBPROTOCOL)
        except TransportError as exc:
            self._server.stop()
            for channel in self._channels.values():
                channel.close()
            raise TransportError(f"cannot start the Foxglove server on {where}: {exc}") from exc
        self.port = self._gate.port
        """The port it listens on (the system's choice when asked for 0)."""
        self.host = host
        self._interval_s = drain_interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="navkf-foxglove", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        """What to type into Foxglove's "Open connection" → Foxglove WebSocket."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    # -- the publisher thread ---------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(self._interval_s):
            self._drain()
        self._drain()  # what the shutdown's last status left

    def _drain(self) -> None:
        buffer, channels = self.buffer.items, self._channels
        while buffer:
            item = buffer.popleft()
            try:
                if len(item) == 2:
                    sample, log_time_ns = item
                    channel = channels.get(wire.topic_of(sample))
                    if channel is None or not channel.has_sinks():
                        continue
                    payload = wire.encode(sample)
                else:
                    topic, payload, log_time_ns, _ = item
                    channel = channels.get(topic)
                    if channel is None or not channel.has_sinks():
                        continue
                channel.log(payload, log_time=log_time_ns)
                self.sent += 1
            except Exception as exc:  # never let one message end the live view
                self._failed(exc)

    def _failed(self, exc: Exception) -> None:
        self.errors += 1
        kind = type(exc).__name__
        if kind not in self._kinds_reported:
            self._kinds_reported.add(kind)
            log.error("foxglove live view: %s: %s (counted as foxglove_errors)", kind, exc)

    # -- shutdown -------------------------------------------------------------------------------
    def close(self, timeout_s: float = 2.0) -> None:
        """Send what is buffered (waiting at most ``timeout_s``), stop the server; never raises."""
        self._stop.set()
        self._thread.join(timeout_s)
        if self._listener.subscriptions:
            # the SDK sends from its own task and has no flush: without a moment here a
            # viewer missed the shutdown's last status on a loaded host
            time.sleep(_LINGER_S)
        self._gate.close()
        try:
            self._server.stop()
            for channel in self._channels.values():
                channel.close()
        except Exception as exc:
            log.warning("stopping the Foxglove server: %s: %s", type(exc).__name__, exc)

    def counters(self) -> dict[str, int]:
        with self._listener.lock:
            subscriptions = self._listener.subscriptions
        return {
            "foxglove_queued": self.buffer.queued,
            "foxglove_dropped": self.buffer.dropped,
            "foxglove_sent": self.sent,
            "foxglove_errors": self.errors,
            "foxglove_subscriptions": subscriptions,
            "foxglove_log_suppressed": RateLimit.suppressed,
            **self._gate.stats(),
        }


class RateLimit(logging.Filter):
    """At most :attr:`BURST` library log lines per :attr:`PERIOD_S`, reworded as navkf's.

    The rest are counted (``foxglove_log_suppressed``) and summed up in one
    line when the next period lets a line through.
    """

    BURST = 5
    PERIOD_S = 10.0
    suppressed = 0  # process-wide: the SDK's logger is one

    def __init__(self) -> None:
        super().__init__()
        self._window_start = 0.0
        self._in_window = 0
        self._held = 0

    def filter(self, record: logging.LogRecord) -> bool:
        now = time.monotonic()
        if now - self._window_start >= self.PERIOD_S:
            self._window_start, self._in_window = now, 0
        if self._in_window >= self.BURST:
            self._held += 1
            RateLimit.suppressed += 1
            return False
        self._in_window += 1
        text = f"foxglove live view (library): {record.getMessage()}"
        if self._held:
            text += f" [{self._held} similar line(s) suppressed before this one]"
            self._held = 0
        record.msg, record.args = text, None
        return True
