"""``navkf replay --smooth``: time and peak memory of the smoothing pass, 15 min vs 60 min.

Simulates an hour of the seed scenario and its first 15 minutes (the same seed:
the shorter log is a prefix of the longer), replays both (``replay_log``, not
timed), then smooths each replay output (:func:`navkf.replay.smooth.smooth_log`:
re-run the closed-loop filter recording every step, RTS backwards, rewrite
the log with ``/navkf/smoothed``) in a fresh subprocess per measurement:

* time: wall time of ``smooth_log`` and of its stages (record, RTS) — min of
  ``--repeats`` runs;
* memory: ``tracemalloc`` peak of the smoothing (NumPy reports its buffers to
  tracemalloc), in its own run (tracing slows Python down), and the peak RSS
  growth over the process's RSS before smoothing (``ru_maxrss``).

Linear in log length means 60-min / 15-min ≈ 4 for every figure (a little
less where a fixed cost is amortised). Run:
``.venv/bin/python benchmarks/bench_smoother.py [--repeats 3] [--json PATH]``.
Not a test: nothing is asserted; the ratios are printed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

_CHILD = r"""
import json, resource, sys, time, tracemalloc
from navkf.logs.source import LogSource
from navkf.replay.filter_setup import resolve_filter
from navkf.replay.smooth import StepRecorder, _record, smooth_log
path, mode = sys.argv[1], sys.argv[2]
with LogSource(path) as log:
    setup = resolve_filter(metadata=log.metadata)
out = {}
if mode == "time":
    with LogSource(path) as log:
        t0 = time.perf_counter()
        rec = _record(log, setup.pipeline)
        t1 = time.perf_counter()
        rec.smooth()
        t2 = time.perf_counter()
    out.update(record_s=t1 - t0, rts_s=t2 - t1, steps=len(rec))
    del rec
    t3 = time.perf_counter()
    smooth_log(path, setup)
    out["smooth_log_s"] = time.perf_counter() - t3
else:
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    smooth_log(path, setup)
    out["tracemalloc_peak_mb"] = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    out["rss_growth_mb"] = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1e3
print(json.dumps(out))
"""


def _child(path: Path, mode: str) -> dict[str, Any]:
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, str(path), mode],
        capture_output=True,
        text=True,
        check=True,
        timeout=1800,
    )
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    from navkf.replay import replay_log
    from navkf.sim import SimConfig
    from navkf.sim.stream import write_sim_log

    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="navkf-bench-smooth-") as folder:
        for minutes in (15, 60):
            raw = Path(folder) / f"sim{minutes}.mcap"
            out = Path(folder) / f"replay{minutes}.mcap"
            write_sim_log(raw, minutes * 60.0, SimConfig(seed=0))
            replay_log(raw, out)
            raw.unlink()
            times = [_child(out, "time") for _ in range(args.repeats)]
            memory = _child(out, "memory")
            best = {k: min(t[k] for t in times) for k in times[0]}
            results[f"{minutes} min"] = {
                **best,
                **memory,
                "log_mb": os.path.getsize(out) / 1e6,
            }
            print(f"{minutes} min: {json.dumps(results[f'{minutes} min'])}", flush=True)
    short, long_ = results["15 min"], results["60 min"]
    print("\n| figure | 15 min | 60 min | 60/15 |\n|---|---:|---:|---:|")
    for key, unit in (
        ("steps", ""),
        ("record_s", "s"),
        ("rts_s", "s"),
        ("smooth_log_s", "s"),
        ("tracemalloc_peak_mb", "MB"),
        ("rss_growth_mb", "MB"),
    ):
        a, b = short[key], long_[key]
        print(f"| {key} | {a:.4g} {unit} | {b:.4g} {unit} | {b / a:.2f} |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
