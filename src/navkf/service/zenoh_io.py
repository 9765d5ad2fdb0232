"""The daemon's Zenoh side: publishers, queryables and the liveliness token.

Keys are :mod:`navkf.core.topics`' (``navkf/<vehicle>/estimate|status|alive``);
sessions are opened by :mod:`navkf.config.zenoh`. Every :class:`zenoh.ZError`
is re-raised as :class:`~navkf.errors.TransportError` or counted.
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

import zenoh

from navkf.config.zenoh import TlsFiles, ZenohSettings, open_session, zenoh_errors
from navkf.core.topics import alive_key, estimate_key, link_key, status_key
from navkf.errors import TransportError

__all__ = ["ServiceTransport", "alive_behind", "alive_elsewhere"]

JSON = zenoh.Encoding.APPLICATION_JSON
PROBE_PERIOD_S = 1.0
PROBE_TIMEOUT_S = 1.5
"""The router probe: one get per second; unanswered within 1.5 s = no router (status)."""


def alive_elsewhere(session: zenoh.Session, vehicle: str, timeout_s: float) -> str | None:
    """The key of a liveliness token of ``vehicle`` already in the network, or None.

    Waits at most ``timeout_s`` (a lone peer gets its empty answer at once).
    """
    with zenoh_errors(f"cannot query liveliness of vehicle {vehicle!r}"):
        for reply in session.liveliness().get(alive_key(vehicle), timeout=timeout_s):
            if reply.ok is not None:
                return str(reply.ok.key_expr)
    return None


def alive_behind(
    endpoints: tuple[str, ...], vehicle: str, tls: TlsFiles | None, timeout_s: float
) -> tuple[str, str] | None:
    """``(endpoint, token)`` of a daemon of ``vehicle`` listening on one of ``endpoints``.

    For a listen endpoint this daemon could not bind: connect to it as a client would
    and ask for the vehicle's liveliness token. ``None`` when nobody answers there or
    the holder is not that vehicle's daemon (another program, another vehicle).
    """
    for endpoint in endpoints:
        settings = ZenohSettings(
            listen=(),
            connect=(endpoint,),
            tls=tls,
            connect_timeout_s=timeout_s,
        )
        try:
            session = open_session(settings)
        except TransportError:
            continue
        try:
            found = alive_elsewhere(session, vehicle, timeout_s)
        except TransportError:
            found = None
        finally:
            with contextlib.suppress(Exception):
                session.close()  # type: ignore[no-untyped-call]
        if found is not None:
            return endpoint, found
    return None


class ServiceTransport:
    """The daemon's Zenoh side: two publishers, two queryables, one liveliness token.

    ``publish_*`` never raise: a failed put is counted in ``counters`` (the
    estimation loop must not stop because of a network hiccup).
    """

    def __init__(self, session: zenoh.Session, vehicle: str) -> None:
        self.session = session
        self.vehicle = vehicle
        self.counters: dict[str, int] = {
            "zenoh_estimates_put": 0,
            "zenoh_status_put": 0,
            "zenoh_put_errors": 0,
            "zenoh_queries": 0,
            "zenoh_routers": 0,
            "zenoh_router_losses": 0,
            "zenoh_router_outage_ms": 0,
        }
        self._had_router = False
        self._lost_at_s: float | None = None
        self._linked_routers = 0
        self._probe_key = link_key(vehicle)  # no queryable: only a router answers
        self._probe_stop = threading.Event()
        self._estimate_key = estimate_key(vehicle)
        self._status_key = status_key(vehicle)
        self._latest: dict[str, bytes | None] = {self._estimate_key: None, self._status_key: None}
        self._lock = threading.Lock()
        with zenoh_errors("cannot declare zenoh publishers"):
            # express: no batching, each estimate leaves at once (latency over throughput)
            self._estimate_pub = session.declare_publisher(
                self._estimate_key, encoding=JSON, express=True
            )
            self._status_pub = session.declare_publisher(self._status_key, encoding=JSON)
            # Queryables before the token: a client that waits for liveliness and
            # then queries should find the queryable declared (zenoh#588).
            self._queryables = [
                session.declare_queryable(key, self._on_query, complete=True)
                for key in self._latest
            ]
            self._token = session.liveliness().declare_token(alive_key(vehicle))
        with contextlib.suppress(zenoh.ZError):
            self._linked_routers = len(session.info.routers_zid())
        self._probe = threading.Thread(
            target=self._probe_routers, name="navkf-router-probe", daemon=True
        )
        self._probe.start()

    def _on_query(self, query: zenoh.Query) -> None:
        with query:  # leaving the block sends the final response (zenoh-python#459)
            # zenoh calls this from its own threads, several at once
            with self._lock:
                self.counters["zenoh_queries"] += 1
            key = str(query.key_expr)
            for own, payload in self._latest.items():
                if not zenoh.KeyExpr(own).intersects(key):
                    continue
                if payload is None:
                    query.reply_err(b'{"error":"nothing published yet"}', encoding=JSON)
                else:
                    query.reply(own, payload, encoding=JSON)

    def publish_estimate(self, payload: bytes) -> None:
        self._latest[self._estimate_key] = payload
        try:
            self._estimate_pub.put(payload)
            self.counters["zenoh_estimates_put"] += 1
        except zenoh.ZError:
            self.counters["zenoh_put_errors"] += 1

    def publish_status(self, payload: bytes, answer: bytes | None = None) -> None:
        """Put ``payload``; a get of the status is answered with ``answer`` (default the same)."""
        self._latest[self._status_key] = payload if answer is None else answer
        try:
            self._status_pub.put(payload)
            self.counters["zenoh_status_put"] += 1
        except zenoh.ZError:
            self.counters["zenoh_put_errors"] += 1

    def _probe_routers(self) -> None:
        """Thread: every second, is a router linked *and* answering? A get of a key nobody
        serves is completed by the router at once; unanswered within the timeout, the link is
        down even if zenoh has not yet given up on it (a cut link whose TCP send buffer is
        full can keep the dead session listed well past its lease)."""
        while not self._probe_stop.wait(PROBE_PERIOD_S):
            try:
                routers = len(self.session.info.routers_zid())
                answered = True
                if routers:
                    start = time.monotonic()
                    replies = list(self.session.get(self._probe_key, timeout=PROBE_TIMEOUT_S))
                    late = time.monotonic() - start >= 0.9 * PROBE_TIMEOUT_S
                    answered = not late and all(r.ok is not None for r in replies)
            except zenoh.ZError:  # the session is closing
                return
            self._linked_routers = routers if answered else 0

    def check_routers(self) -> list[str]:
        """Routers linked and answering (the probe's latest finding); an event when the last
        one goes or one comes back. Called by the status tick (1 Hz). A session that never
        had a router (a lone peer, a peer mesh) reports nothing."""
        routers = self._linked_routers
        now_s = time.monotonic()
        counters = self.counters
        counters["zenoh_routers"] = routers
        if self._lost_at_s is not None:
            counters["zenoh_router_outage_ms"] += round((now_s - self._lost_at_s) * 1e3)
            self._lost_at_s = None if routers else now_s
            if routers:
                return [f"zenoh: linked to {routers} router(s) again"]
            return []
        if routers:
            self._had_router = True
        elif self._had_router:
            counters["zenoh_router_losses"] += 1
            self._lost_at_s = now_s
            return ["zenoh: no router linked: estimates are logged, not delivered"]
        return []

    def close(self) -> None:
        """Withdraw the token first (subscribers see the vehicle go), then everything else.

        Closing again does nothing more: zenoh undeclares and closes only once."""
        self._probe_stop.set()
        self._probe.join(PROBE_TIMEOUT_S + 0.5)  # at most one get in flight
        entities: list[Any] = [self._token, *self._queryables, self._estimate_pub, self._status_pub]
        for entity in entities:
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
        with zenoh_errors("closing zenoh session"):
            self.session.close()  # type: ignore[no-untyped-call]
