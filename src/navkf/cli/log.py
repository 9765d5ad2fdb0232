"""``navkf log info FILE`` and ``navkf log recover FILE -o OUT``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from navkf.logs.info import log_info
from navkf.logs.recover import recover as recover_log

__all__ = ["log"]

_EXISTING = click.Path(exists=True, dir_okay=False, readable=True, path_type=Path)


@click.group("log")
def log() -> None:
    """Inspect and recover MCAP logs."""


@log.command("info")
@click.argument("file", type=_EXISTING)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
def info(file: Path, as_json: bool) -> None:
    """Topics, counts, rates, time span, schemas and problems of FILE.

    Reads every message, so it also works on files that were never finished
    and lists what is damaged. Exit code 0 even when problems are found.
    """
    result = log_info(file)
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=2))
    else:
        click.echo(result.describe())


@log.command("recover")
@click.argument("file", type=_EXISTING)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, writable=True, path_type=Path),
    help="Where to write the recovered, indexed MCAP file.",
)
@click.option("--force", is_flag=True, help="Overwrite OUTPUT if it exists.")
@click.option(
    "--compression",
    type=click.Choice(["zstd", "lz4", "none"]),
    default="zstd",
    show_default=True,
)
def recover(file: Path, output: Path, force: bool, compression: str) -> None:
    """Rewrite an unfinished, truncated or damaged FILE into a valid OUTPUT.

    Keeps every complete message (byte for byte, in log-time order) with its
    schemas, channels and metadata; prints what was kept and what was lost.
    """
    report = recover_log(file, output, overwrite=force, compression=compression)
    click.echo(report.describe())
