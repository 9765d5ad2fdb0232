"""Scratch-only pytest plugin: a mutant's test process ends with pytest's exit code as soon
as the session finishes, so an unclosed Zenoh session cannot hang its interpreter's exit."""

import os
import sys

import pytest


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if os.environ.get("MUTANT_UNDER_TEST", "").startswith("navkf."):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(exitstatus))
