"""``navkf echo``: print estimates (or statuses) published by ``navkf run``."""

from __future__ import annotations

import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import click

from navkf.errors import NavkfError
from navkf.samples import Estimate, Status

__all__ = ["echo", "format_line"]

_WALL_EPOCH_NS = 10**18  # stamps past 2001: sensor time is wall-clock time


def _stamp(stamp_ns: int) -> str:
    if stamp_ns >= _WALL_EPOCH_NS:
        when = datetime.fromtimestamp(stamp_ns / 1e9, tz=UTC)
        return when.strftime("%H:%M:%S.") + f"{when.microsecond // 1000:03d}Z"
    return f"t {stamp_ns * 1e-9:.3f} s"


def format_line(vehicle: str, sample: Estimate | Status, rate_hz: float | None = None) -> str:
    """The compact one-line rendering of an estimate or status."""
    if isinstance(sample, Estimate):
        line = (
            f"{vehicle}  #{sample.seq}  {_stamp(sample.stamp_ns)}"
            f"  p {sample.position_m:+9.3f} m ±{sample.position_std_m:.3f}"
            f"  v {sample.velocity_mps:+7.3f} m/s ±{sample.velocity_std_mps:.3f}"
            f"  b {sample.accel_bias_mps2:+.4f} m/s² ±{sample.accel_bias_std_mps2:.4f}"
            f"  {sample.status}"
        )
    else:
        sources = "  ".join(
            f"{name} {src.get('rate_hz', 0.0):.1f} Hz age {src.get('age_s') or 0.0:.3f} s"
            for name, src in sample.sources.items()
        )
        c = sample.counters
        nis = "" if sample.nis_mean is None else f"  NIS {sample.nis_mean:.2f}"
        line = (
            f"{vehicle}  status {sample.status}  {sources}  in {c.get('inputs', 0)}"
            f"  est {c.get('estimates', 0)}"
            f"  dropped {c.get('bus_dropped', 0)}/{c.get('log_dropped', 0)}{nis}"
        )
    if rate_hz is not None:
        line += f"  {rate_hz:.1f} msg/s"
    return line


@click.command("echo")
@click.option("--vehicle", help="Vehicle name (default: every vehicle, navkf/*/estimate).")
@click.option("--key", "key_expr", help="Zenoh key expression, e.g. 'navkf/*/status'.")
@click.option("--status", "want_status", is_flag=True, help="Status messages instead of estimates.")
@click.option("--count", type=click.IntRange(min=1), help="Exit after this many messages.")
@click.option(
    "--json",
    "as_json",
    is_flag=True,
    help="JSON lines (the payload as published); default when stdout is not a terminal.",
)
@click.option(
    "--connect",
    multiple=True,
    help="Endpoint of the service or a router (repeatable) [default: tcp/127.0.0.1:7447].",
)
@click.option(
    "--zenoh-config",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Zenoh JSON5 session config, used as-is.",
)
@click.option(
    "--timeout",
    "timeout_s",
    type=click.FloatRange(min=0, min_open=True),
    help="Exit with an error after this many seconds without a message.",
)
def echo(
    vehicle: str | None,
    key_expr: str | None,
    want_status: bool,
    count: int | None,
    as_json: bool,
    connect: tuple[str, ...],
    zenoh_config: Path | None,
    timeout_s: float | None,
) -> None:
    """Print estimates published by `navkf run` as they arrive.

    On a terminal: one compact line, rewritten in place. With --json or when
    stdout is not a terminal: one JSON object per line, exactly as published
    (navkf.wire). Ctrl-C exits cleanly.
    """
    from navkf.client import Client, key_for

    if vehicle is not None and key_expr is not None:
        raise click.UsageError("give --vehicle or --key, not both")
    if key_expr is not None and not key_expr.strip():
        raise click.BadParameter("must not be empty", param_hint="--key")
    key = key_expr or key_for(vehicle, "status" if want_status else "estimate")
    live = sys.stdout.isatty() and not as_json
    out = sys.stdout
    shown = 0
    try:
        with Client(connect or None, config_file=zenoh_config) as nk, nk.subscribe(key=key) as sub:
            last = time.monotonic()
            mean_dt: float | None = None
            while count is None or shown < count:
                message = sub.get(0.2)
                now = time.monotonic()
                if message is None:
                    if timeout_s is not None and now - last > timeout_s:
                        where = ", ".join(nk.endpoints) or str(zenoh_config)
                        raise NavkfError(
                            f"nothing on {key!r} for {timeout_s:g} s (is `navkf run` "
                            f"reachable at {where}?)"
                        )
                    continue
                dt = now - last
                last = now
                mean_dt = dt if mean_dt is None else 0.9 * mean_dt + 0.1 * dt
                rate = 1.0 / mean_dt if mean_dt > 0 else None
                if live:
                    line = format_line(message.vehicle, message.sample, rate)
                    if sub.missed:
                        line += f"  missed {sub.missed}"
                    out.write("\r\x1b[K" + line)
                else:
                    out.write(message.payload.decode("utf-8") + "\n")
                out.flush()
                shown += 1
    except KeyboardInterrupt:
        pass
    finally:
        if live and shown:
            out.write("\n")
            out.flush()
