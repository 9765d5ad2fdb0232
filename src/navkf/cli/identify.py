"""``navkf identify``: the accelerometer's VRW, bias instability and T_c from a static log."""

from __future__ import annotations

from pathlib import Path

import click

from navkf.cli.flags import (
    check_out_dir,
    check_out_file,
    force_option,
    input_file,
    out_file_option,
    write_filter_outputs,
)

__all__ = ["identify"]


def _seconds(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    if value is not None and not (value >= 0 and value < float("inf")):
        raise click.BadParameter(f"must be a finite number of seconds >= 0, got {value:g}")
    return value


@click.command("identify")
@click.argument("source", type=input_file)
@out_file_option("Write the [filter] table (TOML) here; default: print it.")
@click.option(
    "--plot",
    "plot_dir",
    metavar="DIR",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write allan_deviation.png (the deviation, the fit and its lines) into DIR.",
)
@click.option(
    "--from",
    "from_s",
    type=float,
    callback=_seconds,
    metavar="S",
    help="Start of the static stretch, seconds after the first accelerometer sample.",
)
@click.option(
    "--to", "to_s", type=float, callback=_seconds, metavar="S", help="End of the stretch [s]."
)
@click.option(
    "--config",
    "config_path",
    type=input_file,
    metavar="FILE",
    help="For a foreign log: the TOML whose [sources.<name>] table maps its messages.",
)
@force_option()
def identify(
    source: Path,
    out: Path | None,
    plot_dir: Path | None,
    from_s: float | None,
    to_s: float | None,
    config_path: Path | None,
    force: bool,
) -> None:
    """Identify the accelerometer's noise from a static stretch of SOURCE.

    SOURCE is any log navkf reads (its MCAP, a .tlog, .ulg, .bin or CAN log).
    From the overlapping Allan deviation of /navkf/accel: the velocity random
    walk (the -½ slope read at τ = 1 s), a first-order Gauss-Markov bias (σ and
    T_c, fitted to the curve's closed form) and the datasheet bias instability
    (flat minimum / 0.664), each with its 95 % interval from the deviation's
    own χ² confidence. The [filter] table it writes is what `navkf run
    --config` and `navkf replay --config` take. A stretch too short, unevenly
    sampled or not at rest is refused (exit 1). See docs/identify.md.
    """
    from navkf.identify.output import describe, filter_toml, plot_adev
    from navkf.identify.record import identify_log

    if from_s is not None and to_s is not None and not from_s < to_s:
        raise click.UsageError(f"--from ({from_s:g} s) must be before --to ({to_s:g} s)")
    if out is not None:
        check_out_file(out, force)
    if plot_dir is not None:
        check_out_dir(plot_dir, force)
    ident = identify_log(source, config_path=config_path, from_s=from_s, to_s=to_s)
    click.echo(describe(ident))
    write_filter_outputs(
        filter_toml(ident), out, plot_dir, lambda folder: [plot_adev(ident, folder)]
    )
