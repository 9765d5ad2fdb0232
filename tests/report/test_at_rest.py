"""A vehicle at rest stays at rest (issue 23.5): the 6.5 s PX4 log, accelerometer 0.18 m/s² off.

Before zero-velocity updates the velocity ramped to -1.2 m/s with status ``ok`` (NIS 0.01,
GNSS σ ≈ 6 m). Now the filter sees the vehicle at rest, fuses zero velocity, learns the
accelerometer's offset as bias, and its velocity error against the log's own GNSS Doppler
stays within 3σ whenever the status says ``ok``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navkf.core.pipeline import Pipeline
from navkf.core.samples import Estimate
from navkf.core.topics import INPUT_TOPICS
from navkf.logs.source import LogSource
from navkf.replay.imports import convert_log
from navkf.report.flights import doppler_std
from navkf.report.reference import DOPPLER, at_stamps, read_references


def test_the_px4_log_at_rest_is_held_at_rest(shared_data: Path, tmp_path: Path) -> None:
    conv = tmp_path / "small.mcap"
    config = tmp_path / "c.toml"
    config.write_text('[sources.log]\ndriver = "ulog"\naid = ["gps", "baro"]\n')  # Doppler out
    convert_log(shared_data / "pyulog_sample_log_small.ulg", conv, config_path=config)
    pipeline = Pipeline()
    estimates: list[Estimate] = []
    with LogSource(conv) as log:
        for _, _, _, sample in log.records(INPUT_TOPICS):
            est = pipeline.feed(sample)  # type: ignore[arg-type]
            if est is not None:
                estimates.append(est)
    counters = pipeline.counters
    assert 4 <= counters["zero_velocity_updates"] <= 13  # every 0.5 s once at rest (6.5 s)
    events = pipeline.status(estimates[-1].stamp_ns).events
    assert any("at rest: zero-velocity updates" in e for e in events)
    # the offset the accelerometer has (≈ -0.18 m/s² along up) is learnt as bias
    assert -0.25 < estimates[-1].accel_bias_mps2 < -0.1
    doppler = next(r for r in read_references(conv) if r.label == DOPPLER)
    t = np.array([e.stamp_ns for e in estimates], dtype=np.int64)
    v = np.array([e.velocity_mps for e in estimates])
    sv = np.array([e.velocity_std_mps for e in estimates])
    ok = np.array([e.status == "ok" for e in estimates])
    err = at_stamps(t, v, doppler.stamp_ns) - doppler.velocity_mps
    # the Doppler is no truth: its receiver's own σ counts beside navkf's
    dop_t, dop_std = doppler_std(conv)
    sigma = np.hypot(
        at_stamps(t, sv, doppler.stamp_ns), at_stamps(dop_t, dop_std, doppler.stamp_ns)
    )
    status_ok = at_stamps(t, ok.astype(float), doppler.stamp_ns) == 1.0
    scored = np.isfinite(err) & status_ok
    assert scored.sum() >= 10
    assert np.all(np.abs(err[scored]) <= 3 * sigma[scored])
    assert np.max(np.abs(v[ok])) < 0.5 and abs(v[-1]) < 0.1  # was -1.2 m/s at the end
