"""`[sources.<name>]` of the `can` driver: the issue's keys, defaults, every problem reported."""

from __future__ import annotations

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
