"""The daemon's Zenoh side: publishers, queryables and the liveliness token.

Keys are :mod:`navkf.topics`' (``navkf/<vehicle>/estimate|status|alive``);
sessions are opened by :mod:`navkf.zenoh_config`. Every :class:`zenoh.ZError`
is re-raised as :class:`~navkf.errors.TransportError` or counted.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Any

import zenoh

from navkf.topics import alive_key, estimate_key, status_key
from navkf.zenoh_config import zenoh_errors

__all__ = ["ServiceTransport", "alive_elsewhere"]

JSON = zenoh.Encoding.APPLICATION_JSON


def alive_elsewhere(session: zenoh.Session, vehicle: str, timeout_s: float) -> str | None:
    """The key of a liveliness token of ``vehicle`` already in the network, or None.

    Waits at most ``timeout_s`` (a lone peer gets its empty answer at once).
    """
    with zenoh_errors(f"cannot query liveliness of vehicle {vehicle!r}"):
        for reply in session.liveliness().get(alive_key(vehicle), timeout=timeout_s):
            if reply.ok is not None:
                return str(reply.ok.key_expr)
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
        }
        self._estimate_key = estimate_key(vehicle)
        self._status_key = status_key(vehicle)
        self._latest: dict[str, bytes | None] = {self._estimate_key: None, self._status_key: None}
        self._lock = threading.Lock()
        self._closed = False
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

    def publish_status(self, payload: bytes) -> None:
        self._latest[self._status_key] = payload
        try:
            self._status_pub.put(payload)
            self.counters["zenoh_status_put"] += 1
        except zenoh.ZError:
            self.counters["zenoh_put_errors"] += 1

    def close(self) -> None:
        """Withdraw the token first (subscribers see the vehicle go), then everything else."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        entities: list[Any] = [self._token, *self._queryables, self._estimate_pub, self._status_pub]
        for entity in entities:
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
        with zenoh_errors("closing zenoh session"):
            self.session.close()  # type: ignore[no-untyped-call]
