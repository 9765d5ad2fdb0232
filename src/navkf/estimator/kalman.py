"""A generic linear Kalman filter for any state dimension.

Usable on its own::

    kf = KalmanFilter(x0, P0)          # x0 (n,), P0 (n, n)
    kf.predict(Phi, Qd)                # x ← Φx (+ B u),  P ← Φ P Φᵀ + Q_d
    inn = kf.update(z, H, R)           # z (m,), H (m, n), R (m, m)
    inn.residual, inn.covariance, inn.nis

``update`` uses the Joseph form ``P ← (I - KH) P (I - KH)ᵀ + K R Kᵀ``, which
stays symmetric positive semi-definite for any gain. ``nis`` is the normalized
innovation squared ``νᵀ S⁻¹ ν``, χ²-distributed with ``m`` degrees of freedom
when the filter is consistent. The functions :func:`predict` and :func:`update`
are the same steps without the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Innovation", "KalmanFilter", "predict", "update"]

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Innovation:
    """Result of one measurement update.

    ``residual`` ν = z - Hx⁻ (m,), ``covariance`` S = H P⁻ Hᵀ + R (m, m),
    ``gain`` K (n, m), ``nis`` = νᵀ S⁻¹ ν.
    """

    residual: Vector
    covariance: Matrix
    gain: Matrix
    nis: float


def predict(
    x: Vector,
    P: Matrix,
    Phi: Matrix,
    Qd: Matrix,
    B: Matrix | None = None,
    u: Vector | None = None,
) -> tuple[Vector, Matrix]:
    """Time update. ``x`` (n,), ``P``/``Phi``/``Qd`` (n, n), ``B`` (n, k), ``u`` (k,)."""
    x_new = Phi @ x
    if B is not None and u is not None:
        x_new = x_new + B @ u
    return x_new, Phi @ P @ Phi.T + Qd


def update(
    x: Vector, P: Matrix, z: Vector, H: Matrix, R: Matrix
) -> tuple[Vector, Matrix, Innovation]:
    """Measurement update (Joseph form). Shapes as in the module docstring."""
    residual = z - H @ x
    PHt = P @ H.T
    S = H @ PHt + R
    K: Matrix = np.asarray(np.linalg.solve(S.T, PHt.T).T, dtype=np.float64)  # P Hᵀ S⁻¹
    I_KH = np.eye(P.shape[0]) - K @ H
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    nis = float(residual @ np.linalg.solve(S, residual))
    return x + K @ residual, P_new, Innovation(residual, S, K, nis)


class KalmanFilter:
    """State ``x`` (n,) and covariance ``P`` (n, n) with predict/update steps."""

    def __init__(self, x0: ArrayLike, P0: ArrayLike) -> None:
        self.x: Vector = np.array(x0, dtype=float).reshape(-1)
        self.P: Matrix = np.array(P0, dtype=float)
        n = self.x.shape[0]
        if self.P.shape != (n, n):
            raise ValueError(f"P0 must have shape ({n}, {n}), got {self.P.shape}")

    @property
    def dim(self) -> int:
        return int(self.x.shape[0])

    def predict(
        self, Phi: Matrix, Qd: Matrix, B: Matrix | None = None, u: Vector | None = None
    ) -> None:
        self.x, self.P = predict(self.x, self.P, Phi, Qd, B, u)

    def update(self, z: ArrayLike, H: Matrix, R: Matrix) -> Innovation:
        z_vec = np.atleast_1d(np.asarray(z, dtype=float))
        self.x, self.P, innovation = update(self.x, self.P, z_vec, H, R)
        return innovation
