"""PX4 ULog importer: the two public PX4 logs through navkf's replay path, options, bad files.

The flight checks compare navkf's vertical channel (no configuration: accel
up, GPS altitude) with what the same log says independently: the GPS altitude
with its own reported σ (``epv``), the GPS Doppler vertical velocity
(``up = -vel_d_m_s``) and PX4's own EKF2 estimate (``vehicle_local_position``
``vz``), all read here with pyulog, not through the importer. ``-s`` prints
the figures (docs/logs.md quotes them).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from pyulog import ULog

from navkf.cli import main
from navkf.core import wire
from navkf.core.samples import AccelSample, Estimate, PositionFix
from navkf.drivers.importer import RawRecord, open_importer
from navkf.drivers.ulog import UlogImporter
from navkf.errors import ConfigError, LogFormatError
from navkf.logs import LogReader, read_samples
from navkf.replay import replay_samples

Array = NDArray[np.float64]
EVENTS = "pyulog_sample_px4_events.ulg"  # PX4 SITL, 31 s: take-off, a ~2 m hop, landing
SMALL = "pyulog_sample_log_small.ulg"  # CubeOrange on the ground, 6.5 s of 200 Hz IMU


def _rms(x: Array) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _sample_time_s(d: dict[str, Array]) -> Array:
    t = d["timestamp"]
    ts = d.get("timestamp_sample", t)
    return np.where(ts > 0, ts, t).astype(np.float64) * 1e-6


@dataclass
class Flight:
    t: Array  # estimate stamps [s]
    p: Array
    v: Array
    p_std: Array
    gps_alt: Array  # GPS MSL altitude (3-D fixes) at the estimate stamps
    gps_epv: Array
    gps_vup: Array  # -vel_d_m_s
    baro_alt: Array
    ekf2_vup: Array  # PX4 EKF2: -vehicle_local_position.vz
    window: NDArray[np.bool_]  # filter initialised, GPS present; EVENTS: the hop only


def fly(path: Path, options: dict[str, object] | None = None, *, flip: bool = False) -> Flight:
    # the GNSS Doppler is the reference these checks score against: held out, never fused
    imp = open_importer(path, {"aid": "gps", **(options or {})})
    inputs = [(t, s) for t, s in imp.records() if type(s) is not RawRecord]
    if flip:  # the sign bug the checks must catch
        inputs = [
            (t, s._replace(accel_mps2=-s.accel_mps2) if type(s) is AccelSample else s)
            for t, s in inputs
        ]
    est = [s for _, s in replay_samples(inputs) if type(s) is Estimate]
    t = np.array([e.stamp_ns for e in est], dtype=np.float64) * 1e-9
    ulog = ULog(str(path))
    g = ulog.get_dataset("vehicle_gps_position").data
    fix = g["fix_type"] >= 3
    tg = _sample_time_s(g)[fix]
    alt = (g["altitude_msl_m"] if "altitude_msl_m" in g else g["alt"] * 1e-3)[fix]
    air = ulog.get_dataset("vehicle_air_data").data
    lp = ulog.get_dataset("vehicle_local_position").data
    status = np.array([e.status for e in est])
    window = (status != "initializing") & (t >= tg[0]) & (t <= tg[-1])
    if path.name == EVENTS:  # the hop: from 3 s before leaving the ground to 3 s after landing
        above = tg[alt > np.median(alt[: len(alt) // 3]) + 0.5]
        window &= (t >= above[0] - 3.0) & (t <= above[-1] + 3.0)
    return Flight(
        t,
        np.array([e.position_m for e in est]),
        np.array([e.velocity_mps for e in est]),
        np.array([e.position_std_m for e in est]),
        np.interp(t, tg, alt),
        np.interp(t, tg, g["epv"][fix]),
        np.interp(t, tg, -g["vel_d_m_s"][fix]),
        np.interp(t, _sample_time_s(air), air["baro_alt_meter"]),
        np.interp(t, _sample_time_s(lp), -lp["vz"]),
        window,
    )


# (file, aid) -> bound on the velocity RMS vs GPS Doppler over the window [m/s]
VELOCITY_BOUND = {
    (EVENTS, "gps"): 0.35,  # measured 0.249 (EKF2 0.263); saying "0 m/s" gives 0.544
    (EVENTS, "baro"): 0.25,  # measured 0.181
    (SMALL, "gps"): 0.15,  # measured 0.084 (EKF2 0.185, "0 m/s" 0.109): zero-velocity updates
    (SMALL, "baro"): 0.15,  # measured 0.084
}


@pytest.mark.parametrize("aid", ["gps", "baro"])
@pytest.mark.parametrize("name", [EVENTS, SMALL])
def test_px4_logs_replay_with_no_configuration(shared_data: Path, name: str, aid: str) -> None:
    f = fly(shared_data / name, None if aid == "gps" else {"aid": aid})
    w = f.window
    assert w.sum() > (1000 if name == EVENTS else 600)
    if aid == "gps":
        # the vertical estimate agrees with the GPS altitude within the fix's own σ (epv)
        inside = float(np.mean(np.abs(f.p - f.gps_alt)[w] <= f.gps_epv[w]))
    else:
        # baro aiding: the baro altitude with its σ (PX4's EKF2_BARO_NOISE default, 3.5 m),
        # and the estimate's own σ must be far tighter than that (the accelerometer helps)
        inside = float(np.mean(np.abs(f.p - f.baro_alt)[w] <= 3.5))
        assert float(np.median(f.p_std[w])) < 1.0
    v_rms = _rms((f.v - f.gps_vup)[w])
    ekf2_rms = _rms((f.ekf2_vup - f.gps_vup)[w])
    span = f"{f.t[w][0] - f.t[0]:.1f}..{f.t[w][-1] - f.t[0]:.1f} s"
    print(
        f"\n{name} aid={aid}: {w.sum()} steps {span};"
        f" within σ {inside:.3f}; vertical velocity RMS vs GPS Doppler: navkf {v_rms:.3f} m/s,"
        f" PX4 EKF2 {ekf2_rms:.3f} m/s (zero velocity: {_rms(f.gps_vup[w]):.3f})"
    )
    assert inside >= 0.95
    assert 0.05 < v_rms < VELOCITY_BOUND[(name, aid)]
    assert 0.05 < ekf2_rms < 0.3  # the comparison itself is sane: EKF2 tracks the Doppler
    # what docs/logs.md says of these logs: navkf's 1-D filter closer to the held-out Doppler
    # than PX4's EKF2 (which fuses that Doppler) and than saying "0 m/s"
    assert v_rms < ekf2_rms and v_rms < _rms(f.gps_vup[w])


def test_the_flight_checks_catch_a_sign_flip(shared_data: Path) -> None:
    f = fly(shared_data / EVENTS, flip=True)
    w = f.window
    assert _rms((f.v - f.gps_vup)[w]) > 2 * VELOCITY_BOUND[(EVENTS, "gps")]


def test_on_the_hop_the_estimate_moves_with_the_vehicle(shared_data: Path) -> None:
    f = fly(shared_data / EVENTS)
    w = f.window
    climb = f.p[w].max() - f.p[w][0]
    assert 1.0 < climb < 4.0  # the GPS says about 2 m
    assert abs(climb - (f.gps_alt[w].max() - f.gps_alt[w][0])) < 0.5


def test_mapping_counts_and_raw_topics(shared_data: Path) -> None:
    imp = UlogImporter(shared_data / EVENTS)
    records = list(imp.records())
    log_times = [t for t, _ in records]
    assert log_times == sorted(log_times)
    raw = {}
    for _, item in records:
        if type(item) is RawRecord:
            raw[item.topic] = raw.get(item.topic, 0) + 1
    ulog = ULog(str(shared_data / EVENTS))
    n = {d.name: len(d.data["timestamp"]) for d in ulog.data_list if d.multi_id == 0}
    # every message read is copied raw, plus PX4's own estimate and the text log
    assert raw == {
        "/ulog/sensor_combined": n["sensor_combined"],
        "/ulog/vehicle_attitude": n["vehicle_attitude"],
        "/ulog/vehicle_gps_position": n["vehicle_gps_position"],
        "/ulog/vehicle_air_data": n["vehicle_air_data"],  # the baro: an aid by default
        "/ulog/vehicle_local_position": n["vehicle_local_position"],
        "/ulog/logging": len(ulog.logged_messages),
    }
    assert {t.topic for t in imp.raw_topics} == set(raw)
    accel = [s for _, s in records if type(s) is AccelSample]
    fixes = [s for _, s in records if type(s) is PositionFix and s.kind == "gps"]
    g = ulog.get_dataset("vehicle_gps_position").data
    # samples before the first attitude are rejected, not rotated by a guess; 2-D fixes too
    assert imp.rejected_by_reason == {
        "no_attitude_yet": n["sensor_combined"] - len(accel),
        "no_3d_fix": int(np.sum(g["fix_type"] < 3)),
    }
    assert len(fixes) == int(np.sum(g["fix_type"] >= 3))
    # level at rest before take-off: kinematic vertical acceleration ~0, not ±g
    assert abs(float(np.median([s.accel_mps2 for s in accel[:500]]))) < 0.1
    # a 3-D fix: its MSL altitude, σ = epv, stamped timestamp_sample (timestamp where 0)
    three_d = np.flatnonzero(g["fix_type"] >= 3)
    assert [s.position_m for s in fixes] == pytest.approx(list(g["altitude_msl_m"][three_d]))
    assert [s.std_m for s in fixes] == pytest.approx(list(g["epv"][three_d]))
    sampled = g["timestamp_sample"][three_d]
    # (this SITL log leaves the GNSS timestamp_sample at 0: the fallback is what runs)
    expected = np.where(sampled > 0, sampled, g["timestamp"][three_d]) * 1000
    assert [s.stamp_ns for s in fixes] == expected.tolist()
    meta = imp.metadata()
    assert meta["format"] == "px4_ulog" and '"axis":"up"' in meta["options"]
    assert imp.counters["received"] == sum(raw.values()) - raw["/ulog/logging"]


def test_old_px4_gps_units_and_down_axis(shared_data: Path) -> None:
    """PX4 before 1.14 logs lat/lon in 1e-7° and alt in mm; ``down`` negates."""
    ulog = ULog(str(shared_data / SMALL))
    g = ulog.get_dataset("vehicle_gps_position").data
    up = [
        s
        for _, s in UlogImporter(shared_data / SMALL).records()
        if type(s) is PositionFix and s.kind == "gps"
    ]
    down = [
        s
        for _, s in UlogImporter(shared_data / SMALL, axis="down").records()
        if type(s) is PositionFix and s.kind == "gps"
    ]
    assert [s.position_m for s in up] == pytest.approx(list(g["alt"] * 1e-3))
    assert [s.position_m for s in down] == pytest.approx(list(-g["alt"] * 1e-3))


def test_north_axis_puts_the_fixes_on_a_line_from_the_first_fix(shared_data: Path) -> None:
    imp = UlogImporter(shared_data / SMALL, axis="north")
    fixes = [s for _, s in imp.records() if type(s) is PositionFix]
    assert fixes[0].position_m == 0.0
    assert any("line_origin set to the first fix" in e for e in imp.events)
    g = ULog(str(shared_data / SMALL)).get_dataset("vehicle_gps_position").data
    lat = g["lat"] * 1e-7
    north_m = np.radians(lat - lat[0]) * 6.36e6  # ~meridian radius at 47°: ±0.5 %
    assert [s.position_m for s in fixes] == pytest.approx(list(north_m), rel=5e-3, abs=0.02)
    assert [s.std_m for s in fixes] == pytest.approx(list(g["eph"]))  # horizontal σ


def test_options_are_validated_all_at_once(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as exc:
        UlogImporter(tmp_path / "x.ulg", axis="sideways", aid="radar", bogus=1, position_std_m=-1)
    text = str(exc.value)
    for word in ("axis", "aid", "bogus", "position_std_m"):
        assert word in text
    with pytest.raises(ConfigError, match="axis must be up or down"):
        UlogImporter(tmp_path / "x.ulg", aid="baro", axis="north")
    for origin in ([47.0, 8.0, 1.0], [91.0, 0.0]):
        with pytest.raises(ConfigError, match=r"line_origin must be \[lat, lon\]"):
            UlogImporter(tmp_path / "x.ulg", axis="north", line_origin=origin)
    with pytest.raises(ConfigError, match="baro_std_m"):
        UlogImporter(tmp_path / "x.ulg", baro_std_m=0.0)


def test_bad_files_are_one_clear_error(tmp_path: Path, shared_data: Path) -> None:
    with pytest.raises(LogFormatError, match="cannot open"):
        UlogImporter(tmp_path / "missing.ulg")
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(b"not a ulog at all" * 10)
    with pytest.raises(LogFormatError, match="not a readable PX4 ULog") as info:
        UlogImporter(junk)
    assert str(info.value).count(str(junk)) == 1  # the path said once
    with pytest.raises(LogFormatError, match="no accelerometer"):
        UlogImporter(shared_data / EVENTS, accel="sensor_accel", accel_instance=3)


def test_a_ulog_cut_in_its_definitions_is_one_clear_error_and_pyulog_stays_quiet(
    tmp_path: Path, shared_data: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    # cut 30 kB in: the formats of sensor_combined and sensor_accel are there, no message is
    cut = tmp_path / "cut_in_definitions.ulg"
    cut.write_bytes((shared_data / EVENTS).read_bytes()[:30_000])
    with pytest.raises(LogFormatError) as info:
        UlogImporter(cut)
    text = str(info.value)
    assert text.startswith(f"{cut}: no accelerometer") and text.count(str(cut)) == 1
    assert "sensor_combined and sensor_accel defined but never logged: truncated" in text
    assert "pyulog: File corruption detected" in text  # pyulog's own words, passed on once
    assert text.endswith("topics read with data: none")
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # nothing printed behind the error's back


def test_a_truncated_ulog_keeps_what_is_valid(tmp_path: Path, shared_data: Path) -> None:
    data = (shared_data / EVENTS).read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) // 2])
    whole = sum(
        1 for _, s in UlogImporter(shared_data / EVENTS).records() if type(s) is AccelSample
    )
    part = [s for _, s in UlogImporter(cut).records() if type(s) is AccelSample]
    assert 0.3 * whole < len(part) < 0.7 * whole


def test_the_cli_converts_and_replays_a_ulog_to_the_in_memory_estimates(
    tmp_path: Path, shared_data: Path
) -> None:
    """``navkf log convert`` then ``navkf replay`` = ``navkf replay FLIGHT.ulg`` = in memory."""
    source = shared_data / EVENTS
    converted, direct = tmp_path / "flight.mcap", tmp_path / "direct.mcap"
    main(["log", "convert", str(source), "-o", str(converted)])
    main(["replay", str(converted), "-o", str(tmp_path / "via.mcap")])
    main(["replay", str(source), "-o", str(direct)])
    imp = UlogImporter(source)
    inputs = [(t, s) for t, s in imp.records() if type(s) is not RawRecord]
    want = [wire.encode(s) for _, s in replay_samples(inputs) if type(s) is Estimate]
    for out in (tmp_path / "via.mcap", direct):
        got = [wire.encode(s) for s in read_samples(out, ["/navkf/estimate"])]
        assert got == want and len(got) > 3000
    with LogReader(converted) as reader:
        topics = set(reader.topics)
        meta = reader.metadata["navkf.import"]
    assert {"/navkf/accel", "/navkf/position", "/ulog/sensor_combined"} <= topics
    assert meta["importer"] == "UlogImporter" and meta["format"] == "px4_ulog"
