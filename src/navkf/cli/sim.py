"""``navkf sim``: simulate the seed scenario to an MCAP log."""

from __future__ import annotations

import math
from pathlib import Path

import click

from navkf.sim.profiles import PROFILES
from navkf.sim.scenario import SimConfig
from navkf.sim.stream import write_sim_log

__all__ = ["sim"]


def _positive(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise click.BadParameter(f"must be > 0 and finite, got {value:g}")
    return value


@click.command("sim")
@click.option(
    "--duration",
    "duration_s",
    type=float,
    required=True,
    callback=_positive,
    help="Simulated seconds (t = 0 included, so 100 Hz × 60 s = 6001 samples).",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, writable=True, path_type=Path),
    required=True,
    help="The MCAP file to write.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option(
    "--aid-rate",
    "aid_rate_hz",
    type=float,
    default=1.0,
    show_default=True,
    callback=_positive,
    help="Position aid rate [Hz]; must divide the 100 Hz accelerometer rate.",
)
@click.option(
    "--profile",
    type=click.Choice(sorted(PROFILES)),
    default="sinusoid",
    show_default=True,
    help="True motion.",
)
@click.option("--force", is_flag=True, help="Overwrite --out if it exists.")
def sim(
    duration_s: float, out: Path, seed: int, aid_rate_hz: float, profile: str, force: bool
) -> None:
    """Simulate the seed scenario to an MCAP log.

    Writes /navkf/accel, /navkf/position and /navkf/truth (log time = stamp)
    and the scenario as the `navkf.scenario` metadata record.
    """
    if out.exists() and not force:
        raise click.UsageError(f"{out} already exists (use --force to overwrite)")
    # no parent folders are created: a mistyped path should fail, not grow a directory tree
    if not out.parent.is_dir():
        why = "is not a directory" if out.parent.exists() else "does not exist"
        raise click.UsageError(f"directory {out.parent} {why}")
    try:
        config = SimConfig(profile=profile, aid_rate_hz=aid_rate_hz, seed=seed)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    summary = write_sim_log(out, duration_s, config)
    click.echo(summary.describe())
