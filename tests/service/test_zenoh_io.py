"""The daemon's Zenoh side against real sessions: puts, gets, the token, the router probe.

Every session is navkf's default config (multicast scouting off) on TCP loopback
(127.0.0.1, free ports); a "router" is a zenoh session in router mode in this process, a
"viewer" a peer session connecting to the daemon's or the router's endpoint. Every session
and transport a test opens is closed by it.
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

import navkf
from navkf.config.zenoh import TlsFiles, ZenohSettings, open_session
from navkf.errors import TransportError
from navkf.service import zenoh_io
from navkf.service.zenoh_io import ServiceTransport, alive_behind, alive_elsewhere
from tests.conftest import free_port, run_python, until
from tests.deploy.pki import make_pki

pytestmark = pytest.mark.timeout(60)

JSON = "application/json"
NOTHING_YET = b'{"error":"nothing published yet"}'
LOST = "zenoh: no router linked: estimates are logged, not delivered"
BACK = "zenoh: linked to 1 router(s) again"


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@contextlib.contextmanager
def _session(settings: ZenohSettings) -> Iterator[zenoh.Session]:
    session = open_session(settings)
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def _router(endpoint: str) -> contextlib.AbstractContextManager[zenoh.Session]:
    return _session(ZenohSettings(mode="router", listen=(endpoint,)))


def _viewer(endpoint: str) -> contextlib.AbstractContextManager[zenoh.Session]:
    return _session(ZenohSettings(listen=(), connect=(endpoint,)))


@contextlib.contextmanager
def _daemon(
    vehicle: str = "car",
    *,
    listen: tuple[str, ...] = (),
    connect: tuple[str, ...] = (),
    tls: TlsFiles | None = None,
) -> Iterator[ServiceTransport]:
    transport = ServiceTransport(
        open_session(ZenohSettings(listen=listen, connect=connect, tls=tls)), vehicle
    )
    try:
        yield transport
    finally:
        transport.close()


def _probes_alive() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "navkf-router-probe"]


Reply = tuple[str, bool, bytes, str]
"""(key or "", ok, payload, encoding) of one reply."""


def _get(session: zenoh.Session, key: str) -> list[Reply]:
    """The replies to one get, retried while none comes (a new session may not know the
    daemon's queryables for a moment); sorted by key."""
    deadline = time.monotonic() + 5.0
    while True:
        out: list[Reply] = []
        for reply in session.get(key, timeout=2.0):
            if reply.ok is not None:
                sample = reply.ok
                out.append(
                    (str(sample.key_expr), True, sample.payload.to_bytes(), str(sample.encoding))
                )
            else:
                err = reply.err
                assert err is not None
                out.append(("", False, err.payload.to_bytes(), str(err.encoding)))
        if out or time.monotonic() > deadline:
            return sorted(out)
        time.sleep(0.05)


def _heard(session: zenoh.Session, key: str) -> tuple[list[tuple[str, bool, str, bytes]], Any]:
    heard: list[tuple[str, bool, str, bytes]] = []
    subscriber = session.declare_subscriber(
        key,
        lambda s: heard.append((str(s.key_expr), s.express, str(s.encoding), s.payload.to_bytes())),
    )
    return heard, subscriber


# -- a new transport ------------------------------------------------------------------------------


def test_a_new_transport_has_counted_nothing() -> None:
    with _daemon(listen=(_endpoint(),)) as transport:
        assert transport.counters == {
            "zenoh_estimates_put": 0,
            "zenoh_status_put": 0,
            "zenoh_put_errors": 0,
            "zenoh_queries": 0,
            "zenoh_routers": 0,
            "zenoh_router_losses": 0,
            "zenoh_router_outage_ms": 0,
        }
        assert transport.vehicle == "car"


def test_a_transport_on_a_closed_session_is_a_transport_error() -> None:
    session = open_session(ZenohSettings(listen=(_endpoint(),)))
    session.close()  # type: ignore[no-untyped-call]
    with pytest.raises(TransportError, match=r"^cannot declare zenoh publishers: "):
        ServiceTransport(session, "car")


# -- puts -----------------------------------------------------------------------------------------


def test_estimates_leave_express_status_batched_both_as_json() -> None:
    endpoint = _endpoint()
    with _daemon(listen=(endpoint,)) as transport, _viewer(endpoint) as viewer:
        heard, subscriber = _heard(viewer, "navkf/car/*")
        puts = 0
        deadline = time.monotonic() + 5.0
        while not heard and time.monotonic() < deadline:  # until the subscription is known
            transport.publish_estimate(b'{"seq":0}')
            puts += 1
            time.sleep(0.02)
        assert heard
        time.sleep(0.2)  # the readiness puts still on their way
        heard.clear()
        transport.publish_estimate(b'{"seq":1}')
        transport.publish_status(b'{"status":"ok"}')
        transport.publish_status(b'{"status":"degraded"}', answer=b'{"status":"ask me"}')
        assert until(lambda: len(heard) == 3)
        time.sleep(0.1)
        assert sorted(heard) == [
            ("navkf/car/estimate", True, JSON, b'{"seq":1}'),
            ("navkf/car/status", False, JSON, b'{"status":"degraded"}'),  # the put, not the answer
            ("navkf/car/status", False, JSON, b'{"status":"ok"}'),
        ]
        assert transport.counters["zenoh_estimates_put"] == puts + 1
        assert transport.counters["zenoh_status_put"] == 2
        assert transport.counters["zenoh_put_errors"] == 0
        subscriber.undeclare()


def test_a_put_that_fails_is_counted_never_raised() -> None:
    transport = ServiceTransport(open_session(ZenohSettings(listen=(_endpoint(),))), "car")
    transport.publish_estimate(b"{}")
    transport.publish_status(b"{}")
    transport.close()  # the publishers are gone: every later put fails
    transport.publish_estimate(b"{}")
    transport.publish_status(b"{}")
    transport.publish_status(b"{}", answer=b"{}")
    transport.publish_estimate(b"{}")
    assert transport.counters["zenoh_estimates_put"] == 1
    assert transport.counters["zenoh_status_put"] == 1
    assert transport.counters["zenoh_put_errors"] == 4


# -- gets -----------------------------------------------------------------------------------------


def test_a_get_answers_the_latest_payload_or_that_nothing_was_published() -> None:
    endpoint = _endpoint()
    with _daemon(listen=(endpoint,)) as transport, _viewer(endpoint) as viewer:
        assert _get(viewer, "navkf/car/estimate") == [("", False, NOTHING_YET, JSON)]
        assert _get(viewer, "navkf/car/status") == [("", False, NOTHING_YET, JSON)]
        transport.publish_estimate(b'{"seq":1}')
        transport.publish_estimate(b'{"seq":2}')
        assert _get(viewer, "navkf/car/estimate") == [
            ("navkf/car/estimate", True, b'{"seq":2}', JSON)
        ]
        assert _get(viewer, "navkf/car/status") == [("", False, NOTHING_YET, JSON)]
        transport.publish_status(b'{"status":"put"}', answer=b'{"status":"answered"}')
        assert _get(viewer, "navkf/car/status") == [
            ("navkf/car/status", True, b'{"status":"answered"}', JSON)
        ]
        transport.publish_status(b'{"status":"both"}')  # no answer: the put itself
        assert _get(viewer, "navkf/car/status") == [
            ("navkf/car/status", True, b'{"status":"both"}', JSON)
        ]
        assert transport.counters["zenoh_queries"] == 6
        # a wildcard reaches both queryables; each answers for its own key
        both = _get(viewer, "navkf/car/*")
        assert sorted(set(both)) == [
            ("navkf/car/estimate", True, b'{"seq":2}', JSON),
            ("navkf/car/status", True, b'{"status":"both"}', JSON),
        ]
        assert transport.counters["zenoh_queries"] == 8
        # another vehicle's keys: nothing here answers, nothing is counted
        assert list(viewer.get("navkf/bike/estimate", timeout=0.5)) == []
        assert transport.counters["zenoh_queries"] == 8


def test_the_queryables_are_complete_for_their_keys() -> None:
    """A get that asks only complete queryables (the authoritative answer) still gets one."""
    endpoint = _endpoint()
    with _daemon(listen=(endpoint,)) as transport, _viewer(endpoint) as viewer:
        transport.publish_estimate(b'{"seq":3}')
        transport.publish_status(b'{"status":"ok"}')
        assert _get(viewer, "navkf/car/estimate")  # the queryables are known to the viewer
        for key, payload in (("estimate", b'{"seq":3}'), ("status", b'{"status":"ok"}')):
            replies = list(
                viewer.get(f"navkf/car/{key}", target=zenoh.QueryTarget.ALL_COMPLETE, timeout=2)
            )
            assert [(str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in replies if r.ok] == [
                (f"navkf/car/{key}", payload)
            ]


def test_a_wildcard_get_before_anything_is_published_says_so_for_each_key() -> None:
    endpoint = _endpoint()
    with _daemon(listen=(endpoint,)) as transport, _viewer(endpoint) as viewer:
        transport.publish_status(b'{"status":"ok"}')
        replies = _get(viewer, "navkf/car/**")
        assert ("navkf/car/status", True, b'{"status":"ok"}', JSON) in replies
        assert ("", False, NOTHING_YET, JSON) in replies  # the estimate
        assert set(replies) == {
            ("navkf/car/status", True, b'{"status":"ok"}', JSON),
            ("", False, NOTHING_YET, JSON),
        }


# -- the liveliness token -------------------------------------------------------------------------


def test_the_token_says_the_vehicle_is_alive_until_close() -> None:
    endpoint = _endpoint()
    probes = set(_probes_alive())
    transport = ServiceTransport(open_session(ZenohSettings(listen=(endpoint,))), "car")
    try:
        assert len(set(_probes_alive()) - probes) == 1
        with _viewer(endpoint) as viewer:
            assert until(lambda: alive_elsewhere(viewer, "car", 1.0) == "navkf/car/alive")
            assert alive_elsewhere(viewer, "bike", 1.0) is None
            t0 = time.monotonic()
            transport.close()
            assert time.monotonic() - t0 < zenoh_io.PROBE_TIMEOUT_S + 0.5
            assert set(_probes_alive()) == probes  # its probe thread has ended
            assert until(lambda: alive_elsewhere(viewer, "car", 1.0) is None)
            assert list(viewer.get("navkf/car/estimate", timeout=0.5)) == []  # no queryable
            transport.close()  # again: nothing happens
    finally:
        transport.close()


def test_alive_elsewhere_of_a_lone_peer_answers_at_once() -> None:
    with _session(ZenohSettings(listen=(_endpoint(),))) as session:
        t0 = time.monotonic()
        assert alive_elsewhere(session, "car", 5.0) is None
        assert time.monotonic() - t0 < 2.0


ROUTER_SCRIPT = """
import sys, time
from navkf.config.zenoh import ZenohSettings, open_session

session = open_session(ZenohSettings(mode="router", listen=(sys.argv[1],)))
print("ready", flush=True)
time.sleep(60)
"""


def test_alive_elsewhere_waits_no_longer_than_told_for_a_hung_router() -> None:
    """A client's liveliness get goes to its router: one that hangs (SIGSTOP) is given
    ``timeout_s``, no more."""
    endpoint = _endpoint()
    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(navkf.__file__).resolve().parents[1])
    router = subprocess.Popen(
        [sys.executable, "-c", ROUTER_SCRIPT, endpoint], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert router.stdout is not None and router.stdout.readline() == "ready\n"
        client = ZenohSettings(mode="client", listen=(), connect=(endpoint,), connect_timeout_s=5)
        with _session(client) as session:
            assert alive_elsewhere(session, "car", 0.3) is None  # answered at once
            os.kill(router.pid, signal.SIGSTOP)
            t0 = time.monotonic()
            assert alive_elsewhere(session, "car", 0.3) is None
            assert 0.25 <= time.monotonic() - t0 < 1.0
    finally:
        os.kill(router.pid, signal.SIGCONT)
        router.kill()
        router.wait(10)


def test_alive_elsewhere_on_a_closed_session_is_a_transport_error() -> None:
    session = open_session(ZenohSettings(listen=(_endpoint(),)))
    session.close()  # type: ignore[no-untyped-call]
    with pytest.raises(TransportError, match=r"^cannot query liveliness of vehicle 'car': "):
        alive_elsewhere(session, "car", 1.0)


# -- who holds a listen endpoint ------------------------------------------------------------------


def test_alive_behind_names_the_endpoint_of_the_vehicles_daemon() -> None:
    dead, first, second = _endpoint(), _endpoint(), _endpoint()
    with _daemon(listen=(first,)), _daemon(listen=(second,)):
        assert alive_behind((dead, first, second), "car", None, 1.0) == (first, "navkf/car/alive")
        assert alive_behind((second, first), "car", None, 1.0) == (second, "navkf/car/alive")
        assert alive_behind((first, second), "bike", None, 1.0) is None


def test_alive_behind_listens_nowhere_itself() -> None:
    """It runs when this daemon could not bind its endpoint: its own session must not need
    one, not even zenoh's default port held by another program (here, if free, by us)."""
    holder = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        with contextlib.suppress(OSError):  # already taken: busy all the same
            holder.bind(("127.0.0.1", 7447))
            holder.listen()
        endpoint = _endpoint()
        with _daemon(listen=(endpoint,)):
            assert alive_behind((endpoint,), "car", None, 1.0) == (endpoint, "navkf/car/alive")
    finally:
        holder.close()


def test_alive_behind_is_none_for_another_program_and_leaves_no_session() -> None:
    endpoint = _endpoint()
    with _session(ZenohSettings(listen=(endpoint,))) as other:
        assert alive_behind((endpoint,), "car", None, 1.0) is None
        # its session to the endpoint was closed: the holder has no peer left
        assert until(lambda: not list(other.info.peers_zid()), 3.0)


def test_alive_behind_goes_on_when_a_query_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    first, second = _endpoint(), _endpoint()
    real = zenoh_io.alive_elsewhere
    asked: list[zenoh.Session] = []

    def failing_once(session: zenoh.Session, vehicle: str, timeout_s: float) -> str | None:
        asked.append(session)
        if len(asked) == 1:
            raise TransportError("cannot query liveliness of vehicle 'car': session closed")
        return real(session, vehicle, timeout_s)

    monkeypatch.setattr(zenoh_io, "alive_elsewhere", failing_once)
    with _daemon(listen=(first,)) as one, _daemon(listen=(second,)):
        assert alive_behind((first, second), "car", None, 1.0) == (second, "navkf/car/alive")
        assert len(asked) == 2
        # the session of the failed query was closed too
        assert until(lambda: not list(one.session.info.peers_zid()), 3.0)


def test_alive_behind_waits_the_timeout_for_an_endpoint_nobody_holds() -> None:
    t0 = time.monotonic()
    assert alive_behind((_endpoint(),), "car", None, 1.0) is None
    waited = time.monotonic() - t0
    assert 0.9 <= waited < 2.5


def test_alive_behind_finds_a_daemon_that_comes_up_within_the_timeout() -> None:
    endpoint = _endpoint()
    started: list[ServiceTransport] = []

    def start_later() -> None:
        time.sleep(0.6)
        started.append(ServiceTransport(open_session(ZenohSettings(listen=(endpoint,))), "car"))

    thread = threading.Thread(target=start_later)
    thread.start()
    try:
        assert alive_behind((endpoint,), "car", None, 4.0) == (endpoint, "navkf/car/alive")
    finally:
        thread.join(10.0)
        for transport in started:
            transport.close()


def test_alive_behind_connects_with_the_certificates_given(tmp_path: Path) -> None:
    pki = make_pki(tmp_path)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with _daemon(listen=(endpoint,), tls=pki.service):
        assert alive_behind((endpoint,), "car", pki.service, 2.0) == (endpoint, "navkf/car/alive")
        assert alive_behind((endpoint,), "car", None, 1.0) is None  # no certificate: no session


# -- the router probe -----------------------------------------------------------------------------


def test_a_lone_peer_never_reports_a_router() -> None:
    with _daemon(listen=(_endpoint(),)) as transport:
        deadline = time.monotonic() + 2.5  # two probes and more
        while time.monotonic() < deadline:
            assert transport.check_routers() == []
            time.sleep(0.1)
        assert transport.counters["zenoh_routers"] == 0
        assert transport.counters["zenoh_router_losses"] == 0
        assert transport.counters["zenoh_router_outage_ms"] == 0


def test_a_router_linked_at_start_is_reported_before_the_first_probe() -> None:
    endpoint = _endpoint()
    with _router(endpoint), _daemon(connect=(endpoint,)) as transport:
        assert transport.check_routers() == []  # well within the first second
        assert transport.counters["zenoh_routers"] == 1
        assert transport.counters["zenoh_router_losses"] == 0


def _tickuntil(
    transport: ServiceTransport, events: list[str], want: str, timeout_s: float
) -> float:
    """Call check_routers every 50 ms until it says ``want``; returns when it did."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = transport.check_routers()
        events.extend(got)
        if want in got:
            return time.monotonic()
        time.sleep(0.05)
    raise AssertionError(f"no {want!r} within {timeout_s} s; events {events}")


def test_a_router_lost_and_back_is_said_once_each_and_the_outage_timed() -> None:
    endpoint = _endpoint()
    events: list[str] = []
    router = open_session(ZenohSettings(mode="router", listen=(endpoint,)))
    try:
        with _daemon(connect=(endpoint,)) as transport:
            assert transport.check_routers() == []
            counters = transport.counters
            router.close()  # type: ignore[no-untyped-call]
            lost_at = _tickuntil(transport, events, LOST, 5.0)
            assert events == [LOST]
            assert (counters["zenoh_routers"], counters["zenoh_router_losses"]) == (0, 1)
            assert counters["zenoh_router_outage_ms"] == 0
            time.sleep(0.5)
            before = time.monotonic()
            assert transport.check_routers() == []  # still down: said once, the outage grows
            after = time.monotonic()
            assert (before - lost_at) * 1e3 - 1 <= counters["zenoh_router_outage_ms"]
            assert counters["zenoh_router_outage_ms"] <= (after - lost_at) * 1e3 + 20
            router = open_session(ZenohSettings(mode="router", listen=(endpoint,)))
            before_back = time.monotonic()
            back_at = _tickuntil(transport, events, BACK, 8.0)
            assert events == [LOST, BACK]
            outage = counters["zenoh_router_outage_ms"]
            # the sum of whole milliseconds, one rounding per 50 ms tick
            assert (before_back - lost_at) * 1e3 - 60 <= outage <= (back_at - lost_at) * 1e3 + 60
            assert (counters["zenoh_routers"], counters["zenoh_router_losses"]) == (1, 1)
            time.sleep(0.3)
            assert transport.check_routers() == []  # linked again: nothing more to say
            assert counters["zenoh_router_outage_ms"] == outage
            # a second loss is counted as a second one
            router.close()  # type: ignore[no-untyped-call]
            _tickuntil(transport, events, LOST, 5.0)
            assert events == [LOST, BACK, LOST]
            assert counters["zenoh_router_losses"] == 2
    finally:
        router.close()  # type: ignore[no-untyped-call]


def test_the_outage_is_counted_in_milliseconds() -> None:
    """One loss, one return, no status tick between: the outage is the time between the two
    ticks, in whole milliseconds."""
    endpoint = _endpoint()
    router = open_session(ZenohSettings(mode="router", listen=(endpoint,)))
    try:
        with _daemon(connect=(endpoint,)) as transport:
            router.close()  # type: ignore[no-untyped-call]
            events: list[str] = []
            lost_at = _tickuntil(transport, events, LOST, 5.0)
            lost_before = lost_at - 0.001  # _tick_until returns just after the tick
            router = open_session(ZenohSettings(mode="router", listen=(endpoint,)))
            time.sleep(2.5)  # relinked, and probed, meanwhile
            before = time.monotonic()
            assert transport.check_routers() == [BACK]
            after = time.monotonic()
            outage = transport.counters["zenoh_router_outage_ms"]
            assert round((before - lost_at) * 1e3) - 1 <= outage
            assert outage <= round((after - lost_before) * 1e3) + 1
    finally:
        router.close()  # type: ignore[no-untyped-call]


class _LinkAnswerer:
    """A queryable on the router for the vehicle's probe key, answering as told, from a
    thread of its own (the router's callback threads never wait); ``delay_s=None``: never
    (each query is held until ``close``)."""

    def __init__(
        self, router: zenoh.Session, vehicle: str, delay_s: float | None, ok: bool
    ) -> None:
        self.delay_s, self.ok = delay_s, ok
        self.queries = 0
        self._held: list[zenoh.Query] = []
        self._pending: queue.Queue[tuple[float, zenoh.Query] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._answer, daemon=True)
        self._thread.start()
        self._queryable = router.declare_queryable(
            f"navkf/{vehicle}/link", self._on_query, complete=True
        )

    def _on_query(self, query: zenoh.Query) -> None:
        self.queries += 1
        self._pending.put((time.monotonic(), query))

    def _answer(self) -> None:
        while (item := self._pending.get()) is not None:
            arrived, query = item
            if self.delay_s is None:
                self._held.append(query)
                continue
            time.sleep(max(0.0, arrived + self.delay_s - time.monotonic()))
            with query:
                if self.ok:
                    query.reply(query.key_expr, b"{}")
                else:
                    query.reply_err(b"{}")

    def close(self) -> None:
        self._queryable.undeclare()  # type: ignore[no-untyped-call]
        self._pending.put(None)
        self._thread.join(5.0)
        for query in self._held:
            query.drop()  # type: ignore[no-untyped-call]


@contextlib.contextmanager
def _probed(delay_s: float | None, ok: bool) -> Iterator[tuple[ServiceTransport, _LinkAnswerer]]:
    endpoint = _endpoint()
    with _router(endpoint) as router:
        answerer = _LinkAnswerer(router, "car", delay_s, ok)
        try:
            with _daemon(connect=(endpoint,)) as transport:
                yield transport, answerer
        finally:
            answerer.close()


def _watch(transport: ServiceTransport, answerer: _LinkAnswerer, probes: int) -> list[int]:
    """``zenoh_routers`` every 50 ms until ``probes`` probes have been answered, and one more."""
    seen: list[int] = []
    events: list[str] = []
    deadline = time.monotonic() + 3.0 * probes + 3.0
    while answerer.queries <= probes and time.monotonic() < deadline:
        events += transport.check_routers()
        seen.append(transport.counters["zenoh_routers"])
        time.sleep(0.05)
    assert answerer.queries > probes, "the probe did not run once a second"
    return seen


def test_a_router_answering_the_probe_within_the_bound_stays_linked() -> None:
    """A probe answered after 1 s (within 0.9 of its 1.5 s timeout) is a working link."""
    with _probed(delay_s=1.0, ok=True) as (transport, answerer):
        seen = _watch(transport, answerer, probes=2)
        assert set(seen) == {1}


class _ClosingSession:
    """A real session whose ``close`` first notes which probe threads are still running."""

    def __init__(self, session: zenoh.Session, *, refuse: bool = False) -> None:
        self._session = session
        self.refuse = refuse  # a stand-in for a close zenoh refuses (a real one does not)
        self.probes_at_close: set[threading.Thread] | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._session, name)

    def close(self) -> None:
        self.probes_at_close = set(_probes_alive())
        if self.refuse:
            raise zenoh.ZError("the router went away")
        self._session.close()  # type: ignore[no-untyped-call]


def test_close_waits_for_a_probe_in_flight() -> None:
    """A get the router never answers is in flight: close returns once the probe has ended
    (its get bounded by the 1.5 s timeout), never closing the session under it."""
    probes = set(_probes_alive())
    endpoint = _endpoint()
    with _router(endpoint) as router:
        answerer = _LinkAnswerer(router, "car", None, True)
        session = _ClosingSession(open_session(ZenohSettings(connect=(endpoint,))))
        try:
            transport = ServiceTransport(session, "car")  # type: ignore[arg-type]
            assert until(lambda: answerer.queries == 1, 3.0)
            t0 = time.monotonic()
            transport.close()
            assert session.probes_at_close == probes  # the probe had ended before the close
            assert set(_probes_alive()) == probes
            assert time.monotonic() - t0 < zenoh_io.PROBE_TIMEOUT_S + 0.5
        finally:
            answerer.close()
            if session.probes_at_close is None:
                session.close()


def test_a_session_that_fails_to_close_is_a_transport_error_after_the_token_is_withdrawn() -> None:
    """zenoh refusing the close (a stand-in: a real session does not refuse) is one
    :class:`TransportError` naming what failed; the token was withdrawn before it."""
    endpoint = _endpoint()
    session = _ClosingSession(open_session(ZenohSettings(listen=(endpoint,))), refuse=True)
    try:
        transport = ServiceTransport(session, "car")  # type: ignore[arg-type]
        with _viewer(endpoint) as viewer:
            assert until(lambda: alive_elsewhere(viewer, "car", 1.0) == "navkf/car/alive")
            with pytest.raises(
                TransportError, match=r"^closing zenoh session: the router went away$"
            ):
                transport.close()
            assert until(lambda: alive_elsewhere(viewer, "car", 1.0) is None)
    finally:
        session.refuse = False
        session.close()


def test_the_probe_asks_once_a_second() -> None:
    with _probed(delay_s=0.0, ok=True) as (transport, answerer):
        time.sleep(3.5)
        assert 3 <= answerer.queries <= 4
        assert transport.check_routers() == []
        assert transport.counters["zenoh_routers"] == 1


@pytest.mark.parametrize(
    ("delay_s", "ok"),
    [(0.0, False), (1.42, True), (1.8, True), (None, True)],
    ids=["answered-with-an-error", "answered-late", "answered-past-the-timeout", "never-answered"],
)
def test_a_router_that_does_not_answer_the_probe_is_no_router(
    delay_s: float | None, ok: bool
) -> None:
    """Linked but not answering (an error, an answer later than 0.9 of the 1.5 s timeout,
    or silence for all of it): the link is down within a probe period and a timeout, said
    once, though zenoh still lists the router."""
    with _probed(delay_s, ok) as (transport, _):
        events: list[str] = []
        assert transport.check_routers() == []
        assert transport.counters["zenoh_routers"] == 1
        _tickuntil(transport, events, LOST, 4.0)
        assert events == [LOST]
        assert len(list(transport.session.info.routers_zid())) == 1
        assert transport.counters["zenoh_routers"] == 0


UNCLOSED_SCRIPT = """
import sys
from navkf.config.zenoh import ZenohSettings, open_session
from navkf.service.zenoh_io import ServiceTransport

transport = ServiceTransport(open_session(ZenohSettings(listen=(sys.argv[1],))), "car")
transport.session.close()  # the session goes, transport.close() is never called
print(transport.counters["zenoh_routers"], flush=True)
"""


def test_a_transport_never_closed_never_keeps_the_process_from_exiting() -> None:
    """The probe thread is a daemon thread: a process that never called close() exits.

    (Its session is closed: zenoh itself keeps a process with a live queryable from exiting.)
    """
    # in this process: the session closed under the transport, nothing raises
    transport = ServiceTransport(open_session(ZenohSettings(listen=(_endpoint(),))), "car")
    transport.session.close()  # type: ignore[no-untyped-call]
    transport.publish_estimate(b"{}")
    assert transport.counters["zenoh_put_errors"] == 1
    transport.close()
    # in a process of its own that exits without transport.close()
    t0 = time.monotonic()
    done = run_python(UNCLOSED_SCRIPT, _endpoint())
    assert (done.returncode, done.stdout) == (0, "0\n"), done.stderr
    assert time.monotonic() - t0 < 10.0
