"""DroneCAN end to end: `navkf sim --to can:slcan:A --protocol dronecan` → pty relay →
`navkf run` (slcan B, protocol "dronecan") → a Zenoh subscriber in this process.

The emulator sends the seed scenario (seed 4, 15 s, real time) as RawIMU and
Fix2 multi-frame transfers (7 and 10 frames) from node 42; the daemon
reassembles them and stamps with the messages' own ``timestamp`` fields. The
subscriber's estimates must be (1) every one, equal to the same samples
through the same two codecs and the pipeline in-process, (2) equal to
`navkf replay --verify` of the daemon's log, and (3) at the DARE level
against the emulator's truth, with the float16 quantisation of RawIMU's
acceleration measured (≤ q/2, variance ≈ q²/12) and shown to be within the
filter's model at the default VRW.

Harness shared with the DBC test: ``tests/drivers/can/live.py``.
"""

from __future__ import annotations

import itertools
import math
import subprocess
from typing import Any

import numpy as np
import pytest

from navkf.config.service import ServiceConfig
from navkf.core.pipeline import Pipeline
from navkf.core.samples import AccelSample, Estimate, PositionFix, Truth
from navkf.core.topics import ACCEL_TOPIC
from navkf.drivers.axis import G_MPS2
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.dronecan_codec import effective_vrw_mg_per_rthz, float16_step
from navkf.drivers.can.options import CanOptions, parse_can_options
from navkf.errors import DecodeError
from navkf.estimator import ErrorStateModel
from navkf.estimator.model import AccelErrorModel
from navkf.logs import LogReader
from tests.drivers.can.live import (
    CanRun,
    dare_position_std_m,
    navkf_cmd,
    run_can_daemon,
    scenario,
)
from tests.drivers.can.ptyrelay import PtyRelay
from tests.estimator.test_monte_carlo import riccati_prior

SEED = 4
DURATION_S = 15.0
N_STEPS = round(DURATION_S * 100) + 1
N_AIDS = 16
RAW_IMU_FRAMES, FIX2_FRAMES = 7, 10

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dronecan_run(tmp_path_factory: pytest.TempPathFactory) -> CanRun:
    tmp = tmp_path_factory.mktemp("can_dronecan")
    with PtyRelay() as relay:
        return run_can_daemon(
            tmp,
            relay,
            source={"protocol": "dronecan", "stamp_signal": "timestamp", "node_id": 42},
            sim_args=["--seed", str(SEED), "--protocol", "dronecan"],
            duration_s=DURATION_S,
        )


def reference(config: ServiceConfig, samples: list[Any]) -> tuple[list[Estimate], list[Any]]:
    """Emulator encode → driver decode → pipeline in-process: the estimates and the inputs."""
    (spec,) = config.sources
    sender = make_codec(CanOptions(protocol="dronecan"), "emulator")
    receiver = make_codec(parse_can_options(spec.options, spec.name), spec.name)
    pipeline = Pipeline(config.pipeline)
    estimates: list[Estimate] = []
    inputs: list[Any] = []
    for sample in samples:
        if isinstance(sample, Truth):
            continue
        for frame in sender.encode(sample):
            try:
                decoded = receiver.decode(frame, 0)
            except DecodeError as exc:
                assert exc.reason == "no_timestamp" and sample.stamp_ns == 0
                continue
            for item in decoded:
                inputs.append(item)
                estimate = pipeline.feed(item)
                if estimate is not None:
                    estimates.append(estimate)
    return estimates, inputs


def test_emulator_and_daemon_exit_cleanly(dronecan_run: CanRun) -> None:
    assert dronecan_run.sim_rc == 0, dronecan_run.sim_stderr
    frames = f"{N_STEPS * RAW_IMU_FRAMES} accel frames, {N_AIDS * FIX2_FRAMES} position frames"
    assert frames in dronecan_run.sim_stdout
    assert dronecan_run.daemon_rc == 0, dronecan_run.daemon_stderr
    assert "Traceback" not in dronecan_run.daemon_stderr + dronecan_run.sim_stderr
    assert dronecan_run.relay.get("dropped", 0) == 0


def test_every_transfer_reassembled_and_counted(dronecan_run: CanRun) -> None:
    last = dronecan_run.statuses[-1]
    can = last.sources["can"]
    assert can["driver"] == "can" and can["stamp_source"] == "timestamp"
    assert can["received"] == N_STEPS * RAW_IMU_FRAMES + N_AIDS * FIX2_FRAMES
    assert can["messages.RawIMU"] == N_STEPS and can["messages.Fix2"] == N_AIDS
    # t = 0: timestamp 0 means "no synchronised time" in DroneCAN: those two are refused
    assert can["rejected"] == 2 and can["rejected_by_reason"] == {"no_timestamp": 2}
    assert can["decoded"] == N_STEPS - 1 + N_AIDS - 1
    assert can.get("lost_transfers", 0) == 0 and can.get("discarded_frames", 0) == 0
    assert last.counters["inputs"] == N_STEPS - 1 + N_AIDS - 1


def test_codec_events_reach_the_status(dronecan_run: CanRun) -> None:
    # the level assumption and the float16 quantisation are told once each
    events = [e for s in dronecan_run.statuses for e in s.events]
    assert sum("float16" in e for e in events) == 1, events
    assert sum("taken as level" in e for e in events) == 1, events


def test_subscriber_gets_every_estimate_equal_to_the_in_process_chain(dronecan_run: CanRun) -> None:
    got = dronecan_run.estimates
    assert dronecan_run.missed == 0
    assert [e.seq for e in got] == list(range(1, len(got) + 1))
    assert len(got) == N_STEPS - 1
    stamps = [e.stamp_ns for e in got]
    assert stamps[0] == 10_000_000 and {b - a for a, b in itertools.pairwise(stamps)} == {
        10_000_000
    }
    expected, _ = reference(dronecan_run.config, scenario(SEED, DURATION_S))
    assert list(map(repr, got)) == list(map(repr, expected))  # repr: NaN (no position yet) too


def test_navkf_replay_verify_reproduces_the_daemon_log(dronecan_run: CanRun) -> None:
    done = subprocess.run(
        navkf_cmd("replay", "--verify", "--max", str(dronecan_run.log_path)),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"all {N_STEPS - 1} recorded estimates reproduced" in done.stdout
    with LogReader(dronecan_run.log_path) as reader:
        logged = [s for _, s in reader.iter_samples() if isinstance(s, Estimate)]
    assert list(map(repr, logged)) == list(map(repr, dronecan_run.estimates))


def test_float16_quantisation_as_modelled(dronecan_run: CanRun) -> None:
    """The logged accelerometer inputs against what the emulator was given: rounding of f_z."""
    sent = {
        s.stamp_ns: s.accel_mps2 for s in scenario(SEED, DURATION_S) if isinstance(s, AccelSample)
    }
    with LogReader(dronecan_run.log_path) as reader:
        logged = [s for _, s in reader.iter_samples([ACCEL_TOPIC]) if isinstance(s, AccelSample)]
    assert len(logged) == N_STEPS - 1
    err = np.array([s.accel_mps2 - sent[s.stamp_ns] for s in logged])
    q = np.array([float16_step(sent[s.stamp_ns] + G_MPS2) for s in logged])
    assert set(q.tolist()) <= {2.0**-7, 2.0**-8}  # |f_z| near 1 g: 7.8 (3.9) mm/s² steps
    assert np.all(np.abs(err) <= q / 2 + 1e-6)
    ratio = float(np.mean(err**2) / np.mean(q**2 / 12))
    assert 0.85 < ratio < 1.15, ratio  # uniform rounding noise, variance q²/12
    # as a VRW at 100 Hz: 0.023 mg/√Hz on top of the default 1 mg/√Hz: +0.03 %
    vrw = effective_vrw_mg_per_rthz(1.0, float(np.sqrt(np.mean(q**2))), 100.0)
    assert 1.0001 < vrw < 1.0004


def _dare_prior_std_m(vrw_mg_per_rthz: float) -> float:
    accel = AccelErrorModel(vrw_mps2_per_rthz=vrw_mg_per_rthz * 1e-3 * G_MPS2)
    model = ErrorStateModel(accel=accel)
    phi, qd = model.discrete()
    phi_l, q_l = np.eye(3), np.zeros((3, 3))
    for _ in range(100):
        phi_l, q_l = phi @ phi_l, phi @ q_l @ phi.T + qd
    return math.sqrt(riccati_prior(phi_l, q_l, model.H(), model.R())[0, 0])


def test_accuracy_against_the_emulator_truth_is_at_the_dare_level(dronecan_run: CanRun) -> None:
    truth = {s.stamp_ns: s for s in scenario(SEED, DURATION_S) if isinstance(s, Truth)}
    # the quantisation noise changes the steady state by far less than the band below
    nominal = _dare_prior_std_m(1.0)
    aware = _dare_prior_std_m(effective_vrw_mg_per_rthz(1.0, 2.0**-7, 100.0))
    assert 0.0 < aware / nominal - 1.0 < 1e-3
    late = [e for e in dronecan_run.estimates if e.stamp_ns >= 10_000_000_000]
    dare = dare_position_std_m()
    phase = [(e.stamp_ns // 10_000_000) % 100 for e in late]
    rel = np.array([e.position_std_m / dare[j] - 1.0 for e, j in zip(late, phase, strict=True)])
    assert np.max(np.abs(rel)) < 0.03, np.max(np.abs(rel))
    steady = [e for e in dronecan_run.estimates if e.stamp_ns >= 5_000_000_000]
    err = np.array([e.position_m - truth[e.stamp_ns].position_m for e in steady])
    sd = np.array([e.position_std_m for e in steady])
    ratio = float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(sd**2)))
    assert 0.3 < ratio < 2.5, ratio  # ~10 independent aids: a wide band, on both sides
    vel_err = np.array([e.velocity_mps - truth[e.stamp_ns].velocity_mps for e in steady])
    vel_sd = np.array([e.velocity_std_mps for e in steady])
    assert 0.3 < float(np.sqrt(np.mean(vel_err**2)) / np.sqrt(np.mean(vel_sd**2))) < 2.5


def test_same_inputs_as_the_in_process_decode(dronecan_run: CanRun) -> None:
    _, inputs = reference(dronecan_run.config, scenario(SEED, DURATION_S))
    with LogReader(dronecan_run.log_path) as reader:
        logged = [s for _, s in reader.iter_samples() if isinstance(s, AccelSample | PositionFix)]
    assert logged == inputs
    fixes = [s for s in logged if isinstance(s, PositionFix)]
    assert len(fixes) == N_AIDS - 1 and all(f.std_m == 2.5 for f in fixes)  # σ² = 6.25 in float16
