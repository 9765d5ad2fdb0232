"""``navkf replay`` as a user runs it: real subprocesses and click's CliRunner."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from click.testing import CliRunner

from navkf.cli import cli
from navkf.core.samples import Truth
from navkf.logs import LogReader, LogWriter
from tests.conftest import on_a_terminal, run_navkf
from tests.replay.conftest import SimLog
from tests.replay.test_verify import tamper


def navkf(*args: str | Path, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return run_navkf(*args, timeout_s=timeout_s)


def estimates(path: Path) -> list[bytes]:
    with LogReader(path) as reader:
        return [data for _, _, data in reader.iter_raw(["/navkf/estimate"])]


def test_replay_then_verify_subprocess(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(10.0)
    done = navkf("replay", source, "--max")
    assert done.returncode == 0, done.stderr
    default_out = tmp_path / "sim.replay.mcap"
    assert done.stdout.count(str(default_out)) == 1  # the default output is printed, once
    assert f"wrote {default_out}" in done.stdout
    assert "1001 estimates" in done.stdout
    assert done.stderr == ""  # no progress bar: stderr is a pipe, not a terminal

    verified = navkf("replay", "--verify", default_out)
    assert verified.returncode == 0, verified.stderr
    assert "identical: all 1001 recorded estimates reproduced" in verified.stdout

    bad = tmp_path / "tampered.mcap"
    tamper(default_out, bad, 500, "position_m", 0.001)
    failed = navkf("replay", "--verify", bad)
    assert failed.returncode == 1
    assert "MISMATCH at estimate #499 (seq 500, stamp 4.990000000 s): position_m expected" in (
        failed.stdout
    )
    assert "Traceback" not in failed.stderr


def test_existing_output_needs_force(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(2.0)
    out = tmp_path / "o.mcap"
    runner = CliRunner()
    assert runner.invoke(cli, ["replay", str(source), "-o", str(out)]).exit_code == 0
    written = out.read_bytes()
    again = runner.invoke(cli, ["replay", str(source), "--out", str(out)])
    assert again.exit_code == 2 and "already exists (use --force" in again.output
    assert out.read_bytes() == written
    forced = runner.invoke(cli, ["replay", str(source), "--out", str(out), "--force"])
    assert forced.exit_code == 0, forced.output


def test_approach_and_config_change_the_estimates(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(5.0)
    runner = CliRunner()
    base, direct, loose = tmp_path / "base.mcap", tmp_path / "direct.mcap", tmp_path / "loose.mcap"
    config = tmp_path / "filter.toml"
    config.write_text("[filter]\nvrw_mg_per_rthz = 2.0\n\n[zenoh]\nmode = 'peer'\n")
    for out, extra in (
        (base, []),
        (direct, ["--approach", "direct"]),
        (loose, ["--config", str(config)]),
    ):
        result = runner.invoke(cli, ["replay", str(source), "--out", str(out), *extra])
        assert result.exit_code == 0, result.output
    assert estimates(base) != estimates(direct) and estimates(base) != estimates(loose)
    assert b'"approach":"direct"' in estimates(direct)[-1]
    with LogReader(loose) as reader:
        assert "vrw_mg_per_rthz = 2.0" in reader.metadata["navkf.replay"]["filter_toml"]


def test_bad_config_is_one_config_error_line(sim_log: SimLog, tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    config.write_text("[filter]\nno_such_key = 1\n")
    done = navkf("replay", sim_log(1.0), "--config", config)
    assert done.returncode == 2
    assert done.stderr.startswith("navkf: config error: ")
    assert "no_such_key" in done.stderr and "Traceback" not in done.stderr


def test_bad_inputs_are_one_clear_line(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not an MCAP file\n")
    truth_only = tmp_path / "truth.mcap"
    with LogWriter(truth_only) as writer:
        writer.write(Truth(0, 0.0, 0.0, 0.0, 0.0))
    missing = navkf("replay", tmp_path / "missing.mcap")
    assert missing.returncode == 2  # a missing input is a usage error, as in every command
    assert "does not exist" in missing.stderr and "Traceback" not in missing.stderr
    cases = {
        text: "not an MCAP file",
        truth_only: "no estimator inputs",
    }
    for path, message in cases.items():
        done = navkf("replay", path)
        assert done.returncode == 1, (path, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("navkf: error: "), done.stderr
        assert message in lines[0]
    assert not list(tmp_path.glob("*.replay.mcap"))


def test_third_party_broken_mcaps(shared_data: Path) -> None:
    """foxglove/mcap's broken fixtures: one error line, with what the reader found."""
    for name, found in (
        ("chunk_not_closed.mcap", "truncated"),
        ("zstd_chunk_with_padding.mcap", "no channels"),
    ):
        path = shared_data / "mcap-bad" / name
        if not path.is_file():
            pytest.skip(f"{path} not found")
        done = navkf("replay", path, "--verify")
        assert done.returncode == 1
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("navkf: error: "), done.stderr
        assert "no estimator inputs" in lines[0] and found in lines[0], lines[0]


def test_usage_errors(sim_log: SimLog) -> None:
    runner = CliRunner()
    x = str(sim_log(1.0))
    both = runner.invoke(cli, ["replay", x, "--speed", "2", "--max"])
    assert both.exit_code == 2 and "exclude" in both.output
    zero = runner.invoke(cli, ["replay", x, "--speed", "0"])
    assert zero.exit_code == 2 and "--speed" in zero.output
    verify_out = runner.invoke(cli, ["replay", x, "--verify", "--out", "y.mcap"])
    assert verify_out.exit_code == 2 and "drop --out/--speed" in verify_out.output
    no_config = runner.invoke(cli, ["replay", x, "--config", "no-such.toml"])
    assert no_config.exit_code == 2 and "does not exist" in no_config.output


def test_verify_with_another_approach_says_the_approaches_differ(
    sim_log: SimLog, tmp_path: Path
) -> None:
    """Not "expected nan, got 0.0": comparing open-loop with closed-loop estimates is no test."""
    recorded = tmp_path / "closed.mcap"
    runner = CliRunner()
    made = runner.invoke(cli, ["replay", str(sim_log(3.0)), "-o", str(recorded)])
    assert made.exit_code == 0, made.output
    other = runner.invoke(cli, ["replay", "--verify", "--approach", "open_loop", str(recorded)])
    assert other.exit_code == 2, other.output
    assert "recorded closed_loop estimates" in other.output
    assert "--approach open_loop cannot match" in other.output
    assert "expected" not in other.output
    same = runner.invoke(cli, ["replay", "--verify", "--approach", "closed_loop", str(recorded)])
    assert same.exit_code == 0 and "identical" in same.output, same.output


def test_problems_are_reported_at_the_end(tmp_path: Path) -> None:
    source = tmp_path / "damaged.mcap"
    with LogWriter(source) as writer:
        for k in range(300):
            stamp = k * 10_000_000
            data = b'{"oops": true}' if k % 100 == 7 else None
            if data is None:
                writer.write_raw(
                    "/navkf/accel",
                    b'{"schema_version":1,"stamp":{"sec":%d,"nsec":%d},"accel_mps2":0.1,"source":"t"}'
                    % divmod(stamp, 1_000_000_000),
                    stamp,
                )
            else:
                writer.write_raw("/navkf/accel", data, stamp)
    done = navkf("replay", source, "--out", tmp_path / "o.mcap")
    assert done.returncode == 0, done.stderr
    assert "297 accel" in done.stdout
    assert "problems in the log: decode_error 3" in done.stderr


@pytest.mark.slow
def test_progress_bar_on_a_terminal(sim_log: SimLog, tmp_path: Path) -> None:
    """stderr on a pseudo-terminal: tqdm draws a bar for a replay longer than 0.5 s."""
    source = sim_log(900.0)
    out = tmp_path / "o.mcap"
    code, text = on_a_terminal(["replay", str(source), "--out", str(out)], columns=100)
    assert code == 0, text
    assert "replay:" in text and "s of log" in text and "%|" in text, text
