"""The JSON wire form of bus samples, shared by MCAP logs and Zenoh.

One message is one UTF-8 JSON object. Times are ``stamp: {"sec", "nsec"}``
(sensor time, as in ROS/Foxglove); quantities are SI with the unit in the key.
Non-finite floats are written as ``null``. Every message carries
``"schema_version"``. The topics/keys and their JSON Schemas (in
``navkf/schemas/``) are listed in :data:`TOPICS`; ``docs/wire-contract.md`` is
the human-readable contract.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import orjson

from navkf.errors import DecodeError
from navkf.samples import AccelSample, Estimate, PositionFix, Sample, Status, Truth

__all__ = [
    "HEALTH_STATES",
    "MESSAGE_ENCODING",
    "SCHEMA_ENCODING",
    "SCHEMA_VERSION",
    "TOPICS",
    "TopicSpec",
    "decode",
    "encode",
    "from_dict",
    "schema",
    "schema_bytes",
    "stamp_from_ns",
    "stamp_to_ns",
    "to_dict",
    "topic_of",
]

SCHEMA_VERSION = 1
MESSAGE_ENCODING = "json"
"""MCAP channel ``message_encoding`` (Zenoh: ``application/json``)."""
SCHEMA_ENCODING = "jsonschema"
"""MCAP schema ``encoding`` of the files in ``navkf/schemas/``."""
HEALTH_STATES: tuple[str, ...] = ("ok", "degraded", "dead_reckoning", "invalid", "initializing")
"""The values of ``status`` in estimates and status messages."""


@dataclass(frozen=True, slots=True)
class TopicSpec:
    """An MCAP topic (``/navkf/<name>``), its sample type and JSON Schema name."""

    topic: str
    name: str
    schema_name: str
    sample_type: type


TOPICS: dict[str, TopicSpec] = {
    spec.topic: spec
    for spec in (
        TopicSpec("/navkf/accel", "accel", "navkf.AccelSample", AccelSample),
        TopicSpec("/navkf/position", "position", "navkf.PositionFix", PositionFix),
        TopicSpec("/navkf/estimate", "estimate", "navkf.Estimate", Estimate),
        TopicSpec("/navkf/status", "status", "navkf.Status", Status),
        TopicSpec("/navkf/truth", "truth", "navkf.Truth", Truth),
    )
}
_TOPIC_BY_TYPE: dict[type, str] = {spec.sample_type: t for t, spec in TOPICS.items()}


def topic_of(sample: Sample) -> str:
    """The MCAP topic of a sample (``/navkf/accel``...)."""
    return _TOPIC_BY_TYPE[type(sample)]


@cache
def schema_bytes(topic: str) -> bytes:
    """The JSON Schema file of a topic, byte for byte (the MCAP schema record's data)."""
    spec = TOPICS[topic]
    return resources.files("navkf.schemas").joinpath(f"{spec.name}.json").read_bytes()


@cache
def schema(topic: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a topic, as shipped in the package."""
    loaded: dict[str, Any] = json.loads(schema_bytes(topic))
    return loaded


def stamp_from_ns(stamp_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def stamp_to_ns(stamp: Any) -> int:
    try:
        sec, nsec = stamp["sec"], stamp["nsec"]
    except (TypeError, KeyError):
        raise DecodeError(f"bad stamp {stamp!r}: need {{'sec', 'nsec'}}") from None
    if type(sec) is not int or type(nsec) is not int or not 0 <= nsec < 1_000_000_000:
        raise DecodeError(f"bad stamp {stamp!r}: integer sec and 0 <= nsec < 1e9")
    return sec * 1_000_000_000 + nsec


def _num(value: float | None) -> float | None:
    # float() so ints and numpy scalars serialize as JSON numbers that decode to the same float
    return float(value) if value is not None and math.isfinite(value) else None


def to_dict(sample: Sample) -> dict[str, Any]:
    """The wire dictionary of a sample."""
    out: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "stamp": stamp_from_ns(sample.stamp_ns),
    }
    if isinstance(sample, AccelSample):
        out["accel_mps2"] = _num(sample.accel_mps2)
        out["source"] = sample.source
    elif isinstance(sample, PositionFix):
        out.update(
            position_m=_num(sample.position_m), std_m=_num(sample.std_m), source=sample.source
        )
    elif isinstance(sample, Estimate):
        out.update(
            seq=sample.seq,
            position_m=_num(sample.position_m),
            velocity_mps=_num(sample.velocity_mps),
            accel_bias_mps2=_num(sample.accel_bias_mps2),
            position_std_m=_num(sample.position_std_m),
            velocity_std_mps=_num(sample.velocity_std_mps),
            accel_bias_std_mps2=_num(sample.accel_bias_std_mps2),
            status=sample.status,
            approach=sample.approach,
        )
    elif isinstance(sample, Truth):
        out.update(
            position_m=float(sample.position_m),
            velocity_mps=float(sample.velocity_mps),
            accel_mps2=float(sample.accel_mps2),
            accel_bias_mps2=float(sample.accel_bias_mps2),
        )
    elif isinstance(sample, Status):
        out.update(
            status=sample.status,
            counters=dict(sample.counters),
            aid_age_s=_num(sample.aid_age_s),
            accel_age_s=_num(sample.accel_age_s),
            nis_mean=_num(sample.nis_mean),
            sources=sample.sources,
            events=list(sample.events),
        )
    else:  # pragma: no cover - the Sample union is closed
        raise TypeError(f"not a sample: {sample!r}")
    return out


def encode(sample: Sample) -> bytes:
    """Compact UTF-8 JSON of a sample."""
    return orjson.dumps(to_dict(sample))


def _float(msg: dict[str, Any], key: str, *, nullable: bool = False) -> float:
    try:
        value = msg[key]
    except KeyError:
        raise DecodeError(f"missing field {key!r}") from None
    if value is None and nullable:
        return math.nan
    # bool is an int subclass: refuse it explicitly
    if type(value) is float:
        return value
    if type(value) is int:
        return float(value)
    raise DecodeError(
        f"field {key!r} must be a number{' or null' if nullable else ''}, got {value!r}"
    )


def _str(msg: dict[str, Any], key: str, choices: tuple[str, ...] = ()) -> str:
    try:
        value = msg[key]
    except KeyError:
        raise DecodeError(f"missing field {key!r}") from None
    if type(value) is not str:
        raise DecodeError(f"field {key!r} must be a string, got {value!r}")
    if choices and value not in choices:
        raise DecodeError(f"field {key!r} must be one of {', '.join(choices)}; got {value!r}")
    return value


def _opt(msg: dict[str, Any], key: str) -> float | None:
    if msg.get(key, 0) is None:
        return None
    return _float(msg, key)


def _status_extras(
    msg: dict[str, Any],
) -> tuple[dict[str, int], dict[str, dict[str, Any]], list[str]]:
    counters = msg.get("counters")
    if not isinstance(counters, dict):
        raise DecodeError(f"field 'counters' must be an object, got {counters!r}")
    for name, count in counters.items():
        if type(count) is not int or count < 0:
            raise DecodeError(f"counter {name!r} must be an integer >= 0, got {count!r}")
    sources = msg.get("sources")
    if not isinstance(sources, dict) or not all(isinstance(v, dict) for v in sources.values()):
        raise DecodeError(f"field 'sources' must be an object of objects, got {sources!r}")
    events = msg.get("events")
    if not isinstance(events, list) or not all(type(e) is str for e in events):
        raise DecodeError(f"field 'events' must be an array of strings, got {events!r}")
    return counters, sources, events


def from_dict(topic: str, msg: Any) -> Sample:
    """Build a sample from its wire dictionary; :class:`DecodeError` names what is wrong.

    Checks what the JSON Schema requires of each field that the sample keeps
    (presence, type, nullability, enum); unknown extra keys are ignored so a
    reader stays tolerant of additive changes.
    """
    if not isinstance(msg, dict):
        raise DecodeError(f"{topic}: message is not a JSON object")
    try:
        spec = TOPICS[topic]
    except KeyError:
        raise DecodeError(f"unknown topic {topic!r}") from None
    try:
        return _from_dict(spec.sample_type, msg)
    except DecodeError as exc:
        raise DecodeError(f"{topic}: {exc}") from None


def _from_dict(kind: type, msg: dict[str, Any]) -> Sample:
    version = msg.get("schema_version")
    if version != SCHEMA_VERSION or type(version) is not int:
        raise DecodeError(f"unsupported schema_version {version!r} (this reader: {SCHEMA_VERSION})")
    stamp_ns = stamp_to_ns(msg.get("stamp"))
    if kind is AccelSample:
        return AccelSample(stamp_ns, _float(msg, "accel_mps2", nullable=True), _str(msg, "source"))
    if kind is PositionFix:
        return PositionFix(
            stamp_ns,
            _float(msg, "position_m", nullable=True),
            _float(msg, "std_m", nullable=True),
            _str(msg, "source"),
        )
    if kind is Truth:
        return Truth(
            stamp_ns,
            _float(msg, "position_m"),
            _float(msg, "velocity_mps"),
            _float(msg, "accel_mps2"),
            _float(msg, "accel_bias_mps2"),
        )
    if kind is Estimate:
        seq = msg.get("seq")
        if type(seq) is not int or seq < 0:
            raise DecodeError(f"field 'seq' must be an integer >= 0, got {seq!r}")
        return Estimate(
            stamp_ns,
            seq,
            _float(msg, "position_m", nullable=True),
            _float(msg, "velocity_mps", nullable=True),
            _float(msg, "accel_bias_mps2", nullable=True),
            _float(msg, "position_std_m", nullable=True),
            _float(msg, "velocity_std_mps", nullable=True),
            _float(msg, "accel_bias_std_mps2", nullable=True),
            status=_str(msg, "status", HEALTH_STATES),
            approach=_str(msg, "approach"),
        )
    counters, sources, events = _status_extras(msg)
    return Status(
        stamp_ns,
        _str(msg, "status", HEALTH_STATES),
        dict(counters),
        _opt(msg, "aid_age_s"),
        _opt(msg, "accel_age_s"),
        _opt(msg, "nis_mean"),
        dict(sources),
        list(events),
    )


def decode(topic: str, data: bytes | bytearray | memoryview) -> Sample:
    """Parse one wire message of ``topic``; :class:`DecodeError` if it is not valid."""
    try:
        msg = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise DecodeError(f"{topic}: not valid JSON ({exc})") from exc
    return from_dict(topic, msg)
