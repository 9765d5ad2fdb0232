"""DBC-defined frames ⇄ samples, through cantools (never hand-packed bytes).

The messages and signals come from a DBC file: the shipped ``navkf.dbc``
(:data:`NAVKF_DBC`) or the user's vehicle DBC, mapped by name in config
(``accel``, ``position``, ``stamp_signal``): no firmware change. Whatever
the DBC, a mapped message is checked in this order, each failure one
:class:`~navkf.errors.DecodeError` reason:

``wrong_dlc``
    payload length ≠ the DBC's message length;
``undecodable``
    cantools cannot decode it (e.g. a multiplexer value the DBC lacks);
``bad_checksum``
    the message has a signal named ``CHECKSUM``: it must equal navkf's
    CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the frame ID
    (2 bytes little-endian, 4 for an extended ID) and the payload with the
    checksum's bits zero. A vehicle DBC's own checksum uses its OEM's
    algorithm: name it otherwise and it is not checked;
``counter_repeated``
    the message has a signal named ``COUNTER`` (rolling, ``0..max``) and it
    did not advance: a frozen sender. A jump forward by ``n > 1`` is
    accepted and counts ``n - 1`` in ``lost_frames`` (modulo the counter's
    range: a gap longer than the range cannot be told apart);
``out_of_range`` / ``not_finite``
    a mapped signal outside the DBC's ``[min|max]`` (when given), a σ that
    is not positive, or a non-finite value (float signals);
``stamp_unresolved`` / ``bad_stamp``
    see below.

Frames with an ID the DBC does not map are ignored and counted
(``ignored.unknown_id``), as are frames of a multiplexed message whose page
has none of the mapped signals (``ignored.other_mux``).

Time: ``stamp_signal = ""`` stamps each sample with its receive time. Else
the signal (present in every mapped message, physical unit µs) is the
sensor's clock; it wraps every ``2**bits × factor`` µs and is unwrapped on
one clock per codec: the message(s) with the widest stamp set that clock
(each value placed nearest to the previous), and a narrower stamp (navkf.dbc's
24-bit aid time: the low bits of the same µs clock) is placed nearest to it —
right for aids less than half its wrap (8.4 s for navkf.dbc) old. A narrower
stamp's wrap must divide the widest one's (else the two clocks disagree after
a wrap: a config error). A narrower stamp seen before any widest one has no
clock to go on: ``stamp_unresolved``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from typing import Any, cast

import can
import cantools
from cantools.database import Database
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal

from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.drivers.can.codec import CodecOutput, FrameCodec
from navkf.drivers.can.options import CanOptions
from navkf.errors import ConfigError, DecodeError
from navkf.util.inputs import DBC, read_input

__all__ = [
    "CHECKSUM_SIGNAL",
    "COUNTER_SIGNAL",
    "NAVKF_DBC",
    "DbcCodec",
    "crc8_sae_j1850",
    "load_dbc",
]

NAVKF_DBC = "navkf.dbc"
"""The shipped DBC (package data of ``navkf.drivers.can``), used when ``dbc = ""``."""
COUNTER_SIGNAL = "COUNTER"
CHECKSUM_SIGNAL = "CHECKSUM"
_DEFAULT_STAMP_SIGNAL = "TIMESTAMP"  # what encode() fills when stamp_signal = "" (navkf.dbc)


@cache  # built on first use (not at import: mutation testing reaches it then)
def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF; ``b"123456789"`` → 0x4B)."""
    crc = 0xFF
    table = _crc8_table()
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


def load_dbc(path: str) -> Database:
    """The DBC at ``path`` ("" = the shipped navkf.dbc); :class:`ConfigError` if unreadable."""
    try:
        if not path:
            text = resources.files("navkf.drivers.can").joinpath(NAVKF_DBC).read_text("utf-8")
            db = cantools.database.load_string(text, database_format="dbc")
        else:
            # read here (bounded, a regular file), parsed by cantools
            text = read_input(path, DBC, where="dbc").decode("utf-8", "replace")
            db = cantools.database.load_string(text, database_format="dbc")
    except ConfigError:
        raise
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"dbc {path!r}: cannot read: {exc}") from exc
    except Exception as exc:  # cantools raises its own ParseError and others
        text = " ".join(str(exc).split())
        raise ConfigError(f"dbc {path!r}: not a valid DBC file: {text}") from exc
    if not isinstance(db, Database):
        raise ConfigError(f"dbc {path!r}: not a CAN database")
    return db


@dataclass(slots=True)
class _Mapped:
    """What one DBC message carries for us, resolved once at start."""

    message: DbcMessage
    accel: DbcSignal | None = None
    accel_factor: float = 1.0  # sign × scale_to_si
    position: DbcSignal | None = None
    std: DbcSignal | None = None
    position_factor: float = 1.0
    stamp: DbcSignal | None = None
    stamp_modulus_us: float = 0.0
    counter: DbcSignal | None = None
    counter_modulus: int = 0
    checksum: DbcSignal | None = None
    checksum_keep: int = 0  # AND mask (little-endian int of the payload): checksum bits zero
    counter_key: str = ""  # "messages.<NAME>"
    id_bytes: bytes = b""
    last_counter: int | None = None
    checks: list[tuple[str, float | None, float | None]] = field(default_factory=list)


def _modulus(signal: DbcSignal) -> float:
    """How far the signal's physical value goes before it wraps (unsigned integer signals)."""
    return float((1 << signal.length) * signal.scale)


class DbcCodec(FrameCodec):
    """Signals by name from a DBC (:mod:`module docstring <navkf.drivers.can.dbc_codec>`)."""

    protocol = "dbc"

    def __init__(self, options: CanOptions, source: str) -> None:
        super().__init__(options, source)
        where = f"sources.{source}"
        try:
            self.db = load_dbc(options.dbc)
        except ConfigError as exc:
            raise ConfigError([f"{where}.{p}" for p in exc.problems]) from exc
        problems: list[str] = []
        accel_msg = self._message(options.accel.message, f"{where}.accel.message", problems)
        pos_msg = self._message(options.position.message, f"{where}.position.message", problems)
        self._by_id: dict[int, _Mapped] = {}
        if accel_msg is not None:
            mapped = self._entry(accel_msg)
            mapped.accel = self._signal(
                accel_msg, options.accel.signal, f"{where}.accel.signal", problems
            )
            mapped.accel_factor = options.accel.sign * options.accel.scale_to_si
        if pos_msg is not None:
            mapped = self._entry(pos_msg)
            mapped.position = self._signal(
                pos_msg, options.position.signal, f"{where}.position.signal", problems
            )
            if options.position.std_signal:
                mapped.std = self._signal(
                    pos_msg, options.position.std_signal, f"{where}.position.std_signal", problems
                )
                if mapped.std is not None and not mapped.std.scale > 0:
                    problems.append(
                        f"{where}.position.std_signal: {pos_msg.name}.{mapped.std.name} has the "
                        f"scale {mapped.std.scale:g}: a σ must be positive"
                    )
            mapped.position_factor = options.position.scale_to_si
        for mapped in self._by_id.values():
            self._prepare(mapped, where, problems)
        if problems:
            raise ConfigError(problems)
        moduli = [m.stamp_modulus_us for m in self._by_id.values() if m.stamp is not None]
        self._widest_us = max(moduli, default=0.0)
        for mapped in self._by_id.values():
            modulus = mapped.stamp_modulus_us
            if mapped.stamp is not None and self._widest_us % modulus:
                problems.append(
                    f"{where}.stamp_signal: {mapped.message.name}.{mapped.stamp.name} wraps every "
                    f"{modulus:g} µs, which does not divide the widest stamp's {self._widest_us:g} "
                    "µs: after a wrap the two would disagree"
                )
        if problems:
            raise ConfigError(problems)
        self._clock_us: float | None = None
        self._tx_counters: dict[int, int] = {}  # encode's rolling counters, apart from decode's

    # -- set-up ------------------------------------------------------------------------------
    def _message(self, name: str, where: str, problems: list[str]) -> DbcMessage | None:
        try:
            message: DbcMessage = self.db.get_message_by_name(name)
        except KeyError:
            known = ", ".join(sorted(m.name for m in self.db.messages)[:20]) or "none"
            problems.append(f"{where}: no message {name!r} in the DBC (known: {known})")
            return None
        if message.is_container:
            problems.append(f"{where}: {name!r} is an AUTOSAR container message: not supported")
            return None
        return message

    @staticmethod
    def _signal(
        message: DbcMessage, name: str, where: str, problems: list[str]
    ) -> DbcSignal | None:
        try:
            signal: DbcSignal = message.get_signal_by_name(name)
        except KeyError:
            known = ", ".join(s.name for s in message.signals) or "none"
            problems.append(f"{where}: no signal {name!r} in {message.name} (known: {known})")
            return None
        return signal

    def _entry(self, message: DbcMessage) -> _Mapped:
        mapped = self._by_id.get(message.frame_id)
        if mapped is None:
            mapped = self._by_id[message.frame_id] = _Mapped(message)
        return mapped

    def _prepare(self, mapped: _Mapped, where: str, problems: list[str]) -> None:
        message = mapped.message
        names = {s.name: s for s in message.signals}
        stamp_name = self.options.stamp_signal
        if stamp_name:
            mapped.stamp = names.get(stamp_name)
            if mapped.stamp is None:
                problems.append(
                    f"{where}.stamp_signal: no signal {stamp_name!r} in {message.name} "
                    '(every mapped message needs it, or set stamp_signal = "")'
                )
            elif mapped.stamp.is_signed or mapped.stamp.is_float or mapped.stamp.offset:
                problems.append(
                    f"{where}.stamp_signal: {message.name}.{stamp_name} must be an unsigned "
                    "integer signal without offset (µs, wrapping)"
                )
            else:
                mapped.stamp_modulus_us = _modulus(mapped.stamp)
        mapped.counter_key = f"messages.{message.name}"
        mapped.counter = names.get(COUNTER_SIGNAL)
        if mapped.counter is not None:
            mapped.counter_modulus = 1 << mapped.counter.length
        mapped.checksum = names.get(CHECKSUM_SIGNAL)
        mapped.id_bytes = message.frame_id.to_bytes(4 if message.is_extended_frame else 2, "little")
        if mapped.checksum is not None:
            try:
                ones = self._encode(
                    message, {CHECKSUM_SIGNAL: (1 << mapped.checksum.length) - 1}, scaling=False
                )
            except Exception as exc:
                problems.append(f"{where}: cannot encode {message.name}: {exc}")
                return
            mapped.checksum_keep = int.from_bytes(bytes(0xFF ^ b for b in ones), "little")
        for signal in (mapped.accel, mapped.position, mapped.std):
            if signal is not None:
                mapped.checks.append((signal.name, signal.minimum, signal.maximum))

    @staticmethod
    def _encode(message: DbcMessage, values: dict[str, Any], *, scaling: bool = True) -> bytes:
        """cantools' encoding of ``values``, every other signal 0 (multiplexer pages too)."""
        full: dict[str, Any] = {s.name: 0 for s in message.signals}
        full.update(values)
        data: bytes = message.encode(full, scaling=scaling, padding=False, strict=False)
        return data

    # -- decode ------------------------------------------------------------------------------
    def decode_frame(self, msg: can.Message, arrival_ns: int) -> CodecOutput:
        mapped = self._by_id.get(msg.arbitration_id)
        if mapped is None or mapped.message.is_extended_frame != msg.is_extended_id:
            return self.ignore("unknown_id")
        message = mapped.message
        data = bytes(msg.data)
        if len(data) != message.length:
            raise DecodeError(
                f"{message.name}: {len(data)} bytes, the DBC says {message.length}",
                reason="wrong_dlc",
            )
        try:
            decoded = message.decode(data, decode_choices=False)
        except Exception as exc:  # cantools' DecodeError and friends
            raise DecodeError(f"{message.name}: {exc}", reason="undecodable") from exc
        values = cast(dict[str, Any], decoded)  # numbers: decode_choices=False, no containers
        if mapped.checksum is not None:
            masked = (int.from_bytes(data, "little") & mapped.checksum_keep).to_bytes(
                len(data), "little"
            )
            expected = crc8_sae_j1850(mapped.id_bytes + masked)
            if values.get(CHECKSUM_SIGNAL) != expected:
                raise DecodeError(f"{message.name}: bad checksum", reason="bad_checksum")
        if mapped.counter is not None and COUNTER_SIGNAL in values:
            self._count(mapped, int(values[COUNTER_SIGNAL]))
        self.counters[mapped.counter_key] += 1
        out: CodecOutput = []
        stamp_ns: int | None = None
        for name, low, high in mapped.checks:
            value = values.get(name)
            if value is None:
                continue  # another multiplexer page
            if not math.isfinite(value):
                raise DecodeError(f"{message.name}.{name}: {value}", reason="not_finite")
            if (low is not None and value < low) or (high is not None and value > high):
                raise DecodeError(
                    f"{message.name}.{name} = {value} outside [{low}, {high}]",
                    reason="out_of_range",
                )
        if mapped.accel is not None and (raw := values.get(mapped.accel.name)) is not None:
            stamp_ns = self._stamp_ns(mapped, values, arrival_ns)
            out.append(AccelSample(stamp_ns, mapped.accel_factor * raw, self.source))
        if mapped.position is not None and (pos := values.get(mapped.position.name)) is not None:
            if mapped.std is not None:
                std = values.get(mapped.std.name)
                if std is None:
                    raise DecodeError(
                        f"{message.name}: {mapped.std.name} is not in this multiplexer page",
                        reason="undecodable",
                    )
                if not std > 0:  # a signed σ signal, or 0 (an aid taken as exact)
                    raise DecodeError(
                        f"{message.name}.{mapped.std.name} = {std}: a σ must be positive",
                        reason="out_of_range",
                    )
                std_m = abs(mapped.position_factor) * std
            else:
                std_m = self.options.position_std_m
            if stamp_ns is None:
                stamp_ns = self._stamp_ns(mapped, values, arrival_ns)
            out.append(PositionFix(stamp_ns, mapped.position_factor * pos, std_m, self.source))
        if not out:
            return self.ignore("other_mux")
        return out

    def _count(self, mapped: _Mapped, counter: int) -> None:
        last = mapped.last_counter
        if last is not None:
            step = (counter - last) % mapped.counter_modulus
            if step == 0:
                raise DecodeError(
                    f"{mapped.message.name}: counter {counter} repeated", reason="counter_repeated"
                )
            if step > 1:
                self.counters["lost_frames"] += step - 1
                self.missed = step - 1
        mapped.last_counter = counter

    def _stamp_ns(self, mapped: _Mapped, values: dict[str, Any], arrival_ns: int) -> int:
        stamp = mapped.stamp
        if stamp is None:
            return arrival_ns
        value = values.get(stamp.name)
        if value is None:
            raise DecodeError(
                f"{mapped.message.name}: {stamp.name} is not in this multiplexer page",
                reason="undecodable",
            )
        modulus = mapped.stamp_modulus_us
        widest = modulus >= self._widest_us
        clock = self._clock_us
        if clock is None:
            if not widest:
                raise DecodeError(
                    f"{mapped.message.name}: a {stamp.length}-bit stamp before any frame with "
                    "the full sensor clock",
                    reason="stamp_unresolved",
                )
            t_us = float(value)
        else:
            t_us = value + modulus * round((clock - value) / modulus)
        if t_us < 0:
            raise DecodeError(f"{mapped.message.name}: stamp before 0", reason="bad_stamp")
        if widest:
            self._clock_us = t_us
        return round(t_us * 1000)

    # -- encode (emulator) ---------------------------------------------------------------------
    def encode(self, sample: AccelSample | PositionFix | Truth) -> list[can.Message]:
        """The mapped message for ``sample``; ``[]`` for truth (no frame carries it).

        :class:`DecodeError` (reason ``out_of_range``) for a value the DBC cannot carry.
        """
        if isinstance(sample, AccelSample):
            mapped = self._by_id[self.db.get_message_by_name(self.options.accel.message).frame_id]
            assert mapped.accel is not None
            values = {mapped.accel.name: sample.accel_mps2 / mapped.accel_factor}
        elif isinstance(sample, PositionFix):
            mapped = self._by_id[
                self.db.get_message_by_name(self.options.position.message).frame_id
            ]
            assert mapped.position is not None
            values = {mapped.position.name: sample.position_m / mapped.position_factor}
            if mapped.std is not None:
                values[mapped.std.name] = sample.std_m / abs(mapped.position_factor)
        else:
            return []
        message = mapped.message
        for name, low, high in mapped.checks:
            value = values.get(name)
            if value is not None and (
                not math.isfinite(value)
                or (low is not None and value < low)
                or (high is not None and value > high)
            ):
                raise DecodeError(
                    f"{message.name}.{name} = {value} cannot be sent: outside [{low}, {high}]",
                    reason="out_of_range",
                )
        for signal in (mapped.accel, mapped.position):
            if signal is not None and signal.name in values:
                self._select_page(message, signal, values)
        stamp = mapped.stamp or _find(message, _DEFAULT_STAMP_SIGNAL)
        if stamp is not None:
            stamp_us = sample.stamp_ns // 1000
            values[stamp.name] = stamp_us % _modulus(stamp) // stamp.scale * stamp.scale
        if mapped.counter is not None:
            counter = self._tx_counters.get(message.frame_id, -1) + 1
            self._tx_counters[message.frame_id] = counter % mapped.counter_modulus
            values[COUNTER_SIGNAL] = counter % mapped.counter_modulus
        data = self._encode(message, values)
        if mapped.checksum is not None:
            values[CHECKSUM_SIGNAL] = crc8_sae_j1850(mapped.id_bytes + data)
            data = self._encode(message, values)
        return [
            can.Message(
                arbitration_id=message.frame_id,
                is_extended_id=message.is_extended_frame,
                data=data,
                timestamp=sample.stamp_ns * 1e-9,
            )
        ]

    @staticmethod
    def _select_page(message: DbcMessage, signal: DbcSignal, values: dict[str, Any]) -> None:
        """Set the multiplexer that selects ``signal``'s page (nested multiplexers too)."""
        while signal.multiplexer_signal is not None and signal.multiplexer_ids:
            values[signal.multiplexer_signal] = signal.multiplexer_ids[0]
            signal = message.get_signal_by_name(signal.multiplexer_signal)


def _find(message: DbcMessage, name: str) -> DbcSignal | None:
    for signal in message.signals:
        if signal.name == name:
            return signal
    return None
