"""The ``[sources.<name>]`` keys of the mavlink driver: every bad value its own line, exit 2."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from navkf.config.tables import build
from navkf.drivers.mavlink.options import MavlinkOptions
from tests.conftest import run_navkf


def problems(table: dict[str, Any]) -> list[str]:
    out: list[str] = []
    build(MavlinkOptions, table, "sources.fc", out)
    return out


def test_the_defaults_are_the_issue_s() -> None:
    o = MavlinkOptions()
    assert (o.url, o.baud, o.system_id, o.accel, o.axis, o.attitude, o.position) == (
        "udpin:127.0.0.1:14550", 57600, 0, "auto", "up", "auto", "auto"
    )  # fmt: skip
    assert (o.position_std_m, o.line_origin, o.line_bearing_deg) == (2.5, (0.0, 0.0), 0.0)
    assert (o.signing_key, o.allow_unsigned) == ("", ())
    assert o.accel_scale_mps2_per_lsb == pytest.approx(9.80665e-3)


def test_each_numeric_key_out_of_range_is_one_problem() -> None:
    bad = {"baud": 10, "system_id": 256, "max_time_drift_s": 0.0, "position_std_m": 0.0}
    bad |= {"accel_scale_mps2_per_lsb": 2.0, "axis": "sideways", "accel": "IMU"}
    found = problems(bad)
    assert len(found) == 7, found
    for key in (
        "baud",
        "system_id",
        "max_time_drift_s",
        "position_std_m",
        "accel_scale_mps2_per_lsb",
        "axis",
        "accel",
    ):
        assert sum(p.startswith(f"sources.fc.{key}: ") for p in found) == 1, (key, found)


@pytest.mark.parametrize(
    ("table", "why"),
    [
        ({"url": "  "}, "url must name a link"),
        ({"line_origin": [1.0]}, "line_origin must be [lat, lon]"),
        ({"line_origin": [91.0, 0.0]}, "latitude must be within -90 .. 90"),
        ({"line_origin": [0.0, 181.0]}, "longitude must be within -180 .. 180"),
        ({"line_bearing_deg": 400.0}, "line_bearing_deg must be within -360 .. 360"),
        (
            {"signing_key": "k", "allow_unsigned": ["HEARTBEET"]},
            "unknown MAVLink message name(s) 'HEARTBEET'",
        ),
        ({"allow_unsigned": ["HEARTBEAT"]}, "allow_unsigned needs signing_key"),
    ],
)
def test_cross_checks(table: dict[str, Any], why: str) -> None:
    (line,) = problems(table)
    assert why in line and line.startswith("sources.fc: ")


def test_navkf_run_check_validates_and_shows_the_effective_options(tmp_path: Path) -> None:
    good = tmp_path / "good.toml"
    good.write_text(
        '[sources.fc]\ndriver = "mavlink"\nurl = "tcp:127.0.0.1:5760"\n', encoding="utf-8"
    )
    done = run_navkf("run", "--check", "--config", good)
    assert done.returncode == 0, done.stderr
    assert 'url = "tcp:127.0.0.1:5760"' in done.stdout and "max_time_drift_s = 5.0" in done.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[sources.fc]\ndriver = "mavlink"\nbaud = 10\nsystem_id = -1\n', encoding="utf-8"
    )
    done = run_navkf("run", "--check", "--config", bad)
    assert done.returncode == 2
    lines = [line for line in done.stderr.splitlines() if "config error" in line]
    assert len(lines) == 2 and "Traceback" not in done.stderr


# -- the exact text of every cross-check, and both sides of every bound ------------------------

ALLOW_HINT = "(names as in the ardupilotmega/common dialect, e.g. 'HEARTBEAT', 'RADIO_STATUS')"
URL = "url must name a link (udpin:127.0.0.1:14550, /dev/ttyACM0, FILE.tlog)"
UNKNOWN = "allow_unsigned: unknown MAVLink message name(s)"
VERTICAL = "measures the vertical: axis must be up or down, not"


@pytest.mark.parametrize(
    ("table", "line"),
    [
        ({"url": " \t"}, URL),
        (
            {"line_origin": [1.0, 2.0, 3.0]},
            "line_origin must be [lat, lon] in degrees, got [1.0, 2.0, 3.0]",
        ),
        (
            {"signing_key": "k", "allow_unsigned": ["HEARTBEAT", "HEARTBEET", "RADIO_STAT"]},
            f"{UNKNOWN} 'HEARTBEET', 'RADIO_STAT' {ALLOW_HINT}",
        ),
        (
            {"allow_unsigned": ["HEARTBEAT"]},
            "allow_unsigned needs signing_key: without signing every packet is accepted",
        ),
        ({"signing_state": "/var/lib/navkf/fc.json"}, "signing_state needs signing_key"),
        (
            {"aid": ["gps", "baro", "gps_velocity"], "axis": "north"},
            f"aid 'baro', 'gps_velocity' {VERTICAL} 'north'",
        ),
        ({"aid": "baro", "axis": "body_z"}, f"aid 'baro' {VERTICAL} 'body_z'"),
        ({"baro_std_m": 0.0}, "baro_std_m must be in 0.001 .. 1e+04, got 0.0"),
        ({"velocity_std_mps": 10000.5}, "velocity_std_mps must be in 0.001 .. 1e+04, got 10000.5"),
    ],
)
def test_each_cross_check_is_one_line_with_its_whole_text(table: dict[str, Any], line: str) -> None:
    assert problems(table) == [f"sources.fc: {line}"]


def test_an_axis_outside_the_literal_is_refused_by_direct_construction_too() -> None:
    with pytest.raises(ValueError) as info:
        MavlinkOptions(axis="sideways")  # type: ignore[arg-type]
    assert str(info.value) == (
        "axis must be one of up, down, north, east, body_x, body_y, body_z, got 'sideways'"
    )


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("line_origin", (-90.0, -180.0)),
        ("line_origin", (90.0, 180.0)),
        ("line_bearing_deg", -360.0),
        ("line_bearing_deg", 360.0),
        ("baro_std_m", 0.001),
        ("baro_std_m", 1e4),
        ("velocity_std_mps", 0.001),
        ("velocity_std_mps", 1e4),
    ],
)
def test_the_ranges_include_both_ends(key: str, value: Any) -> None:
    assert problems({key: list(value) if isinstance(value, tuple) else value}) == []
    assert getattr(MavlinkOptions(**{key: value}), key) == value


LAT = "line_origin latitude must be within -90 .. 90 deg, got"
LON = "line_origin longitude must be within -180 .. 180 deg, got"
BEARING = "line_bearing_deg must be within -360 .. 360 deg, got"
SIGMA = "must be in 0.001 .. 1e+04, got"


@pytest.mark.parametrize(
    ("key", "value", "line"),
    [
        ("line_origin", [-90.000001, 0.0], f"{LAT} -90.000001"),
        ("line_origin", [90.000001, 0.0], f"{LAT} 90.000001"),
        ("line_origin", [0.0, -180.000001], f"{LON} -180.000001"),
        ("line_origin", [0.0, 180.000001], f"{LON} 180.000001"),
        ("line_bearing_deg", -360.000001, f"{BEARING} -360.000001"),
        ("line_bearing_deg", 360.000001, f"{BEARING} 360.000001"),
        ("baro_std_m", 0.000999, f"baro_std_m {SIGMA} 0.000999"),
        ("baro_std_m", 10000.001, f"baro_std_m {SIGMA} 10000.001"),
        ("velocity_std_mps", 0.000999, f"velocity_std_mps {SIGMA} 0.000999"),
        ("velocity_std_mps", 10000.001, f"velocity_std_mps {SIGMA} 10000.001"),
    ],
)
def test_just_outside_either_end_is_one_problem(key: str, value: Any, line: str) -> None:
    assert problems({key: value}) == [f"sources.fc: {line}"]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("key", ["baro_std_m", "velocity_std_mps"])
def test_an_aid_sigma_must_be_finite(key: str, value: float) -> None:
    assert problems({key: value}) == [f"sources.fc: {key} must be in 0.001 .. 1e+04, got {value!r}"]


def test_the_aid_kinds_are_kept_as_one_tuple() -> None:
    assert MavlinkOptions().aid == ("gps",)
    assert MavlinkOptions(aid="baro").aid == ("baro",)
    assert MavlinkOptions(aid=["gps_velocity", "gps"]).aid == ("gps_velocity", "gps")  # type: ignore[arg-type]


@pytest.mark.parametrize("axis", ["up", "down"])
def test_vertical_aids_are_accepted_on_a_vertical_axis(axis: str) -> None:
    table = {"aid": ["baro", "gps_velocity", "gps"], "axis": axis}
    assert problems(table) == []
    o = MavlinkOptions(aid=("baro", "gps_velocity", "gps"), axis=axis)  # type: ignore[arg-type]
    assert (o.aid, o.axis) == (("baro", "gps_velocity", "gps"), axis)


@pytest.mark.parametrize("axis", ["north", "east", "body_x", "body_y", "body_z"])
def test_gps_alone_is_accepted_on_a_horizontal_axis(axis: str) -> None:
    assert problems({"aid": "gps", "axis": axis}) == []
    assert MavlinkOptions(aid="gps", axis=axis).aid == ("gps",)  # type: ignore[arg-type]


def test_signing_state_and_allow_unsigned_are_accepted_with_a_key() -> None:
    table = {"signing_key": "k", "signing_state": "/tmp/s.json", "allow_unsigned": ["RADIO_STATUS"]}
    assert problems(table) == []
    o = MavlinkOptions(
        signing_key="k", signing_state="/tmp/s.json", allow_unsigned=("RADIO_STATUS",)
    )
    assert (o.signing_key, o.signing_state, o.allow_unsigned) == (
        "k",
        "/tmp/s.json",
        ("RADIO_STATUS",),
    )
