"""What the flight-log importers share: the ``aid`` option, the mapping options and LineMapper.

Module-level checks on numbers built here; the oracle of each mapped value is
:mod:`navkf.drivers.axis` (itself checked in ``tests/drivers/test_axis.py``) or arithmetic
done in the test. The importers' readings of real logs are in
``tests/drivers/test_flightlog_aids.py``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import orjson
import pytest

from navkf.core.samples import AccelSample, PositionFix, VelocityFix
from navkf.drivers.axis import (
    G_MPS2,
    LEVEL,
    dcm_from_euler,
    dcm_from_quaternion,
    kinematic_accel_mps2,
    line_position_m,
)
from navkf.drivers.flightlog import (
    DEFAULT_VERTICAL_AIDS,
    FlightLogOptions,
    LineMapper,
    aid_kinds,
    json_raw_topic,
    resolve_aids,
)
from navkf.drivers.importer import ImportRecord, LogImporter, RawTopic

NAN, INF = math.nan, math.inf
KINDS_SAID = "aid must be one of 'gps', 'baro', 'gps_velocity', or a list of them"
LEVEL_EVENT = "attitude = 'level': the vehicle is taken as level"
NO_ATTITUDE_EVENT = (
    "no attitude in the log: the vehicle is taken as level "
    "(the vertical then reads G·(1 - cos tilt) too little when tilted)"
)
# what a level accelerometer at rest reads (FRD): 1 g up, i.e. -G along body z
AT_REST = (0.0, 0.0, -G_MPS2)


class Importer(LogImporter):
    driver = "test"

    @property
    def raw_topics(self) -> tuple[RawTopic, ...]:
        return ()

    def records(self) -> Iterator[ImportRecord]:
        return iter(())


def opts(**options: Any) -> FlightLogOptions:
    return FlightLogOptions(**options)


def mapper(has_attitude: bool = True, **options: Any) -> tuple[LineMapper, Importer]:
    imp = Importer("x.log", source="fc")
    return LineMapper(opts(**options), imp, has_attitude), imp


# -- the aid option ---------------------------------------------------------------------------
def test_aid_kinds_forms() -> None:
    assert aid_kinds(None) is None
    assert aid_kinds("baro") == ("baro",)
    assert aid_kinds(["gps_velocity", "gps"]) == ("gps_velocity", "gps")
    assert aid_kinds(("gps", "baro", "gps_velocity")) == ("gps", "baro", "gps_velocity")


@pytest.mark.parametrize(
    ("value", "said"),
    [
        ([], f"{KINDS_SAID}; an empty list is not an aid kind"),
        ((), f"{KINDS_SAID}; an empty list is not an aid kind"),
        ("GPS", f"{KINDS_SAID}; 'GPS' is not an aid kind"),
        ("", f"{KINDS_SAID}; '' is not an aid kind"),
        (["gps", "bar", "velocity"], f"{KINDS_SAID}; 'bar', 'velocity' is not an aid kind"),
        (["baro", "gps", "baro"], "aid lists a kind twice: ['baro', 'gps', 'baro']"),
    ],
)
def test_aid_kinds_errors(value: str | list[str], said: str) -> None:
    with pytest.raises(ValueError) as info:
        aid_kinds(value)
    assert str(info.value) == said


def test_resolve_aids_defaults_and_notes() -> None:
    every = {"gps", "baro", "gps_velocity"}
    assert DEFAULT_VERTICAL_AIDS == ("gps", "baro", "gps_velocity")
    for axis in ("up", "down"):
        assert resolve_aids(opts(axis=axis), every) == (DEFAULT_VERTICAL_AIDS, [])
        assert resolve_aids(opts(axis=axis), {"baro"}) == (("baro",), [])
        assert resolve_aids(opts(axis=axis), set()) == ((), [])
    for axis in ("north", "east", "body_x", "body_y", "body_z"):
        assert resolve_aids(opts(axis=axis), every) == (("gps",), [])
        assert resolve_aids(opts(axis=axis), {"baro"}) == ((), [])
    asked = opts(aid=["gps_velocity", "baro", "gps"])
    assert resolve_aids(asked, every) == (("gps_velocity", "baro", "gps"), [])
    assert resolve_aids(asked, {"gps"}) == (
        ("gps",),
        [
            "aid 'gps_velocity' asked for, but the log has none",
            "aid 'baro' asked for, but the log has none",
        ],
    )
    assert resolve_aids(opts(axis="north", aid="gps"), set()) == (
        (),
        ["aid 'gps' asked for, but the log has none"],
    )


# -- the options -------------------------------------------------------------------------------
def test_option_defaults() -> None:
    o = opts()
    assert (o.axis, o.attitude, o.aid, o.raw) == ("up", "auto", None, "read")
    assert (o.position_std_m, o.baro_std_m, o.velocity_std_mps) == (2.5, 2.0, 0.5)
    assert (o.line_origin, o.line_bearing_deg) == (None, 0.0)
    assert opts(aid="gps").aid == ("gps",)
    assert opts(aid=["baro", "gps"]).aid == ("baro", "gps")


@pytest.mark.parametrize(
    "options",
    [
        {"baro_std_m": 1e-3},
        {"baro_std_m": 1e4},
        {"velocity_std_mps": 1e-3},
        {"velocity_std_mps": 1e3},
        {"line_bearing_deg": -360.0},
        {"line_bearing_deg": 360.0},
        {"line_origin": (90.0, 180.0)},
        {"line_origin": (-90.0, -180.0)},
        {"axis": "north", "aid": "gps"},
        {"axis": "down", "aid": ["baro", "gps_velocity"]},
        {"axis": "body_y"},
    ],
)
def test_options_at_the_edges_of_their_ranges(options: dict[str, object]) -> None:
    FlightLogOptions(**options)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("options", "said"),
    [
        (
            {"axis": "sideways"},
            "axis must be one of up, down, north, east, body_x, body_y, body_z, got 'sideways'",
        ),
        ({"baro_std_m": 0.0009}, "baro_std_m must be in 0.001 .. 1e+04 m, got 0.0009"),
        ({"baro_std_m": 10000.5}, "baro_std_m must be in 0.001 .. 1e+04 m, got 10000.5"),
        ({"baro_std_m": INF}, "baro_std_m must be in 0.001 .. 1e+04 m, got inf"),
        ({"baro_std_m": NAN}, "baro_std_m must be in 0.001 .. 1e+04 m, got nan"),
        (
            {"velocity_std_mps": 0.0009},
            "velocity_std_mps must be in 0.001 .. 1e+03 m/s, got 0.0009",
        ),
        (
            {"velocity_std_mps": 1000.5},
            "velocity_std_mps must be in 0.001 .. 1e+03 m/s, got 1000.5",
        ),
        ({"velocity_std_mps": INF}, "velocity_std_mps must be in 0.001 .. 1e+03 m/s, got inf"),
        ({"line_bearing_deg": -360.5}, "line_bearing_deg must be in -360 .. 360 deg, got -360.5"),
        ({"line_bearing_deg": 360.5}, "line_bearing_deg must be in -360 .. 360 deg, got 360.5"),
        ({"line_bearing_deg": NAN}, "line_bearing_deg must be in -360 .. 360 deg, got nan"),
        ({"aid": "bar"}, f"{KINDS_SAID}; 'bar' is not an aid kind"),
        (
            {"axis": "east", "aid": ["gps", "baro", "gps_velocity"]},
            "aid 'baro', 'gps_velocity' measures the vertical: axis must be up or down, not 'east'",
        ),
        (
            {"axis": "body_x", "aid": "baro"},
            "aid 'baro' measures the vertical: axis must be up or down, not 'body_x'",
        ),
    ],
)
def test_each_bad_option_is_said(options: dict[str, object], said: str) -> None:
    with pytest.raises(ValueError) as info:
        FlightLogOptions(**options)  # type: ignore[arg-type]
    assert str(info.value) == said


@pytest.mark.parametrize(
    "origin",
    [
        (90.5, 0.0),
        (-90.5, 0.0),
        (0.0, 180.5),
        (0.0, -180.5),
        (NAN, 0.0),
        (1.0,),
        (1.0, 2.0, 3.0),
    ],
)
def test_a_bad_line_origin_is_said(origin: tuple[float, ...]) -> None:
    with pytest.raises(ValueError) as info:
        FlightLogOptions(axis="north", line_origin=origin)  # type: ignore[arg-type]
    assert str(info.value) == (
        "line_origin must be [lat, lon] in degrees (|lat| <= 90, |lon| <= 180), "
        f"got {list(origin)!r}"
    )


def test_every_problem_is_said_at_once() -> None:
    with pytest.raises(ValueError) as info:
        FlightLogOptions(axis="north", baro_std_m=0.0, aid="baro", line_bearing_deg=400.0)
    assert str(info.value) == (
        "baro_std_m must be in 0.001 .. 1e+04 m, got 0.0; "
        "line_bearing_deg must be in -360 .. 360 deg, got 400.0; "
        "aid 'baro' measures the vertical: axis must be up or down, not 'north'"
    )


def test_json_raw_topic_declares_every_field() -> None:
    topic = json_raw_topic("/dataflash/GPS", "dataflash.GPS", ["TimeUS", "Lat"])
    assert (topic.topic, topic.schema_name) == ("/dataflash/GPS", "dataflash.GPS")
    assert (topic.schema_encoding, topic.message_encoding) == ("jsonschema", "json")
    assert orjson.loads(topic.schema_data) == {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "dataflash.GPS",
        "type": "object",
        "properties": {
            "TimeUS": {"type": ["number", "string", "null"]},
            "Lat": {"type": ["number", "string", "null"]},
        },
    }


# -- LineMapper: attitude ---------------------------------------------------------------------
def test_the_level_assumption_is_said_once_and_only_when_made() -> None:
    m, imp = mapper(attitude="level")
    assert m.level and m.c_bn == LEVEL and imp.events == [LEVEL_EVENT]
    m, imp = mapper(has_attitude=False)
    assert m.level and m.c_bn == LEVEL and imp.events == [NO_ATTITUDE_EVENT]
    m, imp = mapper(has_attitude=False, attitude="level")
    assert imp.events == [LEVEL_EVENT]
    m, imp = mapper()
    assert not m.level and m.c_bn is None and imp.events == []


def test_accel_before_the_first_attitude_is_rejected_then_rotated() -> None:
    m, imp = mapper()
    assert m.accel(1, *AT_REST) is None
    assert m.accel(2, *AT_REST) is None
    assert imp.rejected_by_reason == {"no_attitude_yet": 2} and imp.counters["rejected"] == 2
    m.euler_deg(30.0, -20.0, 30.0)
    c = dcm_from_euler(math.radians(30.0), math.radians(-20.0), math.radians(30.0))
    f = (1.0, -2.0, -9.0)
    sample = m.accel(3, *f, span_s=0.004)
    assert sample == AccelSample(3, kinematic_accel_mps2(f, c, "up"), "fc", 0.004)
    assert sample.accel_mps2 != pytest.approx(kinematic_accel_mps2(f, LEVEL, "up"), abs=1.0)
    assert imp.counters["mapped"] == 1 and imp.counters["rejected"] == 2


def test_a_quaternion_attitude_and_a_bad_one() -> None:
    m, imp = mapper()
    q = (0.9, 0.1, -0.2, 0.3)
    m.quaternion(*q)
    f = (0.5, 1.0, -9.5)
    got = m.accel(1, *f)
    assert got is not None
    assert got.accel_mps2 == kinematic_accel_mps2(f, dcm_from_quaternion(*q), "up")
    m.quaternion(0.0, 0.0, 0.0, 0.0)  # no direction: refused, the last attitude kept
    m.quaternion(NAN, 0.0, 0.0, 1.0)
    assert imp.rejected_by_reason == {"bad_attitude": 2}
    kept = m.accel(2, *f)
    assert kept is not None and kept.accel_mps2 == got.accel_mps2


@pytest.mark.parametrize("bad", [(NAN, 0.0, 0.0), (0.0, INF, 0.0), (0.0, 0.0, -INF)])
def test_a_non_finite_euler_attitude_is_refused(bad: tuple[float, float, float]) -> None:
    m, imp = mapper()
    m.euler_deg(*bad)
    assert m.c_bn is None and imp.rejected_by_reason == {"bad_attitude": 1}
    m.euler_deg(0.0, 0.0, 90.0)
    m.euler_deg(*bad)
    assert imp.rejected_by_reason == {"bad_attitude": 2}
    assert m.c_bn == dcm_from_euler(0.0, 0.0, math.radians(90.0))  # the last good one kept


def test_a_level_mapper_ignores_the_logged_attitude() -> None:
    for level in (mapper(attitude="level"), mapper(has_attitude=False)):
        m, imp = level
        m.euler_deg(20.0, 10.0, 0.0)
        m.quaternion(0.0, 1.0, 0.0, 0.0)
        m.euler_deg(NAN, 0.0, 0.0)  # not even checked
        m.quaternion(0.0, 0.0, 0.0, 0.0)
        assert m.c_bn == LEVEL and imp.rejected_by_reason == {}
        got = m.accel(5, 0.0, 0.0, -G_MPS2 - 1.0)
        assert got is not None and got.accel_mps2 == pytest.approx(1.0)
        assert got == AccelSample(5, got.accel_mps2, "fc", 0.0)


def test_accel_along_each_axis_and_a_non_finite_reading() -> None:
    f = (1.0, 2.0, -G_MPS2)
    for axis, expected in (
        ("up", 0.0),
        ("down", 0.0),
        ("north", 1.0),
        ("east", 2.0),
        ("body_x", 1.0),
        ("body_y", 2.0),
        ("body_z", 0.0),
    ):
        m, _ = mapper(has_attitude=False, axis=axis)
        got = m.accel(1, *f)
        assert got is not None and got.accel_mps2 == pytest.approx(expected, abs=1e-12), axis
    m, _ = mapper(has_attitude=False, axis="north", line_bearing_deg=90.0)
    got = m.accel(1, *f)
    assert got is not None and got.accel_mps2 == pytest.approx(2.0)  # the line points east
    m, imp = mapper(has_attitude=False)
    assert m.accel(1, NAN, 0.0, -G_MPS2) is None and m.accel(2, 0.0, INF, 0.0) is None
    assert imp.rejected_by_reason == {"nonfinite_accel": 2} and imp.counters["mapped"] == 0
    for k in range(3):
        assert m.accel(10 + k, *f) is not None
    assert imp.counters["mapped"] == 3 and imp.counters["rejected"] == 2


# -- LineMapper: aids -------------------------------------------------------------------------
def test_gnss_on_a_vertical_axis_is_the_altitude_with_its_vertical_sigma() -> None:
    m, imp = mapper()
    assert m.gnss(1, NAN, NAN, 584.5, 1.5, 9.0) == PositionFix(1, 584.5, 1.5, "fc")
    assert m.origin is None and imp.events == []  # no line origin on a vertical axis
    for bad in (0.0, -1.0, NAN):
        assert m.gnss(2, 0.0, 0.0, 10.0, bad, 1.0) == PositionFix(2, 10.0, 2.5, "fc")
    assert m.gnss(3, 0.0, 0.0, 10.0, 1e-6, 0.0) == PositionFix(3, 10.0, 1e-6, "fc")
    assert imp.counters["std_default"] == 3
    assert m.gnss(4, 0.0, 0.0, NAN, 1.0, 1.0) is None
    assert m.gnss(5, 0.0, 0.0, INF, 1.0, 1.0) is None
    assert imp.rejected_by_reason == {"nonfinite_fix": 2}
    assert imp.counters["mapped"] == imp.counters["aid.gps"] == 5
    m, _ = mapper(axis="down", position_std_m=4.0)
    assert m.gnss(1, 0.0, 0.0, 584.5, NAN, 1.0) == PositionFix(1, -584.5, 4.0, "fc")


def test_gnss_on_a_horizontal_line_from_the_first_fix() -> None:
    lat0, lon0 = -35.3632621, 149.1652374
    m, imp = mapper(axis="north")
    first = m.gnss(1, lat0, lon0, NAN, 0.5, 1.2)  # the altitude is not needed here
    assert first == PositionFix(1, 0.0, 1.2, "fc")
    assert imp.events == ["line_origin set to the first fix: [-35.3632621, 149.1652374]"]
    moved = m.gnss(2, lat0 + 1e-4, lon0 + 1e-4, 0.0, 0.5, NAN)
    expected = line_position_m(lat0 + 1e-4, lon0 + 1e-4, 0.0, "north", (lat0, lon0))
    assert moved == PositionFix(2, expected, 2.5, "fc") and 11.0 < expected < 11.2
    assert len(imp.events) == 1 and imp.counters["std_default"] == 1
    assert m.gnss(3, NAN, lon0, 0.0, 1.0, 1.0) is None
    assert m.gnss(4, lat0, INF, 0.0, 1.0, 1.0) is None
    assert imp.rejected_by_reason == {"nonfinite_fix": 2}
    # a configured origin and bearing: no event, the line through it
    m, imp = mapper(axis="east", line_origin=(lat0, lon0), line_bearing_deg=30.0)
    got = m.gnss(1, lat0 + 1e-4, lon0, 0.0, 1.0, 1.0)
    along = line_position_m(lat0 + 1e-4, lon0, 0.0, "east", (lat0, lon0), 30.0)
    assert got == PositionFix(1, along, 1.0, "fc") and along == pytest.approx(-5.547, abs=1e-3)
    assert imp.events == []


def test_gnss_on_a_body_axis_is_the_rail_at_its_bearing() -> None:
    lat0, lon0 = 45.0, 7.0
    m, _ = mapper(axis="body_x", line_bearing_deg=90.0, line_origin=(lat0, lon0))
    assert m.aid_axis == "north"
    got = m.gnss(1, lat0, lon0 + 1e-3, 100.0, 1.0, 0.7)
    along = line_position_m(lat0, lon0 + 1e-3, 0.0, "north", (lat0, lon0), 90.0)
    assert got == PositionFix(1, along, 0.7, "fc") and 78.0 < along < 80.0
    m, _ = mapper(axis="body_z")
    assert m.aid_axis == "north"


def test_baro_is_the_altitude_along_the_axis_with_baro_std() -> None:
    m, imp = mapper(baro_std_m=0.8)
    assert m.baro(1, 123.5) == PositionFix(1, 123.5, 0.8, "fc", "baro")
    assert m.baro(2, NAN) is None and m.baro(3, -INF) is None
    assert imp.rejected_by_reason == {"nonfinite_baro": 2}
    assert imp.counters["mapped"] == imp.counters["aid.baro"] == 1
    assert imp.counters["aid.gps"] == 0
    m, _ = mapper(axis="down")
    assert m.baro(1, 123.5) == PositionFix(1, -123.5, 2.0, "fc", "baro")


def test_velocity_is_up_positive_along_up_with_its_sigma() -> None:
    m, imp = mapper(velocity_std_mps=0.9)
    assert m.velocity(1, 1.5, 0.3) == VelocityFix(1, -1.5, 0.3, "fc")  # 1.5 m/s down
    for bad in (0.0, -0.1, NAN):
        assert m.velocity(2, -2.0, bad) == VelocityFix(2, 2.0, 0.9, "fc")
    assert m.velocity(3, 0.0, 1e-6) == VelocityFix(3, 0.0, 1e-6, "fc")
    assert imp.counters["velocity_std_default"] == 3
    assert m.velocity(4, NAN, 0.3) is None and m.velocity(5, INF, 0.3) is None
    assert imp.rejected_by_reason == {"nonfinite_velocity": 2}
    assert imp.counters["mapped"] == imp.counters["aid.gps_velocity"] == 5
    m, _ = mapper(axis="down")
    assert m.velocity(1, 1.5, 0.3) == VelocityFix(1, 1.5, 0.3, "fc")
