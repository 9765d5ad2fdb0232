"""An emulated autopilot → `navkf run` → a Zenoh subscriber: three processes, real sockets.

``navkf sim --to mavlink:udpout:127.0.0.1:PORT`` (real time, 15 s) plays the
autopilot; ``navkf run`` reads it with a ``mavlink`` source on
``udpin:127.0.0.1:PORT`` and publishes over Zenoh on TCP loopback (multicast
scouting off); this process subscribes with :class:`navkf.client.Client`.

Oracles:

* the subscriber's estimates are the daemon's logged ones, and ``navkf replay
  --verify`` reproduces the log bit for bit;
* every sample the emulator sent reached the log, with the values the
  simulator drew (accelerometer to float32, altitude to the mm);
* accuracy: the same seed is re-simulated here and run through the same
  :class:`~navkf.core.pipeline.Pipeline` as an ideal, lossless source (exactly what
  the sim source gives; its accuracy is the Monte Carlo's, ``RMS error / RMS σ
  = 1.00 ± 0.03`` in tests/estimator/test_monte_carlo.py). The daemon's
  estimates must equal it within what the link's rounding allows (mm), and
  their σ must sit in the steady state of the discrete Riccati equation
  (DARE, the oracle of test_monte_carlo.py) once converged, with the error
  against truth at that level.
"""

from __future__ import annotations

import math
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from navkf.client import Client, Message
from navkf.config.service import load_config
from navkf.core import wire
from navkf.core.pipeline import Pipeline
from navkf.core.samples import AccelSample, Estimate, PositionFix, Status, Truth
from navkf.logs import LogReader
from navkf.sim.scenario import SimConfig, Simulator
from navkf.sim.stream import block_samples
from tests.conftest import daemon_env as _env
from tests.conftest import free_port, free_udp_port
from tests.conftest import kill_process as stop
from tests.conftest import navkf_argv as navkf
from tests.estimator.test_monte_carlo import posterior, riccati_prior

VEHICLE = "fc1"
SEED = 11
AID_HZ = 5.0  # GPS_RAW_INT at 5 Hz, as `mavlink stream -s GPS_RAW_INT -r 5`
DURATION_S = 15.0
N_ACCEL = round(DURATION_S * 100) + 1
N_AID = round(DURATION_S * AID_HZ) + 1
CONVERGED_S = 10.0  # P is within 3 % of the DARE's steady state from here (measured: 8-10 s)

pytestmark = pytest.mark.slow


@dataclass
class Run:
    config_path: Path
    log_dir: Path
    sim: subprocess.CompletedProcess[str] | None = None
    rc: int | None = None
    stderr: str = ""
    estimates: list[Message] = field(default_factory=list)
    missed: int = -1


@pytest.fixture(scope="module")
def mavlink_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    tmp = tmp_path_factory.mktemp("mavlink")
    zport, uport = free_port(), free_udp_port()
    log_dir = tmp / "logs"
    config_path = tmp / "navkf.toml"
    config_path.write_text(
        f"""
        [vehicle]
        name = "{VEHICLE}"
        [sources.fc]
        driver = "mavlink"
        url = "udpin:127.0.0.1:{uport}"
        [zenoh]
        listen = ["tcp/127.0.0.1:{zport}"]
        [log]
        dir = "{log_dir}"
        """,
        encoding="utf-8",
    )
    run = Run(config_path, log_dir)
    err_path = tmp / "stderr.txt"
    lock = threading.Lock()

    def on_estimate(message: Message) -> None:
        with lock:
            run.estimates.append(message)

    with open(err_path, "wb") as err:
        daemon = subprocess.Popen(
            navkf("run", "--config", str(config_path)),
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=_env(),
        )
    try:
        with Client(f"tcp/127.0.0.1:{zport}") as nk:
            assert nk.watch(VEHICLE).wait(VEHICLE, True, timeout_s=30), "daemon never alive"
            sub = nk.subscribe(VEHICLE, callback=on_estimate)
            run.sim = subprocess.run(
                navkf(
                    "sim",
                    "--to",
                    f"mavlink:udpout:127.0.0.1:{uport}",
                    "--duration",
                    f"{DURATION_S:g}",
                    "--seed",
                    str(SEED),
                    "--aid-rate",
                    f"{AID_HZ:g}",
                ),
                capture_output=True,
                text=True,
                timeout=DURATION_S + 30,
                env=_env(),
                check=False,
            )
            # the last estimates: published within a few ms of the last packet
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                with lock:
                    n = len(run.estimates)
                time.sleep(0.3)
                with lock:
                    if len(run.estimates) == n and n > 0:
                        break
            daemon.send_signal(signal.SIGTERM)
            run.rc = daemon.wait(timeout=30)
            run.missed = sub.missed
    finally:
        stop(daemon)
    run.stderr = err_path.read_text("utf-8", errors="replace")
    yield run


def logged(run: Run) -> list[object]:
    paths = sorted(run.log_dir.glob("*.mcap"))
    assert len(paths) == 1, paths
    with LogReader(paths[0]) as reader:
        assert reader.finished and not reader.problems
        return [sample for _, sample in reader.iter_samples()]


def simulated() -> list[AccelSample | PositionFix | Truth]:
    config = SimConfig(seed=SEED, aid_rate_hz=AID_HZ)
    return list(block_samples(Simulator(config).generate(N_ACCEL)))


def offset_ns(accel: list[AccelSample], sim_accel: list[AccelSample]) -> tuple[int, int]:
    """``(k0, offset)``: the first logged sample is simulated sample k0, stamps differ by offset."""
    values = np.array([s.accel_mps2 for s in sim_accel])
    k0 = int(np.argmin(np.abs(values - accel[0].accel_mps2)))
    assert abs(values[k0] - accel[0].accel_mps2) < 1e-6
    return k0, accel[0].stamp_ns - sim_accel[k0].stamp_ns


def test_processes_end_cleanly(mavlink_run: Run) -> None:
    sim = mavlink_run.sim
    assert sim is not None and sim.returncode == 0, sim and sim.stderr
    assert f"{N_ACCEL} HIGHRES_IMU" in sim.stdout and f"{N_AID} GPS_RAW_INT" in sim.stdout
    assert mavlink_run.rc == 0, mavlink_run.stderr
    assert "Traceback" not in mavlink_run.stderr


def test_every_sent_sample_is_logged_with_its_simulated_value(mavlink_run: Run) -> None:
    records = logged(mavlink_run)
    accel = [s for s in records if isinstance(s, AccelSample)]
    fixes = [s for s in records if isinstance(s, PositionFix)]
    sim = simulated()
    sim_accel = [s for s in sim if isinstance(s, AccelSample)]
    sim_fixes = [s for s in sim if isinstance(s, PositionFix)]
    k0, offset = offset_ns(accel, sim_accel)
    assert k0 == 0  # the daemon listened before the emulator started: nothing missed
    assert len(accel) == N_ACCEL and len(fixes) == N_AID
    assert {s.source for s in accel} == {s.source for s in fixes} == {"fc"}
    for got, want in zip(accel, sim_accel, strict=True):
        assert got.stamp_ns - offset == want.stamp_ns  # the autopilot's time_usec spacing
        assert abs(got.accel_mps2 - want.accel_mps2) <= 1e-6  # float32 of -(a + G), G added
    for got, want in zip(fixes, sim_fixes, strict=True):
        assert got.stamp_ns - offset == want.stamp_ns
        assert abs(got.position_m - want.position_m) <= 5e-4  # alt in mm
        assert got.std_m == pytest.approx(want.std_m)  # v_acc
    statuses = [s for s in records if isinstance(s, Status)]
    assert statuses[-1].counters["inputs"] == N_ACCEL + N_AID
    assert statuses[-1].sources["fc"]["driver"] == "mavlink"


def test_subscriber_saw_the_logged_estimates_and_replay_verifies_them(mavlink_run: Run) -> None:
    records = logged(mavlink_run)
    estimates = [s for s in records if isinstance(s, Estimate)]
    assert len(estimates) >= N_ACCEL - 1
    by_seq = {e.seq: e for e in estimates}
    seen = mavlink_run.estimates
    assert len(seen) >= 0.99 * len(estimates) and mavlink_run.missed == 0
    # byte for byte what was logged (the JSON form: NaN, the position before the first
    # aid, compares equal there as null)
    assert all(wire.encode(by_seq[m.sample.seq]) == m.payload for m in mavlink_run.estimates)
    (path,) = sorted(mavlink_run.log_dir.glob("*.mcap"))
    done = subprocess.run(
        navkf("replay", "--verify", str(path)), capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "identical" in done.stdout


def test_estimates_are_the_sim_sources_and_at_the_dare_level(mavlink_run: Run) -> None:
    records = logged(mavlink_run)
    estimates = [s for s in records if isinstance(s, Estimate)]
    accel = [s for s in records if isinstance(s, AccelSample)]
    sim = simulated()
    _, offset = offset_ns(accel, [s for s in sim if isinstance(s, AccelSample)])
    config = load_config(mavlink_run.config_path).pipeline
    # the ideal source: the simulator's own float64 samples, on the daemon's timeline
    reference = Pipeline(config)
    ideal: dict[int, Estimate] = {}
    truth: dict[int, Truth] = {}
    for s in sim:
        if isinstance(s, Truth):
            truth[s.stamp_ns + offset] = s
            continue
        e = reference.feed(s._replace(stamp_ns=s.stamp_ns + offset))
        if e is not None:
            ideal[e.stamp_ns] = e
    assert {e.stamp_ns for e in estimates} <= set(ideal)

    def column(samples: list[Estimate], name: str) -> np.ndarray:
        return np.array([getattr(e, name) for e in samples])

    matched = [ideal[e.stamp_ns] for e in estimates]
    # NaN (the position before the first aid) in the same places; else within the link's
    # rounding: altitude in mm, specific force in float32
    for name, atol in (("position_m", 2e-3), ("velocity_mps", 1e-3), ("accel_bias_mps2", 1e-4)):
        got, want = column(estimates, name), column(matched, name)
        np.testing.assert_allclose(got, want, rtol=0, atol=atol, err_msg=name)
        print(f"daemon vs ideal source: max |Δ{name}| = {np.nanmax(np.abs(got - want)):.2e}")
    # σ depends on timing only: the same timing, the same σ
    for name in ("position_std_m", "velocity_std_mps", "accel_bias_std_mps2"):
        np.testing.assert_allclose(column(estimates, name), column(matched, name), rtol=1e-9)

    # the steady state of the periodic filter (aid every 20 steps): DARE of the lifted system
    model = config.navigator.model
    phi, qd = model.discrete()
    h, r = model.H(), model.R()
    phi_l, q_l = np.eye(3), np.zeros((3, 3))
    for _ in range(round(100 / AID_HZ)):
        phi_l, q_l = phi @ phi_l, phi @ q_l @ phi.T + qd
    prior = riccati_prior(phi_l, q_l, h, r)
    lo = np.sqrt(np.diag(posterior(prior, h, r)))
    hi = np.sqrt(np.diag(prior))
    t0 = estimates[0].stamp_ns
    late = [e for e in estimates if (e.stamp_ns - t0) * 1e-9 >= CONVERGED_S]
    assert len(late) >= 400
    for e in late:
        sigma = (e.position_std_m, e.velocity_std_mps, e.accel_bias_std_mps2)
        for k in range(3):
            assert 0.97 * lo[k] <= sigma[k] <= 1.03 * hi[k], (k, sigma[k], lo[k], hi[k])
    # the error against truth is of that size (one 15 s run: a loose band, both sides)
    settled = [e for e in estimates if (e.stamp_ns - t0) * 1e-9 >= 3.0]
    err = np.array([e.position_m - truth[e.stamp_ns].position_m for e in settled])
    rms_err = math.sqrt(float(np.mean(err**2)))
    rms_sigma = math.sqrt(float(np.mean([e.position_std_m**2 for e in settled])))
    print(
        f"position RMS error {rms_err:.3f} m, RMS σ {rms_sigma:.3f} m, "
        f"DARE σ {lo[0]:.3f}-{hi[0]:.3f} m"
    )
    assert 0.4 <= rms_err / rms_sigma <= 1.8
    assert rms_err < 0.5 * 2.5  # far better than the raw aid
