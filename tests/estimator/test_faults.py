"""Scenario tests: the seed's simulation with injected faults, through the Pipeline.

Oracles, strongest first:

* **equivalence**: a fault the filter must ignore (a gated outlier, a duplicate or
  backward sample) gives estimates identical to the run without it; an aid
  delivered 200 ms late gives, once fused, estimates identical to the run
  where it came on time.
* **exact counters and status sequences** for what was injected.
* **consistency**: position error within 3σ on at least 97 % of the usable
  steps (status not ``initializing``/``invalid``), velocity on 95 %. For a
  consistent filter 99.7 % is expected per step, but the errors are
  correlated over seconds, so one 120 s run holds only a few dozen
  independent draws: over 20 clean seeds the fractions ranged 97.4–100 %
  (position) and 95.8–100 % (velocity). Fusing one 100 m outlier, or an aid at
  the wrong time, breaks these bounds. Two-sided: within 1σ on 45–90 % of the
  steps (expected 68 %; measured 52–82 % over 20 clean seeds), so a σ twice
  too large (95 % within 1σ) fails as surely as one too small.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable

import numpy as np
import pytest

from navkf.core.pipeline import Pipeline, PipelineConfig
from navkf.core.samples import AccelSample, Estimate, InputSample, PositionFix
from navkf.estimator.config import NavigatorConfig
from navkf.sim import SimBlock, SimConfig, profile, simulate

STEP_NS = 10_000_000
S = 1_000_000_000
SEED = 7
DURATION_S = 120.0
AID_STD_M = 2.5


@dataclasses.dataclass
class Run:
    pipeline: Pipeline
    estimates: list[Estimate]
    outcomes: list[str]

    def by_stamp(self) -> dict[int, Estimate]:
        return {e.stamp_ns: e for e in self.estimates}

    @property
    def counters(self) -> dict[str, int]:
        return self.pipeline.counters

    def statuses(self) -> dict[int, str]:
        return {e.stamp_ns: e.status for e in self.estimates}


@pytest.fixture(scope="module")
def block() -> SimBlock:
    return simulate(DURATION_S, SimConfig(seed=SEED))


def clean_stream(blk: SimBlock) -> list[InputSample]:
    """Accelerometer sample k, then the aid of the same stamp (as a log would order them)."""
    out: list[InputSample] = []
    for k, stamp in enumerate(blk.stamp_ns.tolist()):
        out.append(AccelSample(stamp, float(blk.accel_meas_mps2[k])))
        aid = float(blk.aid_position_m[k])
        if np.isfinite(aid):
            out.append(PositionFix(stamp, aid, AID_STD_M))
    return out


def run(samples: Iterable[InputSample], config: PipelineConfig | None = None) -> Run:
    pipeline = Pipeline(config)
    estimates, outcomes = [], []
    for sample in samples:
        estimate = pipeline.feed(sample)
        outcomes.append(str(pipeline.last_outcome))
        if estimate is not None:
            estimates.append(estimate)
    return Run(pipeline, estimates, outcomes)


def consistency(
    blk: SimBlock, estimates: list[Estimate], truth_offset_m: float = 0.0, sigmas: float = 3.0
):
    """Fractions of usable steps with |error| < ``sigmas``·σ, (position, velocity)."""
    usable = [e for e in estimates if e.status not in ("initializing", "invalid")]
    k = np.array([e.stamp_ns // STEP_NS for e in usable])
    p_err = np.array([e.position_m for e in usable]) - blk.position_m[k] - truth_offset_m
    v_err = np.array([e.velocity_mps for e in usable]) - blk.velocity_mps[k]
    p_std = np.array([e.position_std_m for e in usable])
    v_std = np.array([e.velocity_std_mps for e in usable])
    return (
        float(np.mean(np.abs(p_err) < sigmas * p_std)),
        float(np.mean(np.abs(v_err) < sigmas * v_std)),
    )


def assert_consistent(blk: SimBlock, estimates: list[Estimate], **kw: float) -> None:
    pos, vel = consistency(blk, estimates, **kw)
    assert pos >= 0.97, f"position within 3σ on only {pos:.2%} of the steps"
    assert vel >= 0.95, f"velocity within 3σ on only {vel:.2%} of the steps"
    pos, vel = consistency(blk, estimates, sigmas=1.0, **kw)
    assert 0.45 <= pos <= 0.90, f"position within 1σ on {pos:.2%} of the steps"
    assert 0.45 <= vel <= 0.90, f"velocity within 1σ on {vel:.2%} of the steps"


def solution(estimates: Iterable[Estimate]) -> list[tuple[float | None, ...]]:
    """The numbers of each estimate, bit for bit; NaN as None so that NaN == NaN here."""
    return [
        tuple(
            None if x != x else x
            for x in (
                e.stamp_ns,
                e.seq,
                e.position_m,
                e.velocity_mps,
                e.accel_bias_mps2,
                e.position_std_m,
                e.velocity_std_mps,
                e.accel_bias_std_mps2,
            )
        )
        for e in estimates
    ]


def aid_stamps(samples: list[InputSample]) -> list[int]:
    return [s.stamp_ns for s in samples if isinstance(s, PositionFix)]


def replace_aids(
    samples: list[InputSample], change: Callable[[PositionFix], PositionFix | None]
) -> list[InputSample]:
    out: list[InputSample] = []
    for s in samples:
        if isinstance(s, PositionFix):
            new = change(s)
            if new is not None:
                out.append(new)
        else:
            out.append(s)
    return out


@pytest.fixture(scope="module")
def clean(block: SimBlock) -> Run:
    return run(clean_stream(block))


def test_clean_run_is_consistent_and_counted(block: SimBlock, clean: Run) -> None:
    n = len(block.stamp_ns)
    n_aids = int(block.aid_mask.sum())
    c = clean.counters
    assert c["accel_in"] == c["accel_accepted"] == c["estimates"] == n
    assert (c["aid_in"], c["aid_initialized"], c["aid_accepted"]) == (n_aids, 1, n_aids - 1)
    assert sum(v for k, v in c.items() if "rejected" in k or k in ("resets", "accel_dropouts")) == 0
    assert [e.seq for e in clean.estimates] == list(range(1, n + 1))
    # the first estimate precedes the first aid (same stamp, fed after it)
    assert clean.estimates[0].status == "initializing"
    assert {e.status for e in clean.estimates[1:]} == {"ok"}
    assert_consistent(block, clean.estimates)


def test_outliers_are_gated_counted_and_change_nothing(block: SimBlock, clean: Run) -> None:
    samples = clean_stream(block)
    offsets_m = {10: 25.0, 30: -25.0, 31: 100.0, 50: -100.0, 70: 25.0, 90: 100.0}  # 10σ, 100 m
    faulty = replace_aids(
        samples,
        lambda a: a._replace(position_m=a.position_m + offsets_m.get(a.stamp_ns // S, 0)),
    )
    without = replace_aids(samples, lambda a: None if a.stamp_ns // S in offsets_m else a)
    got, ref = run(faulty), run(without)
    c = got.counters
    assert c["aid_rejected_gate"] == len(offsets_m)
    assert c["resets"] == 0
    assert c["aid_accepted"] == int(block.aid_mask.sum()) - 1 - len(offsets_m)
    # a rejected aid is not fused: the same solution as never receiving it
    assert solution(got.estimates) == solution(ref.estimates)
    # degraded exactly within degraded_hold_s (5 s) after each rejection, else ok
    expected = {
        e.stamp_ns: (
            "degraded"
            if any(0 < e.stamp_ns - t * S < 5 * S for t in offsets_m)
            else ("initializing" if e.seq == 1 else "ok")
        )
        for e in got.estimates
    }
    assert got.statuses() == expected
    events = got.pipeline.status(got.estimates[-1].stamp_ns).events
    assert sum("NIS" in e and "gate" in e for e in events) == len(offsets_m)
    assert_consistent(block, got.estimates)


def test_persistent_jump_of_the_aid_resets_after_five_rejections(block: SimBlock) -> None:
    jump_s, jump_m = 60, 100.0
    samples = replace_aids(
        clean_stream(block),
        lambda a: a._replace(position_m=a.position_m + jump_m) if a.stamp_ns >= jump_s * S else a,
    )
    got = run(samples)
    c = got.counters
    assert (c["aid_rejected_gate"], c["resets"], c["aid_reset"]) == (4, 1, 1)
    outcomes = [o for o in got.outcomes if o not in ("step", "accumulated")]
    assert outcomes[jump_s + 1 : jump_s + 6] == ["rejected_gate"] * 4 + ["reset"]
    events = got.pipeline.status(got.estimates[-1].stamp_ns).events
    resets = [e for e in events if "reset position" in e]
    assert len(resets) == 1 and "5 consecutive gate rejections" in resets[0]
    statuses = got.statuses()
    # last accepted aid 59 s: rejections from 60 s (degraded), no aid for > 3 s from 62 s
    # (dead reckoning, which ranks higher), reset at 64 s (degraded for 5 s)
    expected = {t: "ok" for t in range(50 * S, 75 * S, STEP_NS)}
    expected.update({t: "degraded" for t in range(60 * S + STEP_NS, 69 * S, STEP_NS)})
    expected.update({t: "dead_reckoning" for t in range(62 * S + STEP_NS, 64 * S + 1, STEP_NS)})
    assert {t: statuses[t] for t in expected} == expected
    after = [e for e in got.estimates if e.stamp_ns > (jump_s + 5) * S]
    assert_consistent(block, after, truth_offset_m=jump_m)


def test_outlier_after_a_long_silence_resets_at_once(block: SimBlock) -> None:
    # no aid in [40, 52) s, then the first one is 100 m off: 12 s > reset_after_s (10 s)
    samples = replace_aids(
        clean_stream(block),
        lambda a: (
            None
            if 40 * S <= a.stamp_ns < 52 * S
            else a._replace(position_m=a.position_m + 100.0)
            if a.stamp_ns == 52 * S
            else a
        ),
    )
    got = run(samples)
    c = got.counters
    # reset to the outlier at 52 s; the good aids 53..56 s disagree with it (rejected) and
    # the fifth, at 57 s, resets back: a wrong reset is undone by the streak rule
    assert (c["resets"], c["aid_rejected_gate"]) == (2, 4)
    assert c["aid_initialized"] + c["aid_accepted"] + 2 + 4 == c["aid_in"]
    events = got.pipeline.status(got.estimates[-1].stamp_ns).events
    resets = [e for e in events if "reset position" in e]
    assert len(resets) == 2
    assert resets[0].startswith("t=52.000s") and "no accepted gps aid for 13.000 s" in resets[0]
    assert resets[1].startswith("t=57.000s") and "5 consecutive gate rejections" in resets[1]
    assert_consistent(block, [e for e in got.estimates if e.stamp_ns > 57 * S])


def test_five_second_aid_outage_dead_reckons_with_growing_sigma(block: SimBlock) -> None:
    samples = replace_aids(
        clean_stream(block), lambda a: None if 20 * S <= a.stamp_ns < 25 * S else a
    )
    got = run(samples)
    assert got.counters["aid_in"] == int(block.aid_mask.sum()) - 5
    # last aid at 19 s; aid_timeout_s = 3: dead reckoning for stamps in (22 s, 25 s]
    # (the aid at 25 s is fed after the step of 25 s)
    dr = sorted(t for t, s in got.statuses().items() if s == "dead_reckoning")
    assert dr == list(range(22 * S + STEP_NS, 25 * S + 1, STEP_NS))
    assert {s for t, s in got.statuses().items() if t not in dr} == {"initializing", "ok"}
    sigma = [e.position_std_m for e in got.estimates if 19 * S < e.stamp_ns <= 25 * S]
    assert np.all(np.diff(sigma) > 0)
    assert sigma[-1] > 2 * sigma[0]
    assert_consistent(block, got.estimates)
    outage = [e for e in got.estimates if 19 * S < e.stamp_ns <= 25 * S]
    assert consistency(block, outage)[0] == 1.0


def test_aids_200ms_late_give_the_undelayed_solution(block: SimBlock, clean: Run) -> None:
    delay_steps = 20  # 200 ms
    samples = clean_stream(block)
    aids = [s for s in samples if isinstance(s, PositionFix)]
    due = {a.stamp_ns + delay_steps * STEP_NS: a for a in aids}
    delayed: list[InputSample] = []
    for s in samples:
        if isinstance(s, AccelSample):
            delayed.append(s)
            if s.stamp_ns in due:
                delayed.append(due.pop(s.stamp_ns))
    got = run(delayed)
    c = got.counters
    assert c["aid_accepted"] + c["aid_initialized"] == len(aids) - len(due)  # last ones never due
    assert sum(c[k] for k in c if k.startswith("aid_rejected")) == 0
    in_flight = {
        a.stamp_ns + k * STEP_NS for a in aids for k in range(1, delay_steps + 1)
    }  # steps emitted while an aid is on its way: they cannot know it yet
    # before the first aid arrives there is no position; after: identical to the on-time run
    first_fused = aids[0].stamp_ns + delay_steps * STEP_NS
    ref = [e for e in clean.estimates if e.stamp_ns not in in_flight and e.stamp_ns > first_fused]
    mine = [e for e in got.estimates if e.stamp_ns not in in_flight and e.stamp_ns > first_fused]
    assert len(mine) > 0.75 * len(clean.estimates)
    # exact: re-running the stored steps repeats the same floating-point operations
    assert solution(mine) == solution(ref)
    assert_consistent(block, got.estimates)


def test_aids_later_than_the_maximum_delay_are_rejected(block: SimBlock) -> None:
    cfg = PipelineConfig(navigator=NavigatorConfig(max_aid_delay_s=0.5))
    samples = clean_stream(block)
    aids = {a.stamp_ns + 60 * STEP_NS: a for a in samples if isinstance(a, PositionFix)}
    delayed: list[InputSample] = []
    for s in samples:
        if isinstance(s, AccelSample):
            delayed.append(s)
            if s.stamp_ns in aids:
                delayed.append(aids[s.stamp_ns])
    got = run(delayed, cfg)
    c = got.counters
    assert c["aid_rejected_late"] == c["aid_in"] == len(aids) - 1  # the last is never due
    assert {e.status for e in got.estimates} == {"initializing"}
    assert all(np.isnan(e.position_m) for e in got.estimates)


def test_accelerometer_dropout_is_bridged_and_marked(block: SimBlock) -> None:
    gap = range(30 * S + STEP_NS, 30 * S + 50 * STEP_NS + 1, STEP_NS)  # 30.01 .. 30.50 s lost
    samples = [
        s for s in clean_stream(block) if s.stamp_ns not in gap or isinstance(s, PositionFix)
    ]
    pipeline = Pipeline()
    estimates = []
    for s in samples:
        if s.stamp_ns == 30 * S + 51 * STEP_NS and isinstance(s, AccelSample):
            # just before the samples return: 0.15 s without accelerometer is fine, 0.21 s is not
            assert pipeline.status(30 * S + 15 * STEP_NS).status == "ok"
            assert pipeline.status(30 * S + 21 * STEP_NS).status == "invalid"
            assert pipeline.status(30 * S + 50 * STEP_NS).accel_age_s == pytest.approx(0.5)
        e = pipeline.feed(s)
        if e is not None:
            estimates.append(e)
    c = pipeline.counters
    assert (c["accel_dropouts"], c["reinitialisations"]) == (1, 0)
    assert c["accel_in"] == len(block.stamp_ns) - len(gap)
    statuses = {e.stamp_ns: e.status for e in estimates}
    degraded = sorted(t for t, s in statuses.items() if s == "degraded")
    assert degraded == list(range(30 * S + 51 * STEP_NS, 35 * S + 51 * STEP_NS, STEP_NS))
    step = next(e for e in estimates if e.stamp_ns == 30 * S + 51 * STEP_NS)
    assert step.seq == next(e for e in estimates if e.stamp_ns == 30 * S).seq + 1
    assert_consistent(block, estimates)


def test_long_accelerometer_gap_reinitialises(block: SimBlock) -> None:
    gap = range(30 * S + STEP_NS, 32 * S + 50 * STEP_NS + 1, STEP_NS)  # 2.5 s lost
    samples = [s for s in clean_stream(block) if s.stamp_ns not in gap]
    got = run(samples)
    c = got.counters
    # the sensor is back off the timeline: its first 19 samples are rejected, the 20th
    # (reinit_after_samples) re-initialises there
    back = 32 * S + 51 * STEP_NS
    reinit = back + 19 * STEP_NS
    assert (c["reinitialisations"], c["accel_dropouts"], c["accel_rejected_jump"]) == (1, 0, 19)
    assert c["aid_initialized"] == 2  # the start, and the first aid after the gap (33 s)
    statuses = got.statuses()
    init = sorted(t for t, s in statuses.items() if s == "initializing")
    assert init == [0, *range(reinit, 33 * S + 1, STEP_NS)]
    index = {s.stamp_ns: i for i, s in enumerate(samples) if isinstance(s, AccelSample)}
    assert got.outcomes[index[back]] == "rejected_jump"
    assert got.outcomes[index[reinit]] == "reinitialized"
    events = got.pipeline.status(got.estimates[-1].stamp_ns).events
    assert any("re-initialised: time jump 2.700 s" in e for e in events)
    assert_consistent(block, got.estimates)


def test_duplicates_and_backward_stamps_are_rejected_and_change_nothing(
    block: SimBlock, clean: Run, rng: np.random.Generator
) -> None:
    samples = clean_stream(block)
    accel_idx = [i for i, s in enumerate(samples) if isinstance(s, AccelSample)]
    dup_at = set(rng.choice(accel_idx[10:], 25, replace=False).tolist())
    back_at = set(rng.choice(accel_idx[10:], 25, replace=False).tolist()) - dup_at
    faulty: list[InputSample] = []
    for i, s in enumerate(samples):
        faulty.append(s)
        if i in dup_at:  # same stamp again, another value
            faulty.append(AccelSample(s.stamp_ns, s.accel_mps2 + 1.0))
        if i in back_at:  # a stale sample from 5 steps ago
            faulty.append(AccelSample(s.stamp_ns - 5 * STEP_NS, -3.0))
    got = run(faulty)
    c = got.counters
    assert (c["accel_rejected_duplicate"], c["accel_rejected_backwards"]) == (
        len(dup_at),
        len(back_at),
    )
    assert c["accel_accepted"] == len(block.stamp_ns)
    assert solution(got.estimates) == solution(clean.estimates)
    assert got.statuses() == clean.statuses()


def test_non_finite_samples_are_rejected_and_counted(
    block: SimBlock, rng: np.random.Generator
) -> None:
    samples = clean_stream(block)
    accel_idx = [i for i, s in enumerate(samples) if isinstance(s, AccelSample)]
    bad_values = [float("nan"), float("inf"), float("-inf"), 1e6]
    bad_at = dict(
        zip(rng.choice(accel_idx[10:], 40, replace=False).tolist(), bad_values * 10, strict=True)
    )
    bad_aids = [float("nan"), float("inf")]
    faulty: list[InputSample] = []
    n_bad_aids = 0
    for i, s in enumerate(samples):
        if i in bad_at:
            faulty.append(s._replace(accel_mps2=bad_at[i]))
        elif isinstance(s, PositionFix) and s.stamp_ns // S % 10 == 5:
            faulty.append(s._replace(position_m=bad_aids[n_bad_aids % 2]))
            faulty.append(s._replace(std_m=0.0 if n_bad_aids % 2 else float("nan")))
            n_bad_aids += 2
        else:
            faulty.append(s)
    got = run(faulty)
    c = got.counters
    assert c["accel_rejected_invalid"] == len(bad_at)
    assert c["aid_rejected_invalid"] == n_bad_aids
    assert c["estimates"] == len(block.stamp_ns) - len(bad_at)
    assert c["accel_dropouts"] == 0  # one missing sample is a 20 ms step, not a dropout
    assert all(np.isfinite(e.velocity_mps) for e in got.estimates)
    assert_consistent(block, got.estimates)


def test_all_faults_together(block: SimBlock, rng: np.random.Generator) -> None:
    """Outliers, an outage, 200 ms latency, a dropout, NaNs, duplicates, backward stamps."""
    samples = clean_stream(block)
    stream: list[InputSample] = []
    late: dict[int, PositionFix] = {}
    injected = {"gate": 0, "invalid_accel": 0, "dup": 0, "back": 0}
    for s in samples:
        t = s.stamp_ns
        if isinstance(s, PositionFix):
            if 20 * S <= t < 25 * S:
                continue  # outage
            if t // S in (40, 80):
                s = s._replace(position_m=s.position_m + 100.0)
                injected["gate"] += 1
            late[t + 20 * STEP_NS] = s
            continue
        if 60 * S < t <= 60 * S + 30 * STEP_NS:
            continue  # 0.3 s dropout
        if rng.random() < 0.002:
            stream.append(s._replace(accel_mps2=float("nan")))
            injected["invalid_accel"] += 1
            continue
        stream.append(s)
        if rng.random() < 0.002:
            stream.append(s)
            injected["dup"] += 1
        if rng.random() < 0.002:
            stream.append(AccelSample(t - 3 * STEP_NS, 0.0))
            injected["back"] += 1
        if t in late:
            stream.append(late.pop(t))
    got = run(stream)
    c = got.counters
    assert c["aid_rejected_gate"] == injected["gate"]
    assert c["accel_rejected_invalid"] == injected["invalid_accel"]
    assert c["accel_rejected_duplicate"] == injected["dup"]
    assert c["accel_rejected_backwards"] == injected["back"]
    assert (c["accel_dropouts"], c["resets"], c["reinitialisations"]) == (1, 0, 0)
    assert c["aid_rejected_late"] == c["aid_rejected_early"] == 0
    assert_consistent(block, got.estimates)


def test_jittered_latency_with_aids_between_imu_samples(
    block: SimBlock, rng: np.random.Generator
) -> None:
    """GPS-like: fixes stamped off the IMU grid, delivered 50–200 ms late (random)."""
    truth = profile("sinusoid")
    accel = [s for s in clean_stream(block) if isinstance(s, AccelSample)]
    stamps = [k * S + 3_700_000 for k in range(int(DURATION_S) - 1)]  # 3.7 ms past a step
    noise = rng.normal(0.0, AID_STD_M, len(stamps))
    fixes = [
        PositionFix(t, float(truth.position(np.array([t * 1e-9]))[0] + n), AID_STD_M)
        for t, n in zip(stamps, noise, strict=True)
    ]
    latency_ns = rng.integers(50, 201, len(fixes)) * 1_000_000

    def deliver(deliver_at_ns: list[int]) -> list[InputSample]:
        """Each fix right after the last accelerometer sample at or before its delivery time."""
        due = sorted(zip(deliver_at_ns, range(len(fixes)), strict=True))
        out: list[InputSample] = []
        for a in accel:
            out.append(a)
            while due and due[0][0] < a.stamp_ns + STEP_NS:
                out.append(fixes[due.pop(0)[1]])
        return out

    got = run(deliver([t + int(d) for t, d in zip(stamps, latency_ns, strict=True)]))
    ref = run(deliver(stamps))  # on time: ahead of the filter, buffered until the next step
    c = got.counters
    assert c["aid_initialized"] + c["aid_accepted"] == len(fixes)
    assert ref.counters["aid_buffered"] == len(fixes)
    # both fuse each fix at its own time: identical estimates wherever both runs know it
    blind = {
        x
        for t, d in zip(stamps, latency_ns, strict=True)
        for x in range(t - t % STEP_NS, t + int(d) + STEP_NS, STEP_NS)
    }
    same = [e.stamp_ns for e in got.estimates if e.stamp_ns not in blind and e.stamp_ns > S]
    assert len(same) > 0.7 * len(got.estimates)
    by_ref, by_got = ref.by_stamp(), got.by_stamp()
    assert solution(by_got[t] for t in same) == solution(by_ref[t] for t in same)
    assert_consistent(block, got.estimates)
