"""A live MAVLink link (or a ``.tlog`` played in real time) as a sample source.

:class:`MavlinkDriver` (driver ``"mavlink"``) reads its link in the base
class's reader thread: each ``poll`` waits at most 50 ms for data, then drains
everything the socket holds (:mod:`.link`), splits it into packets
(:mod:`.framing`), checks signatures (:mod:`.signing`) and maps the messages
(:mod:`.mapper`); the samples go to the bus. Nothing else runs in that
thread, so a burst is read as fast as pymavlink decodes (the benchmark:
``benchmarks/bench_mavlink.py``).

Link state in the status (``link``): ``waiting`` (nothing heard yet),
``connected``, ``lost`` (a TCP/serial link that closed, or no packet for
:data:`LINK_TIMEOUT_S` on UDP). A lost TCP or serial link is reopened every
:data:`RECONNECT_PERIOD_S`; ``link_lost`` and ``reconnects`` count both kinds.
Opening the link at start is not retried: a port in use or a missing device is
an error of ``navkf run`` (exit 1), as for every file a config names.

Counters (``status.sources.<name>``): the base ones (``received`` packets
decoded, ``decoded`` samples put on the bus, ``rejected`` with
``rejected_by_reason``: framing, signing and mapping reasons, ``dropped``,
``errors``), the link's, the timeline's, and ``messages``: per message type
``received``, ``mapped``, ``used`` (attitude), ``unselected``, ``rejected``
by reason. The mapping's one-time notes go to the status events.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

from navkf.config.tables import build
from navkf.core.samples import Sample
from navkf.drivers.base import Driver
from navkf.drivers.mavlink.framing import Framer
from navkf.drivers.mavlink.link import Link, LinkLostError, LinkUrl, open_link, parse_url
from navkf.drivers.mavlink.mapper import Mapped, MavlinkMapper
from navkf.drivers.mavlink.options import MavlinkOptions
from navkf.drivers.mavlink.signing import (
    MAX_AHEAD_S,
    SignatureCheck,
    SigningKey,
    TimestampStore,
    default_state_path,
    is_signed,
    load_key,
)
from navkf.drivers.mavlink.tlog import TlogReader
from navkf.errors import ConfigError, DriverError, LogError
from navkf.util.pacing import Pacer
from navkf.util.paths import state_dir

__all__ = ["LINK_TIMEOUT_S", "RECONNECT_PERIOD_S", "MavlinkDriver"]

LINK_TIMEOUT_S = 3.0
"""No packet for this long on a UDP link: ``lost`` (autopilots send HEARTBEAT at 1 Hz)."""
RECONNECT_PERIOD_S = 1.0
_READ_WAIT_S = 0.05  # poll() returns at least this often so that stop() is prompt
_TLOG_BATCH = 256
_STATE_SAVE_PERIOD_S = 1.0  # signing timestamps written at most this often (and at close)


class MavlinkDriver(Driver):
    """MAVLink source; options are the fields of :class:`MavlinkOptions`."""

    name: ClassVar[str] = "mavlink"
    idle_sleep_s: ClassVar[float] = 0.0  # poll() waits on the socket itself

    def __init__(self, *, source: str | None = None, **options: Any) -> None:
        super().__init__(source=source)
        where = f"sources.{self.source}"
        problems: list[str] = []
        settings = build(MavlinkOptions, options, where, problems)
        url: LinkUrl | None = None
        key: SigningKey | None = None
        if settings is not None:
            try:
                url = parse_url(settings.url)
            except ConfigError as exc:
                problems.append(f"{where}.{exc}")
            if url is not None and url.kind == "tlog":
                try:
                    TlogReader(url.device)
                except LogError as exc:
                    problems.append(f"{where}.url: {exc}")
            if settings.signing_key:
                try:
                    key = load_key(settings.signing_key)
                except ConfigError as exc:
                    problems.append(f"{where}.{exc}")
        if problems or settings is None or url is None:
            raise ConfigError(problems or [f"{where}: invalid options"])
        self.settings = settings
        self.url = url
        self._key = key
        self.mapper = MavlinkMapper(settings, self.source)
        self._framer = Framer(datagram=url.kind in ("udpin", "udpout"))
        self._signing: SignatureCheck | None = None
        self._link: Link | None = None
        self._tlog: Iterator[tuple[int, bytes, str]] | None = None
        self._tlog_next: tuple[int, bytes, str] | None = None
        self._pacer = Pacer(1.0)
        self.link_state = "waiting"
        self._last_rx = 0.0
        self._next_reconnect = 0.0
        self._events_sent = (0, 0, 0, 0)
        self._state: TimestampStore | None = None
        self._next_state_save = 0.0
        self._state_events: list[str] = []  # the signing state file's notes

    def effective_options(self) -> dict[str, Any]:
        """Every option with its value (the key file's path, never the key)."""
        out = {f.name: getattr(self.settings, f.name) for f in dataclasses.fields(MavlinkOptions)}
        out["line_origin"] = list(self.settings.line_origin)
        out["allow_unsigned"] = list(self.settings.allow_unsigned)
        return out

    # -- lifecycle --------------------------------------------------------------------------
    def open(self) -> None:
        if self._key is not None:
            live = self.url.kind != "tlog"
            allow = self.settings.allow_unsigned
            self._signing = (
                SignatureCheck.live(self._key, allow) if live else SignatureCheck(self._key, allow)
            )
            if live:
                self._open_signing_state(self._key, self._signing)
        if self.url.kind == "tlog":
            try:
                self._tlog = TlogReader(self.url.device).records()
            except LogError as exc:
                raise DriverError(f"mavlink source {self.source!r}: {exc}") from exc
            self.link_state = "connected"
            return
        try:
            self._link = open_link(self.url, self.settings.baud)
        except DriverError as exc:
            raise DriverError(f"mavlink source {self.source!r}: {exc}") from exc
        self._last_rx = time.monotonic()

    def close(self) -> None:
        if self._link is not None:
            self._link.close()
        self._save_signing_state(force=True)

    # -- signing timestamps across restarts ---------------------------------------------------
    def _open_signing_state(self, key: SigningKey, check: SignatureCheck) -> None:
        path = self.settings.signing_state
        store = TimestampStore(
            Path(path).expanduser() if path else default_state_path(key, state_dir())
        )
        self._state = store
        try:
            data = store.load()
            dropped = check.restore(data, time.time_ns()) if data is not None else 0
        except ValueError as exc:
            self._state_note(f"signing state {store.path} ignored ({exc}); starting from the clock")
            return
        if data is not None:
            self.counters["signing_state_loaded"] = 1
        if dropped:
            self._state_note(
                f"signing state {store.path}: {dropped} stream timestamp(s) more than "
                f"{MAX_AHEAD_S:g} s ahead of the clock ignored"
            )

    def _save_signing_state(self, *, force: bool = False) -> None:
        store, check = self._state, self._signing
        if store is None or check is None or not check.changed:
            return
        now = time.monotonic()
        if not force and now < self._next_state_save:
            return
        self._next_state_save = now + _STATE_SAVE_PERIOD_S
        try:
            store.save(check)
        except OSError as exc:
            self.counters["signing_state_errors"] += 1
            self._state_note(f"cannot write signing state {store.path}: {exc.strerror or exc}")

    def _state_note(self, text: str) -> None:
        if text not in self._state_events:
            self._state_events.append(text)

    # -- reading ----------------------------------------------------------------------------
    def poll(self) -> list[Sample] | None:
        if self._tlog is not None or self.url.kind == "tlog":
            return self._poll_tlog()
        link = self._link
        if link is None:
            return []
        now = time.monotonic()
        if self.link_state == "lost" and self._needs_reopen:
            if now < self._next_reconnect:
                time.sleep(min(self._next_reconnect - now, _READ_WAIT_S))
                return []
            self._next_reconnect = now + RECONNECT_PERIOD_S
            try:
                link.reconnect()
            except DriverError as exc:
                self.last_error = f"link lost; reconnecting: {exc}"
                return []
            self.counters["reconnects"] += 1
            self.link_state = "connected"
            self._last_rx = now
        try:
            chunks = link.read(_READ_WAIT_S)
        except LinkLostError as exc:
            self._lost(str(exc))
            self._consume_tail()
            return []
        out: list[Sample] = []
        if chunks:
            self._last_rx = time.monotonic()
            if self.link_state != "connected":
                if self.link_state == "lost" and not self._needs_reopen:
                    self.counters["reconnects"] += 1  # UDP: the stream came back
                self.link_state = "connected"
            for data, arrival_ns in chunks:
                self._consume(data, arrival_ns, out)
            self._save_signing_state()
        elif self.link_state == "connected" and now - self._last_rx > LINK_TIMEOUT_S:
            self._lost(f"no packet for {LINK_TIMEOUT_S:g} s")
        return out

    @property
    def _needs_reopen(self) -> bool:
        return self.url.kind in ("tcp", "serial")

    def _lost(self, why: str) -> None:
        if self.link_state != "lost":
            self.counters["link_lost"] += 1
            self._next_reconnect = time.monotonic() + RECONNECT_PERIOD_S
        self.link_state = "lost"
        self.last_error = f"link lost: {why}"

    def _consume_tail(self) -> None:
        for _msg, _packet, reason in self._framer.finish():
            self.reject(reason)

    def _consume(self, data: bytes, arrival_ns: int, out: list[Any]) -> None:
        """Decode, check and map one chunk; samples appended to ``out``."""
        signing, mapper = self._signing, self.mapper
        counters = self.counters
        for msg, packet, reason in self._framer.feed(data):
            if msg is None:
                self.reject(reason)
                continue
            counters["received"] += 1
            signed = False
            if signing is not None:
                header = msg._header
                refused = signing.check(
                    packet, msg._type, header.srcSystem, header.srcComponent, arrival_ns
                )
                if refused:
                    self.reject(refused)
                    mapper.reject(msg._type, refused, total=False)
                    continue
                signed = is_signed(packet)  # accepted and signed: its signature is valid
            mapped: list[Mapped] = mapper.map(msg, arrival_ns, signed=signed)
            if mapped:
                out.extend(mapped)

    def _poll_tlog(self) -> list[Sample] | None:
        """A tlog at its recorded pace; its times stand in for arrival times (as in replay)."""
        records = self._tlog
        if records is None:
            return None
        out: list[Sample] = []
        while len(out) < _TLOG_BATCH:
            if self._tlog_next is None:
                self._tlog_next = next(records, None)
                if self._tlog_next is None:
                    self._tlog = None
                    return out or None
            log_ns, data, reason = self._tlog_next
            wait_ns = self._pacer.due_in_ns(log_ns)
            if wait_ns > 0:
                if out:
                    return out
                self._pacer.sleep(min(wait_ns * 1e-9, _READ_WAIT_S))
                continue
            self._tlog_next = None
            if reason:
                self.reject(reason)
                continue
            self._consume(data, log_ns, out)
        return out

    # -- status -----------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        out = super().stats()
        m = self.mapper
        out["rejected"] = self.counters["rejected"] + m.counters["rejected"]
        reasons = dict(self.rejected_by_reason)  # copies first: the reader thread counts on
        for reason, n in dict(m.rejected_by_reason).items():
            reasons[reason] = reasons.get(reason, 0) + n
        if reasons:
            out["rejected_by_reason"] = reasons
        out["link"] = self.link_state
        out["url"] = str(self.url)
        out["signing"] = self._signing is not None
        if self._signing is not None:
            out.update({k: v for k, v in dict(self._signing.counters).items() if k != "future"})
        for key, value in m.stats().items():
            if key not in ("mapped", "rejected"):
                out[key] = value
        return out

    def take_events(self) -> list[str]:
        """The mapping's and timeline's notes raised since the last call (each once)."""
        mapper_events, time_events = self.mapper.events, self.mapper.time.events
        state_events = self._state_events
        signing_events = self._signing.events if self._signing is not None else []
        sent = self._events_sent
        new = [
            *mapper_events[sent[0] :],
            *(f"{self.source}: {e}" for e in time_events[sent[1] :]),
            *(f"{self.source}: {e}" for e in state_events[sent[2] :]),
            *(f"{self.source}: {e}" for e in signing_events[sent[3] :]),
        ]
        self._events_sent = (
            len(mapper_events),
            len(time_events),
            len(state_events),
            len(signing_events),
        )
        return new
