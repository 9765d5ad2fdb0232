"""The ``[log]`` table: the service's MCAP log (where, when it rotates, what it holds)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal

from navkf.config.tables import build
from navkf.util.paths import state_dir

__all__ = ["LogSettings", "default_log_dir"]


def default_log_dir() -> Path:
    """Where logs go when ``log.dir`` is empty.

    ``$STATE_DIRECTORY/logs`` under systemd (``StateDirectory=navkf``), else
    ``$XDG_STATE_HOME/navkf/logs``, else ``~/.local/state/navkf/logs``.
    """
    return state_dir() / "logs"


@dataclass(frozen=True, slots=True)
class LogSettings:
    """The ``[log]`` table (``rotate_*`` = inf: never rotate on that criterion)."""

    enabled: bool = True
    dir: Path = Path()
    rotate_mb: float = math.inf
    rotate_s: float = math.inf
    queue_size: int = 8192
    truth: bool = True
    fsync: Literal["never", "chunk"] = "never"

    @classmethod
    def from_table(cls, table: Mapping[str, Any], problems: list[str]) -> LogSettings | None:
        keys = build(_Keys, table, "log", problems)
        if keys is None:
            return None
        log_dir = Path(keys.dir).expanduser() if keys.dir else default_log_dir()
        return LogSettings(
            keys.enabled,
            log_dir,
            keys.rotate_mb,
            keys.rotate_s,
            keys.queue_size,
            keys.truth,
            keys.fsync,
        )

    def to_table(self) -> dict[str, Any]:
        """The effective table: ``dir`` resolved, so a log records where it was written."""
        table = {f.name: getattr(self, f.name) for f in fields(self)}
        return table | {"dir": str(self.dir)}

    @property
    def rotate_bytes(self) -> int | None:
        """The writer's size limit (None: never rotate by size)."""
        return None if math.isinf(self.rotate_mb) else round(self.rotate_mb * 1e6)

    @property
    def rotate_after_s(self) -> float | None:
        """The writer's time limit (None: never rotate by time)."""
        return None if math.isinf(self.rotate_s) else self.rotate_s


_DEFAULT = LogSettings()


@dataclass(frozen=True, slots=True)
class _Keys:
    """The keys as TOML spells them (``dir = ""``: the default folder, resolved at load);
    the defaults are :class:`LogSettings`'s."""

    enabled: bool = _DEFAULT.enabled
    dir: str = ""
    rotate_mb: float = _DEFAULT.rotate_mb
    rotate_s: float = _DEFAULT.rotate_s
    queue_size: int = _DEFAULT.queue_size
    truth: bool = _DEFAULT.truth
    fsync: Literal["never", "chunk"] = _DEFAULT.fsync
