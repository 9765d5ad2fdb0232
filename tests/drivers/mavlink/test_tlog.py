"""``.tlog`` files through TlogImporter: a real ground-station log, damage, determinism, raw."""

from __future__ import annotations

import itertools
import json
import math
import struct
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from navkf.core.bus import SampleBus
from navkf.core.samples import AccelSample, Estimate, PositionFix
from navkf.drivers import make_driver
from navkf.drivers.importer import RawRecord, importer_class, open_importer
from navkf.drivers.mavlink import dialect
from navkf.drivers.mavlink.tlog import RAW_TOPIC, TlogImporter
from navkf.logs import LogReader
from navkf.replay.imports import convert_log
from tests.conftest import run_navkf
from tests.drivers.mavlink.packets import G, Sender

VTOL = "uavlogviewer_vtol.tlog"
T0_US = 1_700_000_000 * 10**6


def write_tlog(path: Path, records: list[tuple[int, bytes]]) -> Path:
    path.write_bytes(b"".join(struct.pack(">Q", t) + p for t, p in records))
    return path


def split(importer: TlogImporter) -> tuple[list[Any], list[Any], list[Any], list[int]]:
    records = list(importer.records())
    accel = [r for _, r in records if type(r) is AccelSample]
    fixes = [r for _, r in records if type(r) is PositionFix]
    raw = [r for _, r in records if type(r) is RawRecord]
    return accel, fixes, raw, [t for t, _ in records]


def test_the_suffix_finds_this_importer() -> None:
    assert importer_class("x.TLOG") is TlogImporter
    assert TlogImporter.driver == "mavlink"


def test_real_ardupilot_quadplane_tlog(shared_data: Path) -> None:
    """ArduPlane SITL telemetry (MAVLink 1, ~4 Hz) recorded by a ground station."""
    importer = open_importer(shared_data / VTOL)
    assert isinstance(importer, TlogImporter)
    with importer:
        accel, fixes, raw, log_times = split(importer)
    # every packet of the file decoded, none damaged, all on the raw channel
    assert importer.counters["received"] == 23894 == len(raw)
    assert importer.counters["messages.PARAM_VALUE"] == 1147
    assert importer.counters["messages.SCALED_IMU2"] == 796
    assert importer.counters["messages.GPS_RAW_INT"] == 799
    assert sum(v for k, v in importer.counters.items() if k.startswith("messages.")) == 23894
    assert log_times == sorted(log_times)
    assert (log_times[-1] - log_times[0]) * 1e-9 == pytest.approx(207.6, abs=0.1)
    # the mapping chosen with no configuration: the vertical channel
    m = importer.mapper
    assert (m.accel_kind, m.position_kind, m.attitude_kind) == (
        "SCALED_IMU2",
        "GPS_RAW_INT",
        "ATTITUDE",
    )
    assert 790 <= len(accel) <= 796 and 790 <= len(fixes) <= 799
    assert sum(importer.rejected_by_reason.values()) <= 10  # a few out-of-order telemetry stamps
    stamps = [a.stamp_ns for a in accel]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    # on the ground: GPS altitude 587.85 m MSL, level accelerometer ≈ 0 m/s² kinematic
    assert fixes[0].position_m == pytest.approx(587.85)
    assert {f.std_m for f in fixes} == {2.5}  # MAVLink 1: no v_acc field
    assert abs(sum(a.accel_mps2 for a in accel[:20]) / 20) < 0.3
    altitudes = [f.position_m for f in fixes]
    assert 40.0 < max(altitudes) - min(altitudes) < 80.0  # the climb of the flight
    # the rates say why the estimate will be poor
    assert importer.rate_hz("accel") == pytest.approx(3.8, abs=0.3)
    assert importer.rate_hz("position") == pytest.approx(3.8, abs=0.3)
    text = "\n".join(importer.describe())
    assert "23894 MAVLink messages of 41 types over 207.6 s (MAVLink 1)" in text
    assert "SCALED_IMU2" in text and "GPS_RAW_INT" in text and "telemetry rate" in text
    assert any("SCALED_IMU2 (better than RAW_IMU)" in e for e in importer.events)


def test_replaying_a_tlog_twice_gives_identical_samples(shared_data: Path) -> None:
    first = list(open_importer(shared_data / VTOL).records())
    second = list(open_importer(shared_data / VTOL).records())
    assert first == second and len(first) > 25000


def test_a_config_table_changes_the_mapping_and_fused_estimates_are_warned(
    shared_data: Path,
) -> None:
    importer = open_importer(
        shared_data / VTOL,
        {"driver": "mavlink", "name": "fc", "url": "udpin:0.0.0.0:14550", "accel": "RAW_IMU",
         "position": "LOCAL_POSITION_NED", "axis": "down"},
    )  # fmt: skip
    accel, fixes, _raw, _t = split(importer)
    assert importer.mapper.accel_kind == "RAW_IMU" and len(accel) >= 790
    assert {a.source for a in accel} == {"fc"}
    assert any("LOCAL_POSITION_NED" in e and "double-counts" in e for e in importer.events)
    # down = NED z, message for message, as pymavlink's own tlog reader reads them
    log = mavutil.mavlink_connection(str(shared_data / VTOL))
    z = []
    while (msg := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        z.append(msg.z)
    log.close()
    assert len(z) - 5 <= len(fixes) <= len(z)  # a few out-of-order stamps rejected
    remaining = iter(z)  # the fixes are z in order, with those few left out
    assert all(any(f.position_m == v for v in remaining) for f in fixes)
    assert min(f.position_m for f in fixes) < -50.0  # the climb: up is negative down


def test_convert_writes_the_raw_channel_and_the_mapped_inputs(
    tmp_path: Path, shared_data: Path
) -> None:
    out = tmp_path / "vtol.mcap"
    summary = convert_log(shared_data / VTOL, out)
    assert summary.raw == {RAW_TOPIC: 23894}
    with LogReader(out) as reader:
        raw = list(reader.iter_messages([RAW_TOPIC]))
        inputs = list(reader.iter_samples())
    assert len(raw) == 23894
    doc = json.loads(raw[0].data)
    packet = bytes.fromhex(doc["packet"])
    msg = dialect.MAVLink(None).decode(bytearray(packet))  # nothing lost: the bytes decode again
    assert msg._type == doc["name"] and msg._header.seq == doc["seq"]
    assert sum(type(x) is AccelSample for _, x in inputs) == summary.inputs["/navkf/accel"] >= 790


def test_damaged_tlog_keeps_every_good_packet_and_counts_the_damage(tmp_path: Path) -> None:
    s = Sender()
    good = [
        (T0_US + k * 10_000, s.highres_imu(1_000_000 + k * 10_000, (0.0, 0.0, -G - 1.0)))
        for k in range(20)
    ]
    bad_crc = bytearray(good[5][1])
    bad_crc[-1] ^= 0xFF
    records = [*good[:5], (good[5][0], bytes(bad_crc)), *good[6:10]]
    path = tmp_path / "damaged.tlog"
    body = b"".join(struct.pack(">Q", t) + p for t, p in records)
    body += b"\x13\x37" * 30  # garbage between records
    body += b"".join(struct.pack(">Q", t) + p for t, p in good[10:19])
    body += struct.pack(">Q", good[19][0]) + good[19][1][:20]  # the file ends inside a packet
    path.write_bytes(body)
    importer = open_importer(path)
    accel, _fixes, raw, log_times = split(importer)
    assert len(accel) == 18 and {round(a.accel_mps2, 5) for a in accel} == {1.0}
    assert dict(importer.rejected_by_reason) == {"bad_crc": 1, "garbage": 1, "truncated": 1}
    assert len(raw) == 18 + 3 and log_times == sorted(log_times)
    bad = [json.loads(r.data) for r in raw if json.loads(r.data)["name"] == "BAD_DATA"]
    assert [b["reason"] for b in bad] == ["bad_crc", "garbage", "truncated"]


def test_non_finite_fields_are_null_in_the_raw_json(tmp_path: Path) -> None:
    s = Sender()
    path = write_tlog(
        tmp_path / "nan.tlog", [(T0_US, s.highres_imu(1_000, (float("nan"), 0.0, -G)))]
    )
    _a, _f, raw, _t = split(open_importer(path))
    doc = json.loads(raw[0].data)
    assert doc["fields"]["xacc"] is None and doc["fields"]["zacc"] == pytest.approx(-G)


def test_the_driver_plays_a_tlog_as_the_importer_maps_it(tmp_path: Path) -> None:
    s = Sender()
    records = [
        (T0_US + k * 20_000, s.highres_imu(1_000 + k * 20_000, (0.0, 0.0, -G - k * 0.1)))
        for k in range(15)
    ]
    records.insert(3, (T0_US + 50_000, s.gps_raw_int(41_000, 47.0, 8.0, 333.0, v_acc_mm=900)))
    path = write_tlog(tmp_path / "short.tlog", records)
    expected = [
        r for _, r in open_importer(path, {"name": "fc"}).records() if type(r) is not RawRecord
    ]
    bus = SampleBus(1000)
    driver = make_driver("mavlink", source="fc", url=str(path))
    driver.start(bus)
    try:
        assert driver.finished.wait(10), "a 0.3 s tlog did not end in 10 s"
    finally:
        driver.stop()
    bus.close()
    got = list(bus.drain(0.1))
    assert got == expected and len(expected) == 16
    assert math.isclose(expected[3].position_m, 333.0)


def _estimates(path: Path) -> list[Estimate]:
    with LogReader(path) as reader:
        return [x for _, x in reader.iter_samples(["/navkf/estimate"])]  # type: ignore[misc]


def test_navkf_replay_of_the_real_tlog_says_why_the_estimate_is_poor(
    tmp_path: Path, shared_data: Path
) -> None:
    out = tmp_path / "replayed.mcap"
    done = run_navkf("replay", shared_data / VTOL, "--max", "-o", out)
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert "23894 MAVLink messages of 41 types" in text
    assert "accelerometer: SCALED_IMU2" in text and "position aid: GPS_RAW_INT" in text
    assert "at 3.8 Hz" in text and "telemetry rate" in text
    # with no [filter] of the user's, the filter runs at the log's 3.8 Hz, not 100 Hz waiting
    keys = "filter_rate_hz = 4, accel_timeout_s = 2, max_time_jump_s = 5"
    assert f"filter config from defaults at the log's 3.8 Hz accelerometer ({keys})" in text
    estimates = _estimates(out)
    assert 700 <= len(estimates) <= 800 and estimates[-1].status == "ok"
    # the climb of the flight, from the ground (587.85 m) up 40-80 m, and back
    heights = [e.position_m for e in estimates if e.status == "ok"]
    assert len(heights) >= 600
    assert 570.0 < min(heights) < 600.0 and 620.0 < max(heights) < 680.0
    # the keys the note gives `navkf run` are that filter: the same estimates
    assert f"(`navkf run`: [filter] {keys})" in text
    config = tmp_path / "telemetry.toml"
    config.write_text("[filter]\n" + keys.replace(", ", "\n") + "\n", encoding="utf-8")
    given = tmp_path / "given.mcap"
    done = run_navkf("replay", shared_data / VTOL, "--max", "-o", given, "--config", config)
    assert done.returncode == 0, done.stderr
    assert repr(_estimates(given)) == repr(estimates)  # bit for bit (repr: NaN equals NaN)
    # a [filter] table of the user's wins, even one that keeps the 100 Hz default
    config.write_text("[filter]\nfilter_rate_hz = 100.0\n", encoding="utf-8")
    done = run_navkf(
        "replay", shared_data / VTOL, "--max", "-o", given, "--force", "--config", config
    )
    assert done.returncode == 0, done.stderr
    assert f"filter config from --config {config}\n" in done.stdout
    assert len(_estimates(given)) < 50
