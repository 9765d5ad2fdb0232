"""Shared fixtures: the public test data folder, free loopback ports, seeded RNG."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _shared_data_dir() -> Path:
    env = os.environ.get("NAVKF_SHARED_DATA")
    if env:
        return Path(env)
    # CI clones the repo beside a copy of shared/, as /work/main stands beside /work/shared.
    return REPO.parent / "shared" / "data"


SHARED_DATA = _shared_data_dir()


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data`` (public third-party files); skips with the reason when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"public test data folder not found at {SHARED_DATA}")
    return SHARED_DATA


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@pytest.fixture
def tcp_port() -> int:
    return free_port()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261214)
