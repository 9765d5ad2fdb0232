"""The wire contract field by field: defaults of the optional keys, integers as numbers,
the exact error texts, to_dict's own output (before JSON), stamp edge cases."""

from __future__ import annotations

import math
from typing import Any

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

STAMP = {"sec": 1, "nsec": 123}
STAMP_NS = 1_000_000_123

# the smallest messages each topic accepts: no schema_version, no source, no optional key
MINIMAL: dict[str, dict[str, Any]] = {
    "/navkf/accel": {"stamp": STAMP, "accel_mps2": 0.5},
    "/navkf/position": {"stamp": STAMP, "position_m": 3.0, "std_m": 2.5},
    "/navkf/velocity": {"stamp": STAMP, "velocity_mps": -0.5, "std_mps": 0.2},
    "/navkf/truth": {
        "stamp": STAMP,
        "position_m": 1.0,
        "velocity_mps": 2.0,
        "accel_mps2": 3.0,
        "accel_bias_mps2": 4.0,
    },
    "/navkf/estimate": {
        "stamp": STAMP,
        "seq": 3,
        "position_m": 1.0,
        "velocity_mps": 2.0,
        "accel_bias_mps2": 3.0,
        "position_std_m": 4.0,
        "velocity_std_mps": 5.0,
        "accel_bias_std_mps2": 6.0,
        "status": "ok",
        "approach": "closed_loop",
    },
    "/navkf/status": {
        "stamp": STAMP,
        "status": "degraded",
        "counters": {"accel_accepted": 4},
        "aid_age_s": None,
        "accel_age_s": 0.5,
        "nis_mean": 1.25,
        "sources": {"imu": {"rate_hz": 100.0}},
        "events": ["reset"],
    },
}
MINIMAL["/navkf/smoothed"] = MINIMAL["/navkf/estimate"]

EXPECTED: dict[str, Sample] = {
    "/navkf/accel": AccelSample(STAMP_NS, 0.5, "", 0.0),
    "/navkf/position": PositionFix(STAMP_NS, 3.0, 2.5, "", "gps"),
    "/navkf/velocity": VelocityFix(STAMP_NS, -0.5, 0.2, ""),
    "/navkf/truth": Truth(STAMP_NS, 1.0, 2.0, 3.0, 4.0),
    "/navkf/estimate": Estimate(STAMP_NS, 3, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, "ok", "closed_loop"),
    "/navkf/smoothed": Estimate(STAMP_NS, 3, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, "ok", "closed_loop"),
    "/navkf/status": Status(
        STAMP_NS,
        "degraded",
        {"accel_accepted": 4},
        None,
        0.5,
        1.25,
        {"imu": {"rate_hz": 100.0}},
        ["reset"],
    ),
}


def _msg(topic: str, **changes: Any) -> dict[str, Any]:
    out: dict[str, Any] = orjson.loads(orjson.dumps(MINIMAL[topic]))  # a deep copy
    for key, value in changes.items():
        if value is _DROP:
            out.pop(key, None)
        else:
            out[key] = value
    return out


_DROP = object()


def _error(topic: str, message: Any) -> DecodeError:
    with pytest.raises(DecodeError) as info:
        wire.decode(topic, orjson.dumps(message))
    return info.value


@pytest.mark.parametrize("topic", sorted(wire.TOPICS))
def test_an_absent_schema_version_and_source_mean_1_and_empty(topic: str) -> None:
    sample = wire.decode(topic, orjson.dumps(MINIMAL[topic]))
    assert type(sample) is type(EXPECTED[topic])
    assert sample == EXPECTED[topic]
    # and the explicit version 1 is the same message
    assert wire.from_dict(topic, _msg(topic, schema_version=1)) == EXPECTED[topic]


@pytest.mark.parametrize("topic", ["/navkf/accel", "/navkf/position", "/navkf/velocity"])
def test_a_present_source_is_kept(topic: str) -> None:
    sample = wire.from_dict(topic, _msg(topic, source="drv"))
    assert sample.source == "drv"  # type: ignore[union-attr]
    assert wire.from_dict(topic, _msg(topic, source="")).source == ""  # type: ignore[union-attr]


@pytest.mark.parametrize("topic", sorted(wire.TOPICS))
@pytest.mark.parametrize("version", [True, 1.0, 0, 2, "1", None])
def test_only_the_integer_1_is_schema_version_1(topic: str, version: Any) -> None:
    error = _error(topic, _msg(topic, schema_version=version))
    assert error.reason == "schema_version"
    assert f"unsupported schema_version {version!r} (this reader: 1)" in str(error)


@pytest.mark.parametrize(
    ("topic", "key"),
    [
        ("/navkf/accel", "accel_mps2"),
        ("/navkf/position", "position_m"),
        ("/navkf/position", "std_m"),
        ("/navkf/velocity", "velocity_mps"),
        ("/navkf/velocity", "std_mps"),
        ("/navkf/truth", "position_m"),
        ("/navkf/truth", "accel_bias_mps2"),
        ("/navkf/estimate", "velocity_std_mps"),
        ("/navkf/status", "accel_age_s"),
        ("/navkf/status", "nis_mean"),
        ("/navkf/accel", "span_s"),
    ],
)
def test_integer_numbers_decode_as_floats(topic: str, key: str) -> None:
    sample = wire.from_dict(topic, _msg(topic, **{key: 7}))
    value = getattr(sample, key)
    assert type(value) is float and value == 7.0
    zero = getattr(wire.from_dict(topic, _msg(topic, **{key: 0})), key)
    assert type(zero) is float and zero == 0.0


def test_number_errors_say_whether_null_is_allowed() -> None:
    error = _error("/navkf/position", _msg("/navkf/position", position_m="3"))
    assert str(error) == "/navkf/position: field 'position_m' must be a number or null, got '3'"
    error = _error("/navkf/accel", _msg("/navkf/accel", accel_mps2=[1]))
    assert str(error) == "/navkf/accel: field 'accel_mps2' must be a number or null, got [1]"
    error = _error("/navkf/truth", _msg("/navkf/truth", velocity_mps=None))
    assert str(error) == "/navkf/truth: field 'velocity_mps' must be a number, got None"
    error = _error("/navkf/truth", _msg("/navkf/truth", accel_mps2=True))
    assert str(error) == "/navkf/truth: field 'accel_mps2' must be a number, got True"
    # a status age is null or a number: a string is not a number (null is read before)
    error = _error("/navkf/status", _msg("/navkf/status", nis_mean="x"))
    assert str(error) == "/navkf/status: field 'nis_mean' must be a number, got 'x'"
    for error in (
        _error("/navkf/truth", _msg("/navkf/truth", position_m=_DROP)),
        _error("/navkf/accel", _msg("/navkf/accel", accel_mps2=_DROP)),
    ):
        assert error.reason == "bad_field" and "missing field" in str(error)


@pytest.mark.parametrize("key", ["aid_age_s", "accel_age_s", "nis_mean"])
def test_status_numbers_are_null_or_a_number_but_never_absent(key: str) -> None:
    assert (
        getattr(wire.from_dict("/navkf/status", _msg("/navkf/status", **{key: None})), key) is None
    )
    assert getattr(wire.from_dict("/navkf/status", _msg("/navkf/status", **{key: 2.5})), key) == 2.5
    error = _error("/navkf/status", _msg("/navkf/status", **{key: _DROP}))
    assert str(error) == f"/navkf/status: missing field {key!r}"
    assert error.reason == "bad_field"


def test_a_status_keeps_its_nis_mean_through_the_wire() -> None:
    status = Status(5, "ok", {"a": 1}, 0.25, 0.01, 1.75, {"s": {}}, ["e"])
    message = orjson.loads(wire.encode(status))
    assert message["nis_mean"] == 1.75 and message["aid_age_s"] == 0.25
    assert message["accel_age_s"] == 0.01
    assert wire.decode("/navkf/status", wire.encode(status)) == status
    assert wire.to_dict(Status(5, "ok", nis_mean=math.inf))["nis_mean"] is None


@pytest.mark.parametrize("topic", ["/navkf/status", "/navkf/estimate"])
def test_the_status_word_is_one_of_the_health_states(topic: str) -> None:
    for word in wire.HEALTH_STATES:
        assert wire.from_dict(topic, _msg(topic, status=word)).status == word  # type: ignore[union-attr]
    error = _error(topic, _msg(topic, status="great"))
    assert str(error) == (
        f"{topic}: field 'status' must be one of "
        "ok, degraded, dead_reckoning, invalid, initializing; got 'great'"
    )
    assert error.reason == "bad_field"


def test_position_kind_is_checked_against_the_kinds() -> None:
    assert wire.from_dict("/navkf/position", _msg("/navkf/position", kind="baro")).kind == "baro"  # type: ignore[union-attr]
    error = _error("/navkf/position", _msg("/navkf/position", kind="lidar"))
    assert str(error) == "/navkf/position: field 'kind' must be one of gps, baro; got 'lidar'"


def test_span_s_present_at_zero_and_up_to_its_bound() -> None:
    topic = "/navkf/accel"
    assert wire.from_dict(topic, _msg(topic, span_s=0.0)) == AccelSample(STAMP_NS, 0.5, "", 0.0)
    assert wire.from_dict(topic, _msg(topic, span_s=0.02)).span_s == 0.02  # type: ignore[union-attr]
    big = 999_999_999.5
    assert wire.from_dict(topic, _msg(topic, span_s=big)).span_s == big  # type: ignore[union-attr]
    for bad in (1.0e9, 1.0e9 + 0.5, 1.0e12, -5e-324):
        error = _error(topic, _msg(topic, span_s=bad))
        assert error.reason == "bad_field"
        assert f"field 'span_s' must be >= 0, got {bad!r}" in str(error)


# -- to_dict: the dictionary itself (orjson would write inf and NaN as null anyway) ---------


def test_to_dict_writes_non_finite_numbers_as_none() -> None:
    for value in (math.inf, -math.inf, math.nan):
        assert wire.to_dict(AccelSample(1, value, "x"))["accel_mps2"] is None
        est = wire.to_dict(Estimate(1, 0, value, value, 0.0, 1.0, 1.0, 1.0, "ok"))
        assert est["position_m"] is None and est["velocity_mps"] is None
        pos = wire.to_dict(PositionFix(1, value, value, "g"))
        assert pos["position_m"] is None and pos["std_m"] is None
        vel = wire.to_dict(VelocityFix(1, value, 1.0, "g"))
        assert vel["velocity_mps"] is None and vel["std_mps"] == 1.0
        assert wire.to_dict(Status(1, "ok", aid_age_s=value))["aid_age_s"] is None
    # finite ones go out as they are, -0.0 and subnormals too
    for value in (0.0, -0.0, 5e-324, 1.5, -1.7976931348623157e308):
        out = wire.to_dict(AccelSample(1, value, "x"))["accel_mps2"]
        assert type(out) is float and math.copysign(1.0, out) == math.copysign(1.0, value)
        assert out == value


def test_to_dict_is_the_dictionary_that_encode_writes() -> None:
    samples: list[Sample] = [
        AccelSample(5_000_000_001, 0.5, "x", 0.01),
        PositionFix(7, 2.0, 2.5, "gps", "baro"),
        VelocityFix(8, 1.0, 0.5, "v"),
        Truth(11, 1.0, -2.0, 0.25, 0.0),
        Estimate(9, 3, 0.1, 1.0, 2.0, 3.0, 4.0, 5.0, "ok"),
        Status(12, "ok", {"a": 1}, 0.5, None, 2.0, {"s": {"x": 1}}, ["e"]),
    ]
    for sample in samples:
        d = wire.to_dict(sample)
        assert orjson.dumps(d) == wire.encode(sample)
        assert d["schema_version"] == 1
        assert d["stamp"] == wire.stamp_from_ns(sample.stamp_ns)
    assert wire.to_dict(samples[0]) == {
        "schema_version": 1,
        "stamp": {"sec": 5, "nsec": 1},
        "accel_mps2": 0.5,
        "source": "x",
        "span_s": 0.01,
    }


@pytest.mark.parametrize("thing", [object(), (1, 2.0), {"stamp_ns": 1}, None])
def test_to_dict_and_encode_refuse_what_is_not_a_sample(thing: Any) -> None:
    with pytest.raises(TypeError, match=r"^not a sample: ") as info:
        wire.to_dict(thing)
    assert repr(thing) in str(info.value)
    with pytest.raises(TypeError, match=r"^not a sample: ") as info:
        wire.encode(thing)
    assert repr(thing) in str(info.value)


# -- stamps: which error for which malformed stamp -------------------------------------------


@pytest.mark.parametrize(
    "stamp",
    [{"sec": 1}, {"nsec": 1}, {}, {"sec": None, "nsec": 0}, {"sec": 1, "nsec": None}],
)
def test_a_stamp_without_both_parts_is_bad(stamp: dict[str, Any]) -> None:
    with pytest.raises(DecodeError) as info:
        wire.stamp_to_ns(stamp)
    assert str(info.value) == f"bad stamp {stamp!r}: need {{'sec', 'nsec'}}"
    assert info.value.reason == "bad_stamp"


@pytest.mark.parametrize(
    "stamp",
    [
        {"sec": 0, "nsec": 10**9},
        {"sec": 0, "nsec": -1},
        {"sec": 0.0, "nsec": 0},
        {"sec": wire.STAMP_MAX_SEC, "nsec": -1},
        {"sec": wire.STAMP_MAX_SEC, "nsec": 0.5},
        {"sec": float(wire.STAMP_MAX_SEC), "nsec": 0},
        {"sec": 5, "nsec": "0"},
    ],
)
def test_a_malformed_stamp_at_the_ends_of_the_range_is_bad_not_out_of_range(
    stamp: dict[str, Any],
) -> None:
    with pytest.raises(DecodeError) as info:
        wire.stamp_to_ns(stamp)
    assert info.value.reason == "bad_stamp"
    assert str(info.value) == f"bad stamp {stamp!r}: integer sec and 0 <= nsec < 1e9"


@pytest.mark.parametrize(
    "stamp",
    [
        {"sec": -1, "nsec": 0},
        {"sec": -1.0, "nsec": 0},
        {"sec": wire.STAMP_MAX_SEC + 1, "nsec": -1},
        {"sec": 1.8446744073709552e19, "nsec": 0},
    ],
)
def test_a_stamp_outside_the_range_is_out_of_range(stamp: dict[str, Any]) -> None:
    with pytest.raises(DecodeError) as info:
        wire.stamp_to_ns(stamp)
    assert info.value.reason == "stamp_out_of_range"
    assert str(info.value) == (
        f"stamp {stamp!r} out of range: sec must be in 0..{wire.STAMP_MAX_SEC}"
    )


def test_a_stamp_that_is_not_an_object_is_bad() -> None:
    for stamp in (None, [1, 2], 5, "1.5"):
        with pytest.raises(DecodeError) as info:
            wire.stamp_to_ns(stamp)
        assert str(info.value) == f"bad stamp {stamp!r}: need {{'sec', 'nsec'}}"
        assert info.value.reason == "bad_stamp"
