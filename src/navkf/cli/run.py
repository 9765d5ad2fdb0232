"""``navkf run``: the real-time estimator service (daemon)."""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import click

from navkf.cli.flags import input_file, seed_option
from navkf.core.samples import Estimate, Status
from navkf.sim.profiles import PROFILES

if TYPE_CHECKING:
    from navkf.service.daemon import Service

__all__ = ["run"]


class _LiveLine:
    """One status line on a terminal, rewritten in place every second."""

    def __init__(self, vehicle: str) -> None:
        self.vehicle = vehicle
        self.shown = False

    def __call__(self, status: Status, estimate: Estimate | None) -> None:
        parts = [self.vehicle, status.status]
        if estimate is not None:
            parts.append(
                f"#{estimate.seq} p {estimate.position_m:+9.3f} m ±{estimate.position_std_m:.3f}"
                f"  v {estimate.velocity_mps:+7.3f} m/s  b {estimate.accel_bias_mps2:+.4f} m/s²"
            )
        for name, src in status.sources.items():
            parts.append(f"{name} {src.get('rate_hz', 0.0):.1f} Hz")
        drops = sum(status.counters.get(k, 0) for k in ("bus_dropped", "log_dropped"))
        if drops:
            parts.append(f"dropped {drops}")
        self._write("\r\x1b[K" + "  ".join(parts))
        self.shown = True

    def filter(self, record: logging.LogRecord) -> bool:
        """As a logging filter: wipe the live line so a log line starts clean."""
        if self.shown:
            self._write("\r\x1b[K")
            self.shown = False
        return True

    def end(self) -> None:
        if self.shown:
            self._write("\n")

    @staticmethod
    def _write(text: str) -> None:
        # the terminal may be gone (closed: SIGHUP, then EIO): the daemon finishes regardless
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.write(text)
            sys.stderr.flush()


@click.command("run")
@click.option(
    "--config",
    "config_path",
    type=input_file,
    metavar="FILE",
    help="TOML configuration (default: the embedded one: live simulator, loopback).",
)
@click.option(
    "--check",
    is_flag=True,
    help="Validate the configuration, print the effective one (TOML) and exit.",
)
@click.option("--vehicle", help="Vehicle name: Zenoh keys navkf/<vehicle>/...")
@click.option(
    "--log-dir", type=click.Path(file_okay=False), metavar="DIR", help="Folder for the MCAP log."
)
@click.option("--no-log", is_flag=True, help="Do not write an MCAP log.")
@click.option(
    "--zenoh-config",
    type=input_file,
    metavar="FILE",
    help="Zenoh JSON5 session config, used as-is.",
)
@click.option("--mode", type=click.Choice(["peer", "client", "router"]), help="Zenoh mode.")
@click.option("--listen", multiple=True, help="Zenoh listen endpoint (repeatable).")
@click.option("--connect", multiple=True, help="Zenoh connect endpoint (repeatable).")
@click.option(
    "--foxglove",
    is_flag=True,
    help="Serve the live view to Foxglove (WebSocket, [foxglove] listen; default 127.0.0.1:8765).",
)
@click.option(
    "--foxglove-listen",
    metavar="HOST:PORT",
    help="Where the Foxglove WebSocket server listens (implies --foxglove).",
)
@click.option(
    "--ros2",
    is_flag=True,
    help="Also be a ROS 2 node on rmw_zenoh's keys: ~/odometry, ~/accel_bias, ~/status "
    "([ros2] table; docs/ros2.md).",
)
@click.option(
    "--duration",
    "duration_s",
    type=float,
    metavar="S",
    help="Stop after this many seconds (tests, benchmarks).",
)
@click.option(
    "--sim-profile", type=click.Choice(sorted(PROFILES)), help="Motion profile of every sim source."
)
@seed_option("--sim-seed", help="Seed of every sim source.")
@click.option(
    "--sim-aid-rate",
    "sim_aid_rate_hz",
    type=float,
    metavar="HZ",
    help="Aid rate of every sim source; must divide its accelerometer rate.",
)
@click.option(
    "--sim-duration",
    "sim_duration_s",
    type=float,
    metavar="S",
    help="Simulated seconds, then the sim source ends.",
)
@click.option("-q", "--quiet", is_flag=True, help="Warnings and errors only.")
@click.option(
    "-v",
    "--verbose",
    is_flag=True,
    help="Also the libraries' own log lines (python-can, cantools...): navkf's only by default.",
)
def run(
    config_path: Path | None,
    check: bool,
    vehicle: str | None,
    log_dir: str | None,
    no_log: bool,
    zenoh_config: Path | None,
    mode: str | None,
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    foxglove: bool,
    foxglove_listen: str | None,
    ros2: bool,
    duration_s: float | None,
    sim_profile: str | None,
    sim_seed: int | None,
    sim_aid_rate_hz: float | None,
    sim_duration_s: float | None,
    quiet: bool,
    verbose: bool,
) -> None:
    """Run the estimator service.

    Reads samples from the configured sources (by default the built-in
    simulator, in real time), publishes every estimate on Zenoh key
    navkf/<vehicle>/estimate and a status on navkf/<vehicle>/status at 1 Hz,
    and logs inputs, estimates and status to MCAP. Stops cleanly on SIGINT,
    SIGTERM or SIGHUP. Watch it with `navkf echo`, or live in Foxglove with --foxglove.
    With --ros2 it is also a ROS 2 node that rmw_zenoh_cpp machines on the same
    Zenoh network see (`ros2 topic echo /<vehicle>/navkf/odometry`).
    """
    from navkf.config.service import Overrides, load_config
    from navkf.config.toml import dump_toml

    sim: dict[str, Any] = {
        key: value
        for key, value in (
            ("profile", sim_profile),
            ("seed", sim_seed),
            ("aid_rate_hz", sim_aid_rate_hz),
            ("duration_s", sim_duration_s),
        )
        if value is not None
    }
    overrides = Overrides(
        vehicle=vehicle,
        log_dir=log_dir,
        no_log=no_log,
        zenoh_config=None if zenoh_config is None else str(zenoh_config),
        mode=mode,
        listen=listen or None,
        connect=connect or None,
        sim=sim,
        duration_s=duration_s,
        foxglove=foxglove,
        foxglove_listen=foxglove_listen,
        ros2=ros2,
    )
    config = load_config(config_path, overrides)
    if check:
        click.echo(dump_toml(config.table), nl=False)
        click.echo("navkf run: configuration OK", err=True)
        return

    # navkf's own one-line messages; a library's (python-can's "Created a socket" on every
    # bus reopen...) only with -v: a warning of theirs is still shown
    level = logging.WARNING if quiet else logging.INFO
    logging.basicConfig(
        stream=sys.stderr,
        format="%(message)s" if not verbose else "%(name)s: %(message)s",
        level=level if verbose else logging.WARNING,
    )
    logging.getLogger("navkf").setLevel(level)
    # Handlers before the slow part (importing Zenoh, building the service): a SIGTERM
    # from systemd or a Ctrl-C there is a clean stop too, not a kill or "aborted".
    stop_requested = False
    service: Service | None = None

    def on_signal(signum: int, frame: FrameType | None) -> None:
        nonlocal stop_requested
        stop_requested = True
        if service is not None:
            service.request_stop()

    # SIGHUP (the terminal of a `navkf run &` closed) is a stop too: the log is finished
    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    previous = {sig: signal.signal(sig, on_signal) for sig in stops}
    live = _LiveLine(config.vehicle) if sys.stderr.isatty() and not quiet else None
    try:
        from navkf.service.daemon import Service

        service = Service(config, on_status=live)
        if stop_requested:
            logging.getLogger("navkf.service").info("navkf run: stopped before it started")
            return
        if live is not None:
            for log_handler in logging.getLogger().handlers:
                log_handler.addFilter(live)
        service.run()
    finally:
        if live is not None:
            live.end()
        for sig, old in previous.items():
            signal.signal(sig, old)
