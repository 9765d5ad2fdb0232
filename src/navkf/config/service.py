"""The ``navkf run`` configuration: embedded default TOML, the user's file, then flags.

:func:`load_config` merges three layers (later wins): the packaged
``default.toml`` (beside this module); the user's ``--config FILE.toml`` (its
``[sources]``, if any, *replaces* the default simulator source; other sections
merge key by key); command-line :class:`Overrides`. Everything is then validated
at once and every problem, unknown keys included, becomes one line of a
:class:`~navkf.errors.ConfigError` — nothing has started yet.

Each section is its own module of :mod:`navkf.config` with ``from_table`` and
``to_table``; this one only layers and assembles them. It builds each source's
driver to check its options, so it sits in the drivers layer of the import graph.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from navkf.config.bus import BusSettings
from navkf.config.filter import FilterSettings
from navkf.config.foxglove import FoxgloveSettings
from navkf.config.log import LogSettings
from navkf.config.ranges import RANGES
from navkf.config.ros2 import Ros2Settings
from navkf.config.sources import SourceSpec, parse_sources
from navkf.config.toml import parse_toml, read_toml
from navkf.config.vehicle import VehicleSettings
from navkf.config.zenoh import ZenohSettings
from navkf.core.pipeline import PipelineConfig
from navkf.drivers import make_driver
from navkf.errors import ConfigError

__all__ = ["SECTIONS", "Overrides", "ServiceConfig", "load_config"]

SECTIONS = ("vehicle", "sources", "filter", "zenoh", "log", "bus", "foxglove", "ros2")

_ZENOH_EXPLICIT = ("mode", "listen", "connect")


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
    foxglove: FoxgloveSettings = field(default_factory=FoxgloveSettings)
    ros2: Ros2Settings = field(default_factory=Ros2Settings)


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


# -- layers --------------------------------------------------------------------------------------
def _default_table() -> dict[str, Any]:
    text = resources.files("navkf.config").joinpath("default.toml").read_text("utf-8")
    return parse_toml(text, "default.toml")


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

    # one section after the other: the problems come in this order
    vehicle = VehicleSettings.from_table(table.get("vehicle", {}), problems)
    specs, sources_eff = parse_sources(table.get("sources"), problems, make_driver)
    filter_settings = FilterSettings.from_table(table.get("filter", {}), problems)
    user_zenoh = user.get("zenoh", {})  # not a table: _merge has said so already
    explicit = {k for k in _ZENOH_EXPLICIT if isinstance(user_zenoh, dict) and k in user_zenoh}
    explicit |= {
        k for k, v in (("mode", ov.mode), ("listen", ov.listen), ("connect", ov.connect)) if v
    }
    zenoh = ZenohSettings.from_table(table.get("zenoh", {}), frozenset(explicit), problems)
    log = LogSettings.from_table(table.get("log", {}), problems)
    bus = BusSettings.from_table(table.get("bus", {}), problems)
    foxglove = FoxgloveSettings.from_table(table.get("foxglove", {}), problems)
    vehicle_name = vehicle.name if vehicle is not None else None
    ros2 = Ros2Settings.from_table(table.get("ros2", {}), vehicle_name, problems)

    duration_s = ov.duration_s
    if duration_s is not None:
        why = RANGES["duration_s"].problem(duration_s)
        if why is not None:
            problems.append(f"--duration: {why}")
        elif math.isinf(duration_s):
            duration_s = None  # forever, as without the flag

    if problems:
        raise ConfigError([prefix + p for p in problems])
    assert vehicle is not None and filter_settings is not None and zenoh is not None
    assert log is not None and bus is not None and foxglove is not None and ros2 is not None
    effective: dict[str, Any] = {
        "vehicle": vehicle.to_table(),
        "sources": sources_eff,
        "filter": filter_settings.to_table(),
        "zenoh": zenoh.to_table(),
        "log": log.to_table(),
        "bus": bus.to_table(),
        "foxglove": foxglove.to_table(),
        "ros2": ros2.to_table(),
    }
    return ServiceConfig(
        vehicle=vehicle.name,
        sources=tuple(specs),
        pipeline=filter_settings.pipeline,
        zenoh=zenoh,
        log=log,
        bus_size=bus.size,
        duration_s=duration_s,
        source_path=Path(path) if path is not None else None,
        table=effective,
        foxglove=foxglove,
        ros2=ros2,
    )
