"""Which filter configuration a replay runs, and where it came from.

The ``[filter]`` table of ``navkf run``'s TOML is the single description of a
:class:`~navkf.core.pipeline.PipelineConfig`; it is parsed and validated by
:func:`navkf.config.filter.filter_config` (so ``navkf run`` and
``navkf replay`` accept exactly the same keys). The table is chosen as:

1. ``--config FILE.toml`` (its ``[filter]``, merged over the defaults);
2. else the log's own record of it: the ``navkf.replay`` metadata of a log
   written by ``navkf replay``, or the ``navkf.service`` metadata (the
   effective TOML) of a log written by ``navkf run``;
3. else the defaults — for a converted log whose accelerometer is slower than one
   sample per ``accel_timeout_s`` (a telemetry log), run at its own rate
   (:func:`~navkf.config.filter.low_rate_table`: the default 100 Hz filter would
   mostly wait for samples).

``--approach`` then replaces ``approach``. The effective table is written into
the output log, so replaying the output reproduces it bit for bit.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navkf.config.filter import RETIRED_KEYS, filter_config, filter_section, low_rate_table
from navkf.config.toml import dump_toml, parse_toml, read_toml
from navkf.core.pipeline import PipelineConfig
from navkf.core.topics import IMPORT_ACCEL_RATE, IMPORT_METADATA
from navkf.errors import ConfigError

__all__ = ["REPLAY_METADATA", "SERVICE_METADATA", "FilterSetup", "resolve_filter"]

REPLAY_METADATA = "navkf.replay"
"""Metadata record of a log written by ``navkf replay`` (source, approach, filter TOML)."""
SERVICE_METADATA = "navkf.service"
"""Metadata record of a log written by ``navkf run`` (its effective ``config_toml``)."""


@dataclass(frozen=True, slots=True)
class FilterSetup:
    """A validated pipeline configuration, its ``[filter]`` table and its origin."""

    pipeline: PipelineConfig
    table: dict[str, Any]
    origin: str

    @property
    def approach(self) -> str:
        return self.pipeline.approach

    def toml(self) -> str:
        """The ``[filter]`` table as TOML text (what the output log records)."""
        return dump_toml({"filter": self.table})


def _from_metadata(metadata: Mapping[str, Mapping[str, str]]) -> tuple[dict[str, Any], str] | None:
    for name, key in ((REPLAY_METADATA, "filter_toml"), (SERVICE_METADATA, "config_toml")):
        text = metadata.get(name, {}).get(key)
        if text:
            where = f"log metadata {name}"
            table = filter_section(parse_toml(text, where), where)
            for retired in RETIRED_KEYS:
                table.pop(retired, None)
            return table, where
    return None


def _defaults(metadata: Mapping[str, Mapping[str, str]]) -> tuple[dict[str, Any], str]:
    """The defaults, at a slow accelerometer's own rate (an imported log's record of it)."""
    text = metadata.get(IMPORT_METADATA, {}).get(IMPORT_ACCEL_RATE, "")
    try:
        rate_hz = float(text)
    except ValueError:  # absent, or not a number: the record is no concern of the user's
        return {}, "defaults"
    slow = low_rate_table(rate_hz)
    if slow is None:
        return {}, "defaults"
    keys = ", ".join(f"{k} = {v:g}" for k, v in slow.items())
    return slow, f"defaults at the log's {rate_hz:.1f} Hz accelerometer ({keys})"


def _build(table: Mapping[str, Any], where: str) -> tuple[PipelineConfig, dict[str, Any]]:
    """Validate a ``[filter]`` table with ``navkf run``'s parser."""
    try:
        return filter_config(table)
    except ConfigError as exc:
        raise ConfigError([f"{where}: {p}" for p in exc.problems]) from None


def resolve_filter(
    config_path: str | os.PathLike[str] | None = None,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
    approach: str | None = None,
    *,
    approach_from: str = "--approach",
) -> FilterSetup:
    """The :class:`FilterSetup` of a replay (see the module docstring for the order).

    ``approach_from`` names where ``approach`` came from, for :attr:`FilterSetup.origin`.
    """
    table: dict[str, Any]
    if config_path is not None:
        path = Path(config_path)
        table, origin = filter_section(read_toml(path), str(path)), f"--config {path}"
        if not table:  # a file of [sources] only: the defaults, as for no file
            table, defaults = _defaults(metadata or {})
            origin += f" ({defaults})" if table else ""
    else:
        found = _from_metadata(metadata or {})
        table, origin = found if found is not None else _defaults(metadata or {})
    if approach is not None and approach != table.get("approach"):
        table["approach"] = approach
        origin += f", approach {approach} from {approach_from}"
    pipeline, effective = _build(table, origin)
    return FilterSetup(pipeline, effective, origin)
