"""Harness for the cross-process CAN tests: emulator → slcan pty pair → `navkf run` → Zenoh.

:func:`run_can_daemon` runs, as real subprocesses, ``navkf run`` with a ``can``
source on ``relay.b`` and ``navkf sim --to can:slcan:<relay.a>`` (real time),
watches the daemon from this process over Zenoh (TCP loopback, multicast
scouting off: navkf's defaults), and returns what was seen plus the daemon's
log. :func:`reference_estimates` computes, in this process, what the daemon
must have estimated: the same seed's samples through the same codec (encode
as the emulator does, decode as the driver does) and the same pipeline.
:func:`dare_position_std_m` is the steady-state σ the filter must reach (the
suite's DARE oracle, :func:`tests.estimator.test_monte_carlo.riccati_prior`).

Every wait is bounded; processes are killed in ``finally``. Used by the DBC
and DroneCAN daemon tests.
"""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navkf.client import Client, Message
from navkf.config.service import ServiceConfig, load_config
from navkf.core.pipeline import Pipeline
from navkf.core.samples import AccelSample, Estimate, PositionFix, Status, Truth
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.options import CanOptions, parse_can_options
from navkf.estimator import ErrorStateModel
from navkf.sim import SimConfig, Simulator
from navkf.sim.stream import block_samples
from tests.conftest import daemon_env as _env
from tests.conftest import free_port
from tests.conftest import kill_process as stop_process
from tests.conftest import navkf_argv as navkf_cmd
from tests.drivers.can.ptyrelay import PtyRelay
from tests.estimator.test_monte_carlo import posterior, riccati_prior

__all__ = [
    "CanRun",
    "dare_position_std_m",
    "navkf_cmd",
    "reference_estimates",
    "run_can_daemon",
    "scenario",
    "stop_process",
    "write_config",
]

VEHICLE = "can1"
START_TIMEOUT_S = 30.0
QUIET_S = 1.5  # no new estimate for this long after the emulator ended: the daemon is done


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def write_config(
    path: Path,
    *,
    channel: str,
    port: int,
    log_dir: Path,
    source: Mapping[str, Any],
    interface: str = "slcan",
) -> Path:
    """A ``navkf run`` config: one ``can`` source on ``interface:channel`` with ``source`` keys."""
    table: dict[str, Any] = {"driver": "can", "interface": interface, "channel": channel}
    if interface == "slcan":
        table["options"] = {"sleep_after_open": 0}  # a pty needs no adapter start-up wait
    table.update(source)
    lines = [
        "[vehicle]",
        f'name = "{VEHICLE}"',
        "[sources.can]",
        *(f"{k} = {_toml_value(v)}" for k, v in table.items()),
        "[zenoh]",
        f'listen = ["tcp/127.0.0.1:{port}"]',
        "[log]",
        f'dir = "{log_dir}"',
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@dataclass
class CanRun:
    """What one daemon run left: Zenoh messages, exit codes, outputs, the log."""

    config_path: Path
    log_dir: Path
    estimates: list[Estimate] = field(default_factory=list)
    statuses: list[Status] = field(default_factory=list)
    missed: int = 0
    daemon_rc: int | None = None
    daemon_stderr: str = ""
    sim_rc: int | None = None
    sim_stdout: str = ""
    sim_stderr: str = ""
    relay: dict[str, int] = field(default_factory=dict)

    @property
    def log_path(self) -> Path:
        (path,) = sorted(self.log_dir.glob("*.mcap"))
        return path

    @property
    def config(self) -> ServiceConfig:
        return load_config(self.config_path)


def run_can_daemon(
    tmp: Path,
    relay: PtyRelay | None,
    *,
    source: Mapping[str, Any],
    sim_args: list[str],
    duration_s: float,
    interface: str = "slcan",
    channel: str | None = None,
    feed: Callable[[], None] | None = None,
    sim_to: str | None = None,
) -> CanRun:
    """Daemon on ``relay.b``; ``navkf sim --to can:slcan:<relay.a> --duration D SIM_ARGS``.

    Without a relay: both on ``interface:channel`` (``socketcan``, ``vcan0``);
    ``sim_to`` sends the emulator elsewhere (the other end of a link). ``feed``:
    called instead of the emulator once the daemon runs (another sender).
    """
    if relay is not None:
        daemon_channel, sim_to = relay.b, f"can:{interface}:{relay.a}"
    else:
        assert channel is not None
        daemon_channel = channel
        sim_to = sim_to or f"can:{interface}:{channel}"
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_dir = tmp / "logs"
    config_path = write_config(
        tmp / "can.toml",
        channel=daemon_channel,
        port=port,
        log_dir=log_dir,
        source=source,
        interface=interface,
    )
    run = CanRun(config_path, log_dir)
    err_path = tmp / "daemon.err"
    estimates: list[Message] = []
    statuses: list[Message] = []
    with open(err_path, "wb") as err:
        daemon = subprocess.Popen(
            navkf_cmd("run", "--config", str(config_path)),
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=_env(),
        )
    sim: subprocess.Popen[str] | None = None
    try:
        with Client(endpoint) as nk:
            watch = nk.watch(VEHICLE)
            est_sub = nk.subscribe(VEHICLE, callback=estimates.append)
            nk.subscribe(VEHICLE, kind="status", callback=statuses.append)
            assert watch.wait(VEHICLE, True, timeout_s=START_TIMEOUT_S), "daemon never alive"
            # the first status comes from the running loop: the CAN bus is open by then
            deadline = time.monotonic() + START_TIMEOUT_S
            while not statuses and time.monotonic() < deadline:
                time.sleep(0.05)
            assert statuses, "no status from the daemon"
            if feed is not None:
                feed()
                run.sim_rc = 0
            else:
                sim = subprocess.Popen(
                    navkf_cmd("sim", "--to", sim_to, "--duration", f"{duration_s:g}", *sim_args),
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                    env=_env(),
                )
                run.sim_stdout, run.sim_stderr = sim.communicate(timeout=duration_s + 60)
                run.sim_rc = sim.returncode
            # the last frames are in flight: wait until the estimates stop (bounded)
            deadline = time.monotonic() + 20.0
            seen, quiet_since = len(estimates), time.monotonic()
            while time.monotonic() < deadline and time.monotonic() - quiet_since < QUIET_S:
                time.sleep(0.1)
                if len(estimates) != seen:
                    seen, quiet_since = len(estimates), time.monotonic()
            daemon.send_signal(signal.SIGTERM)
            run.daemon_rc = daemon.wait(timeout=30)
            time.sleep(0.3)  # the shutdown status is published before the session closes
            run.missed = est_sub.missed
    finally:
        if sim is not None:
            stop_process(sim)
        stop_process(daemon)
    run.estimates = [m.sample for m in estimates if isinstance(m.sample, Estimate)]
    run.statuses = [m.sample for m in statuses if isinstance(m.sample, Status)]
    run.daemon_stderr = err_path.read_text("utf-8", errors="replace")
    run.relay = dict(relay.counters) if relay is not None else {}
    return run


def scenario(seed: int, duration_s: float, aid_rate_hz: float = 1.0) -> list[Any]:
    """The samples ``navkf sim --duration D --seed S`` sends, in its order (truth included)."""
    config = SimConfig(seed=seed, aid_rate_hz=aid_rate_hz)
    n = round(duration_s * config.rate_hz) + 1
    simulator = Simulator(config)
    out: list[Any] = []
    block = max(1, round(config.rate_hz))
    sent = 0
    while sent < n:  # block by block, as `navkf sim` draws it (the same random stream)
        k = min(block, n - sent)
        out.extend(block_samples(simulator.generate(k)))
        sent += k
    return out


def reference_estimates(
    config: ServiceConfig, samples: list[Any], *, emulator_protocol: str = "dbc"
) -> list[Estimate]:
    """What the daemon must estimate: emulator encode → driver decode → pipeline, in-process."""
    (spec,) = config.sources
    options = parse_can_options(spec.options, spec.name)
    sender = make_codec(CanOptions(protocol=emulator_protocol), "emulator")  # type: ignore[arg-type]
    receiver = make_codec(options, spec.name)
    pipeline = Pipeline(config.pipeline)
    out: list[Estimate] = []
    for sample in samples:
        if isinstance(sample, Truth):
            continue
        for frame in sender.encode(sample):
            for decoded in receiver.decode(frame, 0):
                assert isinstance(decoded, AccelSample | PositionFix)
                estimate = pipeline.feed(decoded)
                if estimate is not None:
                    out.append(estimate)
    return out


def dare_position_std_m(steps_per_aid: int = 100) -> NDArray[np.float64]:
    """Steady-state σ_p of the estimate at each phase ``j`` of the aid period (seed model).

    Phase 0 is the aid's own stamp: that estimate is published before the aid
    (it arrives after the accelerometer sample of the same stamp) and carries
    the prior σ (the lifted system's DARE solution); phase ``j ≥ 1`` is the
    posterior propagated ``j`` steps.
    """
    model = ErrorStateModel()
    phi, qd = model.discrete()
    h, r = model.H(), model.R()
    phi_l, q_l = np.eye(3), np.zeros((3, 3))
    for _ in range(steps_per_aid):
        phi_l, q_l = phi @ phi_l, phi @ q_l @ phi.T + qd
    prior = riccati_prior(phi_l, q_l, h, r)
    p = posterior(prior, h, r)
    sigma = [float(np.sqrt(prior[0, 0]))]
    for _ in range(1, steps_per_aid):
        p = phi @ p @ phi.T + qd
        sigma.append(float(np.sqrt(p[0, 0])))
    return np.array(sigma)
