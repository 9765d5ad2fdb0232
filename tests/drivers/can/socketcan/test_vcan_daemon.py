"""The daemon on SocketCAN ``vcan0``, candump (can-utils) watching the bus.

``navkf sim --to can:socketcan:vcan0`` (navkf.dbc frames, real time) →
``navkf run`` on ``vcan0`` → a Zenoh subscriber, while ``candump -L vcan0``
records the bus: every sample decoded, no rejection, the estimates equal to
an in-process pipeline on the same samples; candump's record decoded by
cantools alone (not navkf's codec) carries the scenario's values; and
``navkf replay`` of candump's file gives the daemon's estimates again. Runs
in a real kernel CAN stack (see ``conftest.py``).
"""

from __future__ import annotations

from pathlib import Path

import cantools
import pytest

from navkf.core.samples import AccelSample, Estimate, PositionFix
from navkf.core.topics import ESTIMATE_TOPIC
from navkf.drivers.can.dbc_codec import NAVKF_DBC
from navkf.logs import LogReader
from navkf.replay.verify import first_mismatch
from tests.conftest import run_navkf
from tests.drivers.can.live import reference_estimates, run_can_daemon, scenario
from tests.drivers.can.socketcan.kernel import candump, logged_estimates, read_candump

CHANNEL = "vcan0"
SEED, DURATION_S = 3, 5.0
DBC_PATH = Path(__file__).parents[4] / "src/navkf/drivers/can" / NAVKF_DBC


@pytest.mark.slow
def test_daemon_on_vcan0_estimates_what_the_emulator_sent(tmp_path: Path) -> None:
    with candump(CHANNEL, tmp_path / "bus.log") as dump:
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
    samples = scenario(SEED, DURATION_S)
    n_aid = sum(isinstance(s, PositionFix) for s in samples)
    can_stats = run.statuses[-1].sources["can"]
    assert can_stats["decoded"] == n + n_aid and can_stats.get("rejected", 0) == 0
    assert can_stats["stamp_source"] == "TIMESTAMP"
    want = reference_estimates(run.config, samples)
    # the daemon's log (a subscriber on a busy UML may miss one), and most reached Zenoh
    mismatch = first_mismatch(want, logged_estimates(run.log_path))
    assert mismatch is None, mismatch.describe()
    assert len(run.estimates) >= 0.9 * len(want)

    # candump's view of the same bus, decoded with cantools and the DBC only
    frames = read_candump(dump)
    assert len(frames) == n + n_aid
    assert {f.channel for f in frames} == {CHANNEL}
    db = cantools.database.load_file(DBC_PATH)
    accel = [
        db.decode_message(f.arbitration_id, f.data)["ACCEL_X"]
        for f in frames
        if f.arbitration_id == db.get_message_by_name("NAVKF_ACCEL").frame_id
    ]
    sent = [s.accel_mps2 for s in samples if isinstance(s, AccelSample)]
    assert len(accel) == len(sent) == n
    assert max(abs(a - s) for a, s in zip(accel, sent, strict=True)) <= 0.0005 + 1e-9

    # navkf replay of candump's file: the daemon's estimates again
    out = tmp_path / "replay.mcap"
    done = run_navkf("replay", dump, "--config", run.config_path, "-o", out, timeout_s=120)
    assert done.returncode == 0, done.stderr
    with LogReader(out) as reader:
        replayed = [s for _, s in reader.iter_samples([ESTIMATE_TOPIC]) if isinstance(s, Estimate)]
    mismatch = first_mismatch(want, replayed)
    assert mismatch is None, mismatch.describe()
