"""Vehicle and source names: one rule, as they become Zenoh key chunks and log file names."""

from __future__ import annotations

import re

__all__ = ["MAX_NAME_CHARS", "check_name"]

_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")
MAX_NAME_CHARS = 64
"""Longest vehicle or source name: log file names hold it (a file name has at most 255 bytes)."""


def check_name(value: str, where: str, problems: list[str]) -> None:
    """Append one line to ``problems`` if ``value`` is too long or not a valid name."""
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
