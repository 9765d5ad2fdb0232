"""Subscribe to a running ``navkf run`` service from Python.

A small layer over zenoh-python that speaks navkf's keys and JSON::

    from navkf.client import Client

    with Client() as nk:                             # connects to tcp/127.0.0.1:7447
        if not nk.wait_alive("demo", timeout_s=5):
            raise SystemExit("no navkf service for vehicle 'demo'")
        print(nk.latest("demo"))                     # Estimate via get, or None
        with nk.subscribe("demo") as sub:            # iterator of Message
            for msg in sub:
                print(msg.sample.seq, msg.sample.position_m)
                if msg.sample.seq >= 1000:
                    break
        nk.subscribe(key="navkf/*/status", callback=lambda m: print(m.key, m.sample.status))
        print(nk.vehicles())                         # live vehicles, from liveliness

The daemon's ROS 2 face (``[ros2] enabled``), or any rmw_zenoh publisher, without ROS::

    with Client() as nk:
        print([(e.kind, e.node, e.topic) for e in nk.ros2_graph()])   # @ros2_lv tokens
        with nk.subscribe_ros2("/demo/navkf/odometry") as sub:       # rosbags messages
            for msg in sub:
                print(msg.attachment.sequence_number, msg.message.pose.pose.position.x)

Through a router with mutual TLS (docs/deployment.md)::

    tls = TlsFiles(Path("ca.pem"), Path("ground.pem"), Path("ground.key"))
    with Client("tls/router.example:7447", tls=tls, connect_timeout_s=5) as nk: ...

A :class:`Message` carries the Zenoh key, the decoded
:class:`~navkf.core.samples.Estimate` or :class:`~navkf.core.samples.Status`, the raw
JSON payload and the local arrival time. The client's session listens on
nothing and never scouts by multicast; it only connects to the given
endpoints. An endpoint or config file that is not valid raises
:class:`~navkf.errors.ConfigError` before anything opens (the same checks as
``navkf run``'s ``[zenoh]``); everything that fails afterwards —
the session, a subscription, a get, a reply that does not decode — raises
:class:`~navkf.errors.TransportError`.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Literal, TypeVar

import zenoh

from navkf.config.zenoh import (
    DEFAULT_ENDPOINT,
    TlsFiles,
    ZenohSettings,
    check_settings,
    open_session,
    zenoh_errors,
)
from navkf.core import wire
from navkf.core.samples import Estimate, Status
from navkf.core.topics import TOPIC_OF_KIND, Kind, alive_key, key_for
from navkf.errors import DecodeError, TransportError
from navkf.ros2 import graph
from navkf.ros2 import messages as ros2_messages
from navkf.ros2.graph import Attachment, Entity
from navkf.util.closing import Closing

__all__ = [
    "DEFAULT_ENDPOINT",
    "Client",
    "Message",
    "Ros2Message",
    "Ros2Subscription",
    "Subscription",
    "TlsFiles",
    "Watch",
    "key_for",
]


WAIT_SLICE_S = 0.1
"""Longest a blocking wait of the client sleeps at once (how soon it notices a Ctrl-C)."""


def _open_interruptibly(settings: ZenohSettings) -> zenoh.Session:
    """:func:`open_session` in a worker thread, waited for in slices of :data:`WAIT_SLICE_S`.

    ``zenoh.open`` retries an endpoint inside Rust for up to ``connect_timeout_s``,
    where Python's signal handler cannot run: a user's Ctrl-C (``navkf health``,
    ``navkf echo``) would wait that long. Interrupted, the open is left to finish in
    its thread, which closes the session it may still get.
    """
    outcome: list[zenoh.Session | BaseException] = []
    done = threading.Event()
    abandoned = threading.Event()

    def work() -> None:
        try:
            session = open_session(settings)
        except BaseException as exc:
            outcome.append(exc)
        else:
            if abandoned.is_set():
                with contextlib.suppress(Exception):
                    session.close()  # type: ignore[no-untyped-call]
            outcome.append(session)
        finally:
            done.set()

    threading.Thread(target=work, name="navkf-zenoh-open", daemon=True).start()
    try:
        while not done.wait(WAIT_SLICE_S):
            pass
    except BaseException:
        abandoned.set()
        raise
    result = outcome[0]
    if isinstance(result, BaseException):
        raise result
    return result


@dataclass(frozen=True, slots=True)
class Message:
    """One received estimate or status.

    ``vehicle`` is the key's middle chunk; ``received_ns`` is ``time.time_ns()``
    when the message reached this process.
    """

    key: str
    sample: Estimate | Status
    payload: bytes
    received_ns: int

    @property
    def vehicle(self) -> str:
        parts = self.key.split("/")
        return parts[1] if len(parts) >= 3 else ""


def decode_message(key: str, payload: bytes, received_ns: int) -> Message:
    """Decode a payload published on a navkf key; :class:`DecodeError` if it is not one."""
    kind = key.rsplit("/", 1)[-1]
    topic = TOPIC_OF_KIND.get(kind)
    if topic is None:
        raise DecodeError(f"{key}: not a navkf estimate or status key")
    sample = wire.decode(topic, payload)
    assert isinstance(sample, Estimate | Status)
    return Message(key, sample, payload, received_ns)


_CLOSED = object()
M = TypeVar("M")


def _vehicle_of(key: str) -> str:
    """The vehicle chunk of ``navkf/<vehicle>/alive`` (the whole key if it is not one)."""
    parts = key.split("/")
    return parts[1] if len(parts) >= 3 else key


class _Feed(Closing, Generic[M]):
    """Received messages: iterate (blocking) or ``get(timeout_s)``, or hand each to a callback.

    Without a callback, messages queue up to ``maxsize``; when full the *oldest*
    is dropped (``dropped`` += 1) so a slow reader sees the newest data.
    Payloads that do not decode are counted in ``decode_errors`` and skipped.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        callback: Callable[[M], Any] | None = None,
        *,
        maxsize: int = 1024,
    ) -> None:
        self.key_expr = key_expr
        self.received = 0
        self.dropped = 0
        self.missed = 0
        self.decode_errors = 0
        self.last_error = ""
        self._callback = callback
        self._queue: queue.Queue[object] = queue.Queue(maxsize)
        self._closed = False
        with zenoh_errors(f"cannot subscribe to {key_expr!r}"):
            self._subscriber = session.declare_subscriber(key_expr, self._on_sample)

    def _decode(self, sample: zenoh.Sample, received_ns: int) -> M:
        raise NotImplementedError

    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        try:
            message = self._decode(sample, now)
        except DecodeError as exc:
            self.decode_errors += 1
            self.last_error = str(exc)
            return
        self.received += 1
        if self._callback is not None:
            self._callback(message)
            return
        self._put_newest(message)

    def _put_newest(self, item: object) -> None:
        """Queue ``item``, dropping (and counting) the oldest message while the queue is full."""
        while True:
            try:
                self._queue.put_nowait(item)
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def get(self, timeout_s: float | None = None) -> M | None:
        """The next message, or ``None`` on timeout or once closed."""
        if self._callback is not None:
            raise TransportError("this subscription delivers to its callback; it has no queue")
        try:
            item = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if item is _CLOSED:
            self._queue.put_nowait(_CLOSED)
            return None
        return item  # type: ignore[return-value]  # only M and _CLOSED are ever queued

    def __iter__(self) -> Iterator[M]:
        while not self._closed:
            message = self.get(0.1)
            if message is not None:
                yield message

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(zenoh.ZError):
            self._subscriber.undeclare()  # type: ignore[no-untyped-call]
        # even into a full queue: a reader blocked in get() must wake up
        self._put_newest(_CLOSED)


class Subscription(_Feed[Message]):
    """navkf messages on one key expression (see :class:`_Feed` for the queue).

    ``missed`` counts estimates that never arrived (gaps in ``seq``, per key):
    the service publishes without blocking, so a congested link drops rather
    than stalls.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        callback: Callable[[Message], Any] | None = None,
        *,
        maxsize: int = 1024,
    ) -> None:
        self._last_seq: dict[str, int] = {}
        super().__init__(session, key_expr, callback, maxsize=maxsize)

    def _decode(self, sample: zenoh.Sample, received_ns: int) -> Message:
        key = str(sample.key_expr)
        message = decode_message(key, sample.payload.to_bytes(), received_ns)
        if isinstance(message.sample, Estimate):
            seq = message.sample.seq
            last = self._last_seq.get(key)
            if last is not None and seq > last + 1:
                self.missed += seq - last - 1
            self._last_seq[key] = seq  # a smaller seq: the service restarted
        return message


@dataclass(frozen=True, slots=True)
class Ros2Message:
    """One message received on an rmw_zenoh data key.

    ``message`` is the decoded ``rosbags`` message object (``message.pose.pose.position.x``
    for an Odometry); ``attachment`` holds its sequence number, source timestamp and the
    publisher's GID; ``received_ns`` is ``time.time_ns()`` on arrival.
    """

    key: str
    topic: str
    msgtype: str
    message: Any
    payload: bytes
    attachment: Attachment | None
    received_ns: int


def decode_ros2(
    key: str, payload: bytes, attachment: bytes | None, received_ns: int
) -> Ros2Message:
    """Decode a message on ``<domain>/<topic>/<DDS type>/<RIHS01 hash>``; :class:`DecodeError`
    if the key is not one, the type is not known, its hash differs from the known
    definition's, or the payload does not decode."""
    parts = key.split("/")
    if len(parts) < 4 or not parts[0].isdigit():
        raise DecodeError(f"{key}: not an rmw_zenoh data key", reason="bad_key")
    dds, rihs = parts[-2], parts[-1]
    msgtype = graph.msgtype_of(dds)
    if not msgtype:
        raise DecodeError(f"{key}: {dds!r} is not a DDS type name", reason="bad_key")
    try:
        known = ros2_messages.type_hash(msgtype)
    except Exception as exc:  # rosbags: a type its typestore does not have
        raise DecodeError(f"{key}: unknown message type {msgtype}", reason="unknown_topic") from exc
    if rihs != known:
        raise DecodeError(
            f"{key}: type hash {rihs} is not {msgtype}'s ({known}): another definition",
            reason="type_hash",
        )
    message = ros2_messages.decode(payload, msgtype)
    meta = None if attachment is None else graph.parse_attachment(attachment)
    topic = "/" + "/".join(parts[1:-2])
    return Ros2Message(key, topic, msgtype, message, payload, meta, received_ns)


class Ros2Subscription(_Feed[Ros2Message]):
    """Messages of a ROS 2 topic on an rmw_zenoh graph (``<domain>/<topic>/*/*``, any type).

    ``missed`` counts messages that never arrived: gaps in the attachments'
    sequence numbers, per publisher GID.
    """

    def __init__(
        self,
        session: zenoh.Session,
        topic: str,
        domain_id: int = 0,
        callback: Callable[[Ros2Message], Any] | None = None,
        *,
        maxsize: int = 1024,
    ) -> None:
        self.topic = topic
        self._last_seq: dict[bytes, int] = {}
        super().__init__(session, graph.data_key_expr(domain_id, topic), callback, maxsize=maxsize)

    def _decode(self, sample: zenoh.Sample, received_ns: int) -> Ros2Message:
        raw = sample.attachment
        message = decode_ros2(
            str(sample.key_expr),
            sample.payload.to_bytes(),
            None if raw is None else raw.to_bytes(),
            received_ns,
        )
        meta = message.attachment
        if meta is not None:
            last = self._last_seq.get(meta.gid)
            if last is not None and meta.sequence_number > last + 1:
                self.missed += meta.sequence_number - last - 1
            self._last_seq[meta.gid] = meta.sequence_number
        return message


class Watch(Closing):
    """Liveliness of vehicles: ``alive`` is the set of vehicle names whose service runs."""

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        callback: Callable[[str, bool], Any] | None = None,
    ) -> None:
        self.alive: set[str] = set()
        self._callback = callback
        self._changed = threading.Condition()
        with zenoh_errors(f"cannot watch liveliness of {key_expr!r}"):
            self._subscriber = session.liveliness().declare_subscriber(
                key_expr, self._on_sample, history=True
            )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        vehicle = _vehicle_of(str(sample.key_expr))
        is_alive = sample.kind == zenoh.SampleKind.PUT
        with self._changed:
            if is_alive:
                self.alive.add(vehicle)
            else:
                self.alive.discard(vehicle)
            self._changed.notify_all()
        if self._callback is not None:
            self._callback(vehicle, is_alive)

    def wait(self, vehicle: str, alive: bool = True, timeout_s: float | None = None) -> bool:
        """Wait until ``vehicle`` is (``alive``) or is not alive; ``False`` on timeout.

        In slices of :data:`WAIT_SLICE_S`: a Ctrl-C the kernel hands to one of zenoh's
        threads only runs Python's handler once the main thread wakes up, so a single
        long wait would hold a user's Ctrl-C for the whole timeout.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._changed:
            while (vehicle in self.alive) != alive:
                remaining = WAIT_SLICE_S if deadline is None else deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(min(remaining, WAIT_SLICE_S))
            return True

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._subscriber.undeclare()  # type: ignore[no-untyped-call]


class Client(Closing):
    """A Zenoh session connected to navkf services.

    ``connect`` lists endpoints of a daemon (or a zenohd router) to connect to;
    ``config_file`` (a zenoh JSON5 file) replaces navkf's client config, as
    ``navkf run --zenoh-config`` does (``connect`` is then applied on top if given).
    ``tls``: mutual TLS with these PEM files (``tls/`` endpoints). ``connect_timeout_s``:
    raise :class:`TransportError` if no endpoint accepts this session within that time
    (a refused certificate looks the same); without it a peer-mode client opens at once
    and keeps trying in the background.
    """

    def __init__(
        self,
        connect: str | Sequence[str] | None = None,
        *,
        config_file: str | Path | None = None,
        mode: Literal["peer", "client"] | None = None,
        tls: TlsFiles | None = None,
        connect_timeout_s: float | None = None,
    ) -> None:
        endpoints = (connect,) if isinstance(connect, str) else tuple(connect or ())
        explicit = ({"mode"} if mode else set()) | ({"connect"} if endpoints else set())
        if not endpoints and config_file is None:
            endpoints = (DEFAULT_ENDPOINT,)
        settings = ZenohSettings(
            config_file=Path(config_file) if config_file is not None else None,
            mode=mode or "peer",
            listen=(),
            connect=endpoints,
            explicit=frozenset(explicit),
            tls=tls,
            connect_timeout_s=connect_timeout_s,
        )
        # the same checks as `navkf run`'s [zenoh]: a bad endpoint is one clear line
        check_settings(settings, where="")
        self.endpoints = endpoints
        self.session = _open_interruptibly(settings)
        self._owned: list[Subscription | Ros2Subscription | Watch] = []

    def subscribe(
        self,
        vehicle: str | None = None,
        *,
        key: str | None = None,
        kind: Kind = "estimate",
        callback: Callable[[Message], Any] | None = None,
        maxsize: int = 1024,
    ) -> Subscription:
        """Estimates (or statuses) of ``vehicle`` (all if None), or of key expression ``key``."""
        sub = Subscription(self.session, key or key_for(vehicle, kind), callback, maxsize=maxsize)
        self._owned.append(sub)
        return sub

    def latest(
        self, vehicle: str, kind: Kind = "estimate", *, timeout_s: float = 2.0
    ) -> Estimate | Status | None:
        """The latest estimate (or status) the service holds, via a Zenoh get.

        Retries until ``timeout_s``: right after connecting, the service's
        queryable may not be known to this session yet, and a get then ends with
        no reply at once. ``None`` if nothing was answered in time;
        :class:`TransportError` if the get fails or its reply does not decode.
        """
        key = key_for(vehicle, kind)
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            with zenoh_errors(f"get {key}"):
                replies = list(self.session.get(key, timeout=max(remaining, 0.01)))
            for reply in replies:
                if reply.ok is not None:
                    try:
                        message = decode_message(
                            str(reply.ok.key_expr), reply.ok.payload.to_bytes(), time.time_ns()
                        )
                    except DecodeError as exc:
                        # the docs promise TransportError for everything a get can hit
                        raise TransportError(f"get {key}: reply does not decode: {exc}") from exc
                    return message.sample
            time.sleep(min(0.05, max(deadline - time.monotonic(), 0)))

    def query(self, key: str, *, timeout_s: float = 2.0) -> list[Message]:
        """Every answer to a get of ``key`` (wildcards allowed: ``navkf/*/status``), decoded.

        Retries, as :meth:`latest` does, until an answer comes or ``timeout_s`` passes
        (``[]``); :class:`TransportError` if the get fails or an answer does not decode.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return []
            with zenoh_errors(f"get {key}"):
                replies = list(self.session.get(key, timeout=max(remaining, 0.01)))
            out: list[Message] = []
            for reply in replies:
                if reply.ok is None:
                    continue
                try:
                    out.append(
                        decode_message(
                            str(reply.ok.key_expr), reply.ok.payload.to_bytes(), time.time_ns()
                        )
                    )
                except DecodeError as exc:
                    raise TransportError(f"get {key}: reply does not decode: {exc}") from exc
            if out:
                return out

    def subscribe_ros2(
        self,
        topic: str,
        *,
        domain_id: int = 0,
        callback: Callable[[Ros2Message], Any] | None = None,
        maxsize: int = 1024,
    ) -> Ros2Subscription:
        """Messages of ROS 2 ``topic`` (fully qualified, e.g. ``/demo/navkf/odometry``).

        Any rmw_zenoh publisher on ``domain_id`` is heard (navkf's or a ROS 2 node's).
        """
        sub = Ros2Subscription(self.session, topic, domain_id, callback, maxsize=maxsize)
        self._owned.append(sub)
        return sub

    def ros2_graph(self, domain_id: int = 0, timeout_s: float = 1.0) -> list[Entity]:
        """The ROS 2 entities alive on ``domain_id`` (rmw_zenoh liveliness tokens), sorted.

        Tokens that are not rmw_zenoh's are skipped. Like :meth:`vehicles`, an
        empty answer right after connecting is asked again until ``timeout_s``.
        """
        key = f"{graph.ADMIN_SPACE}/{domain_id}/**"
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = max(deadline - time.monotonic(), 0.01)
            with zenoh_errors(f"liveliness get {key}"):
                replies = list(self.session.liveliness().get(key, timeout=remaining))
            entities = []
            for reply in replies:
                if reply.ok is not None:
                    with contextlib.suppress(DecodeError):
                        entities.append(graph.parse_token(str(reply.ok.key_expr)))
            if entities or time.monotonic() >= deadline:
                return sorted(entities, key=lambda e: (e.namespace, e.node, e.kind, e.topic))
            time.sleep(min(0.05, max(deadline - time.monotonic(), 0)))

    def watch(
        self, vehicle: str | None = None, callback: Callable[[str, bool], Any] | None = None
    ) -> Watch:
        """Follow the liveliness of ``vehicle`` (every vehicle if None)."""
        watch = Watch(self.session, alive_key(vehicle or "*"), callback)
        self._owned.append(watch)
        return watch

    def vehicles(self, timeout_s: float = 1.0) -> list[str]:
        """Names of the vehicles whose service is alive now (a liveliness get), sorted.

        A client-mode session asks its router, which knows every token. A peer answers
        from what it has learnt, which right after connecting can still be nothing
        (measured: half the time): an empty answer is asked again until ``timeout_s``.
        """
        key = alive_key("*")
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = max(deadline - time.monotonic(), 0.01)
            with zenoh_errors(f"liveliness get {key}"):
                replies = list(self.session.liveliness().get(key, timeout=remaining))
            names = {_vehicle_of(str(r.ok.key_expr)) for r in replies if r.ok is not None}
            if names or time.monotonic() >= deadline:
                return sorted(names)
            time.sleep(min(0.05, max(deadline - time.monotonic(), 0)))

    def wait_alive(self, vehicle: str, timeout_s: float = 5.0, *, alive: bool = True) -> bool:
        """``True`` once the service of ``vehicle`` is alive (or gone, ``alive=False``)."""
        with Watch(self.session, alive_key(vehicle)) as watch:
            return watch.wait(vehicle, alive, timeout_s)

    def close(self) -> None:
        for owned in self._owned:
            owned.close()
        self._owned.clear()
        with zenoh_errors("closing zenoh session"):
            self.session.close()  # type: ignore[no-untyped-call]
