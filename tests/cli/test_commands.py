"""The subcommands look alike: one spelling, one range, one overwrite rule, one exit code."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from navkf.cli import COMMANDS, cli
from navkf.config.ranges import problem
from navkf.estimator.approaches import APPROACHES
from navkf.sim import PROFILES
from navkf.sim.stream import write_sim_log
from tests.conftest import terminal_sigint

README = Path(__file__).resolve().parents[2] / "README.md"

# every command that writes something, and how its output is named
WRITERS = {
    ("demo",): "DIR",
    ("sim",): "FILE",
    ("replay",): "FILE",
    ("report",): "DIR",
    ("log", "recover"): "FILE",
    ("log", "convert"): "FILE",
    ("identify",): "FILE",
    ("tune",): "FILE",
}


def command(*path: str) -> click.Command:
    ctx = click.Context(cli)
    found: click.Command | None = cli
    for name in path:
        assert isinstance(found, click.Group)
        found = found.get_command(ctx, name)
    assert found is not None, path
    return found


def option(cmd: click.Command, name: str) -> click.Option:
    for param in cmd.params:
        if isinstance(param, click.Option) and name in param.opts:
            return param
    raise AssertionError(f"{cmd.name} has no {name}")


def all_commands() -> list[tuple[str, ...]]:
    out: list[tuple[str, ...]] = []
    for name in COMMANDS:
        cmd = command(name)
        if isinstance(cmd, click.Group):
            out += [(name, sub) for sub in cmd.list_commands(click.Context(cmd))]
        else:
            out.append((name,))
    return out


@pytest.mark.parametrize(("path", "metavar"), list(WRITERS.items()))
def test_every_output_is_o_out_with_a_file_or_dir_metavar_and_force(
    path: tuple[str, ...], metavar: str
) -> None:
    cmd = command(*path)
    out = option(cmd, "--out")
    assert out.opts == ["-o", "--out"] and out.metavar == metavar
    assert option(cmd, "--force").is_flag
    usage = CliRunner().invoke(cli, [*path, "--help"])
    assert usage.exit_code == 0 and f"-o, --out {metavar}" in usage.output


def test_no_command_spells_an_option_another_way() -> None:
    seen = {opt for path in all_commands() for p in command(*path).params for opt in p.opts}
    assert "--output" not in seen and "--out-dir" not in seen and "--overwrite" not in seen
    writers_with_force = {path for path in all_commands() if "--force" in _opts(command(*path))}
    assert writers_with_force == set(WRITERS)


def _opts(cmd: click.Command) -> set[str]:
    return {opt for p in cmd.params for opt in p.opts}


@pytest.mark.parametrize(
    ("path", "name", "metavar"),
    [
        (("run",), "--config", "FILE"),
        (("run",), "--log-dir", "DIR"),
        (("run",), "--zenoh-config", "FILE"),
        (("echo",), "--zenoh-config", "FILE"),
        (("replay",), "--config", "FILE"),
    ],
)
def test_path_options_say_file_or_dir(path: tuple[str, ...], name: str, metavar: str) -> None:
    assert option(command(*path), name).metavar == metavar


def test_fixed_values_are_choices() -> None:
    for path, name, values in (
        (("run",), "--sim-profile", sorted(PROFILES)),
        (("sim",), "--profile", sorted(PROFILES)),
        (("demo",), "--profile", sorted(PROFILES)),
        (("replay",), "--approach", list(APPROACHES)),
    ):
        kind = option(command(*path), name).type
        assert isinstance(kind, click.Choice) and list(kind.choices) == values, (path, name)
    bad = CliRunner().invoke(cli, ["run", "--sim-profile", "zigzag", "--check"])
    assert bad.exit_code == 2 and "'zigzag' is not one of" in bad.output


def _error_line(output: str) -> str:
    return next(line for line in output.splitlines() if line.startswith("Error:"))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--duration", "3600.001"], "must be > 0 and <= 3600 s, got 3600"),
        (["--duration", "0"], "must be > 0 and <= 3600 s, got 0"),
        (["--duration", "1e9"], "must be > 0 and <= 3600 s, got 1e+09"),
        (["--duration", "60", "--aid-rate", "101"], "must be > 0 and <= 100 Hz, got 101"),
        (["--duration", "60", "--aid-rate", "0"], "must be > 0 and <= 100 Hz, got 0"),
    ],
)
def test_sim_and_demo_share_their_ranges(tmp_path: Path, args: list[str], message: str) -> None:
    runner = CliRunner()
    sim = runner.invoke(cli, ["sim", *args, "-o", str(tmp_path / "s.mcap")])
    demo = runner.invoke(cli, ["demo", *args, "-o", str(tmp_path / "d")])
    assert sim.exit_code == demo.exit_code == 2
    assert message in _error_line(sim.output)
    assert _error_line(sim.output) == _error_line(demo.output)
    assert not (tmp_path / "s.mcap").exists() and not (tmp_path / "d").exists()


def test_a_folder_output_that_is_not_empty_needs_force(tmp_path: Path) -> None:
    log = tmp_path / "s.mcap"
    write_sim_log(log, 25.0)
    folder = tmp_path / "figures"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    runner = CliRunner()
    for args in (["demo", "-o", str(folder)], ["report", str(log), "-o", str(folder)]):
        refused = runner.invoke(cli, args)
        assert refused.exit_code == 2, refused.output
        assert f"{folder} is not empty (use --force" in refused.output
        assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]
    forced = runner.invoke(cli, ["report", str(log), "-o", str(folder), "--force"])
    assert forced.exit_code == 0, forced.output
    assert (folder / "rms.md").is_file() and (folder / "notes.txt").read_text() == "mine"
    empty = tmp_path / "empty"
    empty.mkdir()  # an empty folder is no overwrite
    first = runner.invoke(cli, ["report", str(log), "-o", str(empty)])
    assert first.exit_code == 0, first.output


@pytest.mark.parametrize(
    "args",
    [
        ["replay", "{missing}"],
        ["replay", "--verify", "{missing}"],
        ["report", "{missing}"],
        ["log", "info", "{missing}"],
        ["log", "recover", "{missing}", "-o", "{tmp}/out.mcap"],
        ["run", "--config", "{missing}", "--check"],
        ["run", "--zenoh-config", "{missing}", "--check"],
        ["echo", "--zenoh-config", "{missing}", "--timeout", "1"],
        ["replay", "{log}", "--config", "{missing}"],
    ],
)
def test_a_missing_input_is_exit_code_2_everywhere(tmp_path: Path, args: list[str]) -> None:
    log = tmp_path / "s.mcap"
    write_sim_log(log, 1.0)
    missing = tmp_path / "nope.file"
    filled = [a.format(missing=missing, tmp=tmp_path, log=log) for a in args]
    result = CliRunner().invoke(cli, filled)
    assert result.exit_code == 2, result.output
    assert "does not exist" in result.output and str(missing) in result.output


@pytest.mark.parametrize(
    "args",
    [
        ["sim", "--duration", "1", "-o", "{out}"],
        ["replay", "{log}", "-o", "{out}"],
        ["log", "recover", "{log}", "-o", "{out}"],
    ],
)
def test_an_existing_output_file_is_exit_code_2_and_kept(tmp_path: Path, args: list[str]) -> None:
    log = tmp_path / "s.mcap"
    write_sim_log(log, 1.0)
    out = tmp_path / "taken.mcap"
    out.write_bytes(b"keep me")
    result = CliRunner().invoke(cli, [a.format(out=out, log=log) for a in args])
    assert result.exit_code == 2, result.output
    assert f"{out} already exists (use --force to overwrite)" in result.output
    assert out.read_bytes() == b"keep me"


def test_the_readme_has_one_exit_code_table_with_every_code() -> None:
    text = README.read_text(encoding="utf-8")
    assert text.count("| exit code |") == 1
    table = text[text.index("| exit code |") :].split("\n\n", 1)[0]
    codes = re.findall(r"^\| `?(\d+)`? \|", table, flags=re.MULTILINE)
    assert codes == ["0", "1", "2", "129", "130", "143"]


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_signal_stops_a_paced_replay_and_leaves_no_half_written_output(
    tmp_path: Path, sig: str
) -> None:
    log = tmp_path / "s.mcap"
    write_sim_log(log, 30.0)
    out = tmp_path / "r.mcap"
    cmd = [sys.executable, "-c", "import sys; from navkf.cli import main; sys.exit(main())"]
    proc = subprocess.Popen(
        [*cmd, "replay", str(log), "--speed", "1", "-o", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=terminal_sigint,
    )
    try:
        deadline = time.monotonic() + 20.0
        while not out.exists() and time.monotonic() < deadline:  # replay under way
            time.sleep(0.05)
        assert out.exists()
        time.sleep(0.5)
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == (143 if sig == "SIGTERM" else 130), err
    assert not out.exists()  # the same for both: nothing half-written left behind
    assert "Traceback" not in err
    assert ("terminated" if sig == "SIGTERM" else "aborted") in err


@pytest.mark.parametrize(
    "args",
    [
        ["sim", "--seed", "{seed}", "-o", "x.mcap"],
        ["demo", "--seed", "{seed}"],
        ["run", "--sim-seed", "{seed}", "--check"],
    ],
)
@pytest.mark.parametrize("seed", [10**18 + 1, -1])
def test_every_seed_option_has_the_config_files_range(
    tmp_path: Path, args: list[str], seed: int
) -> None:
    argv = [str(tmp_path / a) if a.endswith(".mcap") else a.format(seed=seed) for a in args]
    result = CliRunner().invoke(cli, argv)
    assert result.exit_code == 2, result.output
    assert "must be an integer >= 0 and <= 1e+18" in result.output
    assert problem("seed", 10**18) is None  # the bound itself is a seed
