"""Pipeline: the four approaches, status contents, IMU rates, wire form, real PX4 data."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest

from navkf.core import wire
from navkf.core.pipeline import Pipeline, PipelineConfig
from navkf.core.samples import (
    AccelSample,
    Estimate,
    InputSample,
    PositionFix,
    Truth,
    VelocityFix,
)
from navkf.estimator.config import AccelOutcome, AidOutcome, NavigatorConfig
from navkf.estimator.navigator import AID_CODES, ApproachRunner, Navigator
from navkf.estimator.run import run_arrays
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
        f"t=0.000s position initialized to {block.aid_position_m[0]:.3f} m from a gps aid",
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
    assert 0.45 <= np.mean(np.abs(err) < std) <= 0.90  # two-sided, as there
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


# -- numerical failures and implausible aids ---------------------------------------------


@pytest.mark.parametrize("approach", ["closed_loop", "open_loop"])
def test_a_numerical_failure_is_contained_counted_and_recovers(
    block: SimBlock, approach: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # No configuration the range checks accept overflows the filter, so the failure is
    # injected: the discretization raises OverflowError for every step while t in [10, 12) s.
    from navkf.estimator.approaches import DiscreteModelCache

    real_get = DiscreteModelCache.get
    clock = {"now": 0}

    def failing_get(self: DiscreteModelCache, dt_s: float) -> Any:
        if 10 * S <= clock["now"] < 12 * S:
            raise OverflowError("injected: Q_d overflows")
        return real_get(self, dt_s)

    monkeypatch.setattr(DiscreteModelCache, "get", failing_get)
    pipeline = Pipeline(PipelineConfig(approach=approach))
    estimates: list[Estimate] = []
    outcomes = []
    status_after_failure: set[str] = set()
    events: list[str] = []
    for sample in stream(block):
        clock["now"] = sample.stamp_ns
        if 10 * S <= sample.stamp_ns < 12 * S and isinstance(sample, AccelSample):
            # every new filter must rediscretize: drop the step cache of the current one
            runner = pipeline.runner
            kf = getattr(runner, "kf", None) or getattr(runner, "estimator", None)
            cache = getattr(kf, "cache", None) or getattr(kf, "discrete", None)
            if cache is not None:
                cache._cache.clear()
                if hasattr(kf, "_dt_s"):
                    kf._dt_s = -1.0
        estimate = pipeline.feed(sample)  # never raises
        outcomes.append(pipeline.last_outcome)
        if pipeline.last_outcome is AccelOutcome.FAILED:
            status = pipeline.status(sample.stamp_ns)  # drains the events
            status_after_failure.add(status.status)
            events += status.events
        if estimate is not None:
            estimates.append(estimate)
    c = pipeline.counters
    assert c["filter_failures"] >= 100  # each accelerometer step in the window, counted
    rejected = sum(v for k, v in c.items() if k.startswith("accel_rejected_"))
    assert c["accel_in"] == c["accel_accepted"] + rejected  # a failed step was accepted first
    assert AccelOutcome.FAILED in outcomes
    # while failing, only the first sample of each restart emits, and says it knows nothing
    inside = [e for e in estimates if 10 * S <= e.stamp_ns < 12 * S]
    assert 0 < len(inside) <= 101
    if approach == "closed_loop":
        assert all(math.isnan(e.position_m) and e.status == "initializing" for e in inside)
    else:
        assert {e.status for e in inside} == {"invalid"}
    after = [e for e in estimates if e.stamp_ns >= 20 * S]
    assert len(after) == 2001 and all(math.isfinite(e.velocity_mps) for e in after)
    assert status_after_failure == {"invalid"}
    if approach == "closed_loop":
        assert {e.status for e in after[-100:]} == {"ok"}  # recovered
        events += pipeline.status(40 * S).events
        failures = [e for e in events if "filter failure" in e]
        assert len(failures) == 1 and "OverflowError" in failures[0]  # one per run of failures


def test_an_implausible_first_aid_is_rejected_not_adopted(block: SimBlock) -> None:
    samples = stream(block)
    first_aid = next(i for i, s in enumerate(samples) if isinstance(s, PositionFix))
    bad = PositionFix(samples[first_aid].stamp_ns, 1e308, 2.5)
    pipeline, estimates = run([*samples[:first_aid], bad, *samples[first_aid:]], PipelineConfig())
    c = pipeline.counters
    assert c["aid_rejected_invalid"] == 1 and c["resets"] == 0
    assert c["aid_accepted"] == int(block.aid_mask.sum()) - 1  # the real first aid initializes
    final = estimates[-1]
    assert final.status == "ok" and abs(final.position_m - block.position_m[-1]) < 10.0
    events = pipeline.status(final.stamp_ns).events
    rejected = [e for e in events if "aid rejected" in e]
    assert rejected and "1e+308 m" in rejected[0] and len(rejected[0]) < 120


@pytest.mark.parametrize(
    ("position_m", "std_m", "valid"),
    [
        (1e7, 2.5, True),  # on the limit
        (-1e7, 2.5, True),
        (1.0000001e7, 2.5, False),  # just beyond
        (0.0, 1e7, True),
        (0.0, 1.0000001e7, False),
        (0.0, 0.0, False),
        (0.0, -1.0, False),
        (math.nan, 2.5, False),
        (0.0, math.inf, False),
    ],
)
def test_aid_plausibility_limits_on_both_sides(
    position_m: float, std_m: float, valid: bool
) -> None:
    for approach in ("closed_loop", "direct"):  # one check for every runner
        pipeline = Pipeline(PipelineConfig(approach=approach))
        pipeline.feed(AccelSample(0, 0.0))
        pipeline.feed(PositionFix(0, position_m, std_m))
        assert (pipeline.last_outcome is AidOutcome.REJECTED_INVALID) is (not valid)
        assert pipeline.counters["aid_rejected_invalid"] == (0 if valid else 1)


def test_every_approach_shares_the_timeline_checks() -> None:
    # a future-dated stamp is one rejected sample for the seed's approaches too
    for approach in ("closed_loop", "open_loop", "direct"):
        pipeline = Pipeline(PipelineConfig(approach=approach))
        for k in range(50):
            pipeline.feed(AccelSample(k * 10_000_000, 0.1))
        pipeline.feed(AccelSample(10**18, 0.1))
        assert pipeline.last_outcome is AccelOutcome.REJECTED_JUMP
        estimate = pipeline.feed(AccelSample(50 * 10_000_000, 0.1))
        assert estimate is not None and estimate.stamp_ns == 50 * 10_000_000
        c = pipeline.counters
        assert (c["accel_rejected_jump"], c["reinitialisations"]) == (1, 0)


def _mixed_inputs() -> list[InputSample]:
    """25 Hz decimated accelerometer readings (each a 4 ms average), GNSS and baro altitude,
    a GNSS velocity: every field of every input kind matters to the estimate."""
    rng = np.random.default_rng(7)
    samples: list[InputSample] = []
    for k in range(1, 301):  # 12 s
        t_ns = k * 40_000_000
        samples.append(AccelSample(t_ns, 0.3 + 0.05 * rng.standard_normal(), "imu", 0.004))
        if k % 5 == 0:
            samples.append(PositionFix(t_ns, 0.15 * (k * 0.04) ** 2, 1.5, "gnss", "gps"))
        if k % 5 == 2:
            samples.append(PositionFix(t_ns, 3.0 + 0.15 * (k * 0.04) ** 2, 0.5, "baro", "baro"))
        if k % 5 == 4:
            samples.append(VelocityFix(t_ns, 0.3 * k * 0.04, 0.2, "gnss"))
    return samples


def _drive(runner: Any, samples: list[InputSample]) -> list[tuple[Any, ...]]:
    """The runner's own calls, made by hand: the oracle of what Pipeline.feed should call."""
    out: list[tuple[Any, ...]] = []
    for s in samples:
        if isinstance(s, AccelSample):
            outcome, estimate = runner.on_accel(s.stamp_ns, s.accel_mps2, s.span_s)
            out.append((outcome, estimate))
        elif isinstance(s, PositionFix):
            out.append((runner.on_position(s.stamp_ns, s.position_m, s.std_m, AID_CODES[s.kind]),))
        else:
            out.append((runner.on_velocity(s.stamp_ns, s.velocity_mps, s.std_mps),))
    return out


def _feed(pipeline: Pipeline, samples: list[InputSample]) -> list[tuple[Any, ...]]:
    out: list[tuple[Any, ...]] = []
    for s in samples:
        estimate = pipeline.feed(s)
        out.append(
            (pipeline.last_outcome, estimate)
            if isinstance(s, AccelSample)
            else (pipeline.last_outcome,)
        )
    return out


def test_feed_passes_every_field_of_every_input_to_the_navigator() -> None:
    samples = _mixed_inputs()
    nav_config = NavigatorConfig()
    pipeline = Pipeline(PipelineConfig(navigator=nav_config, filter_rate_hz=25.0))
    assert pipeline.navigator is pipeline.runner
    got = _feed(pipeline, samples)
    # repr: exact for floats (shortest round trip) and NaN equal to NaN
    assert repr(got) == repr(_drive(Navigator(nav_config, filter_rate_hz=25.0), samples))
    estimates = [e for _, e in (g for g in got if len(g) == 2) if e is not None]
    assert len(estimates) == 300  # one per 25 Hz step, not resampled to 100 Hz
    velocity_outcomes = [g[0] for g, s in zip(got, samples, strict=True) if type(s) is VelocityFix]
    assert velocity_outcomes == [AidOutcome.ACCEPTED] * 60  # every Doppler fused, none dropped
    final = estimates[-1]
    # the aids' 0.3 m/s² ramp at t = 12 s: 3.6 m/s, 21.6 m (the accelerometer agrees)
    assert abs(final.velocity_mps - 3.6) < 0.1 and abs(final.position_m - 21.6) < 0.5
    # what each field adds, by leaving it out: the pipeline is not blind to any of them
    no_span = [s._replace(span_s=0.0) if type(s) is AccelSample else s for s in samples]
    all_gps = [s._replace(kind="gps") if type(s) is PositionFix else s for s in samples]
    no_velocity = [s for s in samples if type(s) is not VelocityFix]
    for other in (no_span, all_gps, no_velocity):
        last = [e for e in map(Pipeline(pipeline.config).feed, other) if e is not None][-1]
        assert (last.velocity_std_mps, last.position_m) != (
            final.velocity_std_mps,
            final.position_m,
        )


@pytest.mark.parametrize("approach", ["direct", "filtered", "open_loop"])
def test_feed_runs_the_other_approaches_at_the_rate_and_cutoff_configured(approach: str) -> None:
    samples = _mixed_inputs()
    config = PipelineConfig(approach=approach, filter_rate_hz=25.0, filtered_cutoff_hz=3.0)
    pipeline = Pipeline(config)
    assert pipeline.navigator is None and pipeline.approach == approach
    oracle = ApproachRunner(approach, config.navigator, filter_rate_hz=25.0, filtered_cutoff_hz=3.0)
    assert repr(_feed(pipeline, samples)) == repr(_drive(oracle, samples))
    if approach == "filtered":  # the cutoff reaches the low-pass
        slow = ApproachRunner(approach, config.navigator, filter_rate_hz=25.0)
        fast = ApproachRunner(
            approach, config.navigator, filter_rate_hz=25.0, filtered_cutoff_hz=3.0
        )
        assert repr(_drive(slow, samples)) != repr(_drive(fast, samples))


@pytest.mark.parametrize("which", ["position", "velocity"])
def test_a_failure_while_fusing_an_aid_is_an_aid_failure(which: str) -> None:
    pipeline = Pipeline()
    for k in range(1, 11):
        pipeline.feed(AccelSample(k * 10_000_000, 0.0))

    def overflow(*_: object) -> AidOutcome:
        raise OverflowError("injected")

    # the filter's own aid update is replaced: no configuration overflows it on its own
    setattr(pipeline, f"_on_{which}", overflow)
    fix = (
        PositionFix(100_000_000, 0.0, 1.0)
        if which == "position"
        else VelocityFix(100_000_000, 0.0, 0.1)
    )
    assert pipeline.feed(fix) is None
    assert pipeline.last_outcome is AidOutcome.FAILED
    assert pipeline.counters["filter_failures"] == 1


def test_an_unknown_approach_is_refused_listing_the_known_ones() -> None:
    with pytest.raises(ValueError) as info:
        PipelineConfig(approach="kalman")
    assert str(info.value) == (
        "approach must be one of direct, filtered, open_loop, closed_loop, got 'kalman'"
    )


@pytest.mark.parametrize("approach", ["direct", "filtered", "open_loop", "closed_loop"])
def test_a_filter_rate_below_the_accelerometers_resamples_to_it(approach: str) -> None:
    pipeline = Pipeline(PipelineConfig(approach=approach, filter_rate_hz=50.0))
    stamps = [
        e.stamp_ns
        for k in range(1, 201)  # 2 s at 100 Hz
        if (e := pipeline.feed(AccelSample(k * 10_000_000, 0.1))) is not None
    ]
    assert len(stamps) == 100  # one step per 20 ms
    assert {b - a for a, b in itertools.pairwise(stamps)} == {20_000_000}
