"""Run any approach over whole arrays (demo, tests, Monte Carlo).

Arrays may carry a trailing axis of M Monte Carlo trials: ``accel_mps2`` of
shape (N,) or (N, M). Aids are given per accelerometer index: ``aid_position_m``
has the same shape with NaN where no aid arrived; the aid *schedule* must be
the same for every trial (taken from trial 0), which lets all trials share one
covariance. At each index the accelerometer sample is processed first, then
the aid of the same stamp; the outputs are the state after both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navkf.estimator.approaches import make_approach
from navkf.estimator.model import ErrorStateModel

__all__ = ["Trajectory", "run_arrays"]

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Outputs of :func:`run_arrays`; shapes (N,) or (N, M), ``std`` (N, 3).

    ``covariance`` (N, 3, 3) is the filter's ``P`` of ``[δp, δv, b]`` after each
    index (NaN for the approaches without one); ``std`` is the root of its diagonal.
    """

    approach: str
    position_m: Array
    velocity_mps: Array
    accel_bias_mps2: Array
    std: Array  # columns: position m, velocity m/s, bias m/s²
    nis: Array  # NaN where no aid was fused
    covariance: Array


def run_arrays(
    approach: str,
    accel_mps2: Array,
    dt_s: float,
    aid_position_m: Array | None = None,
    aid_std_m: float | None = None,
    *,
    model: ErrorStateModel | None = None,
    position0_m: float | Array = 0.0,
    velocity0_mps: float | Array = 0.0,
    **options: float | Array,
) -> Trajectory:
    """Process every sample of ``accel_mps2`` (first one only sets the time origin).

    ``position0_m``/``velocity0_mps`` are scalars or per-trial arrays (M,);
    ``options`` go to the approach (e.g. ``cutoff_hz``, ``accel_bias_mps2``).
    """
    model = model or ErrorStateModel(rate_hz=1.0 / dt_s)
    accel = np.asarray(accel_mps2, dtype=float)
    shape = accel.shape
    trials = shape[1:]
    aid = None if aid_position_m is None else np.asarray(aid_position_m, dtype=float)
    if aid is not None and aid.shape != shape:
        raise ValueError(f"aid_position_m shape {aid.shape} != accel shape {shape}")
    std_m = model.position_std_m if aid_std_m is None else aid_std_m
    zero = np.zeros(trials) if trials else 0.0
    est = make_approach(
        approach,
        model,
        position_m=zero + position0_m,
        velocity_mps=zero + velocity0_mps,
        **options,
    )
    n = shape[0]
    pos = np.empty(shape)
    vel = np.empty(shape)
    bias = np.empty(shape)
    flat_cov = np.full((n, 6), np.nan)  # upper triangle, _UPPER order
    kf: Any = est if hasattr(est, "P") else None  # the KF approaches expose flat P
    nis = np.full(shape, np.nan)
    scheduled = np.zeros(n, dtype=bool) if aid is None else np.isfinite(aid.reshape(n, -1)[:, 0])
    # Python floats are faster than NumPy scalars for the single-trial case.
    accel_rows = accel.tolist() if not trials else accel
    aid_rows = aid.tolist() if aid is not None and not trials else aid
    for k in range(n):
        if k:
            est.propagate(accel_rows[k], dt_s)
        if scheduled[k]:
            assert aid_rows is not None
            value = est.correct(aid_rows[k], std_m)
            if value is not None:
                nis[k] = value
        pos[k] = est.position_m
        vel[k] = est.velocity_mps
        bias[k] = est.accel_bias_mps2
        if kf is not None:
            flat_cov[k] = kf.P
    cov = flat_cov[:, [[0, 1, 2], [1, 3, 4], [2, 4, 5]]]
    std = np.sqrt(flat_cov[:, [0, 3, 5]])
    return Trajectory(approach, pos, vel, bias, std, nis, cov)
