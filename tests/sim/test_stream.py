"""The simulator as a sample stream and as an MCAP log, and the `navkf sim` command."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from navkf.cli.sim import sim as sim_command
from navkf.core import wire
from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.logs import LogReader
from navkf.sim import SimConfig, Simulator, simulate
from navkf.sim.stream import (
    CHUNK_S,
    SCENARIO_METADATA,
    WRITTEN_METADATA,
    block_samples,
    write_sim_log,
)
from tests.conftest import on_a_terminal

# the real console entry point, in a separate process
NAVKF = [sys.executable, "-c", "import sys; from navkf.cli import main; sys.exit(main())"]


def test_block_samples_are_in_processing_order_and_carry_the_arrays() -> None:
    config = SimConfig(seed=4, aid_rate_hz=10.0)
    block = simulate(2.0, config)
    samples = list(block_samples(block, source="unit"))
    n = len(block.stamp_ns)
    n_aid = int(block.aid_mask.sum())
    assert len(samples) == 2 * n + n_aid
    # per stamp: accel, then the aid if one falls there, then truth
    i = 0
    for k in range(n):
        stamp = int(block.stamp_ns[k])
        accel = samples[i]
        assert isinstance(accel, AccelSample)
        assert (accel.stamp_ns, accel.accel_mps2, accel.source) == (
            stamp,
            float(block.accel_meas_mps2[k]),
            "unit",
        )
        i += 1
        if block.aid_mask[k]:
            fix = samples[i]
            assert isinstance(fix, PositionFix)
            assert fix.stamp_ns == stamp
            assert fix.position_m == float(block.aid_position_m[k])
            assert fix.std_m == block.position_std_m == 2.5
            i += 1
        truth = samples[i]
        assert isinstance(truth, Truth)
        assert truth == Truth(
            stamp,
            float(block.position_m[k]),
            float(block.velocity_mps[k]),
            float(block.accel_mps2[k]),
            float(block.accel_bias_mps2[k]),
        )
        i += 1
    assert i == len(samples)
    assert all(type(s.stamp_ns) is int for s in samples)


def test_block_samples_refuses_multi_trial_blocks() -> None:
    block = Simulator(SimConfig(trials=3)).generate(5)
    with pytest.raises(ValueError, match="single-trial"):
        list(block_samples(block))


def test_write_sim_log_matches_one_block_simulation(tmp_path: Path) -> None:
    # drawn 0.37 s at a time, the log must hold exactly what one block of 5 s gives
    config = SimConfig(seed=11, profile="start_stop")
    path = tmp_path / "sim.mcap"
    summary = write_sim_log(path, 5.0, config, block_s=0.37)
    expected = list(block_samples(simulate(5.0, config)))
    with LogReader(path) as reader:
        got = [(t, s) for t, s in reader.iter_samples()]
        raw = list(reader.iter_raw())
        assert reader.finished and not reader.problems
        scenario = reader.metadata[SCENARIO_METADATA]
        written = reader.metadata[WRITTEN_METADATA]
    assert [s for _, s in got] == expected
    assert [t for t, _ in got] == [s.stamp_ns for s in expected]  # log time = stamp
    assert [data for _, _, data in raw] == [wire.encode(s) for s in expected]
    assert summary.topic_counts == {"/navkf/accel": 501, "/navkf/position": 6, "/navkf/truth": 501}
    assert summary.paths == [path]
    assert scenario["seed"] == "11" and scenario["profile"] == "start_stop"
    assert json.loads(scenario["accel"])["bias_tau_s"] == config.accel.bias_tau_s
    assert float(scenario["requested_duration_s"]) == 5.0
    assert written == {"duration_s": "5.0", "accel_samples": "501", "complete": "true"}
    assert summary.duration_s == 5.0 and not summary.stopped


def test_write_sim_log_rejects_bad_arguments(tmp_path: Path) -> None:
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="duration_s"):
            write_sim_log(tmp_path / "x.mcap", bad)
    with pytest.raises(ValueError, match="one trial"):
        write_sim_log(tmp_path / "x.mcap", 1.0, SimConfig(trials=2))


def test_navkf_sim_writes_the_channels_and_prints_one_line(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    args = ["--duration", "3", "-o", str(out), "--seed", "7", "--aid-rate", "2"]
    proc = subprocess.run(
        [*NAVKF, "sim", *args, "--profile", "static"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    assert "301 accel, 7 position, 301 truth" in lines[0]
    with open(out, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics is not None
    topics = {c.topic for c in summary.channels.values()}
    assert topics == {"/navkf/accel", "/navkf/position", "/navkf/truth"}
    assert summary.statistics.message_count == 609
    with LogReader(out) as reader:
        meta = reader.metadata[SCENARIO_METADATA]
    assert (meta["seed"], meta["aid_rate_hz"], meta["profile"]) == ("7", "2.0", "static")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--duration", "0"], "must be > 0 and <= 3600 s, got 0"),
        (["--duration", "nan"], "must be > 0 and <= 3600 s, got nan"),
        (["--duration", "inf"], "must be > 0 and <= 3600 s, got inf"),
        (["--duration", "1e9"], "must be > 0 and <= 3600 s, got 1e+09"),
        (["--duration", "3600.5"], "must be > 0 and <= 3600 s, got 3600.5"),
        (["--duration", "ten"], "is not a valid float"),
        (["--duration", "1", "--aid-rate", "7"], "must divide rate_hz"),
        (["--duration", "1", "--aid-rate", "-1"], "must be > 0 and <= 100 Hz"),
        (["--duration", "1", "--aid-rate", "200"], "must be > 0 and <= 100 Hz"),
        (["--duration", "1", "--profile", "zigzag"], "'zigzag' is not one of"),
        (["--duration", "1", "--seed", "x"], "is not a valid integer"),
    ],
)
def test_navkf_sim_bad_arguments_are_click_errors(
    tmp_path: Path, args: list[str], message: str
) -> None:
    result = CliRunner().invoke(sim_command, [*args, "--out", str(tmp_path / "x.mcap")])
    assert result.exit_code == 2
    assert message in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "x.mcap").exists()


def test_navkf_sim_refuses_to_overwrite_or_write_into_a_missing_directory(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    out.write_bytes(b"keep me")
    result = CliRunner().invoke(sim_command, ["--duration", "1", "--out", str(out)])
    assert result.exit_code == 2 and "already exists" in result.output
    assert out.read_bytes() == b"keep me"
    missing = tmp_path / "nope" / "x.mcap"
    result = CliRunner().invoke(sim_command, ["--duration", "1", "--out", str(missing)])
    assert result.exit_code == 2 and "does not exist" in result.output
    assert not missing.parent.exists()  # no folder is created for a mistyped path
    under_a_file = out / "x.mcap"
    result = CliRunner().invoke(sim_command, ["--duration", "1", "--out", str(under_a_file)])
    assert result.exit_code == 2 and "is not a directory" in result.output


def test_sim_log_values_are_the_simulator_arrays(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_sim_log(path, 1.0, SimConfig(seed=2))
    block = simulate(1.0, SimConfig(seed=2))
    with LogReader(path) as reader:
        accel = [s.accel_mps2 for _, s in reader.iter_samples(["/navkf/accel"])]
    assert np.array_equal(np.array(accel), block.accel_meas_mps2)


def test_sim_log_is_chunked_by_one_second_of_log_time(tmp_path: Path) -> None:
    """A cut file loses about a second, as a daemon log does (not the 1 MB ≈ 30 s of before)."""
    path = tmp_path / "s.mcap"
    write_sim_log(path, 10.0, SimConfig(seed=1))
    with LogReader(path) as reader:
        spans = [(c.message_start_ns, c.message_end_ns) for c in reader.chunks]
    assert CHUNK_S == 1.0
    assert len(spans) == 11  # 1001 stamps, 100 per chunk: 10 full ones and t = 10 s alone
    assert spans[0] == (0, 990_000_000) and spans[-1] == (10_000_000_000, 10_000_000_000)
    assert all(end - start == 990_000_000 for start, end in spans[:-1])
    assert [s for s, _ in spans] == [k * 1_000_000_000 for k in range(11)]


def test_write_sim_log_stops_when_asked_and_records_what_it_wrote(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    asked = []
    seen: list[float] = []

    def stop() -> bool:
        asked.append(1)
        return len(asked) > 3  # three 1-s blocks, then stop

    summary = write_sim_log(path, 10.0, SimConfig(seed=3), stop=stop, progress=seen.append)
    assert summary.stopped and summary.duration_s == 2.99 and summary.requested_s == 10.0
    assert seen == [0.99, 1.99, 2.99]
    assert "stopped after 2.99 of 10 s simulated" in summary.describe()
    with open(path, "rb") as stream:  # finished: an independent reader finds the summary
        index = make_reader(stream).get_summary()
    assert index is not None and index.statistics is not None
    assert index.statistics.message_count == 300 + 3 + 300
    with LogReader(path) as reader:
        written = reader.metadata[WRITTEN_METADATA]
        assert float(reader.metadata[SCENARIO_METADATA]["requested_duration_s"]) == 10.0
        last_accel = [t for _, t, _ in reader.iter_raw(["/navkf/accel"])][-1]
    assert written == {"duration_s": "2.99", "accel_samples": "300", "complete": "false"}
    assert last_accel == 2_990_000_000


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_navkf_sim_finishes_its_file_on_sigterm_and_sigint(
    tmp_path: Path, sig: signal.Signals, code: int
) -> None:
    out = tmp_path / "long.mcap"
    proc = subprocess.Popen(
        [*NAVKF, "sim", "--duration", "3600", "-o", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if out.exists() and out.stat().st_size > 200_000:  # ≈ 20 s simulated
                break
            time.sleep(0.02)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == code, stderr
    assert f"stopped by {sig.name}" in stderr and "Traceback" not in stderr
    with open(out, "rb") as stream:
        index = make_reader(stream).get_summary()
    assert index is not None and index.statistics is not None
    with LogReader(out) as reader:
        assert reader.finished and not reader.problems
        written = reader.metadata[WRITTEN_METADATA]
        last_accel_ns = [t for _, t, _ in reader.iter_raw(["/navkf/accel"])][-1]
    assert written["complete"] == "false"
    assert float(written["duration_s"]) == last_accel_ns / 1e9
    assert 15.0 < float(written["duration_s"]) < 3600.0
    assert f"stopped after {float(written['duration_s']):g} of 3600 s simulated" in stdout


@pytest.mark.slow
def test_navkf_sim_shows_progress_on_a_terminal_only(tmp_path: Path) -> None:
    code, text = on_a_terminal(["sim", "--duration", "2400", "-o", str(tmp_path / "a.mcap")])
    assert code == 0, text
    assert "sim:" in text and "s simulated [" in text and "%|" in text, text
    code, text = on_a_terminal(
        ["sim", "--duration", "2400", "-o", str(tmp_path / "b.mcap"), "--no-progress"]
    )
    assert code == 0 and "%|" not in text and "wrote" in text, text
    piped = subprocess.run(
        [*NAVKF, "sim", "--duration", "2400", "-o", str(tmp_path / "c.mcap")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert piped.returncode == 0 and piped.stderr == "", piped.stderr
