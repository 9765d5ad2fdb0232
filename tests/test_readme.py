"""The README's test counts (its ``make test`` row) against the suite as it is collected.

The CI row quotes how many tests each run has (``N tests compiled: P passed, S skipped``,
then the pure run's ``P passed, S skipped``). How many pass or skip is only known from a
run; how many there are is known from collecting, which takes seconds: a test added or
removed without the row being updated from the next CI run fails here. (The demo table
is pinned by ``tests/test_demo.py::test_readme_demo_table_is_what_make_demo_prints``.)
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys

import pytest

from tests.conftest import REPO

README = REPO / "README.md"
MAKEFILE = REPO / "Makefile"

_ROW = re.compile(
    r"^\| `make test` on a clean clone \(`\.ci/run`\) \| (?P<compiled>\d+) tests compiled: "
    r"(?P<c_passed>\d+) passed, (?P<c_skipped>\d+) skipped\b.*?"
    r"the numerical part pure: (?P<p_passed>\d+) passed, (?P<p_skipped>\d+) skipped\b",
    re.MULTILINE,
)


def readme_counts() -> dict[str, int]:
    found = _ROW.search(README.read_text(encoding="utf-8"))
    assert found is not None, "README: the `make test` row is missing or reformatted"
    return {k: int(v) for k, v in found.groupdict().items()}


def pure_tests() -> list[str]:
    """The Makefile's default ``PURE_TESTS`` (what ``make unit-pure`` runs)."""
    text = MAKEFILE.read_text(encoding="utf-8").replace("\\\n", " ")
    found = re.search(r"^PURE_TESTS \?=(.*)$", text, re.MULTILINE)
    assert found is not None, "Makefile: no PURE_TESTS ?= line"
    return shlex.split(found[1])


def collected(*paths: str) -> int:
    """How many tests ``pytest PATHS`` would run (collection only, no -m/-k selection)."""
    argv = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider"]
    done = subprocess.run(
        [*argv, *paths],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    found = re.search(r"^(\d+) tests? collected", done.stdout, re.MULTILINE)
    assert found is not None, done.stdout[-2000:]
    return int(found[1])


def test_the_pure_test_list_names_what_exists() -> None:
    paths = pure_tests()
    assert "tests/replay" in paths and "tests/drivers/test_ulog.py" in paths
    missing = [p for p in paths if not (REPO / p).exists()]
    assert not missing, f"Makefile PURE_TESTS names what does not exist: {missing}"


@pytest.mark.slow  # collects the whole suite twice in subprocesses (≈ 30 s)
def test_the_readme_test_counts_are_the_suites() -> None:
    readme = readme_counts()
    # the row is one run's: what passed and skipped adds up to what was run
    assert readme["c_passed"] + readme["c_skipped"] == readme["compiled"], readme
    counts = {"compiled": collected("tests"), "pure": collected(*pure_tests())}
    quoted = {"compiled": readme["compiled"], "pure": readme["p_passed"] + readme["p_skipped"]}
    assert quoted == counts, (
        f"README's `make test` row counts {quoted} tests, the suite has {counts}: "
        "update the row from the next `bash .ci/run`"
    )
