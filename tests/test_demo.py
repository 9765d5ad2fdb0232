"""``navkf demo``: the seed's comparison, its figures and its table."""

from __future__ import annotations

import csv
import inspect
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from navkf.cli.demo import demo as demo_command
from navkf.demo import run_demo, write_figures, write_table

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
README = Path(__file__).resolve().parents[1] / "README.md"


def test_demo_ranks_the_approaches_like_the_seed() -> None:
    result = run_demo(60.0, seed=3, settle_s=15.0)
    rms = {row.name: row for row in result.rms}
    closed = rms["closed_loop"].position_m
    # Direct and filtered integration drift; the aided filters beat even the raw aid.
    assert closed < rms["raw_aid"].position_m
    assert closed < rms["filtered"].position_m / 3
    assert closed < rms["direct"].position_m / 3
    # For this linear model open and closed loop are the same filter (see docs/estimator.md).
    assert closed == pytest.approx(rms["open_loop"].position_m, rel=1e-3)
    assert math.isnan(rms["direct"].accel_bias_mps2)
    # A 1 Hz, 2.5 m aid barely observes the bias (filter σ_b ≈ 0.066 m/s² against the
    # prior σ_BI = 0.069), so check the table's bias RMS against the filter's own σ_b.
    window = result.block.time_s >= result.settle_s
    sigma_b = math.sqrt(float(np.mean(result.trajectories["closed_loop"].std[window, 2] ** 2)))
    ratio = rms["closed_loop"].accel_bias_mps2 / sigma_b
    assert 0.5 < ratio < 1.5  # measured 0.049 / 0.066 = 0.74


def test_demo_writes_every_figure_and_the_table(tmp_path: Path) -> None:
    result = run_demo(30.0, seed=1, settle_s=5.0)
    figures = write_figures(result, tmp_path)
    assert len(figures) == 9
    for path in figures:
        data = path.read_bytes()
        assert data.startswith(PNG_MAGIC), path
        assert len(data) > 20_000, f"{path} looks empty ({len(data)} bytes)"
    md, table = write_table(result, tmp_path)
    with table.open(encoding="utf-8") as handle:
        rows = {row["way"]: row for row in csv.DictReader(handle)}
    assert set(rows) == {"direct", "filtered", "open_loop", "closed_loop", "raw_aid"}
    closed = next(r for r in result.rms if r.name == "closed_loop")
    assert float(rows["closed_loop"]["position_rms_m"]) == closed.position_m
    assert "| closed_loop |" in md.read_text(encoding="utf-8")


def test_demo_cli_runs_as_a_program(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "navkf",
            "demo",
            "--duration",
            "30",
            "--settle",
            "5",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "| closed_loop |" in proc.stdout
    assert str(out.resolve()) in proc.stdout
    assert len(list(out.glob("*.png"))) == 9


def test_demo_cli_rejects_bad_arguments_without_traceback(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "navkf", "demo", "--aid-rate", "3", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "aid_rate_hz" in proc.stderr


def readme_demo_table() -> tuple[dict[str, str], dict[str, list[str]]]:
    """The scenario line and the rows of the README's ``make demo`` table."""
    text = README.read_text(encoding="utf-8")
    head = re.search(
        r"`make demo` \((?P<duration_s>[\d.]+) s (?P<profile>\w+), seed (?P<seed>\d+), "
        r"aid (?P<aid_rate_hz>[\d.]+) Hz; RMS over t ≥ (?P<settle_s>[\d.]+) s\):\n\n"
        r"\| way \|.*\n\|[-:|]+\n(?P<rows>(?:\|.*\|\n)+)",
        text,
    )
    assert head is not None, "README: the make demo table is missing or reformatted"
    rows = {}
    for line in head["rows"].splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    scenario = {k: v for k, v in head.groupdict().items() if k != "rows"}
    return scenario, rows


def test_readme_demo_table_is_what_make_demo_prints() -> None:
    """Pinned both ways: a drift of the demo or an edit of the README table fails."""
    scenario, rows = readme_demo_table()
    defaults = {p.name: p.default for p in demo_command.params}
    signature = inspect.signature(run_demo).parameters
    kwargs = {
        name: defaults.get(name, signature[name].default)
        for name in ("duration_s", "seed", "profile", "aid_rate_hz", "discretization", "settle_s")
    }
    # the README's scenario line is what `navkf demo` runs without options
    assert {k: type(kwargs[k])(v) for k, v in scenario.items()} == {k: kwargs[k] for k in scenario}
    duration_s = kwargs.pop("duration_s")
    result = run_demo(duration_s, **kwargs)

    def cell(value: float, digits: int) -> str:
        return "—" if math.isnan(value) else f"{value:.{digits}f}"

    got = {
        r.name: [cell(r.position_m, 3), cell(r.velocity_mps, 3), cell(r.accel_bias_mps2, 4)]
        for r in result.rms
    }
    assert got == rows
