"""A bursty ``candump -L`` log of 100 Hz RawIMU replayed: every sample integrated, status ok.

The log is the seed scenario as DroneCAN (RawIMU 100 Hz, Fix2 5 Hz) or
navkf.dbc frames, received in bursts 1–48 ms apart (``bursty.py``: what the
issue's recording on a loaded kernel showed). Receive-time stamps used to
cost two thirds of the estimates (686 of 2001 here: the filter stepped once
per burst); the receive clock (``navkf.drivers.dejitter``) gives the samples
their rhythm back. Bounds: at least 95 % of the samples give an estimate, at
most one each; the estimates span the sensor's time at its rate (± 5 %);
the run ends ``ok``; and the receive-time solution stays within a few mm of
the one on the sensor's own stamps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from navkf.core.samples import AccelSample, Estimate
from navkf.core.topics import ESTIMATE_TOPIC
from navkf.logs import LogReader
from tests.conftest import run_navkf
from tests.drivers.can.bursty import bursty_frames, sensor_samples, write_candump

DURATION_S = 20.0
SENSOR_STAMP = {"dronecan": "timestamp", "dbc": "TIMESTAMP"}


def replay(tmp: Path, log: Path, protocol: str, stamp_signal: str) -> list[Estimate]:
    config = tmp / f"{protocol}-{stamp_signal or 'rx'}.toml"
    config.write_text(
        f'[sources.imu]\ndriver = "can"\nprotocol = "{protocol}"\nstamp_signal = "{stamp_signal}"\n'
    )
    out = tmp / f"{config.stem}.mcap"
    done = run_navkf("replay", log, "--config", config, "-o", out, timeout_s=120)
    assert done.returncode == 0, done.stderr
    with LogReader(out) as reader:
        return [s for _, s in reader.iter_samples([ESTIMATE_TOPIC]) if isinstance(s, Estimate)]


@pytest.mark.parametrize("protocol", ["dronecan", "dbc"])
def test_bursty_log_gives_an_estimate_per_sample_on_either_stamp(
    protocol: str, tmp_path: Path
) -> None:
    samples = sensor_samples(DURATION_S)
    n_accel = sum(isinstance(s, AccelSample) for s in samples)
    frames = bursty_frames(protocol, samples)
    gaps_ms = np.diff([f.timestamp for f in frames]) * 1e3
    assert gaps_ms.max() > 40 and np.median(gaps_ms) < 1  # the log really is bursty
    log = write_candump(tmp_path / f"{protocol}.log", frames)
    runs = {stamp: replay(tmp_path, log, protocol, stamp) for stamp in ("", SENSOR_STAMP[protocol])}
    for stamp, estimates in runs.items():  # `pytest -s` shows the counts
        print(f"{protocol} stamp_signal={stamp!r}: {len(estimates)} estimates of {n_accel}")
    for stamp, estimates in runs.items():
        assert 0.95 * n_accel <= len(estimates) <= n_accel, (stamp, len(estimates), n_accel)
        span_s = (estimates[-1].stamp_ns - estimates[0].stamp_ns) / 1e9
        assert 0.95 * 100 <= (len(estimates) - 1) / span_s <= 1.05 * 100, stamp
        assert estimates[-1].status == "ok", stamp
        assert sum(e.status == "ok" for e in estimates) >= 0.95 * len(estimates)
    # the same trajectory: final position and velocity close on both clocks
    rx, own = runs[""][-1], runs[SENSOR_STAMP[protocol]][-1]
    assert abs(rx.position_m - own.position_m) < 3 * rx.position_std_m
    assert abs(rx.velocity_mps - own.velocity_mps) < 3 * rx.velocity_std_mps
