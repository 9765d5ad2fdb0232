"""The ``navkf`` command line.

Subcommands live one per module in this package and are imported only when
invoked (``navkf --help`` stays fast and never imports Zenoh or matplotlib).
:func:`main` maps every :class:`~navkf.errors.NavkfError` (and every ``OSError``: a
file or folder the system refused) to one line on stderr: exit code 2 for
configuration/usage problems, 1 for the rest (the
README's exit-code table; the shared flags and rules are in
:mod:`navkf.cli.flags`).
"""

from __future__ import annotations

import importlib
import importlib.util
import signal
import sys
import threading
from types import FrameType
from typing import Any

import click

from navkf import __version__
from navkf.errors import ConfigError, NavkfError

__all__ = ["cli", "main"]

# command name → (module, attribute, one-line help shown by `navkf --help`)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "demo": ("navkf.cli.demo", "demo", "Run the seed scenario through all four approaches; plots."),
    "run": ("navkf.cli.run", "run", "Run the estimator service (daemon)."),
    "echo": ("navkf.cli.echo", "echo", "Print estimates published over Zenoh."),
    "sim": ("navkf.cli.sim", "sim", "Simulate the seed scenario to a log or a vehicle link."),
    "replay": (
        "navkf.cli.replay",
        "replay",
        "Re-run a log (MCAP, tlog, ULog, .bin, CAN) through the filter.",
    ),
    "report": (
        "navkf.cli.report",
        "report",
        "Plot a log: estimates, σ bands, errors, the autopilot's own.",
    ),
    "log": ("navkf.cli.log", "log", "Inspect, recover and convert logs."),
    "identify": ("navkf.cli.identify", "identify", "Accelerometer noise from a static log."),
    "tune": ("navkf.cli.tune", "tune", "Noise parameters from flight logs (max. likelihood)."),
    "health": ("navkf.cli.health", "health", "Ask a running service whether it is healthy."),
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return [name for name in COMMANDS if self._available(name)]

    @staticmethod
    def _available(name: str) -> bool:
        module, _, _ = COMMANDS[name]
        return importlib.util.find_spec(module) is not None

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS or not self._available(cmd_name):
            return None
        module, attr, _ = COMMANDS[cmd_name]
        command: click.Command = getattr(importlib.import_module(module), attr)
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][2]) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="navkf")
def cli() -> None:
    """navkf: closed-loop error-state Kalman filter for 1-D navigation.

    Position, velocity and accelerometer bias from a 100 Hz accelerometer and
    an absolute position aid; live over Zenoh, logged to MCAP, replayable.
    """


class Terminated(BaseException):
    """SIGTERM, raised where the program is so that it unwinds like Ctrl-C does."""


def _terminate(signum: int, frame: FrameType | None) -> None:
    raise Terminated


def main(argv: list[str] | None = None) -> Any:
    """Console entry point: no traceback for a user mistake.

    SIGTERM unwinds every command as SIGINT does (a replay removes its half-written
    output, ...) and exits 143; ``navkf run`` and ``navkf sim`` install their own
    handlers (they finish their files).
    """
    if (
        threading.current_thread() is threading.main_thread()
        and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    ):
        signal.signal(signal.SIGTERM, _terminate)
    try:
        return cli.main(args=argv, prog_name="navkf", standalone_mode=False)
    except Terminated:
        click.echo("navkf: terminated", err=True)
        sys.exit(143)
    except click.exceptions.Abort:
        click.echo("navkf: aborted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except ConfigError as exc:
        for problem in exc.problems:
            click.echo(f"navkf: config error: {problem}", err=True)
        sys.exit(2)
    except NavkfError as exc:
        click.echo(f"navkf: error: {exc}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        sys.exit(130)
    except BrokenPipeError:
        sys.exit(0)
    except OSError as exc:
        # a file or folder the system refused (read-only, full, permission): what and why,
        # one line; the outputs are checked before the work starts (cli.flags), this is
        # the backstop for whatever a command meets later
        where = " → ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
        why = exc.strerror or str(exc) or type(exc).__name__
        click.echo(f"navkf: error: {where}: {why}" if where else f"navkf: error: {why}", err=True)
        sys.exit(1)
