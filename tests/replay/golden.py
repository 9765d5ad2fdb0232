"""Golden estimates: a fixed simulated log replayed by each approach, written bit-exactly.

What ``navkf replay`` does for a user (:func:`~navkf.replay.replay_log` with the
:func:`~navkf.replay.resolve_filter` of ``--approach NAME``) on a seeded simulated log
(:func:`~navkf.sim.stream.write_sim_log`), the estimates then read back from the output
log and written as CSV, floats with ``repr`` (shortest round-trip form: every bit). One
file per approach under ``tests/golden/`` is committed, as PX4's change-indication CSVs
are: a change in any number is a visible diff. ``test_golden.py`` compares the compiled
and the pure build to the same files, and the two builds to each other.

``python -m tests.replay.golden DIR`` writes the files into DIR (``make golden``:
``tests/golden``); ``--print NAME`` writes one approach's CSV to stdout (the other
build's run, in a subprocess).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from navkf.core.samples import Estimate
from navkf.core.topics import ESTIMATE_TOPIC
from navkf.estimator.approaches import APPROACHES
from navkf.logs import read_samples
from navkf.logs.source import LogSource
from navkf.replay import replay_log, resolve_filter
from navkf.sim.scenario import SimConfig
from navkf.sim.stream import write_sim_log

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "golden"
DURATION_S = 30.0
SIM = SimConfig(seed=24, aid_rate_hz=2.0)
"""The default sinusoid at 100 Hz; a 2 Hz aid: 60 corrections besides 3001 steps."""
APPROACH_NAMES = tuple(APPROACHES)
FIELDS = Estimate._fields


def golden_path(approach: str, directory: Path = GOLDEN_DIR) -> Path:
    return directory / f"replay_{approach}.csv"


def write_log(path: Path) -> Path:
    """The fixed simulated log (seeded: the same bytes of samples on every run)."""
    write_sim_log(path, DURATION_S, SIM)
    return path


def _cell(value: object) -> str:
    # repr: the shortest string that parses back to the same float (17 digits at most)
    return repr(value) if isinstance(value, float) else str(value)


def replay_csv(log: Path, approach: str, work: Path) -> str:
    """``navkf replay LOG --approach APPROACH``'s estimates as CSV text."""
    with LogSource(log) as source:  # as the CLI resolves it: the log's metadata, --approach
        setup = resolve_filter(None, source.metadata, approach)
    out = work / f"{log.stem}.replay-{approach}.mcap"
    replay_log(log, out, setup=setup)
    lines = [",".join(FIELDS)]
    for estimate in read_samples(out, [ESTIMATE_TOPIC], strict=True):
        assert type(estimate) is Estimate, estimate
        lines.append(",".join(_cell(v) for v in estimate))
    return "\n".join(lines) + "\n"


def all_csv(work: Path) -> dict[str, str]:
    """Approach → CSV of one fixed log replayed by each approach (files under ``work``)."""
    log = write_log(work / "golden_sim.mcap")
    return {name: replay_csv(log, name, work) for name in APPROACH_NAMES}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.replay.golden")
    parser.add_argument("directory", nargs="?", type=Path, default=GOLDEN_DIR)
    parser.add_argument("--print", dest="show", action="store_true", help="all CSVs to stdout")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        got = all_csv(Path(tmp))
    if args.show:
        # one stream, each file introduced by its name: the other build's run for the test
        for name, text in got.items():
            sys.stdout.write(f"== {name}\n{text}")
        return 0
    args.directory.mkdir(parents=True, exist_ok=True)
    for name, text in got.items():
        path = golden_path(name, args.directory)
        path.write_text(text, encoding="utf-8", newline="\n")
        print(f"wrote {path} ({text.count(chr(10)) - 1} estimates)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
