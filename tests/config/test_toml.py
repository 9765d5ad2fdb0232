"""``dump_toml``: what ``--check`` prints and logs record reads back through ``tomllib`` equal.

Any string a user can put in a config (every ASCII control character, DEL included,
quotes, backslashes, non-ASCII text) as a value and as a key, arrays of tables, and the
floats TOML spells specially. The hand-written writer this replaced wrote DEL raw (which
``tomllib`` refuses) and could not write an array of tables.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from navkf.config.toml import dump_toml, parse_toml, read_toml
from navkf.errors import ConfigError

# every code point below 0x80 (controls, DEL, quote, backslash) and some beyond
ASCII = "".join(chr(i) for i in range(0x80))
UNICODE = ["é", "Größe", "日本語", "🚀", "\u2028", "\ufeff", "\u0085", "ﬁ", "a\ud800b"]
STRINGS = [*ASCII, ASCII, "", '"', "\\", "'''", '"""', "a\r\nb", *UNICODE, "#", "[x]", "= 1"]


def _round_trip(table: dict[str, Any]) -> dict[str, Any]:
    return tomllib.loads(dump_toml(table))


@pytest.mark.parametrize("text", STRINGS, ids=[f"{s[:8]!r}" for s in STRINGS])
def test_any_string_reads_back_equal_as_a_value_and_as_a_key(text: str) -> None:
    table = {"vehicle": {"name": text, "tags": [text, "ok"]}, "sources": {text: {"k": text}}}
    assert _round_trip(table) == table


def test_every_ascii_character_in_one_document_written_to_a_file(tmp_path: Path) -> None:
    table = {"filter": {"approach": "closed_loop"}, "vehicle": {"name": ASCII + "é🚀"}}
    text = dump_toml(table)
    assert "\x7f" not in text and "\x00" not in text  # escaped, not written raw
    path = tmp_path / "effective.toml"
    path.write_text(text, encoding="utf-8")
    assert read_toml(path) == table  # navkf's own reader, as `run --config` reads it


def test_an_array_of_tables_reads_back_equal() -> None:
    short = [{"name": "accel_z", "scale": 0.01}, {"name": "alt\x7f", "scale": 1.5}]
    long = [{"name": "x" * 120, "offset": -1000.0}, {"name": "y", "id": 0x1FFFFFFF}]
    table = {"sources": {"can": {"signals": short, "more": long, "driver": "can"}}}
    assert _round_trip(table) == table
    assert "[[sources.can.more]]" in dump_toml(table)  # too long for one line


def test_floats_and_integers_read_back_bit_for_bit() -> None:
    values = [0.1, -0.0, 5e-324, 1.7976931348623157e308, 1e-7, 1e22, 2.5e-05, math.pi]
    table = {"filter": {f"v{i}": v for i, v in enumerate(values)}}
    table["filter"].update(big=2**63 - 1, neg=-(2**63), inf=math.inf, ninf=-math.inf)
    back = _round_trip(table)["filter"]
    for i, v in enumerate(values):
        assert math.copysign(1.0, back[f"v{i}"]) == math.copysign(1.0, v)
        assert back[f"v{i}"] == v and type(back[f"v{i}"]) is float
    assert (back["big"], back["neg"]) == (2**63 - 1, -(2**63))
    assert (back["inf"], back["ninf"]) == (math.inf, -math.inf)
    nan = _round_trip({"filter": {"x": math.nan}})["filter"]["x"]
    assert math.isnan(nan)


def test_nested_tables_keep_their_place_and_empty_ones_their_header() -> None:
    table = {
        "filter": {"approach": "open_loop", "aids": {"gps": {"delay_s": 0.2}, "baro": {}}},
        "log": {},
        "zenoh": {"connect": [], "listen": ["tcp/127.0.0.1:7447"]},
    }
    text = dump_toml(table)
    assert _round_trip(table) == table
    assert "[log]" in text and "[filter.aids.baro]" in text


def test_what_it_cannot_write_is_a_type_error_not_a_broken_document() -> None:
    with pytest.raises(TypeError):
        dump_toml({"filter": {"x": None}})
    with pytest.raises(TypeError):
        dump_toml({"filter": {"x": object()}})


def test_parse_toml_names_where_the_bad_text_came_from() -> None:
    with pytest.raises(ConfigError, match=r"^log metadata navkf\.replay: invalid TOML"):
        parse_toml('[filter]\nname = "a\x7fb"\n', "log metadata navkf.replay")
