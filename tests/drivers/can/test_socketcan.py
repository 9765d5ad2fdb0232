"""The same daemon test on SocketCAN ``vcan0``, where the kernel has it.

Runs where ``vcan0`` exists or can be created (``ip link add dev vcan0 type
vcan && ip link set up vcan0``, root and the ``vcan`` module); skips, saying
why, elsewhere. The development machine of this project has no AF_CAN, so it
has never run there: the slcan tests (pty pair) are what ran.
"""

from __future__ import annotations

import contextlib
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from navkf.replay.verify import first_mismatch
from tests.drivers.can.live import reference_estimates, run_can_daemon, scenario

CHANNEL = "vcan0"
SEED, DURATION_S = 3, 5.0


def _vcan_problem() -> str | None:
    """Why vcan0 cannot be used here (None: it can)."""
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None:
        return "this Python has no socket.AF_CAN"
    try:
        with socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW):
            pass
    except OSError as exc:
        return f"the kernel has no SocketCAN (AF_CAN socket: {exc.strerror})"
    if not Path(f"/sys/class/net/{CHANNEL}").exists():
        ip = shutil.which("ip")
        if ip is None:
            return f"{CHANNEL} does not exist and there is no `ip` to create it"
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            subprocess.run(
                [ip, "link", "add", "dev", CHANNEL, "type", "vcan"],
                timeout=10,
                check=True,
                capture_output=True,
            )
        if not Path(f"/sys/class/net/{CHANNEL}").exists():
            return (
                f"{CHANNEL} does not exist and cannot be created (root and the vcan module needed)"
            )
    subprocess.run(
        ["ip", "link", "set", "up", CHANNEL], timeout=10, check=False, capture_output=True
    )
    operstate = Path(f"/sys/class/net/{CHANNEL}/operstate").read_text().strip()
    if operstate not in ("up", "unknown"):
        return f"{CHANNEL} is {operstate} and cannot be set up"
    return None


@pytest.mark.slow
def test_daemon_on_vcan0_estimates_what_the_emulator_sent(tmp_path: Path) -> None:
    problem = _vcan_problem()
    if problem is not None:
        pytest.skip(f"socketcan/vcan0 not available: {problem}")
    run = run_can_daemon(
        tmp_path,
        None,
        source={"stamp_signal": "TIMESTAMP"},
        sim_args=["--seed", str(SEED)],
        duration_s=DURATION_S,
        interface="socketcan",
        channel=CHANNEL,
    )
    assert run.sim_rc == 0 and run.daemon_rc == 0, run.sim_stderr + run.daemon_stderr
    n = round(DURATION_S * 100) + 1
    can_stats = run.statuses[-1].sources["can"]
    assert can_stats["decoded"] == n + 6 and can_stats.get("rejected", 0) == 0
    mismatch = first_mismatch(
        reference_estimates(run.config, scenario(SEED, DURATION_S)), run.estimates
    )
    assert mismatch is None, mismatch.describe()
