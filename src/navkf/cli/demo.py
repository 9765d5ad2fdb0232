"""``navkf demo``: the seed scenario through all four approaches, figures and a table."""

from __future__ import annotations

import contextlib
from pathlib import Path

import click

from navkf.cli.flags import (
    MAX_SIM_DURATION_S,
    aid_rate_option,
    check_out_dir,
    duration_option,
    force_option,
    out_dir_option,
    seed_option,
)
from navkf.sim import PROFILES


@click.command("demo")
@out_dir_option("Folder for PNGs and the table.", default=Path("navkf-demo"), show_default=True)
@force_option(folder=True)
@duration_option(
    default=120.0,
    show_default=True,
    help=f"Simulated seconds, at most {MAX_SIM_DURATION_S:g} (everything is held in memory).",
)
@seed_option(default=0, show_default=True, help="Random seed.")
@click.option(
    "--profile",
    type=click.Choice(sorted(PROFILES)),
    default="sinusoid",
    show_default=True,
    help="True motion profile.",
)
@aid_rate_option()
@click.option(
    "--discretization",
    type=click.Choice(["first_order", "van_loan"]),
    default="first_order",
    show_default=True,
    help="Φ, Q_d: seed's first order or exact.",
)
@click.option(
    "--settle",
    "settle_s",
    type=click.FloatRange(min=0.0),
    default=20.0,
    show_default=True,
    help="RMS is taken after this many seconds.",
)
def demo(
    out_dir: Path,
    force: bool,
    duration_s: float,
    seed: int,
    profile: str,
    aid_rate_hz: float,
    discretization: str,
    settle_s: float,
) -> None:
    """Run the seed's scenario through all four approaches.

    Writes the seed's figures (PNG) and an RMS table (rms.md, rms.csv) to OUT
    and prints the table. An OUT that is not empty needs --force. Stopped
    (Ctrl-C) while writing, it removes the files it had added.
    """
    from navkf.demo import format_table, run_demo, write_figures, write_table

    if settle_s >= duration_s:
        raise click.BadParameter("must be shorter than --duration", param_hint="--settle")
    check_out_dir(out_dir, force)
    try:
        result = run_demo(
            duration_s,
            seed=seed,
            profile=profile,
            aid_rate_hz=aid_rate_hz,
            discretization=discretization,
            settle_s=settle_s,
        )
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        message = f"cannot create {out_dir}: {exc.strerror}"
        raise click.BadParameter(message, param_hint="--out") from exc
    before = set(out_dir.iterdir())
    try:
        figures = write_figures(result, out_dir)
        tables = write_table(result, out_dir)
    except BaseException:
        # Ctrl-C or a failure halfway: take back what this run added, so that a re-run
        # does not meet a half-written folder it needs --force for
        for path in set(out_dir.iterdir()) - before:
            if path.is_file():
                path.unlink(missing_ok=True)
        if created:
            with contextlib.suppress(OSError):
                out_dir.rmdir()
        raise
    click.echo(
        f"navkf demo: {profile} profile, {duration_s:g} s, seed {seed}, "
        f"aid {aid_rate_hz:g} Hz, {discretization}"
    )
    click.echo("")
    click.echo(format_table(result.rms, settle_s))
    click.echo("")
    click.echo(f"wrote {len(figures)} figures and {len(tables)} tables to {out_dir.resolve()}/")
