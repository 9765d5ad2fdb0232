"""navkf tune: known truth recovered, the real flights' coverage, and the scale-out.

``--part sim``: three 20-min simulated logs (VRW 3 mg/√Hz, bias σ 5 mg, T_c 30 s, an aid
whose true σ is 0.32× the 2.5 m each fix claims, no delay; 1 Hz aids by default) tuned
together on ``--jobs`` processes: each parameter against its own 95 % interval and
within 20 % of the truth; the wall time and the count of likelihood evaluations.

``--part scale``: one batch of the fit's work (the gradient's n + 1 points) over 8 logs
on 1 process, 2 processes and a 2-worker ``LocalCluster`` (loopback): speed-up and
identical numbers.

``--part flights``: each flight of ``../shared/data/`` tuned on its own (``--aid``: GNSS
altitude + baro by default, the aids bench_flights fuses), then scored by bench_flights with
the tuned ``[filter]``: held-out coverage of the aid, and vertical velocity vs the GNSS
Doppler (held out: tune never sees it) with its σ coverage, defaults vs tuned.

    .venv/bin/python benchmarks/bench_tune.py --part sim [--jobs 2] [--minutes 20]
    .venv/bin/python benchmarks/bench_tune.py --part scale
    .venv/bin/python benchmarks/bench_tune.py --part flights [--aid gps,baro]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from navkf.estimator.model import AccelErrorModel
from navkf.report.flights import flight_config, score_flight
from navkf.sim import SimConfig
from navkf.sim.stream import write_sim_log
from navkf.tune.fit import _Objective, tune
from navkf.tune.likelihood import load_cached
from navkf.tune.output import coverage, filter_toml
from navkf.tune.params import ACCEL_PARAMS, aid_params
from navkf.util.batch import Batch

TRUTH = {
    "vrw_mg_per_rthz": 3.0,
    "bias_instability_mg": 5.0,
    "bias_tau_s": 30.0,
    "aids.gps.std_scale": 0.32,
    "aids.gps.delay_s": 0.0,
    "innovation_tail": 0.0,
}
NEAR_ZERO = {"aids.gps.delay_s": 0.02, "innovation_tail": 0.05}
"""Within 20 % of a truth of 0: below these (20 ms; more than 20 degrees of freedom)."""


def _sim_logs(
    folder: Path, n: int, seconds: float, aid_rate_hz: float, dof: float | None = None
) -> list[Path]:
    model = AccelErrorModel.from_datasheet(3.0, 5.0, 30.0)
    paths = []
    for seed in range(1, n + 1):
        path = folder / f"sim{seed}.mcap"
        config = SimConfig(
            aid_rate_hz=aid_rate_hz,
            accel=model,
            position_std_m=0.8,
            claimed_std_m=2.5,
            seed=seed,
            aid_noise_dof=dof,
        )
        write_sim_log(path, seconds, config)
        paths.append(path)
    return paths


def part_sim(args: argparse.Namespace) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        logs = _sim_logs(Path(tmp), 3, args.minutes * 60.0, args.aid_rate, args.aid_dof)
        started = time.perf_counter()
        with Batch(args.jobs) as batch:
            result = tune([(str(p), None) for p in logs], {}, batch)
        elapsed = time.perf_counter() - started
    noise = "Gaussian" if args.aid_dof is None else f"Student-t({args.aid_dof:g})"
    print(
        f"3 × {args.minutes:g} min at {args.aid_rate:g} Hz aids ({noise}), --jobs {args.jobs}: "
        f"{elapsed:.1f} s, {result.evaluations} likelihood evaluations "
        f"({result.evaluations * 3} filter runs); σ written × {result.sigma_factor:.4g}"
    )
    truths = dict(TRUTH)
    if args.aid_dof is not None:
        truths["innovation_tail"] = 1.0 / args.aid_dof
    # the likelihood's optimum against the truth (the written σ carry the heavy tails' factor)
    print("| parameter | truth | tuned (optimum) | 95 % interval | truth inside | within 20 % |")
    print("|---|---:|---:|---|---|---|")
    for f in result.fitted:
        truth = truths[f.param.key]
        if not f.identifiable:
            print(f"| {f.param.key} | {truth:g} | prior {f.optimum:.4g} | unidentifiable | | |")
            continue
        ratio = f.value / f.optimum if f.optimum else 1.0
        low, high = f.low / ratio, f.high / ratio
        inside = low <= truth <= high
        near = (
            abs(f.optimum - truth) <= 0.2 * truth if truth else f.optimum < NEAR_ZERO[f.param.key]
        )
        print(
            f"| {f.param.key} | {truth:g} | {f.optimum:.4g} | {low:.4g} – {high:.4g} | "
            f"{'yes' if inside else 'NO'} | {'yes' if near else 'NO'} |"
        )
    for log, b, a in zip(result.logs, result.before, result.after, strict=True):
        _, b1, _ = coverage(b)
        _, a1, a3 = coverage(a)
        print(f"{Path(log.path).name}: held-out 1σ {b1:.0%} -> {a1:.0%}, 3σ {a3:.0%}")


def part_scale(args: argparse.Namespace) -> None:
    import distributed

    with tempfile.TemporaryDirectory() as tmp:
        logs = [(str(p), None) for p in _sim_logs(Path(tmp), 8, args.minutes * 60.0, 1.0)]
        params = [*ACCEL_PARAMS, *aid_params("gps", 0.5)]
        x0 = [p.to_x(v) for p, v in zip(params, (1.0, 7.0, 6.0, 1.0, 0.0), strict=True)]
        points = [x0] + [
            [v + (0.01 if j == i else 0.0) for j, v in enumerate(x0)] for i in range(5)
        ]
        timings: dict[str, tuple[float, list[float]]] = {}

        def run(label: str, batch: Batch) -> None:
            batch.warm(load_cached, logs)  # every worker loads every log, untimed
            obj = _Objective(batch, logs, {}, params)
            started = time.perf_counter()
            values = obj.many(points)
            timings[label] = (time.perf_counter() - started, values)

        with Batch(1) as batch:
            run("--jobs 1", batch)
        with Batch(2) as batch:
            run("--jobs 2", batch)
        with (
            distributed.LocalCluster(
                n_workers=2,
                processes=True,
                threads_per_worker=1,
                host="127.0.0.1",
                dashboard_address=None,
            ) as cluster,
            distributed.Client(cluster) as client,
            Batch(dask=client) as batch,
        ):
            run("LocalCluster(2)", batch)
    base, values = timings["--jobs 1"]
    print(f"8 logs × {args.minutes:g} min, {len(points)} points = {8 * len(points)} filter runs")
    for label, (seconds, got) in timings.items():
        same = "identical" if got == values else "DIFFERENT"
        print(f"  {label:16s} {seconds:6.2f} s  speed-up {base / seconds:4.2f}×  numbers {same}")


def part_flights(args: argparse.Namespace) -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    import bench_flights as bf

    data = args.data.resolve()
    aids = tuple(a.strip() for a in args.aid.split(",") if a.strip())
    print(f"aids {'+'.join(aids)}; each flight tuned on itself; the Doppler held out")
    print()
    print(
        "| flight | tuned | held-out 1σ / 3σ before → after | vz RMS default → tuned "
        "| tuned / EKF, filter / smoothed | Doppler within 1σ / 3σ, default → tuned |"
    )
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for label, name, driver in bf.FLIGHTS:
            path = data / name
            if not path.exists():
                print(f"| {label} | absent | | | | |")
                continue
            config = flight_config(Path(tmp) / f"{name}.toml", driver, aids)
            try:
                with Batch(args.jobs) as batch:
                    result = tune([(str(path), str(config))], {}, batch)
            except Exception as exc:  # a refusal is a result here: printed
                print(f"| {label} | refused: {exc} | | | | |")
                continue
            toml = filter_toml(result)
            body = "\n".join(line for line in toml.splitlines() if not line.startswith("#"))
            before = score_flight(path, driver, Path(tmp), aids=aids)
            after = score_flight(path, driver, Path(tmp), aids=aids, filter_toml=body)
            _, b1, b3 = coverage(result.before[0])
            n, a1, a3 = coverage(result.after[0])
            if isinstance(before, str) or isinstance(after, str):
                vz = f"not scored: {before if isinstance(before, str) else after} | |"
            else:
                vz = (
                    f"{before.filtered_mps:.3f} → {after.filtered_mps:.3f} m/s | "
                    f"{after.filtered_mps / after.ekf_mps:.2f} / "
                    f"{after.smoothed_mps / after.ekf_mps:.2f} | "
                    f"{before.within_1:.0%} / {before.within_3:.0%} → "
                    f"{after.within_1:.0%} / {after.within_3:.0%}"
                )
            fitted = ", ".join(
                f"{f.param.key} {f.value:.3g}" for f in result.fitted if f.identifiable
            )
            print(
                f"| {label} | {fitted} | {b1:.0%} / {b3:.0%} → {a1:.0%} / {a3:.0%} ({n} fixes) "
                f"| {vz} |"
            )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("sim", "scale", "flights"), required=True)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--minutes", type=float, default=None)
    parser.add_argument("--aid-rate", type=float, default=1.0)
    parser.add_argument(
        "--aid-dof", type=float, default=None, help="sim: Student-t aid errors (default Gaussian)"
    )
    parser.add_argument(
        "--aid",
        default="gps,baro",
        help="flights: the aid kinds converted and fused, comma-separated (bench_flights' set)",
    )
    parser.add_argument("--data", type=Path, default=Path(__file__).parents[1] / "../shared/data")
    args = parser.parse_args()
    if args.minutes is None:
        args.minutes = 20.0 if args.part == "sim" else 2.0
    {"sim": part_sim, "scale": part_scale, "flights": part_flights}[args.part](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
