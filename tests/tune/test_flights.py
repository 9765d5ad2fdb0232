"""`navkf tune` on a flight nobody here wrote: the PX4 hop of ``../shared/data`` (GNSS altitude).

Pinned (docs/tune.md's table): the receiver's ``epv`` ~80x too wide, the vibration of
flight as VRW, the GNSS 0.34 s late, near-Gaussian innovations (~20 degrees of freedom),
the held-out 1σ coverage within sampling error of 68 % after the fit (100 % before: σ far
too wide), and the tuned ``[filter]`` closer to the held-out GNSS Doppler than the
defaults.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from navkf.report.flights import score_flight
from navkf.tune.fit import tune
from navkf.tune.output import coverage, filter_toml
from navkf.util.batch import Batch

HOP = "pyulog_sample_px4_events.ulg"


@pytest.mark.slow
def test_the_px4_hop_tunes_to_an_honest_sigma(shared_data: Path, tmp_path: Path) -> None:
    config = tmp_path / "px4.toml"
    config.write_text('[sources.flight]\ndriver = "ulog"\naid = "gps"\n')
    with Batch(1) as batch:
        result = tune([(str(shared_data / HOP), str(config))], {}, batch)
    got = {f.param.key: f for f in result.fitted}
    scale = got["aids.gps.std_scale"]
    assert scale.identifiable and scale.value == pytest.approx(0.0121, rel=0.05)
    assert scale.low < scale.value < scale.high
    vrw = got["vrw_mg_per_rthz"]
    assert vrw.identifiable and vrw.value == pytest.approx(21.9, rel=0.1)
    delay = got["aids.gps.delay_s"]
    assert delay.identifiable and delay.low < 0.338 < delay.high and delay.high < 0.45
    tail = got["innovation_tail"]
    assert tail.identifiable and 0.02 < tail.value < 0.1 and 1.0 < result.sigma_factor < 1.05
    assert not got["bias_tau_s"].identifiable
    assert got["bias_tau_s"].value == got["bias_tau_s"].prior
    assert result.nll_after < result.nll_before
    n, before_1, _ = coverage(result.before[0])
    _, after_1, after_3 = coverage(result.after[0])
    assert n >= 80
    assert before_1 > 0.95  # the receiver's σ: far too wide
    # 58 % of 84: within 2 binomial standard errors (5 %) of 68 %
    assert 0.55 <= after_1 <= 0.81 and after_3 >= 0.95
    body = "\n".join(line for line in filter_toml(result).splitlines() if not line.startswith("#"))
    defaults = score_flight(shared_data / HOP, "ulog", tmp_path, aids=("gps",))
    tuned = score_flight(shared_data / HOP, "ulog", tmp_path, aids=("gps",), filter_toml=body)
    assert not isinstance(defaults, str) and not isinstance(tuned, str)
    assert tuned.filtered_mps < 0.8 * defaults.filtered_mps  # 0.181 -> 0.128 m/s
