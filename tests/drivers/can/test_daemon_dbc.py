"""`navkf sim --to can:slcan:A` → pty relay → `navkf run` (slcan B) → Zenoh, all real processes.

The emulator sends the seed scenario (seed 3, 15 s, real time) as navkf.dbc
frames; the daemon decodes them with the sensor TIMESTAMP as stamp. What a
subscriber in this process receives must be (1) every estimate, equal to
what the same samples through the same codec and pipeline give in-process,
(2) equal to `navkf replay --verify` of the daemon's own log, and (3) at the
DARE level against the emulator's truth (regenerated from the seed).
"""

from __future__ import annotations

import itertools
import subprocess
from pathlib import Path

import numpy as np
import pytest

from navkf.core.samples import Estimate, Truth
from navkf.logs import LogReader
from navkf.replay.verify import first_mismatch
from tests.drivers.can.live import (
    CanRun,
    dare_position_std_m,
    navkf_cmd,
    reference_estimates,
    run_can_daemon,
    scenario,
)
from tests.drivers.can.ptyrelay import PtyRelay

SEED = 3
DURATION_S = 15.0
N_STEPS = round(DURATION_S * 100) + 1

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dbc_run(tmp_path_factory: pytest.TempPathFactory) -> CanRun:
    tmp = tmp_path_factory.mktemp("can_dbc")
    with PtyRelay() as relay:
        return run_can_daemon(
            tmp,
            relay,
            source={"stamp_signal": "TIMESTAMP"},
            sim_args=["--seed", str(SEED)],
            duration_s=DURATION_S,
        )


def test_emulator_and_daemon_exit_cleanly(dbc_run: CanRun) -> None:
    assert dbc_run.sim_rc == 0, dbc_run.sim_stderr
    assert f"{N_STEPS} accel frames, 16 position frames" in dbc_run.sim_stdout
    assert dbc_run.daemon_rc == 0, dbc_run.daemon_stderr
    assert "Traceback" not in dbc_run.daemon_stderr + dbc_run.sim_stderr
    assert dbc_run.relay.get("dropped", 0) == 0


def test_every_frame_decoded_and_counted_in_status(dbc_run: CanRun) -> None:
    last = dbc_run.statuses[-1]  # the shutdown status, after the final bus drain
    can = last.sources["can"]
    assert can["driver"] == "can" and can["stamp_source"] == "TIMESTAMP"
    assert can["received"] == N_STEPS + 16 == can["decoded"]
    assert can["messages.NAVKF_ACCEL"] == N_STEPS and can["messages.NAVKF_POSITION"] == 16
    assert can.get("rejected", 0) == 0 and can.get("lost_frames", 0) == 0
    assert can["bus_state"] == "closed"  # shut down with the daemon
    assert last.counters["inputs"] == N_STEPS + 16


def test_subscriber_gets_every_estimate_equal_to_the_in_process_chain(dbc_run: CanRun) -> None:
    got = dbc_run.estimates
    assert dbc_run.missed == 0
    assert [e.seq for e in got] == list(range(1, len(got) + 1))  # the pipeline counts from 1
    assert len(got) == N_STEPS
    stamps = [e.stamp_ns for e in got]
    assert stamps[0] == 0 and {b - a for a, b in itertools.pairwise(stamps)} == {10_000_000}
    expected = reference_estimates(dbc_run.config, scenario(SEED, DURATION_S))
    # bit for bit (NaN = NaN: the σ before the first aid): frames, slcan, driver, daemon add nothing
    mismatch = first_mismatch(expected, got)
    assert mismatch is None, mismatch.describe()


def test_navkf_replay_verify_reproduces_the_daemon_log(dbc_run: CanRun) -> None:
    done = subprocess.run(
        navkf_cmd("replay", "--verify", "--max", str(dbc_run.log_path)),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"all {N_STEPS} recorded estimates reproduced" in done.stdout
    with LogReader(dbc_run.log_path) as reader:
        logged = [s for _, s in reader.iter_samples() if isinstance(s, Estimate)]
    mismatch = first_mismatch(logged, dbc_run.estimates)  # subscribers saw exactly what was logged
    assert mismatch is None, mismatch.describe()


def test_accuracy_against_the_emulator_truth_is_at_the_dare_level(dbc_run: CanRun) -> None:
    truth = {s.stamp_ns: s for s in scenario(SEED, DURATION_S) if isinstance(s, Truth)}
    late = [e for e in dbc_run.estimates if e.stamp_ns >= 10_000_000_000]
    # the filter's σ has converged to the DARE steady state, phase by phase of the 1 s aid
    # period (a lost aid, a mistuned Q or a wrong rate moves it by 15 % or more)
    dare = dare_position_std_m()
    phase = [(e.stamp_ns // 10_000_000) % 100 for e in late]
    rel = np.array([e.position_std_m / dare[j] - 1.0 for e, j in zip(late, phase, strict=True)])
    assert np.max(np.abs(rel)) < 0.03, np.max(np.abs(rel))
    # and the actual error is what that σ claims: RMS error / RMS σ over t >= 5 s
    steady = [e for e in dbc_run.estimates if e.stamp_ns >= 5_000_000_000]
    err = np.array([e.position_m - truth[e.stamp_ns].position_m for e in steady])
    sd = np.array([e.position_std_m for e in steady])
    ratio = float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(sd**2)))
    assert 0.3 < ratio < 2.5, ratio  # ~10 independent aids: a wide band, on both sides
    vel_err = np.array([e.velocity_mps - truth[e.stamp_ns].velocity_mps for e in steady])
    vel_sd = np.array([e.velocity_std_mps for e in steady])
    assert 0.3 < float(np.sqrt(np.mean(vel_err**2)) / np.sqrt(np.mean(vel_sd**2))) < 2.5


def test_config_is_the_one_logged(dbc_run: CanRun, tmp_path: Path) -> None:
    with LogReader(dbc_run.log_path) as reader:
        config_toml = reader.metadata["navkf.service"]["config_toml"]
    assert 'stamp_signal = "TIMESTAMP"' in config_toml
    assert 'interface = "slcan"' in config_toml
