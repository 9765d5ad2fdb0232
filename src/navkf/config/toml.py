"""TOML files in and out: read a config file with one clear error, write them back.

:func:`read_toml` is how ``navkf run --config`` and ``navkf replay --config``
read a file; :func:`dump_toml` writes what ``--check`` prints and what logs
record as their effective configuration (``tomli_w``: it round-trips through
``tomllib``, any string, arrays of tables and ``inf``/``nan`` included).
:func:`parse_toml` is the one way navkf parses TOML text, a file's or a log's
recorded configuration: tables and arrays nested
deeper than :data:`MAX_DEPTH` are refused in one line (``tomllib`` recurses
and would raise ``RecursionError`` on thousands of levels; navkf's own tables
are at most 4 deep).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import tomli_w

from navkf.errors import ConfigError
from navkf.util.inputs import CONFIG, read_text_input

__all__ = ["MAX_DEPTH", "dump_toml", "parse_toml", "read_toml"]

MAX_DEPTH = 32
"""Deepest nesting of tables and arrays a TOML document may have."""


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a table; :class:`ConfigError` naming the file if unreadable.

    A regular file of at most 1 MiB (:data:`navkf.util.inputs.CONFIG`).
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


def dump_toml(table: Mapping[str, Any]) -> str:
    """``table`` as a TOML document (what ``--check`` prints and logs record).

    Written by ``tomli_w``: every string escaped as TOML requires (control characters,
    DEL included), arrays of tables, ``inf``/``nan``; ``tomllib`` reads it back equal.
    """
    return tomli_w.dumps(table)
