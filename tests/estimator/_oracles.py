"""Independent oracles written with the generic :class:`KalmanFilter` matrices."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from navkf.estimator import ErrorStateModel, KalmanFilter

Array = NDArray[np.float64]


def error_state_oracle(
    model: ErrorStateModel,
    accel: Array,
    dt_s: Array,
    aid: Array,
    std_m: float,
    position0_m: float = 0.0,
    velocity0_mps: float = 0.0,
) -> tuple[Array, Array, Array]:
    """The seed's closed loop written with :class:`KalmanFilter` matrices.

    Nominal INS on ``ã - b̂`` with ``b̂ ← Φ₂₂ b̂``; the error state is zero after
    each reset, so its prediction stays zero; an aid gives ``δx̂ = K z``, which
    is fed back into the nominal state before the error state is reset.
    Returns nominal states (N, 3), covariances (N, 3, 3) and NIS (N,).
    """
    kf = KalmanFilter(np.zeros(3), model.P0())
    p, v, b = position0_m, velocity0_mps, 0.0
    states, covs, nis = [], [], np.full(len(accel), np.nan)
    H, R = model.H(), model.R(std_m)
    for k in range(len(accel)):
        if k:
            Phi, Qd = model.discrete(dt_s[k])
            a = accel[k] - b
            p, v, b = p + v * dt_s[k] + 0.5 * a * dt_s[k] ** 2, v + a * dt_s[k], Phi[2, 2] * b
            kf.predict(Phi, Qd)
        if np.isfinite(aid[k]):
            inn = kf.update([aid[k] - p], H, R)
            p, v, b = p + kf.x[0], v + kf.x[1], b + kf.x[2]
            kf.x = np.zeros(3)
            nis[k] = inn.nis
        states.append((p, v, b))
        covs.append(kf.P.copy())
    return np.array(states), np.array(covs), nis


def open_loop_oracle(
    model: ErrorStateModel, accel: Array, dt_s: float, aid: Array, std_m: float
) -> Array:
    """The seed's open loop: INS on the raw ``ã``; the KF of ``[δp, δv, b]`` never resets.

    ``z = p_aid - p_INS``; returns the NIS of every aid (N,), NaN elsewhere.
    """
    kf = KalmanFilter(np.zeros(3), model.P0())
    Phi, Qd = model.discrete(dt_s)
    H, R = model.H(), model.R(std_m)
    p = v = 0.0
    nis = np.full(len(accel), np.nan)
    for k in range(len(accel)):
        if k:
            p, v = p + v * dt_s + 0.5 * accel[k] * dt_s**2, v + accel[k] * dt_s
            kf.predict(Phi, Qd)
        if np.isfinite(aid[k]):
            nis[k] = kf.update([aid[k] - p], H, R).nis
    return nis
