"""The ``[sources.<name>]`` tables: a name, a driver, and that driver's options.

The generic part lives here: at least one source, each a table with a valid name
and a ``driver`` key; every other key is the driver's own option, parsed and
ranged by the driver (``navkf.drivers.<driver>``'s ``options``), which the caller
passes in as ``make`` (the drivers sit above this module in the import graph).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from navkf.config.names import check_name
from navkf.errors import ConfigError

__all__ = ["SourceSpec", "parse_sources", "source_tables"]


@dataclass(frozen=True, slots=True)
class SourceSpec:
    """One ``[sources.<name>]`` table: a driver name and its options."""

    name: str
    driver: str
    options: dict[str, Any] = field(default_factory=dict)


def source_tables(document: Mapping[str, Any], where: str) -> dict[str, dict[str, Any]]:
    """The ``[sources.<name>]`` tables of a parsed TOML document, by name (what is no
    table is left out); for a file given to ``replay``/``log convert`` for its mapping."""
    sources = document.get("sources", {})
    if not isinstance(sources, dict):
        raise ConfigError(f"{where}: [sources] is not a table")
    return {name: table for name, table in sources.items() if isinstance(table, dict)}


def parse_sources(
    sources: Any, problems: list[str], make: Callable[..., object]
) -> tuple[list[SourceSpec], dict[str, dict[str, Any]]]:
    """The sources and their effective tables; every problem one line in ``problems``.

    ``make(driver, source=name, **options)`` builds the driver (``navkf.drivers.make_driver``):
    its errors are the options' problems; its ``effective_options()``, if it has one, is
    what the effective table shows (defaults filled in).
    """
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
        check_name(name, where, problems)
        driver = table.get("driver")
        if not isinstance(driver, str):
            problems.append(f'{where}.driver: required, a driver name such as "sim"')
            continue
        options = {k: v for k, v in table.items() if k != "driver"}
        try:
            instance = make(driver, source=name, **options)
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
