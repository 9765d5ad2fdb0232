"""`navkf log recover` as a user sees it: exit codes and what it prints."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from navkf.cli import cli
from navkf.core.samples import Truth
from navkf.logs import LogReader, LogWriter
from navkf.sim import SimConfig
from navkf.sim.stream import write_sim_log


def test_recover_exits_1_when_nothing_was_kept(tmp_path: Path) -> None:
    whole = tmp_path / "s.mcap"
    write_sim_log(whole, 2.0)
    stub = tmp_path / "stub.mcap"
    stub.write_bytes(whole.read_bytes()[:100])  # the header and part of a metadata record
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(cli, ["log", "recover", str(stub), "-o", str(out)])
    assert result.exit_code == 1, result.output
    assert "kept 0 messages" in result.output
    assert f"nothing recovered: {stub} holds no complete message" in result.output


def test_recover_prints_times_from_the_start_and_no_hint_to_itself(tmp_path: Path) -> None:
    start_ns = 1_797_428_642_000_000_000
    live = tmp_path / "live.mcap"
    writer = LogWriter(live)
    for k in range(500):  # 5 s of wall-clock stamps, flushed in chunks, never finished
        writer.write(Truth(start_ns + k * 10_000_000, 0.0, 0.0, 0.0, 0.0))
        if k % 100 == 99:
            writer.flush()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(live.read_bytes())  # copy before close: an unfinished file
    writer.close()
    out = tmp_path / "rec.mcap"
    result = CliRunner().invoke(cli, ["log", "recover", str(cut), "-o", str(out)])
    assert result.exit_code == 0, result.output
    text = result.output
    assert "kept 500 messages: 4.990 s from 2026-12-16T13:44:02.000Z" in text
    assert "/navkf/truth: 500" in text and "not finished (no summary)" in text
    assert "log recover" not in text  # the reader's hint is for the other tools
    assert "1797428" not in text  # no absolute log time in ns
    with LogReader(out) as reader:
        assert reader.finished and len(list(reader.iter_raw())) == 500


def test_recover_of_a_single_message_is_singular(tmp_path: Path) -> None:
    one = tmp_path / "one.mcap"
    with LogWriter(one) as writer:
        writer.write(Truth(0, 0.0, 0.0, 0.0, 0.0))
    result = CliRunner().invoke(cli, ["log", "recover", str(one), "-o", str(tmp_path / "r.mcap")])
    assert result.exit_code == 0 and "kept 1 message:" in result.output, result.output


def test_recover_into_its_own_source_is_a_usage_error(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_sim_log(path, 1.0, SimConfig(seed=1))
    before = path.read_bytes()
    result = CliRunner().invoke(cli, ["log", "recover", str(path), "-o", str(path), "--force"])
    assert result.exit_code == 2 and "must not be the file being recovered" in result.output
    assert path.read_bytes() == before
