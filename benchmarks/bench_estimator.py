"""Per-sample cost of the streaming closed-loop filter against FilterPy, same model, same run.

Streaming step = ``ClosedLoopKF.propagate`` on every 100 Hz accelerometer sample
plus ``correct`` when an aid arrives (1 Hz or 100 Hz). The peer is FilterPy's
``KalmanFilter`` with the same Φ, Q_d, H, R, P₀: ``predict`` every sample,
``update`` at the aid (covariance only, no INS: the comparison favours FilterPy).
Repetitions are interleaved (ours, FilterPy, ours, ...) and the medians are
reported. Also shown: ours when ``stds()`` is read every sample (as
``Navigator.estimate`` does) and the generic NumPy ``KalmanFilter``.

Run: ``.venv/bin/python benchmarks/bench_estimator.py [--seconds 60] [--repeats 9]
[--json PATH]``. Not a test: nothing is asserted, the goal (ratio >= 10) is printed.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from filterpy.kalman import KalmanFilter as FilterPyKF

from navkf.estimator import ClosedLoopKF, ErrorStateModel, KalmanFilter
from navkf.sim import SimConfig, simulate

GOAL_RATIO = 10.0
DT_S = 0.01


def ours(model: ErrorStateModel, accel: list[float], aid: list[float]) -> tuple[float, Any]:
    kf = ClosedLoopKF(model)
    propagate, correct = kf.propagate, kf.correct
    start = time.perf_counter()
    for a, z in zip(accel, aid, strict=True):
        propagate(a, DT_S)
        if z == z:  # not NaN: an aid at this sample
            correct(z, 2.5)
    elapsed = time.perf_counter() - start
    return elapsed, kf.covariance()


def ours_with_stds(
    model: ErrorStateModel, accel: list[float], aid: list[float]
) -> tuple[float, Any]:
    kf = ClosedLoopKF(model)
    propagate, correct, stds = kf.propagate, kf.correct, kf.stds
    start = time.perf_counter()
    for a, z in zip(accel, aid, strict=True):
        propagate(a, DT_S)
        if z == z:
            correct(z, 2.5)
        stds()
    elapsed = time.perf_counter() - start
    return elapsed, kf.covariance()


def generic(model: ErrorStateModel, accel: list[float], aid: list[float]) -> tuple[float, Any]:
    Phi, Qd = model.discrete()
    H, R = model.H(), model.R()
    kf = KalmanFilter(np.zeros(3), model.P0())
    start = time.perf_counter()
    for _a, z in zip(accel, aid, strict=True):
        kf.predict(Phi, Qd)
        if z == z:
            kf.update(z, H, R)
    elapsed = time.perf_counter() - start
    return elapsed, kf.P


def filterpy(model: ErrorStateModel, accel: list[float], aid: list[float]) -> tuple[float, Any]:
    Phi, Qd = model.discrete()
    f = FilterPyKF(dim_x=3, dim_z=1)
    f.F, f.Q, f.H, f.R, f.P = Phi, Qd, model.H(), model.R(), model.P0()
    f.x = np.zeros((3, 1))
    predict, update = f.predict, f.update
    start = time.perf_counter()
    for _a, z in zip(accel, aid, strict=True):
        predict()
        if z == z:
            update(z)
    elapsed = time.perf_counter() - start
    return elapsed, f.P


Runner = Callable[[ErrorStateModel, list[float], list[float]], tuple[float, Any]]
RUNNERS: dict[str, Runner] = {
    "closed_loop": ours,
    "filterpy": filterpy,
    "closed_loop+stds": ours_with_stds,
    "generic_numpy": generic,
}


def bench(seconds: float, repeats: int) -> dict[str, Any]:
    model = ErrorStateModel()
    results: dict[str, Any] = {}
    for aid_rate_hz in (1.0, 100.0):
        block = simulate(seconds, SimConfig(seed=0, aid_rate_hz=aid_rate_hz))
        accel = [float(a) for a in block.accel_meas_mps2[1:]]
        aid = [float(z) for z in block.aid_position_m[1:]]
        n = len(accel)
        for runner in RUNNERS.values():  # warm up caches and the interpreter
            runner(model, accel[:200], aid[:200])
        times: dict[str, list[float]] = {name: [] for name in RUNNERS}
        finals: dict[str, Any] = {}
        for _ in range(repeats):  # interleaved
            for name, runner in RUNNERS.items():
                elapsed, P = runner(model, accel, aid)
                times[name].append(elapsed / n * 1e6)
                finals[name] = np.asarray(P, dtype=float)
        medians = {name: statistics.median(v) for name, v in times.items()}
        reference = finals["filterpy"]
        results[f"aid_{aid_rate_hz:g}Hz"] = {
            "samples": n,
            "aids": sum(1 for z in aid if z == z),
            "median_us_per_sample": medians,
            "all_us_per_sample": times,
            "ratio_filterpy_over_closed_loop": medians["filterpy"] / medians["closed_loop"],
            "ratio_filterpy_over_closed_loop_with_stds": medians["filterpy"]
            / medians["closed_loop+stds"],
            "final_P_max_rel_diff_vs_filterpy": {
                name: float(np.max(np.abs(P - reference) / np.abs(reference)))
                for name, P in finals.items()
            },
        }
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=9, help="interleaved repetitions")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args(argv)
    results = bench(args.seconds, args.repeats)
    print(
        f"python {platform.python_version()} on {platform.machine()}, {args.seconds:g} s "
        f"at 100 Hz, {args.repeats} interleaved repetitions, medians"
    )
    for case, r in results.items():
        print(f"\n{case}: {r['samples']} samples, {r['aids']} aids")
        for name, us in r["median_us_per_sample"].items():
            diff = r["final_P_max_rel_diff_vs_filterpy"][name]
            print(f"  {name:<18} {us:8.3f} µs/sample   (final P vs FilterPy: {diff:.1e})")
        ratio = r["ratio_filterpy_over_closed_loop"]
        verdict = "meets" if ratio >= GOAL_RATIO else "MISSES"
        with_stds = r["ratio_filterpy_over_closed_loop_with_stds"]
        print(
            f"  FilterPy / closed_loop = {ratio:.1f}x ({verdict} the {GOAL_RATIO:g}x goal); "
            f"with stds() per sample {with_stds:.1f}x"
        )
    if args.json:
        payload = {
            "python": platform.python_version(),
            "seconds": args.seconds,
            "repeats": args.repeats,
            "results": results,
        }
        args.json.write_text(json.dumps(payload, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
