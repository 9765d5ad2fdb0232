"""A live ``navkf run`` log replays to the same numbers (the point of log-time order).

The daemon runs as a real subprocess with the ``mcap`` driver as its source
(paced at 20x), a real Zenoh session on a free loopback port (navkf's default
Zenoh config: no multicast scouting) and its MCAP log; ``navkf replay --verify``
then recomputes every estimate from the inputs the daemon logged, with the
filter configuration the daemon recorded in the log's metadata.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from navkf.logs import LogReader
from tests.conftest import free_port
from tests.replay.conftest import SimLog


def test_live_run_log_verifies_identical(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(10.0, seed=12)
    log_dir = tmp_path / "live"
    config = tmp_path / "live.toml"
    config.write_text(
        f'[sources.log]\ndriver = "mcap"\npath = "{source}"\nspeed = 20.0\n\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n\n'
        f'[log]\ndir = "{log_dir}"\n',
        encoding="utf-8",
    )
    run = subprocess.run(
        [sys.executable, "-m", "navkf", "run", "--config", str(config), "--duration", "30"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "every source has ended" in run.stderr
    (live,) = log_dir.glob("*.mcap")
    with LogReader(live) as reader:
        assert "navkf.service" in reader.metadata
        log_times = [t for _, t, _ in reader.iter_raw(["/navkf/accel"])]
        stamps = [s.stamp_ns for _, s in reader.iter_samples(["/navkf/accel"])]
    assert len(stamps) == 1001
    assert log_times[0] > 10**18  # wall-clock receive times, not the stamps of the sim log
    verify = subprocess.run(
        [sys.executable, "-m", "navkf", "replay", "--verify", str(live)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert "identical: all 1001 recorded estimates reproduced" in verify.stdout
    assert "navkf.service" in verify.stdout  # the daemon's own filter config was used
