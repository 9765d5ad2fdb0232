"""Every MAVLink test keeps signing state (and any other navkf state) in its own folder."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _own_state_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the default signing_state is under $XDG_STATE_HOME: never the user's home in a test;
    # daemons started as subprocesses inherit it
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
