"""The ``[sources.<name>]`` keys of the mavlink driver: every bad value its own line, exit 2."""

from __future__ import annotations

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
