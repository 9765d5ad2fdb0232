"""Per-sample cost of the product path, ``Pipeline.feed``, against FilterPy, same run.

Ours is what ``navkf run`` and ``navkf replay`` execute per input: ``Pipeline.feed``
on every :class:`AccelSample` (100 Hz) and :class:`PositionFix` (1 Hz or 10 Hz) of a
simulated stream — validation, resampling, the closed-loop step with its covariance,
the history ring for delayed aids, gating, health and one ``Estimate`` per step with
its σ. The peer is FilterPy's ``KalmanFilter`` with the same Φ, Q_d, H, R, P₀:
``predict`` per accelerometer sample and ``update`` per aid (covariance and error
state only: no INS, no checks, no output records — the comparison favours FilterPy).
Repetitions are interleaved (ours, FilterPy, ...) and medians reported; the final
covariances are compared so that both did the same work.

The hot path is compiled by mypyc where a C compiler exists (``setup.py``); run it
pure with ``make unit-pure``'s tree: ``PYTHONPATH=build/pure python benchmarks/...``.

Run: ``.venv/bin/python benchmarks/bench_estimator.py [--seconds 60] [--repeats 9]
[--json PATH]``. Not a test: nothing is asserted, the goal (ratio >= 5) is printed.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from filterpy.kalman import KalmanFilter as FilterPyKF

from navkf.core.pipeline import Pipeline
from navkf.core.samples import AccelSample, InputSample, PositionFix
from navkf.estimator import ErrorStateModel, navigator
from navkf.sim import SimConfig, simulate

GOAL_RATIO = 5.0


def stream(seconds: float, aid_rate_hz: float) -> list[InputSample]:
    """The simulator's samples as a driver puts them on the bus (aid after its accel)."""
    block = simulate(seconds, SimConfig(seed=0, aid_rate_hz=aid_rate_hz))
    out: list[InputSample] = []
    for stamp, accel, aid, has_aid in zip(
        block.stamp_ns.tolist(),
        block.accel_meas_mps2.tolist(),
        block.aid_position_m.tolist(),
        block.aid_mask.tolist(),
        strict=True,
    ):
        out.append(AccelSample(stamp, accel, "sim"))
        if has_aid:
            out.append(PositionFix(stamp, aid, block.position_std_m, "sim"))
    return out


def pipeline(samples: list[InputSample]) -> tuple[float, np.ndarray, int]:
    pipe = Pipeline()
    feed = pipe.feed
    estimates = 0
    start = time.perf_counter()
    for sample in samples:
        if feed(sample) is not None:
            estimates += 1
    elapsed = time.perf_counter() - start
    last = pipe.navigator.estimate() if pipe.navigator else None
    assert last is not None
    sigma = np.array([last.position_std_m, last.velocity_std_mps, last.accel_bias_std_mps2])
    return elapsed, sigma, estimates


def filterpy(samples: list[InputSample]) -> tuple[float, np.ndarray, int]:
    model = ErrorStateModel()
    Phi, Qd = model.discrete()
    f = FilterPyKF(dim_x=3, dim_z=1)
    f.F, f.Q, f.H, f.R, f.P = Phi, Qd, model.H(), model.R(), model.P0()
    f.x = np.zeros((3, 1))
    predict, update = f.predict, f.update
    # the same work list as ours: predict per accelerometer sample, update per aid
    work = [(type(s) is PositionFix, getattr(s, "position_m", 0.0)) for s in samples[1:]]
    steps = 0
    start = time.perf_counter()
    for is_aid, z in work:
        if is_aid:
            update(z)
        else:
            predict()
            steps += 1
    elapsed = time.perf_counter() - start
    return elapsed, np.sqrt(np.diag(f.P)), steps


RUNNERS = {"pipeline": pipeline, "filterpy": filterpy}


def bench(seconds: float, repeats: int) -> dict[str, Any]:
    results: dict[str, Any] = {}
    for aid_rate_hz in (1.0, 10.0):
        samples = stream(seconds, aid_rate_hz)
        n_accel = sum(1 for s in samples if type(s) is AccelSample)
        for runner in RUNNERS.values():  # warm up caches and the interpreter
            runner(samples[:300])
        times: dict[str, list[float]] = {name: [] for name in RUNNERS}
        finals: dict[str, np.ndarray] = {}
        for _ in range(repeats):  # interleaved
            for name, runner in RUNNERS.items():
                elapsed, sigma, _ = runner(samples)
                times[name].append(elapsed / n_accel * 1e6)
                finals[name] = sigma
        medians = {name: statistics.median(v) for name, v in times.items()}
        results[f"aid_{aid_rate_hz:g}Hz"] = {
            "accel_samples": n_accel,
            "aids": len(samples) - n_accel,
            "median_us_per_accel_sample": medians,
            "min_us_per_accel_sample": {name: min(v) for name, v in times.items()},
            "all_us_per_accel_sample": times,
            "ratio_filterpy_over_pipeline": medians["filterpy"] / medians["pipeline"],
            # both reach the same steady-state Riccati solution from their own start
            "final_sigma_max_rel_diff": float(
                np.max(np.abs(finals["pipeline"] - finals["filterpy"]) / finals["filterpy"])
            ),
        }
    return results


def hot_path_mode() -> str:
    path = str(navigator.__file__)
    return "compiled (mypyc)" if not path.endswith(".py") else "pure Python"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=9, help="interleaved repetitions")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    results = bench(args.seconds, args.repeats)
    mode = hot_path_mode()
    print(
        f"python {platform.python_version()} on {platform.machine()}, hot path {mode}; "
        f"{args.seconds:g} s at 100 Hz, {args.repeats} interleaved repetitions, medians"
    )
    for case, r in results.items():
        print(f"\n{case}: {r['accel_samples']} accelerometer samples, {r['aids']} aids")
        for name, us in r["median_us_per_accel_sample"].items():
            low = r["min_us_per_accel_sample"][name]
            print(f"  {name:<9} {us:7.3f} µs per accelerometer sample (min {low:.3f})")
        ratio = r["ratio_filterpy_over_pipeline"]
        verdict = "meets" if ratio >= GOAL_RATIO else "MISSES"
        diff = r["final_sigma_max_rel_diff"]
        print(
            f"  FilterPy / Pipeline.feed = {ratio:.1f}x ({verdict} the {GOAL_RATIO:g}x goal); "
            f"final σ agree to {diff:.1e}"
        )
        if not math.isfinite(diff) or diff > 1e-3:
            print("  WARNING: the two filters did not reach the same covariance")
    if args.json:
        payload = {
            "python": platform.python_version(),
            "hot_path": mode,
            "seconds": args.seconds,
            "repeats": args.repeats,
            "results": results,
        }
        args.json.write_text(json.dumps(payload, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
