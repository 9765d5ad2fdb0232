"""navkf.report.reference: a flight log's own estimate and GNSS Doppler beside navkf's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import orjson
import pytest

from navkf.core.samples import Estimate
from navkf.drivers.importer import RawTopic
from navkf.logs import LogWriter
from navkf.replay.imports import IMPORT_METADATA
from navkf.report import write_report
from navkf.report.reference import (
    DOPPLER,
    at_stamps,
    read_references,
    reference_rows,
)
from navkf.report.series import EstimateSeries

GPS = "/ulog/vehicle_gps_position"
EKF = "/ulog/vehicle_local_position"


def write_flight(path: Path, axis: str = "up") -> None:
    """A converted-log stand-in: Doppler down-velocity -t (so up = +t), EKF vz -t + 0.1."""
    with LogWriter(path, metadata={IMPORT_METADATA: {"options": json.dumps({"axis": axis})}}) as w:
        for topic in (GPS, EKF):
            t = RawTopic(topic, topic, b"", "", "json")
            w.add_topic(
                t.topic, t.schema_name, t.schema_data, schema_encoding="", message_encoding="json"
            )
        for k in range(50):
            t_us = 1_000_000 + k * 100_000
            fix = 3 if k != 7 else 2  # one fix without 3-D: left out
            w.write_raw(
                GPS,
                orjson.dumps({"timestamp": t_us, "vel_d_m_s": -k * 0.1, "fix_type": fix}),
                t_us * 1000,
            )
            w.write_raw(
                EKF,
                orjson.dumps({"timestamp": t_us, "timestamp_sample": t_us, "vz": -k * 0.1 + 0.1}),
                t_us * 1000,
            )


def test_references_are_read_with_the_axis_sign_and_the_fix_filter(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    write_flight(path)
    refs = {r.label: r for r in read_references(path)}
    assert set(refs) == {DOPPLER, "PX4 EKF2"}
    doppler = refs[DOPPLER]
    assert doppler.stamp_ns.size == 49  # the 2-D fix is not a reference
    assert doppler.velocity_mps[1] == pytest.approx(0.1)  # up = -down
    assert refs["PX4 EKF2"].velocity_mps[1] == pytest.approx(0.0)
    down = tmp_path / "down.mcap"
    write_flight(down, axis="down")
    assert {r.label: r for r in read_references(down)}[DOPPLER].velocity_mps[1] == pytest.approx(
        -0.1
    )
    north = tmp_path / "north.mcap"
    write_flight(north, axis="north")
    assert read_references(north) == []  # vertical references say nothing about a horizontal line


def test_rms_against_the_doppler_is_computed_at_its_stamps_from_the_window(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    write_flight(path)
    refs = read_references(path)
    stamps = np.arange(0, 7_000_000_000, 10_000_000, dtype=np.int64)
    # navkf's velocity = the Doppler's up velocity (t - 1 s, m/s) + 0.05 everywhere
    velocity = (stamps / 1e9 - 1.0) + 0.05
    estimates = [
        Estimate(int(s), i, 0.0, float(v), 0.0, 1.0, 0.1, 0.01, "ok")
        for i, (s, v) in enumerate(zip(stamps, velocity, strict=True))
    ]
    rows = reference_rows(EstimateSeries.from_estimates(estimates), refs, from_ns=2_000_000_000)
    got = {r.estimator: r for r in rows}
    assert got["navkf closed_loop"].rms_mps == pytest.approx(0.05, abs=1e-9)
    assert got["PX4 EKF2"].rms_mps == pytest.approx(0.1, abs=1e-9)
    assert got["navkf closed_loop"].n == 40  # Doppler stamps 2.0 .. 5.9 s (k = 10 .. 49)
    assert np.isnan(at_stamps(stamps[:2], velocity[:2], np.array([-1, 5], dtype=np.int64))[0])


def test_report_of_the_px4_hop_compares_navkf_with_ekf2(shared_data: Path, tmp_path: Path) -> None:
    from navkf.replay.imports import prepared

    with prepared(shared_data / "pyulog_sample_px4_events.ulg") as (path, _):
        result = write_report(path, tmp_path / "r", name="hop.ulg")
    rows = {r.estimator: r for r in result.reference}
    assert (tmp_path / "r" / "reference.png").stat().st_size > 20_000
    assert "| PX4 EKF2 |" in (tmp_path / "r" / "reference.md").read_text()
    # the hop (from 15.5 s: half the 31 s log): both follow the Doppler to ~0.2 m/s; a sign
    # flip or a lost gravity term would be metres per second off
    navkf, ekf2 = rows["navkf closed_loop"], rows["PX4 EKF2"]
    assert 0.1 < navkf.rms_mps < 0.3 and 0.1 < ekf2.rms_mps < 0.3
    assert 250 < navkf.n < 350 and abs(navkf.n - ekf2.n) <= 2


def test_the_reference_table_says_when_navkf_fused_the_doppler(
    shared_data: Path, tmp_path: Path
) -> None:
    from navkf.replay.imports import prepared

    hop = shared_data / "pyulog_sample_px4_events.ulg"
    held_out = tmp_path / "aids.toml"
    held_out.write_text('[sources.px4]\ndriver = "ulog"\naid = ["gps", "baro"]\n')
    said = "navkf fused this Doppler (aid gps_velocity): not an independent check"
    for config, fused in ((None, True), (held_out, False)):
        with prepared(hop, config) as (path, conversion):
            assert conversion is not None
            assert ("gps_velocity" in conversion.aids) is fused
            result = write_report(path, tmp_path / f"r{fused}", name="hop.ulg")
        assert (said in result.reference_table()) is fused
        assert (said in (tmp_path / f"r{fused}" / "reference.md").read_text()) is fused
        assert "| PX4 EKF2 |" in result.reference_table()
