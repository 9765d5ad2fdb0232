"""The Zenoh connection flags of the subscriber commands (``navkf echo``, ``navkf health``).

One spelling for where to connect and how to prove who this side is:
``--connect``, ``--mode``, ``--zenoh-config``, the mutual-TLS files ``--tls-root-ca``,
``--tls-cert``, ``--tls-key`` (all three or none) and ``--connect-timeout``
(fail with one clear line when no endpoint accepts this session in time — a
refused certificate looks the same). The decorated command receives one
:class:`ClientFlags` as ``zenoh_flags``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

import click

from navkf.cli.flags import input_file
from navkf.config.zenoh import DEFAULT_ENDPOINT, MAX_CONNECT_TIMEOUT_S, TlsFiles

__all__ = ["ClientFlags", "client_flags"]

F = TypeVar("F", bound=Callable[..., Any])

_NAMES = (
    "connect",
    "mode",
    "zenoh_config",
    "tls_root_ca",
    "tls_cert",
    "tls_key",
    "connect_timeout_s",
)


@dataclass(frozen=True, slots=True)
class ClientFlags:
    """What the flags say; :meth:`client_kwargs` is what :class:`navkf.client.Client` takes."""

    connect: tuple[str, ...]
    mode: Literal["peer", "client"] | None
    zenoh_config: Path | None
    tls: TlsFiles | None
    connect_timeout_s: float | None

    def client_kwargs(self) -> dict[str, Any]:
        return {
            "connect": self.connect or None,
            "mode": self.mode,
            "config_file": self.zenoh_config,
            "tls": self.tls,
            "connect_timeout_s": self.connect_timeout_s,
        }

    def where(self, endpoints: tuple[str, ...]) -> str:
        return ", ".join(endpoints) or f"the endpoints of {self.zenoh_config}"


def client_flags(command: F) -> F:
    """Add the connection flags to a click command (as ``zenoh_flags``)."""

    @functools.wraps(command)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        values = {name: kwargs.pop(name) for name in _NAMES}
        tls_files = (values["tls_root_ca"], values["tls_cert"], values["tls_key"])
        given = [f is not None for f in tls_files]
        if any(given) and not all(given):
            raise click.UsageError("give --tls-root-ca, --tls-cert and --tls-key together")
        kwargs["zenoh_flags"] = ClientFlags(
            connect=values["connect"],
            mode=values["mode"],
            zenoh_config=values["zenoh_config"],
            tls=TlsFiles(*tls_files) if all(given) else None,
            connect_timeout_s=values["connect_timeout_s"],
        )
        return command(*args, **kwargs)

    options = [
        click.option(
            "--connect",
            multiple=True,
            help=f"Endpoint of the service or a router (repeatable) [default: {DEFAULT_ENDPOINT}].",
        ),
        click.option(
            "--mode",
            type=click.Choice(["peer", "client"]),
            help="Zenoh mode of this side [default: peer; through a router: client].",
        ),
        click.option(
            "--zenoh-config",
            type=input_file,
            metavar="FILE",
            help="Zenoh JSON5 session config, used as-is.",
        ),
        click.option(
            "--tls-root-ca",
            type=input_file,
            metavar="PEM",
            help="Mutual TLS: the CA that signed the router's and this side's certificates.",
        ),
        click.option(
            "--tls-cert",
            type=input_file,
            metavar="PEM",
            help="Mutual TLS: this side's certificate.",
        ),
        click.option(
            "--tls-key", type=input_file, metavar="PEM", help="Mutual TLS: this side's private key."
        ),
        click.option(
            "--connect-timeout",
            "connect_timeout_s",
            type=click.FloatRange(min=0, min_open=True, max=MAX_CONNECT_TIMEOUT_S),
            metavar="S",
            help="Exit 1 if no endpoint accepts this session within S seconds "
            "(default: keep trying in the background).",
        ),
    ]
    decorated: Callable[..., Any] = wrapper
    for option in reversed(options):
        decorated = option(decorated)
    return decorated  # type: ignore[return-value]
