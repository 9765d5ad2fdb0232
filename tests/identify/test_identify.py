"""``navkf identify`` on real MCAP logs: known sensors recovered, the [filter] TOML taken by
``navkf run`` and ``navkf replay``, the plot written, and clear refusals."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from navkf.estimator.model import AccelErrorModel
from navkf.identify.record import IdentifyError, identify_log, identify_samples
from navkf.logs.source import LogSource
from navkf.replay.filter_setup import REPLAY_METADATA
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import write_sim_log
from tests.conftest import run_navkf

MG = 9.80665e-3
SETS = {
    "seed": (1.0, 7.0, 6.0),
    "better": (0.2, 2.0, 30.0),
    "worse": (3.0, 15.0, 2.0),
}


@pytest.fixture(scope="module")
def static_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One-hour static logs: the seed's sensor by `navkf sim` itself, the two others by the
    same writer with their own AccelErrorModel (the CLI has no noise options)."""
    folder = tmp_path_factory.mktemp("static")
    logs = {"seed": folder / "seed.mcap"}
    done = run_navkf(
        "sim", "--profile", "static", "--duration", "3600", "--seed", "21", "-o", logs["seed"]
    )
    assert done.returncode == 0, done.stderr
    for name in ("better", "worse"):
        vrw, bi, tc = SETS[name]
        config = SimConfig(
            profile="static", accel=AccelErrorModel.from_datasheet(vrw, bi, tc), seed=22
        )
        logs[name] = folder / f"{name}.mcap"
        write_sim_log(logs[name], 3600.0, config)
    return logs


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SETS))
def test_known_sensors_are_recovered(static_logs: dict[str, Path], name: str) -> None:
    """From the MCAP log: each of VRW, σ_BI, T_c within 4 σ(ln θ) of the truth.

    The tolerance is the fit's own: σ(ln θ) propagates the Allan variance's χ² confidence
    (equivalent degrees of freedom per τ) through the weighted fit, so 4 σ is exceeded by
    a calibrated estimate with p ≈ 6e-5 (tests/identify/test_allan.py checks the
    calibration); and 4 σ < ln 2, so a 2× error cannot pass.
    """
    ident = identify_log(static_logs[name])
    fit = ident.fit
    vrw, bi, tc = SETS[name]
    assert ident.aids == 3601 and fit.samples == 360001 and fit.rate_hz == pytest.approx(100.0)
    for got, true in ((fit.vrw, vrw * MG), (fit.bias_sigma, bi * MG), (fit.bias_tau_s, tc)):
        assert 4 * got.rel_std < math.log(2.0)
        assert abs(math.log(got.value / true)) <= 4 * got.rel_std, (got, true)


@pytest.mark.slow
def test_cli_writes_a_filter_table_run_and_replay_take(
    static_logs: dict[str, Path], tmp_path: Path
) -> None:
    out, plots = tmp_path / "imu.toml", tmp_path / "plots"
    done = run_navkf("identify", static_logs["seed"], "-o", out, "--plot", plots)
    assert done.returncode == 0, done.stderr
    assert "velocity random walk" in done.stdout and "95 % CI" in done.stdout
    table = tomllib.loads(out.read_text())["filter"]
    assert set(table) == {"vrw_mg_per_rthz", "bias_instability_mg", "bias_tau_s"}
    assert table["vrw_mg_per_rthz"] == pytest.approx(1.0, rel=0.02)
    assert table["bias_instability_mg"] == pytest.approx(7.0, rel=0.2)
    assert table["bias_tau_s"] == pytest.approx(6.0, rel=0.35)
    png = plots / "allan_deviation.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    # navkf run takes it: the effective [filter] carries the identified numbers
    check = run_navkf("run", "--config", out, "--check")
    assert check.returncode == 0, check.stderr
    effective = tomllib.loads(check.stdout.split("navkf run: configuration OK")[0])["filter"]
    for key, value in table.items():
        assert effective[key] == value
    # navkf replay takes it and runs the filter with it (recorded in the output's metadata)
    replayed = tmp_path / "r.mcap"
    done = run_navkf("replay", static_logs["better"], "--config", out, "-o", replayed)
    assert done.returncode == 0, done.stderr
    with LogSource(replayed) as log:
        recorded = tomllib.loads(log.metadata[REPLAY_METADATA]["filter_toml"])["filter"]
    for key, value in table.items():
        assert recorded[key] == value
    # the same command again refuses to replace the output without --force (usage, exit 2)
    again = run_navkf("identify", static_logs["seed"], "-o", out)
    assert again.returncode == 2 and "--force" in again.stderr


def _refused(path: Path, *args: str) -> str:
    done = run_navkf("identify", path, *args)
    assert done.returncode == 1, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("navkf: error: "), done.stderr
    assert "Traceback" not in done.stderr
    return lines[0]


def test_cli_refuses_moving_and_short_logs(tmp_path: Path) -> None:
    moving, short = tmp_path / "moving.mcap", tmp_path / "short.mcap"
    assert run_navkf("sim", "--duration", "300", "-o", moving).returncode == 0
    assert run_navkf("sim", "--profile", "static", "--duration", "60", "-o", short).returncode == 0
    assert "not static" in _refused(moving)
    assert "too short (60.0 s)" in _refused(short)
    # --from/--to pick the stretch: 50 s of a 300 s log is too short as well
    assert "too short (50.0 s)" in _refused(moving, "--from", "100", "--to", "150")
    out = tmp_path / "f.toml"
    _refused(moving, "-o", str(out))
    assert not out.exists()  # nothing written for a refused log
    bad = run_navkf("identify", moving, "--from", "20", "--to", "10")
    assert bad.returncode == 2 and "--from" in bad.stderr


def _arrays(profile: str, duration_s: float, seed: int = 3, tc: float = 6.0):  # type: ignore[no-untyped-def]
    b = simulate(
        duration_s,
        SimConfig(profile=profile, seed=seed, accel=AccelErrorModel.from_datasheet(1, 7, tc)),
    )
    aid = np.isfinite(b.aid_position_m)
    return b, aid


def test_motion_is_refused_from_the_accelerometer_alone() -> None:
    """No aids: the Allan deviation's misfit catches motion. A 10 cm, 10 s oscillation
    (40 mg peak) is refused; 1 cm (4 mg, at the noise level) passes and leaves σ_BI within
    10 %: the test is sensitive, not trigger-happy."""
    b, _ = _arrays("static", 1800.0)
    none_i, none_f = np.array([], dtype=np.int64), np.array([])
    t = b.time_s
    wobble = (2 * np.pi / 10) ** 2 * np.sin(2 * np.pi * t / 10)
    with pytest.raises(IdentifyError, match="not static"):
        identify_samples(b.stamp_ns, b.accel_meas_mps2 + 0.1 * wobble, none_i, none_f, none_f)
    ok = identify_samples(b.stamp_ns, b.accel_meas_mps2 + 0.01 * wobble, none_i, none_f, none_f)
    assert ok.fit.bias_sigma.value == pytest.approx(7 * MG, rel=0.1)
    s, _ = _arrays("start_stop", 1800.0)
    with pytest.raises(IdentifyError, match="χ²/dof"):
        identify_samples(s.stamp_ns, s.accel_meas_mps2, none_i, none_f, none_f)


def test_moving_aids_are_refused_even_when_the_accelerometer_is_quiet() -> None:
    """Static accelerometer, aids that step 6 m halfway (towed? the wrong channel?): their
    spread against their σ refuses it; the honest aids pass."""
    b, aid = _arrays("static", 600.0)
    stamps, pos = b.stamp_ns[aid], b.aid_position_m[aid]
    std = np.full(pos.shape, 2.5)
    identify_samples(b.stamp_ns, b.accel_meas_mps2, stamps, pos, std)
    drift = np.where(b.time_s[aid] > 300, 6.0, 0.0)  # a 6 m step halfway
    with pytest.raises(IdentifyError, match="aids spread"):
        identify_samples(b.stamp_ns, b.accel_meas_mps2, stamps, pos + drift, std)


def test_unresolved_time_constant_and_gaps_are_refused() -> None:
    b, _ = _arrays("static", 300.0, tc=30.0)  # 300 s < 20 × 30 s
    none_i, none_f = np.array([], dtype=np.int64), np.array([])
    with pytest.raises(IdentifyError, match="time constant"):
        identify_samples(b.stamp_ns, b.accel_meas_mps2, none_i, none_f, none_f)
    b, _ = _arrays("static", 600.0)
    keep = np.ones(b.stamp_ns.size, dtype=bool)
    keep[1000:60000:500] = False  # 118 dropouts: 0.2 % of the intervals
    with pytest.raises(IdentifyError, match="not evenly sampled"):
        identify_samples(b.stamp_ns[keep], b.accel_meas_mps2[keep], none_i, none_f, none_f)
    keep[:] = True
    keep[1000:60000:5000] = False  # 12 dropouts: 0.02 %, tolerated
    ok = identify_samples(b.stamp_ns[keep], b.accel_meas_mps2[keep], none_i, none_f, none_f)
    assert ok.fit.vrw.value == pytest.approx(MG, rel=0.02)


def test_the_window_is_seconds_after_the_first_sample() -> None:
    b, _ = _arrays("static", 400.0)
    shifted = b.stamp_ns + 5_000_000_000_000  # wall-clock stamps
    none_i, none_f = np.array([], dtype=np.int64), np.array([])
    ident = identify_samples(
        shifted, b.accel_meas_mps2, none_i, none_f, none_f, from_s=50, to_s=350
    )
    assert (ident.start_s, ident.end_s) == (50.0, 350.0)
    assert ident.fit.samples == 30001


def test_foreign_logs_are_read_and_judged(shared_data: Path) -> None:
    """A PX4 ULog and a MAVLink tlog go through the importer (navkf.replay.imports.prepared):
    read, then refused with the reason — neither holds a static stretch long enough."""
    ulog = _refused(shared_data / "pyulog_sample_log_small.ulg")
    assert "1298 accelerometer samples" in ulog and "too short (6.5 s)" in ulog
    tlog = _refused(shared_data / "uavlogviewer_vtol.tlog")
    assert "795 accelerometer samples" in tlog and "not evenly sampled" in tlog
