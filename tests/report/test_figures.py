"""The report's statistics against independent computations, and the one RMS/CSV definition."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from navkf.core.pipeline import PipelineConfig
from navkf.core.samples import AccelSample, Estimate, InputSample, PositionFix, Status
from navkf.core.wire import TOPICS
from navkf.estimator.config import NavigatorConfig
from navkf.logs import LogReader
from navkf.logs.source import LogSource
from navkf.replay import replay_log, replay_samples
from navkf.report import write_report
from navkf.report.accuracy import common_start, run_approaches
from navkf.report.figures import (
    GAP_PERIODS,
    _moving_rms,
    break_at_gaps,
    counter_rates,
    running_mean,
)
from navkf.report.outcomes import aid_outcomes
from navkf.report.series import EstimateSeries, LogSeries
from navkf.sim import SimConfig
from navkf.sim.stream import write_sim_log
from navkf.util.metrics import RMS_CSV_COLUMNS, RmsRow, rms, write_rms_tables


def test_rms_leaves_out_nan_and_keeps_inf() -> None:
    assert rms([3.0, math.nan, -4.0]) == pytest.approx(math.sqrt(12.5), rel=1e-15)
    assert math.isnan(rms([math.nan, math.nan]))
    assert math.isnan(rms([]))
    assert rms([1.0, math.inf]) == math.inf  # a diverged estimate is never averaged away
    assert rms([0.0, -0.0]) == 0.0
    assert rms([1e200, -1e200]) == pytest.approx(1e200, rel=1e-15)  # no overflow in x²
    rng = np.random.default_rng(5)
    x = rng.normal(size=1000)
    assert rms(x) == pytest.approx(float(np.sqrt(np.mean(x * x))), rel=1e-13)


def test_demo_and_report_write_the_same_csv_columns(tmp_path: Path) -> None:
    from navkf.demo import run_demo, write_table

    demo = tmp_path / "demo"
    demo.mkdir()
    write_table(run_demo(30.0, seed=2, settle_s=5.0), demo)
    log = tmp_path / "sim.mcap"
    write_sim_log(log, 30.0, SimConfig(seed=2))
    report = write_report(log, tmp_path / "report", settle_s=5.0)
    headers = []
    for path in (demo / "rms.csv", report.out_dir / "rms.csv"):
        with path.open(encoding="utf-8") as handle:
            reader = csv.reader(handle)
            headers.append(tuple(next(reader)))
            rows = list(reader)
        assert [r[0] for r in rows] == ["direct", "filtered", "open_loop", "closed_loop", "raw_aid"]
        assert all(r[4] == "5.0" for r in rows)  # the settling time is in every row
    assert headers == [RMS_CSV_COLUMNS, RMS_CSV_COLUMNS]


def test_rms_table_cells_round_trip(tmp_path: Path) -> None:
    rows = [RmsRow("a", 1.25, math.nan, 0.5)]
    write_rms_tables(rows, 3.0, tmp_path)
    with (tmp_path / "rms.csv").open(encoding="utf-8") as handle:
        (row,) = list(csv.DictReader(handle))
    assert float(row["position_rms_m"]) == 1.25
    assert math.isnan(float(row["velocity_rms_mps"]))
    assert "| a | 1.250 | — | 0.5000 |" in (tmp_path / "rms.md").read_text(encoding="utf-8")


def test_running_mean_averages_valid_samples_only_and_cuts_at_the_ends() -> None:
    rng = np.random.default_rng(11)
    values = rng.chisquare(1, size=57)
    valid = rng.random(57) > 0.3
    values[~valid] = 1e6  # a rejected aid's NIS must not leak in, nor be counted as 0
    window = 7
    got = running_mean(values, valid, window)
    index = np.flatnonzero(valid)
    for rank, i in enumerate(index):  # independent: slice the valid samples by rank
        lo, hi = max(0, rank - window // 2), min(index.size, rank + window // 2 + 1)
        assert got[i] == pytest.approx(float(np.mean(values[index[lo:hi]])), rel=1e-12)
    assert np.isnan(got[~valid]).all()
    # the ends use fewer samples, not zeros: a constant stays constant up to the edge
    flat = running_mean(np.full(10, 0.67), np.ones(10, dtype=bool), 21)
    assert np.allclose(flat, 0.67, rtol=1e-14)


def _status(t_s: float, **counters: int) -> Status:
    return Status(round(t_s * 1e9), "ok", dict(counters), None, None, None)


def test_counter_rates_are_differences_over_time() -> None:
    statuses = [
        _status(0.0, aid_accepted=0, aid_rejected_gate=0),
        _status(1.0, aid_accepted=1, aid_rejected_gate=0),
        _status(2.0, aid_accepted=2, aid_rejected_gate=1),
        _status(3.0, aid_accepted=2, aid_rejected_gate=3),
        _status(4.0, aid_accepted=1, aid_rejected_gate=3),  # counters restarted: 1 new
        _status(4.05, aid_accepted=2, aid_rejected_gate=3),  # closing sliver: merged
    ]
    edges, rates = counter_rates(statuses, ["aid_accepted", "aid_rejected_gate"])
    assert edges.tolist() == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.05])
    assert rates["aid_accepted"].tolist() == pytest.approx([1.0, 1.0, 0.0, 2.0 / 1.05])
    assert rates["aid_rejected_gate"].tolist() == pytest.approx([0.0, 1.0, 2.0, 0.0])
    edges, rates = counter_rates(statuses, ["aid_accepted"], min_interval_s=2.0)
    assert edges.tolist() == pytest.approx([0.0, 2.0, 4.05])
    assert rates["aid_accepted"].tolist() == pytest.approx([1.0, 2.0 / 2.05])


def _records_with_outliers(tmp_path: Path, bad: set[int]) -> list[tuple[int, InputSample]]:
    path = tmp_path / "sim.mcap"
    write_sim_log(path, 40.0, SimConfig(seed=6))
    out: list[tuple[int, InputSample]] = []
    k = 0
    with LogSource(path) as log:
        for t, s in log.samples(TOPICS):
            if isinstance(s, PositionFix):
                k += 1
                if k in bad:
                    s = PositionFix(s.stamp_ns, s.position_m + 60.0, s.std_m, s.source)
                out.append((t, s))
            elif isinstance(s, AccelSample):
                out.append((t, s))
    return out


def test_rejected_aids_stay_out_of_the_nis_statistics(tmp_path: Path) -> None:
    bad = {12, 25}
    inputs = _records_with_outliers(tmp_path, bad)
    config = PipelineConfig()
    outcomes = aid_outcomes(inputs, config)
    assert len(outcomes) == 41
    assert outcomes[0] == "initialized"
    assert [i + 1 for i, o in enumerate(outcomes) if o == "rejected_gate"] == sorted(bad)
    assert outcomes.count("accepted") == 41 - 1 - len(bad)
    series = LogSeries.from_records(replay_samples(inputs, config))
    series = dataclasses.replace(series, aid_outcome=tuple(outcomes))
    fused = series.innovation_fused()
    nis = series.innovations.nis
    rejected_rows = [j for j, i in enumerate(series.innovations.aid_index) if i + 1 in bad]
    assert len(rejected_rows) == 2 and not fused[rejected_rows].any()
    assert (nis[rejected_rows] > NavigatorConfig().nis_gate).all()
    assert int(fused.sum()) == 41 - 1 - len(bad)  # the initialising aid has no finite NIS
    # the report's mean of fused NIS against the filter's own running mean (same window)
    window = NavigatorConfig().nis_window
    fused_nis = nis[fused]
    last_status = [s for _, s in replay_samples(inputs, config) if isinstance(s, Status)][-1]
    assert last_status.nis_mean == pytest.approx(float(np.mean(fused_nis[-window:])), rel=1e-9)


def test_every_approach_starts_from_the_first_aid(tmp_path: Path) -> None:
    inputs = _records_with_outliers(tmp_path, set())
    start = common_start(inputs)
    first_aid = next(s for _, s in inputs if isinstance(s, PositionFix))
    assert start is not None and start.position_m == first_aid.position_m
    series = run_approaches(inputs, PipelineConfig())
    for name in ("direct", "filtered", "open_loop"):
        assert series[name].position_m[0] == first_aid.position_m, name
        assert series[name].velocity_mps[0] == 0.0
    closed = series["closed_loop"]
    # the Navigator's first estimate (same stamp as the aid, processed first) has no position
    assert math.isnan(closed.position_m[0])
    assert closed.position_m[1] == pytest.approx(first_aid.position_m, abs=0.01)
    # the KFs do not fuse the starting aid twice: open == closed loop to rounding
    # (up to the ½Δt² mechanization term: measured 3.6e-4 m, 1.1e-4 m/s over 40 s; fusing
    # the starting aid twice makes it 0.67 m)
    assert np.abs(series["open_loop"].position_m[1:] - closed.position_m[1:]).max() < 2e-3
    assert np.abs(series["open_loop"].velocity_mps[1:] - closed.velocity_mps[1:]).max() < 1e-3
    # a configured known start is used by all four instead
    known = PipelineConfig(navigator=NavigatorConfig(initial_position_m=3.5))
    start = common_start(inputs, known)
    assert start is not None and start.position_m == 3.5 and start.aid_index is None
    assert run_approaches(inputs, known, ["direct"])["direct"].position_m[0] == 3.5


@pytest.mark.parametrize("duration_s", [0.5, 1.0, 1.99])
def test_a_log_shorter_than_the_rms_window_still_reports(tmp_path: Path, duration_s: float) -> None:
    # the approaches figure's 2 s sliding RMS window used to be longer than the log
    log = tmp_path / "short.mcap"
    write_sim_log(log, duration_s, SimConfig(seed=3))
    result = write_report(log, tmp_path / "rep", settle_s=0.0)
    pngs = sorted(p.name for p in result.figures if p.suffix == ".png")
    assert "approaches.png" in pngs and len(pngs) >= 5
    assert all((tmp_path / "rep" / name).stat().st_size > 1000 for name in pngs)


def test_moving_rms_clamps_its_window_to_a_short_series() -> None:
    x = np.array([3.0, 4.0, math.nan, 0.0])
    got = _moving_rms(x, 200)  # window longer than the series: clamped to its length, 4
    assert got.shape == x.shape

    def ref(i: int) -> float:  # np.convolve(mode="same") centres a 4-window on [i-2, i+1]
        window = [v for v in x[max(0, i - 2) : i + 2] if math.isfinite(v)]
        return math.sqrt(sum(v * v for v in window) / len(window))

    np.testing.assert_allclose(got, [ref(i) for i in range(4)], rtol=1e-15)
    inner = _moving_rms(np.arange(10.0), 3)
    assert inner.shape == (10,) and inner[5] == pytest.approx(math.sqrt((16 + 25 + 36) / 3))


def test_a_report_over_an_earlier_one_leaves_none_of_its_files(tmp_path: Path) -> None:
    long_log, short_log, out = tmp_path / "long.mcap", tmp_path / "short.mcap", tmp_path / "r"
    write_sim_log(long_log, 130.0, SimConfig(seed=4))  # long enough for states_zoom.png
    write_sim_log(short_log, 5.0, SimConfig(seed=4))
    first = write_report(long_log, out)
    assert (out / "states_zoom.png").exists() and (out / "errors.png").exists()
    (out / "notes.txt").write_text("mine")  # not a report file: kept
    second = write_report(short_log, out)
    names = {p.name for p in (*second.figures, *second.tables)}
    assert "states_zoom.png" not in names
    left = {p.name for p in out.iterdir()}
    assert left == names | {"notes.txt"}
    assert len(first.figures) == len(second.figures) + 1


def test_lines_break_at_gaps_of_more_than_a_few_periods() -> None:
    t = np.concatenate((np.arange(0.0, 1.0, 0.1), 1.0 + 628.0 + np.arange(0.0, 1.0, 0.1)))
    y = np.arange(t.size, dtype=np.float64)
    t2, y2, s2 = break_at_gaps(t, y, 2 * y)
    assert t2.size == t.size + 1 and np.isnan(y2[10]) and np.isnan(s2[10])
    assert t[9] < t2[10] < t[10]  # the NaN sits inside the gap: the line breaks there
    np.testing.assert_array_equal(np.delete(y2, 10), y)
    # a step just under GAP_PERIODS periods is no gap; just over it is one
    for step, breaks in ((GAP_PERIODS * 0.1 * 0.9, False), (GAP_PERIODS * 0.1 * 1.1, True)):
        t = np.concatenate((np.arange(0.0, 1.0, 0.1), 0.9 + step + np.arange(0.0, 1.0, 0.1)))
        assert (break_at_gaps(t, t)[0].size == t.size + 1) is breaks


def test_a_kf_without_position_sigma_still_has_a_covariance() -> None:
    """A closed-loop run that never fused an aid: position σ NaN, velocity σ finite (issue 19)."""
    nan = math.nan
    kf = [Estimate(k, k, 0.0, 0.0, 0.0, nan, 0.1, 0.07, "initializing") for k in range(5)]
    assert EstimateSeries.from_estimates(kf, "closed_loop").has_std
    direct = [Estimate(k, k, 0.0, 0.0, 0.0, nan, nan, nan, "ok", "direct") for k in range(5)]
    assert not EstimateSeries.from_estimates(direct, "direct").has_std


@pytest.mark.parametrize("duration_s", [33.0, 37.5])
def test_the_last_rate_interval_is_not_a_short_tail(tmp_path: Path, duration_s: float) -> None:
    """A 1 Hz aid over 5 s intervals: every interval ≥ 5 s, each rate 1 within one aid.

    The statuses are a real replay's (`navkf replay` of a simulated log whose length is
    not a multiple of 5 s; its final status counts the last aid). With a 2.5 s tail the
    last rate read 1.2 aids per second (3 aids), with a 3 s one 1.33.
    """
    log, out = tmp_path / "sim.mcap", tmp_path / "replayed.mcap"
    write_sim_log(log, duration_s, SimConfig(seed=3))
    replay_log(log, out)
    with LogReader(out) as reader:
        statuses = [s for _, s in reader.iter_samples() if isinstance(s, Status)]
    edges, rates = counter_rates(statuses, ["aid_accepted"], min_interval_s=5.0)
    widths = np.diff(edges)
    assert edges[-1] == pytest.approx(duration_s)
    assert widths.min() >= 5.0 - 1e-6, widths
    # whole aids in each interval: off by at most one from the 1 Hz truth, and the tail's
    # extra aid spread over at least 5 s
    assert np.all(np.abs(rates["aid_accepted"][1:] - 1.0) <= 1.0 / widths[1:] + 1e-9), rates
    assert rates["aid_accepted"][-1] < 1.15, rates
