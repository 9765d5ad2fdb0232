"""Which ``[filter]`` a replay runs: --config, else the log's own record, else the defaults.

Then ``--approach``; the origin says where each part came from, and every problem names it.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from navkf.config.filter import filter_config
from navkf.errors import ConfigError
from navkf.replay.filter_setup import (
    REPLAY_METADATA,
    SERVICE_METADATA,
    FilterSetup,
    resolve_filter,
)

REPLAYED = {REPLAY_METADATA: {"filter_toml": '[filter]\napproach = "direct"\nnis_gate = 9.0\n'}}
LIVE = {SERVICE_METADATA: {"config_toml": '[filter]\napproach = "filtered"\nnis_gate = 7.0\n'}}


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "replay.toml"
    path.write_text(text, encoding="utf-8")
    return path


def problems_of(**kwargs: object) -> list[str]:
    with pytest.raises(ConfigError) as info:
        resolve_filter(**kwargs)  # type: ignore[arg-type]
    return info.value.problems


def test_metadata_record_names() -> None:
    assert (REPLAY_METADATA, SERVICE_METADATA) == ("navkf.replay", "navkf.service")


def test_without_config_or_record_it_is_the_defaults() -> None:
    for metadata in (None, {}, {"other": {"filter_toml": "[filter]\nnis_gate = 9.0\n"}}):
        setup = resolve_filter(metadata=metadata)
        assert setup.origin == "defaults"
        assert setup.approach == "closed_loop"
        pipeline, table = filter_config({})
        assert setup.pipeline == pipeline
        assert setup.table == table  # the effective table: every default written out


def test_a_replayed_log_s_record_is_taken() -> None:
    setup = resolve_filter(metadata=REPLAYED)
    assert setup.origin == "log metadata navkf.replay"
    assert setup.approach == "direct"
    assert setup.pipeline.navigator.nis_gate == 9.0
    assert setup.table == filter_config({"approach": "direct", "nis_gate": 9.0})[1]


def test_a_live_log_s_record_is_taken() -> None:
    setup = resolve_filter(metadata=LIVE)
    assert setup.origin == "log metadata navkf.service"
    assert setup.approach == "filtered"
    assert setup.pipeline.navigator.nis_gate == 7.0


def test_the_replay_record_comes_before_the_live_one() -> None:
    setup = resolve_filter(metadata=REPLAYED | LIVE)
    assert (setup.origin, setup.approach) == ("log metadata navkf.replay", "direct")


def test_an_empty_or_foreign_replay_record_falls_through_to_the_live_one() -> None:
    for replay in ({"filter_toml": ""}, {"config_toml": "[filter]\nnis_gate = 9.0\n"}, {}):
        setup = resolve_filter(metadata={REPLAY_METADATA: replay} | LIVE)
        assert (setup.origin, setup.approach) == ("log metadata navkf.service", "filtered")
    # the live record's own key only: a filter_toml there is not it
    setup = resolve_filter(
        metadata={SERVICE_METADATA: {"filter_toml": "[filter]\nnis_gate = 9.0\n"}}
    )
    assert setup.origin == "defaults"


def test_a_record_without_a_filter_table_is_the_defaults_from_that_record() -> None:
    setup = resolve_filter(metadata={SERVICE_METADATA: {"config_toml": 'vehicle = "x"\n'}})
    assert setup.origin == "log metadata navkf.service"
    assert setup.table == filter_config({})[1]


def test_retired_keys_of_a_record_are_dropped_and_the_rest_kept() -> None:
    text = "[filter]\nrate_hz = 7.0\nnis_gate = 9.0\n"
    for name, key in ((REPLAY_METADATA, "filter_toml"), (SERVICE_METADATA, "config_toml")):
        setup = resolve_filter(metadata={name: {key: text}})
        assert "rate_hz" not in setup.table
        assert setup.pipeline.navigator.nis_gate == 9.0


def test_problems_of_a_record_name_the_record() -> None:
    bad = {
        "filter = 3\n": ["log metadata navkf.replay: [filter] is not a table"],
        "[filter\n": ["log metadata navkf.replay: invalid TOML: "],
        '[filter]\nnis_gate = "x"\n': [
            "log metadata navkf.replay: filter.nis_gate: expected a number"
        ],
    }
    for text, starts in bad.items():
        problems = problems_of(metadata={REPLAY_METADATA: {"filter_toml": text}})
        assert len(problems) == len(starts), problems
        for problem, start in zip(problems, starts, strict=True):
            assert problem.startswith(start), problem
    problems = problems_of(metadata={SERVICE_METADATA: {"config_toml": "filter = 3\n"}})
    assert problems == ["log metadata navkf.service: [filter] is not a table"]


def test_a_config_file_comes_before_the_log_s_record(tmp_path: Path) -> None:
    path = write(tmp_path, "[filter]\nnis_gate = 8.0\n")
    for given in (path, str(path)):
        setup = resolve_filter(given, REPLAYED)
        assert setup.origin == f"--config {path}"
        assert setup.approach == "closed_loop"  # the file's (default), not the record's
        assert setup.pipeline.navigator.nis_gate == 8.0
        assert setup.table == filter_config({"nis_gate": 8.0})[1]


def test_problems_of_a_config_file_name_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, "filter = 3\n")
    assert problems_of(config_path=path) == [f"{path}: [filter] is not a table"]
    path = write(tmp_path, "[filter]\nrate_hz = 7.0\nnis_gate = 9.0\n")
    problems = problems_of(config_path=path)  # a retired key is unknown in a user's file
    assert len(problems) == 1, problems
    assert problems[0].startswith(f"--config {path}: filter.rate_hz: unknown key"), problems


def test_approach_replaces_the_table_s_and_says_so() -> None:
    setup = resolve_filter(metadata=REPLAYED, approach="open_loop")
    assert setup.approach == "open_loop"
    assert setup.table["approach"] == "open_loop"
    assert setup.pipeline.navigator.nis_gate == 9.0  # the rest of the record kept
    assert setup.origin == "log metadata navkf.replay, approach open_loop from --approach"
    setup = resolve_filter(approach="filtered", approach_from="the golden case")
    assert setup.origin == "defaults, approach filtered from the golden case"
    assert setup.approach == "filtered"


def test_an_approach_the_table_already_has_changes_nothing(tmp_path: Path) -> None:
    setup = resolve_filter(metadata=REPLAYED, approach="direct")
    assert (setup.origin, setup.approach) == ("log metadata navkf.replay", "direct")
    path = write(tmp_path, '[filter]\napproach = "filtered"\n')
    setup = resolve_filter(path, approach=None)
    assert (setup.origin, setup.approach) == (f"--config {path}", "filtered")


def test_an_unknown_approach_is_a_problem_naming_where_it_came_from() -> None:
    problems = problems_of(approach="bogus", approach_from="--approach")
    assert len(problems) == 1, problems
    assert problems[0].startswith("defaults, approach bogus from --approach: filter: approach ")
    assert "got 'bogus'" in problems[0]


def test_every_problem_is_reported_each_prefixed() -> None:
    text = '[filter]\nnis_gate = "x"\nvrw_mg_per_rthz = "y"\n'
    problems = problems_of(metadata={SERVICE_METADATA: {"config_toml": text}})
    assert len(problems) == 2, problems
    assert all(p.startswith("log metadata navkf.service: filter.") for p in problems), problems


def test_the_setup_s_toml_is_its_filter_table_and_replays_to_the_same_setup() -> None:
    setup = resolve_filter(metadata=LIVE, approach="direct")
    text = setup.toml()
    assert tomllib.loads(text) == {"filter": setup.table}
    again = resolve_filter(metadata={REPLAY_METADATA: {"filter_toml": text}})
    assert again.pipeline == setup.pipeline
    assert again.table == setup.table
    assert again.origin == "log metadata navkf.replay"


def test_a_setup_is_what_it_was_made_of() -> None:
    pipeline, table = filter_config({"approach": "filtered"})
    setup = FilterSetup(pipeline, table, "here")
    assert (setup.pipeline, setup.table, setup.origin, setup.approach) == (
        pipeline,
        table,
        "here",
        "filtered",
    )


def imported(rate: str) -> dict[str, dict[str, str]]:
    return {"navkf.import": {"importer": "TlogImporter", "accel_rate_hz": rate}}


SLOW = {"filter_rate_hz": 3.0, "accel_timeout_s": 3.0, "max_time_jump_s": 5.0}


def test_a_slow_imported_accelerometer_sets_the_defaults_filter_rate() -> None:
    setup = resolve_filter(metadata=imported("2.7"))
    assert setup.table["filter_rate_hz"] == 3.0 and setup.pipeline.filter_rate_hz == 3.0
    assert {k: setup.table[k] for k in SLOW} == SLOW
    assert setup.origin == (
        "defaults at the log's 2.7 Hz accelerometer "
        "(filter_rate_hz = 3, accel_timeout_s = 3, max_time_jump_s = 5)"
    )


@pytest.mark.parametrize("rate", ["5", "8.6", "200", "0", "-3", "nan", "fast", ""])
def test_an_accelerometer_fast_enough_or_no_rate_keeps_the_defaults(rate: str) -> None:
    setup = resolve_filter(metadata=imported(rate))
    assert setup.origin == "defaults"
    assert setup.pipeline == resolve_filter().pipeline


def test_the_slow_rate_under_a_config_of_sources_only(tmp_path: Path) -> None:
    path = write(tmp_path, '[sources.t]\ndriver = "tlog"\n')
    setup = resolve_filter(path, imported("2.7"))
    assert setup.pipeline.filter_rate_hz == 3.0
    assert setup.origin.startswith(f"--config {path} (defaults at the log's 2.7 Hz")
    # a [filter] of the user's wins, whatever it says
    path = write(tmp_path, "[filter]\nnis_gate = 9.0\n")
    setup = resolve_filter(path, imported("2.7"))
    assert setup.pipeline.filter_rate_hz == 100.0 and setup.origin == f"--config {path}"


def test_the_log_s_own_record_comes_before_the_slow_rate() -> None:
    setup = resolve_filter(metadata={**REPLAYED, **imported("2.7")})
    assert setup.origin == f"log metadata {REPLAY_METADATA}"
    assert setup.pipeline.filter_rate_hz == 100.0


def test_a_config_of_sources_only_and_a_fast_accelerometer_is_the_defaults(
    tmp_path: Path,
) -> None:
    path = write(tmp_path, '[sources.t]\ndriver = "tlog"\n')
    for metadata in (imported("200"), {}):
        setup = resolve_filter(path, metadata)
        assert setup.origin == f"--config {path}"
        assert setup.pipeline == resolve_filter().pipeline
