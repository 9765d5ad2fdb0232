"""Flags and rules shared by the subcommands: one spelling, one range, one overwrite rule.

* Output: ``-o/--out`` everywhere, metavar ``FILE`` or ``DIR``.
* Inputs: must exist and be regular files (:data:`input_file`, the rule of
  :mod:`navkf.util.inputs`): a missing input, a FIFO or a device is a usage
  error, exit code 2, like every other usage error.
* Writable: an output whose folder cannot be written (read-only, no permission) is
  refused before any work, one line, exit code 1 (:func:`check_writable`): the
  same as any other disk error.
* Overwrite: ``--force`` everywhere something is written. Without it a file
  output that exists, or a folder output that exists and is not empty, is a
  usage error (exit 2). With it, only the files the command writes are
  replaced; nothing else in a folder is touched.
* ``--duration`` and ``--aid-rate`` of ``sim`` and ``demo``: the same ranges
  (:data:`MAX_SIM_DURATION_S`, :data:`MAX_AID_RATE_HZ`).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

import click

from navkf.config.ranges import problem
from navkf.errors import NavkfError
from navkf.logs.info import plural
from navkf.util.inputs import not_regular

__all__ = [
    "MAX_AID_RATE_HZ",
    "MAX_SIM_DURATION_S",
    "aid_rate_option",
    "check_out_dir",
    "check_out_file",
    "check_writable",
    "dask_option",
    "duration_option",
    "force_option",
    "in_range",
    "input_file",
    "jobs_option",
    "out_dir_option",
    "out_file_option",
    "plural",
    "seed_option",
    "validated",
]

F = TypeVar("F", bound=Callable[..., Any])

MAX_SIM_DURATION_S = 3600.0
"""Longest simulated run of ``sim`` and ``demo``: 1 h is ≈ 35 MB of log and ≈ 0.7 GB of
demo memory (all four approaches are held in memory). Longer live simulations:
``navkf run --sim-duration S`` (real time, rotating logs)."""

MAX_AID_RATE_HZ = 100.0
"""The accelerometer rate: an aid rate must divide it."""


class _InputFile(click.Path):
    """An existing, readable, regular file (no FIFO to hang on, no device to read forever)."""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        path = super().convert(value, param, ctx)
        why = not_regular(os.fsdecode(path))
        if why:
            self.fail(f"{os.fsdecode(path)!r} {why}", param, ctx)
        return path


input_file = _InputFile(exists=True, dir_okay=False, readable=True, path_type=Path)
"""An input file: missing, not a regular file → usage error, exit 2."""


def out_file_option(help_text: str, *, required: bool = False) -> Callable[[F], F]:
    return click.option(
        "-o",
        "--out",
        "out",
        metavar="FILE",
        required=required,
        type=click.Path(dir_okay=False, path_type=Path),
        help=help_text,
    )


def out_dir_option(help_text: str, **kwargs: Any) -> Callable[[F], F]:
    return click.option(
        "-o",
        "--out",
        "out_dir",
        metavar="DIR",
        type=click.Path(file_okay=False, path_type=Path),
        help=help_text,
        **kwargs,
    )


def force_option(folder: bool = False) -> Callable[[F], F]:
    what = (
        "Write into OUT even if it is not empty (replacing only this command's files)."
        if folder
        else "Overwrite OUT if it exists."
    )
    return click.option("--force", is_flag=True, help=what)


def check_out_file(path: Path, force: bool) -> None:
    """The overwrite rule for a file output (usage error, exit 2, when it is refused)."""
    if path.is_dir():
        raise click.UsageError(f"{path} is a directory, expected a file")
    if path.exists() and not force:
        raise click.UsageError(f"{path} already exists (use --force to overwrite)")
    # no parent folders are created: a mistyped path should fail, not grow a directory tree
    if not path.parent.is_dir():
        why = "is not a directory" if path.parent.exists() else "does not exist"
        raise click.UsageError(f"directory {path.parent} {why}")
    check_writable(path.parent, path)


def check_out_dir(path: Path, force: bool) -> None:
    """The overwrite rule for a folder output: an existing non-empty folder needs --force."""
    if path.exists() and not path.is_dir():
        raise click.UsageError(f"{path} exists and is not a directory")
    if path.is_dir() and not force and any(path.iterdir()):
        raise click.UsageError(f"{path} is not empty (use --force to overwrite what is in it)")
    folder = path
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent  # the folder the output's missing folders are created in
    check_writable(folder, path)


def check_writable(folder: Path, output: Path) -> None:
    """Refuse (:class:`NavkfError`, exit 1) an ``output`` whose ``folder`` cannot be written.

    Tried, not asked: a temporary file is created and removed, because ``os.access``
    says yes to root on a read-only mount or an immutable folder.
    """
    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".navkf-probe-"):
            pass
    except OSError as exc:
        raise NavkfError(
            f"cannot write {output}: {folder}: {exc.strerror or exc} "
            "(-o/--out names somewhere else)"
        ) from exc


def in_range(low: float, high: float, unit: str) -> Callable[..., float | None]:
    """A click callback: ``low < value <= high`` (NaN refused), else a usage error."""

    def check(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
        # `not (low < value <= high)` also refuses NaN
        if value is not None and not (low < value <= high):
            raise click.BadParameter(f"must be > {low:g} and <= {high:g} {unit}, got {value:g}")
        return value

    return check


def duration_option(**kwargs: Any) -> Callable[[F], F]:
    """``--duration S`` of ``sim`` and ``demo``: 0 < S <= :data:`MAX_SIM_DURATION_S`."""
    return click.option(
        "--duration",
        "duration_s",
        type=float,
        metavar="S",
        callback=in_range(0.0, MAX_SIM_DURATION_S, "s"),
        **kwargs,
    )


def aid_rate_option(**kwargs: Any) -> Callable[[F], F]:
    """``--aid-rate HZ`` of ``sim`` and ``demo``: 0 < HZ <= 100, and it must divide 100 Hz."""
    return click.option(
        "--aid-rate",
        "aid_rate_hz",
        type=float,
        metavar="HZ",
        default=1.0,
        show_default=True,
        callback=in_range(0.0, MAX_AID_RATE_HZ, "Hz"),
        help="Position aid rate; must divide the 100 Hz accelerometer rate.",
        **kwargs,
    )


def validated(name: str) -> Callable[..., Any]:
    """A click callback checking a value against its range in :data:`navkf.config.ranges.RANGES`."""

    def check(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
        why = None if value is None else problem(name, value)
        if why is not None:
            raise click.BadParameter(why.removeprefix(f"{name} "))
        return value

    return check


def seed_option(flag: str = "--seed", **kwargs: Any) -> Callable[[F], F]:
    """A simulator seed, in the same range as the ``seed`` key of a ``[sources.*]`` table."""
    return click.option(flag, type=int, metavar="N", callback=validated("seed"), **kwargs)


def jobs_option(what: str) -> Callable[[F], F]:
    return click.option(
        "--jobs",
        type=click.IntRange(1, 256),
        default=1,
        show_default=True,
        metavar="N",
        help=f"Run {what} in N worker processes on this machine.",
    )


def dask_option(what: str) -> Callable[[F], F]:
    return click.option(
        "--dask",
        "dask",
        metavar="tcp://HOST:PORT",
        help=f"Send {what} to this Dask scheduler (needs navkf[cluster]); the workers must "
        "reach the LOG paths.",
    )


def write_filter_outputs(
    text: str,
    out: Path | None,
    plot_dir: Path | None,
    plot: Callable[[Path], Iterable[Path]],
) -> None:
    """Write a fitted [filter] table to ``out`` (else stdout) and the figures to ``plot_dir``."""
    if out is None:
        click.echo(text, nl=False)
    try:
        if out is not None:
            out.write_text(text, encoding="utf-8")
            click.echo(f"  wrote {out}")
        if plot_dir is not None:
            plot_dir.mkdir(parents=True, exist_ok=True)
            for path in plot(plot_dir):
                click.echo(f"  wrote {path}")
    except OSError as exc:
        raise NavkfError(f"cannot write {exc.filename or out}: {exc.strerror or exc}") from exc
