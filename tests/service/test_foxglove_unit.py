"""The live view in-process: :class:`LiveView` and :class:`RateLimit` measured directly.

Each test builds its own :class:`LiveView` (function scope: a fresh server per test) on
127.0.0.1 and watches it with a real WebSocket client (``websockets``, subprotocol
``foxglove.sdk.v1``) through navkf's gate, or drives :class:`RateLimit` with a fake clock.
Every wait is bounded; nothing listens beyond 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import socket
import struct
import threading
import time
from collections.abc import Callable, Coroutine, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import foxglove
import pytest
import websockets

from navkf.core import wire
from navkf.core.samples import AccelSample, PositionFix
from navkf.core.topics import ACCEL_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC, TRUTH_TOPIC
from navkf.errors import TransportError
from navkf.service import foxglove as live_view
from navkf.service.foxglove import SUBPROTOCOL, LiveView, RateLimit
from tests.conftest import free_port

_FRAME = struct.Struct("<BIQ")  # opcode, subscription id, log time (ns)
_WAIT_S = 10.0  # the bound of any one wait below
MakeLive = Callable[..., LiveView]


@pytest.fixture
def make_live() -> Iterator[MakeLive]:
    """Live views on 127.0.0.1 (port 0 unless given), all closed after the test."""
    made: list[LiveView] = []

    def make(*topics: str, port: int = 0, name: str = "navkf unit", **kw: Any) -> LiveView:
        live = LiveView("127.0.0.1", port, name=name, topics=topics, **kw)
        made.append(live)
        return live

    yield make
    for live in made:
        live.close()


def _run(coro: Coroutine[Any, Any, Any]) -> Any:
    return asyncio.run(asyncio.wait_for(coro, 60))


class Viewer:
    """A Foxglove WebSocket client of one live view."""

    def __init__(self, live: LiveView, ws: Any) -> None:
        self.live = live
        self.ws = ws
        self.server_info: dict[str, Any] = {}
        self.first_advertise: dict[str, dict[str, Any]] = {}
        self.channels: dict[str, dict[str, Any]] = {}

    @classmethod
    async def open(cls, live: LiveView, *topics: str) -> Viewer:
        ws = await websockets.connect(
            live.url,
            subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
            open_timeout=_WAIT_S,
        )
        viewer = cls(live, ws)
        while not (viewer.server_info and set(viewer.channels) >= set(topics)):
            message = json.loads(await asyncio.wait_for(ws.recv(), _WAIT_S))
            if message["op"] == "serverInfo":
                viewer.server_info = message
            elif message["op"] == "advertise":
                advertised = {c["topic"]: c for c in message["channels"]}
                if not viewer.first_advertise:
                    viewer.first_advertise = advertised
                viewer.channels |= advertised
        return viewer

    async def subscriptions_become(self, count: int) -> int:
        """``foxglove_subscriptions`` once it is ``count`` (or what it is after the bound)."""
        for _ in range(int(_WAIT_S / 0.02)):
            now = self.live.counters()["foxglove_subscriptions"]
            if now == count:
                return now
            await asyncio.sleep(0.02)
        return self.live.counters()["foxglove_subscriptions"]

    async def subscribe(self, subs: dict[int, str], total: int) -> None:
        wanted = [{"id": i, "channelId": self.channels[t]["id"]} for i, t in subs.items()]
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": wanted}))
        assert await self.subscriptions_become(total) == total

    async def unsubscribe(self, *ids: int) -> None:
        await self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(ids)}))

    async def frames(self, n: int) -> list[tuple[int, int, bytes]]:
        """The next ``n`` message frames: (subscription id, log time, payload)."""
        out: list[tuple[int, int, bytes]] = []
        while len(out) < n:
            data = await asyncio.wait_for(self.ws.recv(), _WAIT_S)
            if isinstance(data, str):
                continue  # a later control message
            opcode, sub_id, log_time_ns = _FRAME.unpack_from(data)
            assert opcode == 0x01
            out.append((sub_id, log_time_ns, bytes(data[_FRAME.size :])))
        return out

    async def close(self) -> None:
        await self.ws.close()


def _accel(k: int) -> AccelSample:
    return AccelSample(1_000_000_000 + 10_000_000 * k, 0.125 * k - 0.5, "unit")


@contextlib.contextmanager
def _port_in_use() -> Iterator[int]:
    """A TCP port on 127.0.0.1 that a socket listens on while in the ``with``."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port: int = sock.getsockname()[1]
        yield port


def _listeners(port: int) -> set[str]:
    """The local addresses listening on TCP ``port`` (from /proc/net, as the system sees it)."""
    found = set()
    for table in ("tcp", "tcp6"):
        path = Path("/proc/net") / table
        if not path.exists():
            continue
        for line in path.read_text("ascii").splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, _, hex_port = local.partition(":")
            if state == "0A" and int(hex_port, 16) == port:
                found.add(address)
    return found


# -- what a viewer sees -------------------------------------------------------------------------


def test_each_topic_is_advertised_with_the_logs_schema_and_the_servers_name(
    make_live: MakeLive,
) -> None:
    topics = (ACCEL_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC)
    live = make_live(*topics, name="navkf u1")
    assert live.url == f"ws://127.0.0.1:{live.port}"

    async def look() -> tuple[str | None, Viewer]:
        viewer = await Viewer.open(live, *topics)
        await viewer.close()
        return viewer.ws.subprotocol, viewer

    subprotocol, viewer = _run(look())
    assert subprotocol == "foxglove.sdk.v1"
    assert viewer.server_info["name"] == "navkf u1"
    assert set(viewer.channels) == set(topics)
    for topic, channel in viewer.channels.items():
        assert channel["encoding"] == "json"
        assert channel["schemaEncoding"] == "jsonschema"
        assert channel["schemaName"] == wire.TOPICS[topic].schema_name
        assert channel["schema"].encode() == wire.schema_bytes(topic)


def test_two_live_views_serve_their_own_channels_only(make_live: MakeLive) -> None:
    others = foxglove.Channel("/unit/global", message_encoding="json")  # the SDK's global context
    try:
        first = make_live(ACCEL_TOPIC, name="first")
        second = make_live(ESTIMATE_TOPIC, TRUTH_TOPIC, name="second")
        assert first.port != second.port

        async def look() -> tuple[Viewer, Viewer]:
            a = await Viewer.open(first, ACCEL_TOPIC)
            b = await Viewer.open(second, ESTIMATE_TOPIC, TRUTH_TOPIC)
            await a.close()
            await b.close()
            return a, b

        a, b = _run(look())
    finally:
        others.close()
    assert set(a.first_advertise) == {ACCEL_TOPIC}
    assert set(b.first_advertise) == {ESTIMATE_TOPIC, TRUTH_TOPIC}
    assert (a.server_info["name"], b.server_info["name"]) == ("first", "second")


def test_a_given_port_is_listened_on_at_the_given_address_only(make_live: MakeLive) -> None:
    port = free_port()
    live = make_live(ACCEL_TOPIC, port=port)
    assert live.port == port
    assert live.host == "127.0.0.1"
    assert live.url == f"ws://127.0.0.1:{port}"
    assert _listeners(port) == {"0100007F"}  # 127.0.0.1, not every interface

    async def look() -> Viewer:
        viewer = await Viewer.open(live, ACCEL_TOPIC)
        await viewer.close()
        return viewer

    assert set(_run(look()).channels) == {ACCEL_TOPIC}


def test_the_url_brackets_an_ipv6_host(make_live: MakeLive) -> None:
    live = make_live(ACCEL_TOPIC)
    assert live.url == f"ws://127.0.0.1:{live.port}"
    live.host = "::1"  # the property, for the address the daemon was told (not listened on)
    assert live.url == f"ws://[::1]:{live.port}"


# -- start-up failures --------------------------------------------------------------------------


def test_a_port_in_use_is_a_transport_error_naming_the_address() -> None:
    with _port_in_use() as port, pytest.raises(TransportError) as err:
        LiveView("127.0.0.1", port, name="x", topics=[ACCEL_TOPIC])
    assert str(err.value) == (
        f"cannot start the Foxglove server on 127.0.0.1:{port}: Address already in use"
    )
    assert isinstance(err.value.__cause__, TransportError)


def test_an_ipv6_address_is_bracketed_in_the_error() -> None:
    with pytest.raises(TransportError) as err:  # a bad port: refused before anything listens
        LiveView("::1", 65536, name="x", topics=[ACCEL_TOPIC])
    assert str(err.value).startswith("cannot start the Foxglove server on [::1]:65536: ")
    assert str(err.value).endswith(": bind(): port must be 0-65535.")


def test_the_sdks_start_failure_is_a_transport_error_without_its_prefix(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    failure = RuntimeError("FoxgloveError: Failed to bind port: Address in use (os error 98)")
    calls: list[dict[str, Any]] = []

    def refuse(**kw: Any) -> None:
        calls.append(kw)
        raise failure

    monkeypatch.setattr(foxglove, "start_server", refuse)
    for host, where in (("127.0.0.1", "127.0.0.1:8765"), ("::1", "[::1]:8765")):
        with pytest.raises(TransportError) as err:
            LiveView(host, 8765, name="navkf v", topics=[ACCEL_TOPIC])
        assert str(err.value) == (
            f"cannot start the Foxglove server on {where}: "
            "Failed to bind port: Address in use (os error 98)"
        )
        assert err.value.__cause__ is failure
    # the SDK's server: on loopback, the system's port, behind the gate, with the view's name
    for kw in calls:
        assert (kw["name"], kw["host"], kw["port"]) == ("navkf v", "127.0.0.1", 0)
        assert isinstance(kw["context"], foxglove.Context)
        assert kw["server_listener"] is not None
    assert calls[0]["context"] is not calls[1]["context"]  # each view its own


# -- sending ------------------------------------------------------------------------------------


def test_messages_reach_a_subscriber_while_it_runs(make_live: MakeLive) -> None:
    live = make_live(ACCEL_TOPIC, STATUS_TOPIC)
    samples = [_accel(k) for k in range(4)]

    async def exchange() -> list[tuple[int, int, bytes]]:
        viewer = await Viewer.open(live, ACCEL_TOPIC, STATUS_TOPIC)
        await viewer.subscribe({5: ACCEL_TOPIC, 6: STATUS_TOPIC}, total=2)
        for k, sample in enumerate(samples):
            assert live.offer((sample, 5_000 + k))
        assert live.offer((STATUS_TOPIC, b'{"status":1}', 6_000, 0))
        frames = await viewer.frames(5)  # before close(): the thread drains as it runs
        await viewer.close()
        return frames

    frames = _run(exchange())
    assert frames == [(5, 5_000 + k, wire.encode(s)) for k, s in enumerate(samples)] + [
        (6, 6_000, b'{"status":1}')
    ]
    counters = live.counters()
    assert (counters["foxglove_sent"], counters["foxglove_errors"]) == (5, 0)
    assert (counters["foxglove_queued"], counters["foxglove_dropped"]) == (5, 0)


def test_one_drain_sends_every_subscribed_message_and_skips_the_rest(
    make_live: MakeLive,
) -> None:
    live = make_live(ACCEL_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC, drain_interval_s=60)
    items: list[Any] = [
        (_accel(0), 100),
        (PositionFix(5, 1.0, 0.5, "gps"), 101),  # a sample of a topic not served
        (ESTIMATE_TOPIC, b'{"nobody":1}', 102, 0),  # served, nobody subscribed
        ("/navkf/nope", b'{"unknown":1}', 103, 0),  # not served
        (_accel(1), 104),
        (STATUS_TOPIC, b'{"status":2}', 105, 0),
        (PositionFix(6, 1.0, 0.5, "gps"), 106),
        (_accel(2), 107),
    ]

    async def exchange() -> tuple[list[tuple[int, int, bytes]], int, int]:
        viewer = await Viewer.open(live, ACCEL_TOPIC, STATUS_TOPIC)
        await viewer.subscribe({1: ACCEL_TOPIC, 2: STATUS_TOPIC}, total=2)
        for item in items:
            assert live.offer(item)
        live._drain()  # the publisher thread waits 60 s: this drain is the only one
        left, sent = len(live.buffer.items), live.sent
        frames = await viewer.frames(4)
        await viewer.close()
        return frames, left, sent

    frames, left, sent = _run(exchange())
    assert (left, sent) == (0, 4)
    assert frames == [
        (1, 100, wire.encode(_accel(0))),
        (1, 104, wire.encode(_accel(1))),
        (2, 105, b'{"status":2}'),
        (1, 107, wire.encode(_accel(2))),
    ]
    assert live.counters()["foxglove_errors"] == 0


def test_what_is_buffered_at_close_still_reaches_the_viewer(make_live: MakeLive) -> None:
    live = make_live(ACCEL_TOPIC, drain_interval_s=60)  # only close() drains
    samples = [_accel(k) for k in range(3)]

    async def exchange() -> list[tuple[int, int, bytes]]:
        viewer = await Viewer.open(live, ACCEL_TOPIC)
        await viewer.subscribe({9: ACCEL_TOPIC}, total=1)
        for k, sample in enumerate(samples):
            live.offer((sample, 900 + k))
        closing = asyncio.get_running_loop().run_in_executor(None, live.close)
        frames = await viewer.frames(3)
        await asyncio.wait_for(closing, _WAIT_S)
        return frames

    frames = _run(exchange())
    assert frames == [(9, 900 + k, wire.encode(s)) for k, s in enumerate(samples)]
    assert live.counters()["foxglove_sent"] == 3


def test_failed_messages_are_counted_reported_once_per_kind_and_the_rest_sent(
    make_live: MakeLive, caplog: pytest.LogCaptureFixture
) -> None:
    live = make_live(ACCEL_TOPIC, drain_interval_s=60)
    items: list[Any] = [(1, 2, 3), (object(), 5), (4, 5, 6), (_accel(3), 300), (object(), 6)]

    async def exchange() -> list[tuple[int, int, bytes]]:
        viewer = await Viewer.open(live, ACCEL_TOPIC)
        await viewer.subscribe({4: ACCEL_TOPIC}, total=1)
        for item in items:
            live.offer(item)
        with caplog.at_level(logging.ERROR, logger="navkf.service"):
            live._drain()
        frames = await viewer.frames(1)
        await viewer.close()
        return frames

    frames = _run(exchange())
    assert frames == [(4, 300, wire.encode(_accel(3)))]
    counters = live.counters()
    assert (counters["foxglove_errors"], counters["foxglove_sent"]) == (4, 1)
    reported = [
        (r.name, r.levelno, r.getMessage()) for r in caplog.records if r.name == "navkf.service"
    ]
    assert reported == [
        (
            "navkf.service",
            logging.ERROR,
            "foxglove live view: ValueError: not enough values to unpack (expected 4, got 3) "
            "(counted as foxglove_errors)",
        ),
        (
            "navkf.service",
            logging.ERROR,
            "foxglove live view: KeyError: <class 'object'> (counted as foxglove_errors)",
        ),
    ]


def test_a_full_buffer_drops_warns_once_and_counts(
    make_live: MakeLive, caplog: pytest.LogCaptureFixture
) -> None:
    live = make_live(ACCEL_TOPIC, maxsize=2, drain_interval_s=60)
    with caplog.at_level(logging.WARNING, logger="navkf.service"):
        accepted = [live.offer((_accel(k), k)) for k in range(5)]
    assert accepted == [True, True, False, False, False]
    warnings = [r.getMessage() for r in caplog.records if r.name == "navkf.service"]
    assert warnings == ["foxglove live view behind: dropping (counted as foxglove_dropped)"]
    counters = live.counters()
    assert (counters["foxglove_queued"], counters["foxglove_dropped"]) == (2, 3)
    assert (counters["foxglove_sent"], counters["foxglove_errors"]) == (0, 0)


# -- counters -----------------------------------------------------------------------------------


def test_counters_name_every_figure_with_its_value(
    make_live: MakeLive, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(RateLimit, "suppressed", 7)
    live = make_live(ACCEL_TOPIC, STATUS_TOPIC)
    assert live.counters() == {
        "foxglove_queued": 0,
        "foxglove_dropped": 0,
        "foxglove_sent": 0,
        "foxglove_errors": 0,
        "foxglove_subscriptions": 0,
        "foxglove_log_suppressed": 7,
        "foxglove_refused": 0,
        "foxglove_too_big": 0,
        "foxglove_slow_dropped": 0,
        "foxglove_clients": 0,
    }

    async def watch() -> dict[str, int]:
        viewer = await Viewer.open(live, ACCEL_TOPIC)
        await viewer.subscribe({3: ACCEL_TOPIC}, total=1)
        live.offer((_accel(1), 10))
        await viewer.frames(1)
        counters = live.counters()
        await viewer.close()
        return counters

    during = _run(watch())
    assert during["foxglove_clients"] == 1
    assert (during["foxglove_subscriptions"], during["foxglove_sent"]) == (1, 1)
    assert during["foxglove_queued"] == 1 and during["foxglove_log_suppressed"] == 7


def test_subscriptions_follow_subscribe_unsubscribe_and_disconnect(make_live: MakeLive) -> None:
    live = make_live(ACCEL_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC)

    async def watch() -> list[int]:
        seen = []
        viewer = await Viewer.open(live, ACCEL_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC)
        await viewer.subscribe({1: ACCEL_TOPIC, 2: ESTIMATE_TOPIC}, total=2)
        seen.append(live.counters()["foxglove_subscriptions"])
        await viewer.unsubscribe(1)
        seen.append(await viewer.subscriptions_become(1))
        await viewer.unsubscribe(2)
        seen.append(await viewer.subscriptions_become(0))
        await viewer.subscribe({3: STATUS_TOPIC, 4: ACCEL_TOPIC}, total=2)
        seen.append(live.counters()["foxglove_subscriptions"])
        await viewer.close()  # a viewer gone: its subscriptions with it
        seen.append(await viewer.subscriptions_become(0))
        return seen

    assert _run(watch()) == [2, 1, 0, 2, 0]


def test_an_unsubscribe_never_counts_below_zero() -> None:
    listener = live_view._Listener()
    client: Any = None
    channel: Any = None
    listener.on_unsubscribe(client, channel)
    assert listener.subscriptions == 0
    listener.on_subscribe(client, channel)
    listener.on_subscribe(client, channel)
    listener.on_unsubscribe(client, channel)
    assert listener.subscriptions == 1


# -- the thread, the SDK's logger, shutdown -----------------------------------------------------


def _publishers() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "navkf-foxglove"]


def test_the_publisher_is_one_named_daemon_thread_that_close_ends() -> None:
    before = _publishers()
    live = LiveView("127.0.0.1", 0, name="t", topics=[ACCEL_TOPIC])
    try:
        (thread,) = [t for t in _publishers() if t not in before]
        assert thread.daemon and thread.is_alive()  # never keeps the process alive
    finally:
        live.close()
    assert not thread.is_alive()


def test_the_sdks_logger_is_quieted_and_rate_limited_once(monkeypatch: pytest.MonkeyPatch) -> None:
    sdk_log = logging.getLogger("foxglove")
    monkeypatch.setattr(sdk_log, "filters", [])
    monkeypatch.setattr(sdk_log, "level", logging.NOTSET)
    first = LiveView("127.0.0.1", 0, name="a", topics=[ACCEL_TOPIC])
    try:
        assert sdk_log.level == logging.WARNING
        assert [type(f) for f in sdk_log.filters] == [RateLimit]
        second = LiveView("127.0.0.1", 0, name="b", topics=[ACCEL_TOPIC])
        second.close()
        assert [type(f) for f in sdk_log.filters] == [RateLimit]  # one, not one per view
    finally:
        first.close()


class _Sleeps(SimpleNamespace):
    """``time`` for the module under test: the real clock, sleeps recorded and not slept."""

    def __init__(self) -> None:
        super().__init__(monotonic=time.monotonic, slept=[])

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)


def test_close_lingers_for_a_subscriber_only(
    make_live: MakeLive, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = _Sleeps()
    monkeypatch.setattr(live_view, "time", clock)
    alone = make_live(ACCEL_TOPIC)
    alone.close()
    assert clock.slept == []  # nobody to wait for
    watched = make_live(ACCEL_TOPIC)

    async def watch() -> None:
        viewer = await Viewer.open(watched, ACCEL_TOPIC)
        await viewer.subscribe({1: ACCEL_TOPIC}, total=1)
        await asyncio.get_running_loop().run_in_executor(None, watched.close)
        await viewer.close()

    _run(watch())
    assert clock.slept == [live_view._LINGER_S]
    assert 0.1 <= live_view._LINGER_S <= 1.0


class _Stuck:
    """A topic whose lookup blocks the publisher thread until released (bounded)."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()

    def __hash__(self) -> int:
        self.entered.set()
        self.release.wait(30)
        return 1


def test_close_gives_up_on_a_stuck_publisher_after_its_timeout(make_live: MakeLive) -> None:
    before = _publishers()
    live = make_live(ACCEL_TOPIC)
    stuck = _Stuck()
    (publisher,) = [t for t in _publishers() if t not in before]
    try:
        item: Any = (stuck, b"{}", 1, 0)
        live.offer(item)
        assert stuck.entered.wait(_WAIT_S)
        closer = threading.Thread(target=live.close, kwargs={"timeout_s": 0.1})
        closer.start()
        closer.join(_WAIT_S)
        gave_up = not closer.is_alive()
        still_stuck = publisher.is_alive()
    finally:
        stuck.release.set()
    closer.join(_WAIT_S)
    publisher.join(_WAIT_S)
    assert gave_up and still_stuck
    assert not publisher.is_alive()
    assert live.counters()["foxglove_errors"] == 0  # the topic was not served: skipped


class _FailingStop:
    def __init__(self, server: Any) -> None:
        self.port = server.port
        self.server = server

    def stop(self) -> None:
        raise RuntimeError("the server is gone")


def test_close_reports_a_failing_stop_and_never_raises(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    live = LiveView("127.0.0.1", 0, name="t", topics=[ACCEL_TOPIC])
    real = live._server
    monkeypatch.setattr(live, "_server", _FailingStop(real))
    try:
        with caplog.at_level(logging.WARNING, logger="navkf.service"):
            live.close()
    finally:
        real.stop()
    reported = [(r.name, r.levelno, r.getMessage()) for r in caplog.records]
    assert reported == [
        (
            "navkf.service",
            logging.WARNING,
            "stopping the Foxglove server: RuntimeError: the server is gone",
        )
    ]


# -- the SDK's log lines: RateLimit on a fake clock ---------------------------------------------


class _Clock(SimpleNamespace):
    def __init__(self, now: float) -> None:
        super().__init__(now=now)

    def monotonic(self) -> float:
        return float(self.now)


def _limited_lines(times: list[float], monkeypatch: pytest.MonkeyPatch) -> list[str | None]:
    """What a fresh RateLimit makes of one line at each time: the text, or None (held)."""
    clock = _Clock(0.0)
    monkeypatch.setattr(live_view, "time", clock)
    limit = RateLimit()
    out: list[str | None] = []
    for i, now in enumerate(times):
        clock.now = now
        record = logging.LogRecord("foxglove", logging.WARNING, __file__, 1, "line %d", (i,), None)
        out.append(record.getMessage() if limit.filter(record) else None)
    return out


def test_each_window_passes_burst_lines_and_reports_what_it_held(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(RateLimit, "suppressed", 0)
    first = [9.999 * i / 7 for i in range(8)]  # 8 lines in [0, 10)
    second = [10.0] * 6  # exactly one period later: a new window
    third = [19.999, 20.0, 20.0]
    lines = _limited_lines(first + second + third, monkeypatch)
    pre = "foxglove live view (library): "
    assert lines[:8] == [f"{pre}line {i}" for i in range(5)] + [None, None, None]
    assert lines[8:14] == [
        f"{pre}line 8 [3 similar line(s) suppressed before this one]",
        f"{pre}line 9",
        f"{pre}line 10",
        f"{pre}line 11",
        f"{pre}line 12",
        None,
    ]
    assert lines[14:] == [
        None,
        f"{pre}line 15 [2 similar line(s) suppressed before this one]",
        f"{pre}line 16",
    ]
    assert RateLimit.suppressed == 5


def test_a_rewritten_line_is_not_formatted_twice(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(live_view, "time", _Clock(50.0))
    record = logging.LogRecord("foxglove", logging.WARNING, __file__, 1, "at %s", ("100%",), None)
    assert RateLimit().filter(record)
    assert record.args is None
    assert record.getMessage() == "foxglove live view (library): at 100%"
    assert logging.Formatter("%(message)s").format(record) == record.getMessage()


# -- the defaults -------------------------------------------------------------------------------


def test_by_default_the_buffer_holds_4096_messages(make_live: MakeLive) -> None:
    live = make_live(ACCEL_TOPIC, drain_interval_s=60)  # nothing leaves before close()
    accepted = [live.offer(("/navkf/nope", b"{}", k, 0)) for k in range(4097)]
    assert accepted.count(True) == 4096 and accepted[-1] is False
    counters = live.counters()
    assert (counters["foxglove_queued"], counters["foxglove_dropped"]) == (4096, 1)


def _recording_threading(waits: list[float | None], joins: list[float | None]) -> SimpleNamespace:
    """``threading`` for the module under test: real threads and events, their bounds recorded."""

    class Event(threading.Event):
        def wait(self, timeout: float | None = None) -> bool:
            waits.append(timeout)
            return super().wait(timeout)

    class Thread(threading.Thread):
        def join(self, timeout: float | None = None) -> None:
            joins.append(timeout)
            super().join(timeout)

    return SimpleNamespace(Event=Event, Thread=Thread, Lock=threading.Lock)


@pytest.mark.parametrize(
    ("kw", "close_kw", "interval_s", "join_s"),
    [({}, {}, 0.02, 2.0), ({"drain_interval_s": 0.5}, {"timeout_s": 0.7}, 0.5, 0.7)],
)
def test_the_publisher_drains_every_interval_and_close_waits_its_timeout(
    monkeypatch: pytest.MonkeyPatch,
    kw: dict[str, Any],
    close_kw: dict[str, float],
    interval_s: float,
    join_s: float,
) -> None:
    waits: list[float | None] = []
    joins: list[float | None] = []
    monkeypatch.setattr(live_view, "threading", _recording_threading(waits, joins))
    live = LiveView("127.0.0.1", 0, name="t", topics=[ACCEL_TOPIC], **kw)
    try:
        for _ in range(int(_WAIT_S / 0.01)):  # the thread's first wait (≤ 10 s)
            if waits:
                break
            time.sleep(0.01)
    finally:
        live.close(**close_kw)
    assert waits and set(waits) == {interval_s}  # the default: 50 Hz
    assert joins == [join_s]  # the default: at most 2 s for the last drain
