"""The kernel's slcan line discipline against navkf's user-space slcan.

The way a CANable (slcan firmware) is used: ``slcand`` (can-utils) attaches
the kernel's ``slcan`` line discipline to a serial device and makes it a
SocketCAN interface, ``slcan0``. Here the serial device is one end of a pty
pair joined back to back (``ptyrelay.py``); on the other end ``navkf sim
--to can:slcan:PTY`` (python-can's user-space slcan, ASCII) plays the
adapter's far side. ``navkf run`` on ``socketcan``/``slcan0`` estimates
exactly what an in-process pipeline does on the same samples, and
``candump -L slcan0`` sees every frame.
"""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest

from navkf.core.samples import PositionFix
from navkf.replay.verify import first_mismatch
from tests.drivers.can.live import reference_estimates, run_can_daemon, scenario
from tests.drivers.can.ptyrelay import PtyRelay
from tests.drivers.can.socketcan.kernel import (
    candump,
    logged_estimates,
    read_candump,
    sh,
    wait_for,
)

SEED, DURATION_S = 4, 4.0
IFACE = "slcan0"


@pytest.mark.slow
def test_kernel_slcan_interface_fed_by_user_space_slcan(tmp_path: Path) -> None:
    with PtyRelay() as relay:
        slcand = subprocess.Popen(
            ["slcand", "-o", "-c", "-s8", "-F", relay.a, IFACE],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        try:
            wait_for(f"{IFACE} created", lambda: Path(f"/sys/class/net/{IFACE}").exists())
            sh("ip", "link", "set", "up", IFACE)
            with candump(IFACE, tmp_path / "slcan.log") as dump:
                run = run_can_daemon(
                    tmp_path,
                    None,
                    source={"stamp_signal": "TIMESTAMP"},
                    sim_args=["--seed", str(SEED)],
                    duration_s=DURATION_S,
                    interface="socketcan",
                    channel=IFACE,
                    sim_to=f"can:slcan:{relay.b}?sleep_after_open=0",
                )
        finally:
            slcand.send_signal(signal.SIGTERM)
            try:
                slcand.wait(timeout=10)
            except subprocess.TimeoutExpired:
                slcand.kill()
                slcand.wait(timeout=10)
        relayed = dict(relay.counters)
    assert not Path(f"/sys/class/net/{IFACE}").exists()  # slcand took it away on exit
    assert run.sim_rc == 0 and run.daemon_rc == 0, run.sim_stderr + run.daemon_stderr
    samples = scenario(SEED, DURATION_S)
    n = round(DURATION_S * 100) + 1 + sum(isinstance(s, PositionFix) for s in samples)
    stats = run.statuses[-1].sources["can"]
    assert stats["decoded"] == n and stats.get("rejected", 0) == 0, stats
    assert len(read_candump(dump)) == n
    # ASCII on the wire: "t120" + 8 data bytes as hex + "\r" = 21 bytes a frame at least
    assert relayed["b_to_a"] >= 21 * n
    # the daemon's log (a subscriber on a busy UML may miss one), and most reached Zenoh
    mismatch = first_mismatch(
        reference_estimates(run.config, samples), logged_estimates(run.log_path)
    )
    assert mismatch is None, mismatch.describe()
    assert len(run.estimates) >= 0.9 * (n - 4)
