"""``navkf tune``: the filter's noise parameters from a vehicle's own logs (max. likelihood)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import click

from navkf.cli.flags import (
    check_out_dir,
    check_out_file,
    dask_option,
    force_option,
    input_file,
    jobs_option,
    out_file_option,
    write_filter_outputs,
)
from navkf.errors import ConfigError

__all__ = ["tune"]


@click.command("tune")
@click.argument("logs", nargs=-1, required=True, type=input_file)
@out_file_option("Write the tuned [filter] table (TOML) here; default: print it.")
@click.option(
    "--config",
    "config_path",
    type=input_file,
    metavar="FILE",
    help="TOML whose [filter] table is the prior (the start and every value not fitted) and, "
    "for foreign logs, whose [sources.<name>] table maps their messages.",
)
@jobs_option("the filter runs")
@dask_option("the filter runs")
@click.option(
    "--plot",
    "plot_dir",
    metavar="DIR",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write likelihood_profiles.png and innovations.png into DIR.",
)
@force_option()
def tune(
    logs: tuple[Path, ...],
    out: Path | None,
    config_path: Path | None,
    jobs: int,
    dask: str | None,
    plot_dir: Path | None,
    force: bool,
) -> None:
    """Fit the filter's noise parameters to LOG... by maximum likelihood.

    The likelihood is the filter's own (the prediction-error decomposition):
    ½ Σ (log 2πS + ν²/S) over every aid the closed-loop filter fuses, ν its
    innovation and S its variance, summed over all LOGs (one vehicle type; any
    log navkf reads). Fitted: vrw_mg_per_rthz, bias_instability_mg,
    bias_tau_s and, per aid kind with enough fixes, [filter.aids.<kind>]
    std_scale and delay_s — with SciPy's L-BFGS-B in log-parameters, each with
    a 95 % interval from the Hessian of the NLL; a parameter the logs do not
    determine keeps its prior. With enough aids the innovations' tails are
    fitted too (Student-t, innovation_tail = 1/degrees of freedom; 0 is
    Gaussian): heavy tails write every σ × the t's 68 % half-width, so that
    68 % of the errors fall within 1σ. Every fifth fix of each kind is held
    out (never fused) and scored at the instant it describes: the σ coverage
    before and after. Refused (exit 1, one
    line): logs of different vehicles mixed, too little aid data, a parameter
    running to its bound. See docs/tune.md.
    """
    from navkf.config.filter import filter_section
    from navkf.config.toml import read_toml
    from navkf.tune.fit import tune as run_tune
    from navkf.tune.output import describe, filter_toml, plot
    from navkf.util.batch import Batch

    if jobs > 1 and dask is not None:
        raise click.UsageError("--jobs and --dask exclude each other")
    if out is not None:
        check_out_file(out, force)
    if plot_dir is not None:
        check_out_dir(plot_dir, force)
    base: dict[str, Any] = {}
    if config_path is not None:
        base = filter_section(read_toml(config_path), str(config_path))
    if base.get("approach", "closed_loop") != "closed_loop":
        raise ConfigError("filter.approach: tune fits the closed-loop filter (closed_loop)")
    started = time.perf_counter()
    cfg = None if config_path is None else str(config_path)
    with Batch(jobs, dask) as batch:
        result = run_tune(
            [(str(p), cfg) for p in logs],
            base,
            batch,
            profiles=plot_dir is not None,
            on_stage=lambda text: click.echo(text, err=True),
        )
    elapsed = time.perf_counter() - started
    click.echo(f"tuned {len(logs)} log(s) in {elapsed:.1f} s")
    click.echo(describe(result))
    write_filter_outputs(filter_toml(result), out, plot_dir, lambda folder: plot(result, folder))
