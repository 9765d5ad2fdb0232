"""Pipeline: the four approaches, status contents, IMU rates, wire form, real PX4 data."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest

from navkf import wire
from navkf.estimator.navigator import AccelOutcome, AidOutcome, NavigatorConfig
from navkf.estimator.run import run_arrays
from navkf.pipeline import Pipeline, PipelineConfig
from navkf.samples import AccelSample, Estimate, InputSample, PositionFix, Truth
from navkf.sim import SimBlock, SimConfig, profile, simulate

S = 1_000_000_000


def stream(blk: SimBlock, std_m: float = 2.5) -> list[InputSample]:
    out: list[InputSample] = []
    for k, stamp in enumerate(blk.stamp_ns.tolist()):
        out.append(AccelSample(stamp, float(blk.accel_meas_mps2[k])))
        if blk.aid_mask[k]:
            out.append(PositionFix(stamp, float(blk.aid_position_m[k]), std_m))
    return out


def run(samples: list[InputSample], config: PipelineConfig) -> tuple[Pipeline, list[Estimate]]:
    pipeline = Pipeline(config)
    estimates = [e for e in map(pipeline.feed, samples) if e is not None]
    return pipeline, estimates


@pytest.fixture(scope="module")
def block() -> SimBlock:
    return simulate(40.0, SimConfig(seed=11))


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"approach": "kalman"}, "approach"),
        ({"filter_rate_hz": 0.0}, "filter_rate_hz"),
        ({"filter_rate_hz": math.nan}, "filter_rate_hz"),
        ({"filtered_cutoff_hz": -1.0}, "filtered_cutoff_hz"),
        ({"navigator": {"nis_gate": 3.0}}, "navigator"),
    ],
)
def test_config_rejects_bad_values_naming_the_key(kwargs: dict[str, Any], key: str) -> None:
    with pytest.raises(ValueError, match=key):
        PipelineConfig(**kwargs)


@pytest.mark.parametrize("approach", ["direct", "filtered", "open_loop", "closed_loop"])
def test_every_approach_matches_the_array_runner(block: SimBlock, approach: str) -> None:
    cfg = PipelineConfig(approach=approach, navigator=NavigatorConfig(initial_position_m=0.0))
    pipeline, estimates = run(stream(block), cfg)
    n = len(block.stamp_ns)
    assert [e.seq for e in estimates] == list(range(1, n + 1))
    assert {e.approach for e in estimates} == {approach}
    ref = run_arrays(approach, block.accel_meas_mps2, 0.01, block.aid_position_m, 2.5)
    # an estimate is emitted before the aid of its stamp is fed: compare where none is
    no_aid = ~block.aid_mask
    np.testing.assert_array_equal(
        np.array([e.position_m for e in estimates])[no_aid], ref.position_m[no_aid]
    )
    np.testing.assert_array_equal(
        np.array([e.velocity_mps for e in estimates])[no_aid], ref.velocity_mps[no_aid]
    )
    c = pipeline.counters
    n_aids = int(block.aid_mask.sum())
    if approach in ("direct", "filtered"):
        assert all(math.isnan(e.position_std_m) for e in estimates)
        assert c["aid_ignored"] == n_aids and pipeline.status(0).nis_mean is None
    else:
        assert c["aid_accepted"] == n_aids
        nis = ref.nis[block.aid_mask]
        assert pipeline.status(0).nis_mean == pytest.approx(np.mean(nis[-20:]), rel=1e-12)
    assert {e.status for e in estimates} == {"ok"}


def test_simple_approaches_report_invalid_without_accelerometer(block: SimBlock) -> None:
    pipeline, estimates = run(stream(block)[:200], PipelineConfig(approach="direct"))
    last = estimates[-1].stamp_ns
    assert pipeline.status(last + 200_000_000).status == "ok"
    assert pipeline.status(last + 200_000_001).status == "invalid"
    assert Pipeline(PipelineConfig(approach="open_loop")).status(0).status == "invalid"


def test_status_ages_counters_and_drained_events(block: SimBlock) -> None:
    pipeline, estimates = run(stream(block), PipelineConfig())
    last = estimates[-1].stamp_ns  # 40 s, an aid came at the same stamp
    st = pipeline.status(last + 500_000_000)
    assert st.status == "invalid"  # 0.5 s without accelerometer
    assert st.accel_age_s == pytest.approx(0.5) and st.aid_age_s == pytest.approx(0.5)
    assert st.counters["accel_in"] == len(block.stamp_ns)
    assert st.counters["aid_in"] == int(block.aid_mask.sum())
    assert st.nis_mean is not None and 0.2 < st.nis_mean < 3.0
    assert st.events[:2] == [
        "t=0.000s status invalid -> initializing",
        f"t=0.000s position initialized to {block.aid_position_m[0]:.3f} m from an aid",
    ]
    assert pipeline.status(last).events == []  # drained
    assert pipeline.status(last).status == "ok"


def test_status_and_estimates_fit_the_wire_schemas(block: SimBlock) -> None:
    pipeline, estimates = run(stream(block)[:500], PipelineConfig())
    first = estimates[0]
    assert first.status == "initializing" and math.isnan(first.position_m)
    for sample in (first, estimates[-1], pipeline.status(estimates[-1].stamp_ns)):
        topic = wire.topic_of(sample)
        jsonschema.validate(wire.to_dict(sample), wire.schema(topic))
        back = wire.decode(topic, wire.encode(sample))
        assert type(back) is type(sample)
    back = wire.decode("/navkf/estimate", wire.encode(first))
    assert isinstance(back, Estimate) and math.isnan(back.position_m) and back.seq == 1


def test_last_outcome_and_deferred_outcomes() -> None:
    pipeline = Pipeline()
    assert pipeline.last_outcome is None
    pipeline.feed(AccelSample(0, 0.0))
    assert pipeline.last_outcome is AccelOutcome.INITIALIZED
    pipeline.feed(PositionFix(15_000_000, 3.0, 1.0))  # ahead of the filter: buffered
    assert pipeline.last_outcome is AidOutcome.BUFFERED
    pipeline.feed(AccelSample(10_000_000, 0.0))
    assert pipeline.deferred_outcomes == []
    estimate = pipeline.feed(AccelSample(20_000_000, 0.0))
    assert pipeline.last_outcome is AccelOutcome.STEP
    assert pipeline.deferred_outcomes == [AidOutcome.INITIALIZED]
    assert estimate is not None and estimate.position_m == pytest.approx(3.0)
    pipeline.feed(AccelSample(20_000_000, 0.0))
    assert pipeline.last_outcome is AccelOutcome.REJECTED_DUPLICATE
    assert pipeline.deferred_outcomes == []
    with pytest.raises(TypeError, match="not an input sample"):
        pipeline.feed(Truth(0, 0.0, 0.0, 0.0, 0.0))  # type: ignore[arg-type]


@pytest.mark.parametrize("imu_rate_hz", [400.0, 250.0])
def test_faster_imus_are_resampled_to_the_filter_rate(imu_rate_hz: float) -> None:
    blk = simulate(60.0, SimConfig(rate_hz=imu_rate_hz, seed=5))
    pipeline, estimates = run(stream(blk), PipelineConfig(filter_rate_hz=100.0))
    assert pipeline.counters["accel_accepted"] == len(blk.stamp_ns)
    stamps = [e.stamp_ns for e in estimates]
    assert stamps == list(range(0, 60 * S + 1, 10_000_000))  # the 100 Hz grid, origin included
    assert [e.seq for e in estimates] == list(range(1, len(stamps) + 1))
    truth_m = profile("sinusoid").position(np.array(stamps[1:]) * 1e-9)  # between IMU stamps too
    err = np.array([e.position_m for e in estimates[1:]]) - truth_m
    std = np.array([e.position_std_m for e in estimates[1:]])
    assert np.mean(np.abs(err) < 3 * std) >= 0.97  # as in tests/estimator/test_faults.py
    assert pipeline.counters["aid_accepted"] == int(blk.aid_mask.sum()) - 1


def _px4(shared_data: Path) -> dict[str, Any]:
    pyulog = pytest.importorskip("pyulog", reason="pyulog (dev dependency) not installed")
    path = shared_data / "pyulog_sample_px4_events.ulg"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    topics = ["sensor_combined", "vehicle_gps_position", "vehicle_global_position"]
    topics += ["vehicle_local_position"]
    log = pyulog.ULog(str(path), topics)
    return {name: log.get_dataset(name).data for name in topics}


def test_real_px4_vertical_channel_agrees_with_ekf2(shared_data: Path) -> None:
    """Real 250 Hz IMU + ~19 Hz GPS altitude of a PX4 hop, against PX4's own EKF2 output."""
    data = _px4(shared_data)
    imu, gps = data["sensor_combined"], data["vehicle_gps_position"]
    g = 9.80665
    timed: list[tuple[int, int, InputSample]] = [
        (int(t) * 1000, 0, AccelSample(int(t) * 1000, float(-f - g)))  # up = -(NED z) - g
        for t, f in zip(imu["timestamp"], imu["accelerometer_m_s2[2]"], strict=True)
    ]
    fix = gps["fix_type"] >= 3
    timed += [
        (int(t) * 1000, 1, PositionFix(int(t) * 1000, float(alt), float(epv)))
        for t, alt, epv in zip(
            gps["timestamp"][fix], gps["altitude_msl_m"][fix], gps["epv"][fix], strict=True
        )
    ]
    timed.sort(key=lambda x: (x[0], x[1]))  # arrival order of the log
    pipeline, estimates = run([s for _, _, s in timed], PipelineConfig())
    c = pipeline.counters
    assert c["accel_accepted"] == len(imu["timestamp"])
    assert c["aid_initialized"] + c["aid_accepted"] == int(fix.sum())  # no rejection, no reset
    assert c["aid_buffered"] > 0  # GPS stamps run ahead of the 100 Hz filter grid
    steps = np.diff([e.stamp_ns for e in estimates])
    assert set(steps.tolist()) == {10_000_000}
    # EKF2 (baro + GPS + IMU, 3-D) as an independent estimate of the same altitude
    ok = [e for e in estimates if e.status == "ok"]
    assert len(ok) > 0.6 * len(estimates)
    t_us = np.array([e.stamp_ns for e in ok]) / 1000
    glob, loc = data["vehicle_global_position"], data["vehicle_local_position"]
    alt_ekf = np.interp(t_us, glob["timestamp"], glob["alt"])
    vup_ekf = np.interp(t_us, loc["timestamp"], -loc["vz"])
    assert np.max(np.abs(vup_ekf)) > 0.8  # the hop is in the compared span
    # measured: altitude rms 0.15 m (max 0.38), vertical velocity rms 0.11 m/s (max 0.31)
    assert np.max(np.abs([e.position_m for e in ok] - alt_ekf)) < 1.0
    assert np.max(np.abs([e.velocity_mps for e in ok] - vup_ekf)) < 0.5
