"""navkf on real flights (``../shared/data``), scored against each log's GNSS Doppler held out.

The figures are pinned (5 %: a change in any of them is a visible failure) beside the
goals they meet: the autopilot's own EKF on the same window is the peer, and the EKF fuses
the very Doppler it is scored against while navkf does not. ``benchmarks/bench_flights.py``
prints the same table (the README's).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from navkf.report.flights import FlightScore, score_flight

# flight -> (importer, filtered, smoothed, EKF, 1σ share, 3σ share), measured with defaults
PINNED = {
    "pyulog_sample_px4_events.ulg": ("ulog", 0.172, 0.098, 0.191, 0.62, 0.92),
    "arducopter344_flight.bin": ("dataflash", 0.233, 0.145, 0.266, 0.64, 0.97),
    "px4_fmuv3_lowrate_accel.ulg": ("ulog", 0.312, 0.208, 0.154, 0.86, 1.00),
    "pyulog_sample_log_small.ulg": ("ulog", 0.084, 0.096, 0.126, 0.71, 1.00),
}
DECIMATED = "px4_fmuv3_lowrate_accel.ulg"


def _score(shared_data: Path, tmp_path: Path, name: str, **kwargs: object) -> FlightScore:
    got = score_flight(shared_data / name, PINNED[name][0], tmp_path, **kwargs)  # type: ignore[arg-type]
    assert isinstance(got, FlightScore), got
    return got


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PINNED))
def test_real_flight_against_the_held_out_doppler_and_the_autopilot(
    shared_data: Path, tmp_path: Path, name: str
) -> None:
    _, filtered, smoothed, ekf, within_1, within_3 = PINNED[name]
    got = _score(shared_data, tmp_path, name)
    assert got.filtered_mps == pytest.approx(filtered, rel=0.05)
    assert got.smoothed_mps == pytest.approx(smoothed, rel=0.05)
    assert got.ekf_mps == pytest.approx(ekf, rel=0.05)  # the peer, on the same window
    assert got.within_1 == pytest.approx(within_1, abs=0.03)
    assert got.within_3 == pytest.approx(within_3, abs=0.02)
    # σ neither confident nor useless: 1σ about the Gaussian 68 %, 3σ at least 90 % (real
    # errors have heavier tails than a Gaussian's 99.7 %); beside the EKF but decimated
    assert 0.55 <= got.within_1 <= 0.90 and got.within_3 >= 0.90
    if name == DECIMATED:
        # 8.6 Hz samples of 3.2 ms each: still better than assuming the vehicle still
        assert got.filtered_mps < 0.7 * got.zero_mps
    else:
        assert got.filtered_mps <= 1.3 * got.ekf_mps
        assert got.smoothed_mps <= 1.0 * got.ekf_mps


@pytest.mark.slow
def test_the_doppler_fused_on_every_other_sample_beats_the_ekf_on_the_others(
    shared_data: Path, tmp_path: Path
) -> None:
    got = _score(shared_data, tmp_path, "arducopter344_flight.bin", fuse_doppler=True)
    held_out = _score(shared_data, tmp_path, "arducopter344_flight.bin")
    assert got.filtered_mps == pytest.approx(0.165, rel=0.05)
    # held out, navkf is 0.88x the EKF (since zero-velocity updates need the aids to agree):
    # fusing the Doppler still takes another quarter off
    assert got.filtered_mps < 0.7 * got.ekf_mps and got.filtered_mps < 0.75 * held_out.filtered_mps
    assert 300 < got.n < 0.6 * held_out.n  # scored on the samples not fused only


@pytest.mark.slow
def test_the_decimated_flight_says_so(shared_data: Path, tmp_path: Path) -> None:
    got = _score(shared_data, tmp_path, DECIMATED, filter_toml="[filter]\nmax_events = 100000")
    (note,) = [e for e in got.events if "accelerometer samples cover" in e]
    # typical of its first samples: a few % of the time, 3-5 ms averages of 100-250 ms
    assert re.search(
        r"cover [1-5]% of the time: each averages [3-5]\.\d ms of a (1\d\d|2[0-5]\d) ms", note
    ), note
