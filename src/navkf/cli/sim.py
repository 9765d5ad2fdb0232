"""``navkf sim``: simulate the seed scenario to an MCAP log."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

import click

from navkf.cli.options import (
    MAX_SIM_DURATION_S,
    aid_rate_option,
    check_out_file,
    duration_option,
    force_option,
    out_file_option,
    seed_option,
)
from navkf.sim.profiles import PROFILES
from navkf.sim.scenario import SimConfig
from navkf.sim.stream import write_sim_log

__all__ = ["sim"]

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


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


@click.command("sim")
@duration_option(
    required=True,
    help=f"Simulated seconds, at most {MAX_SIM_DURATION_S:g} (1 h, ≈ 35 MB); t = 0 is "
    "included, so 100 Hz × 60 s = 6001 samples.",
)
@out_file_option("The MCAP file to write.", required=True)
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
    "--progress/--no-progress",
    default=None,
    help="Progress bar on stderr (default: only when stderr is a terminal).",
)
def sim(
    duration_s: float,
    out: Path,
    force: bool,
    seed: int,
    aid_rate_hz: float,
    profile: str,
    progress: bool | None,
) -> None:
    """Simulate the seed scenario to an MCAP log.

    Writes /navkf/accel, /navkf/position and /navkf/truth (log time = stamp),
    one chunk per simulated second, the scenario as the `navkf.scenario`
    metadata record and, last, `navkf.sim.written` (the duration actually
    written). SIGINT or SIGTERM stops it early: the file is finished and
    valid, and the exit code is 128 + the signal number (130, 143).
    """
    check_out_file(out, force)
    try:
        config = SimConfig(profile=profile, aid_rate_hz=aid_rate_hz, seed=seed)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    tick, close_bar = _progress(progress, duration_s)
    with _stop_on_signals() as received:
        try:
            summary = write_sim_log(
                out, duration_s, config, stop=lambda: bool(received), progress=tick
            )
        finally:
            close_bar()
    click.echo(summary.describe())
    if received:
        name = signal.Signals(received[0]).name
        click.echo(f"navkf sim: stopped by {name}; {out} is finished and valid", err=True)
        sys.exit(128 + received[0])
