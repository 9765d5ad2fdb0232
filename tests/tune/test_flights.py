"""`navkf tune` on flights nobody here wrote (``../shared/data``).

Pinned (docs/tune.md's tables). The PX4 hop with GNSS altitude alone: the receiver's
``epv`` ~80x too wide, the vibration of flight as VRW, the GNSS 0.34 s late, near-Gaussian
innovations (~20 degrees of freedom), the held-out 1σ coverage within sampling error of
68 % after the fit (100 % before: σ far too wide), and the tuned ``[filter]`` closer to the
held-out GNSS Doppler than the defaults. With GNSS altitude + baro (a flight log's default
aids, bench_flights'), each flight tuned on itself: the held-out aids 60-76 % within 1σ,
and against the GNSS Doppler (which tune never sees) a better velocity with an honest σ.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from navkf.report.flights import score_flight
from navkf.tune.fit import tune
from navkf.tune.output import coverage, filter_toml
from navkf.util.batch import Batch

HOP = "pyulog_sample_px4_events.ulg"

# flight -> (importer, gps std_scale, baro std_scale, held-out fixes, 1σ share, vz RMS
# default, tuned (m/s), Doppler within 1σ / 3σ tuned), GNSS altitude + baro
PINNED_BOTH = {
    HOP: ("ulog", 0.01136, 0.01631, 208, 0.65, 0.172, 0.114, 0.84, 0.98),
    "arducopter344_flight.bin": ("dataflash", 0.0124, 0.0775, 450, 0.68, 0.233, 0.199, 0.79, 0.99),
}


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


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PINNED_BOTH))
def test_gnss_altitude_and_baro_tune_to_an_honest_sigma_on_the_held_out_doppler(
    shared_data: Path, tmp_path: Path, name: str
) -> None:
    driver, gps_scale, baro_scale, fixes, within_1, vz_default, vz_tuned, dop_1, dop_3 = (
        PINNED_BOTH[name]
    )
    config = tmp_path / "flight.toml"
    config.write_text(f'[sources.flight]\ndriver = "{driver}"\naid = ["gps", "baro"]\n')
    with Batch(1) as batch:
        result = tune([(str(shared_data / name), str(config))], {}, batch)
    got = {f.param.key: f for f in result.fitted}
    for key, value in (("aids.gps.std_scale", gps_scale), ("aids.baro.std_scale", baro_scale)):
        assert got[key].identifiable and got[key].value == pytest.approx(value, rel=0.05), key
        assert got[key].low < got[key].value < got[key].high
    n, before_1, _ = coverage(result.before[0])
    held_n, after_1, after_3 = coverage(result.after[0])
    assert held_n == n == pytest.approx(fixes, abs=2)  # both aid kinds, every fifth fix
    assert before_1 > 0.95  # the receivers' σ: far too wide
    assert after_1 == pytest.approx(within_1, abs=0.03) and 0.60 <= after_1 <= 0.76
    assert after_3 >= 0.97
    body = "\n".join(line for line in filter_toml(result).splitlines() if not line.startswith("#"))
    aids = ("gps", "baro")
    defaults = score_flight(shared_data / name, driver, tmp_path, aids=aids)
    tuned = score_flight(shared_data / name, driver, tmp_path, aids=aids, filter_toml=body)
    assert not isinstance(defaults, str) and not isinstance(tuned, str)
    assert defaults.filtered_mps == pytest.approx(vz_default, rel=0.05)
    assert tuned.filtered_mps == pytest.approx(vz_tuned, rel=0.05)
    assert tuned.filtered_mps < 0.9 * defaults.filtered_mps
    assert tuned.filtered_mps < 0.8 * tuned.ekf_mps  # the EKF fuses the Doppler; navkf does not
    assert tuned.within_1 == pytest.approx(dop_1, abs=0.03)
    assert tuned.within_3 == pytest.approx(dop_3, abs=0.02) and tuned.within_3 >= 0.95
