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
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any, Final

import orjson

from navkf.core import topics
from navkf.core.samples import (
    POSITION_KINDS,
    AccelSample,
    Estimate,
    PositionFix,
    Sample,
    Status,
    Truth,
    VelocityFix,
)
from navkf.errors import DecodeError

__all__ = [
    "DECODE_REASONS",
    "HEALTH_STATES",
    "MESSAGE_ENCODING",
    "OPTIONAL_KEYS",
    "SCHEMA_ENCODING",
    "SCHEMA_VERSION",
    "STAMP_MAX_NS",
    "STAMP_MAX_SEC",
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

SCHEMA_VERSION: Final = 1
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
        TopicSpec(topics.ACCEL_TOPIC, "accel", "navkf.AccelSample", AccelSample),
        TopicSpec(topics.POSITION_TOPIC, "position", "navkf.PositionFix", PositionFix),
        TopicSpec(topics.VELOCITY_TOPIC, "velocity", "navkf.VelocityFix", VelocityFix),
        TopicSpec(topics.ESTIMATE_TOPIC, "estimate", "navkf.Estimate", Estimate),
        TopicSpec(topics.STATUS_TOPIC, "status", "navkf.Status", Status),
        TopicSpec(topics.TRUTH_TOPIC, "truth", "navkf.Truth", Truth),
        TopicSpec(topics.SMOOTHED_TOPIC, "estimate", "navkf.Estimate", Estimate),
    )
}
# an Estimate is written to /navkf/estimate unless a caller names /navkf/smoothed
_TOPIC_BY_TYPE: dict[type, str] = {
    spec.sample_type: t for t, spec in TOPICS.items() if t != topics.SMOOTHED_TOPIC
}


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


STAMP_MAX_SEC: Final = 2**32 - 1
"""Largest ``stamp.sec`` accepted: Foxglove/ROS 1 time (``uint32`` seconds).

Unix time up to 2106 or 136 years of uptime; ``stamp_ns`` then always fits in
a signed 64-bit integer (and an MCAP time). Negative seconds are rejected too.
"""
STAMP_MAX_NS = (STAMP_MAX_SEC + 1) * 1_000_000_000 - 1
"""Largest ``stamp_ns`` a decoded sample can carry."""

OPTIONAL_KEYS: dict[str, tuple[str, ...]] = {
    topics.ACCEL_TOPIC: ("span_s",),
    topics.POSITION_TOPIC: ("kind",),
}
"""Keys a message of the topic may leave out (written only when not at their default)."""

DECODE_REASONS: tuple[str, ...] = (
    "not_json",
    "not_object",
    "unknown_topic",
    "schema_version",
    "bad_stamp",
    "stamp_out_of_range",
    "bad_field",
)
"""The ``reason`` of every :class:`DecodeError` raised here (a counter name)."""

# Final: compiled (mypyc), constants and these names are C globals, not a dict lookup each
_NS: Final = 1_000_000_000
_new_sample: Final = tuple.__new__  # AccelSample is a NamedTuple: skip its Python __new__
_loads: Final = orjson.loads
_dumps: Final = orjson.dumps
_JSONDecodeError = orjson.JSONDecodeError


def stamp_from_ns(stamp_ns: int) -> dict[str, int]:
    return _stamp(stamp_ns)


def _stamp(stamp_ns: Any) -> dict[str, int]:
    # int() first: a numpy integer goes out as a plain JSON number; compiled, the floor
    # division and the product are native integer arithmetic (divmod is a generic call)
    ns: int = int(stamp_ns)
    sec = ns // _NS
    return {"sec": sec, "nsec": ns - sec * _NS}


def stamp_to_ns(stamp: Any) -> int:
    """Nanoseconds of a wire ``stamp``: the one check every decoded sample's time passes.

    :class:`DecodeError` (reason ``bad_stamp``) unless ``stamp`` is
    ``{"sec": int, "nsec": int}`` with ``0 <= nsec < 1e9``; reason
    ``stamp_out_of_range`` unless ``0 <= sec <=`` :data:`STAMP_MAX_SEC`.
    """
    if type(stamp) is dict:
        sec = stamp.get("sec")
        nsec = stamp.get("nsec")
        if type(sec) is int and type(nsec) is int:
            # typed copies: compiled, the checks and the arithmetic are native integer ops
            isec: int = sec
            insec: int = nsec
            if 0 <= insec < _NS:
                if 0 <= isec <= STAMP_MAX_SEC:
                    return isec * _NS + insec
                raise DecodeError(
                    f"stamp {stamp!r} out of range: sec must be in 0..{STAMP_MAX_SEC}",
                    reason="stamp_out_of_range",
                )
        if sec is None or nsec is None:
            raise DecodeError(f"bad stamp {stamp!r}: need {{'sec', 'nsec'}}", reason="bad_stamp")
        # orjson reads integers past 64 bits as floats: those are out of range, not malformed
        if type(sec) in (int, float) and not 0 <= sec <= STAMP_MAX_SEC:
            raise DecodeError(
                f"stamp {stamp!r} out of range: sec must be in 0..{STAMP_MAX_SEC}",
                reason="stamp_out_of_range",
            )
        raise DecodeError(
            f"bad stamp {stamp!r}: integer sec and 0 <= nsec < 1e9", reason="bad_stamp"
        )
    raise DecodeError(f"bad stamp {stamp!r}: need {{'sec', 'nsec'}}", reason="bad_stamp")


def _num(value: Any) -> float | None:
    # float() so ints and numpy scalars serialize as JSON numbers that decode to the same float
    return float(value) if value is not None and math.isfinite(value) else None


def _f(value: Any) -> float | None:
    # the common case first: a finite Python float goes out as it is
    if type(value) is float and value - value == 0.0:
        return value
    return _num(value)


# -- sample -> wire dictionary: one builder per type, keys in the contract's order ----------
# int() on stamps and float() in _num: numpy scalars go out as plain JSON numbers. The
# samples come in as Any: compiled (mypyc), a typed read of ``stamp_ns: int`` would refuse
# the numpy.int64 a driver may hand over.


# Optional keys (OPTIONAL_KEYS) are written only when they differ from their default: a
# log of a full-rate accelerometer and a GNSS aid is byte for byte what it always was.


def _accel_dict(s: Any) -> dict[str, Any]:
    out = {
        "schema_version": SCHEMA_VERSION,
        "stamp": _stamp(s.stamp_ns),
        "accel_mps2": _f(s.accel_mps2),
        "source": s.source,
    }
    if s.span_s:
        out["span_s"] = _f(s.span_s)
    return out


def _position_dict(s: Any) -> dict[str, Any]:
    out = {
        "schema_version": SCHEMA_VERSION,
        "stamp": _stamp(s.stamp_ns),
        "position_m": _f(s.position_m),
        "std_m": _f(s.std_m),
        "source": s.source,
    }
    if s.kind != "gps":
        out["kind"] = s.kind
    return out


def _velocity_dict(s: Any) -> dict[str, Any]:
    return {
        "schema_version": SCHEMA_VERSION,
        "stamp": _stamp(s.stamp_ns),
        "velocity_mps": _f(s.velocity_mps),
        "std_mps": _f(s.std_mps),
        "source": s.source,
    }


def _estimate_dict(s: Any) -> dict[str, Any]:
    return {
        "schema_version": SCHEMA_VERSION,
        "stamp": _stamp(s.stamp_ns),
        "seq": s.seq,
        "position_m": _f(s.position_m),
        "velocity_mps": _f(s.velocity_mps),
        "accel_bias_mps2": _f(s.accel_bias_mps2),
        "position_std_m": _f(s.position_std_m),
        "velocity_std_mps": _f(s.velocity_std_mps),
        "accel_bias_std_mps2": _f(s.accel_bias_std_mps2),
        "status": s.status,
        "approach": s.approach,
    }


def _truth_dict(s: Any) -> dict[str, Any]:
    return {
        "schema_version": SCHEMA_VERSION,
        "stamp": _stamp(s.stamp_ns),
        "position_m": float(s.position_m),
        "velocity_mps": float(s.velocity_mps),
        "accel_mps2": float(s.accel_mps2),
        "accel_bias_mps2": float(s.accel_bias_mps2),
    }


def _status_dict(s: Any) -> dict[str, Any]:
    return {
        "schema_version": SCHEMA_VERSION,
        "stamp": _stamp(s.stamp_ns),
        "status": s.status,
        "counters": dict(s.counters),
        "aid_age_s": _num(s.aid_age_s),
        "accel_age_s": _num(s.accel_age_s),
        "nis_mean": _num(s.nis_mean),
        "sources": s.sources,
        "events": list(s.events),
    }


_TO_DICT: Final[dict[type, Callable[[Any], dict[str, Any]]]] = {
    AccelSample: _accel_dict,
    PositionFix: _position_dict,
    VelocityFix: _velocity_dict,
    Estimate: _estimate_dict,
    Truth: _truth_dict,
    Status: _status_dict,
}


def to_dict(sample: Sample) -> dict[str, Any]:
    """The wire dictionary of a sample (non-finite numbers as ``None``)."""
    try:
        build = _TO_DICT[type(sample)]
    except KeyError:
        raise TypeError(f"not a sample: {sample!r}") from None
    return build(sample)


def encode(sample: Sample) -> bytes:
    """Compact UTF-8 JSON of a sample."""
    if type(sample) is Estimate:  # one per filter step: a direct call, no table lookup
        return _dumps(_estimate_dict(sample))
    try:
        build = _TO_DICT[type(sample)]
    except KeyError:
        raise TypeError(f"not a sample: {sample!r}") from None
    return _dumps(build(sample))


# -- wire dictionary -> sample: one checked builder per topic --------------------------------


def _number(msg: dict[str, Any], key: str, nullable: bool) -> float:
    """The slow path of a number field: ints, null, missing keys, wrong types."""
    try:
        value = msg[key]
    except KeyError:
        raise DecodeError(f"missing field {key!r}", reason="bad_field") from None
    if value is None and nullable:
        return math.nan
    # bool is an int subclass: refuse it explicitly
    if type(value) is float:
        return value
    if type(value) is int:
        return float(value)
    raise DecodeError(
        f"field {key!r} must be a number{' or null' if nullable else ''}, got {value!r}",
        reason="bad_field",
    )


def _nullable(msg: dict[str, Any], key: str) -> float:
    value = msg.get(key)
    return value if type(value) is float else _number(msg, key, True)


def _float(msg: dict[str, Any], key: str) -> float:
    value = msg.get(key)
    return value if type(value) is float else _number(msg, key, False)


def _str(msg: dict[str, Any], key: str, choices: tuple[str, ...] = ()) -> str:
    value = msg.get(key)
    if type(value) is not str:
        if key not in msg:
            raise DecodeError(f"missing field {key!r}", reason="bad_field")
        raise DecodeError(f"field {key!r} must be a string, got {value!r}", reason="bad_field")
    if choices and value not in choices:
        raise DecodeError(
            f"field {key!r} must be one of {', '.join(choices)}; got {value!r}", reason="bad_field"
        )
    return value


def _opt(msg: dict[str, Any], key: str) -> float | None:
    if msg.get(key, 0) is None:
        return None
    return _number(msg, key, False)


def _stamp_ns(msg: dict[str, Any]) -> int:
    """What every message starts with: the schema version, then the stamp (checked).

    An absent ``schema_version`` means 1 (a foreign writer that follows the
    contract's minimum); a present one must be exactly the integer 1.
    """
    version = msg.get("schema_version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION or type(version) is not int:
        raise DecodeError(
            f"unsupported schema_version {version!r} (this reader: {SCHEMA_VERSION})",
            reason="schema_version",
        )
    return stamp_to_ns(msg.get("stamp"))


def _accel(msg: dict[str, Any]) -> AccelSample:
    # _stamp_ns, _nullable and _str inlined: this runs for every accelerometer sample
    version = msg.get("schema_version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION or type(version) is not int:
        _stamp_ns(msg)  # raises the schema_version error
    stamp_ns = stamp_to_ns(msg.get("stamp"))
    accel = msg.get("accel_mps2")
    if type(accel) is not float:
        accel = _number(msg, "accel_mps2", True)
    source = msg.get("source", "")
    if type(source) is not str:
        source = _str(msg, "source")
    if "span_s" not in msg:
        return _new_sample(AccelSample, (stamp_ns, accel, source, 0.0))
    span = _nullable(msg, "span_s")
    if not 0.0 <= span < 1.0e9:  # also false for NaN
        raise DecodeError(f"field 'span_s' must be >= 0, got {span!r}", reason="bad_field")
    return _new_sample(AccelSample, (stamp_ns, accel, source, span))


def _source(msg: dict[str, Any]) -> str:
    """``source`` is optional on the inputs (a foreign writer has no driver name): ``""``."""
    return _str(msg, "source") if "source" in msg else ""


def _position(msg: dict[str, Any]) -> PositionFix:
    return PositionFix(
        _stamp_ns(msg),
        _nullable(msg, "position_m"),
        _nullable(msg, "std_m"),
        _source(msg),
        _str(msg, "kind", POSITION_KINDS) if "kind" in msg else "gps",
    )


def _velocity(msg: dict[str, Any]) -> VelocityFix:
    return VelocityFix(
        _stamp_ns(msg), _nullable(msg, "velocity_mps"), _nullable(msg, "std_mps"), _source(msg)
    )


def _truth(msg: dict[str, Any]) -> Truth:
    return Truth(
        _stamp_ns(msg),
        _float(msg, "position_m"),
        _float(msg, "velocity_mps"),
        _float(msg, "accel_mps2"),
        _float(msg, "accel_bias_mps2"),
    )


def _estimate(msg: dict[str, Any]) -> Estimate:
    stamp_ns = _stamp_ns(msg)
    seq = msg.get("seq")
    if type(seq) is not int or seq < 0:
        raise DecodeError(f"field 'seq' must be an integer >= 0, got {seq!r}", reason="bad_field")
    return Estimate(
        stamp_ns,
        seq,
        _nullable(msg, "position_m"),
        _nullable(msg, "velocity_mps"),
        _nullable(msg, "accel_bias_mps2"),
        _nullable(msg, "position_std_m"),
        _nullable(msg, "velocity_std_mps"),
        _nullable(msg, "accel_bias_std_mps2"),
        status=_str(msg, "status", HEALTH_STATES),
        approach=_str(msg, "approach"),
    )


def _status(msg: dict[str, Any]) -> Status:
    stamp_ns = _stamp_ns(msg)
    counters = msg.get("counters")
    if not isinstance(counters, dict):
        raise DecodeError(
            f"field 'counters' must be an object, got {counters!r}", reason="bad_field"
        )
    for name, count in counters.items():
        if type(count) is not int or count < 0:
            raise DecodeError(
                f"counter {name!r} must be an integer >= 0, got {count!r}", reason="bad_field"
            )
    sources = msg.get("sources")
    if not isinstance(sources, dict) or not all(isinstance(v, dict) for v in sources.values()):
        raise DecodeError(
            f"field 'sources' must be an object of objects, got {sources!r}", reason="bad_field"
        )
    events = msg.get("events")
    if not isinstance(events, list) or not all(type(e) is str for e in events):
        raise DecodeError(
            f"field 'events' must be an array of strings, got {events!r}", reason="bad_field"
        )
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


_FROM_DICT: Final[dict[str, Callable[[dict[str, Any]], Sample]]] = {
    topics.ACCEL_TOPIC: _accel,
    topics.POSITION_TOPIC: _position,
    topics.VELOCITY_TOPIC: _velocity,
    topics.TRUTH_TOPIC: _truth,
    topics.ESTIMATE_TOPIC: _estimate,
    topics.SMOOTHED_TOPIC: _estimate,
    topics.STATUS_TOPIC: _status,
}
assert set(_FROM_DICT) == set(TOPICS)
_ACCEL: Final = topics.ACCEL_TOPIC


def from_dict(topic: str, msg: Any) -> Sample:
    """Build a sample from its wire dictionary; :class:`DecodeError` names what is wrong.

    Checks what the JSON Schema requires of each field that the sample keeps
    (presence, type, nullability, enum, the stamp's range); unknown extra keys
    are ignored so a reader stays tolerant of additive changes; an absent
    ``schema_version`` means 1 and the inputs' ``source`` may be absent (``""``):
    the contract's minimum, what another MCAP writer may send. The error's
    ``reason`` is one of :data:`DECODE_REASONS`.
    """
    if type(msg) is not dict:
        raise DecodeError(f"{topic}: message is not a JSON object", reason="not_object")
    if topic != _ACCEL and topic not in _FROM_DICT:
        raise DecodeError(f"unknown topic {topic!r}", reason="unknown_topic")
    try:
        # the accelerometer (100 per second of log) by a direct call: compiled, no table lookup
        return _accel(msg) if topic == _ACCEL else _FROM_DICT[topic](msg)
    except DecodeError as exc:
        raise DecodeError(f"{topic}: {exc}", reason=exc.reason) from None


def decode(topic: str, data: bytes | bytearray | memoryview) -> Sample:
    """Parse one wire message of ``topic``; :class:`DecodeError` if it is not valid."""
    try:
        msg = _loads(data)
    except _JSONDecodeError as exc:
        raise DecodeError(f"{topic}: not valid JSON ({exc})", reason="not_json") from exc
    return from_dict(topic, msg)
