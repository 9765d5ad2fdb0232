"""The Zenoh sessions a :class:`~navkf.service.daemon.Service` opens, recorded for a test."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from navkf.config.zenoh import ZenohSettings, open_session
from navkf.service import daemon as daemon_module


def recorded_sessions(
    monkeypatch: pytest.MonkeyPatch, wrap: Callable[[Any], Any] = lambda session: session
) -> list[Any]:
    """Every real session the service opens from now on, in order; the service gets each
    through ``wrap`` (e.g. a stand-in whose ``close`` fails after closing it)."""
    sessions: list[Any] = []

    def opening(settings: ZenohSettings) -> Any:
        sessions.append(open_session(settings))
        return wrap(sessions[-1])

    monkeypatch.setattr(daemon_module, "open_session", opening)
    return sessions
