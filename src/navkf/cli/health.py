"""``navkf health``: ask a running ``navkf run`` whether it is alive and estimating.

For container ``HEALTHCHECK``s and monitoring: the answer comes from the
service itself over Zenoh (its liveliness token, then a ``get`` of its
status), never from a process list. Healthy (exit 0): the token exists and
the status answered is not ``invalid``. Anything else is exit 1 with one
line saying what was missing, or why the status is invalid (the service's
standing cause: ``no accelerometer for 26 s; source fc: link lost``). A
filter that is ``degraded`` or ``dead_reckoning`` is healthy here: the service
works, its inputs are poor, and restarting it would not help (the line says the
status and its cause, for alerts).

With ``--config FILE.toml`` (the service's own file) the vehicle, the TLS
files and where to ask come from it: the service's ``listen`` endpoints (the
check then asks the service directly), else its ``connect`` endpoints (the
router). Flags override.
"""

from __future__ import annotations

import time
from pathlib import Path

import click

from navkf.cli.flags import input_file
from navkf.cli.zenoh_flags import ClientFlags, client_flags
from navkf.core.samples import Status
from navkf.errors import ConfigError, NavkfError
from navkf.service.cause import cause_of
from navkf.util.terminal import printable

__all__ = ["health"]

DEFAULT_TIMEOUT_S = 3.0


def _from_config(path: Path, flags: ClientFlags) -> tuple[str, ClientFlags]:
    """The vehicle and where to connect, as the service's config implies (given flags win)."""
    from navkf.config.service import load_config

    config = load_config(path)
    zenoh = config.zenoh
    connect = flags.connect
    if not connect:
        from_file = zenoh.config_file is not None
        listen = () if from_file and "listen" not in zenoh.explicit else zenoh.listen
        connect = listen or (() if from_file and "connect" not in zenoh.explicit else zenoh.connect)
    if not connect and flags.zenoh_config is None:
        raise ConfigError(
            f"{path}: its [zenoh] names no listen or connect endpoint to ask at: give --connect"
        )
    merged = ClientFlags(
        connect=connect,
        # a service that is a router's client: so is its check (two peers behind one router
        # do not reach each other)
        mode=flags.mode or ("client" if zenoh.mode == "client" else None),
        zenoh_config=flags.zenoh_config,
        tls=flags.tls or zenoh.tls,
        # not the service's own connect_timeout_s: a check answers within its --timeout
        connect_timeout_s=flags.connect_timeout_s,
    )
    return config.vehicle, merged


@click.command("health")
@click.option(
    "--config",
    "config_path",
    type=input_file,
    metavar="FILE",
    help="The service's TOML: vehicle, TLS files and where to ask come from it.",
)
@click.option("--vehicle", help="Vehicle name [default: from --config, else demo].")
@click.option(
    "--timeout",
    "timeout_s",
    type=click.FloatRange(min=0, min_open=True, max=60),
    default=DEFAULT_TIMEOUT_S,
    show_default=True,
    metavar="S",
    help="Seconds to wait for the liveliness token, then as many for the status.",
)
@client_flags
def health(
    config_path: Path | None,
    vehicle: str | None,
    timeout_s: float,
    zenoh_flags: ClientFlags,
) -> None:
    """Exit 0 if the service of VEHICLE is alive and its status is not invalid, else 1."""
    from navkf.client import Client

    flags = zenoh_flags
    name = "demo"
    if config_path is not None:
        name, flags = _from_config(config_path, zenoh_flags)
    name = vehicle or name
    kwargs = flags.client_kwargs()
    kwargs["connect_timeout_s"] = flags.connect_timeout_s or timeout_s
    started = time.monotonic()
    with Client(**kwargs) as nk:
        where = flags.where(nk.endpoints)
        if not nk.wait_alive(name, timeout_s=timeout_s):
            raise NavkfError(
                f"health: vehicle {name!r} is not alive at {where} "
                f"(no liveliness token navkf/{name}/alive within {timeout_s:g} s)"
            )
        status = nk.latest(name, "status", timeout_s=timeout_s)
    if not isinstance(status, Status):
        raise NavkfError(
            f"health: vehicle {name!r} is alive but answered no status within {timeout_s:g} s"
        )
    took_ms = (time.monotonic() - started) * 1e3
    estimates = status.counters.get("estimates", 0)
    line = (
        f"navkf health: {printable(name)} status {printable(status.status)}, "
        f"{estimates} estimates, "
        f"answered in {took_ms:.0f} ms"
    )
    why = cause_of(status)
    if status.status == "invalid":
        raise NavkfError(f"health: {printable(name)} status invalid: {printable(why)}")
    if status.status != "ok":
        line += f"; {printable(why)}"
    click.echo(line)
