"""``navkf replay --smooth``: /navkf/smoothed in the output, read back by report and verify."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from navkf.core.topics import ESTIMATE_TOPIC, SMOOTHED_TOPIC, TRUTH_TOPIC
from navkf.errors import NavkfError
from navkf.logs.source import LogSource
from navkf.replay.filter_setup import resolve_filter
from navkf.replay.smooth import smooth_log
from tests.conftest import run_navkf


@pytest.fixture(scope="module")
def smoothed_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("smooth")
    raw, out = folder / "s.mcap", folder / "r.mcap"
    assert run_navkf("sim", "--duration", "120", "--seed", "4", "-o", raw).returncode == 0
    done = run_navkf("replay", raw, "-o", out, "--smooth")
    assert done.returncode == 0, done.stderr
    assert "smoothed 12001 estimates (fixed-interval RTS, 1 segment)" in done.stdout
    return out


def _series(path: Path) -> dict[str, dict[int, object]]:
    out: dict[str, dict[int, object]] = {ESTIMATE_TOPIC: {}, SMOOTHED_TOPIC: {}, TRUTH_TOPIC: {}}
    with LogSource(path) as log:
        for _, topic, _, sample in log.records(list(out)):
            out[topic][sample.stamp_ns] = sample  # type: ignore[union-attr]
        assert log.problems() == []  # written in log-time order: nothing to reorder
    return out


def test_smoothed_topic_pairs_every_estimate_and_beats_it(smoothed_log: Path) -> None:
    s = _series(smoothed_log)
    est, sm, truth = s[ESTIMATE_TOPIC], s[SMOOTHED_TOPIC], s[TRUTH_TOPIC]
    assert len(est) == len(sm) == 12001
    for stamp, e in est.items():
        m = sm[stamp]
        assert (m.seq, m.status, m.approach) == (e.seq, e.status, e.approach)  # type: ignore[attr-defined]
        if e.status == "initializing":  # type: ignore[attr-defined]
            assert math.isnan(m.position_m) and math.isnan(m.position_std_m)  # type: ignore[attr-defined]
        else:  # smoothing never adds uncertainty
            assert m.position_std_m <= e.position_std_m + 1e-12  # type: ignore[attr-defined]
    late = [k for k in est if k >= 20_000_000_000]

    def rms(series: dict[int, object]) -> float:
        return math.sqrt(
            np.mean([(series[k].position_m - truth[k].position_m) ** 2 for k in late])  # type: ignore[attr-defined]
        )

    assert rms(sm) < 0.6 * rms(est)


def test_verify_and_report_read_the_smoothed_log(smoothed_log: Path, tmp_path: Path) -> None:
    verify = run_navkf("replay", "--verify", smoothed_log)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    report = run_navkf("report", smoothed_log, "-o", tmp_path / "rep")
    assert report.returncode == 0, report.stderr
    with (tmp_path / "rep" / "rms.csv").open() as f:
        rows = {
            r["approach"] if "approach" in r else next(iter(r.values())): r
            for r in csv.DictReader(f)
        }
    assert "smoothed" in rows and "closed_loop" in rows
    values = {
        name: [float(v) for k, v in row.items() if "position" in k] for name, row in rows.items()
    }
    assert values["smoothed"][0] < 0.6 * values["closed_loop"][0]


def test_smooth_refuses_what_it_cannot_do(smoothed_log: Path, tmp_path: Path) -> None:
    both = run_navkf("replay", smoothed_log, "--smooth", "--verify")
    assert both.returncode == 2 and "--smooth" in both.stderr
    other = run_navkf(
        "replay", smoothed_log, "--smooth", "--approach", "open_loop", "-o", tmp_path / "o.mcap"
    )
    assert other.returncode == 2 and "closed-loop" in other.stderr
    assert not (tmp_path / "o.mcap").exists()


def test_estimates_of_another_filter_are_not_smoothed(smoothed_log: Path, tmp_path: Path) -> None:
    """The log's estimates must be the re-run filter's: smoothing them with another
    configuration is refused and the file is left as it was."""
    config = tmp_path / "other.toml"
    config.write_text("[filter]\nbias_tau_s = 3.0\n")
    before = smoothed_log.read_bytes()
    with pytest.raises(NavkfError, match="not the re-run closed-loop filter"):
        smooth_log(smoothed_log, resolve_filter(config))
    assert smoothed_log.read_bytes() == before
    assert not list(smoothed_log.parent.glob(".*.tmp"))
