"""navkf on the real flights of ``../shared/data``: the table of the README.

For every flight log with a GNSS Doppler vertical velocity and an autopilot EKF,
:func:`navkf.report.flights.score_flight` (see its module for what is scored and how):
navkf's filter and RTS smoother with the Doppler held out, against the Doppler and beside
the autopilot's own EKF on the same window, and navkf's σ coverage.

    .venv/bin/python benchmarks/bench_flights.py [--data ../shared/data] [--fuse-doppler]
        [--aids gps,baro] [--filter "TOML"] [--doppler-noise measured|receiver|none] [--events]
        [--trends]

``--trends``: what each flight's aids say of the vertical velocity by themselves, from its
first accelerometer sample to its end: the least-squares climb rate of the GNSS altitude
and of the baro (± its standard error) beside the Doppler's mean.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from navkf.core.samples import AccelSample, PositionFix, VelocityFix
from navkf.core.topics import INPUT_TOPICS
from navkf.logs.source import LogSource
from navkf.replay.imports import convert_log
from navkf.report.flights import WARMUP_S, FlightScore, flight_config, score_flight

FLIGHTS = (
    ("PX4 hop (simulation)", "pyulog_sample_px4_events.ulg", "ulog"),
    ("ArduCopter 3.4", "arducopter344_flight.bin", "dataflash"),
    ("PX4 1.9, accel at 8.6 Hz", "px4_fmuv3_lowrate_accel.ulg", "ulog"),
    ("PX4 at rest (6.5 s)", "pyulog_sample_log_small.ulg", "ulog"),
    ("PX4 1.12 at rest (9 s)", "px4_fmuv5_roboto.ulg", "ulog"),
)
DECIMATED = "px4_fmuv3_lowrate_accel.ulg"


def trends(path: Path, driver: str, tmp: Path) -> str:
    """The climb rate each altitude aid gives by itself (line fit ± standard error, m/s)
    and the Doppler's mean, from the first accelerometer sample to the end."""
    config = flight_config(
        tmp / f"{path.stem}.trends.toml", driver, ("gps", "baro", "gps_velocity")
    )
    conv = tmp / f"{path.stem}.trends.mcap"
    convert_log(path, conv, config_path=config)
    with LogSource(conv) as source:
        inputs = [s for _, _, _, s in source.records(INPUT_TOPICS)]
    start_ns = min(s.stamp_ns for s in inputs if type(s) is AccelSample)
    parts = []
    for kind in ("gps", "baro"):
        fixes = [s for s in inputs if type(s) is PositionFix and s.kind == kind]
        t = np.array([s.stamp_ns - start_ns for s in fixes if s.stamp_ns >= start_ns]) / 1e9
        z = np.array([s.position_m for s in fixes if s.stamp_ns >= start_ns])
        if t.size < 3:
            parts.append(f"{kind} {t.size} fixes")
            continue
        (rate, _), cov = np.polyfit(t, z, 1, cov=True)
        parts.append(f"{kind} {rate:+.4f} ± {np.sqrt(cov[0, 0]):.4f} m/s ({t.size} fixes)")
    doppler = [s.velocity_mps for s in inputs if type(s) is VelocityFix and s.stamp_ns >= start_ns]
    if doppler:
        parts.append(f"Doppler mean {np.mean(doppler):+.4f} m/s ({len(doppler)} samples)")
    return "; ".join(parts)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path(__file__).parents[1] / "../shared/data")
    parser.add_argument("--aids", default="gps,baro", help="aids fused (comma-separated)")
    parser.add_argument("--fuse-doppler", action="store_true")
    parser.add_argument("--filter", default="", help="a [filter] TOML snippet to apply")
    parser.add_argument("--events", action="store_true", help="print navkf's last events")
    parser.add_argument(
        "--trends", action="store_true", help="print each aid's own climb rate over the log"
    )
    parser.add_argument(
        "--doppler-noise",
        choices=("measured", "receiver", "none"),
        default="measured",
        help="the Doppler's own noise in σ coverage: measured from its series (default), "
        "the receiver's figure, or none (the Doppler taken as truth)",
    )
    args = parser.parse_args()
    data = args.data.resolve()
    if not data.is_dir():
        print(f"no flight logs: {data} is absent", file=sys.stderr)
        return 1
    aids = [a.strip() for a in args.aids.split(",") if a.strip()]
    mode = (
        "Doppler fused on every other sample, scored on the others"
        if args.fuse_doppler
        else ("Doppler held out")
    )
    print(f"aids {'+'.join(aids)}; {mode}; window from {WARMUP_S:g} s after the position")
    print()
    print(
        "| flight | navkf filter | navkf smoothed | autopilot EKF | filter/EKF | smoothed/EKF "
        "| zero velocity | within 1σ / 3σ | samples | lag |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    scores: list[FlightScore] = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, name, driver in FLIGHTS:
            path = data / name
            if not path.exists():
                print(f"| {label} | absent | | | | | | | |")
                continue
            got = score_flight(
                path,
                driver,
                Path(tmp),
                aids=tuple(aids),
                fuse_doppler=args.fuse_doppler,
                filter_toml=args.filter,
                doppler_noise=args.doppler_noise,
            )
            if isinstance(got, str):
                print(f"| {label} | {got} | | | | | | | |")
                continue
            scores.append(got)
            print(
                f"| {label} (`{name}`) | {got.filtered_mps:.3f} | {got.smoothed_mps:.3f} | "
                f"{got.ekf_mps:.3f} ({got.ekf_label}) | {got.filtered_mps / got.ekf_mps:.2f} | "
                f"{got.smoothed_mps / got.ekf_mps:.2f} | {got.zero_mps:.3f} | "
                f"{got.within_1:.0%} / {got.within_3:.0%} | {got.n} | {got.lag_s:.2f} s |"
            )
            if args.events:
                for event in got.events[-8:]:
                    print(f"    {event}")
            if args.trends:
                print(f"    aids alone: {trends(path, driver, Path(tmp))}")
    flights = [s for s in scores if s.flight != DECIMATED]
    if flights:
        ratio_f = [s.filtered_mps / s.ekf_mps for s in flights]
        ratio_s = [s.smoothed_mps / s.ekf_mps for s in flights]
        print()
        print(
            f"not decimated ({len(flights)}): filter/EKF ≤ 1.0 on "
            f"{sum(r <= 1.0 for r in ratio_f)}, "
            f"≤ 1.3 on {sum(r <= 1.3 for r in ratio_f)}; smoothed/EKF ≤ 0.8 on "
            f"{sum(r <= 0.8 for r in ratio_s)}, ≤ 1.0 on {sum(r <= 1.0 for r in ratio_s)}; "
            f"1σ in 55-80 % on {sum(0.55 <= s.within_1 <= 0.80 for s in flights)}, "
            f"3σ ≥ 95 % on {sum(s.within_3 >= 0.95 for s in flights)}"
        )
    for s in scores:
        if s.flight == DECIMATED:
            print(
                f"decimated: filter {s.filtered_mps:.3f} m/s vs zero velocity {s.zero_mps:.3f}; "
                f"within 3σ {s.within_3:.0%}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
