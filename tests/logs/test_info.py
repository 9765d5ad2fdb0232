"""log_info / `navkf log info`: what a person needs to know about a log."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from navkf.cli.log import log as log_command
from navkf.logs import LogReader, LogWriter, log_info
from navkf.samples import Truth
from navkf.sim import SimConfig
from navkf.sim.stream import write_sim_log


@pytest.fixture
def sim_log(tmp_path: Path) -> Path:
    path = tmp_path / "sim.mcap"
    write_sim_log(path, 20.0, SimConfig(seed=9, aid_rate_hz=2.0), chunk_size=16 * 1024)
    return path


def test_info_of_a_sim_log(sim_log: Path) -> None:
    info = log_info(sim_log)
    assert info.finished and not info.problems and not info.problem_counts
    assert info.messages == 2001 + 41 + 2001
    assert (info.start_ns, info.end_ns, info.duration_s) == (0, 20_000_000_000, 20.0)
    assert info.compression == ["zstd"] and info.chunks > 1
    topics = {t.topic: t for t in info.topics}
    assert set(topics) == {"/navkf/accel", "/navkf/position", "/navkf/truth"}
    accel, position = topics["/navkf/accel"], topics["/navkf/position"]
    assert accel.messages == 2001 and accel.rate_hz == pytest.approx(100.0, rel=1e-12)
    assert position.messages == 41 and position.rate_hz == pytest.approx(2.0, rel=1e-12)
    assert (accel.schema_name, accel.schema_encoding, accel.message_encoding) == (
        "navkf.AccelSample",
        "jsonschema",
        "json",
    )
    assert info.metadata["navkf.scenario"]["aid_rate_hz"] == "2.0"
    assert info.size_bytes == sim_log.stat().st_size
    text = info.describe()
    assert "state:       finished" in text
    assert "problems:    none, every message decodes" in text
    assert "100.000 Hz" in text and "navkf.PositionFix" in text
    assert info.decoded and info.decode_failures == []
    assert "messages:    4043 in " in text and " chunks (zstd)" in text


def test_info_of_an_unfinished_log_counts_what_is_there(sim_log: Path, tmp_path: Path) -> None:
    with LogReader(sim_log) as reader:
        cut_at = reader.chunks[-1].offset  # drop the last chunk and the summary
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(sim_log.read_bytes()[:cut_at])
    info = log_info(cut)
    assert not info.finished
    assert 0 < info.messages < 4043
    assert info.problem_counts == {"unfinished": 1}
    assert "NOT finished" in info.describe()
    assert sum(t.messages for t in info.topics) == info.messages


def test_cli_info_text_and_json(sim_log: Path) -> None:
    runner = CliRunner()
    text = runner.invoke(log_command, ["info", str(sim_log)])
    assert text.exit_code == 0, text.output
    assert "/navkf/truth" in text.output and "duration:    20.000 s" in text.output
    result = runner.invoke(log_command, ["info", "--json", str(sim_log)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["finished"] is True and data["messages"] == 4043
    assert data["duration_s"] == 20.0
    assert [t["topic"] for t in data["topics"]] == [
        "/navkf/accel",
        "/navkf/position",
        "/navkf/truth",
    ]


def test_cli_info_of_a_broken_shared_file(shared_data: Path) -> None:
    path = shared_data / "mcap-bad" / "chunk_not_closed.mcap"
    result = CliRunner().invoke(log_command, ["info", str(path)])
    assert result.exit_code == 0, result.output
    assert "NOT finished" in result.output
    assert "truncated 1" in result.output and "at byte 39" in result.output
    result = CliRunner().invoke(log_command, ["info", "--json", str(path)])
    assert json.loads(result.output)["problem_counts"] == {"truncated": 1}


def _log_with_bad_messages(path: Path) -> None:
    """100 good accel messages, 3 that are not JSON, 2 without a stamp, 1 good estimate."""
    good = b'{"schema_version":1,"stamp":{"sec":%d,"nsec":%d},"accel_mps2":0.1,"source":"t"}'
    with LogWriter(path) as writer:
        for k in range(106):
            stamp = k * 10_000_000
            if k in (7, 8, 50):
                data = b"{not json"
            elif k in (60, 61):
                data = b'{"schema_version":1,"accel_mps2":0.1,"source":"t"}'
            else:
                data = good % divmod(stamp, 1_000_000_000)
            writer.write_raw("/navkf/accel", data, stamp)


def test_info_decodes_every_message_and_counts_failures_by_reason(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    _log_with_bad_messages(path)
    info = log_info(path)
    assert info.finished and info.messages == 106
    assert info.problem_counts == {"decode_error": 5}
    by_reason = {(f.topic, f.reason): f for f in info.decode_failures}
    assert set(by_reason) == {("/navkf/accel", "not_json"), ("/navkf/accel", "bad_stamp")}
    not_json, no_stamp = (
        by_reason["/navkf/accel", "not_json"],
        by_reason["/navkf/accel", "bad_stamp"],
    )
    assert (not_json.messages, not_json.first_log_time_ns) == (3, 70_000_000)
    assert (no_stamp.messages, no_stamp.first_log_time_ns) == (2, 600_000_000)
    text = info.describe()
    assert "problems:    decode_error 5" in text
    assert "/navkf/accel: 3 messages do not decode (not_json), first at 0.070 s" in text
    assert "/navkf/accel: 2 messages do not decode (bad_stamp), first at 0.600 s" in text
    # replay's reader counts the same messages as undecodable
    with LogReader(path) as reader:
        assert len(list(reader.iter_samples())) == 101
        assert reader.counters["decode_error"] == 5
    quick = log_info(path, decode=False)
    assert quick.problem_counts == {} and not quick.decoded
    assert "not checked (--no-check)" in quick.describe()


def test_cli_info_check_is_the_default(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    _log_with_bad_messages(path)
    runner = CliRunner()
    checked = runner.invoke(log_command, ["info", str(path)])
    assert checked.exit_code == 0 and "decode_error 5" in checked.output, checked.output
    skipped = runner.invoke(log_command, ["info", "--no-check", str(path)])
    assert skipped.exit_code == 0 and "decode_error" not in skipped.output
    data = json.loads(runner.invoke(log_command, ["info", "--json", str(path)]).output)
    assert data["problem_counts"] == {"decode_error": 5}
    assert {(f["reason"], f["messages"]) for f in data["decode_failures"]} == {
        ("not_json", 3),
        ("bad_stamp", 2),
    }


def test_one_of_a_kind_is_singular(tmp_path: Path) -> None:
    path = tmp_path / "one.mcap"
    with LogWriter(path) as writer:
        writer.write(Truth(5_000_000_000, 0.0, 0.0, 0.0, 0.0))
    text = log_info(path).describe()
    assert "messages:    1 in 1 chunk (zstd)" in text
    assert "/navkf/truth          1 msg " in text


def test_wall_clock_log_times_are_relative_with_one_absolute_start(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    start_ns = 1_797_428_642_174_000_000  # 2026-12-16T13:44:02.174Z
    config = '[vehicle]\nname = "demo"\n' + "\n".join(f"k{i} = {i}" for i in range(40))
    with LogWriter(
        path, metadata={"navkf.service": {"vehicle": "car", "config_toml": config}}
    ) as w:
        for k in range(301):
            w.write(Truth(start_ns + k * 10_000_000, 0.0, 0.0, 0.0, 0.0))
    info = log_info(path)
    text = info.describe()
    assert "start:       2026-12-16T13:44:02.174Z (log time 1797428642174000000 ns)" in text
    assert "duration:    3.000 s" in text
    assert "0.000 .. 3.000 s" in text  # the topic's span, from the start
    assert "1797428645" not in text  # the end is never printed as an absolute time
    assert text.count("2026-12-16T13:44:02.174Z") == 1
    # the config is summarised; --verbose prints it whole
    assert "config_toml=<42 lines, " in text and "k39 = 39" not in text
    assert "vehicle=car" in text
    verbose = CliRunner().invoke(log_command, ["info", "--verbose", str(path)])
    assert (
        verbose.exit_code == 0
        and "k39 = 39" in verbose.output
        and "<42 lines" not in verbose.output
    )


def test_cli_info_missing_file_is_a_usage_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(log_command, ["info", str(tmp_path / "nope.mcap")])
    assert result.exit_code == 2 and "does not exist" in result.output
