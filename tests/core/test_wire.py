"""The JSON wire contract: schemas match to_dict, exact round trips, clear decode errors."""

from __future__ import annotations

import json
import math
import struct
from dataclasses import fields
from typing import Any

import jsonschema
import numpy as np
import orjson
import pytest

from navkf.core import wire
from navkf.core.samples import (
    AccelSample,
    Estimate,
    PositionFix,
    Sample,
    Status,
    Truth,
    VelocityFix,
)
from navkf.errors import DecodeError


def _validator(topic: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(wire.schema(topic))


def _random_float(rng: np.random.Generator) -> float:
    """A finite double from random bits: every exponent, subnormals, signed zeros."""
    while True:
        value = float(rng.integers(0, 2**64, dtype=np.uint64).view(np.float64))
        if math.isfinite(value):
            return value


def _samples(rng: np.random.Generator, n: int = 60) -> list[Sample]:
    out: list[Sample] = []
    specials = [0.0, -0.0, 5e-324, -1.7976931348623157e308, 0.1, 1 / 3, math.nan, math.inf]
    for i in range(n):
        f = [_random_float(rng) if i % 3 else specials[(i + k) % len(specials)] for k in range(7)]
        stamp = int(rng.integers(0, wire.STAMP_MAX_NS))  # +1 below: still in range
        health = wire.HEALTH_STATES[i % len(wire.HEALTH_STATES)]
        out += [
            AccelSample(stamp, f[0], "sim", 0.0 if i % 4 else abs(f[5]) % 1.0),
            PositionFix(stamp + 1, f[1], abs(f[2]), f"gps{i}", ("gps", "baro")[i % 2]),
            VelocityFix(stamp + 2, f[3], abs(f[4]), f"vel{i}"),
            Truth(stamp, *(_random_float(rng) for _ in range(4))),
            Estimate(stamp, i, *f[:6], health, approach="closed_loop"),
            Status(
                stamp,
                health,
                {"accel_accepted": i, "aid_rejected_gate": 2 * i},
                None if i % 2 else f[3],
                f[4] if i % 2 else None,
                None,
                {"sim": {"rate_hz": 100.0, "age_s": 0.01}},
                ["reset"] if i % 5 == 0 else [],
            ),
        ]
    return out


def _bits(value: float) -> bytes:
    return struct.pack("<d", value)


def _field_names(sample: Sample) -> tuple[str, ...]:
    """Field names of a sample record (dataclass or named tuple)."""
    if isinstance(sample, tuple):
        return sample._fields
    return tuple(f.name for f in fields(sample))


def _same(a: Any, b: Any) -> bool:
    """Equal, with floats compared bit for bit (NaN == NaN, -0.0 != 0.0)."""
    if isinstance(a, float) and isinstance(b, float):
        return _bits(a) == _bits(b) or (math.isnan(a) and math.isnan(b))
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("topic", sorted(wire.TOPICS))
def test_schemas_are_draft_2020_12_and_closed(topic: str) -> None:
    schema = wire.schema(topic)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["title"] == wire.TOPICS[topic].schema_name
    assert schema["additionalProperties"] is False
    optional = set(wire.OPTIONAL_KEYS.get(topic, ()))
    assert set(schema["required"]) == set(schema["properties"]) - optional
    # the bytes that go into MCAP schema records are this same document
    assert json.loads(wire.schema_bytes(topic)) == schema


def test_every_to_dict_output_validates_and_has_exactly_the_schema_keys(
    rng: np.random.Generator,
) -> None:
    samples = _samples(rng)
    for sample in samples:
        topic = wire.topic_of(sample)
        message = orjson.loads(wire.encode(sample))
        _validator(topic).validate(message)
        # every key of the schema, the optional ones exactly when they are not at their default
        optional = {k for k in wire.OPTIONAL_KEYS.get(topic, ()) if k not in message}
        assert set(message) == set(wire.schema(topic)["properties"]) - optional
        assert ("span_s" in message) == (type(sample) is AccelSample and sample.span_s != 0.0)
        assert ("kind" in message) == (type(sample) is PositionFix and sample.kind != "gps")
    # /navkf/smoothed reuses the Estimate type: an Estimate's own topic is /navkf/estimate
    assert {wire.topic_of(s) for s in samples} == set(wire.TOPICS) - {"/navkf/smoothed"}


def test_status_enum_is_the_health_states() -> None:
    for topic in ("/navkf/estimate", "/navkf/status"):
        enum = wire.schema(topic)["properties"]["status"]["enum"]
        assert tuple(enum) == wire.HEALTH_STATES


def test_round_trip_is_bit_exact(rng: np.random.Generator) -> None:
    checked = 0
    for sample in _samples(rng, 200):
        topic = wire.topic_of(sample)
        back = wire.decode(topic, wire.encode(sample))
        assert type(back) is type(sample)
        for name in _field_names(sample):
            sent, got = getattr(sample, name), getattr(back, name)
            if isinstance(sent, float) and not math.isfinite(sent):
                # null on the wire: NaN for measurements, None for Status's optional numbers
                expected_none = isinstance(sample, Status)
                assert (got is None) if expected_none else math.isnan(got), f"{topic}.{name}"
            else:
                assert _same(sent, got), f"{topic}.{name}: {sent!r} -> {got!r}"
            checked += 1
    assert checked > 1000


def test_non_finite_values_are_null_on_the_wire() -> None:
    message = orjson.loads(wire.encode(AccelSample(5, math.inf, "x")))
    assert message["accel_mps2"] is None
    message = orjson.loads(wire.encode(Estimate(5, 0, math.nan, 1, 2, 3, 4, 5, "invalid")))
    assert message["position_m"] is None and message["velocity_mps"] == 1.0


def test_stamp_splits_into_sec_and_nsec() -> None:
    assert wire.stamp_from_ns(12_345_678_901) == {"sec": 12, "nsec": 345_678_901}
    assert wire.stamp_to_ns({"sec": 12, "nsec": 345_678_901}) == 12_345_678_901


def test_unknown_extra_keys_are_ignored_by_decode_but_rejected_by_the_schema() -> None:
    message = orjson.loads(wire.encode(AccelSample(7, 1.5, "sim")))
    message["future_field"] = 1
    assert wire.from_dict("/navkf/accel", message) == AccelSample(7, 1.5, "sim")
    assert not _validator("/navkf/accel").is_valid(message)


def _good(topic: str) -> dict[str, Any]:
    sample: Sample = {
        "/navkf/accel": AccelSample(1_000_000_123, 0.5, "sim"),
        "/navkf/position": PositionFix(1_000_000_123, 3.0, 2.5, "sim"),
        "/navkf/velocity": VelocityFix(1_000_000_123, -0.5, 0.2, "sim"),
        "/navkf/truth": Truth(1_000_000_123, 1.0, 2.0, 3.0, 4.0),
        "/navkf/estimate": Estimate(1_000_000_123, 3, 1, 2, 3, 4, 5, 6, "ok"),
        "/navkf/smoothed": Estimate(1_000_000_123, 3, 1, 2, 3, 4, 5, 6, "ok"),
        "/navkf/status": Status(1_000_000_123, "degraded", {"accel_accepted": 4}),
    }[topic]
    out: dict[str, Any] = orjson.loads(wire.encode(sample))
    return out


def _with(topic: str, **changes: Any) -> dict[str, Any]:
    message = _good(topic)
    for key, value in changes.items():
        if value is _DROP:
            del message[key]
        else:
            message[key] = value
    return message


_DROP = object()

MALFORMED: list[tuple[str, Any, str, str]] = [
    ("/navkf/accel", _with("/navkf/accel", stamp=_DROP), "bad stamp", "bad_stamp"),
    ("/navkf/accel", _with("/navkf/accel", stamp={"sec": 1, "nsec": 10**9}), "nsec", "bad_stamp"),
    (
        "/navkf/accel",
        _with("/navkf/accel", stamp={"sec": 1.5, "nsec": 0}),
        "integer sec",
        "bad_stamp",
    ),
    (
        "/navkf/accel",
        _with("/navkf/accel", stamp={"sec": True, "nsec": 0}),
        "integer sec",
        "bad_stamp",
    ),
    ("/navkf/accel", _with("/navkf/accel", stamp=[1, 2]), "bad stamp", "bad_stamp"),
    (
        "/navkf/accel",
        _with("/navkf/accel", accel_mps2=_DROP),
        "missing field 'accel_mps2'",
        "bad_field",
    ),
    (
        "/navkf/accel",
        _with("/navkf/accel", accel_mps2="1.0"),
        "'accel_mps2' must be a number",
        "bad_field",
    ),
    (
        "/navkf/accel",
        _with("/navkf/accel", accel_mps2=True),
        "'accel_mps2' must be a number",
        "bad_field",
    ),
    ("/navkf/accel", _with("/navkf/accel", source=3), "'source' must be a string", "bad_field"),
    (
        "/navkf/accel",
        _with("/navkf/accel", schema_version=2),
        "unsupported schema_version 2",
        "schema_version",
    ),
    (
        "/navkf/accel",
        _with("/navkf/accel", schema_version="1"),  # absent means 1; a string is refused
        "unsupported schema_version",
        "schema_version",
    ),
    (
        "/navkf/position",
        _with("/navkf/position", std_m=_DROP),
        "missing field 'std_m'",
        "bad_field",
    ),
    ("/navkf/position", _with("/navkf/position", kind="lidar"), "'kind' must be one", "bad_field"),
    ("/navkf/position", _with("/navkf/position", kind=1), "'kind' must be a string", "bad_field"),
    ("/navkf/accel", _with("/navkf/accel", span_s=-0.1), "'span_s' must be >= 0", "bad_field"),
    ("/navkf/accel", _with("/navkf/accel", span_s=None), "'span_s' must be >= 0", "bad_field"),
    (
        "/navkf/velocity",
        _with("/navkf/velocity", velocity_mps=_DROP),
        "missing field 'velocity_mps'",
        "bad_field",
    ),
    (
        "/navkf/truth",
        _with("/navkf/truth", position_m=None),
        "'position_m' must be a number",
        "bad_field",
    ),
    (
        "/navkf/estimate",
        _with("/navkf/estimate", seq=-1),
        "'seq' must be an integer >= 0",
        "bad_field",
    ),
    ("/navkf/estimate", _with("/navkf/estimate", seq=1.5), "'seq' must be an integer", "bad_field"),
    (
        "/navkf/estimate",
        _with("/navkf/estimate", status="great"),
        "'status' must be one of",
        "bad_field",
    ),
    (
        "/navkf/estimate",
        _with("/navkf/estimate", approach=_DROP),
        "missing field 'approach'",
        "bad_field",
    ),
    ("/navkf/status", _with("/navkf/status", counters={"a": -1}), "counter 'a'", "bad_field"),
    ("/navkf/status", _with("/navkf/status", counters={"a": 1.5}), "counter 'a'", "bad_field"),
    (
        "/navkf/status",
        _with("/navkf/status", counters=[1]),
        "'counters' must be an object",
        "bad_field",
    ),
    ("/navkf/status", _with("/navkf/status", sources={"s": 1}), "'sources'", "bad_field"),
    ("/navkf/status", _with("/navkf/status", events="reset"), "'events'", "bad_field"),
    (
        "/navkf/status",
        _with("/navkf/status", aid_age_s="old"),
        "'aid_age_s' must be a number",
        "bad_field",
    ),
    ("/navkf/status", _with("/navkf/status", status=_DROP), "missing field 'status'", "bad_field"),
    ("/navkf/accel", [1, 2, 3], "not a JSON object", "not_object"),
    # stamps outside the plausible range: well-formed, but no sensor time
    (
        "/navkf/accel",
        _with("/navkf/accel", stamp={"sec": 10**12, "nsec": 0}),
        "out of range",
        "stamp_out_of_range",
    ),
    (
        "/navkf/accel",
        _with("/navkf/accel", stamp={"sec": -1, "nsec": 999_999_999}),
        "out of range",
        "stamp_out_of_range",
    ),
    (
        "/navkf/position",
        _with("/navkf/position", stamp={"sec": 2**32, "nsec": 0}),
        "out of range",
        "stamp_out_of_range",
    ),
    (
        "/navkf/truth",
        _with("/navkf/truth", stamp={"sec": 2**64, "nsec": 0}),
        "out of range",
        "stamp_out_of_range",
    ),
    (
        "/navkf/estimate",
        _with("/navkf/estimate", stamp={"sec": -(2**40), "nsec": 0}),
        "out of range",
        "stamp_out_of_range",
    ),
    (
        "/navkf/status",
        _with("/navkf/status", stamp={"sec": 10**12, "nsec": 5}),
        "out of range",
        "stamp_out_of_range",
    ),
]


@pytest.mark.parametrize(("topic", "message", "reason", "code"), MALFORMED)
def test_malformed_messages_raise_decode_error_with_the_reason(
    topic: str, message: Any, reason: str, code: str
) -> None:
    with pytest.raises(DecodeError, match=None) as info:
        wire.decode(topic, json.dumps(message).encode())  # json: integers past 64 bits too
    assert reason in str(info.value)
    assert str(info.value).startswith(topic)
    assert info.value.reason == code  # what the counters are keyed by
    assert code in wire.DECODE_REASONS
    # the schema agrees that these are not valid messages
    assert not _validator(topic).is_valid(message)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "not valid JSON"),
        (b'{"schema_version": 1, ', "not valid JSON"),
        (b'{"accel_mps2": NaN}', "not valid JSON"),
        (b"\xff\xfe", "not valid JSON"),
    ],
)
def test_undecodable_bytes_raise_decode_error(data: bytes, reason: str) -> None:
    with pytest.raises(DecodeError, match=reason) as info:
        wire.decode("/navkf/accel", data)
    assert info.value.reason == "not_json"


def test_integers_must_be_json_integers() -> None:
    # JSON Schema counts 1.0 as an integer; the contract asks for integer literals (no
    # fraction, no exponent) so 64-bit stamps never pass through a double
    for topic, key in [("/navkf/estimate", "seq"), ("/navkf/accel", "stamp")]:
        value: Any = {"sec": 1.0, "nsec": 0} if key == "stamp" else 1.0
        message = _with(topic, **{key: value})
        with pytest.raises(DecodeError, match="integer"):
            wire.from_dict(topic, message)


def test_unknown_topic_is_a_decode_error() -> None:
    with pytest.raises(DecodeError, match="unknown topic '/navkf/nope'") as info:
        wire.decode("/navkf/nope", wire.encode(AccelSample(1, 1.0)))
    assert info.value.reason == "unknown_topic"


@pytest.mark.parametrize("topic", sorted(wire.TOPICS))
def test_stamp_range_bounds_are_inclusive_and_shared_by_every_topic(topic: str) -> None:
    # the two ends of the range decode; one nanosecond past either end does not
    for stamp_ns in (0, 1, wire.STAMP_MAX_NS):
        message = _with(topic, stamp=wire.stamp_from_ns(stamp_ns))
        assert _validator(topic).is_valid(message)
        assert wire.from_dict(topic, message).stamp_ns == stamp_ns
    assert wire.STAMP_MAX_NS == 4_294_967_295_999_999_999 < 2**63
    for stamp_ns in (-1, wire.STAMP_MAX_NS + 1):
        message = _with(topic, stamp=wire.stamp_from_ns(stamp_ns))
        assert not _validator(topic).is_valid(message)
        with pytest.raises(DecodeError, match="out of range") as info:
            wire.decode(topic, orjson.dumps(message))
        assert info.value.reason == "stamp_out_of_range"


def test_stamp_to_ns_is_the_one_range_check() -> None:
    assert wire.stamp_to_ns({"sec": wire.STAMP_MAX_SEC, "nsec": 999_999_999}) == wire.STAMP_MAX_NS
    with pytest.raises(DecodeError) as info:
        wire.stamp_to_ns({"sec": wire.STAMP_MAX_SEC + 1, "nsec": 0})
    assert info.value.reason == "stamp_out_of_range"
    with pytest.raises(DecodeError) as info:
        wire.stamp_to_ns({"sec": 1})
    assert info.value.reason == "bad_stamp"


def test_the_good_messages_used_above_are_valid() -> None:
    # guards the malformed table: each case differs from a valid message by one change
    for topic in wire.TOPICS:
        message = _good(topic)
        _validator(topic).validate(message)
        assert type(wire.from_dict(topic, message)) is wire.TOPICS[topic].sample_type


def test_numpy_scalars_and_ints_encode_like_python_floats() -> None:
    # drivers and the simulator may hand over numpy values: same bytes as plain Python ones
    plain = [
        AccelSample(5_000_000_001, 0.5, "x"),
        PositionFix(7, 2.0, 2.5, "gps"),
        Estimate(9, 3, 0.1, 1.0, 2.0, 3.0, 4.0, math.nan, "ok"),
        Truth(11, 1.0, -2.0, 0.25, 0.0),
    ]
    numpy_made = [
        AccelSample(np.int64(5_000_000_001), np.float64(0.5), "x"),  # type: ignore[arg-type]
        PositionFix(np.int64(7), 2, np.float32(2.5), "gps"),  # type: ignore[arg-type]
        Estimate(np.int64(9), 3, np.float64(0.1), 1, 2, 3, 4, np.float64("nan"), "ok"),  # type: ignore[arg-type]
        Truth(np.int64(11), np.float64(1.0), -2, np.float32(0.25), 0),  # type: ignore[arg-type]
    ]
    for a, b in zip(plain, numpy_made, strict=True):
        assert wire.encode(b) == wire.encode(a), type(a).__name__
    assert b'"sec":5,"nsec":1' in wire.encode(plain[0])
