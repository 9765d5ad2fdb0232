"""``navkf tune``: simulated logs with known truth, through the library and the real CLI.

The logs are short (a few minutes at 5 Hz aids) so that a whole tune runs in seconds;
the 3 × 20 min goal is benchmarks/bench_tune.py. Truth: VRW 3 mg/√Hz, bias σ 5 mg,
T_c 30 s, an aid whose true σ is 0.32× what each fix claims, no delay.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest
from scipy.stats import norm
from scipy.stats import t as student_t

from navkf.estimator.model import AccelErrorModel
from navkf.logs.source import LogSource
from navkf.sim import SimConfig
from navkf.sim.stream import write_sim_log
from navkf.tune.fit import TuneResult, tune
from navkf.tune.likelihood import HOLD_OUT_EVERY, evaluate, load_log, tail_constant, term
from navkf.util.batch import Batch
from tests.conftest import run_navkf

CLAIMED_M = 2.5
TRUE_M = 0.32 * CLAIMED_M
TRUTH = AccelErrorModel.from_datasheet(3.0, 5.0, 30.0)


def _sim(
    path: Path,
    seconds: float,
    seed: int,
    *,
    source: str = "sim",
    true_m: float = TRUE_M,
    dof: float | None = None,
) -> Path:
    config = SimConfig(
        aid_rate_hz=5.0,
        accel=TRUTH,
        position_std_m=true_m,
        claimed_std_m=CLAIMED_M,
        seed=seed,
        aid_noise_dof=dof,
    )
    write_sim_log(path, seconds, config, source=source)
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("tune")
    return [_sim(folder / f"sim{seed}.mcap", 150.0, seed) for seed in (1, 2)]


@pytest.fixture(scope="module")
def tuned(logs: list[Path]) -> TuneResult:
    with Batch(1) as batch:
        return tune([(str(p), None) for p in logs], {}, batch)


@pytest.fixture(scope="module")
def heavy(tmp_path_factory: pytest.TempPathFactory) -> TuneResult:
    """The same logs with Student-t(3) aid errors of scale TRUE_M."""
    folder = tmp_path_factory.mktemp("tune_heavy")
    paths = [_sim(folder / f"heavy{seed}.mcap", 150.0, seed, dof=3.0) for seed in (1, 2)]
    with Batch(1) as batch:
        return tune([(str(p), None) for p in paths], {}, batch)


def _fitted(result: TuneResult, key: str) -> tuple[float, float, float, bool]:
    f = next(f for f in result.fitted if f.param.key == key)
    return f.value, f.low, f.high, f.identifiable


def test_a_term_is_twice_the_gaussian_or_student_t_nll() -> None:
    # scipy's densities, an independent implementation
    for nu, s in ((0.3, 0.04), (-2.0, 1.5), (10.0, 2.0), (0.0, 0.5)):
        gauss = -2.0 * float(norm.logpdf(nu, scale=math.sqrt(s)))
        assert term(nu, s, 0.0, tail_constant(0.0)) == pytest.approx(gauss, rel=1e-12)
        for tail in (0.05, 1.0 / 3.0, 1.0):
            heavy = -2.0 * float(student_t.logpdf(nu, 1.0 / tail, scale=math.sqrt(s)))
            assert term(nu, s, tail, tail_constant(tail)) == pytest.approx(heavy, rel=1e-10)
        # a vanishing tail is the Gaussian: no jump where the fit starts
        assert term(nu, s, 1e-7, tail_constant(1e-7)) == pytest.approx(gauss, rel=1e-5, abs=1e-5)
    # an outlier of 10 scales: the Gaussian pays 100, Student-t(3) 4 log(1 + 100/3)
    assert term(10.0, 1.0, 0.0, 0.0) == 100.0
    assert term(10.0, 1.0, 1 / 3, 0.0) == pytest.approx(4.0 * math.log(1.0 + 100.0 / 3.0))


def test_evaluate_sums_the_innovations_of_every_fused_aid_and_holds_every_fifth_out(
    logs: list[Path],
) -> None:
    inputs = load_log(logs[0])
    fixes = inputs.counts["gps"]
    got = evaluate(inputs.samples, {"aids": {"gps": {"std_scale": 0.32}}}, record=True)
    # every fifth fix held out; the rest fused but the first (it sets the position)
    assert got.held_out["gps"] == fixes // HOLD_OUT_EVERY
    assert got.fused["gps"] == fixes - fixes // HOLD_OUT_EVERY - 1
    assert len(got.innovations) == got.fused["gps"]
    # the NLL is ½ Σ (log 2πS + ν²/S) of exactly those innovations
    nll = 0.5 * sum(math.log(2 * math.pi * s) + nu * nu / s for _, _, nu, s in got.innovations)
    assert got.nll == pytest.approx(nll, rel=1e-12)
    # with heavy tails, the t(4) terms of the same innovations (the filter run is the same)
    t4 = evaluate(inputs.samples, {"aids": {"gps": {"std_scale": 0.32}}}, record=True, tail=0.25)
    assert t4.innovations == got.innovations
    t4_nll = -sum(float(student_t.logpdf(nu, 4.0, scale=s**0.5)) for _, _, nu, s in t4.innovations)
    assert t4.nll == pytest.approx(t4_nll, rel=1e-10)
    # at the true σ the innovations are N(0, S): NIS mean ≈ 1, ≈ 68 % of held-out fixes in 1σ
    nis = [nu * nu / s for _, _, nu, s in got.innovations]
    assert 0.8 < sum(nis) / len(nis) < 1.25
    assert 0.55 < got.within_1["gps"] / got.held_out["gps"] < 0.8
    # at the claimed σ (3× too wide) the same fixes are far inside 1σ
    wide = evaluate(inputs.samples, {}, record=False)
    assert wide.within_1["gps"] / wide.held_out["gps"] > 0.9
    assert wide.nll > got.nll + 50


@pytest.mark.slow
def test_the_truth_is_recovered_within_the_intervals(tuned: TuneResult) -> None:
    scale, lo, hi, ok = _fitted(tuned, "aids.gps.std_scale")
    assert ok and lo < 0.32 < hi and 0.28 < scale < 0.37 and hi / lo < 1.3
    bias, lo, hi, ok = _fitted(tuned, "bias_instability_mg")
    assert ok and lo < 5.0 < hi and hi / lo < 4.0 and lo < bias < hi
    tau, lo, hi, ok = _fitted(tuned, "bias_tau_s")
    assert ok and lo < 30.0 < hi and lo < tau < hi
    delay, lo, hi, ok = _fitted(tuned, "aids.gps.delay_s")
    assert ok and lo == 0.0 <= delay < hi < 0.05
    # VRW at 3 mg/√Hz moves a 0.8 m aid by nothing measurable: kept at the prior, said so
    vrw, _, _, ok = _fitted(tuned, "vrw_mg_per_rthz")
    assert not ok and vrw == 1.0
    assert tuned.nll_after < tuned.nll_before - 100
    assert 0 < tuned.evaluations < 400
    # Gaussian errors: the tails fitted at (or near) none, the σ written as fitted
    tail, lo, hi, ok = _fitted(tuned, "innovation_tail")
    assert ok and lo == 0.0 <= tail < 0.1 and hi < 0.3
    assert 1.0 <= tuned.sigma_factor < 1.02


def test_heavy_tails_are_fitted_and_the_sigma_written_holds_68_percent(heavy: TuneResult) -> None:
    # the aid's errors have 3 degrees of freedom; the innovations add the filter's own
    # Gaussian prediction error, so their tails are lighter: 4 degrees of freedom here
    tail, lo, hi, ok = _fitted(heavy, "innovation_tail")
    assert ok and 0.15 < lo < tail < hi < 0.4 and 0.2 < tail < 1.0 / 3.0
    factor = float(student_t.ppf(norm.cdf(1.0), 1.0 / tail))
    assert heavy.sigma_factor == pytest.approx(factor, rel=1e-12) and 1.1 < factor < 1.35
    # the fit finds the errors' scale; the σ written is that × the t's 68 % half-width
    scale = next(f for f in heavy.fitted if f.param.key == "aids.gps.std_scale")
    assert 0.8 * 0.32 < scale.optimum < 1.2 * 0.32
    assert scale.value == pytest.approx(scale.optimum * factor, rel=1e-12)
    assert heavy.table["aids"]["gps"]["std_scale"] == pytest.approx(scale.value, rel=1e-12)
    vrw = next(f for f in heavy.fitted if f.param.key == "vrw_mg_per_rthz")
    assert vrw.value == pytest.approx(vrw.optimum * factor, rel=1e-12)
    tau = next(f for f in heavy.fitted if f.param.key == "bias_tau_s")
    assert tau.value == tau.optimum  # a time, not a σ: unscaled
    # held out: ~68 % within 1σ (a Gaussian fit of the same errors: far more), > 90 % in 3σ
    n = sum(e.held_out["gps"] for e in heavy.after)
    within_1 = sum(e.within_1["gps"] for e in heavy.after) / n
    within_3 = sum(e.within_3["gps"] for e in heavy.after) / n
    assert n > 100 and 0.6 < within_1 < 0.76 and within_3 > 0.92


def test_jobs_2_and_a_dask_local_cluster_give_the_same_numbers(tmp_path: Path) -> None:
    import distributed  # the dev extra installs it: a missing one fails, never skips

    short = _sim(tmp_path / "short.mcap", 60.0, 3)
    args = ([(str(short), None)], {})
    with Batch(1) as batch:
        one = tune(*args, batch)
    with Batch(2) as batch:
        two = tune(*args, batch)
    with (
        distributed.LocalCluster(
            n_workers=2,
            processes=True,
            threads_per_worker=1,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        distributed.Client(cluster) as client,
        Batch(dask=client) as batch,
    ):
        assert "Dask cluster" in batch.where
        dask = tune(*args, batch)
    for other in (two, dask):
        assert other.table == one.table
        assert other.nll_after == one.nll_after and other.nll_before == one.nll_before
        assert other.evaluations == one.evaluations
        assert [(f.value, f.low, f.high) for f in other.fitted] == [
            (f.value, f.low, f.high) for f in one.fitted
        ]


# -- the real CLI ----------------------------------------------------------------------


def test_cli_writes_a_toml_that_replay_takes_and_pngs(tmp_path: Path, logs: list[Path]) -> None:
    out, plots = tmp_path / "filter.toml", tmp_path / "plots"
    done = run_navkf("tune", logs[0], "-o", out, "--plot", plots, "--jobs", "2", timeout_s=240)
    assert done.returncode == 0, done.stderr
    assert "likelihood evaluations" in done.stdout and "held-out aids" in done.stdout
    table = tomllib.loads(out.read_text())["filter"]
    assert 0.28 < table["aids"]["gps"]["std_scale"] < 0.37
    assert 0.28 < table["aids"]["gps"]["std_scale"] < 0.37
    assert 0.0 <= table["aids"]["gps"]["delay_s"] < 0.03
    for name in ("likelihood_profiles.png", "innovations.png"):
        assert (plots / name).stat().st_size > 20_000
    replayed = tmp_path / "replayed.mcap"
    again = run_navkf("replay", logs[0], "--config", out, "-o", replayed)
    assert again.returncode == 0, again.stderr
    with LogSource(replayed) as source:
        recorded = source.metadata["navkf.replay"]["filter_toml"]
    assert "std_scale = " + repr(table["aids"]["gps"]["std_scale"]) in recorded


def _refused(*args: str | Path) -> str:
    done = run_navkf("tune", *args, timeout_s=240)
    assert done.returncode == 1 and done.stdout == "", (done.returncode, done.stdout)
    errors = [line for line in done.stderr.splitlines() if line.startswith("navkf: error:")]
    assert len(errors) == 1 and "Traceback" not in done.stderr, done.stderr
    return errors[0]


def test_cli_refuses_logs_of_different_vehicles(tmp_path: Path, logs: list[Path]) -> None:
    other = _sim(tmp_path / "other.mcap", 30.0, 4, source="px4")
    line = _refused(logs[0], other)
    assert "logs of different vehicles" in line and "px4" in line and "sim" in line


def test_cli_refuses_too_little_aid_data(tmp_path: Path) -> None:
    tiny = _sim(tmp_path / "tiny.mcap", 20.0, 5)  # 101 fixes: 80 fused, 125 needed
    line = _refused(tiny)
    assert "too little aid data" in line and "80 aids fused" in line and "125 needed" in line


def test_cli_refuses_a_parameter_at_its_bound(tmp_path: Path) -> None:
    # the fixes claim 2.5 m but scatter by 1 mm: std_scale 0.0004, below its bound 0.001
    tight = _sim(tmp_path / "tight.mcap", 40.0, 6, true_m=0.001)
    line = _refused(tight)
    assert "aids.gps.std_scale ran to its bound 0.001" in line


def test_cli_refuses_tails_heavier_than_cauchy(tmp_path: Path) -> None:
    wild = _sim(tmp_path / "wild.mcap", 150.0, 6, dof=0.8)  # Student-t(0.8) aid errors
    line = _refused(wild)
    assert "innovation_tail ran to its bound 1 (tuned 1," in line
    assert "heavier than Cauchy" in line


def test_replay_of_several_logs_on_two_processes_matches_one_by_one(
    tmp_path: Path, logs: list[Path]
) -> None:
    many = tmp_path / "many"
    done = run_navkf("replay", *logs, "-o", many, "--jobs", "2", timeout_s=120)
    assert done.returncode == 0, done.stderr
    assert f"replayed 2 of 2 logs into {many}" in done.stdout
    for log in logs:
        single = tmp_path / f"{log.stem}.single.mcap"
        assert run_navkf("replay", log, "-o", single).returncode == 0
        with LogSource(many / f"{log.stem}.replay.mcap") as a, LogSource(single) as b:
            ea = [repr(s) for _, _, _, s in a.records(["/navkf/estimate"])]  # NaN-safe
            eb = [repr(s) for _, _, _, s in b.records(["/navkf/estimate"])]
        assert len(ea) == len(eb) > 10_000 and ea == eb


def test_replay_of_several_logs_on_a_dask_cluster_by_its_address(
    tmp_path: Path, logs: list[Path]
) -> None:
    import distributed

    many = tmp_path / "many"
    with distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        done = run_navkf("replay", *logs, "-o", many, "--dask", address, timeout_s=120)
    assert done.returncode == 0, done.stderr
    assert f"replayed 2 of 2 logs into {many}" in done.stdout
    for log in logs:
        with LogSource(many / f"{log.stem}.replay.mcap") as out:
            assert sum(1 for _ in out.records(["/navkf/estimate"])) == 15_001


def test_dask_needs_a_scheduler_address() -> None:
    done = run_navkf("tune", __file__, "--dask", "127.0.0.1:8786")
    assert done.returncode == 2 and "tcp://HOST:PORT" in done.stderr
