"""``navkf identify``: a static stretch of a log → the accelerometer's noise model.

Any log navkf reads (its MCAP, or a foreign log converted by
:func:`navkf.replay.imports.prepared`) gives its ``/navkf/accel`` samples and,
when present, its ``/navkf/position`` aids. ``--from/--to`` are seconds after
the first accelerometer sample. The stretch is refused (:class:`IdentifyError`,
one line) when it cannot give a trustworthy answer:

* **too short**: under :data:`MIN_DURATION_S`, or a fitted ``T_c`` longer
  than 1/:data:`MIN_DURATIONS_PER_TC` of the stretch (the Gauss–Markov hump
  at 1.89 T_c must lie well inside the curve, with many averaging windows);
* **not evenly sampled**: stamps not increasing, or more than
  :data:`MAX_GAP_FRACTION` of the intervals 1.5× the median one;
* **not static**: the position aids spread more than their own σ allows
  (χ² test of their sample variance against the mean reported σ², at
  :data:`MOTION_P`), or the Allan deviation is not white noise plus a
  Gauss–Markov bias (the fit's χ²/dof beyond its :data:`MOTION_P` quantile:
  motion, vibration, steps and tilts make humps and slopes the model has not).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from navkf.core.samples import AccelSample, PositionFix
from navkf.core.topics import ACCEL_TOPIC, POSITION_TOPIC
from navkf.errors import NavkfError
from navkf.identify.allan import AllanFit, allan_fit
from navkf.logs.source import LogSource
from navkf.replay.imports import prepared, require_mapped

__all__ = [
    "MAX_GAP_FRACTION",
    "MIN_DURATIONS_PER_TC",
    "MIN_DURATION_S",
    "MOTION_P",
    "Identification",
    "IdentifyError",
    "identify_log",
    "identify_samples",
]

MIN_DURATION_S = 100.0
"""Shortest stretch identified [s]."""
MIN_DURATIONS_PER_TC = 20.0
"""The stretch must be at least this many fitted T_c long."""
MAX_GAP_FRACTION = 0.001
"""Largest fraction of sample intervals longer than 1.5× the median one."""
MOTION_P = 1e-6
"""False-refusal probability of each static test on a static record."""


class IdentifyError(NavkfError):
    """A stretch of log that cannot be identified (too short, not static, uneven)."""


@dataclass(frozen=True, slots=True)
class Identification:
    """The fit and what it was made from."""

    source: Path
    fit: AllanFit
    start_s: float
    """Start of the stretch, seconds after the log's first accelerometer sample."""
    end_s: float
    aids: int
    aid_spread_m: float
    """Sample standard deviation of the aids' positions (NaN without 2 aids)."""
    aid_std_m: float
    """RMS of the σ the aids report (NaN without aids)."""
    misfit_limit: float


def _window(
    stamps_ns: NDArray[np.int64], t0_ns: int, from_s: float | None, to_s: float | None
) -> NDArray[np.bool_]:
    t = (stamps_ns - t0_ns) * 1e-9
    keep = np.ones(t.shape, dtype=bool)
    if from_s is not None:
        keep &= t >= from_s
    if to_s is not None:
        keep &= t <= to_s
    return keep


def identify_samples(
    accel_stamp_ns: NDArray[np.int64],
    accel_mps2: NDArray[np.float64],
    aid_stamp_ns: NDArray[np.int64],
    aid_position_m: NDArray[np.float64],
    aid_std_m: NDArray[np.float64],
    *,
    source: Path = Path("-"),
    from_s: float | None = None,
    to_s: float | None = None,
) -> Identification:
    """Identify from arrays (:func:`identify_log` reads them from a log)."""
    if accel_stamp_ns.size == 0:
        raise IdentifyError(f"{source}: no {ACCEL_TOPIC} samples")
    t0 = int(accel_stamp_ns[0])
    sel = _window(accel_stamp_ns, t0, from_s, to_s)
    stamps, accel = accel_stamp_ns[sel], accel_mps2[sel]
    where = f"{source}: {stamps.size} accelerometer samples"
    if stamps.size < 2:
        raise IdentifyError(f"{where} in the stretch: nothing to identify")
    start_s, end_s = (stamps[0] - t0) * 1e-9, (stamps[-1] - t0) * 1e-9
    where = f"{where} from {start_s:.3f} to {end_s:.3f} s"
    duration_s = end_s - start_s
    if duration_s < MIN_DURATION_S:
        raise IdentifyError(
            f"{where}: too short ({duration_s:.1f} s); a static stretch of at least "
            f"{MIN_DURATION_S:g} s is needed, and {MIN_DURATIONS_PER_TC:g} × the bias time constant"
        )
    steps = np.diff(stamps)
    if (steps <= 0).any() or not np.isfinite(accel).all():
        raise IdentifyError(f"{where}: stamps not increasing or values not finite")
    period_ns = float(np.median(steps))
    gaps = int(np.count_nonzero(steps > 1.5 * period_ns))
    if gaps > MAX_GAP_FRACTION * steps.size:
        raise IdentifyError(
            f"{where}: not evenly sampled ({gaps} gaps longer than 1.5 × the "
            f"{period_ns * 1e-6:.3f} ms period); pick a stretch without dropouts (--from/--to)"
        )
    aid_sel = _window(aid_stamp_ns, t0, start_s, end_s) & np.isfinite(aid_position_m)
    aid_p, aid_s = aid_position_m[aid_sel], aid_std_m[aid_sel]
    spread = float(np.std(aid_p, ddof=1)) if aid_p.size >= 2 else float("nan")
    aid_rms = float(np.sqrt(np.mean(aid_s**2))) if aid_p.size else float("nan")
    if aid_p.size >= 3:
        limit = float(chi2.ppf(1.0 - MOTION_P, aid_p.size - 1)) / (aid_p.size - 1)
        if spread**2 > limit * aid_rms**2:
            raise IdentifyError(
                f"{where}: not static: the position aids spread {spread:.3g} m against the "
                f"{aid_rms:.3g} m they report (more than chance allows at p = {MOTION_P:g}); "
                "pick a stretch at rest (--from/--to)"
            )
    rate_hz = 1e9 / period_ns
    try:
        fit = allan_fit(accel, rate_hz)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise IdentifyError(f"{where}: the Allan deviation cannot be fitted: {exc}") from exc
    misfit_limit = float(chi2.ppf(1.0 - MOTION_P, fit.dof)) / fit.dof
    if fit.misfit > misfit_limit:
        raise IdentifyError(
            f"{where}: not static, or not white noise plus a Gauss-Markov bias: the Allan "
            f"deviation departs from the fitted model by χ²/dof {fit.misfit:.3g} (limit "
            f"{misfit_limit:.3g}); pick a stretch at rest (--from/--to)"
        )
    tc = fit.bias_tau_s.value
    if tc * MIN_DURATIONS_PER_TC > duration_s:
        raise IdentifyError(
            f"{where}: too short to resolve the bias time constant (fitted {tc:.3g} s: "
            f"needs at least {MIN_DURATIONS_PER_TC:g} × T_c = {tc * MIN_DURATIONS_PER_TC:.0f} s)"
        )
    return Identification(
        source, fit, float(start_s), float(end_s), int(aid_p.size), spread, aid_rms, misfit_limit
    )


def identify_log(
    path: str | os.PathLike[str],
    *,
    config_path: str | os.PathLike[str] | None = None,
    from_s: float | None = None,
    to_s: float | None = None,
) -> Identification:
    """Read ``path`` (any log navkf reads) and identify its accelerometer (module doc)."""
    source = Path(path)
    accel_t: list[int] = []
    accel_v: list[float] = []
    aid_t: list[int] = []
    aid_p: list[float] = []
    aid_s: list[float] = []
    with prepared(source, config_path) as (log_path, conversion):
        if conversion is not None:
            require_mapped(conversion)
        with LogSource(log_path) as log:
            log.require_inputs()
            for _, sample in log.samples((ACCEL_TOPIC, POSITION_TOPIC)):
                if type(sample) is AccelSample:
                    accel_t.append(sample.stamp_ns)
                    accel_v.append(sample.accel_mps2)
                elif type(sample) is PositionFix:
                    aid_t.append(sample.stamp_ns)
                    aid_p.append(sample.position_m)
                    aid_s.append(sample.std_m)
    return identify_samples(
        np.asarray(accel_t, dtype=np.int64),
        np.asarray(accel_v, dtype=np.float64),
        np.asarray(aid_t, dtype=np.int64),
        np.asarray(aid_p, dtype=np.float64),
        np.asarray(aid_s, dtype=np.float64),
        source=source,
        from_s=from_s,
        to_s=to_s,
    )
