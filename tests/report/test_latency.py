"""``navkf report``'s latency advice: the aid delay its innovations like best."""

from __future__ import annotations

import pytest

from navkf.core.pipeline import PipelineConfig
from navkf.core.samples import PositionFix, Truth
from navkf.report.latency import DELAY_GRID_S, latency_advice
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples


def _inputs(latency_s: float, std_m: float = 0.05) -> list:
    """The seed scenario with 10 Hz fixes that describe the instant ``latency_s`` before
    their stamp (a GNSS receiver's solution latency)."""
    block = simulate(120.0, SimConfig(seed=7, aid_rate_hz=10.0, position_std_m=std_m))
    shift = round(latency_s * 1e9)
    out = []
    for s in block_samples(block):
        if isinstance(s, Truth):
            continue
        out.append(s._replace(stamp_ns=s.stamp_ns + shift) if isinstance(s, PositionFix) else s)
    out.sort(key=lambda s: s.stamp_ns)
    return out


@pytest.mark.parametrize("latency_s", [0.0, 0.15])
def test_the_advised_delay_is_the_latency_of_the_fixes(latency_s: float) -> None:
    (advice,) = latency_advice(_inputs(latency_s))
    assert advice.kind == "gps" and advice.configured_s == 0.0
    assert advice.best_s == latency_s
    assert set(advice.nll_per_aid) == set(DELAY_GRID_S)
    # the likelihood is worst far from the truth on both sides
    assert advice.nll_per_aid[0.3] > advice.nll_per_aid[latency_s] + 0.5
    assert advice.worth_it is (latency_s != 0.0)
    if latency_s:
        assert advice.describe().startswith("[filter.aids.gps] delay_s = 0.15 (")


def test_no_advice_for_another_approach_or_too_few_aids() -> None:
    assert latency_advice(_inputs(0.1), PipelineConfig(approach="open_loop")) == []
    few = [s for s in _inputs(0.1) if not isinstance(s, PositionFix) or s.stamp_ns < 1.5e9]
    assert latency_advice(few) == []
