"""Fixtures of the CAN tests: a pty-linked slcan pair (see ``ptyrelay.py``)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.drivers.can.ptyrelay import PtyRelay


@pytest.fixture
def relay() -> Iterator[PtyRelay]:
    """Two serial devices, ``relay.a`` and ``relay.b``, joined back to back."""
    with PtyRelay() as r:
        yield r
