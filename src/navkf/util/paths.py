"""Where navkf keeps state between runs (logs, signing timestamps): one rule.

``$STATE_DIRECTORY`` under systemd (``StateDirectory=navkf``; its first entry),
else ``$XDG_STATE_HOME/navkf``, else ``~/.local/state/navkf``.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["state_dir"]


def state_dir() -> Path:
    """navkf's state folder (not created here)."""
    state = os.environ.get("STATE_DIRECTORY")
    if state:
        return Path(state.split(":")[0])
    xdg = os.environ.get("XDG_STATE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".local" / "state"
    return base / "navkf"
