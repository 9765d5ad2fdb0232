"""navkf on a real flight, scored against the log's own GNSS Doppler, held out.

:func:`score_flight` converts a flight log (:func:`~navkf.replay.imports.convert_log`)
with the aids asked for (GNSS altitude and baro by default: the Doppler is *not* fused),
runs it through the :class:`~navkf.core.pipeline.Pipeline` that ``navkf replay`` runs,
recorded for the RTS smoother as ``navkf replay --smooth`` does, and scores at every
Doppler stamp of one window (from :data:`WARMUP_S` after navkf's position is known to the
end, where navkf and the autopilot both have a value):

* RMS of navkf's filtered and smoothed vertical velocity and of the autopilot's own EKF
  (PX4 EKF2 ``vehicle_local_position.vz``, ArduPilot ``NKF1``/``XKF1`` ``VD``) against the
  Doppler — the EKF fuses the Doppler it is scored against, navkf does not;
* σ coverage: the share of Doppler samples within 1σ / 3σ of navkf's filtered velocity,
  σ² = navkf's velocity variance + the Doppler's own noise variance: the Doppler is no
  truth. That noise is measured from the Doppler series itself (``doppler_noise =
  "measured"``: its second differences over the window, ``var(v_i - 2 v_{i-1} + v_{i-2}) =
  6 σ²`` for white noise, a slow motion cancelling); the receiver's own figure
  (``"receiver"``: ``s_variance_m_s``, ``GPA.SAcc``) is 2-10× the measured one on the PX4
  logs; ``"none"``: navkf's σ alone;
* ``zero_mps``: the RMS of assuming the vehicle still (the Doppler's own RMS).

A GNSS solution describes an instant 0.1-0.2 s before its stamp, so the Doppler is
compared at its stamp minus a latency: the one (10 ms grid, -0.1 .. +0.4 s) at which the
*autopilot's* EKF fits it best — chosen by the peer, the same for navkf.

``fuse_doppler``: every other Doppler sample is fused too (``gps_velocity``), the score
taken on the others only. ``benchmarks/bench_flights.py`` prints the table of every
flight in ``../shared/data``; ``tests/report/test_flights.py`` pins the figures.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson
from numpy.typing import NDArray

from navkf.config.filter import filter_config
from navkf.config.toml import dump_toml
from navkf.core.samples import Estimate, InputSample, VelocityFix
from navkf.core.topics import INPUT_TOPICS
from navkf.logs import LogReader
from navkf.logs.source import LogSource
from navkf.replay.imports import convert_log
from navkf.replay.smooth import StepRecorder
from navkf.report.reference import DOPPLER, at_stamps, read_references
from navkf.util.metrics import rms

__all__ = ["WARMUP_S", "FlightScore", "doppler_std", "flight_config", "score_flight"]

WARMUP_S = 2.0
"""Seconds after navkf's position is known before the score starts."""

# the receiver's own Doppler σ, per raw topic: (field, time field, is a variance)
_DOPPLER_STD = {
    "/ulog/vehicle_gps_position": ("s_variance_m_s", "timestamp", False),
    "/ulog/sensor_gps": ("s_variance_m_s", "timestamp", False),
    "/dataflash/GPA": ("SAcc", "TimeUS", False),
}


@dataclass
class FlightScore:
    """One flight's figures (velocities in m/s, coverage as a share)."""

    flight: str
    filtered_mps: float
    smoothed_mps: float
    ekf_mps: float
    zero_mps: float
    within_1: float
    within_3: float
    n: int
    ekf_label: str
    lag_s: float
    events: list[str] = field(default_factory=list)
    """navkf's last events (``navkf.core.samples.Status.events``)."""


def doppler_std(conv: Path) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """``(stamp_ns, σ)`` of the receiver's own Doppler accuracy in a converted flight log."""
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


def flight_config(path: Path, driver: str, aids: tuple[str, ...], filter_toml: str = "") -> Path:
    """Write at ``path`` the ``--config`` a flight log is converted with: one source of
    importer ``driver`` fusing ``aids``, then the ``[filter]`` TOML snippet ``filter_toml``."""
    source = {"sources": {"flight": {"driver": driver, "aid": list(aids)}}}
    path.write_text(f"{dump_toml(source)}\n{filter_toml}\n", encoding="utf-8")
    return path


def score_flight(
    log: Path,
    driver: str,
    tmp: Path,
    *,
    aids: tuple[str, ...] = ("gps", "baro"),
    fuse_doppler: bool = False,
    filter_toml: str = "",
    doppler_noise: str = "measured",
) -> FlightScore | str:
    """The flight's :class:`FlightScore`, or why there is none (one line).

    ``driver``: the importer (``ulog``, ``dataflash``); ``tmp``: a folder for the converted
    log and its config; ``filter_toml``: a ``[filter]`` TOML snippet applied.
    """
    conv = tmp / f"{log.stem}.mcap"
    if fuse_doppler and "gps_velocity" not in aids:
        aids = (*aids, "gps_velocity")
    config = flight_config(tmp / f"{log.stem}.toml", driver, aids, filter_toml)
    pipeline_config, _ = filter_config(tomllib.loads(config.read_text()).get("filter", {}))
    convert_log(log, conv, config_path=config)
    with LogSource(conv) as source:
        inputs: list[InputSample] = [s for _, _, _, s in source.records(INPUT_TOPICS)]  # type: ignore[misc]
    references = read_references(conv)
    doppler = next((r for r in references if r.label == DOPPLER), None)
    ekf = next((r for r in references if r.label != DOPPLER), None)
    if doppler is None or ekf is None:
        return "no GNSS Doppler or no autopilot EKF in the log"
    recorder = StepRecorder(pipeline_config)
    estimates: list[Estimate] = []
    fused_doppler: set[int] = set()
    velocity_index = 0
    for sample in inputs:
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
    if doppler_noise == "measured":
        d2 = truth[2:] - 2.0 * truth[1:-1] + truth[:-2]
        sd = np.full(t.shape, math.sqrt(float(np.mean(d2 * d2)) / 6.0) if d2.size else 0.0)
    elif doppler_noise == "receiver":
        dop_t, dop_std = doppler_std(conv)
        sd = at_stamps(dop_t, dop_std, t_stamp) if dop_t.size else np.zeros(t.shape)
        sd = np.where(np.isfinite(sd), sd, 0.0)
    else:
        sd = np.zeros(t.shape)
    ok = np.isfinite(f) & np.isfinite(s) & np.isfinite(e)
    err = (f - truth)[ok]
    sigma = np.sqrt(sf[ok] ** 2 + sd[ok] ** 2)
    return FlightScore(
        log.name,
        rms(err),
        rms((s - truth)[ok]),
        rms((e - truth)[ok]),
        rms(truth[ok]),
        float(np.mean(np.abs(err) <= sigma)),
        float(np.mean(np.abs(err) <= 3 * sigma)),
        int(ok.sum()),
        ekf.label,
        lag_ns / 1e9,
        events,
    )


def _peer_lag_ns(
    stamp_ns: NDArray[np.int64],
    velocity: NDArray[np.float64],
    t: NDArray[np.int64],
    doppler: NDArray[np.float64],
) -> int:
    """The Doppler latency at which the autopilot's EKF fits it best (10 ms grid)."""
    best = (math.inf, 0)
    for lag_ms in range(-100, 401, 10):
        err = at_stamps(stamp_ns, velocity, t - lag_ms * 1_000_000) - doppler
        if np.isfinite(err).sum() >= 0.9 * err.size and err.size:
            best = min(best, (float(np.sqrt(np.nanmean(err**2))), lag_ms * 1_000_000))
    return best[1]
