"""The ``[zenoh]`` section (and a client's arguments): validation, session config, opening.

:meth:`ZenohSettings.from_table` / :meth:`~ZenohSettings.to_table` are the section's TOML;
:class:`navkf.client.Client` and ``navkf echo``/``health`` build the same settings from
their arguments, so both go through the same checks and the same ``zenoh.Config``.

One validation for every endpoint navkf is given (``[zenoh] listen/connect``,
``navkf run --listen/--connect``, ``navkf echo --connect``,
:class:`navkf.client.Client`): :func:`endpoint_problems` then, for what passes
it, zenoh's own parse of the whole session config (:func:`settings_problems`).
Both say what is wrong in one line per problem, never zenoh's Rust debug text.

Security (docs/deployment.md): :class:`TlsFiles` turns on mutual TLS for
every link of the session (both directions: this side checks the peer's
certificate against ``root_ca`` and presents its own), and
``connect_timeout_s`` makes an unanswered or refused connect a clear
:class:`~navkf.errors.TransportError` instead of a silent background retry.
Access control lives on the router (its own JSON5, ``docker/zenohd.json5``).

Every :class:`zenoh.ZError` raised here is re-raised as
:class:`~navkf.errors.TransportError`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import zenoh

from navkf.config.listen import listen_host_problem
from navkf.config.tables import build
from navkf.errors import ConfigError, TransportError
from navkf.util.inputs import TLS, read_input

__all__ = [
    "DEFAULT_ENDPOINT",
    "MAX_CONNECT_TIMEOUT_S",
    "TLS_SCHEMES",
    "TlsFiles",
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
_UNREACHABLE = "Unable to connect to any of"  # zenoh's words when connect/exit_on_failure fires

TLS_SCHEMES = ("tls", "quic")
"""Endpoint protocols that run over TLS (and use :class:`TlsFiles`)."""
MAX_CONNECT_TIMEOUT_S = 3600.0
"""The longest `connect_timeout_s` accepted (an hour: longer means "keep trying")."""


@dataclass(frozen=True, slots=True)
class TlsFiles:
    """PEM files for mutual TLS: the CA that signs every party, this party's certificate and key.

    The same pair serves both directions (zenoh's ``listen_*`` and ``connect_*``); the
    certificate's common name is this party's identity for the router's access control.
    """

    root_ca: Path
    cert: Path
    key: Path

    def problems(self, where: str) -> list[str]:
        """One line per file that is missing or not PEM (zenoh only reads them at open)."""
        out: list[str] = []
        for name in ("root_ca", "cert", "key"):
            path: Path = getattr(self, name)
            try:
                head = read_input(path, TLS, where=f"{where}.{name}")[:4096]
            except ConfigError as exc:
                out.append(str(exc))
                continue
            if b"-----BEGIN " not in head:
                out.append(f"{where}.{name}: {str(path)!r} is not a PEM file")
        return out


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
    tls: TlsFiles | None = None
    connect_timeout_s: float | None = None
    """None: zenoh's default (a peer keeps retrying in the background, a client tries once)."""

    @classmethod
    def from_table(
        cls, table: Mapping[str, Any], explicit: frozenset[str], problems: list[str]
    ) -> ZenohSettings | None:
        """The ``[zenoh]`` section, every problem of it (:func:`settings_problems`) appended.

        ``explicit``: which of mode/listen/connect the user set (over a ``config_file``).
        """
        keys = build(_Keys, table, "zenoh", problems)
        if keys is None:
            return None
        tls = None
        if keys.tls is not None:
            tls = TlsFiles(
                *(Path(p).expanduser() for p in (keys.tls.root_ca, keys.tls.cert, keys.tls.key))
            )
        settings = ZenohSettings(
            Path(keys.config_file).expanduser() if keys.config_file else None,
            keys.mode,
            tuple(keys.listen),
            tuple(keys.connect),
            explicit,
            tls,
            keys.connect_timeout_s,
        )
        problems.extend(settings_problems(settings, "zenoh"))
        return settings

    def to_table(self) -> dict[str, Any]:
        """The effective ``[zenoh]`` table (what ``--check`` prints and a log records)."""
        out: dict[str, Any] = {}
        if self.config_file:
            out["config_file"] = str(self.config_file)
        out |= {"mode": self.mode, "listen": list(self.listen), "connect": list(self.connect)}
        if self.tls:
            out["tls"] = {k: str(getattr(self.tls, k)) for k in ("root_ca", "cert", "key")}
        if self.connect_timeout_s is not None:
            out["connect_timeout_s"] = self.connect_timeout_s
        return out


@dataclass(frozen=True, slots=True)
class _TlsKeys:
    root_ca: str
    cert: str
    key: str


@dataclass(frozen=True, slots=True)
class _Keys:
    """The ``[zenoh]`` keys as TOML spells them (``config_file = ""``: none)."""

    config_file: str = ""
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    tls: _TlsKeys | None = None
    connect_timeout_s: float | None = None


def endpoint_problems(endpoints: Iterable[str], where: str, *, listen: bool) -> list[str]:
    """One line per endpoint that is not ``<proto>/<host>:<port>`` (port 1..65535).

    A listen endpoint that is not loopback or one interface's own address is
    refused too, in any spelling (``0``, ``0x0``, ``[::ffff:0.0.0.0]``:
    :mod:`navkf.config.listen`): exposing every interface is a deliberate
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
        why = listen_host_problem(match["host"]) if listen else None
        if why is not None:
            problems.append(
                f"{where}[{i}]: {endpoint!r}: {why}; navkf listens on loopback or one "
                "interface's own address (127.0.0.1 by default); use zenoh.config_file to "
                "expose it deliberately"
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
    problems += _security_problems(settings, dot)
    if not problems:
        try:
            session_config(settings)
        except TransportError as exc:
            problems.append(f"{where}: {exc}" if where else str(exc))
    return problems


def _scheme(endpoint: str) -> str:
    return endpoint.split("/", 1)[0]


def _security_problems(settings: ZenohSettings, dot: str) -> list[str]:
    """TLS files, endpoint schemes that match them, the connect timeout's range."""
    problems: list[str] = []
    timeout = settings.connect_timeout_s
    if timeout is not None and not 0 < timeout <= MAX_CONNECT_TIMEOUT_S:
        problems.append(
            f"{dot}connect_timeout_s: {timeout!r} must be > 0 and <= {MAX_CONNECT_TIMEOUT_S:g} s"
        )
    named = [
        (f"{dot}{kind}[{i}]", endpoint)
        for kind, endpoints in (("listen", settings.listen), ("connect", settings.connect))
        for i, endpoint in enumerate(endpoints)
        if kind in settings.explicit or settings.config_file is None
        # one problem per endpoint: a malformed or wildcard one is already reported
        if not endpoint_problems([endpoint], "", listen=kind == "listen")
    ]
    if settings.tls is not None:
        problems += settings.tls.problems(f"{dot}tls")
        # with certificates configured, a plain tcp/ link would still carry estimates in clear
        problems += [
            f"{where}: {endpoint!r} is not encrypted; with {dot}tls use tls/<host>:<port>"
            for where, endpoint in named
            if _scheme(endpoint) not in TLS_SCHEMES
        ]
    elif settings.config_file is None:
        problems += [
            f"{where}: {endpoint!r} needs {dot}tls (root_ca, cert, key): mutual TLS only"
            for where, endpoint in named
            if _scheme(endpoint) in TLS_SCHEMES
        ]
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
    return resources.files("navkf.config").joinpath("zenoh-default.json5").read_text("utf-8")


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
        if settings.tls is not None:
            _insert_tls(config, settings.tls)
        if settings.connect_timeout_s is not None:
            # fail the open (a clear error) rather than retry unseen in the background
            config.insert_json5("connect/timeout_ms", str(round(settings.connect_timeout_s * 1e3)))
            config.insert_json5("connect/exit_on_failure", "true")
    return config


def _insert_tls(config: zenoh.Config, tls: TlsFiles) -> None:
    """Mutual TLS both ways; the ``connect`` side must set ``enable_mtls`` too or it sends no
    certificate, and it checks the listener's certificate names the host it dialled."""
    base = "transport/link/tls"
    for key, value in (
        ("root_ca_certificate", tls.root_ca),
        ("listen_certificate", tls.cert),
        ("listen_private_key", tls.key),
        ("connect_certificate", tls.cert),
        ("connect_private_key", tls.key),
    ):
        config.insert_json5(f"{base}/{key}", json.dumps(str(value)))
    config.insert_json5(f"{base}/enable_mtls", "true")
    config.insert_json5(f"{base}/verify_name_on_connect", "true")


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session (:class:`TransportError` if it cannot)."""
    config = session_config(settings)
    try:
        with zenoh_errors("cannot open zenoh session"):
            return zenoh.open(config)
    except TransportError as exc:
        cause = exc.__cause__
        if settings.connect_timeout_s is None or _UNREACHABLE not in str(cause):
            raise
        raise TransportError(_refused(settings)) from cause


def _refused(settings: ZenohSettings) -> str:
    """The one line for ``connect/exit_on_failure``: nobody answered, or the TLS handshake
    failed (zenoh does not tell them apart; the hint names what to check)."""
    endpoints = ", ".join(settings.connect) or "the connect endpoints of the config file"
    secure = settings.tls is not None or any(_scheme(e) in TLS_SCHEMES for e in settings.connect)
    hint = (
        "the router is down or refused this certificate (signed by another CA, or expired), "
        "or the router's certificate does not name the host"
        if secure
        else "is the router or `navkf run` up and listening there?"
    )
    return (
        f"cannot connect to {endpoints} within {settings.connect_timeout_s:g} s: "
        f"no session established ({hint})"
    )
