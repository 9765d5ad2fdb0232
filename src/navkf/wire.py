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
    "SCHEMA_VERSION",
    "TOPICS",
    "TopicSpec",
    "decode",
    "encode",
    "from_dict",
    "schema",
    "stamp_from_ns",
    "stamp_to_ns",
    "to_dict",
    "topic_of",
]

SCHEMA_VERSION = 1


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
def schema(topic: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a topic, as shipped in the package."""
    spec = TOPICS[topic]
    text = resources.files("navkf.schemas").joinpath(f"{spec.name}.json").read_text("utf-8")
    loaded: dict[str, Any] = json.loads(text)
    return loaded


def stamp_from_ns(stamp_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def stamp_to_ns(stamp: Any) -> int:
    try:
        sec, nsec = stamp["sec"], stamp["nsec"]
    except (TypeError, KeyError):
        raise DecodeError(f"bad stamp {stamp!r}: need {{'sec', 'nsec'}}") from None
    if not (isinstance(sec, int) and isinstance(nsec, int)) or not 0 <= nsec < 1_000_000_000:
        raise DecodeError(f"bad stamp {stamp!r}: integer sec and 0 <= nsec < 1e9")
    return sec * 1_000_000_000 + nsec


def _num(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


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
            position_m=sample.position_m,
            velocity_mps=sample.velocity_mps,
            accel_mps2=sample.accel_mps2,
            accel_bias_mps2=sample.accel_bias_mps2,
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
    value = msg.get(key)
    if value is None and nullable:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DecodeError(f"field {key!r} must be a number, got {value!r}")
    return float(value)


def from_dict(topic: str, msg: Any) -> Sample:
    """Build a sample from its wire dictionary; :class:`DecodeError` if malformed."""
    if not isinstance(msg, dict):
        raise DecodeError(f"{topic}: message is not a JSON object")
    try:
        spec = TOPICS[topic]
    except KeyError:
        raise DecodeError(f"unknown topic {topic!r}") from None
    stamp_ns = stamp_to_ns(msg.get("stamp"))
    kind = spec.sample_type
    source = str(msg.get("source", ""))
    if kind is AccelSample:
        return AccelSample(stamp_ns, _float(msg, "accel_mps2", nullable=True), source)
    if kind is PositionFix:
        return PositionFix(
            stamp_ns,
            _float(msg, "position_m", nullable=True),
            _float(msg, "std_m", nullable=True),
            source,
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
        if not isinstance(seq, int):
            raise DecodeError(f"field 'seq' must be an integer, got {seq!r}")
        return Estimate(
            stamp_ns,
            seq,
            _float(msg, "position_m", nullable=True),
            _float(msg, "velocity_mps", nullable=True),
            _float(msg, "accel_bias_mps2", nullable=True),
            _float(msg, "position_std_m", nullable=True),
            _float(msg, "velocity_std_mps", nullable=True),
            _float(msg, "accel_bias_std_mps2", nullable=True),
            status=str(msg.get("status", "")),
            approach=str(msg.get("approach", "closed_loop")),
        )
    counters = msg.get("counters") or {}
    if not isinstance(counters, dict):
        raise DecodeError("field 'counters' must be an object")

    def opt(key: str) -> float | None:
        value = msg.get(key)
        return None if value is None else _float(msg, key)

    return Status(
        stamp_ns,
        str(msg.get("status", "")),
        {str(k): int(v) for k, v in counters.items() if isinstance(v, int | float)},
        opt("aid_age_s"),
        opt("accel_age_s"),
        opt("nis_mean"),
        dict(msg.get("sources") or {}),
        [str(e) for e in msg.get("events") or []],
    )


def decode(topic: str, data: bytes | bytearray | memoryview) -> Sample:
    """Parse one wire message of ``topic``; :class:`DecodeError` if it is not valid."""
    try:
        msg = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise DecodeError(f"{topic}: not valid JSON ({exc})") from exc
    return from_dict(topic, msg)
