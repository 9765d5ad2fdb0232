"""The live CAN source (driver ``"can"``): a python-can bus, a frame codec, bus health.

``open()`` makes the ``can.Bus`` of ``interface``/``channel``/``bitrate``/
``options`` (any python-can interface) and must succeed: a bus that cannot be
opened at start is a one-line error, like a log folder that cannot be
created. After that the source survives the bus:

* **error frames** (SocketCAN delivers them; python-can's ``is_error_frame``)
  are rejected as ``error_frame``; their class bits are read for bus health:
  ``bus_off`` (counted, ``bus_state = "bus_off"``), controller error-passive
  and warning levels (``bus_state = "error_passive"`` / ``"error_warning"``),
  ``restarted`` / back to error-active (``"active"``);
* **interface loss** (an ``OSError``/``CanOperationError`` from ``recv``: an
  unplugged adapter, ``ip link set vcan0 down``): counted as ``link_lost``,
  the bus is shut down and reopened with exponential backoff (0.1 s doubling
  to 5 s; ``reconnects`` counts the successes, ``bus_state = "lost"``
  meanwhile, ``last_error`` says why);
* **a line the adapter's protocol cannot parse** (slcan's ASCII on a noisy
  serial link, a byte that is not ASCII) is rejected as ``malformed``; the
  link goes on.

Counters in ``status.sources.<name>``: the base ``received`` (frames read),
``decoded`` (samples), ``rejected`` + ``rejected_by_reason``, ``dropped``,
``errors``; here ``link_lost``, ``reconnects``, ``bus_off``, ``bus_state``,
``stamp_source`` and the codec's ``ignored`` / ``lost_frames`` /
``messages.<NAME>``.

Receive time (the stamp when ``stamp_signal = ""``, and what the codec gets
as ``arrival_ns``): the interface's frame timestamp when it is wall-clock time
(SocketCAN's kernel stamp, slcan's and virtual's read time; within
:data:`MAX_TIMESTAMP_SKEW_S` of ``time.time``), else the time navkf read the
frame (adapters that stamp with their own uptime).
"""

from __future__ import annotations

import dataclasses
import errno
import logging
import math
import threading
import time
from collections.abc import Iterable
from typing import Any, ClassVar

import can

from navkf.core.samples import Sample
from navkf.drivers.base import Driver
from navkf.drivers.can.codec import FrameCodec, make_codec
from navkf.drivers.can.options import CanOptions, parse_can_options
from navkf.errors import DriverError

__all__ = ["MAX_TIMESTAMP_SKEW_S", "CanDriver", "classify_error_frame", "open_bus"]

log = logging.getLogger("navkf.drivers.can")

MAX_TIMESTAMP_SKEW_S = 10.0
"""A frame timestamp further than this from the wall clock is not wall-clock time."""
RECV_TIMEOUT_S = 0.05  # poll() blocks at most this long, so stop() is prompt
BATCH = 512  # frames per poll() at most (then the loop hands samples to the bus)
BACKOFF_FIRST_S = 0.1
BACKOFF_MAX_S = 5.0

# linux/can/error.h: error class bits in the ID of an error frame, details in data[1]
_CAN_ERR_CRTL = 0x00000004
_CAN_ERR_BUSOFF = 0x00000040
_CAN_ERR_RESTARTED = 0x00000100
_CRTL_RX_WARNING, _CRTL_TX_WARNING = 0x04, 0x08
_CRTL_RX_PASSIVE, _CRTL_TX_PASSIVE = 0x10, 0x20
_CRTL_ACTIVE = 0x40


def classify_error_frame(msg: can.Message) -> str | None:
    """The bus state an error frame announces (SocketCAN's encoding), or None."""
    flags = msg.arbitration_id
    if flags & _CAN_ERR_BUSOFF:
        return "bus_off"
    if flags & _CAN_ERR_RESTARTED:
        return "active"
    if flags & _CAN_ERR_CRTL and len(msg.data) > 1:
        detail = msg.data[1]
        if detail & (_CRTL_RX_PASSIVE | _CRTL_TX_PASSIVE):
            return "error_passive"
        if detail & (_CRTL_RX_WARNING | _CRTL_TX_WARNING):
            return "error_warning"
        if detail & _CRTL_ACTIVE:
            return "active"
    return None


def open_bus(interface: str, channel: str, bitrate: int, options: dict[str, Any]) -> can.BusABC:
    """``can.Bus`` with navkf's error handling: :class:`DriverError`, one line, on failure."""
    kwargs = dict(options)
    if bitrate:
        kwargs["bitrate"] = bitrate
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except (can.CanError, OSError, ValueError, TypeError, ImportError, AttributeError) as exc:
        # TypeError: an `options` key the interface does not take; ImportError: its
        # vendor library is missing; OSError: no such device / no AF_CAN in this kernel
        text = " ".join(str(exc).split()) or type(exc).__name__
        if isinstance(exc, OSError) and exc.errno == errno.EAFNOSUPPORT:
            text += " (this kernel has no SocketCAN: AF_CAN is missing)"
        raise DriverError(f"CAN bus {interface}:{channel}: cannot open: {text}") from exc


def _drop_slcan_line(bus: can.BusABC) -> bool:
    """Forget the line python-can's slcan reader could not decode; False if not that reader.

    python-can 4.6's ``SlcanBus._read`` decodes its line buffer before clearing it, so
    one non-ASCII byte (noise on a UART) would fail every later read; clearing the
    buffer costs that one line only (the alternative, reopening the port, loses more).
    """
    buffer = getattr(bus, "_buffer", None)
    if not isinstance(buffer, bytearray):
        return False
    buffer.clear()
    return True


class CanDriver(Driver):
    """A CAN bus as a sample source; options are the fields of :class:`CanOptions`."""

    name: ClassVar[str] = "can"
    idle_sleep_s: ClassVar[float] = 0.0  # poll() blocks in recv itself

    def __init__(self, *, source: str | None = None, **options: Any) -> None:
        super().__init__(source=source)
        self.can_options: CanOptions = parse_can_options(options, self.source)
        self.codec: FrameCodec = make_codec(self.can_options, self.source)
        self.bus_state = "closed"
        self._events: list[str] = []
        self._events_lock = threading.Lock()  # appended by the reader, taken by the status
        self._can: can.BusABC | None = None
        self._next_attempt = 0.0
        self._backoff_s = BACKOFF_FIRST_S
        self._reopened_at = -math.inf

    def effective_options(self) -> dict[str, Any]:
        """Every option with its value (defaults included)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(CanOptions):
            value = getattr(self.can_options, f.name)
            if dataclasses.is_dataclass(value) and not isinstance(value, type):
                value = dataclasses.asdict(value)
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    # -- bus ---------------------------------------------------------------------------------
    def _open_bus(self) -> can.BusABC:
        o = self.can_options
        return open_bus(o.interface, o.channel, o.bitrate, o.options)

    def open(self) -> None:
        self._can = self._open_bus()
        self.bus_state = "active"

    def close(self) -> None:
        bus, self._can = self._can, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # closing a lost adapter may fail too: nothing to do
                log.debug("source %s: closing the bus: %s", self.source, exc)
        self.bus_state = "closed"

    def _lose(self, exc: BaseException) -> None:
        """The interface went away: close it and schedule a reopen."""
        text = " ".join(str(exc).split()) or type(exc).__name__
        self.counters["link_lost"] += 1
        self.last_error = (
            f"CAN bus {self.can_options.interface}:{self.can_options.channel} lost: {text}"
        )
        self._event(f"source {self.source}: {self.last_error}; reconnecting")
        log.warning("%s", self.last_error)
        self.close()
        self.bus_state = "lost"
        now = time.monotonic()
        # lost again soon after a reopen (a bus that opens but does not read: a link that
        # is down): keep backing off instead of retrying at 10 Hz
        recent = now - self._reopened_at < BACKOFF_MAX_S
        self._backoff_s = min(self._backoff_s * 2, BACKOFF_MAX_S) if recent else BACKOFF_FIRST_S
        self._next_attempt = now + self._backoff_s

    def _reconnect(self) -> None:
        wait = self._next_attempt - time.monotonic()
        if wait > 0:
            time.sleep(min(wait, RECV_TIMEOUT_S))
            return
        try:
            self._can = self._open_bus()
        except DriverError as exc:
            self.last_error = str(exc)
            self._backoff_s = min(self._backoff_s * 2, BACKOFF_MAX_S)
            self._next_attempt = time.monotonic() + self._backoff_s
            return
        self.counters["reconnects"] += 1
        self._reopened_at = time.monotonic()
        self.bus_state = "active"
        self._event(f"source {self.source}: CAN bus reopened")
        log.info("source %s: CAN bus reopened", self.source)

    # -- reading -------------------------------------------------------------------------------
    def poll(self) -> Iterable[Sample] | None:
        if self._can is None:
            if self.stopping:
                return []
            self._reconnect()
            return []
        out: list[Sample] = []
        timeout = RECV_TIMEOUT_S
        wall_s = 0.0  # the skew check's wall clock: once per poll, not per frame (a syscall)
        for _ in range(BATCH):
            try:
                msg = self._can.recv(timeout)
            except (ValueError, IndexError):
                # the adapter's line protocol (slcan ASCII) could not be parsed: one bad line
                self.counters["received"] += 1
                self.reject("malformed")
                timeout = 0.0
                continue
            except (can.CanError, OSError) as exc:
                if isinstance(exc.__cause__, UnicodeDecodeError) and _drop_slcan_line(self._can):
                    self.counters["received"] += 1
                    self.reject("malformed")  # a non-ASCII byte on the serial line
                    timeout = 0.0
                    continue
                self._lose(exc)
                break
            if msg is None:
                break
            timeout = 0.0  # drain what is queued, do not wait again
            self.counters["received"] += 1
            if not wall_s:
                wall_s = time.time()
            arrival_ns = self._arrival_ns(msg, wall_s)
            if msg.is_error_frame:
                self._bus_health(msg)
            out.extend(self.codec.decode_counted(msg, arrival_ns, self.reject))
        for event in self.codec.take_events():
            self._event(event)
        return out

    @staticmethod
    def _arrival_ns(msg: can.Message, wall_s: float) -> int:
        stamp = msg.timestamp
        if stamp and abs(stamp - wall_s) < MAX_TIMESTAMP_SKEW_S:
            return round(stamp * 1e9)
        return time.time_ns()  # not wall-clock time: when navkf read it

    def _bus_health(self, msg: can.Message) -> None:
        state = classify_error_frame(msg)
        if state is None or state == self.bus_state:
            return
        if state == "bus_off":
            self.counters["bus_off"] += 1
        self._event(f"source {self.source}: CAN bus {self.bus_state} → {state}")
        self.bus_state = state

    def _event(self, text: str) -> None:
        with self._events_lock:
            self._events.append(text)

    def take_events(self) -> list[str]:
        """Events since the last call (link lost, reopened, bus state changes, codec notes)."""
        with self._events_lock:
            events, self._events = self._events, []
        return events

    def stats(self) -> dict[str, Any]:
        out = super().stats()
        out["bus_state"] = self.bus_state
        out["stamp_source"] = self.can_options.stamp_signal or "receive_time"
        for key, value in self.codec.counters.items():
            out[key] = value
        return out
