"""Ground-station telemetry logs (``.tlog``) as sample streams.

A tlog (MAVProxy, Mission Planner, QGroundControl) is the raw MAVLink stream as
the ground station received it, each packet preceded by its arrival time:
8 bytes, big-endian µs since 1970. :class:`TlogReader` splits it into
``(log_time_ns, packet)`` records, resynchronising after damage (a record whose
time is not within :data:`MAX_GAP_S` of the previous one, or whose packet does
not start with a MAVLink start byte, begins a ``garbage`` run that ends at the
next plausible record; a record whose time alone jumps off the timeline that the next
record rejoins — one damaged timestamp — keeps its packet with the previous time,
counted as ``repaired_times``); :class:`TlogImporter` decodes the packets with the live
driver's :class:`~navkf.drivers.mavlink.framing.Framer` and maps them with its
:class:`~navkf.drivers.mavlink.mapper.MavlinkMapper`, the tlog's times standing in
for arrival times. Sensor time comes from the messages, so replaying a tlog twice
gives identical samples (nothing reads a clock).

Raw messages go on one channel, :data:`RAW_TOPIC` (``/mavlink/raw``), one JSON
object per packet (schema :data:`RAW_SCHEMA`): ``name``, ``id``,
``system_id``, ``component_id``, ``seq``, ``signed``, the decoded ``fields``
(non-finite numbers as ``null``), and ``packet``, the packet's bytes in hex —
damaged packets too (``name`` ``"BAD_DATA"`` with the ``reason``), so a
converted log loses nothing. Log times that go back (a ground station's clock
step) are held at the last one, so records stay in log-time order.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

from navkf.config.filter import low_rate_table
from navkf.config.tables import build
from navkf.core.samples import AccelSample
from navkf.drivers.importer import ImportRecord, LogImporter, RawRecord, RawTopic
from navkf.drivers.mavlink.framing import Framer
from navkf.drivers.mavlink.mapper import MavlinkMapper
from navkf.drivers.mavlink.options import MavlinkOptions
from navkf.drivers.mavlink.signing import SignatureCheck, is_signed, load_key
from navkf.errors import ConfigError, LogError
from navkf.util.inputs import TLOG, read_input

__all__ = [
    "MAX_GAP_S",
    "RAW_SCHEMA",
    "RAW_TOPIC",
    "TlogImporter",
    "TlogReader",
    "raw_json",
]

RAW_TOPIC = "/mavlink/raw"
RAW_SCHEMA_NAME = "navkf.mavlink.Raw"
RAW_SCHEMA: dict[str, Any] = {
    "title": RAW_SCHEMA_NAME,
    "description": "One MAVLink packet as received: decoded fields and the packet's bytes (hex).",
    "type": "object",
    "properties": {
        "name": {"type": "string", "description": "message name, or BAD_DATA"},
        "id": {"type": ["integer", "null"]},
        "system_id": {"type": ["integer", "null"]},
        "component_id": {"type": ["integer", "null"]},
        "seq": {"type": ["integer", "null"]},
        "signed": {"type": "boolean"},
        "reason": {"type": "string", "description": "why a BAD_DATA packet was rejected"},
        "fields": {"type": "object"},
        "packet": {"type": "string", "description": "the packet's bytes, hex"},
    },
    "required": ["name", "packet"],
}
MAX_GAP_S = 3 * 24 * 3600.0
"""Consecutive tlog times further apart than this mean a damaged record (as pymavlink)."""
OUTLIER_S = 60.0
"""A record whose time leaves the timeline by more than this while the next record's stays
on it has a damaged time (a flipped byte): it gets the previous time, its packet is kept."""
_MIN_UNIX_US = 946_684_800 * 10**6  # 2000-01-01
_MAX_UNIX_US = 4_102_444_800 * 10**6  # 2100-01-01


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list):
        return [_clean(v) for v in value]
    if isinstance(value, bytes | bytearray):
        return value.decode("latin-1")
    return value


def raw_json(msg: Any, packet: bytes, reason: str = "") -> bytes:
    """The :data:`RAW_TOPIC` JSON of one packet (``msg`` None for a rejected one)."""
    if msg is None:
        doc: dict[str, Any] = {
            "name": "BAD_DATA",
            "reason": reason,
            "signed": False,
            "packet": bytes(packet).hex(),
        }
    else:
        header = msg._header
        doc = {
            "name": msg._type,
            "id": header.msgId,
            "system_id": header.srcSystem,
            "component_id": header.srcComponent,
            "seq": header.seq,
            "signed": bool(header.incompat_flags & 1),
            "fields": {name: _clean(getattr(msg, name)) for name in msg._fieldnames},
            "packet": bytes(packet).hex(),
        }
        if reason:
            doc["reason"] = reason
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()


def _packet_length(buf: bytes, i: int) -> int:
    """Length of the packet starting at ``buf[i]`` (a start byte), 0 if its header is cut."""
    n = len(buf) - i
    if buf[i] == 0xFD:
        return 0 if n < 3 else 12 + buf[i + 1] + (13 if buf[i + 2] & 1 else 0)
    return 0 if n < 2 else 8 + buf[i + 1]


class TlogReader:
    """``(log_time_ns, bytes, reason)`` records of a tlog; reason ``""`` for a packet."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._data = read_input(self.path, TLOG, error=LogError)
        self.repaired_times = 0
        """Records whose damaged time was replaced by the previous one (see :data:`OUTLIER_S`)."""

    def _damaged_time(self, i: int, t_us: int, last_us: int | None, end: int) -> bool:
        """Record ``i`` (time ``t_us``, next record at ``end``) jumps off a timeline it rejoins."""
        if last_us is None or abs(t_us - last_us) <= OUTLIER_S * 1e6:
            return False
        buf = self._data
        if not self._plausible(end, last_us):
            return False
        next_us = int.from_bytes(buf[end : end + 8], "big")
        return abs(next_us - last_us) <= OUTLIER_S * 1e6

    def _plausible(self, i: int, last_us: int | None) -> bool:
        buf = self._data
        if i + 9 > len(buf) or buf[i + 8] not in (0xFD, 0xFE):
            return False
        t_us = int.from_bytes(buf[i : i + 8], "big")
        if last_us is None:
            return _MIN_UNIX_US <= t_us <= _MAX_UNIX_US
        return abs(t_us - last_us) <= MAX_GAP_S * 1e6

    def records(self) -> Iterator[tuple[int, bytes, str]]:
        buf = self._data
        n = len(buf)
        i = 0
        last_us: int | None = None
        out_ns = 0
        while i < n:
            if not self._plausible(i, last_us):
                j = i + 1
                while j < n and not self._plausible(j, last_us):
                    j += 1
                yield out_ns, buf[i:j], "garbage" if j < n or n - i >= 8 else "truncated"
                i = j
                continue
            t_us = int.from_bytes(buf[i : i + 8], "big")
            start = i + 8
            length = _packet_length(buf, start)
            if length == 0 or start + length > n:
                yield out_ns, buf[start:], "truncated"
                return
            if self._damaged_time(i, t_us, last_us, start + length):
                assert last_us is not None
                t_us = last_us
                self.repaired_times += 1
            last_us = t_us
            out_ns = max(out_ns, t_us * 1000)
            yield out_ns, buf[start : start + length], ""
            i = start + length


class TlogImporter(LogImporter):
    """A ``.tlog`` through the ``mavlink`` driver's mapping; options as its ``[sources]`` table.

    ``url`` is replaced by the file; ``baud`` is ignored. With ``signing_key``
    the packets are checked as on a live link (the first stream may start at any
    time: a log has no "now").
    """

    driver: ClassVar[str] = "mavlink"

    def __init__(self, path: str | os.PathLike[str], *, source: str = "", **options: Any) -> None:
        super().__init__(path, source=source, **options)
        where = f"sources.{self.source}"
        table = {k: v for k, v in options.items() if k not in ("url", "baud")}
        problems: list[str] = []
        settings = build(MavlinkOptions, {**table, "url": str(path)}, where, problems)
        if problems or settings is None:
            raise ConfigError(problems or [f"{where}: invalid options"])
        self.settings = settings
        self._signing = (
            SignatureCheck(load_key(settings.signing_key), settings.allow_unsigned)
            if settings.signing_key
            else None
        )
        self.mapper = MavlinkMapper(settings, self.source)
        self._reader = TlogReader(path)
        self._span: dict[str, list[int]] = {}  # type → [first, last, count] log times
        self._log_span_ns = (0, 0)
        self._versions: Counter[int] = Counter()

    @property
    def raw_topics(self) -> tuple[RawTopic, ...]:
        schema = json.dumps(RAW_SCHEMA).encode()
        return (RawTopic(RAW_TOPIC, RAW_SCHEMA_NAME, schema, "jsonschema"),)

    def records(self) -> Iterator[ImportRecord]:
        framer = Framer(datagram=True)  # one packet per record
        mapper, signing = self.mapper, self._signing
        counters, span = self.counters, self._span
        first_ns: int | None = None
        log_ns = 0
        for log_ns, data, reason in self._reader.records():
            if first_ns is None and not reason:  # leading damage has no time (0)
                first_ns = log_ns
            if reason:
                self.reject(reason)
                yield log_ns, RawRecord(RAW_TOPIC, raw_json(None, data, reason))
                continue
            for msg, packet, why in framer.feed(data):
                if msg is None:
                    self.reject(why)
                    yield log_ns, RawRecord(RAW_TOPIC, raw_json(None, packet, why))
                    continue
                counters["received"] += 1
                self._versions[2 if packet[0] == 0xFD else 1] += 1
                name = msg._type
                header = msg._header
                if signing is not None:
                    refused = signing.check(
                        packet, name, header.srcSystem, header.srcComponent, log_ns
                    )
                    if refused:
                        self.reject(refused)
                        mapper.reject(name, refused, total=False)
                        yield log_ns, RawRecord(RAW_TOPIC, raw_json(msg, packet, refused))
                        continue
                yield log_ns, RawRecord(RAW_TOPIC, raw_json(msg, packet))
                signed = signing is not None and is_signed(packet)
                for sample in mapper.map(msg, log_ns, signed=signed):
                    kind = "accel" if type(sample) is AccelSample else "position"
                    entry = span.get(kind)
                    if entry is None:
                        span[kind] = [log_ns, log_ns, 1]
                    else:
                        entry[1] = log_ns
                        entry[2] += 1
                    yield log_ns, sample
        self._log_span_ns = (first_ns or 0, log_ns)
        self._sync()  # first: it replaces the events with the mapper's
        repaired = self._reader.repaired_times
        if repaired:
            self.counters["repaired_times"] = repaired
            self.events.append(
                f"{repaired} record(s) with a damaged arrival time got the previous record's "
                "(their packets passed the CRC and were kept)"
            )

    def _sync(self) -> None:
        """Copy the mapper's counts into the importer's counters and events."""
        m = self.mapper
        self.counters["mapped"] = m.counters["mapped"]
        self.counters["rejected"] += m.counters["rejected"]
        self.rejected_by_reason.update(m.rejected_by_reason)
        for name, counts in m.messages.items():
            self.counters[f"messages.{name}"] = counts["received"]
        self.events[:] = m.all_events

    def describe(self) -> list[str]:
        m = self.mapper
        messages = {name: c["received"] for name, c in m.messages.items()}
        t0, t1 = self._log_span_ns
        span_s = max((t1 - t0) * 1e-9, 0.0)
        versions = " and ".join(f"MAVLink {v}" for v in sorted(self._versions)) or "no MAVLink"
        lines = [
            f"{self.counters['received']} MAVLink messages of {len(messages)} types over "
            f"{span_s:.1f} s ({versions}), system {m.system_id}",
        ]
        rates = {k: self.rate_hz(k) for k in ("accel", "position")}
        accel_n = self._span.get("accel", [0, 0, 0])[2]
        position_n = self._span.get("position", [0, 0, 0])[2]
        lines.append(
            f"accelerometer: {m.accel_kind or 'none'} → {accel_n} samples at "
            f"{rates['accel']:.1f} Hz along {self.settings.axis!r}; attitude: "
            f"{m.attitude_kind or 'level (none heard)'}"
        )
        lines.append(
            f"position aid: {m.position_kind or 'none'} → {position_n} fixes at "
            f"{rates['position']:.1f} Hz"
        )
        if accel_n and rates["accel"] < 50.0:
            line = (
                f"the accelerometer comes at {rates['accel']:.1f} Hz, a telemetry rate, not the "
                "sensor's: the filter integrates one reading over each gap, so the estimate is "
                "poor (stream the IMU at 50-100 Hz: ArduPilot SR0_RAW_SENS, PX4 `mavlink stream "
                "-s HIGHRES_IMU -r 100`)"
            )
            slow = low_rate_table(rates["accel"])
            if slow is not None:
                keys = ", ".join(f"{k} = {v:g}" for k, v in slow.items())
                line += (
                    "; the default filter (100 Hz, 0.2 s accelerometer timeout) would mostly "
                    "wait for samples: replay and report run it at this log's rate unless "
                    f"--config has a [filter] table (`navkf run`: [filter] {keys})"
                )
            lines.append(line)
        top = sorted(messages.items(), key=lambda kv: (-kv[1], kv[0]))
        shown = ", ".join(f"{name} {n}" for name, n in top[:12])
        more = f", … {len(top) - 12} more types" if len(top) > 12 else ""
        lines.append(f"messages: {shown}{more}")
        return lines

    def rate_hz(self, kind: str) -> float:
        """Mean rate of the mapped ``accel`` or ``position`` samples over their log-time span."""
        entry = self._span.get(kind)
        if entry is None or entry[2] < 2 or entry[1] <= entry[0]:
            return 0.0
        return (entry[2] - 1) / ((entry[1] - entry[0]) * 1e-9)

    def metadata(self) -> dict[str, str]:
        out = super().metadata()
        m = self.mapper
        out.update(
            {
                "accel_message": m.accel_kind or "",
                "position_message": m.position_kind or "",
                "attitude_message": m.attitude_kind or "level",
                "axis": self.settings.axis,
                "raw_topic": RAW_TOPIC,
            }
        )
        return out
