"""A vxcan pair across two network namespaces: the sensor's and the vehicle's.

``vxcan`` is a CAN tunnel between namespaces (what a container's CAN link
is). ``navkf sim --to can:socketcan:vxcan-s`` runs in namespace
``nksensor``, ``navkf run`` on ``vxcan-v`` in ``nkvehicle`` (its Zenoh on
that namespace's loopback); neither end exists in the root namespace. The
daemon's MCAP log holds exactly what an in-process pipeline estimates on the
same samples.
"""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest

from navkf.config.service import load_config
from navkf.core.samples import Estimate, PositionFix, Status
from navkf.core.topics import ESTIMATE_TOPIC, STATUS_TOPIC
from navkf.logs import LogReader
from navkf.replay.verify import first_mismatch
from tests.conftest import daemon_env, free_port, navkf_argv
from tests.drivers.can.live import reference_estimates, scenario, write_config
from tests.drivers.can.socketcan.kernel import netns, sh, wait_for

SEED, DURATION_S = 5, 4.0
SENSOR, VEHICLE = "nksensor", "nkvehicle"


@pytest.mark.slow
def test_vxcan_pair_between_sensor_and_vehicle_namespaces(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    config = write_config(
        tmp_path / "vehicle.toml",
        channel="vxcan-v",
        port=free_port(),
        log_dir=logs,
        source={"stamp_signal": "TIMESTAMP"},
        interface="socketcan",
    )
    with netns(SENSOR, VEHICLE):
        sh("ip", "link", "add", "vxcan-s", "type", "vxcan", "peer", "name", "vxcan-v")
        sh("ip", "link", "set", "vxcan-s", "netns", SENSOR)
        sh("ip", "link", "set", "vxcan-v", "netns", VEHICLE)
        sh("ip", "-n", SENSOR, "link", "set", "vxcan-s", "up")
        sh("ip", "-n", VEHICLE, "link", "set", "vxcan-v", "up")
        # neither end is in the root namespace
        assert sh("ip", "link", "show", "vxcan-v", check=False) == ""
        err = open(tmp_path / "daemon.err", "wb")  # noqa: SIM115 - closed below
        daemon = subprocess.Popen(
            ["ip", "netns", "exec", VEHICLE, *navkf_argv("run", "--config", config)],
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=daemon_env(),
        )
        try:
            wait_for("the daemon's log", lambda: any(logs.glob("*.mcap")), timeout_s=60)
            time.sleep(2.0)  # log open, then the loop and the bus
            sim = subprocess.run(
                [
                    "ip",
                    "netns",
                    "exec",
                    SENSOR,
                    *navkf_argv(
                        "sim",
                        "--to",
                        "can:socketcan:vxcan-s",
                        "--duration",
                        f"{DURATION_S:g}",
                        "--seed",
                        str(SEED),
                    ),
                ],
                capture_output=True,
                text=True,
                timeout=DURATION_S + 90,
                env=daemon_env(),
            )
            assert sim.returncode == 0, sim.stderr
            time.sleep(2.0)  # the last frames through the daemon
            daemon.send_signal(signal.SIGTERM)
            assert daemon.wait(timeout=60) == 0
        finally:
            if daemon.poll() is None:
                daemon.kill()
                daemon.wait(timeout=10)
            err.close()
    (mcap,) = logs.glob("*.mcap")
    with LogReader(mcap) as reader:
        items = [s for _, s in reader.iter_samples([ESTIMATE_TOPIC, STATUS_TOPIC])]
    estimates = [s for s in items if isinstance(s, Estimate)]
    status = [s for s in items if isinstance(s, Status)][-1]
    samples = scenario(SEED, DURATION_S)
    n = round(DURATION_S * 100) + 1 + sum(isinstance(s, PositionFix) for s in samples)
    assert status.sources["can"]["decoded"] == n and status.sources["can"].get("rejected", 0) == 0
    mismatch = first_mismatch(reference_estimates(load_config(config), samples), estimates)
    assert mismatch is None, mismatch.describe()
