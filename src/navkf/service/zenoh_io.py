"""Zenoh for the service and its clients: keys, session config, the daemon's publishers.

Keys of vehicle ``V`` (encoding ``application/json``, payload = :mod:`navkf.wire` JSON)::

    navkf/V/estimate   put at every filter step; get → the latest estimate
    navkf/V/status     put at 1 Hz;               get → the latest status
    navkf/V/alive      liveliness token while the daemon runs

Every :class:`zenoh.ZError` is re-raised as :class:`~navkf.errors.TransportError`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import threading
from collections.abc import Iterator
from importlib import resources
from typing import TYPE_CHECKING, Any

import zenoh

from navkf.errors import TransportError

if TYPE_CHECKING:
    from navkf.service.config import ZenohSettings

__all__ = [
    "KEY_ROOT",
    "ServiceTransport",
    "alive_key",
    "estimate_key",
    "open_session",
    "session_config",
    "status_key",
    "zenoh_errors",
]

log = logging.getLogger("navkf.service")

KEY_ROOT = "navkf"
_RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
JSON = zenoh.Encoding.APPLICATION_JSON


def estimate_key(vehicle: str) -> str:
    return f"{KEY_ROOT}/{vehicle}/estimate"


def status_key(vehicle: str) -> str:
    return f"{KEY_ROOT}/{vehicle}/status"


def alive_key(vehicle: str) -> str:
    return f"{KEY_ROOT}/{vehicle}/alive"


@contextlib.contextmanager
def zenoh_errors(what: str) -> Iterator[None]:
    """Map a :class:`zenoh.ZError` raised inside to :class:`TransportError` (``what`` failed)."""
    try:
        yield
    except zenoh.ZError as exc:
        text = str(exc).strip()
        first = text.splitlines()[0] if text else type(exc).__name__
        # drop zenoh's Rust source locations (" at /root/.cargo/.../tcp.rs:61.")
        first = _RUST_LOCATION.sub("", first).rstrip(" .")
        raise TransportError(f"{what}: {first}") from exc


def _default_json5() -> str:
    return resources.files("navkf.service").joinpath("zenoh-default.json5").read_text("utf-8")


def session_config(settings: ZenohSettings) -> zenoh.Config:
    """The :class:`zenoh.Config` of ``settings``.

    Without ``config_file``: navkf's default (no multicast scouting) with
    ``mode``/``listen``/``connect``. With it: the user's file as-is, plus only
    the keys the user set explicitly.
    """
    if settings.config_file is not None:
        with zenoh_errors(f"zenoh config file {settings.config_file}"):
            config = zenoh.Config.from_file(str(settings.config_file))
        keys = settings.explicit
        if config.get_json("scouting/multicast/enabled") != "false":
            log.warning(
                "%s does not set scouting/multicast/enabled: false; zenoh's default "
                "multicast scouting is then ON",
                settings.config_file,
            )
    else:
        with zenoh_errors("navkf default zenoh config"):
            config = zenoh.Config.from_json5(_default_json5())
        keys = frozenset(("mode", "listen", "connect"))
    with zenoh_errors("zenoh config"):
        if "mode" in keys:
            config.insert_json5("mode", json.dumps(settings.mode))
        if "listen" in keys:
            config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if "connect" in keys:
            config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    return config


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session (:class:`TransportError` if it cannot)."""
    config = session_config(settings)
    with zenoh_errors("cannot open zenoh session"):
        return zenoh.open(config)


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
