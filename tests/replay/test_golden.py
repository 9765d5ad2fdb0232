"""Golden estimates (``tests/golden``): every number of a fixed replay, compiled and pure.

``make unit`` runs this with the compiled hot path and ``make unit-pure`` with the pure
one, both against the same committed files, and each run also replays with the other
build in a subprocess and compares the bytes: the two builds are one implementation.
A change that moves any estimate, by one bit, fails here; if it is intended,
``make golden`` rewrites the files and the diff shows what moved (docs/testing.md).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from navkf.core.samples import Truth
from navkf.core.topics import TRUTH_TOPIC
from navkf.logs import read_samples
from tests.conftest import REPO, _hot_path
from tests.replay import golden


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """This process's build: approach → CSV of the golden replay."""
    return golden.all_csv(tmp_path_factory.mktemp("golden"))


def _first_difference(got: str, want: str) -> str:
    for i, (a, b) in enumerate(zip(got.splitlines(), want.splitlines(), strict=False)):
        if a != b:
            return f"line {i + 1}:\n  got  {a}\n  want {b}"
    return f"{got.count(chr(10))} lines, want {want.count(chr(10))}"


@pytest.mark.parametrize("approach", golden.APPROACH_NAMES)
def test_the_replay_is_the_golden_file_bit_for_bit(replayed: dict[str, str], approach: str) -> None:
    path = golden.golden_path(approach)
    assert path.is_file(), f"{path} is missing: run `make golden`"
    want = path.read_text(encoding="utf-8")
    got = replayed[approach]
    mode, _ = _hot_path()
    assert got == want, (
        f"{mode} build: {path.name} differs at {_first_difference(got, want)}\n"
        "(intended? `make golden` and commit the diff)"
    )


def _rows(text: str) -> list[dict[str, str]]:
    header, *lines = text.splitlines()
    names = header.split(",")
    return [dict(zip(names, line.split(","), strict=True)) for line in lines]


def test_the_golden_files_are_estimates_of_the_simulated_motion(tmp_path: Path) -> None:
    """What is pinned is a filter at work on the log, not any numbers: checked against truth."""
    log = golden.write_log(tmp_path / "sim.mcap")
    truth = {s.stamp_ns: s for s in read_samples(log, [TRUTH_TOPIC]) if type(s) is Truth}
    assert len(truth) == round(golden.DURATION_S * golden.SIM.rate_hz) + 1
    files = {a: golden.golden_path(a).read_text(encoding="utf-8") for a in golden.APPROACH_NAMES}
    assert len(set(files.values())) == len(files)  # four different estimators
    rms = {}
    for approach, text in files.items():
        rows = _rows(text)
        assert {r["approach"] for r in rows} == {approach}
        stamps = [int(r["stamp_ns"]) for r in rows]
        assert stamps == sorted(truth)[-len(stamps) :]  # one estimate per 100 Hz step
        assert len(stamps) >= len(truth) - 1
        first_seq = int(rows[0]["seq"])
        assert [int(r["seq"]) for r in rows] == list(range(first_seq, first_seq + len(rows)))
        late = [r for r in rows if int(r["stamp_ns"]) >= 10_000_000_000]
        err = [float(r["position_m"]) - truth[int(r["stamp_ns"])].position_m for r in late]
        rms[approach] = math.sqrt(float(np.mean(np.square(err))))
        # every float is written to round-trip: at most 17 significant digits, parsed back equal
        for cell in (rows[-1][f] for f in golden.FIELDS if f.endswith(("_m", "_mps", "_mps2"))):
            assert repr(float(cell)) == cell
    # the aided filters well under the aid's σ (2.5 m), integration drifts off (measured:
    # closed 0.96 m, direct 15.1 m, filtered 3.2 m over 10-30 s)
    assert 0.3 < rms["closed_loop"] < 1.5 and 0.3 < rms["open_loop"] < 1.5
    assert rms["direct"] > 5 * rms["closed_loop"] and rms["filtered"] > 2 * rms["closed_loop"]
    closed = _rows(files["closed_loop"])[-1]
    assert 0.05 < float(closed["position_std_m"]) < 2.5


def _other_build(tmp_path: Path, mode: str) -> tuple[str, dict[str, str]]:
    """The build this process does not run: its name and the environment that imports it."""
    env = dict(os.environ)
    env.pop("NAVKF_EXPECT_PURE", None)
    if mode == "compiled":
        pure = tmp_path / "pure"
        shutil.copytree(
            REPO / "src" / "navkf",
            pure / "navkf",
            ignore=shutil.ignore_patterns("*.so", "__pycache__"),
        )
        env["PYTHONPATH"] = str(pure)
        env["NAVKF_EXPECT_PURE"] = "1"
        return "pure", env
    if not any((REPO / "src").glob("*__mypyc*.so")):
        pytest.skip(
            "no compiled build in src/ to compare with (`make native` builds it; without a C "
            "compiler there is only the pure one): the pure build is still compared to the "
            "golden files"
        )
    env["PYTHONPATH"] = str(REPO / "src")
    return "compiled", env


_OTHER_RUN = """
import sys
from tests.conftest import _hot_path
from tests.replay import golden
mode, problems = _hot_path()
assert not problems, problems
print(mode)
sys.exit(golden.main(["--print"]))
"""


def test_the_compiled_and_the_pure_build_give_the_same_bytes(
    replayed: dict[str, str], tmp_path: Path
) -> None:
    mode, _ = _hot_path()
    if os.environ.get("NAVKF_EXPECT_PURE"):
        assert mode == "pure"
    assert mode in ("compiled", "pure"), mode
    other, env = _other_build(tmp_path, mode)
    done = subprocess.run(
        [sys.executable, "-c", _OTHER_RUN],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    ran, _, stream = done.stdout.partition("\n")
    assert ran == other  # the subprocess really imported the other build
    theirs = {}
    for part in stream.split("== ")[1:]:
        name, _, text = part.partition("\n")
        theirs[name] = text
    assert list(theirs) == list(golden.APPROACH_NAMES)
    for name in golden.APPROACH_NAMES:
        where = _first_difference(replayed[name], theirs[name])
        assert theirs[name] == replayed[name], f"{name}: {mode} and {other} differ at {where}"
