"""log_info / `navkf log info`: what a person needs to know about a log."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from navkf.cli.log import log as log_command
from navkf.logs import LogReader, log_info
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
    assert "state:       finished" in text and "problems:    none" in text
    assert "100.000 Hz" in text and "navkf.PositionFix" in text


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
    assert "/navkf/truth" in text.output and "duration 20.000 s" in text.output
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
