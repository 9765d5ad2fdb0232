"""Config values of the wrong kind: the message names both kinds, never reads as a contradiction.

Through the real CLI (`navkf run --config FILE --check`, exit 2, one line per problem) and
on :func:`navkf.config.tables.coerce` itself.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import pytest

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
