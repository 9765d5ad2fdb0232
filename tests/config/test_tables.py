"""Config values of the wrong kind: the message names both kinds, never reads as a contradiction.

Through the real CLI (`navkf run --config FILE --check`, exit 2, one line per problem) and
on :func:`navkf.config.tables.coerce` itself.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import pytest

from navkf.config.filter import filter_config, low_rate_table
from navkf.config.tables import coerce
from tests.conftest import run_navkf


def test_a_list_for_one_choice_says_array_not_the_same_list_twice(tmp_path: Path) -> None:
    config = tmp_path / "navkf.toml"
    config.write_text(
        '[sources.fc]\ndriver = "mavlink"\nattitude = ["auto", "level"]\n'
        '[sources.can]\ndriver = "can"\nprotocol = "j1939"\n',
        encoding="utf-8",
    )
    done = run_navkf("run", "--config", config, "--check")
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    # was: "expected one of ['auto', 'level'], got ['auto', 'level']"
    assert (
        f"navkf: config error: {config}: sources.fc.attitude: expected one of "
        "['auto', 'level'] (a string), got an array ['auto', 'level']"
    ) in lines, lines
    # a string that is not a choice keeps its short form
    assert (
        f"navkf: config error: {config}: sources.can.protocol: expected one of "
        "['dbc', 'dronecan'], got 'j1939'"
    ) in lines, lines


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("up", "k: expected one of ['up', 'down'], got 'up!'"),
        (3, "k: expected one of ['up', 'down'] (a string), got int 3"),
        (True, "k: expected one of ['up', 'down'] (a string), got a boolean True"),
        ({"a": 1}, "k: expected one of ['up', 'down'] (a string), got a table {'a': 1}"),
    ],
)
def test_coerce_names_the_kind_only_when_it_differs(value: object, message: str) -> None:
    problems: list[str] = []
    given = "up!" if value == "up" else value
    coerce(given, Literal["up", "down"], "k", problems)
    assert problems == [message]
    assert coerce("down", Literal["up", "down"], "k", problems) == "down"
    assert len(problems) == 1


@pytest.mark.parametrize(
    ("rate_hz", "table"),
    [
        (2.7, {"filter_rate_hz": 3.0, "accel_timeout_s": 3.0, "max_time_jump_s": 5.0}),
        (4.99, {"filter_rate_hz": 5.0, "accel_timeout_s": 2.0, "max_time_jump_s": 5.0}),
        (1.4, {"filter_rate_hz": 1.0, "accel_timeout_s": 8.0, "max_time_jump_s": 8.0}),
        (0.2, {"filter_rate_hz": 1.0, "accel_timeout_s": 8.0, "max_time_jump_s": 8.0}),
        (5.0, None),  # one sample per default accel_timeout_s (0.2 s): the defaults serve
        (100.0, None),
        (0.0, None),
        (math.nan, None),
    ],
)
def test_low_rate_table_runs_the_filter_at_a_slow_stream_s_rate(
    rate_hz: float, table: dict[str, float] | None
) -> None:
    got = low_rate_table(rate_hz)
    assert got == table
    if got is not None:
        filter_config(got)  # a table `navkf run` takes: max_time_jump_s >= accel_timeout_s
