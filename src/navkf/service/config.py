"""The ``navkf run`` configuration: embedded default TOML, the user's file, then flags.

:func:`load_config` merges three layers (later wins): the packaged
``default.toml``; the user's ``--config FILE.toml`` (its ``[sources]``, if any,
*replaces* the default simulator source; other sections merge key by key);
command-line :class:`Overrides`. Everything is then validated at once and every
problem, unknown keys included, becomes one line of a
:class:`~navkf.errors.ConfigError` — nothing has started yet.

``[filter]`` is parsed by :mod:`navkf.config.filter` (shared with
``navkf replay``), ``[zenoh]`` validated by :mod:`navkf.config.zenoh` (shared
with ``navkf echo`` and the client), TOML read and written by
:mod:`navkf.config.toml`.
"""

from __future__ import annotations

import ipaddress
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from navkf.config.filter import build_pipeline, filter_table
from navkf.config.ranges import RANGES
from navkf.config.tables import build
from navkf.config.toml import read_toml
from navkf.config.zenoh import TlsFiles, ZenohSettings, settings_problems
from navkf.drivers import make_driver
from navkf.errors import ConfigError
from navkf.listen_address import listen_host_problem
from navkf.paths import state_dir
from navkf.pipeline import PipelineConfig
from navkf.ros2.graph import name_problem, namespace_problem

__all__ = [
    "FoxgloveSettings",
    "LogSettings",
    "Overrides",
    "Ros2Settings",
    "ServiceConfig",
    "SourceSpec",
    "default_log_dir",
    "load_config",
]

SECTIONS = ("vehicle", "sources", "filter", "zenoh", "log", "bus", "foxglove", "ros2")

_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
MAX_NAME_CHARS = 64
"""Longest vehicle or source name: log file names hold it (a file name has at most 255 bytes)."""
_ZENOH_EXPLICIT = ("mode", "listen", "connect")


# -- typed settings ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SourceSpec:
    """One ``[sources.<name>]`` table: a driver name and its options."""

    name: str
    driver: str
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class LogSettings:
    """The ``[log]`` table (``rotate_*`` = inf: never rotate on that criterion)."""

    enabled: bool = True
    dir: Path = Path()
    rotate_mb: float = math.inf
    rotate_s: float = math.inf
    queue_size: int = 8192
    truth: bool = True
    fsync: Literal["never", "chunk"] = "never"

    @property
    def rotate_bytes(self) -> int | None:
        """The writer's size limit (None: never rotate by size)."""
        return None if math.isinf(self.rotate_mb) else round(self.rotate_mb * 1e6)

    @property
    def rotate_after_s(self) -> float | None:
        """The writer's time limit (None: never rotate by time)."""
        return None if math.isinf(self.rotate_s) else self.rotate_s


@dataclass(frozen=True, slots=True)
class FoxgloveSettings:
    """The ``[foxglove]`` table: the live-view WebSocket server (off by default)."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 8765

    @property
    def listen(self) -> str:
        """``host:port`` as written in the config (IPv6 in brackets)."""
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


@dataclass(frozen=True, slots=True)
class Ros2Settings:
    """The ``[ros2]`` table: the daemon as a ROS 2 node on rmw_zenoh's keys (off by default).

    ``namespace`` is the effective one: absolute (``/`` or ``/a/b``), the
    config's ``""`` already replaced by ``/<vehicle name>``.
    """

    enabled: bool = False
    domain_id: int = 0
    namespace: str = "/demo"
    node_name: str = "navkf"
    frame_id: str = "map"
    child_frame_id: str = "base_link"


@dataclass(frozen=True, slots=True)
class ServiceConfig:
    """Everything ``navkf run`` needs, validated. ``table`` is the effective TOML."""

    vehicle: str
    sources: tuple[SourceSpec, ...]
    pipeline: PipelineConfig
    zenoh: ZenohSettings
    log: LogSettings
    bus_size: int
    duration_s: float | None = None
    source_path: Path | None = None
    table: dict[str, Any] = field(default_factory=dict)
    foxglove: FoxgloveSettings = FoxgloveSettings()
    ros2: Ros2Settings = Ros2Settings()


@dataclass(frozen=True, slots=True)
class Overrides:
    """Command-line flags; ``None`` leaves the config value alone."""

    vehicle: str | None = None
    log_dir: str | None = None
    no_log: bool = False
    zenoh_config: str | None = None
    mode: str | None = None
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    sim: dict[str, Any] = field(default_factory=dict)
    duration_s: float | None = None
    foxglove: bool = False
    foxglove_listen: str | None = None
    ros2: bool = False


# -- the sections as dataclasses, so `build` checks keys and types ------------------------------
@dataclass(frozen=True, slots=True)
class _VehicleTable:
    name: str = "demo"


@dataclass(frozen=True, slots=True)
class _TlsTable:
    root_ca: str
    cert: str
    key: str


@dataclass(frozen=True, slots=True)
class _ZenohTable:
    config_file: str = ""
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    tls: _TlsTable | None = None
    connect_timeout_s: float | None = None


@dataclass(frozen=True, slots=True)
class _LogTable:
    enabled: bool = True
    dir: str = ""
    rotate_mb: float = math.inf
    rotate_s: float = math.inf
    queue_size: int = 8192
    truth: bool = True
    fsync: Literal["never", "chunk"] = "never"


@dataclass(frozen=True, slots=True)
class _BusTable:
    size: int = 4096


@dataclass(frozen=True, slots=True)
class _FoxgloveTable:
    enabled: bool = False
    listen: str = "127.0.0.1:8765"


@dataclass(frozen=True, slots=True)
class _Ros2Table:
    enabled: bool = False
    domain_id: int = 0
    namespace: str = ""
    node_name: str = "navkf"
    frame_id: str = "map"
    child_frame_id: str = "base_link"


def _ros2_settings(table: _Ros2Table, vehicle: str, problems: list[str]) -> Ros2Settings | None:
    """The ``[ros2]`` names checked as ROS 2 checks them; ``""`` namespace = ``/<vehicle>``."""
    before = len(problems)  # domain_id: its range is checked by `build` (validation.RANGES)
    namespace = table.namespace or f"/{vehicle}"
    why = namespace_problem(namespace)
    if why is not None and (table.enabled or table.namespace):  # the derived one only matters on
        hint = (
            f' (the default is "/<vehicle name>": vehicle {vehicle!r} is no ROS 2 name, '
            "so set [ros2] namespace)"
            if not table.namespace
            else ""
        )
        problems.append(f"ros2.namespace: {why}{hint}")
    why = name_problem(table.node_name)
    if why is not None:
        problems.append(f"ros2.node_name: {why}")
    for key in ("frame_id", "child_frame_id"):
        value = getattr(table, key)
        if not value or any(c.isspace() for c in value):
            problems.append(f"ros2.{key}: {value!r}: a frame id is a non-empty word")
    if len(problems) > before:
        return None
    return Ros2Settings(
        table.enabled,
        table.domain_id,
        namespace,
        table.node_name,
        table.frame_id,
        table.child_frame_id,
    )


def _foxglove_listen(value: str, where: str, problems: list[str]) -> tuple[str, int] | None:
    """``HOST:PORT`` → (host, port): an IP literal (IPv6 in brackets) or ``localhost``.

    Port 0 lets the system pick one (the start line says which). Wildcard
    addresses are refused as for Zenoh: the server has no authentication, so
    exposing it is a deliberate choice of one interface's address.
    """
    host, sep, port_text = value.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        host = ""  # an IPv6 address without brackets: ambiguous with the port
    why = None
    if not sep or not host or not port_text.isdigit() or int(port_text) > 65535:
        why = "expected HOST:PORT, e.g. 127.0.0.1:8765 or [::1]:8765 (port 0..65535)"
    elif host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            why = f"host {host!r} is not an IP address or localhost"
        else:
            why = listen_host_problem(host)
            if why is not None:
                why += (
                    "; name loopback or one interface's address "
                    "(the live view has no authentication)"
                )
    if why is not None:
        problems.append(f"{where}: {value!r}: {why}")
        return None
    return host, int(port_text)


# -- layers --------------------------------------------------------------------------------------
def _default_table() -> dict[str, Any]:
    text = resources.files("navkf.service").joinpath("default.toml").read_text("utf-8")
    return tomllib.loads(text)


def _merge(default: dict[str, Any], user: dict[str, Any], problems: list[str]) -> dict[str, Any]:
    merged = {k: (dict(v) if isinstance(v, dict) else v) for k, v in default.items()}
    for key, value in user.items():
        if key not in SECTIONS:
            problems.append(f"{key}: unknown section (known: {', '.join(SECTIONS)})")
            continue
        if not isinstance(value, dict):
            problems.append(f"{key}: expected a table [{key}], got {type(value).__name__}")
            continue
        if key == "sources":
            merged[key] = dict(value)
        else:
            merged[key] = {**merged.get(key, {}), **value}
    return merged


def _apply_overrides(table: dict[str, Any], ov: Overrides, problems: list[str]) -> None:
    if ov.vehicle is not None:
        table["vehicle"]["name"] = ov.vehicle
    if ov.log_dir is not None:
        table["log"]["dir"] = ov.log_dir
    if ov.no_log:
        table["log"]["enabled"] = False
    zenoh = table["zenoh"]
    if ov.zenoh_config is not None:
        zenoh["config_file"] = ov.zenoh_config
    if ov.mode is not None:
        zenoh["mode"] = ov.mode
    if ov.listen is not None:
        zenoh["listen"] = list(ov.listen)
    if ov.connect is not None:
        zenoh["connect"] = list(ov.connect)
    if ov.foxglove or ov.foxglove_listen is not None:
        table.setdefault("foxglove", {})["enabled"] = True
    if ov.foxglove_listen is not None:
        table.setdefault("foxglove", {})["listen"] = ov.foxglove_listen
    if ov.ros2:
        table.setdefault("ros2", {})["enabled"] = True
    if ov.sim:
        sims = [
            t
            for t in table.get("sources", {}).values()
            if isinstance(t, dict) and t.get("driver") == "sim"
        ]
        if not sims:
            flags = ", ".join(f"--sim-{k.replace('_', '-')}" for k in ov.sim)
            problems.append(f'{flags}: no [sources.<name>] with driver = "sim" to apply it to')
        for source in sims:
            source.update(ov.sim)


# -- semantic checks -----------------------------------------------------------------------------
def _check_name(value: str, where: str, problems: list[str]) -> None:
    if len(value) > MAX_NAME_CHARS:
        problems.append(
            f"{where}: a name of {len(value)} characters; at most {MAX_NAME_CHARS} "
            "(it becomes a Zenoh key chunk and part of file names)"
        )
    elif not _NAME_RE.match(value):
        problems.append(
            f"{where}: {value!r} is not a valid name (letters, digits, '_', '-', '.'; "
            "it becomes a Zenoh key chunk)"
        )


def default_log_dir() -> Path:
    """Where logs go when ``log.dir`` is empty.

    ``$STATE_DIRECTORY/logs`` under systemd (``StateDirectory=navkf``), else
    ``$XDG_STATE_HOME/navkf/logs``, else ``~/.local/state/navkf/logs``.
    """
    return state_dir() / "logs"


def _check_sources(
    sources: Any, problems: list[str]
) -> tuple[list[SourceSpec], dict[str, dict[str, Any]]]:
    specs: list[SourceSpec] = []
    effective: dict[str, dict[str, Any]] = {}
    if not isinstance(sources, dict) or not sources:
        problems.append("sources: at least one [sources.<name>] table with a driver is required")
        return specs, effective
    for name, table in sources.items():
        where = f"sources.{name}"
        if not isinstance(table, dict):
            problems.append(f"{where}: expected a table, got {type(table).__name__}")
            continue
        _check_name(name, where, problems)
        driver = table.get("driver")
        if not isinstance(driver, str):
            problems.append(f'{where}.driver: required, a driver name such as "sim"')
            continue
        options = {k: v for k, v in table.items() if k != "driver"}
        try:
            instance = make_driver(driver, source=name, **options)
        except ConfigError as exc:
            problems.extend(p if p.startswith(where) else f"{where}: {p}" for p in exc.problems)
            continue
        except (TypeError, ValueError) as exc:
            problems.append(f"{where}: {exc}")
            continue
        except ImportError as exc:
            problems.append(f"{where}: driver {driver!r} is not available ({exc})")
            continue
        specs.append(SourceSpec(name, driver, options))
        shown = getattr(instance, "effective_options", None)
        effective[name] = {"driver": driver, **(shown() if callable(shown) else options)}
    return specs, effective


# -- entry point ---------------------------------------------------------------------------------
def load_config(
    path: Path | str | None = None, overrides: Overrides | None = None
) -> ServiceConfig:
    """Merge default, ``path``, ``overrides``; validate. :class:`ConfigError` lists all problems."""
    ov = overrides or Overrides()
    problems: list[str] = []
    user = read_toml(Path(path)) if path is not None else {}
    table = _merge(_default_table(), user, problems)
    _apply_overrides(table, ov, problems)
    prefix = f"{path}: " if path is not None else ""

    vehicle = build(_VehicleTable, table.get("vehicle", {}), "vehicle", problems)
    if vehicle is not None:
        _check_name(vehicle.name, "vehicle.name", problems)

    specs, sources_eff = _check_sources(table.get("sources"), problems)

    filter_built = build_pipeline(table.get("filter", {}), problems)

    zt = build(_ZenohTable, table.get("zenoh", {}), "zenoh", problems)
    zenoh: ZenohSettings | None = None
    if zt is not None:
        explicit = {k for k in _ZENOH_EXPLICIT if k in user.get("zenoh", {})}
        explicit |= {
            k for k, v in (("mode", ov.mode), ("listen", ov.listen), ("connect", ov.connect)) if v
        }
        config_file = Path(zt.config_file).expanduser() if zt.config_file else None
        tls = None
        if zt.tls is not None:
            tls = TlsFiles(
                *(Path(p).expanduser() for p in (zt.tls.root_ca, zt.tls.cert, zt.tls.key))
            )
        zenoh = ZenohSettings(
            config_file,
            zt.mode,
            tuple(zt.listen),
            tuple(zt.connect),
            frozenset(explicit),
            tls,
            zt.connect_timeout_s,
        )
        problems.extend(settings_problems(zenoh, "zenoh"))

    lt = build(_LogTable, table.get("log", {}), "log", problems)
    log: LogSettings | None = None
    if lt is not None:
        log_dir = Path(lt.dir).expanduser() if lt.dir else default_log_dir()
        log = LogSettings(
            lt.enabled, log_dir, lt.rotate_mb, lt.rotate_s, lt.queue_size, lt.truth, lt.fsync
        )

    bus = build(_BusTable, table.get("bus", {}), "bus", problems)

    ft = build(_FoxgloveTable, table.get("foxglove", {}), "foxglove", problems)
    foxglove: FoxgloveSettings | None = None
    if ft is not None and (address := _foxglove_listen(ft.listen, "foxglove.listen", problems)):
        foxglove = FoxgloveSettings(ft.enabled, *address)

    rt = build(_Ros2Table, table.get("ros2", {}), "ros2", problems)
    ros2: Ros2Settings | None = None
    if rt is not None and vehicle is not None:
        ros2 = _ros2_settings(rt, vehicle.name, problems)

    duration_s = ov.duration_s
    if duration_s is not None:
        why = RANGES["duration_s"].problem(duration_s)
        if why is not None:
            problems.append(f"--duration: {why}")
        elif math.isinf(duration_s):
            duration_s = None  # forever, as without the flag

    if problems:
        raise ConfigError([prefix + p for p in problems])
    assert vehicle is not None and filter_built is not None and zenoh is not None
    assert log is not None and bus is not None and foxglove is not None and ros2 is not None
    pipeline, sheet = filter_built
    effective: dict[str, Any] = {
        "vehicle": {"name": vehicle.name},
        "sources": sources_eff,
        "filter": filter_table(sheet, pipeline),
        "zenoh": {
            **({"config_file": str(zenoh.config_file)} if zenoh.config_file else {}),
            "mode": zenoh.mode,
            "listen": list(zenoh.listen),
            "connect": list(zenoh.connect),
            **(
                {"tls": {k: str(getattr(zenoh.tls, k)) for k in ("root_ca", "cert", "key")}}
                if zenoh.tls
                else {}
            ),
            **(
                {"connect_timeout_s": zenoh.connect_timeout_s}
                if zenoh.connect_timeout_s is not None
                else {}
            ),
        },
        "log": {
            "enabled": log.enabled,
            "dir": str(log.dir),
            "rotate_mb": log.rotate_mb,
            "rotate_s": log.rotate_s,
            "queue_size": log.queue_size,
            "truth": log.truth,
            "fsync": log.fsync,
        },
        "bus": {"size": bus.size},
        "foxglove": {"enabled": foxglove.enabled, "listen": foxglove.listen},
        "ros2": {
            "enabled": ros2.enabled,
            "domain_id": ros2.domain_id,
            "namespace": ros2.namespace,
            "node_name": ros2.node_name,
            "frame_id": ros2.frame_id,
            "child_frame_id": ros2.child_frame_id,
        },
    }
    return ServiceConfig(
        vehicle=vehicle.name,
        sources=tuple(specs),
        pipeline=pipeline,
        zenoh=zenoh,
        log=log,
        bus_size=bus.size,
        duration_s=duration_s,
        source_path=Path(path) if path is not None else None,
        table=effective,
        foxglove=foxglove,
        ros2=ros2,
    )
