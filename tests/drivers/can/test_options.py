"""`[sources.<name>]` of the `can` driver: the issue's keys, defaults, every problem reported."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from navkf.drivers import make_driver
from navkf.drivers.can.driver import CanDriver
from navkf.drivers.can.options import AccelMapping, CanOptions, PositionMapping, parse_can_options
from navkf.errors import ConfigError
from tests.conftest import run_navkf


def test_defaults_are_the_issues() -> None:
    o = parse_can_options({}, "can")
    assert (o.interface, o.channel, o.bitrate, o.options, o.protocol, o.dbc) == (
        "socketcan",
        "vcan0",
        0,
        {},
        "dbc",
        "",
    )
    assert o.accel == AccelMapping("NAVKF_ACCEL", "ACCEL_X", 1.0, 1)
    assert o.position == PositionMapping("NAVKF_POSITION", "POSITION", "POSITION_STD", 1.0)
    assert o.stamp_signal == "" and o.node_id == 0 and o.axis == "up"


def test_tables_and_bus_options_are_taken() -> None:
    o = parse_can_options(
        {
            "interface": "slcan",
            "channel": "/dev/ttyACM0",
            "bitrate": 500_000,
            "options": {"tty_baudrate": 115200, "sleep_after_open": 0},
            "accel": {"message": "IMU", "signal": "AX", "scale_to_si": 0.00980665, "sign": -1},
            "position": {"message": "GNSS", "signal": "P", "std_signal": ""},
            "stamp_signal": "T_us",
            "protocol": "dronecan",
            "node_id": 42,
        },
        "veh",
    )
    assert o.options == {"tty_baudrate": 115200, "sleep_after_open": 0}
    assert o.accel == AccelMapping("IMU", "AX", 0.00980665, -1)
    assert o.position.std_signal == "" and o.position.scale_to_si == 1.0
    assert (o.bitrate, o.protocol, o.node_id) == (500_000, "dronecan", 42)


def test_every_problem_is_reported_with_its_key() -> None:
    with pytest.raises(ConfigError) as info:
        parse_can_options(
            {
                "interface": "socketcann",
                "bitrate": -1,
                "options": {"channel": "x"},
                "protocol": "j1939",
                "accel": {"message": "A", "signal": "S", "sign": 2, "scale_to_si": 0.0},
                "position": {"signal": " P"},
                "node_id": 200,
                "stamp": "T",
                "position_std_m": -1.0,
            },
            "can",
        )
    text = "\n".join(info.value.problems)
    for expected in (
        "sources.can.stamp: unknown key",
        "sources.can.protocol: expected one of ['dbc', 'dronecan'], got 'j1939'",
        "sources.can.accel: scale_to_si must be finite and non-zero, got 0.0",
        "sources.can.position: signal must be a non-empty name without surrounding spaces",
        "sources.can.position_std_m: must be >= 0.001",
    ):
        assert expected in text, text
    # the checks that need the whole table: one line, every problem named
    with pytest.raises(ConfigError) as info:
        parse_can_options(
            {"interface": "socketcann", "bitrate": -1, "options": {"channel": "x"}, "node_id": 200},
            "can",
        )
    (line,) = info.value.problems
    assert line.startswith("sources.can: interface 'socketcann' is not a python-can interface")
    for part in ("bitrate must be >= 0", "options must not repeat channel", "node_id must be 0"):
        assert part in line


def test_the_driver_validates_at_construction_without_opening_the_bus(tmp_path: Path) -> None:
    # channel names a device that does not exist: constructing (navkf run --check) is fine
    driver = make_driver("can", source="can", interface="slcan", channel=str(tmp_path / "none"))
    assert isinstance(driver, CanDriver) and driver.bus_state == "closed"
    with pytest.raises(ConfigError, match="no message 'X'"):
        make_driver("can", source="can", accel={"message": "X"})


def test_navkf_run_check_prints_every_key_and_refuses_a_bad_one(tmp_path: Path) -> None:
    good = tmp_path / "good.toml"
    good.write_text('[sources.can]\ndriver = "can"\nstamp_signal = "TIMESTAMP"\n', "utf-8")
    done = run_navkf("run", "--config", good, "--check")
    assert done.returncode == 0, done.stderr
    for key in (
        'interface = "socketcan"',
        'channel = "vcan0"',
        "bitrate = 0",
        'protocol = "dbc"',
        'dbc = ""',
        'stamp_signal = "TIMESTAMP"',
        "[sources.can.accel]",
        'message = "NAVKF_ACCEL"',
        "[sources.can.position]",
        'std_signal = "POSITION_STD"',
    ):
        assert key in done.stdout, done.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[sources.can]\ndriver = "can"\ndbc = "nothere.dbc"\nbitrate = "fast"\n', "utf-8"
    )
    done = run_navkf("run", "--config", bad, "--check")
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    assert "sources.can.bitrate: expected an integer" in done.stderr


def test_frozen_options() -> None:
    o = CanOptions()
    with pytest.raises(AttributeError):
        o.channel = "can0"  # type: ignore[misc]


# -- every check, exactly: the texts a user reads, both sides of every bound -------------------

NAME = "must be a non-empty name without surrounding spaces"
SCALE = "scale_to_si must be finite and non-zero, got"
INTERFACES = (
    "canalystii, cantact, etas, gs_usb, iscan, ixxat, kvaser, neousys, neovi, nican, nixnet, "
    "pcan, robotell, seeedstudio, serial, slcan, socketcan, socketcand, systec, udp_multicast, "
    "usb2can, vector, virtual"
)


def problems_of(table: dict[str, object], source: str = "can") -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_can_options(table, source)
    assert str(info.value) == "; ".join(info.value.problems)
    return info.value.problems


@pytest.mark.parametrize(
    ("mapping", "problem"),
    [
        ({"message": ""}, f"message {NAME}"),
        ({"message": " IMU"}, f"message {NAME}"),
        ({"message": "IMU "}, f"message {NAME}"),
        ({"signal": ""}, f"signal {NAME}"),
        ({"signal": "\tAX"}, f"signal {NAME}"),
        ({"signal": "AX\n"}, f"signal {NAME}"),
        ({"scale_to_si": 0.0}, f"{SCALE} 0.0"),
        ({"scale_to_si": -0.0}, f"{SCALE} -0.0"),
        ({"scale_to_si": math.inf}, f"{SCALE} inf"),
        ({"scale_to_si": -math.inf}, f"{SCALE} -inf"),
        ({"scale_to_si": math.nan}, f"{SCALE} nan"),
        ({"sign": 0}, "sign must be 1 or -1, got 0"),
        ({"sign": 2}, "sign must be 1 or -1, got 2"),
        ({"sign": -2}, "sign must be 1 or -1, got -2"),
    ],
)
def test_a_bad_accel_mapping_is_one_exact_line(mapping: dict[str, object], problem: str) -> None:
    assert problems_of({"accel": mapping}, "veh") == [f"sources.veh.accel: {problem}"]


@pytest.mark.parametrize(
    ("mapping", "expected"),
    [
        ({"scale_to_si": -9.80665, "sign": 1}, AccelMapping("NAVKF_ACCEL", "ACCEL_X", -9.80665, 1)),
        ({"scale_to_si": 1e-300, "sign": -1}, AccelMapping("NAVKF_ACCEL", "ACCEL_X", 1e-300, -1)),
        ({"message": "A B", "signal": "x"}, AccelMapping("A B", "x", 1.0, 1)),
        ({"scale_to_si": 3}, AccelMapping("NAVKF_ACCEL", "ACCEL_X", 3.0, 1)),
    ],
)
def test_an_accel_mapping_in_range_is_taken(
    mapping: dict[str, object], expected: AccelMapping
) -> None:
    accel = parse_can_options({"accel": mapping}, "can").accel
    assert accel == expected and type(accel.scale_to_si) is float


@pytest.mark.parametrize(
    ("mapping", "problem"),
    [
        ({"message": ""}, f"message {NAME}"),
        ({"message": "GNSS "}, f"message {NAME}"),
        ({"signal": ""}, f"signal {NAME}"),
        ({"signal": " P"}, f"signal {NAME}"),
        ({"std_signal": " S"}, f"std_signal {NAME}"),
        ({"std_signal": "S "}, f"std_signal {NAME}"),
        ({"std_signal": " "}, f"std_signal {NAME}"),
        ({"scale_to_si": 0.0}, f"{SCALE} 0.0"),
        ({"scale_to_si": math.inf}, f"{SCALE} inf"),
        ({"scale_to_si": math.nan}, f"{SCALE} nan"),
    ],
)
def test_a_bad_position_mapping_is_one_exact_line(mapping: dict[str, object], problem: str) -> None:
    assert problems_of({"position": mapping}) == [f"sources.can.position: {problem}"]


def test_a_position_mapping_may_carry_no_std_signal_and_any_nonzero_scale() -> None:
    o = parse_can_options({"position": {"std_signal": "", "scale_to_si": -0.01}}, "can")
    assert o.position == PositionMapping("NAVKF_POSITION", "POSITION", "", -0.01)
    o = parse_can_options({"position": {"message": "G", "signal": "P", "std_signal": "S"}}, "c")
    assert o.position == PositionMapping("G", "P", "S", 1.0)


def test_the_mappings_refuse_bad_values_when_built_directly() -> None:
    with pytest.raises(ValueError) as info:
        AccelMapping(message="")
    assert str(info.value) == f"message {NAME}"
    with pytest.raises(ValueError) as info:
        AccelMapping(sign=0)
    assert str(info.value) == "sign must be 1 or -1, got 0"
    with pytest.raises(ValueError) as info:
        PositionMapping(std_signal=" S")
    assert str(info.value) == f"std_signal {NAME}"


@pytest.mark.parametrize(
    ("table", "problem"),
    [
        (
            {"interface": "socketcann"},
            f"interface 'socketcann' is not a python-can interface ({INTERFACES})",
        ),
        ({"interface": ""}, f"interface '' is not a python-can interface ({INTERFACES})"),
        ({"channel": ""}, "channel must not be empty"),
        ({"bitrate": -1}, "bitrate must be >= 0 and <= 10000000, got -1"),
        ({"bitrate": 10_000_001}, "bitrate must be >= 0 and <= 10000000, got 10000001"),
        ({"options": 5}, "options must be a table of python-can Bus keyword arguments"),
        ({"options": ["a"]}, "options must be a table of python-can Bus keyword arguments"),
        ({"options": {"channel": 1}}, "options must not repeat channel: they are keys"),
        ({"options": {"interface": "x"}}, "options must not repeat interface: they are keys"),
        (
            {"options": {"fd": True, "interface": "x", "bitrate": 1, "channel": "y"}},
            "options must not repeat bitrate, channel, interface: they are keys",
        ),
        ({"stamp_signal": " T"}, "stamp_signal must be a signal name without surrounding spaces"),
        ({"stamp_signal": "T "}, "stamp_signal must be a signal name without surrounding spaces"),
        ({"node_id": -1}, "node_id must be 0 (any) or 1..127, got -1"),
        ({"node_id": 128}, "node_id must be 0 (any) or 1..127, got 128"),
        ({"line_origin": [0.0]}, "line_origin must be [lat, lon] in degrees, got [0.0]"),
        ({"line_origin": []}, "line_origin must be [lat, lon] in degrees, got []"),
        (
            {"line_origin": [0.0, 0.0, 0.0]},
            "line_origin must be [lat, lon] in degrees, got [0.0, 0.0, 0.0]",
        ),
        ({"line_origin": [90.5, 0]}, "line_origin must be [lat, lon] in degrees, got [90.5, 0.0]"),
        (
            {"line_origin": [-90.5, 0]},
            "line_origin must be [lat, lon] in degrees, got [-90.5, 0.0]",
        ),
        (
            {"line_origin": [0, 180.5]},
            "line_origin must be [lat, lon] in degrees, got [0.0, 180.5]",
        ),
        (
            {"line_origin": [0, -180.5]},
            "line_origin must be [lat, lon] in degrees, got [0.0, -180.5]",
        ),
        (
            {"line_origin": [math.nan, 0]},
            "line_origin must be [lat, lon] in degrees, got [nan, 0.0]",
        ),
        ({"line_bearing_deg": math.inf}, "line_bearing_deg must be finite, got inf"),
        ({"line_bearing_deg": -math.inf}, "line_bearing_deg must be finite, got -inf"),
        ({"line_bearing_deg": math.nan}, "line_bearing_deg must be finite, got nan"),
        (
            {"velocity_std_mps": 0.000999},
            "velocity_std_mps must be in 0.001 .. 1e+04, got 0.000999",
        ),
        ({"velocity_std_mps": 10000.5}, "velocity_std_mps must be in 0.001 .. 1e+04, got 10000.5"),
        ({"velocity_std_mps": math.nan}, "velocity_std_mps must be in 0.001 .. 1e+04, got nan"),
        ({"velocity_std_mps": math.inf}, "velocity_std_mps must be in 0.001 .. 1e+04, got inf"),
        (
            {"aid": "bar"},
            "aid must be one of 'gps', 'baro', 'gps_velocity', or a list of them; "
            "'bar' is not an aid kind",
        ),
        (
            {"aid": []},
            "aid must be one of 'gps', 'baro', 'gps_velocity', or a list of them; "
            "an empty list is not an aid kind",
        ),
        ({"aid": ["gps", "gps"]}, "aid lists a kind twice: ['gps', 'gps']"),
        ({"aid": "gps_velocity"}, "aid 'gps_velocity': protocol 'dbc' carries 'gps' only"),
        ({"aid": ["baro", "gps"]}, "aid 'baro': protocol 'dbc' carries 'gps' only"),
        (
            {"protocol": "dronecan", "aid": ["gps", "baro"]},
            "aid 'baro': protocol 'dronecan' carries 'gps' and 'gps_velocity' only",
        ),
        (
            {"protocol": "dronecan", "aid": ["gps_velocity"], "axis": "north"},
            "aid 'gps_velocity' measures the vertical: axis must be up or down, not 'north'",
        ),
        (
            {"protocol": "dronecan", "aid": ["gps_velocity"], "axis": "body_z"},
            "aid 'gps_velocity' measures the vertical: axis must be up or down, not 'body_z'",
        ),
    ],
)
def test_a_bad_bus_or_mapping_option_is_one_exact_line(
    table: dict[str, object], problem: str
) -> None:
    assert problems_of(table) == [f"sources.can: {problem}"]


def test_whole_table_problems_are_joined_in_order_on_one_line() -> None:
    (line,) = problems_of(
        {
            "interface": "nope",
            "channel": "",
            "bitrate": 10_000_001,
            "options": {"bitrate": 5},
            "stamp_signal": " T",
            "node_id": 128,
            "line_origin": [91.0, 0.0],
            "line_bearing_deg": math.nan,
            "velocity_std_mps": 0.0,
        },
        "bus",
    )
    assert line == (
        f"sources.bus: interface 'nope' is not a python-can interface ({INTERFACES}); "
        "channel must not be empty; "
        "bitrate must be >= 0 and <= 10000000, got 10000001; "
        "options must not repeat bitrate: they are keys; "
        "stamp_signal must be a signal name without surrounding spaces; "
        "node_id must be 0 (any) or 1..127, got 128; "
        "line_origin must be [lat, lon] in degrees, got [91.0, 0.0]; "
        "line_bearing_deg must be finite, got nan; "
        "velocity_std_mps must be in 0.001 .. 1e+04, got 0.0"
    )


def test_an_aid_the_protocol_lacks_that_is_also_vertical_reports_both() -> None:
    (line,) = problems_of({"aid": ["gps", "baro", "gps_velocity"], "axis": "east"})
    assert line == (
        "sources.can: aid 'baro', 'gps_velocity': protocol 'dbc' carries 'gps' only; "
        "aid 'baro', 'gps_velocity' measures the vertical: axis must be up or down, not 'east'"
    )


def test_an_aid_that_is_no_kind_stops_the_aid_checks_but_not_the_earlier_ones() -> None:
    # the kinds cannot be checked against the protocol or axis; velocity_std_mps comes after
    (line,) = problems_of(
        {"node_id": 128, "aid": ["baro", "x"], "axis": "east", "velocity_std_mps": 0.0}
    )
    assert line == (
        "sources.can: node_id must be 0 (any) or 1..127, got 128; "
        "aid must be one of 'gps', 'baro', 'gps_velocity', or a list of them; "
        "'x' is not an aid kind"
    )


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        ({"interface": "virtual"}, {"interface": "virtual"}),
        ({"channel": "x"}, {"channel": "x"}),
        ({"bitrate": 0}, {"bitrate": 0}),
        ({"bitrate": 1}, {"bitrate": 1}),
        ({"bitrate": 10_000_000}, {"bitrate": 10_000_000}),
        (
            {"options": {"fd": True, "receive_own_messages": False}},
            {"options": {"fd": True, "receive_own_messages": False}},
        ),
        ({"stamp_signal": "T_us"}, {"stamp_signal": "T_us"}),
        ({"stamp_signal": "T us"}, {"stamp_signal": "T us"}),
        ({"node_id": 0}, {"node_id": 0}),
        ({"node_id": 1}, {"node_id": 1}),
        ({"node_id": 127}, {"node_id": 127}),
        ({"axis": "body_y"}, {"axis": "body_y"}),
        ({"attitude": "level"}, {"attitude": "level"}),
        ({"position_std_m": 0.001}, {"position_std_m": 0.001}),
        ({"position_std_m": 10_000}, {"position_std_m": 10_000.0}),
        ({"line_origin": [90, 180]}, {"line_origin": (90.0, 180.0)}),
        ({"line_origin": [-90, -180]}, {"line_origin": (-90.0, -180.0)}),
        ({"line_origin": [47.5, 8.25]}, {"line_origin": (47.5, 8.25)}),
        ({"line_bearing_deg": -720.5}, {"line_bearing_deg": -720.5}),
        ({"velocity_std_mps": 0.001}, {"velocity_std_mps": 0.001}),
        ({"velocity_std_mps": 10_000}, {"velocity_std_mps": 10_000.0}),
        ({"aid": "gps"}, {"aid": ("gps",)}),
        ({"aid": ["gps"]}, {"aid": ("gps",)}),
        ({"protocol": "dronecan", "aid": "gps_velocity"}, {"aid": ("gps_velocity",)}),
        (
            {"protocol": "dronecan", "aid": ["gps_velocity", "gps"], "axis": "down"},
            {"aid": ("gps_velocity", "gps"), "axis": "down"},
        ),
        ({"protocol": "dronecan", "aid": "gps", "axis": "east"}, {"aid": ("gps",), "axis": "east"}),
    ],
)
def test_an_option_in_range_is_taken_as_given(
    table: dict[str, object], expected: dict[str, object]
) -> None:
    o = parse_can_options(table, "can")
    assert {key: getattr(o, key) for key in expected} == expected
    for key, value in expected.items():
        assert type(getattr(o, key)) is type(value)


def test_the_dronecan_defaults() -> None:
    o = parse_can_options({"protocol": "dronecan"}, "can")
    assert (o.node_id, o.axis, o.attitude, o.position_std_m) == (0, "up", "auto", 2.5)
    assert (o.line_origin, o.line_bearing_deg, o.aid, o.velocity_std_mps) == (
        (0.0, 0.0),
        0.0,
        ("gps",),
        0.5,
    )


def test_built_directly_the_options_check_the_same_and_take_one_aid_form() -> None:
    assert CanOptions(aid="gps").aid == ("gps",)
    assert CanOptions(aid=None).aid == ()  # type: ignore[arg-type]
    assert CanOptions(protocol="dronecan", aid=["gps_velocity"]).aid == ("gps_velocity",)  # type: ignore[arg-type]
    with pytest.raises(
        ValueError, match=r"^position_std_m must be >= 0\.001 and <= 10000 m, got -1$"
    ):
        CanOptions(position_std_m=-1.0)
    with pytest.raises(ValueError) as info:
        CanOptions(axis="sideways", options={1: "x"})  # type: ignore[arg-type, dict-item]
    assert str(info.value) == (
        "options must be a table of python-can Bus keyword arguments; "
        "axis must be one of up, down, north, east, body_x, body_y, body_z, got 'sideways'"
    )
    with pytest.raises(ValueError) as info:
        CanOptions(options={"bitrate": 1, 2: "x"})  # type: ignore[dict-item]
    assert str(info.value) == "options must be a table of python-can Bus keyword arguments"


def test_an_unknown_key_alone_is_refused_not_ignored() -> None:
    # every known key is valid, so the options could be built: a typo must still fail the table
    assert problems_of({"stamp": "T_us", "bitrate": 500_000}) == [
        "sources.can.stamp: unknown key (known: accel, aid, attitude, axis, bitrate, channel, "
        "dbc, interface, line_bearing_deg, line_origin, node_id, options, position, "
        "position_std_m, protocol, stamp_signal, velocity_std_mps)"
    ]
