"""Every aid kind of the real flight logs: GNSS altitude, baro, GNSS vertical velocity (issue 19).

Read from ``../shared/data`` at test time (skipped with the reason when
absent). The oracles are independent of the importers: each aid is compared
with another measurement of the same flight (the Doppler with the
differentiated GNSS altitude, the baro with the GNSS altitude) and with the
library's own reading of the column it came from (pyulog, pymavlink).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from pyulog import ULog  # type: ignore[import-untyped]

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import DFReader

from navkf.core.samples import AID_KINDS, AccelSample, PositionFix, VelocityFix
from navkf.drivers.dataflash import DataflashImporter
from navkf.drivers.flightlog import DEFAULT_VERTICAL_AIDS, FlightLogOptions
from navkf.drivers.importer import open_importer
from navkf.drivers.ulog import UlogImporter, pressure_altitude_m
from navkf.errors import ConfigError
from tests.conftest import run_navkf

ALL = list(AID_KINDS)
# log → (gps, baro, gps_velocity) counts, each pinned ±2 %; "flight": it moves vertically
COUNTS = {
    "arducopter344_flight.bin": ((753, 1501, 753), True),
    "pyulog_sample_px4_events.ulg": ((423, 623, 423), True),
    "px4_fmuv3_lowrate_accel.ulg": ((179, 110, 179), True),
    "pyulog_sample_log_small.ulg": ((32, 120, 32), False),
    "px4_fmuv5_roboto.ulg": ((19, 46, 19), False),
}
Array = NDArray[np.float64]


def _aids(path: Path, **options: Any) -> tuple[Any, dict[str, list[Any]], list[AccelSample]]:
    imp = open_importer(path, {"aid": ALL, **options})
    by_kind: dict[str, list[Any]] = {k: [] for k in AID_KINDS}
    accel: list[AccelSample] = []
    for _, item in imp.records():
        if type(item) is PositionFix:
            by_kind[item.kind].append(item)
        elif type(item) is VelocityFix:
            by_kind["gps_velocity"].append(item)
        elif type(item) is AccelSample:
            accel.append(item)
    return imp, by_kind, accel


def _t(samples: list[Any]) -> Array:
    return np.asarray([s.stamp_ns for s in samples], dtype=np.float64) * 1e-9


@pytest.mark.parametrize("name", sorted(COUNTS))
def test_each_aid_kind_of_each_real_log(name: str, shared_data: Path) -> None:
    (n_gps, n_baro, n_vel), flight = COUNTS[name]
    imp, by_kind, _ = _aids(shared_data / name)
    got = tuple(len(by_kind[k]) for k in AID_KINDS)
    for n, expected in zip(got, (n_gps, n_baro, n_vel), strict=True):
        assert 0.98 * expected <= n <= 1.02 * expected, (name, got)
    assert tuple(imp.counters[f"aid.{k}"] for k in AID_KINDS) == got
    assert all(s.std_m > 0 for s in by_kind["gps"] + by_kind["baro"])
    assert all(0.0 < s.std_mps < 5.0 for s in by_kind["gps_velocity"])
    gps, baro, vel = by_kind["gps"], by_kind["baro"], by_kind["gps_velocity"]
    t_gps, p_gps = _t(gps), np.asarray([s.position_m for s in gps])
    # the baro follows the GNSS altitude within a few metres once its own offset is removed
    residual = np.asarray([s.position_m for s in baro]) - np.interp(_t(baro), t_gps, p_gps)
    residual -= residual.mean()
    assert float(np.sqrt(np.mean(residual**2))) < (1.5 if flight else 3.5)
    assert float(np.max(np.abs(residual))) < 6.0
    if not flight:
        return
    # the Doppler (up-positive) is the derivative of the GNSS altitude: a sign flip fails
    v = np.interp(t_gps, _t(vel), np.asarray([s.velocity_mps for s in vel]))
    rate = np.gradient(p_gps, t_gps)
    assert float(np.corrcoef(rate, v)[0, 1]) > 0.8
    assert 0.5 < float(np.std(v)) / float(np.std(rate)) < 1.5  # same scale: m/s, not cm/s


def test_down_axis_negates_every_vertical_aid(shared_data: Path) -> None:
    _, up, _ = _aids(shared_data / "arducopter344_flight.bin")
    _, down, _ = _aids(shared_data / "arducopter344_flight.bin", axis="down")
    for kind, field in (
        ("gps", "position_m"),
        ("baro", "position_m"),
        ("gps_velocity", "velocity_mps"),
    ):
        a = np.asarray([getattr(s, field) for s in up[kind]])
        b = np.asarray([getattr(s, field) for s in down[kind]])
        np.testing.assert_allclose(b, -a)
        assert np.abs(a).max() > 0.5


def test_ulog_velocity_and_its_sigma_are_the_logged_columns(shared_data: Path) -> None:
    path = shared_data / "pyulog_sample_px4_events.ulg"
    _, by_kind, _ = _aids(path)
    d = ULog(str(path), ["vehicle_gps_position"], True).data_list[0].data
    ok = (d["fix_type"] >= 3) & (d["vel_ned_valid"] > 0)
    vel = by_kind["gps_velocity"]
    np.testing.assert_allclose([s.velocity_mps for s in vel], -d["vel_d_m_s"][ok].astype(float))
    np.testing.assert_allclose([s.std_mps for s in vel], d["s_variance_m_s"][ok].astype(float))
    air = ULog(str(path), ["vehicle_air_data"], True).data_list[0].data
    np.testing.assert_allclose(
        [s.position_m for s in by_kind["baro"]], air["baro_alt_meter"].astype(float)
    )
    assert {s.std_m for s in by_kind["baro"]} == {3.5}  # PX4's EKF2_BARO_NOISE


def test_dataflash_velocity_sigma_is_gpa_sacc(shared_data: Path) -> None:
    path = shared_data / "arducopter344_flight.bin"
    _, by_kind, _ = _aids(path)
    reader = DFReader.DFReader_binary(str(path))
    vz, sacc = [], []
    while (m := reader.recv_match(type=["GPS", "GPA"])) is not None:
        if m.get_type() == "GPS" and m.Status >= 3:
            vz.append(m.VZ)
        elif m.get_type() == "GPA":
            sacc.append(m.SAcc)
    vel = by_kind["gps_velocity"]
    np.testing.assert_allclose([s.velocity_mps for s in vel], -np.asarray(vz))  # VZ: NED down
    np.testing.assert_allclose([s.std_mps for s in vel], sacc[: len(vel)])
    assert 0.05 < float(np.median(sacc)) < 0.5


def test_span_of_a_decimated_accelerometer(shared_data: Path) -> None:
    """PX4 logged sensor_combined at 8.6 Hz: each sample a ~4 ms average of a ~116 ms interval.

    (Issue 19 says 3.2 ms; the log's accelerometer_integral_dt is 3215-4766 µs, median 4000 µs.)
    """
    _, _, accel = _aids(shared_data / "px4_fmuv3_lowrate_accel.ulg")
    span = np.asarray([s.span_s for s in accel])
    interval = np.diff(_t(accel))
    assert 0.0038 <= float(np.median(span)) <= 0.0042
    assert float(span.min()) > 0.003 and float(span.max()) < 0.005
    assert float(np.median(interval)) > 0.09  # the average covers ~4 % of each interval
    _, _, full_rate = _aids(shared_data / "pyulog_sample_px4_events.ulg")
    assert {s.span_s for s in full_rate} == {0.0}  # 250 Hz, 4 ms integrals: the whole interval


def test_aid_option_forms_defaults_and_errors(shared_data: Path, tmp_path: Path) -> None:
    path = shared_data / "arducopter344_flight.bin"
    assert FlightLogOptions(aid="baro").aid == ("baro",)
    assert FlightLogOptions(aid=("gps", "gps_velocity")).aid == ("gps", "gps_velocity")
    assert DataflashImporter(path).aids == DEFAULT_VERTICAL_AIDS
    assert DataflashImporter(path, axis="north").aids == ("gps",)
    assert UlogImporter(shared_data / "px4_fmuv5_roboto.ulg", aid="gps_velocity").aids == (
        "gps_velocity",
    )
    cases = {
        "baro": ("north", "aid 'baro' measures the vertical: axis must be up or down"),
        "gps_velocity": ("east", "aid 'gps_velocity' measures the vertical"),
    }
    for aid, (axis, said) in cases.items():
        with pytest.raises(ConfigError, match=said):
            DataflashImporter(path, aid=aid, axis=axis)
    with pytest.raises(ConfigError, match="'bar' is not an aid kind"):
        DataflashImporter(path, aid=["gps", "bar"])
    with pytest.raises(ConfigError, match="aid lists a kind twice"):
        DataflashImporter(path, aid=["gps", "gps"])
    with pytest.raises(ConfigError, match="an empty list is not an aid kind"):
        DataflashImporter(path, aid=[])
    with pytest.raises(
        ConfigError, match=r"aid: expected a string or an array of strings, got int 3"
    ):
        DataflashImporter(path, aid=3)


def test_log_info_counts_each_aid_kind(shared_data: Path, tmp_path: Path) -> None:
    config = tmp_path / "aids.toml"
    config.write_text('[sources.fc]\ndriver = "ulog"\naid = ["gps", "baro", "gps_velocity"]\n')
    path = shared_data / "px4_fmuv3_lowrate_accel.ulg"
    out = tmp_path / "lowrate.mcap"
    done = run_navkf("log", "convert", path, "-o", out, "--config", config, timeout_s=120)
    assert done.returncode == 0, done.stderr
    assert "  aids: gps 179, baro 110, gps_velocity 179" in done.stdout
    info = run_navkf("log", "info", out, timeout_s=120)  # the MCAP: counted as decoded
    assert "aids:        gps 179, baro 110, gps_velocity 179" in info.stdout
    one = tmp_path / "one.toml"
    one.write_text('[sources.fc]\ndriver = "ulog"\naid = "baro"\n')
    done = run_navkf("log", "info", path, "--config", one, timeout_s=120)
    assert "  aids: baro 110" in done.stdout and "/navkf/velocity" not in done.stdout


def test_pressure_altitude_is_the_standard_atmosphere() -> None:
    # ISA: 101 325 Pa at 0 m, 89 874.6 Pa at 1000 m, 54 019.9 Pa at 5000 m
    alt = pressure_altitude_m([101_325.0, 89_874.6, 54_019.9])
    np.testing.assert_allclose(alt, [0.0, 1000.0, 5000.0], atol=1.0)
    hpa = pressure_altitude_m([1013.25, 898.746])  # PX4 before 1.13: millibar
    np.testing.assert_allclose(hpa, [0.0, 1000.0], atol=1.0)
    assert math.isnan(pressure_altitude_m([float("nan"), 1013.25])[0])
