"""The ``[filter]`` table: TOML keys → a validated :class:`~navkf.core.pipeline.PipelineConfig`.

The one parser of ``[filter]`` for ``navkf run`` (:mod:`navkf.config.service`)
and ``navkf replay`` (:mod:`navkf.replay.filter_setup`): the same keys, the same
checks, every problem in one :class:`~navkf.errors.ConfigError`.

The dataclasses themselves (:class:`NavigatorConfig`, :class:`ErrorStateModel`,
:class:`PipelineConfig`) stay with the estimator and the pipeline: they are what
the pure runners take, validated on construction against :mod:`navkf.config.ranges`,
and the estimator may import nothing that parses TOML. This module only maps keys
onto them (and back, :func:`filter_table`).

The mapping is by introspection: the datasheet keys ``vrw_mg_per_rthz``,
``bias_instability_mg`` and ``bias_tau_s`` build the :class:`AccelErrorModel`;
every other key is a field of :class:`ErrorStateModel`,
:class:`NavigatorConfig` or :class:`PipelineConfig` (a nested dataclass field
is a sub-table ``[filter.<field>]``), so robustness settings added there are
configurable without touching this module.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navkf.config.ranges import check_fields
from navkf.config.tables import build, field_types
from navkf.core.pipeline import PipelineConfig
from navkf.errors import ConfigError
from navkf.estimator.config import NavigatorConfig
from navkf.estimator.model import AccelErrorModel, ErrorStateModel

__all__ = [
    "RETIRED_KEYS",
    "AccelDatasheet",
    "FilterSettings",
    "build_pipeline",
    "filter_config",
    "filter_keys",
    "filter_levels",
    "filter_section",
    "filter_table",
    "low_rate_table",
    "pipeline_config_from_toml",
]


@dataclass(frozen=True, slots=True)
class AccelDatasheet:
    """The accelerometer in datasheet units, as ``[filter]`` takes it."""

    vrw_mg_per_rthz: float = 1.0
    bias_instability_mg: float = 7.0
    bias_tau_s: float = 6.0

    def __post_init__(self) -> None:
        check_fields(self)

    def model(self) -> AccelErrorModel:
        """The SI model; its own checks report a datasheet value out of range."""
        return AccelErrorModel.from_datasheet(
            self.vrw_mg_per_rthz, self.bias_instability_mg, self.bias_tau_s
        )


_NOT_KEYS = frozenset({"rate_hz"})
"""Fields that are no ``[filter]`` key: the model's nominal rate is ``filter_rate_hz``
(the pipeline passes every step's own Δt, so a separate model rate had no effect)."""


RETIRED_KEYS = ("rate_hz",)
"""``[filter]`` keys older logs record that no longer exist. ``rate_hz`` never changed
an estimate (every step uses its own Δt), so dropping it replays such a log exactly."""


def filter_section(document: Mapping[str, Any], where: str) -> dict[str, Any]:
    """The ``[filter]`` table of a parsed TOML document (``{}`` without one)."""
    section = document.get("filter", {})
    if not isinstance(section, dict):
        raise ConfigError(f"{where}: [filter] is not a table")
    return dict(section)


def filter_levels() -> list[tuple[type, frozenset[str]]]:
    """(dataclass, keys it takes from [filter]) from the innermost level out."""
    levels: list[tuple[type, str | None]] = [
        (AccelDatasheet, None),
        (ErrorStateModel, "accel"),
        (NavigatorConfig, "model"),
        (PipelineConfig, "navigator"),
    ]
    seen: set[str] = set()
    out: list[tuple[type, frozenset[str]]] = []
    for cls, inner in levels:
        keys = frozenset(
            k for k in field_types(cls) if k != inner and k not in seen and k not in _NOT_KEYS
        )
        seen |= keys
        out.append((cls, keys))
    return out


def filter_keys() -> list[str]:
    """Every key ``[filter]`` accepts (derived from the estimator's config dataclasses)."""
    return sorted(k for _, keys in filter_levels() for k in keys)


def build_pipeline(
    table: Mapping[str, Any], problems: list[str]
) -> tuple[PipelineConfig, AccelDatasheet] | None:
    """The pipeline config and the datasheet it was built from; ``None`` after a problem.

    Every problem is appended to ``problems`` as one line ``filter.<key>: ...``.
    """
    levels = filter_levels()
    known = {k for _, keys in levels for k in keys}
    ok = True
    for key in table:
        if key not in known:
            problems.append(f"filter.{key}: unknown key (known: {', '.join(sorted(known))})")
            ok = False
    parts = [{k: v for k, v in table.items() if k in keys} for _, keys in levels]
    sheet = build(AccelDatasheet, parts[0], "filter", problems)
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
    navigator = pipeline.navigator
    model = dataclasses.replace(navigator.model, rate_hz=pipeline.filter_rate_hz)
    pipeline = dataclasses.replace(pipeline, navigator=dataclasses.replace(navigator, model=model))
    return pipeline, sheet


@dataclass(frozen=True, slots=True)
class FilterSettings:
    """The ``[filter]`` section: the pipeline it configures and the datasheet it came from."""

    pipeline: PipelineConfig
    sheet: AccelDatasheet

    @classmethod
    def from_table(cls, table: Mapping[str, Any], problems: list[str]) -> FilterSettings | None:
        built = build_pipeline(table, problems)
        return None if built is None else FilterSettings(*built)

    def to_table(self) -> dict[str, Any]:
        return filter_table(self.sheet, self.pipeline)


def filter_config(table: Mapping[str, Any]) -> tuple[PipelineConfig, dict[str, Any]]:
    """Validate a ``[filter]`` table: its :class:`PipelineConfig` and effective table."""
    problems: list[str] = []
    built = build_pipeline(table, problems)
    if problems or built is None:
        raise ConfigError(problems or ["[filter]: invalid"])
    pipeline, sheet = built
    return pipeline, filter_table(sheet, pipeline)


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


def low_rate_table(accel_rate_hz: float) -> dict[str, Any] | None:
    """The ``[filter]`` keys that run the filter at a slow accelerometer's own rate, or None.

    A stream slower than one sample per default ``accel_timeout_s`` (a telemetry log's
    2.7-3.8 Hz) leaves the default 100 Hz filter waiting through every gap. Then: the filter
    at the stream's rate, a timeout of 8 of its intervals (at least 1 s), time jumps up
    to 5 s (or the timeout).
    """
    if not 0.0 < accel_rate_hz < 1.0 / NavigatorConfig().accel_timeout_s:
        return None
    rate = max(1, round(accel_rate_hz))
    timeout_s = max(1.0, float(math.ceil(8.0 / rate)))
    return {
        "filter_rate_hz": float(rate),
        "accel_timeout_s": timeout_s,
        "max_time_jump_s": max(5.0, timeout_s),
    }


def filter_table(sheet: AccelDatasheet, pipeline: PipelineConfig) -> dict[str, Any]:
    """The effective [filter] table of a pipeline config (for ``--check`` and log metadata)."""
    objects: list[Any] = [sheet, pipeline.navigator.model, pipeline.navigator, pipeline]
    out: dict[str, Any] = {}
    for (_, keys), obj in zip(filter_levels(), objects, strict=True):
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
