"""ArduPilot DataFlash importer: a .bin written here from the format's description.

The writer below follows the DataFlash binary format (each record
``A3 95 <type>`` + little-endian payload; ``FMT`` records, type 128, declare
every other type's name, format characters and columns) with ArduPilot 4.x's
``IMU``, ``ATT``, ``GPS``, ``GPA``, ``BARO`` definitions. pymavlink's
``DFReader`` (what the importer uses) is the reading oracle; the seed
scenario (:mod:`navkf.sim`) is the known trajectory: a tilted vehicle moving
along the vertical, so the specific force it logs has all three components.
"""

from __future__ import annotations

import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.linalg import solve_discrete_are

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import DFReader

from navkf.cli import main
from navkf.core.samples import AccelSample, Estimate, PositionFix
from navkf.drivers.axis import G_MPS2, dcm_from_euler
from navkf.drivers.dataflash import DataflashImporter
from navkf.drivers.importer import RawRecord, open_importer
from navkf.errors import ConfigError, LogFormatError
from navkf.estimator import ErrorStateModel
from navkf.logs import read_samples
from navkf.replay import replay_samples
from navkf.sim import SimConfig, simulate

Array = NDArray[np.float64]
HEADER = b"\xa3\x95"
_STRUCT = {
    **dict.fromkeys("bBhHiIfdqQ", None),
    "n": "4s",
    "N": "16s",
    "Z": "64s",
    "c": "h",
    "C": "H",
    "e": "i",
    "E": "I",
    "L": "i",
    "M": "B",
}
FORMATS = {  # ArduPilot 4.x definitions: type id, format, columns
    "IMU": (200, "QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    "ATT": (201, "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF"),
    "GPS": (
        202,
        "QBBIHBcLLeffffB",
        "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
    ),
    "GPA": (203, "QBCCCCfBIHH", "TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta,Und"),
    "BARO": (204, "QBffcfIffB", "TimeUS,I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp,Health"),
}
ROLL_DEG, PITCH_DEG, YAW_DEG = 10.0, -5.0, 30.0
BASE_ALT_M = 584.0
LAT, LNG = -35.3632621, 149.1652374
BOOT_US = 1_000_000  # the log starts 1 s after boot


class DataflashWriter:
    """DataFlash records into a byte buffer, from the format characters."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.types: dict[str, tuple[int, struct.Struct]] = {}
        self.declare("FMT", 0x80, "BBnNZ", "Type,Length,Name,Format,Columns")

    def declare(self, name: str, type_id: int, fmt: str, columns: str) -> None:
        packer = struct.Struct("<" + "".join(_STRUCT[c] or c for c in fmt))
        self.types[name] = (type_id, packer)
        self.write("FMT", type_id, 3 + packer.size, name.encode(), fmt.encode(), columns.encode())

    def write(self, name: str, *values: object) -> None:
        type_id, packer = self.types[name]
        self.data += HEADER + bytes([type_id]) + packer.pack(*values)


def body_specific_force(up_accel_mps2: float) -> tuple[float, float, float]:
    """What a tilted accelerometer reads when the vehicle accelerates ``up_accel`` upwards."""
    c = dcm_from_euler(*(math.radians(a) for a in (ROLL_DEG, PITCH_DEG, YAW_DEG)))
    f_ned = (0.0, 0.0, -up_accel_mps2 - G_MPS2)
    return tuple(sum(c[r][k] * f_ned[r] for r in range(3)) for k in range(3))  # type: ignore[return-value]


@dataclass
class Flight:
    path: Path
    block: object
    accel: Array  # what the IMU should map back to (the sim's measurement)
    n_imu: int


def write_flight(path: Path, duration_s: float = 300.0, seed: int = 3) -> Flight:
    """The seed scenario as an ArduPilot log: IMU 100 Hz, ATT 10 Hz, GPS + GPA 1 Hz, BARO 10 Hz."""
    block = simulate(duration_s, SimConfig(seed=seed))
    w = DataflashWriter()
    for name, (type_id, fmt, columns) in FORMATS.items():
        w.declare(name, type_id, fmt, columns)
    cd = (round(ROLL_DEG * 100), round(PITCH_DEG * 100), round(YAW_DEG * 100) % 36000)
    aid = block.aid_position_m
    for k, stamp_ns in enumerate(block.stamp_ns.tolist()):
        t_us = BOOT_US + stamp_ns // 1000
        if k % 10 == 0:
            w.write("ATT", t_us, cd[0], cd[0], cd[1], cd[1], cd[2], cd[2], 0, 0, 1)
            w.write("BARO", t_us, 0, float(block.position_m[k]) + 0.3, 95000.0, 2500, 0.0,
                    t_us // 1000, 0.0, 25.0, 1)  # fmt: skip
        fx, fy, fz = body_specific_force(float(block.accel_meas_mps2[k]))
        w.write("IMU", t_us, 0, 0.0, 0.0, 0.0, fx, fy, fz, 0, 0, 25.0, 1, 1, 1000, 1000)
        w.write("IMU", t_us, 1, 0.0, 0.0, 0.0, 0.0, 0.0, -G_MPS2, 0, 0, 25.0, 1, 1, 1000, 1000)
        if np.isfinite(aid[k]):
            alt_cm = round((BASE_ALT_M + float(aid[k])) * 100)
            w.write("GPS", t_us, 0, 3, 0, 2300, 14, 80, round(LAT * 1e7), round(LNG * 1e7),
                    alt_cm, 0.0, 0.0, 0.0, 0.0, 1)  # fmt: skip
            w.write("GPA", t_us, 0, 90, 120, 250, 30, 0.0, 1, t_us // 1000, 0, 0)
    path.write_bytes(bytes(w.data))
    return Flight(path, block, block.accel_meas_mps2, len(block.stamp_ns))


def test_the_writer_is_read_back_by_pymavlink(tmp_path: Path) -> None:
    flight = write_flight(tmp_path / "f.bin", 5.0)
    reader = DFReader.DFReader_binary(str(flight.path))
    imu = [reader.recv_match(type="IMU") for _ in range(3)]
    assert [m.I for m in imu] == [0, 1, 0]
    assert imu[0].TimeUS == BOOT_US and imu[2].TimeUS == BOOT_US + 10_000
    reader.rewind()
    att = reader.recv_match(type="ATT")
    assert (att.Roll, att.Pitch, att.Yaw) == (ROLL_DEG, PITCH_DEG, YAW_DEG)
    reader.rewind()  # DFReader's recv_match keeps the first type's index until a rewind
    gps = reader.recv_match(type="GPS")
    assert gps.Lat == pytest.approx(LAT, abs=1e-7) and gps.Status == 3
    reader.rewind()
    gpa = reader.recv_match(type="GPA")
    assert gpa.VAcc == 2.5 and gpa.HAcc == 1.2


def _replayed(path: Path, **options: object) -> tuple[DataflashImporter, list[tuple[int, object]]]:
    """The importer's records; the aid is the scenario's GNSS unless ``aid`` says otherwise
    (the default maps the BARO records too: tests/drivers/test_flightlog_aids.py)."""
    options.setdefault("aid", "gps")
    imp = DataflashImporter(path, **options)
    records = list(imp.records())
    return imp, records


def _lifted_dare_sigma(model: ErrorStateModel, steps: int = 100) -> tuple[float, float]:
    """RMS over one aid period of the steady-state σ of position and velocity (1 Hz aid)."""
    phi, qd = model.discrete()
    h, r = model.H(), model.R()
    phi_l, q_l = np.eye(3), np.zeros((3, 3))
    for _ in range(steps):
        phi_l, q_l = phi @ phi_l, phi @ q_l @ phi.T + qd
    prior = solve_discrete_are(phi_l.T, h.T, q_l, r)
    pht = prior @ h.T
    p = prior - pht @ np.linalg.solve(h @ pht + r, pht.T)  # just after the aid
    var = []
    for _ in range(steps):
        var.append(np.diag(p)[:2])
        p = phi @ p @ phi.T + qd
    mean = np.mean(var, axis=0)
    return float(np.sqrt(mean[0])), float(np.sqrt(mean[1]))


def test_replayed_estimate_tracks_the_trajectory_at_the_dare_level(tmp_path: Path) -> None:
    flight = write_flight(tmp_path / "f.bin")
    imp, records = _replayed(flight.path)
    accel = [s for _, s in records if type(s) is AccelSample]
    fixes = [s for _, s in records if type(s) is PositionFix]
    block = flight.block
    # the mapping inverts the tilt and gravity exactly (float32 storage: ~1e-6 m/s²)
    assert len(accel) == flight.n_imu
    np.testing.assert_allclose([s.accel_mps2 for s in accel], flight.accel, atol=2e-5)
    assert len(fixes) == int(np.isfinite(block.aid_position_m).sum())
    assert {s.std_m for s in fixes} == {2.5}  # from GPA.VAcc
    assert imp.counters["received"] > 0 and imp.rejected_by_reason == {}

    inputs = [(t, s) for t, s in records if type(s) is not RawRecord]
    est = [s for _, s in replay_samples(inputs) if type(s) is Estimate]
    t = np.array([e.stamp_ns for e in est]) * 1e-9 - BOOT_US * 1e-6
    true_t = block.stamp_ns * 1e-9
    settled = t >= 20.0
    p_err = (
        np.array([e.position_m for e in est]) - BASE_ALT_M - np.interp(t, true_t, block.position_m)
    )[settled]
    v_err = (np.array([e.velocity_mps for e in est]) - np.interp(t, true_t, block.velocity_mps))[
        settled
    ]
    p_std = np.array([e.position_std_m for e in est])[settled]
    v_std = np.array([e.velocity_std_mps for e in est])[settled]
    sigma_p, sigma_v = _lifted_dare_sigma(ErrorStateModel())
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    print(
        f"\nDataFlash 300 s: position RMS {rms(p_err):.3f} m (DARE σ {sigma_p:.3f}), "
        f"velocity RMS {rms(v_err):.3f} m/s (DARE σ {sigma_v:.3f})"
    )
    # the filter's own σ is the steady state of the Riccati equation ...
    assert rms(p_std) == pytest.approx(sigma_p, rel=0.01)
    assert rms(v_std) == pytest.approx(sigma_v, rel=0.01)
    # ... and the error it makes is what that σ claims (one 280 s run: ±~10 % sampling)
    assert 0.75 < rms(p_err) / sigma_p < 1.3
    assert 0.75 < rms(v_err) / sigma_v < 1.3
    # the raw aid alone is worse: the accelerometer is doing its part
    raw = np.array([s.position_m for s in fixes]) - BASE_ALT_M
    aid_err = raw - np.interp(
        np.array([s.stamp_ns for s in fixes]) * 1e-9 - 1.0, true_t, block.position_m
    )
    assert rms(p_err) < 0.7 * rms(aid_err)


def test_the_same_samples_as_the_scenario_fed_directly(tmp_path: Path) -> None:
    flight = write_flight(tmp_path / "f.bin", 60.0)
    _, records = _replayed(flight.path)
    mapped = [(t, s) for t, s in records if type(s) is not RawRecord]
    got = [s for _, s in replay_samples(mapped) if type(s) is Estimate]
    block = flight.block
    direct: list[tuple[int, AccelSample | PositionFix]] = []
    for k, stamp in enumerate(block.stamp_ns.tolist()):
        stamp += BOOT_US * 1000
        direct.append((stamp, AccelSample(stamp, float(block.accel_meas_mps2[k]))))
        if np.isfinite(block.aid_position_m[k]):
            alt = round((BASE_ALT_M + float(block.aid_position_m[k])) * 100) / 100
            direct.append((stamp, PositionFix(stamp, alt, 2.5)))
    want = [s for _, s in replay_samples(direct) if type(s) is Estimate]
    assert len(got) == len(want) > 5000
    for field in ("position_m", "velocity_mps", "position_std_m"):
        np.testing.assert_allclose(  # float32 accelerometer storage: ~1e-6 m/s² per sample
            [getattr(g, field) for g in got], [getattr(w, field) for w in want], atol=1e-3, rtol=0
        )
    assert [g.status for g in got] == [w.status for w in want]


def test_options_instances_attitude_and_baro(tmp_path: Path) -> None:
    flight = write_flight(tmp_path / "f.bin", 10.0)
    # IMU instance 1 is a level sensor at rest: it reads 1 g down; tilted by ATT it is not 0
    _, records = _replayed(flight.path, imu_instance=1, attitude="level")
    assert {round(s.accel_mps2, 5) for _, s in records if type(s) is AccelSample} == {0.0}
    # without the attitude the tilted IMU 0 reads G(cos r cos p - 1) too little... plus motion
    imp, records = _replayed(flight.path, attitude="level")
    level = np.array([s.accel_mps2 for _, s in records if type(s) is AccelSample])
    c = math.cos(math.radians(ROLL_DEG)) * math.cos(math.radians(PITCH_DEG))
    expected = flight.accel * c + G_MPS2 * (c - 1.0)
    np.testing.assert_allclose(level, expected, atol=2e-5)
    assert any("level" in e for e in imp.events)
    # baro aid: BARO Alt with baro_std_m
    imp, records = _replayed(flight.path, aid="baro", baro_std_m=0.8)
    baro = [s for _, s in records if type(s) is PositionFix]
    assert len(baro) == 101 and {s.std_m for s in baro} == {0.8}
    np.testing.assert_allclose(
        [s.position_m for s in baro], flight.block.position_m[::10] + 0.3, atol=1e-4
    )
    assert imp.aids == ("baro",) and "gps" not in imp.mapping
    assert imp.mapping["baro"] == "BARO[0].Alt" and imp.counters["aid.baro"] == 101
    # GPA's VAcc wins over position_std_m; without GPA records the option is the σ
    _, records = _replayed(flight.path, position_std_m=7.0)
    assert {s.std_m for _, s in records if type(s) is PositionFix} == {2.5}
    data = flight.path.read_bytes()
    gpa_id = bytes([FORMATS["GPA"][0]])
    no_gpa = tmp_path / "no_gpa.bin"  # every GPA record's header broken: skipped as damage
    fmt_end = 6 * 89  # the FMT records (FMT itself + 5 types)
    no_gpa.write_bytes(data[:fmt_end] + data[fmt_end:].replace(HEADER + gpa_id, bytes(2) + gpa_id))
    imp, records = _replayed(no_gpa, position_std_m=7.0)
    fixes = [s for _, s in records if type(s) is PositionFix]
    assert len(fixes) == 11 and {s.std_m for s in fixes} == {7.0}
    assert imp.counters["std_default"] == 11
    # ten are followed by a record; the last one ends the file: an unreadable tail
    gpa_len = 3 + struct.calcsize("<QBHHHHfBIHH")
    assert imp.counters["corrupt_spans"] == 10 and imp.counters["truncated_bytes"] == gpa_len
    # north: every fix at the same place, on the line through the first fix
    imp, records = _replayed(flight.path, axis="north")
    north = [s for _, s in records if type(s) is PositionFix]
    assert {s.position_m for s in north} == {0.0} and {s.std_m for s in north} == {1.2}  # HAcc


def test_raw_records_and_metadata(tmp_path: Path) -> None:
    flight = write_flight(tmp_path / "f.bin", 5.0)
    imp, records = _replayed(flight.path)
    raw: dict[str, int] = {}
    for _, item in records:
        if type(item) is RawRecord:
            raw[item.topic] = raw.get(item.topic, 0) + 1
    # every record of the types read is copied (both IMU instances), BARO is not read
    assert raw == {
        "/dataflash/IMU": 2 * 501,
        "/dataflash/ATT": 51,
        "/dataflash/GPS": 6,
        "/dataflash/GPA": 6,
    }
    assert {t.topic for t in imp.raw_topics} == set(raw)
    times = [t for t, _ in records]
    assert times == sorted(times)
    assert imp.metadata()["format"] == "ardupilot_dataflash"
    _, everything = _replayed(flight.path, raw="all")
    assert (
        sum(1 for _, s in everything if type(s) is RawRecord and s.topic == "/dataflash/BARO") == 51
    )


def test_a_truncated_log_keeps_every_whole_record(tmp_path: Path) -> None:
    flight = write_flight(tmp_path / "f.bin", 20.0)
    data = flight.path.read_bytes()
    cut_at = len(data) // 2 + 7  # inside some record
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[:cut_at])
    imp, records = _replayed(cut)
    accel = [s for _, s in records if type(s) is AccelSample]
    # the oracle: pymavlink over the same bytes, IMU instance 0 records
    reader = DFReader.DFReader_binary(str(cut))
    oracle = []
    while (m := reader.recv_match(type="IMU")) is not None:
        if m.I == 0:
            oracle.append(m.TimeUS * 1000)
    assert [s.stamp_ns for s in accel] == oracle
    assert 0.4 * flight.n_imu < len(accel) < 0.6 * flight.n_imu
    assert imp.counters["truncated_bytes"] > 0
    assert any("truncated" in e and "cut off" in e for e in imp.events)
    est = [
        s
        for _, s in replay_samples([(t, s) for t, s in records if type(s) is not RawRecord])
        if type(s) is Estimate
    ]
    assert est[-1].stamp_ns == accel[-1].stamp_ns


def test_a_corrupt_log_skips_the_damage_and_keeps_the_rest(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "f.bin"
    block = simulate(60.0, SimConfig(seed=3))
    flight = write_flight(path, 60.0)
    data = bytearray(path.read_bytes())
    start = len(data) // 3
    first = data.index(HEADER, start)
    data[first : first + 150] = bytes(150)  # a burst of zeros over a few records
    path.write_bytes(bytes(data))
    capfd.readouterr()
    imp, records = _replayed(path)
    # pymavlink's indexer prints a line per bad byte (to fd 2, from C): none reaches the user
    assert capfd.readouterr() == ("", "")
    accel = [s for _, s in records if type(s) is AccelSample]
    assert imp.counters["corrupt_bytes"] >= 150 - 3
    assert imp.counters["corrupt_spans"] == 1
    assert any("unreadable bytes" in e and "skipped" in e for e in imp.events)
    lost = flight.n_imu - len(accel)
    assert 1 <= lost <= 3  # ~150 bytes hold two or three 100 Hz IMU/ATT/... records
    est = [
        s
        for _, s in replay_samples([(t, s) for t, s in records if type(s) is not RawRecord])
        if type(s) is Estimate
    ]
    t = np.array([e.stamp_ns for e in est]) * 1e-9 - 1.0
    err = (
        np.array([e.position_m for e in est])
        - BASE_ALT_M
        - np.interp(t, block.stamp_ns * 1e-9, block.position_m)
    )
    assert float(np.sqrt(np.mean(err[t > 20] ** 2))) < 2.0  # still tracking after the damage


def test_bad_files_and_options_are_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(LogFormatError, match="cannot open"):
        DataflashImporter(tmp_path / "missing.bin")
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"\x00" * 500)
    with pytest.raises(LogFormatError, match="not an ArduPilot DataFlash log") as info:
        DataflashImporter(junk)
    assert str(info.value).startswith(f"{junk} at byte 0: not an")  # the path said once
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty file"):
        DataflashImporter(empty)
    w = DataflashWriter()
    w.declare("GPS", *FORMATS["GPS"])
    no_imu = tmp_path / "no_imu.bin"
    no_imu.write_bytes(bytes(w.data))
    with pytest.raises(LogFormatError, match="no accelerometer"):
        DataflashImporter(no_imu)
    with pytest.raises(ConfigError) as exc:
        DataflashImporter(junk, imu_instance=7, axis="sideways", nope=True)
    assert all(k in str(exc.value) for k in ("imu_instance", "axis", "nope"))
    # chosen by suffix, whatever its case
    flight = write_flight(tmp_path / "FLIGHT.BIN", 1.0)
    with open_importer(flight.path) as imp:
        assert type(imp) is DataflashImporter


def test_older_logs_numbered_imu_names_and_ahr2_attitude(tmp_path: Path) -> None:
    """Before ArduPilot 4.0: IMU, IMU2 without an instance column; AHR2 when there is no ATT."""
    w = DataflashWriter()
    old_imu = ("QffffffIIf", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp")
    w.declare("IMU", 210, *old_imu)
    w.declare("IMU2", 211, *old_imu)
    w.declare("AHR2", 212, "QccCfLLffff", "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q4")
    at_rest = body_specific_force(0.0)  # tilted by ROLL/PITCH/YAW, not moving
    for k in range(50):
        t_us = BOOT_US + 20_000 * k
        w.write("AHR2", t_us, round(ROLL_DEG * 100), round(PITCH_DEG * 100),
                round(YAW_DEG * 100), 0.0, 0, 0, 1.0, 0.0, 0.0, 0.0)  # fmt: skip
        w.write("IMU", t_us, 0.0, 0.0, 0.0, 0.0, 0.0, -G_MPS2, 0, 0, 25.0)
        w.write("IMU2", t_us, 0.0, 0.0, 0.0, *at_rest, 0, 0, 25.0)
    path = tmp_path / "old.bin"
    path.write_bytes(bytes(w.data))
    imp, records = _replayed(path, imu_instance=1)
    assert imp.mapping["attitude"] == "AHR2" and imp.mapping["accel"] == "IMU[1]"
    tilted = [s.accel_mps2 for _, s in records if type(s) is AccelSample]
    assert len(tilted) == 50
    np.testing.assert_allclose(tilted, 0.0, atol=2e-5)  # AHR2's tilt undone exactly
    _, records = _replayed(path)  # IMU (instance 0) is level: AHR2's tilt then misreads it
    level = [s.accel_mps2 for _, s in records if type(s) is AccelSample]
    c = math.cos(math.radians(ROLL_DEG)) * math.cos(math.radians(PITCH_DEG))
    np.testing.assert_allclose(level, -G_MPS2 * (1.0 - c), atol=2e-5)  # up reads too little
    assert any("no GPS records" in e for e in imp.events)


def test_the_cli_replays_a_truncated_bin_and_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    flight = write_flight(tmp_path / "f.bin", 20.0)
    data = flight.path.read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(data[: len(data) // 2 + 7])
    out = tmp_path / "cut.replay.mcap"
    main(["replay", str(cut), "-o", str(out)])
    text = capsys.readouterr().out
    assert "the log ends inside a record" in text and "truncated" in text
    _, records = _replayed(cut)
    n_accel = sum(1 for _, s in records if type(s) is AccelSample)
    estimates = list(read_samples(out, ["/navkf/estimate"]))
    assert (
        len(estimates) == n_accel
    )  # one per accelerometer sample at 100 Hz: all of the valid part
