"""Typed dataclasses from TOML tables, collecting every problem instead of stopping at the first.

:func:`build` turns ``{"seed": 3, "rate_hz": 100}`` into ``SimOptions(seed=3, rate_hz=100.0)``
by the dataclass's own type hints: unknown keys, wrong types and the dataclass's
``__post_init__`` ``ValueError`` each become one message ``"<where>.<key>: ..."``
appended to ``problems``; a numeric key named in :data:`navkf.config.ranges.RANGES`
is checked against its range here, so every key out of range is its own line.
Drivers use it for their options, the service for ``[filter]``.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from navkf.config.ranges import RANGES

__all__ = ["build", "coerce", "field_defaults", "field_types"]

T = TypeVar("T")

_MISSING = object()


def field_types(cls: type) -> dict[str, Any]:
    """``{field name: resolved type hint}`` of the ``init`` fields of a dataclass."""
    return dict(_field_types(cls))


@functools.cache
def _field_types(cls: type) -> dict[str, Any]:
    # resolving the hints evaluates every annotation string: once per class, not per table
    # (tune builds a [filter] config per likelihood evaluation)
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def field_defaults(cls: type) -> dict[str, Any]:
    """``{field name: default}`` of the ``init`` fields that have one (factories called)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _required(cls: type) -> list[str]:
    """The ``init`` fields of a dataclass without a default."""
    return [
        f.name
        for f in dataclasses.fields(cls)
        if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]


def _describe(value: Any) -> str:
    return f"{type(value).__name__} {value!r}"


def _expected(hint: Any) -> str:
    """What a value of type ``hint`` is, in a user's words ("a string", "an array of strings")."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return f"one of {list(typing.get_args(hint))}"
    if origin in (tuple, list):
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        plural = {str: "strings", int: "integers", float: "numbers", bool: "booleans"}
        inner = plural.get(args[0], _expected(args[0])) if args else "values"
        return f"an array of {inner}"
    names = {str: "a string", int: "an integer", float: "a number", bool: "true or false"}
    return names.get(hint, "a table" if dataclasses.is_dataclass(hint) else str(hint))


_TOML_KINDS = {list: "an array", dict: "a table", bool: "a boolean", str: "a string"}


def _not_like(value: Any, allowed: Iterable[Any]) -> str:
    """``, got 'x'``; for a value of another kind (an array for one string) say both kinds.

    ``expected one of ['gps', 'baro'], got ['gps', 'baro']`` read as a contradiction.
    """
    kinds = {type(a) for a in allowed}
    if type(value) in kinds:
        return f", got {value!r}"
    want = " or ".join(sorted(_TOML_KINDS.get(k, k.__name__) for k in kinds))
    got = _TOML_KINDS.get(type(value), type(value).__name__)
    return f" ({want}), got {got} {value!r}"


def coerce(value: Any, hint: Any, where: str, problems: list[str]) -> Any:
    """``value`` (from TOML) as type ``hint``, or ``_MISSING`` after appending a problem."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        # TOML has no null: an optional field is either absent or of the inner type.
        if len(options) == 1:
            return coerce(value, options[0], where, problems)
        for option in options:
            trial: list[str] = []
            out = coerce(value, option, where, trial)
            if not trial:
                return out
        expected = " or ".join(_expected(o) for o in options)
        problems.append(f"{where}: expected {expected}, got {_describe(value)}")
        return _MISSING
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if not isinstance(value, list) and value in allowed:
            return value
        problems.append(f"{where}: expected one of {list(allowed)}{_not_like(value, allowed)}")
        return _MISSING
    if origin in (tuple, list):
        args = typing.get_args(hint)
        if not isinstance(value, list):
            problems.append(f"{where}: expected an array, got {_describe(value)}")
            return _MISSING
        inner = args[0] if args else Any
        before = len(problems)
        items = [coerce(v, inner, f"{where}[{i}]", problems) for i, v in enumerate(value)]
        if len(problems) > before:
            return _MISSING
        return tuple(items) if origin is tuple else items
    if hint is Any:
        return value
    if hint is bool:
        if isinstance(value, bool):
            return value
        problems.append(f"{where}: expected true or false, got {_describe(value)}")
        return _MISSING
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        problems.append(f"{where}: expected an integer, got {_describe(value)}")
        return _MISSING
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        problems.append(f"{where}: expected a number, got {_describe(value)}")
        return _MISSING
    if hint is str:
        if isinstance(value, str):
            return value
        problems.append(f"{where}: expected a string, got {_describe(value)}")
        return _MISSING
    if hint is Path:
        if isinstance(value, str):
            return Path(value)
        problems.append(f"{where}: expected a path string, got {_describe(value)}")
        return _MISSING
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError:
            allowed_values = [m.value for m in hint]
            problems.append(
                f"{where}: expected one of {allowed_values}{_not_like(value, allowed_values)}"
            )
            return _MISSING
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if not isinstance(value, Mapping):
            problems.append(f"{where}: expected a table, got {_describe(value)}")
            return _MISSING
        built = build(hint, value, where, problems)
        return _MISSING if built is None else built
    return value


def build(
    cls: type[T],
    table: Mapping[str, Any],
    where: str,
    problems: list[str],
    *,
    exclude: Iterable[str] = (),
    extra: Mapping[str, Any] | None = None,
) -> T | None:
    """Instantiate dataclass ``cls`` from ``table``; ``None`` if a value was wrong.

    Unknown keys are reported but do not prevent building from the known ones
    (so the caller's further checks still run; ``problems`` is not empty).

    ``exclude`` names fields that the table may not set (the caller fills them
    through ``extra``). Every problem is appended to ``problems`` as one line
    starting with ``where`` (e.g. ``"sources.sim"``).
    """
    hints = field_types(cls)
    allowed = [name for name in hints if name not in set(exclude)]
    kwargs: dict[str, Any] = dict(extra or {})
    bad_value = False
    for key, value in table.items():
        path = f"{where}.{key}" if where else key
        if key not in allowed:
            known = ", ".join(sorted(allowed)) or "none"
            problems.append(f"{path}: unknown key (known: {known})")
            continue  # the rest can still be checked: build without it
        out = coerce(value, hints[key], path, problems)
        why = None if out is _MISSING or key not in RANGES else RANGES[key].problem(out)
        if why is not None:
            problems.append(f"{path}: {why}")  # one line per key, before __post_init__
        if out is _MISSING or why is not None:
            bad_value = True
        else:
            kwargs[key] = out
    missing = [name for name in _required(cls) if name in allowed and name not in kwargs]
    for name in missing:
        problems.append(f"{where}.{name}: required" if where else f"{name}: required")
    if bad_value or missing:
        return None
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        problems.append(f"{where}: {exc}" if where else str(exc))
        return None
