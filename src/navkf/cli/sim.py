"""``navkf sim``: simulate the seed scenario to an MCAP log, or stream it as a vehicle link."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

import click

from navkf.cli.flags import (
    MAX_SIM_DURATION_S,
    aid_rate_option,
    check_out_file,
    duration_option,
    force_option,
    input_file,
    out_file_option,
    seed_option,
    validated,
)
from navkf.drivers.emulator import EMULATORS, Emulator, open_emulator
from navkf.errors import ConfigError
from navkf.estimator.model import STANDARD_GRAVITY_MPS2, AccelErrorModel
from navkf.sim.profiles import PROFILES
from navkf.sim.scenario import SimConfig, Simulator
from navkf.sim.stream import block_samples, write_sim_log
from navkf.util.pacing import Pacer

__all__ = ["sim"]

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_MG = 1e-3 * STANDARD_GRAVITY_MPS2
_DEFAULT_AID_STD_M = SimConfig().position_std_m


@contextmanager
def _stop_on_signals() -> Iterator[list[int]]:
    """SIGINT and SIGTERM only ask the writing loop to stop: the file is finished either way.

    Yields the list the signals received are appended to.
    """
    received: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        received.append(signum)

    previous = {sig: signal.signal(sig, on_signal) for sig in _STOP_SIGNALS}
    try:
        yield received
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _progress(
    enabled: bool | None, total_s: float
) -> tuple[Callable[[float], None], Callable[[], None]]:
    """A tqdm bar in simulated seconds on stderr; by default only when stderr is a terminal."""
    from tqdm import tqdm

    bar = tqdm(
        total=round(total_s, 2),
        unit="s",
        desc="sim",
        file=sys.stderr,
        disable=None if enabled is None else not enabled,
        delay=0.5,  # short runs never show a bar
        leave=False,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s simulated "
        "[{elapsed}<{remaining}]",
    )
    done = [0.0]

    def tick(simulated_s: float) -> None:
        bar.update(round(simulated_s, 2) - done[0])
        done[0] = round(simulated_s, 2)

    return tick, bar.close


_LINKS = ", ".join(f"{scheme}:..." for scheme in sorted(EMULATORS))


@click.command("sim")
@duration_option(
    help=f"Simulated seconds, at most {MAX_SIM_DURATION_S:g} (1 h, ≈ 35 MB); t = 0 is "
    "included, so 100 Hz × 60 s = 6001 samples. Required with -o; with --to, the default "
    "is to stream until stopped.",
)
@out_file_option("The MCAP file to write.")
@click.option(
    "--to",
    "to",
    metavar="LINK",
    help=f"Stream to a vehicle link instead of a file ({_LINKS}), e.g. "
    "mavlink:udpout:127.0.0.1:14550 or can:slcan:/dev/pts/7.",
)
@click.option(
    "--max",
    "max_speed",
    is_flag=True,
    help="With --to: send as fast as the link takes it instead of in real time.",
)
@click.option(
    "--sign",
    "sign",
    metavar="KEYFILE",
    type=input_file,
    help="With --to mavlink:...: sign every packet with the 32-byte key in KEYFILE.",
)
@click.option(
    "--protocol",
    type=click.Choice(["dbc", "dronecan"]),
    help="With --to can:...: frames of the shipped navkf.dbc (default) or DroneCAN.",
)
@force_option()
@seed_option(default=0, show_default=True, help="Random seed.")
@aid_rate_option()
@click.option(
    "--profile",
    type=click.Choice(sorted(PROFILES)),
    default="sinusoid",
    show_default=True,
    help="True motion.",
)
@click.option(
    "--vrw",
    "vrw_mg",
    type=float,
    metavar="MG",
    callback=validated("vrw_mg_per_rthz"),
    help="Accelerometer velocity random walk [mg/√Hz] (default: the seed's 1).",
)
@click.option(
    "--bias-instability",
    "bias_mg",
    type=float,
    metavar="MG",
    callback=validated("bias_instability_mg"),
    help="Gauss-Markov bias σ [mg] (default: the seed's 7).",
)
@click.option(
    "--bias-tau",
    "bias_tau_s",
    type=float,
    metavar="S",
    callback=validated("bias_tau_s"),
    help="Gauss-Markov bias correlation time [s] (default: the seed's 6).",
)
@click.option(
    "--aid-std",
    "aid_std_m",
    type=float,
    metavar="M",
    callback=validated("position_std_m"),
    help="True σ of the position aid's noise [m] (default: the seed's 2.5).",
)
@click.option(
    "--aid-claimed-std",
    "aid_claimed_std_m",
    type=float,
    metavar="M",
    callback=validated("position_std_m"),
    help="The σ each aid carries [m] (default: its true σ).",
)
@click.option(
    "--progress/--no-progress",
    default=None,
    help="Progress bar on stderr (default: only when stderr is a terminal).",
)
def sim(
    duration_s: float | None,
    out: Path | None,
    to: str | None,
    max_speed: bool,
    sign: Path | None,
    protocol: str | None,
    force: bool,
    seed: int,
    aid_rate_hz: float,
    profile: str,
    vrw_mg: float | None,
    bias_mg: float | None,
    bias_tau_s: float | None,
    aid_std_m: float | None,
    aid_claimed_std_m: float | None,
    progress: bool | None,
) -> None:
    """Simulate the seed scenario to an MCAP log (-o) or stream it to a link (--to).

    With -o: writes /navkf/accel, /navkf/position and /navkf/truth (log time
    = stamp), one chunk per simulated second, the scenario as the
    `navkf.scenario` metadata record and, last, `navkf.sim.written` (the
    duration actually written).

    With --to: sends the same scenario as a vehicle would over that link, in
    real time (or --max), for --duration seconds or until stopped; the same
    seed gives the same samples as -o.

    SIGINT or SIGTERM stops it early: the file is finished and valid, and the
    exit code is 128 + the signal number (130, 143).
    """
    if (out is None) == (to is None):
        raise click.UsageError("give exactly one of -o FILE (a log) or --to LINK (a live link)")
    if to is None and (max_speed or sign is not None or protocol is not None):
        raise click.UsageError("--max, --sign and --protocol apply to --to LINK only")
    if out is not None and duration_s is None:
        raise click.UsageError("-o FILE needs --duration S")
    try:
        default = AccelErrorModel()
        accel = AccelErrorModel.from_datasheet(
            default.vrw_mps2_per_rthz / _MG if vrw_mg is None else vrw_mg,
            default.bias_instability_mps2 / _MG if bias_mg is None else bias_mg,
            default.bias_tau_s if bias_tau_s is None else bias_tau_s,
        )
        config = SimConfig(
            profile=profile,
            aid_rate_hz=aid_rate_hz,
            seed=seed,
            accel=accel,
            position_std_m=_DEFAULT_AID_STD_M if aid_std_m is None else aid_std_m,
            claimed_std_m=aid_claimed_std_m,
        )
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    if to is not None:
        try:
            emulator = open_emulator(to, sign=sign, protocol=protocol, rate_hz=config.rate_hz)
        except ConfigError as exc:
            raise click.UsageError(str(exc)) from exc
        with emulator, _stop_on_signals() as received:
            sent_s = _stream(emulator, config, duration_s, max_speed, lambda: bool(received))
        click.echo(f"streamed {sent_s:.2f} s of simulation; {emulator.describe()}")
        _exit_if_stopped(received, "the link is closed")
        return
    assert out is not None and duration_s is not None
    check_out_file(out, force)
    tick, close_bar = _progress(progress, duration_s)
    with _stop_on_signals() as received:
        try:
            summary = write_sim_log(
                out, duration_s, config, stop=lambda: bool(received), progress=tick
            )
        finally:
            close_bar()
    click.echo(summary.describe())
    _exit_if_stopped(received, f"{out} is finished and valid")


def _stream(
    emulator: Emulator,
    config: SimConfig,
    duration_s: float | None,
    max_speed: bool,
    stop: Callable[[], bool],
) -> float:
    """Send the scenario one simulated second at a time, paced on the stamps; seconds sent."""
    simulator = Simulator(config)
    pacer = Pacer(None if max_speed else 1.0)
    block_n = max(1, round(config.rate_hz))
    total = None if duration_s is None else round(duration_s * config.rate_hz) + 1
    sent = 0
    last_ns = 0
    while not stop() and (total is None or sent < total):
        n = block_n if total is None else min(block_n, total - sent)
        for sample in block_samples(simulator.generate(n)):
            if stop():
                break
            pacer.wait(sample.stamp_ns)
            emulator.send(sample)
            last_ns = sample.stamp_ns
        sent += n
    return last_ns * 1e-9


def _exit_if_stopped(received: list[int], what: str) -> None:
    if received:
        name = signal.Signals(received[0]).name
        click.echo(f"navkf sim: stopped by {name}; {what}", err=True)
        sys.exit(128 + received[0])
