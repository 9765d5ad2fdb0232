"""Real MCAP logs written by the simulator into tmp_path (the replay tests' fixture)."""

from __future__ import annotations

from tests.replay.conftest import SimLog, sim_log

__all__ = ["SimLog", "sim_log"]
