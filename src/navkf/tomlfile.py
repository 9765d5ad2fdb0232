"""TOML files in and out: read a config file with one clear error, write nested tables.

:func:`read_toml` is how ``navkf run --config`` and ``navkf replay --config``
read a file; :func:`dump_toml` writes what ``--check`` prints and what logs
record as their effective configuration (it round-trips through ``tomllib``,
``inf``/``nan`` included). :func:`parse_toml` is the one way navkf parses TOML
text, a file's or a log's recorded configuration: tables and arrays nested
deeper than :data:`MAX_DEPTH` are refused in one line (``tomllib`` recurses
and would raise ``RecursionError`` on thousands of levels; navkf's own tables
are at most 4 deep).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from navkf.errors import ConfigError
from navkf.inputs import CONFIG, read_text_input

__all__ = ["MAX_DEPTH", "dump_toml", "parse_toml", "read_toml"]

MAX_DEPTH = 32
"""Deepest nesting of tables and arrays a TOML document may have."""


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a table; :class:`ConfigError` naming the file if unreadable.

    A regular file of at most 1 MiB (:data:`navkf.inputs.CONFIG`).
    """
    return parse_toml(read_text_input(path, CONFIG), str(path))


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """TOML text as a table; :class:`ConfigError` starting with ``where`` if it is not one."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: invalid TOML: {exc}") from exc
    except RecursionError:
        raise ConfigError(f"{where}: nested deeper than {MAX_DEPTH} levels") from None
    if _too_deep(table):
        raise ConfigError(f"{where}: nested deeper than {MAX_DEPTH} levels") from None
    return table


def _too_deep(table: dict[str, Any]) -> bool:
    """Whether tables/arrays nest deeper than :data:`MAX_DEPTH` (iteratively: no recursion)."""
    stack: list[tuple[Any, int]] = [(table, 1)]
    while stack:
        value, depth = stack.pop()
        if depth > MAX_DEPTH:
            return True
        children = value.values() if isinstance(value, dict) else value
        stack.extend((v, depth + 1) for v in children if isinstance(v, dict | list))
    return False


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
