"""The ``navkf run`` configuration: embedded default TOML, the user's file, then flags.

:func:`load_config` merges three layers (later wins): the packaged
``default.toml``; the user's ``--config FILE.toml`` (its ``[sources]``, if any,
*replaces* the default simulator source; other sections merge key by key);
command-line :class:`Overrides`. Everything is then validated at once and every
problem, unknown keys included, becomes one line of a
:class:`~navkf.errors.ConfigError` — nothing has started yet.

``[filter]`` maps onto :class:`~navkf.pipeline.PipelineConfig` by
introspection: the datasheet keys ``vrw_mg_per_rthz``, ``bias_instability_mg``
and ``bias_tau_s`` build the :class:`AccelErrorModel`; every other key is a
field of :class:`ErrorStateModel`, :class:`NavigatorConfig` or
:class:`PipelineConfig` (a nested dataclass field is a sub-table
``[filter.<field>]``), so robustness settings added there are configurable
without touching this module.
"""

from __future__ import annotations

import dataclasses
import enum
import ipaddress
import json
import math
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from navkf.errors import ConfigError
from navkf.estimator.model import AccelErrorModel, ErrorStateModel
from navkf.estimator.navigator import NavigatorConfig
from navkf.options import build, field_types
from navkf.pipeline import PipelineConfig

__all__ = [
    "LogSettings",
    "Overrides",
    "ServiceConfig",
    "SourceSpec",
    "ZenohSettings",
    "default_log_dir",
    "dump_toml",
    "filter_config",
    "filter_keys",
    "load_config",
    "pipeline_config_from_toml",
    "read_toml",
]

SECTIONS = ("vehicle", "sources", "filter", "zenoh", "log", "bus")
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
_ENDPOINT_RE = re.compile(r"^(?P<proto>[a-z0-9]+)/(?P<host>\[[^\]]+\]|[^:/?#\[\]]+):(?P<port>\d+)")
_ZENOH_EXPLICIT = ("mode", "listen", "connect")


# -- typed settings ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class SourceSpec:
    """One ``[sources.<name>]`` table: a driver name and its options."""

    name: str
    driver: str
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """The ``[zenoh]`` table.

    With ``config_file`` the file is used as-is; only the keys of ``explicit``
    (mode/listen/connect the user set in TOML or by flag) are applied on top.
    """

    config_file: Path | None = None
    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    explicit: frozenset[str] = frozenset()


@dataclass(frozen=True, slots=True)
class LogSettings:
    """The ``[log]`` table (``rotate_*`` = 0: never rotate on that criterion)."""

    enabled: bool = True
    dir: Path = Path()
    rotate_mb: float = 0.0
    rotate_s: float = 0.0
    queue_size: int = 8192
    truth: bool = True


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


# -- the sections as dataclasses, so `build` checks keys and types ------------------------------
@dataclass(frozen=True, slots=True)
class _VehicleTable:
    name: str = "demo"


@dataclass(frozen=True, slots=True)
class _ZenohTable:
    config_file: str = ""
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class _LogTable:
    enabled: bool = True
    dir: str = ""
    rotate_mb: float = 0.0
    rotate_s: float = 0.0
    queue_size: int = 8192
    truth: bool = True


@dataclass(frozen=True, slots=True)
class _BusTable:
    size: int = 4096


@dataclass(frozen=True, slots=True)
class _AccelDatasheet:
    """The accelerometer in datasheet units, as ``[filter]`` takes it."""

    vrw_mg_per_rthz: float = 1.0
    bias_instability_mg: float = 7.0
    bias_tau_s: float = 6.0

    def __post_init__(self) -> None:
        for name in ("vrw_mg_per_rthz", "bias_instability_mg", "bias_tau_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")

    def model(self) -> AccelErrorModel:
        return AccelErrorModel.from_datasheet(
            self.vrw_mg_per_rthz, self.bias_instability_mg, self.bias_tau_s
        )


# -- [filter] ------------------------------------------------------------------------------------
def _filter_levels() -> list[tuple[type, frozenset[str]]]:
    """(dataclass, keys it takes from [filter]) from the innermost level out."""
    levels: list[tuple[type, str | None]] = [
        (_AccelDatasheet, None),
        (ErrorStateModel, "accel"),
        (NavigatorConfig, "model"),
        (PipelineConfig, "navigator"),
    ]
    seen: set[str] = set()
    out: list[tuple[type, frozenset[str]]] = []
    for cls, inner in levels:
        keys = frozenset(k for k in field_types(cls) if k != inner and k not in seen)
        seen |= keys
        out.append((cls, keys))
    return out


def filter_keys() -> list[str]:
    """Every key ``[filter]`` accepts (derived from the estimator's config dataclasses)."""
    return sorted(k for _, keys in _filter_levels() for k in keys)


def _build_pipeline(
    table: Mapping[str, Any], problems: list[str]
) -> tuple[PipelineConfig, _AccelDatasheet] | None:
    """The pipeline config and the datasheet it was built from; ``None`` after a problem."""
    levels = _filter_levels()
    known = {k for _, keys in levels for k in keys}
    ok = True
    for key in table:
        if key not in known:
            problems.append(f"filter.{key}: unknown key (known: {', '.join(sorted(known))})")
            ok = False
    parts = [{k: v for k, v in table.items() if k in keys} for _, keys in levels]
    sheet = build(_AccelDatasheet, parts[0], "filter", problems)
    accel: AccelErrorModel | None = None
    if sheet is not None:
        try:
            accel = sheet.model()
        except ValueError as exc:
            problems.append(f"filter: {exc}")
    inner_names = ("accel", "model", "navigator")
    built: Any = accel
    for (cls, keys), part, inner in zip(levels[1:], parts[1:], inner_names, strict=True):
        exclude = set(field_types(cls)) - keys
        extra = {inner: built} if built is not None else {}
        result = build(cls, part, "filter", problems, exclude=exclude, extra=extra)
        built = result if built is not None else None
    if not ok or built is None or sheet is None:
        return None
    pipeline: PipelineConfig = built
    return pipeline, sheet


def filter_config(table: Mapping[str, Any]) -> tuple[PipelineConfig, dict[str, Any]]:
    """Validate a ``[filter]`` table: its :class:`PipelineConfig` and effective table.

    The one parser of ``[filter]`` for ``navkf run`` and ``navkf replay``: the
    same keys, the same checks, every problem in one :class:`ConfigError`.
    """
    problems: list[str] = []
    built = _build_pipeline(table, problems)
    if problems or built is None:
        raise ConfigError(problems or ["[filter]: invalid"])
    pipeline, sheet = built
    return pipeline, _filter_table(sheet, pipeline)


def pipeline_config_from_toml(text: str) -> PipelineConfig:
    """The :class:`PipelineConfig` of the ``[filter]`` table of a TOML document.

    For replay: a live log carries its effective configuration in the MCAP
    metadata record ``navkf.service`` (key ``config_toml``).
    """
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"invalid TOML: {exc}") from exc
    return filter_config(table.get("filter", {}))[0]


def _filter_table(sheet: _AccelDatasheet, pipeline: PipelineConfig) -> dict[str, Any]:
    """The effective [filter] table of a pipeline config (for ``--check``)."""
    levels = _filter_levels()
    objects: list[Any] = [
        sheet,
        pipeline.navigator.model,
        pipeline.navigator,
        pipeline,
    ]
    out: dict[str, Any] = {}
    for (_, keys), obj in zip(levels, objects, strict=True):
        for key in sorted(keys):
            value = _tomlable(getattr(obj, key))
            if value is not None:
                out[key] = value
    return out


def _tomlable(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: v
            for f in dataclasses.fields(value)
            if (v := _tomlable(getattr(value, f.name))) is not None
        }
    if isinstance(value, tuple | list):
        return [_tomlable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


# -- layers --------------------------------------------------------------------------------------
def _default_table() -> dict[str, Any]:
    text = resources.files("navkf.service").joinpath("default.toml").read_text("utf-8")
    return tomllib.loads(text)


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a table; :class:`ConfigError` naming the file if unreadable."""
    try:
        text = path.read_text("utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text ({exc})") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc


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
    if not _NAME_RE.match(value):
        problems.append(
            f"{where}: {value!r} is not a valid name (letters, digits, '_', '-', '.'; "
            "it becomes a Zenoh key chunk)"
        )


def _check_endpoints(values: list[str], where: str, problems: list[str], *, listen: bool) -> None:
    for i, endpoint in enumerate(values):
        match = _ENDPOINT_RE.match(endpoint)
        if not match:
            problems.append(
                f"{where}[{i}]: {endpoint!r} is not an endpoint like 'tcp/127.0.0.1:7447'"
            )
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


def default_log_dir() -> Path:
    """Where logs go when ``log.dir`` is empty.

    ``$STATE_DIRECTORY/logs`` under systemd (``StateDirectory=navkf``), else
    ``$XDG_STATE_HOME/navkf/logs``, else ``~/.local/state/navkf/logs``.
    """
    state = os.environ.get("STATE_DIRECTORY")
    if state:
        return Path(state.split(":")[0]) / "logs"
    xdg = os.environ.get("XDG_STATE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".local" / "state"
    return base / "navkf" / "logs"


def _check_sources(
    sources: Any, problems: list[str]
) -> tuple[list[SourceSpec], dict[str, dict[str, Any]]]:
    from navkf.drivers import make_driver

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


def _check_zenoh(settings: ZenohSettings, problems: list[str]) -> None:
    """Let zenoh itself parse the session config we would open (file, endpoints...)."""
    from navkf.errors import TransportError
    from navkf.service.zenoh_io import session_config

    try:
        session_config(settings)
    except TransportError as exc:
        problems.append(f"zenoh: {exc}")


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

    filter_built = _build_pipeline(table.get("filter", {}), problems)

    zt = build(_ZenohTable, table.get("zenoh", {}), "zenoh", problems)
    zenoh: ZenohSettings | None = None
    if zt is not None:
        _check_endpoints(zt.listen, "zenoh.listen", problems, listen=True)
        _check_endpoints(zt.connect, "zenoh.connect", problems, listen=False)
        explicit = {k for k in _ZENOH_EXPLICIT if k in user.get("zenoh", {})}
        explicit |= {
            k for k, v in (("mode", ov.mode), ("listen", ov.listen), ("connect", ov.connect)) if v
        }
        config_file = Path(zt.config_file).expanduser() if zt.config_file else None
        if config_file is not None and not config_file.is_file():
            problems.append(f"zenoh.config_file: {str(config_file)!r} is not a readable file")
        zenoh = ZenohSettings(
            config_file, zt.mode, tuple(zt.listen), tuple(zt.connect), frozenset(explicit)
        )
        if not any(p.startswith("zenoh") for p in problems):
            _check_zenoh(zenoh, problems)

    lt = build(_LogTable, table.get("log", {}), "log", problems)
    log: LogSettings | None = None
    if lt is not None:
        for key in ("rotate_mb", "rotate_s"):
            value = getattr(lt, key)
            if not (math.isfinite(value) and value >= 0):
                problems.append(f"log.{key}: must be >= 0 (0 = no rotation), got {value!r}")
        if lt.queue_size < 1:
            problems.append(f"log.queue_size: must be >= 1, got {lt.queue_size}")
        log_dir = Path(lt.dir).expanduser() if lt.dir else default_log_dir()
        log = LogSettings(lt.enabled, log_dir, lt.rotate_mb, lt.rotate_s, lt.queue_size, lt.truth)

    bus = build(_BusTable, table.get("bus", {}), "bus", problems)
    if bus is not None and bus.size < 1:
        problems.append(f"bus.size: must be >= 1, got {bus.size}")

    if ov.duration_s is not None and not (math.isfinite(ov.duration_s) and ov.duration_s > 0):
        problems.append(f"--duration: must be > 0 seconds, got {ov.duration_s!r}")

    if problems:
        raise ConfigError([prefix + p for p in problems])
    assert vehicle is not None and filter_built is not None and zenoh is not None
    assert log is not None and bus is not None
    pipeline, sheet = filter_built
    effective: dict[str, Any] = {
        "vehicle": {"name": vehicle.name},
        "sources": sources_eff,
        "filter": _filter_table(sheet, pipeline),
        "zenoh": {
            **({"config_file": str(zenoh.config_file)} if zenoh.config_file else {}),
            "mode": zenoh.mode,
            "listen": list(zenoh.listen),
            "connect": list(zenoh.connect),
        },
        "log": {
            "enabled": log.enabled,
            "dir": str(log.dir),
            "rotate_mb": log.rotate_mb,
            "rotate_s": log.rotate_s,
            "queue_size": log.queue_size,
            "truth": log.truth,
        },
        "bus": {"size": bus.size},
    }
    return ServiceConfig(
        vehicle=vehicle.name,
        sources=tuple(specs),
        pipeline=pipeline,
        zenoh=zenoh,
        log=log,
        bus_size=bus.size,
        duration_s=ov.duration_s,
        source_path=Path(path) if path is not None else None,
        table=effective,
    )


# -- TOML out ------------------------------------------------------------------------------------
def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def dump_toml(table: Mapping[str, Any]) -> str:
    """A TOML document of nested tables of scalars/arrays (what ``--check`` prints)."""
    lines: list[str] = []

    def emit(name: str, body: Mapping[str, Any]) -> None:
        scalars = {k: v for k, v in body.items() if not isinstance(v, Mapping)}
        tables = {k: v for k, v in body.items() if isinstance(v, Mapping)}
        if scalars or not tables:
            if lines:
                lines.append("")
            lines.append(f"[{name}]")
            lines.extend(f"{_key(k)} = {_toml_value(v)}" for k, v in scalars.items())
        for key, sub in tables.items():
            emit(f"{name}.{_key(key)}", sub)

    for name, body in table.items():
        emit(_key(name), body)
    return "\n".join(lines) + "\n"


def _key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)
