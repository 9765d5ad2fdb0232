"""navkf.report on real MCAP logs: figures exist and the numbers match independent sums."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from navkf.cli import cli
from navkf.core.samples import Estimate, PositionFix, Truth
from navkf.logs import LogReader
from navkf.replay import ReplayError, replay_log, resolve_filter
from navkf.report import default_report_dir, load_log, write_report
from tests.report.conftest import SimLog


def png_ok(path: Path) -> None:
    import matplotlib.image

    image = matplotlib.image.imread(path)
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 600
    assert float(np.std(image[..., :3])) > 0.05  # something was drawn


def by_stamp(path: Path) -> tuple[dict[int, Estimate], dict[int, Truth], list[PositionFix]]:
    estimates: dict[int, Estimate] = {}
    truth: dict[int, Truth] = {}
    aids: list[PositionFix] = []
    with LogReader(path) as reader:
        for _, s in reader.iter_samples():
            if isinstance(s, Estimate):
                estimates[s.stamp_ns] = s
            elif isinstance(s, Truth):
                truth[s.stamp_ns] = s
            elif isinstance(s, PositionFix):
                aids.append(s)
    return estimates, truth, aids


def test_report_with_truth(sim_log: SimLog, tmp_path: Path) -> None:
    replayed = tmp_path / "replayed.mcap"
    replay_log(sim_log(60.0, seed=21), replayed)
    out = tmp_path / "report"
    result = write_report(replayed, out, settle_s=20.0)

    names = sorted(p.name for p in result.figures)
    assert names == ["approaches.png", "errors.png", "innovations.png", "states.png", "status.png"]
    for path in result.figures:
        png_ok(path)
    assert not result.log.replayed  # the log had estimates: they are what is shown

    with (out / "rms.csv").open() as handle:
        rows = {row["way"]: row for row in csv.DictReader(handle)}
    assert set(rows) == {"direct", "filtered", "open_loop", "closed_loop", "raw_aid"}

    # independent RMS of the recorded closed-loop estimates against truth, t >= 20 s
    estimates, truth, aids = by_stamp(replayed)
    errors = [
        (e.position_m - truth[t].position_m, e.velocity_mps - truth[t].velocity_mps)
        for t, e in estimates.items()
        if t >= 20_000_000_000
    ]
    rms_p = math.sqrt(sum(p * p for p, _ in errors) / len(errors))
    rms_v = math.sqrt(sum(v * v for _, v in errors) / len(errors))
    assert float(rows["closed_loop"]["position_rms_m"]) == pytest.approx(rms_p, rel=1e-12)
    assert float(rows["closed_loop"]["velocity_rms_mps"]) == pytest.approx(rms_v, rel=1e-12)
    aid_err = [a.position_m - truth[a.stamp_ns].position_m for a in aids if a.stamp_ns >= 20e9]
    rms_aid = math.sqrt(sum(x * x for x in aid_err) / len(aid_err))
    assert float(rows["raw_aid"]["position_rms_m"]) == pytest.approx(rms_aid, rel=1e-12)
    # the filter beats its own aid; integrating the raw accelerometer drifts far off
    assert rms_p < rms_aid < float(rows["direct"]["position_rms_m"])
    assert rows["direct"]["accel_bias_rms_mps2"] == "nan"  # not estimated by direct integration
    assert "| closed_loop |" in (out / "rms.md").read_text()


def test_innovations_are_aid_minus_prediction(sim_log: SimLog, tmp_path: Path) -> None:
    replayed = tmp_path / "r.mcap"
    replay_log(sim_log(10.0, seed=3), replayed)
    series = load_log(replayed).series
    estimates, _, aids = by_stamp(replayed)
    inn = series.innovations
    # the first aid (t = 0) arrives before any position estimate: no innovation
    expected = [
        (
            a.position_m - estimates[a.stamp_ns].position_m,
            math.hypot(estimates[a.stamp_ns].position_std_m, a.std_m),
        )
        for a in aids
        if not math.isnan(estimates[a.stamp_ns].position_m)
    ]
    assert len(expected) == 10
    finite = np.isfinite(inn.innovation_m)
    assert inn.innovation_m[finite].tolist() == [z for z, _ in expected]
    assert inn.innovation_std_m[finite].tolist() == [s for _, s in expected]
    assert np.allclose(inn.nis[finite], [(z / s) ** 2 for z, s in expected])


def test_report_without_truth_or_estimates(sim_log: SimLog, tmp_path: Path) -> None:
    no_truth = tmp_path / "no_truth.mcap"
    replay_log(sim_log(8.0), no_truth, setup=resolve_filter(approach="direct"), copy_truth=False)
    result = write_report(no_truth, tmp_path / "a")
    assert sorted(p.name for p in result.figures) == ["innovations.png", "states.png", "status.png"]
    assert result.rms == [] and not (tmp_path / "a" / "rms.csv").exists()
    for path in result.figures:
        png_ok(path)
    assert result.log.series.estimates.approach == "direct"
    assert not result.log.series.estimates.has_std

    raw = sim_log(8.0, name="raw.mcap")  # inputs and truth only: replayed in memory
    loaded = load_log(raw)
    assert loaded.replayed and len(loaded.series.estimates) == 801


def test_cli_report(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(30.0, seed=8)
    result = CliRunner().invoke(cli, ["report", str(source)])
    assert result.exit_code == 0, result.output
    assert "replayed in memory" in result.output
    assert "| closed_loop |" in result.output
    folder = default_report_dir(source)
    assert folder == tmp_path / "sim_report"
    assert f"wrote {folder / 'errors.png'}" in result.output
    assert (folder / "rms.md").is_file()


def test_cli_report_bad_input(tmp_path: Path) -> None:
    from navkf.cli import main

    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"\x00" * 40)
    with pytest.raises(SystemExit) as exc:
        main(["report", str(bad)])
    assert exc.value.code == 1


def test_report_of_a_log_without_readable_inputs_is_one_error(
    sim_log: SimLog, tmp_path: Path
) -> None:
    from navkf.cli import main

    source = sim_log(5.0)
    with LogReader(source) as reader:
        first = reader.chunks[0]
    cut = tmp_path / "cut.mcap"
    # inside the first chunk: channels, no messages
    cut.write_bytes(source.read_bytes()[: first.offset + first.length // 2])
    with pytest.raises(ReplayError, match="no readable inputs"):
        load_log(cut)
    with pytest.raises(SystemExit) as exc:
        main(["report", str(cut), "-o", str(tmp_path / "r")])
    assert exc.value.code == 1
    assert not (tmp_path / "r").exists()  # nothing written for a log that says nothing


def test_cli_report_config_filter_is_used_like_replay(sim_log: SimLog, tmp_path: Path) -> None:
    """`report --config` runs the [filter] of the file (issue 19: it used the defaults)."""
    source = sim_log(8.0, seed=5, name="raw.mcap")  # no estimates: replayed in memory
    config = tmp_path / "f.toml"
    config.write_text('[filter]\napproach = "direct"\n')
    result = CliRunner().invoke(cli, ["report", str(source), "--config", str(config)])
    assert result.exit_code == 0, result.output
    assert f"approach direct; filter from --config {config})" in result.output
    loaded = load_log(source, config_path=config)
    assert loaded.series.estimates.approach == "direct" and not loaded.series.estimates.has_std
    default = CliRunner().invoke(cli, ["report", str(source), "-o", str(tmp_path / "d")])
    assert "approach closed_loop; filter from defaults)" in default.output
