"""A DroneCAN node played by can-utils onto ``vcan0``: the daemon, candump, replay.

``canplayer`` (can-utils) sends a DroneCAN node's traffic (RawIMU, Fix2 5 Hz:
the seed scenario encoded by the ``dronecan`` package's transfers) in real
time onto ``vcan0`` while ``cangen`` adds random standard-ID frames and
``candump -L`` records the bus. RawIMU runs at 25 Hz (7 frames each: 175
frames/s): inside User-Mode Linux the daemon sustains a few hundred frames/s
(README, ``benchmarks/bench_socketcan_uml.py``), and a 100 Hz node's 700
would measure that limit, not the decoding. ``navkf run`` on
``vcan0`` (receive-time stamps, the default) decodes every transfer, ignores
every cangen frame, integrates every sample and ends ``ok``; candump's file
replayed by ``navkf replay`` gives ≥ 95 % as many estimates as samples,
status ``ok``, on either stamp choice (receive time and the node's own).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import can
import pytest

from navkf.core.samples import AccelSample, Estimate
from navkf.core.topics import ESTIMATE_TOPIC
from navkf.logs import LogReader
from tests.conftest import run_navkf
from tests.drivers.can.bursty import sensor_samples
from tests.drivers.can.live import run_can_daemon
from tests.drivers.can.socketcan.kernel import candump, encode, read_candump

CHANNEL = "vcan0"
DURATION_S = 8.0
RATE_HZ = 25.0
NOISE = 200  # cangen frames, 25 /s


def node_log(path: Path, duration_s: float) -> tuple[Path, int, int]:
    """A candump file of the node's frames at its sample times; (path, #frames, #accel)."""
    samples = sensor_samples(duration_s, rate_hz=RATE_HZ)
    frames = encode("dronecan", samples)
    writer = can.CanutilsLogWriter(path, channel=CHANNEL)
    previous, j = -1, 0
    for stamp_ns, frame in frames:
        j = j + 1 if stamp_ns == previous else 0  # the frames of one stamp 0.1 ms apart
        previous = stamp_ns
        frame.timestamp = (stamp_ns + j * 100_000) / 1e9
        writer.on_message_received(frame)
    writer.stop()
    return path, len(frames), sum(isinstance(s, AccelSample) for s in samples)


def replay(tmp: Path, log: Path, stamp_signal: str) -> list[Estimate]:
    config = tmp / f"replay-{stamp_signal or 'rx'}.toml"
    config.write_text(
        f'[sources.imu]\ndriver = "can"\nprotocol = "dronecan"\nstamp_signal = "{stamp_signal}"\n'
    )
    out = tmp / f"{config.stem}.mcap"
    done = run_navkf("replay", log, "--config", config, "-o", out, timeout_s=120)
    assert done.returncode == 0, done.stderr
    with LogReader(out) as reader:
        return [s for _, s in reader.iter_samples([ESTIMATE_TOPIC]) if isinstance(s, Estimate)]


@pytest.mark.slow
def test_dronecan_node_by_canplayer_with_cangen_noise(tmp_path: Path) -> None:
    log, n_frames, n_accel = node_log(tmp_path / "node.log", DURATION_S)
    n_aid = round(DURATION_S * 5) + 1

    def feed() -> None:
        noise = subprocess.Popen(
            ["cangen", CHANNEL, "-g", "40", "-n", str(NOISE), "-L", "8"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        try:
            subprocess.run(
                ["canplayer", "-I", str(log), f"{CHANNEL}={CHANNEL}"],
                check=True,
                timeout=DURATION_S + 60,
                capture_output=True,
            )
            assert noise.wait(timeout=30) == 0, noise.stderr
        finally:
            if noise.poll() is None:
                noise.kill()
                noise.wait(timeout=10)

    with candump(CHANNEL, tmp_path / "bus.log") as dump:
        run = run_can_daemon(
            tmp_path,
            None,
            source={"protocol": "dronecan"},
            sim_args=[],
            duration_s=DURATION_S,
            interface="socketcan",
            channel=CHANNEL,
            feed=feed,
        )
    assert run.daemon_rc == 0, run.daemon_stderr
    stats = run.statuses[-1].sources["can"]
    assert stats["stamp_source"] == "receive_time"
    assert stats["messages.RawIMU"] == n_accel and stats["messages.Fix2"] == n_aid
    assert stats["decoded"] == n_accel + n_aid
    assert stats["ignored.standard_id"] == NOISE and stats.get("rejected", 0) == 0
    assert stats.get("lost_transfers", 0) == 0
    # the daemon's own count (the subscriber here may miss some on a busy UML)
    estimated = run.statuses[-1].counters["estimates"]
    assert 0.95 * n_accel <= estimated <= n_accel, (estimated, n_accel)
    assert len(run.estimates) >= 0.5 * n_accel
    assert run.estimates[-1].status == "ok"
    assert run.statuses[-1].counters["accel_dropouts"] == 0

    recorded = read_candump(dump)
    assert len(recorded) == n_frames + NOISE
    for stamp in ("", "timestamp"):
        estimates = replay(tmp_path, dump, stamp)
        assert 0.95 * n_accel <= len(estimates) <= n_accel, (stamp, len(estimates), n_accel)
        assert estimates[-1].status == "ok", stamp
