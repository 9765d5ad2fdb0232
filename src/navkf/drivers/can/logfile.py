"""CAN logs (candump ``.log``, Vector ``.asc``, ``.blf``, PEAK ``.trc``) as sample streams.

python-can's ``LogReader`` reads the file; every frame goes through the codec
of the ``[sources.<name>]`` table's ``protocol`` (:func:`make_codec`: the
same DBC or DroneCAN mapping as the live ``can`` driver), with the frame's
timestamp as its arrival time. So ``stamp_signal = ""`` stamps the samples
with the log's times, anything else with the sensor's own timestamps.

* Log time of a frame = its timestamp rounded to the microsecond (what every
  one of the four formats keeps). candump, BLF and TRC store absolute times;
  ASC stores offsets from its ``Begin Triggerblock`` date, read as absolute
  times (``relative_timestamp=False``): that header has millisecond
  resolution and is local time, so an ASC log's absolute times are as exact
  as its start, its offsets to the µs.
* A frame earlier than the one before it (multi-channel logs merged out of
  order) keeps its place in the file and gets the previous log time (counted
  ``reordered``): the importer's records are in log-time order; its own
  timestamp stays in the raw frame.
* Every frame, ours or not, valid or not, is also a raw record on
  :data:`CAN_FRAMES_TOPIC` (JSON, :func:`frame_record`), so a converted log
  loses nothing.
* The bus keys of the table (``interface``, ``channel``, ``bitrate``,
  ``options``) do not apply to a file and are ignored; frames of every channel
  in the file are read.
* Damage: a candump line python-can cannot parse is skipped and counted
  (``unreadable_line``); in the other formats the first place python-can
  refuses ends the file (``unreadable``: what was read before is kept; its
  ASC and TRC readers skip most lines they do not understand on their own,
  and a truncated BLF just ends early). Both are noted in the events.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator
from typing import Any

import can

from navkf.core.wire import STAMP_MAX_SEC
from navkf.drivers.can.codec import FrameCodec, make_codec
from navkf.drivers.can.options import parse_can_options
from navkf.drivers.importer import ImportRecord, LogImporter, RawRecord, RawTopic
from navkf.errors import LogError, LogFormatError
from navkf.util.inputs import LOG, open_input

__all__ = ["CAN_FRAMES_TOPIC", "CAN_FRAME_SCHEMA", "CanLogImporter", "frame_record"]

CAN_FRAMES_TOPIC = "/can/frames"
"""MCAP topic of the raw frames of a converted CAN log."""

CAN_FRAME_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "navkf.CanFrame",
    "description": "One CAN frame as read from a CAN log (python-can's Message).",
    "type": "object",
    "required": ["schema_version", "stamp", "id", "extended", "dlc", "data"],
    "properties": {
        "schema_version": {"const": 1},
        "stamp": {
            "description": "the frame's timestamp in the log (µs resolution)",
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "id": {"description": "arbitration id", "type": "integer", "minimum": 0},
        "extended": {"description": "29-bit id", "type": "boolean"},
        "dlc": {"type": "integer", "minimum": 0},
        "data": {"description": "payload, lower-case hex", "type": "string"},
        "remote": {"type": "boolean"},
        "error": {"description": "an error frame", "type": "boolean"},
        "fd": {"type": "boolean"},
        "brs": {"type": "boolean"},
        "esi": {"type": "boolean"},
        "rx": {"description": "received (false: sent by the logging node)", "type": "boolean"},
        "channel": {
            "description": "the log's channel name or number",
            "type": ["string", "integer", "null"],
        },
    },
}

_BUS_KEYS = ("interface", "channel", "bitrate", "options")
_MAX_LOG_TIME_NS = (STAMP_MAX_SEC + 1) * 1_000_000_000 - 1


def _log_time_ns(timestamp: float) -> int | None:
    """Integer ns of a python-can timestamp, rounded to the µs; None if unusable."""
    if not math.isfinite(timestamp):
        return None
    ns = round(timestamp * 1e6) * 1000
    return ns if 0 <= ns <= _MAX_LOG_TIME_NS else None


def frame_record(msg: can.Message, stamp_ns: int) -> bytes:
    """The JSON of one frame on :data:`CAN_FRAMES_TOPIC` (:data:`CAN_FRAME_SCHEMA`)."""
    channel = msg.channel
    if channel is not None and not isinstance(channel, str | int):
        channel = str(channel)
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    body = {
        "schema_version": 1,
        "stamp": {"sec": sec, "nsec": nsec},
        "id": int(msg.arbitration_id),
        "extended": bool(msg.is_extended_id),
        "dlc": int(msg.dlc),
        "data": bytes(msg.data).hex(),
        "remote": bool(msg.is_remote_frame),
        "error": bool(msg.is_error_frame),
        "fd": bool(msg.is_fd),
        "brs": bool(msg.bitrate_switch),
        "esi": bool(msg.error_state_indicator),
        "rx": bool(msg.is_rx),
        "channel": channel,
    }
    return json.dumps(body, separators=(",", ":")).encode()


class CanLogImporter(LogImporter):
    """One CAN log file, mapped by the ``can`` driver's options (the module docstring)."""

    driver = "can"

    def __init__(self, path: str | os.PathLike[str], *, source: str = "", **options: Any) -> None:
        super().__init__(path, source=source, **options)
        table = {k: v for k, v in options.items() if k not in _BUS_KEYS}
        self.can_options = parse_can_options(table, self.source)
        self.codec: FrameCodec = make_codec(self.can_options, self.source)
        if not self.path.exists():
            raise LogError(f"{self.path}: no such file")
        open_input(self.path, LOG, error=LogError).close()  # a FIFO or a device: refused
        self._reader: Any = None

    @property
    def raw_topics(self) -> tuple[RawTopic, ...]:
        return (
            RawTopic(
                CAN_FRAMES_TOPIC,
                "navkf.CanFrame",
                json.dumps(CAN_FRAME_SCHEMA).encode(),
                "jsonschema",
            ),
        )

    def _open_reader(self) -> Any:
        kwargs: dict[str, Any] = {}
        if self.path.suffix.lower() == ".asc":
            kwargs["relative_timestamp"] = False
        try:
            return can.LogReader(self.path, **kwargs)
        except Exception as exc:  # each reader fails its own way on a foreign file
            raise LogFormatError(
                f"not a readable {self.path.suffix} CAN log ({type(exc).__name__}: {exc})",
                path=str(self.path),
            ) from exc

    def records(self) -> Iterator[ImportRecord]:
        self._reader = self._open_reader()
        frames = iter(self._reader)
        # candump's reader consumes one line per step: after a bad line a new
        # iterator goes on with the next one (the other readers re-read headers)
        line_by_line = self.path.suffix.lower() == ".log"
        codec = self.codec
        last_ns = 0
        while True:
            try:
                msg = next(frames)
            except StopIteration:
                break
            except Exception as exc:  # python-can readers raise many kinds on damage
                where = f"after {self.counters['received']} frames"
                if line_by_line:
                    self.reject("unreadable_line")
                    if self.rejected_by_reason["unreadable_line"] == 1:
                        self.events.append(
                            f"{self.path.name}: unreadable line {where} skipped "
                            f"({type(exc).__name__}: {exc}; further ones counted)"
                        )
                    frames = iter(self._reader)
                    continue
                self.reject("unreadable")
                self.events.append(
                    f"{self.path.name}: unreadable {where} ({type(exc).__name__}: {exc}); "
                    "the frames before are kept"
                )
                break
            self.counters["received"] += 1
            ns = _log_time_ns(float(msg.timestamp))
            if ns is None:
                self.reject("bad_timestamp")
                continue
            if ns < last_ns:
                self.counters["reordered"] += 1
                log_ns = last_ns
            else:
                log_ns = last_ns = ns
            yield log_ns, RawRecord(CAN_FRAMES_TOPIC, frame_record(msg, ns))
            samples = codec.decode_counted(msg, log_ns, self.reject)
            self.events.extend(codec.take_events())
            for sample in samples:
                self.counters["mapped"] += 1
                yield log_ns, sample
        self.counters.update(codec.counters)
        self.events.extend(codec.take_events())
        self.close()

    def describe(self) -> list[str]:
        o = self.can_options
        if o.protocol == "dronecan":
            how = (
                f"DroneCAN RawIMU/Fix2 from {'node ' + str(o.node_id) if o.node_id else 'any node'}"
                f" on axis {o.axis} (attitude {o.attitude})"
            )
        else:
            how = f"DBC {o.dbc or 'navkf.dbc (shipped)'}: {o.accel.message}.{o.accel.signal}, "
            how += f"{o.position.message}.{o.position.signal}"
        stamps = "the sensor's timestamps" if o.stamp_signal else "the log's frame times"
        lines = [
            f"{self.counters['received']} frames read, {self.counters['mapped']} samples mapped: "
            f"{how}; stamps from {stamps}"
        ]
        ignored = sorted(
            (k.removeprefix("ignored."), n)
            for k, n in self.codec.counters.items()
            if k.startswith("ignored.")
        )
        if ignored:
            lines.append("ignored: " + ", ".join(f"{kind} {n}" for kind, n in ignored))
        if self.counters["reordered"]:
            n = self.counters["reordered"]
            lines.append(f"{n} frames earlier than the one before (kept in file order)")
        return lines

    def metadata(self) -> dict[str, str]:
        o = self.can_options
        return {
            **super().metadata(),
            "format": self.path.suffix.lower().lstrip("."),
            "protocol": o.protocol,
            "stamps": "sensor" if o.stamp_signal else "log",
            "raw_topic": CAN_FRAMES_TOPIC,
        }

    def close(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            # closing a reader that failed part-way: nothing left to save
            with contextlib.suppress(Exception):
                reader.stop()
