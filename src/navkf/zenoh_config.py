"""Zenoh session settings for the service and its clients: validation, config, opening.

One validation for every endpoint navkf is given (``[zenoh] listen/connect``,
``navkf run --listen/--connect``, ``navkf echo --connect``,
:class:`navkf.client.Client`): :func:`endpoint_problems` then, for what passes
it, zenoh's own parse of the whole session config (:func:`settings_problems`).
Both say what is wrong in one line per problem, never zenoh's Rust debug text.

Every :class:`zenoh.ZError` raised here is re-raised as
:class:`~navkf.errors.TransportError`.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import logging
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

import zenoh

from navkf.errors import ConfigError, TransportError

__all__ = [
    "DEFAULT_ENDPOINT",
    "ZenohSettings",
    "check_settings",
    "endpoint_problems",
    "key_expr_problem",
    "open_session",
    "session_config",
    "settings_problems",
    "zenoh_errors",
]

log = logging.getLogger("navkf.zenoh")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where ``navkf run`` listens and clients connect unless told otherwise."""

_ENDPOINT_RE = re.compile(
    r"^(?P<proto>[a-z0-9]+)/(?P<host>\[[^\]]+\]|[^:/?#\[\]]+):(?P<port>\d+)(?P<rest>[?#].*)?$"
)
_RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """The ``[zenoh]`` table (or a client's arguments).

    With ``config_file`` the file is used as-is; only the keys of ``explicit``
    (mode/listen/connect the user set in TOML or by flag) are applied on top.
    """

    config_file: Path | None = None
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    explicit: frozenset[str] = frozenset()


def endpoint_problems(endpoints: Iterable[str], where: str, *, listen: bool) -> list[str]:
    """One line per endpoint that is not ``<proto>/<host>:<port>`` (port 1..65535).

    A listen endpoint on an unspecified address (``0.0.0.0``, ``[::]``) is
    refused too: navkf listens on one address; exposing it is a deliberate
    choice made in a zenoh config file.
    """
    problems: list[str] = []
    for i, endpoint in enumerate(endpoints):
        match = _ENDPOINT_RE.match(endpoint) if isinstance(endpoint, str) else None
        if match is None:
            problems.append(
                f"{where}[{i}]: {endpoint!r} is not an endpoint like '{DEFAULT_ENDPOINT}'"
            )
            continue
        if not 1 <= int(match["port"]) <= 65535:
            problems.append(f"{where}[{i}]: {endpoint!r}: port must be in 1..65535")
            continue
        host = match["host"].strip("[]")
        try:
            address = ipaddress.ip_address(host)
        except ValueError:
            continue  # a host name: zenoh resolves it
        if listen and address.is_unspecified:
            problems.append(
                f"{where}[{i}]: {endpoint!r} listens on every interface; navkf listens on one "
                "address (127.0.0.1 by default); use zenoh.config_file to expose it deliberately"
            )
    return problems


def settings_problems(settings: ZenohSettings, where: str = "zenoh") -> list[str]:
    """Every problem of ``settings``, one line each: endpoints, config file, zenoh's parse.

    ``where`` prefixes each key (``zenoh.listen[0]: ...``); ``""`` for a client's arguments.
    """
    dot = f"{where}." if where else ""
    problems = endpoint_problems(settings.listen, f"{dot}listen", listen=True)
    problems += endpoint_problems(settings.connect, f"{dot}connect", listen=False)
    if settings.config_file is not None and not settings.config_file.is_file():
        problems.append(f"{dot}config_file: {str(settings.config_file)!r} is not a readable file")
    if not problems:
        try:
            session_config(settings)
        except TransportError as exc:
            problems.append(f"{where}: {exc}" if where else str(exc))
    return problems


def check_settings(settings: ZenohSettings, where: str = "zenoh") -> None:
    """:class:`ConfigError` listing :func:`settings_problems`, if any."""
    problems = settings_problems(settings, where)
    if problems:
        raise ConfigError(problems)


def key_expr_problem(key_expr: str) -> str | None:
    """Why ``key_expr`` is not a Zenoh key expression (zenoh's own words), or None."""
    try:
        zenoh.KeyExpr(key_expr)
    except zenoh.ZError as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return _RUST_LOCATION.sub("", text).rstrip(" .")
    return None


@contextlib.contextmanager
def zenoh_errors(what: str) -> Iterator[None]:
    """Map a :class:`zenoh.ZError` raised inside to :class:`TransportError` (``what`` failed)."""
    try:
        yield
    except zenoh.ZError as exc:
        text = str(exc).strip()
        first = text.splitlines()[0] if text else type(exc).__name__
        # drop zenoh's Rust source locations (" at /root/.cargo/.../tcp.rs:61.")
        first = _RUST_LOCATION.sub("", first).rstrip(" .")
        raise TransportError(f"{what}: {first}") from exc


def _default_json5() -> str:
    return resources.files("navkf").joinpath("zenoh-default.json5").read_text("utf-8")


def session_config(settings: ZenohSettings) -> zenoh.Config:
    """The :class:`zenoh.Config` of ``settings``.

    Without ``config_file``: navkf's default (no multicast scouting) with
    ``mode``/``listen``/``connect``. With it: the user's file as-is, plus only
    the keys the user set explicitly.
    """
    if settings.config_file is not None:
        with zenoh_errors(f"zenoh config file {settings.config_file}"):
            config = zenoh.Config.from_file(str(settings.config_file))
        keys = settings.explicit
        if config.get_json("scouting/multicast/enabled") != "false":
            log.warning(
                "%s does not set scouting/multicast/enabled: false; zenoh's default "
                "multicast scouting is then ON",
                settings.config_file,
            )
    else:
        with zenoh_errors("navkf default zenoh config"):
            config = zenoh.Config.from_json5(_default_json5())
        keys = frozenset(("mode", "listen", "connect"))
    with zenoh_errors("zenoh config"):
        if "mode" in keys:
            config.insert_json5("mode", json.dumps(settings.mode))
        if "listen" in keys:
            config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if "connect" in keys:
            config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    return config


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session (:class:`TransportError` if it cannot)."""
    config = session_config(settings)
    with zenoh_errors("cannot open zenoh session"):
        return zenoh.open(config)
