"""Pipeline status VALUES: every counter, the ages and the NIS mean, computed independently.

A seeded 60 s run with faults injected at known places, so every counter has a
known value; the NIS mean is recomputed by the generic :class:`KalmanFilter`
oracles of ``tests/estimator/_oracles.py`` (closed loop with feedback and reset,
open loop without). Dropouts are pinned from both sides of ``accel_timeout_s``
for every runner, the seed approaches' :class:`ApproachRunner` included.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from navkf.core.pipeline import Pipeline, PipelineConfig
from navkf.core.samples import AccelSample, InputSample, PositionFix
from navkf.estimator import ErrorStateModel
from navkf.estimator.config import NavigatorConfig
from navkf.sim import SimBlock, SimConfig, simulate
from tests.estimator._oracles import error_state_oracle, open_loop_oracle

T = 10_000_000
S = 1_000_000_000
STD_M = 2.5
WINDOW = 7  # not the default 20: a hard-coded window fails


@pytest.fixture(scope="module")
def block() -> SimBlock:
    return simulate(60.0, SimConfig(seed=21))


def clean(blk: SimBlock) -> list[InputSample]:
    out: list[InputSample] = []
    for k, stamp in enumerate(blk.stamp_ns.tolist()):
        out.append(AccelSample(stamp, float(blk.accel_meas_mps2[k])))
        if blk.aid_mask[k]:
            out.append(PositionFix(stamp, float(blk.aid_position_m[k]), STD_M))
    return out


def with_faults(blk: SimBlock, outliers: bool) -> tuple[list[InputSample], dict[str, int]]:
    """The clean stream plus faults that must change no estimate; their counts."""
    out: list[InputSample] = []
    aid_times = {10 * S, 57 * S} if outliers else set()
    for sample in clean(blk):
        out.append(sample)
        k = sample.stamp_ns // T
        if isinstance(sample, AccelSample):
            if k in (100, 2000, 4000):
                out.append(AccelSample(sample.stamp_ns + 1, math.nan))
            if k in (500, 3000):
                out.append(AccelSample(sample.stamp_ns, sample.accel_mps2))  # duplicate
            if k == 1234:
                out.append(AccelSample(sample.stamp_ns - 5 * T, 0.0))  # one backward stamp
        elif sample.stamp_ns in aid_times:  # a 100 m outlier right after the good aid
            out.append(PositionFix(sample.stamp_ns, sample.position_m + 100.0, STD_M))
        elif sample.stamp_ns in (20 * S, 30 * S):
            out.append(PositionFix(sample.stamp_ns, math.nan, STD_M))
            if sample.stamp_ns == 30 * S:
                out.append(PositionFix(sample.stamp_ns, 1.0, 0.0))
    n, aids = len(blk.stamp_ns), int(blk.aid_mask.sum())
    counts = {
        "accel_in": n + 6,
        "accel_accepted": n,
        "estimates": n,
        "accel_rejected_invalid": 3,
        "accel_rejected_duplicate": 2,
        "accel_rejected_backwards": 1,
        "aid_in": aids + 3 + len(aid_times),
        "aid_rejected_invalid": 3,
        "aid_rejected_gate": len(aid_times),
        # every aid here is a GNSS one: its kind's counters sum the same
        "aid_gps_in": aids + 3 + len(aid_times),
        "aid_gps_rejected": 3 + len(aid_times),
    }
    return out, {k: v for k, v in counts.items() if v}


def test_closed_loop_counters_ages_and_nis_mean(block: SimBlock) -> None:
    samples, expected = with_faults(block, outliers=True)
    aids = int(block.aid_mask.sum())
    expected |= {"aid_initialized": 1, "aid_accepted": aids - 1, "aid_gps_accepted": aids - 1}
    pipeline = Pipeline(PipelineConfig(navigator=NavigatorConfig(nis_window=WINDOW)))
    for sample in samples:
        pipeline.feed(sample)
    end = int(block.stamp_ns[-1])
    status = pipeline.status(end + 50_000_000)
    assert {k: v for k, v in status.counters.items() if v} == expected
    last_aid = int(block.stamp_ns[block.aid_mask][-1])
    assert status.accel_age_s == pytest.approx(0.05, abs=1e-12)
    assert status.aid_age_s == pytest.approx((end + 50_000_000 - last_aid) / 1e9, abs=1e-12)
    # oracle: the first aid sets the position (P₀ unchanged: σ_aid = initial σ_p = 2.5 m);
    # the NIS of the last WINDOW accepted aids — the rejected outlier at 57 s not among them
    aid = block.aid_position_m.copy()
    first = int(np.flatnonzero(block.aid_mask)[0])
    aid[first] = np.nan
    n = len(block.stamp_ns)
    _, _, nis = error_state_oracle(
        ErrorStateModel(),
        block.accel_meas_mps2,
        np.full(n, 0.01),
        aid,
        STD_M,
        position0_m=float(block.aid_position_m[first]),
    )
    accepted = nis[np.isfinite(nis)]
    assert accepted.size == aids - 1
    assert status.nis_mean == pytest.approx(float(np.mean(accepted[-WINDOW:])), rel=1e-9)
    assert status.nis_mean != pytest.approx(float(np.mean(accepted[-WINDOW - 1 :])), rel=1e-6)


@pytest.mark.parametrize("approach", ["open_loop", "direct", "filtered"])
def test_seed_approaches_counters_and_nis_mean(block: SimBlock, approach: str) -> None:
    samples, expected = with_faults(block, outliers=False)
    aids = int(block.aid_mask.sum())
    used = approach == "open_loop"
    expected |= {"aid_accepted": aids, "aid_gps_accepted": aids} if used else {"aid_ignored": aids}
    config = PipelineConfig(approach=approach, navigator=NavigatorConfig(nis_window=WINDOW))
    pipeline = Pipeline(config)
    for sample in samples:
        pipeline.feed(sample)
    status = pipeline.status(int(block.stamp_ns[-1]))
    assert {k: v for k, v in status.counters.items() if v} == expected
    if not used:
        assert status.nis_mean is None
        return
    nis = open_loop_oracle(
        ErrorStateModel(), block.accel_meas_mps2, 0.01, block.aid_position_m, STD_M
    )
    accepted = nis[np.isfinite(nis)]
    assert accepted.size == aids
    assert status.nis_mean == pytest.approx(float(np.mean(accepted[-WINDOW:])), rel=1e-9)


@pytest.mark.parametrize("approach", ["closed_loop", "open_loop", "direct", "filtered"])
def test_dropouts_are_counted_from_just_above_the_timeout(approach: str) -> None:
    """Gaps of exactly accel_timeout_s (0.2 s) are no dropout; 1 ns more, 0.21 s and 0.9 s are."""
    gaps_ns = [200_000_000, 200_000_001, 210_000_000, 900_000_000, 199_999_999]
    config = PipelineConfig(
        approach=approach, navigator=NavigatorConfig(initial_position_m=0.0, accel_timeout_s=0.2)
    )
    pipeline = Pipeline(config)
    stamp = 0
    dropouts = []
    for gap in gaps_ns:
        for _ in range(50):
            pipeline.feed(AccelSample(stamp, 0.1))
            stamp += T
        stamp += gap - T
        pipeline.feed(AccelSample(stamp, 0.1))
        stamp += T
        dropouts.append(pipeline.counters["accel_dropouts"])
    assert dropouts == [0, 1, 2, 3, 3]
    c = pipeline.counters
    assert c["accel_accepted"] == c["accel_in"] == 5 * 51
    assert c["reinitialisations"] == 0
