"""TOML files in and out: read a config file with one clear error, write nested tables.

:func:`read_toml` is how ``navkf run --config`` and ``navkf replay --config``
read a file; :func:`dump_toml` writes what ``--check`` prints and what logs
record as their effective configuration (it round-trips through ``tomllib``,
``inf``/``nan`` included).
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

__all__ = ["dump_toml", "read_toml"]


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
