"""navkf on real flights: vertical velocity against the log's own GNSS Doppler, held out.

For every flight log in ``../shared/data/`` that has a GNSS Doppler vertical velocity,
the log is converted (``navkf log convert``'s :func:`~navkf.replay.imports.convert_log`)
with the aids named by ``--aids`` (default GNSS altitude and baro: the Doppler is *not*
fused) and run through the :class:`~navkf.pipeline.Pipeline` that ``navkf replay``
runs, recorded for the RTS smoother as ``navkf replay --smooth`` does. Scored at every
Doppler stamp of the same window (from 5 s after navkf's position is known to the end,
where navkf and the autopilot both have a value):

* RMS of navkf's filtered and smoothed vertical velocity and of the autopilot's own EKF
  (PX4 EKF2 ``vehicle_local_position.vz``, ArduPilot ``NKF1``/``XKF1`` ``VD``) against the
  Doppler — the EKF fuses the Doppler it is scored against, navkf does not;
* σ coverage: the share of Doppler samples within 1σ / 3σ of navkf's filtered velocity,
  σ² = navkf's velocity variance + the receiver's own Doppler variance (``s_variance_m_s``,
  ``GPA.SAcc``): the Doppler is no truth;
* ``zero``: the RMS of assuming the vehicle still (the Doppler's own RMS).

A GNSS solution describes an instant 0.1-0.2 s before its stamp, so the Doppler is
compared at its stamp minus a latency: the one (on a 10 ms grid, -0.4 .. +0.1 s) at which
the *autopilot's* EKF fits it best — chosen by the peer, the same for navkf — printed as
``lag``.

``--fuse-doppler``: every other Doppler sample is fused too (``gps_velocity``), the score
taken on the others only.

    .venv/bin/python benchmarks/bench_flights.py [--data ../shared/data] [--fuse-doppler]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from navkf.filter_config import filter_config
from navkf.logs import LogReader
from navkf.logs.source import LogSource
from navkf.metrics import rms
from navkf.replay.imports import convert_log
from navkf.replay.smooth import StepRecorder
from navkf.report.reference import DOPPLER, at_stamps, read_references
from navkf.samples import Estimate, VelocityFix
from navkf.topics import INPUT_TOPICS

FLIGHTS = (
    ("PX4 hop (simulation)", "pyulog_sample_px4_events.ulg", "ulog"),
    ("ArduCopter 3.4", "arducopter344_flight.bin", "dataflash"),
    ("PX4 1.9, accel at 8.6 Hz", "px4_fmuv3_lowrate_accel.ulg", "ulog"),
    ("PX4 at rest (6.5 s)", "pyulog_sample_log_small.ulg", "ulog"),
    ("PX4 1.12 at rest (9 s)", "px4_fmuv5_roboto.ulg", "ulog"),
)
DECIMATED = "px4_fmuv3_lowrate_accel.ulg"
WARMUP_S = 2.0
DOPPLER_SIGMA = True  # σ coverage counts the receiver's own Doppler σ (--no-doppler-sigma: not)

# the receiver's own Doppler σ, per raw topic: (field, time field, is a variance)
_DOPPLER_STD = {
    "/ulog/vehicle_gps_position": ("s_variance_m_s", "timestamp", False),
    "/ulog/sensor_gps": ("s_variance_m_s", "timestamp", False),
    "/dataflash/GPA": ("SAcc", "TimeUS", False),
}


@dataclass
class Score:
    flight: str
    filtered_mps: float
    smoothed_mps: float
    ekf_mps: float
    zero_mps: float
    within_1: float
    within_3: float
    n: int
    ekf_label: str
    events: list[str]
    lag_s: float


def _doppler_std(conv: Path) -> tuple[np.ndarray, np.ndarray]:
    with LogReader(conv) as reader:
        for topic, (key, time_key, _) in _DOPPLER_STD.items():
            if topic not in reader.topics:
                continue
            rows = []
            for _, _, data in reader.iter_raw([topic]):
                doc = orjson.loads(data)
                value, stamp = doc.get(key), doc.get(time_key)
                if isinstance(value, int | float) and isinstance(stamp, int) and value > 0:
                    rows.append((stamp * 1000, float(value)))
            if rows:
                rows.sort()
                return (
                    np.array([r[0] for r in rows], dtype=np.int64),
                    np.array([r[1] for r in rows]),
                )
    return np.zeros(0, dtype=np.int64), np.zeros(0)


def _config(path: Path, driver: str, aids: list[str], filter_toml: str) -> Path:
    listed = f'"{aids[0]}"' if len(aids) == 1 else "[" + ", ".join(f'"{a}"' for a in aids) + "]"
    path.write_text(
        f'[sources.flight]\ndriver = "{driver}"\naid = {listed}\n\n{filter_toml}\n',
        encoding="utf-8",
    )
    return path


def score(
    log: Path,
    driver: str,
    aids: list[str],
    fuse_doppler: bool,
    filter_toml: str,
    tmp: Path,
    inputs: list[tuple[int, Any]] | None = None,
) -> Score | str:
    conv = tmp / f"{log.stem}.mcap"
    if fuse_doppler and "gps_velocity" not in aids:
        aids = [*aids, "gps_velocity"]
    config = _config(tmp / f"{log.stem}.toml", driver, aids, filter_toml)
    pipeline_config, _ = filter_config(tomllib.loads(config.read_text()).get("filter", {}))
    convert_log(log, conv, config_path=config)
    if inputs is None:
        with LogSource(conv) as source:
            inputs = [(t, sample) for t, _, _, sample in source.records(INPUT_TOPICS)]
    references = read_references(conv)
    doppler = next((r for r in references if r.label == DOPPLER), None)
    ekf = next((r for r in references if r.label != DOPPLER), None)
    if doppler is None or ekf is None:
        return "no GNSS Doppler or no autopilot EKF in the log"
    recorder = StepRecorder(pipeline_config)
    estimates: list[Estimate] = []
    fused_doppler: set[int] = set()
    velocity_index = 0
    for _, sample in inputs:
        if type(sample) is VelocityFix:
            velocity_index += 1
            if not fuse_doppler or velocity_index % 2:
                continue
            fused_doppler.add(sample.stamp_ns)
        est = recorder.feed(sample)
        if est is not None:
            estimates.append(est)
    events = recorder.pipeline.status(estimates[-1].stamp_ns).events if estimates else []
    if not estimates:
        return "no estimate"
    smoothed = recorder.smooth()
    stamp = np.array([e.stamp_ns for e in estimates], dtype=np.int64)
    vel = np.array([e.velocity_mps for e in estimates])
    std = np.array([e.velocity_std_mps for e in estimates])
    pos = np.array([e.position_m for e in estimates])
    known = np.flatnonzero(np.isfinite(pos))
    if known.size == 0:
        return "position never known"
    start_ns = int(stamp[known[0]]) + int(WARMUP_S * 1e9)
    keep = doppler.stamp_ns >= start_ns
    if fuse_doppler:
        keep &= ~np.isin(doppler.stamp_ns, np.array(sorted(fused_doppler), dtype=np.int64))
    t_stamp, truth = doppler.stamp_ns[keep], doppler.velocity_mps[keep]
    lag_ns = _peer_lag_ns(ekf.stamp_ns, ekf.velocity_mps, t_stamp, truth)
    t = t_stamp - lag_ns  # the instant each Doppler sample describes
    f = at_stamps(stamp, vel, t)
    s = at_stamps(smoothed.stamp_ns, smoothed.x[:, 1], t)
    e = at_stamps(ekf.stamp_ns, ekf.velocity_mps, t)
    sf = at_stamps(stamp, std, t)
    dop_t, dop_std = _doppler_std(conv)
    sd = at_stamps(dop_t, dop_std, t_stamp) if dop_t.size else np.zeros_like(t, dtype=float)
    sd = np.where(np.isfinite(sd), sd, 0.0)
    ok = np.isfinite(f) & np.isfinite(s) & np.isfinite(e)
    err = (f - truth)[ok]
    sigma = np.sqrt(sf[ok] ** 2 + (sd[ok] ** 2 if DOPPLER_SIGMA else 0.0))
    return Score(
        log.name,
        rms(err),
        rms((s - truth)[ok]),
        rms((e - truth)[ok]),
        rms(truth[ok]),
        float(np.mean(np.abs(err) <= sigma)),
        float(np.mean(np.abs(err) <= 3 * sigma)),
        int(ok.sum()),
        ekf.label,
        events,
        lag_ns / 1e9,
    )


def _peer_lag_ns(
    stamp_ns: np.ndarray, velocity: np.ndarray, t: np.ndarray, doppler: np.ndarray
) -> int:
    """The Doppler latency at which the autopilot's EKF fits it best (10 ms grid)."""
    best = (math.inf, 0)
    for lag_ms in range(-100, 401, 10):
        err = at_stamps(stamp_ns, velocity, t - lag_ms * 1_000_000) - doppler
        if np.isfinite(err).sum() >= 0.9 * err.size and err.size:
            best = min(best, (float(np.sqrt(np.nanmean(err**2))), lag_ms * 1_000_000))
    return best[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path(__file__).parents[1] / "../shared/data")
    parser.add_argument("--aids", default="gps,baro", help="aids fused (comma-separated)")
    parser.add_argument("--fuse-doppler", action="store_true")
    parser.add_argument("--filter", default="", help="a [filter] TOML snippet to apply")
    parser.add_argument("--events", action="store_true", help="print navkf's last events")
    parser.add_argument(
        "--no-doppler-sigma",
        action="store_true",
        help="σ coverage against navkf's σ alone (the Doppler taken as truth)",
    )
    args = parser.parse_args()
    global DOPPLER_SIGMA
    DOPPLER_SIGMA = not args.no_doppler_sigma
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
    scores: list[Score] = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, name, driver in FLIGHTS:
            path = data / name
            if not path.exists():
                print(f"| {label} | absent | | | | | | | |")
                continue
            got = score(path, driver, aids, args.fuse_doppler, args.filter, Path(tmp))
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
