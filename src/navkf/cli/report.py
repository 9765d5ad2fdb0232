"""``navkf report``: PNG figures and an RMS table from a log."""

from __future__ import annotations

from pathlib import Path

import click

from navkf.cli.flags import check_out_dir, force_option, input_file, out_dir_option
from navkf.core.topics import TRUTH_TOPIC
from navkf.replay.imports import prepared, require_mapped

__all__ = ["report"]


@click.command("report")
@click.argument("source", type=input_file)
@out_dir_option("Folder for the PNGs and tables (default: SOURCE_report/ beside SOURCE).")
@force_option(folder=True)
@click.option(
    "--settle",
    "settle_s",
    type=click.FloatRange(min=0.0),
    default=20.0,
    show_default=True,
    help="RMS errors are taken from this many seconds on (at most half the log).",
)
@click.option(
    "--config",
    "config_path",
    type=input_file,
    metavar="FILE",
    help="TOML whose [filter] table configures the estimator (as for `navkf replay --config`) "
    "and, for a foreign log, whose [sources.<name>] table maps its messages.",
)
def report(
    source: Path, out_dir: Path | None, force: bool, settle_s: float, config_path: Path | None
) -> None:
    """Plot a log: estimates with ±1σ, innovations and NIS, health.

    With simulator truth (/navkf/truth) also the errors with ±1σ and the four
    approaches run over the same inputs, with an RMS table (printed, and saved
    as rms.md and rms.csv). A log without estimates is replayed in memory.
    Where an aid kind's innovations fit another delay better (0-0.3 s), an advice line
    gives the [filter.aids.<kind>] delay_s to set.
    An OUT that is not empty needs --force. A foreign log (.tlog, .ulg, .bin,
    CAN logs) is converted first, as by `navkf log convert`.
    """
    from navkf.report import default_report_dir, write_report
    from navkf.report.latency import latency_advice

    target = out_dir if out_dir is not None else default_report_dir(source)
    check_out_dir(target, force)
    with prepared(source, config_path) as (path, conversion):
        if conversion is not None:
            click.echo(conversion.describe(temporary=True))
            require_mapped(conversion)
        result = write_report(
            path, target, settle_s=settle_s, name=source.name, config_path=config_path
        )
    log = result.log
    how = "replayed in memory" if log.replayed else "as recorded"
    click.echo(
        f"navkf report: {source} ({log.series.duration_s:.1f} s, "
        f"{len(log.series.estimates)} estimates {how}, approach {log.series.estimates.approach}; "
        f"filter from {log.setup.origin})"
    )
    if result.rms:
        click.echo("")
        click.echo(result.table())
        click.echo("")
    else:
        click.echo(f"no {TRUTH_TOPIC} in the log: no error figures or RMS table")
    if result.reference:
        click.echo("")
        click.echo(result.reference_table())
        click.echo("")
    # each aid kind's latency by its innovations' likelihood: advice, never applied
    for advice in latency_advice([s for _, s in log.inputs], log.setup.pipeline):
        if advice.worth_it:
            click.echo(f"advice: {advice.describe()}")
    for path in [*result.figures, *result.tables]:
        click.echo(f"wrote {path}")
    if log.problem_counts:
        listed = ", ".join(f"{kind} {n}" for kind, n in log.problem_counts.items())
        click.echo(f"navkf: warning: {source}: problems in the log: {listed}", err=True)
        for line in log.problems[:5]:
            click.echo(f"  {line}", err=True)
