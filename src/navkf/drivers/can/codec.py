"""CAN frames ⇄ samples: the one interface every CAN protocol implements.

A :class:`FrameCodec` turns one received ``can.Message`` into zero or more
samples (:meth:`FrameCodec.decode`) and, for the emulator, a sample into the
frames a sensor would send (:meth:`FrameCodec.encode`). The live driver, the
CAN log importer and the emulator all go through the same codec, so a bus, a
candump file and ``navkf sim --to can:...`` mean the same thing.

Contract of :meth:`FrameCodec.decode`:

* ``[]``: nothing to map. Either the frame is not for us (another ID, another
  node): the codec counts it with :meth:`FrameCodec.ignore` (``ignored`` and
  ``ignored.<kind>``, e.g. ``ignored.id_0x123``); or it is a part of something
  not yet complete (a frame of a multi-frame transfer), counted as the
  protocol sees fit;
* a list of samples: the frame mapped (the caller counts the samples);
* :class:`~navkf.errors.DecodeError`: a frame that is ours but bad (wrong
  DLC, bad checksum, value out of range, error frame...). ``reason`` is the
  short counter name; the CALLER counts it (``Driver.reject`` /
  ``LogImporter.reject``, both keyed by ``exc.reason``), so each bad frame is
  counted once, in one place.

``counters`` holds what only the codec knows: ``ignored``, ``lost_frames``
(rolling-counter or transfer-id gaps: frames the sender sent that never
arrived), ``messages.<NAME>`` per decoded message type; the driver shows
them in ``status.sources`` beside its own counters.

Receive-time stamps (``stamp_signal = ""``): the samples' stamps are the
receive times given as ``arrival_ns`` passed through an
:class:`~navkf.drivers.dejitter.ArrivalClock` per sample kind (accelerometer,
aid), so frames delivered in bursts keep their sensor's rhythm; the same for a
live bus and a CAN log. ``receive_lateness_ms`` in ``counters``: how late the
latest-delivered frame was (0 for a bus that delivers on time).

Found by ``protocol`` in :data:`CODECS` (``name → (module, class)``), imported
on first use like the drivers.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable

import can

from navkf.core.samples import AccelSample, PositionFix, Truth, VelocityFix
from navkf.drivers.can.options import CanOptions
from navkf.drivers.dejitter import ArrivalClock
from navkf.drivers.registry import lazy_class
from navkf.errors import ConfigError, DecodeError

__all__ = ["CODECS", "CodecOutput", "FrameCodec", "codec_class", "make_codec"]

CodecOutput = list[AccelSample | PositionFix | VelocityFix]

#: ``protocol`` → (module, class)
CODECS: dict[str, tuple[str, str]] = {
    "dbc": ("navkf.drivers.can.dbc_codec", "DbcCodec"),
    "dronecan": ("navkf.drivers.can.dronecan_codec", "DronecanCodec"),
}


class FrameCodec(ABC):
    """One protocol's frames ⇄ samples for one source.

    ``source`` names the samples (``AccelSample.source``). Construction
    validates what the options name (a DBC file, its messages and signals):
    :class:`ConfigError` with every problem.
    """

    protocol: str = ""

    def __init__(self, options: CanOptions, source: str) -> None:
        self.options = options
        self.source = source
        self.counters: Counter[str] = Counter()
        """``ignored`` (+ ``ignored.<kind>``), ``lost_frames``, ``messages.<NAME>``..."""
        self.events: list[str] = []
        """Notes a user must see once (a level assumption, a counter resync...)."""
        self.receive_stamps = not options.stamp_signal
        """The samples are stamped with receive times (de-jittered, see the module doc)."""
        self.missed = 0
        """Set by :meth:`decode_frame`: the frames of this message the sender sent before it
        that never arrived (a rolling-counter or transfer-id gap), for the receive clock."""
        self._accel_clock = ArrivalClock()
        self._aid_clock = ArrivalClock()
        self._rejected: list[str] = []

    def decode(self, msg: can.Message, arrival_ns: int) -> CodecOutput:
        """Samples from one received frame (see the module docstring for the contract).

        ``arrival_ns`` is the receive time (wall clock, ns) used as the stamp
        when the protocol or configuration gives no sensor time. Error frames
        (``DecodeError`` reason ``error_frame``) and remote frames (ignored,
        kind ``remote``) are screened here, the same for every protocol; the
        rest goes to :meth:`decode_frame`.
        """
        if msg.is_error_frame:
            raise DecodeError(
                f"error frame (flags 0x{msg.arbitration_id:08x})", reason="error_frame"
            )
        if msg.is_remote_frame:
            return self.ignore("remote")
        self.missed = 0
        out = self.decode_frame(msg, arrival_ns)
        if out and self.receive_stamps:
            for i, sample in enumerate(out):
                clock = self._accel_clock if type(sample) is AccelSample else self._aid_clock
                out[i] = sample._replace(stamp_ns=clock.stamp(sample.stamp_ns, self.missed))
            lateness_ns = max(self._accel_clock.max_lateness_ns, self._aid_clock.max_lateness_ns)
            self.counters["receive_lateness_ms"] = lateness_ns // 1_000_000
        return out

    @abstractmethod
    def decode_frame(self, msg: can.Message, arrival_ns: int) -> CodecOutput:
        """:meth:`decode` of a data frame: the protocol's part (same contract)."""

    @abstractmethod
    def encode(self, sample: AccelSample | PositionFix | Truth) -> list[can.Message]:
        """The frames a sensor would send for ``sample`` ([] for what the protocol lacks)."""

    def ignore(self, kind: str) -> CodecOutput:
        """Count one frame that is not for us; returns ``[]`` for ``return self.ignore(...)``."""
        self.counters["ignored"] += 1
        self.counters[f"ignored.{kind}"] += 1
        return []

    def decode_counted(
        self, msg: can.Message, arrival_ns: int, reject: Callable[[str], None]
    ) -> CodecOutput:
        """:meth:`decode`, every rejection of the frame handed to ``reject``: the one it
        raised, or those counted beside its samples (the driver's and the log importer's loop)."""
        try:
            out = self.decode(msg, arrival_ns)
        except DecodeError as exc:
            reject(exc.reason)
            out = []
        if self._rejected:  # rare (a truncated transfer): no new list per frame otherwise
            for reason in self.take_rejections():
                reject(reason)
        return out

    def reject_beside(self, reason: str) -> None:
        """Count a rejection of a frame that also gave samples (one frame that ended an old
        transfer and was a whole new one); :meth:`take_rejections` hands it to the driver."""
        self._rejected.append(reason)

    def take_rejections(self) -> list[str]:
        """The rejections since the last call that :meth:`decode` could not raise."""
        rejected, self._rejected = self._rejected, []
        return rejected

    def take_events(self) -> list[str]:
        """The events since the last call (the driver moves them to its status)."""
        events, self.events = self.events, []
        return events


def codec_class(protocol: str) -> type[FrameCodec]:
    if protocol not in CODECS:
        known = ", ".join(sorted(CODECS))
        raise ConfigError(f"unknown CAN protocol {protocol!r} (known: {known})")
    cls: type[FrameCodec] = lazy_class(CODECS, protocol, FrameCodec)
    return cls


def make_codec(options: CanOptions, source: str) -> FrameCodec:
    """The codec of ``options.protocol`` for ``source``."""
    return codec_class(options.protocol)(options, source)
