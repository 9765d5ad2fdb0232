"""Real MCAP logs written by the simulator into tmp_path."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from navkf.sim import SimConfig
from navkf.sim.stream import write_sim_log

SimLog = Callable[..., Path]


@pytest.fixture
def sim_log(tmp_path: Path) -> SimLog:
    """``sim_log(duration_s, name=..., **SimConfig fields)`` → path of a finished sim log."""

    def make(duration_s: float = 20.0, name: str = "sim.mcap", **config: object) -> Path:
        path = tmp_path / name
        write_sim_log(path, duration_s, SimConfig(**config))  # type: ignore[arg-type]
        return path

    return make
