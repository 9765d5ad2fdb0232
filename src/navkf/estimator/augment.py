"""State augmentation for coloured noise (seed eqs. 10-15).

A Kalman filter wants white process and measurement noise. Noise that is
coloured (correlated in time) is written as the output of a linear shaping
filter driven by white noise, and the shaping filter's state is appended to
the system state::

    system       ẋ₁ = F₁ x₁ + G₁ w₁          y = H₁ x₁ + v₁
    shaping      ẋ₂ = F₂ x₂ + G₂ w₂          (w₁ or v₁) = H₂ x₂

* coloured process noise (eqs. 10-12), ``w₁ = H₂ x₂``::

      F = ⎡F₁  G₁H₂⎤   G = ⎡0 ⎤   H = [H₁  0]
          ⎣0   F₂  ⎦       ⎣G₂⎦

* coloured measurement noise (eqs. 13-15), ``v₁ = H₂ x₂``::

      F = ⎡F₁  0 ⎤   G = ⎡G₁  0 ⎤   H = [H₁  H₂]
          ⎣0   F₂⎦       ⎣0   G₂⎦

Shapes: ``x₁`` (n₁,), ``x₂`` (n₂,), ``w₁`` (p₁,), ``w₂`` (p₂,), ``y`` (m,);
``F₁`` (n₁, n₁), ``G₁`` (n₁, p₁), ``H₁`` (m, n₁), ``F₂`` (n₂, n₂),
``G₂`` (n₂, p₂), ``Q₂`` (p₂, p₂) the PSD of ``w₂``, and ``H₂`` (p₁, n₂) or
(m, n₂). The result is a :class:`StateSpace` of dimension ``n = n₁ + n₂``
that :meth:`StateSpace.discrete` turns into ``(Φ, Q_d)`` for
:class:`~navkf.estimator.kalman.KalmanFilter`. Pure functions, no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import block_diag

from navkf.estimator.discretize import discretize

__all__ = [
    "StateSpace",
    "augment_measurement_noise",
    "augment_process_noise",
    "gauss_markov",
]

Matrix = NDArray[np.float64]


def _matrix(name: str, value: ArrayLike) -> Matrix:
    array = np.array(value, dtype=np.float64, ndmin=2)
    if array.ndim != 2:
        raise ValueError(f"{name} must be a matrix, got shape {array.shape}")
    return array


def _blocks(*matrices: Matrix) -> Matrix:
    return np.asarray(block_diag(*matrices), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class StateSpace:
    """Continuous linear model ``ẋ = F x + G w``, ``y = H x + v``.

    ``F`` (n, n), ``G`` (n, p), ``Q`` (p, p) PSD of the white ``w``,
    ``H`` (m, n), ``R`` (m, m) covariance of the white ``v`` of one discrete
    measurement (zeros when all measurement noise is in the state).
    """

    F: Matrix
    G: Matrix
    Q: Matrix
    H: Matrix
    R: Matrix

    def __post_init__(self) -> None:
        n, p, m = self.F.shape[0], self.G.shape[1], self.H.shape[0]
        expected = {"F": (n, n), "G": (n, p), "Q": (p, p), "H": (m, n), "R": (m, m)}
        for name, shape in expected.items():
            actual = getattr(self, name).shape
            if actual != shape:
                raise ValueError(f"{name} must have shape {shape}, got {actual}")

    @property
    def state_dim(self) -> int:
        return int(self.F.shape[0])

    def discrete(self, dt_s: float, method: str = "van_loan") -> tuple[Matrix, Matrix]:
        """``(Φ, Q_d)`` for a step of ``dt_s``, both (n, n); see :mod:`.discretize`."""
        return discretize(self.F, self.G, self.Q, dt_s, method=method)


def gauss_markov(tau_s: float, std: float) -> tuple[Matrix, Matrix, Matrix]:
    """Shaping filter of a first-order Gauss-Markov process ``ẋ₂ = -x₂/τ + w₂``.

    Stationary standard deviation ``std``, correlation time ``tau_s``
    (autocorrelation ``std² e^{-|Δt|/τ}``); PSD of ``w₂`` is ``2 std²/τ``
    (seed eq. 20). Returns ``(F₂, G₂, Q₂)``, each (1, 1).
    """
    if not (math.isfinite(tau_s) and tau_s > 0 and math.isfinite(std) and std >= 0):
        raise ValueError(f"need tau_s > 0 and std >= 0, got {tau_s!r}, {std!r}")
    return (
        np.array([[-1.0 / tau_s]]),
        np.array([[1.0]]),
        np.array([[2.0 * std * std / tau_s]]),
    )


def augment_process_noise(
    F1: ArrayLike,
    G1: ArrayLike,
    H1: ArrayLike,
    F2: ArrayLike,
    G2: ArrayLike,
    Q2: ArrayLike,
    H2: ArrayLike,
    *,
    R: ArrayLike | None = None,
    G1_white: ArrayLike | None = None,
    Q1_white: ArrayLike | None = None,
) -> StateSpace:
    """Coloured process noise ``w₁ = H₂ x₂`` (seed eqs. 10-12).

    ``G₁`` (n₁, p₁) takes ``w₁`` (p₁,) into the system, ``H₂`` (p₁, n₂).
    Noise that is white in part (the seed's accelerometer: white ``w_a`` plus a
    Gauss-Markov bias) passes the white part as ``G1_white`` (n₁, p₀) with PSD
    ``Q1_white`` (p₀, p₀); the augmented white input is then ``[w₀; w₂]``.
    Returns ``F`` (n, n) ``[[F₁, G₁H₂], [0, F₂]]``, ``G`` ``[[G1_white, 0],
    [0, G₂]]`` (or ``[[0], [G₂]]``), ``Q`` ``blkdiag(Q1_white, Q₂)`` (or ``Q₂``),
    ``H = [H₁ 0]`` and ``R`` (m, m), zeros if not given.
    """
    F1m, G1m, H1m = _matrix("F1", F1), _matrix("G1", G1), _matrix("H1", H1)
    F2m, G2m, Q2m, H2m = _matrix("F2", F2), _matrix("G2", G2), _matrix("Q2", Q2), _matrix("H2", H2)
    n1, n2, m = F1m.shape[0], F2m.shape[0], H1m.shape[0]
    if G1m.shape[1] != H2m.shape[0]:
        raise ValueError(f"G1 {G1m.shape} and H2 {H2m.shape}: G1 H2 is undefined")
    F = np.block([[F1m, G1m @ H2m], [np.zeros((n2, n1)), F2m]])
    G_coloured = np.vstack([np.zeros((n1, G2m.shape[1])), G2m])
    if (G1_white is None) != (Q1_white is None):
        raise ValueError("give both G1_white and Q1_white, or neither")
    if G1_white is None or Q1_white is None:
        G, Q = G_coloured, Q2m
    else:
        G0 = _matrix("G1_white", G1_white)
        G_white = np.vstack([G0, np.zeros((n2, G0.shape[1]))])
        G, Q = np.hstack([G_white, G_coloured]), _blocks(_matrix("Q1_white", Q1_white), Q2m)
    H = np.hstack([H1m, np.zeros((m, n2))])
    Rm = np.zeros((m, m)) if R is None else _matrix("R", R)
    return StateSpace(F, G, Q, H, Rm)


def augment_measurement_noise(
    F1: ArrayLike,
    G1: ArrayLike,
    Q1: ArrayLike,
    H1: ArrayLike,
    F2: ArrayLike,
    G2: ArrayLike,
    Q2: ArrayLike,
    H2: ArrayLike,
    *,
    R_white: ArrayLike | None = None,
) -> StateSpace:
    """Coloured measurement noise ``v₁ = H₂ x₂`` (seed eqs. 13-15).

    ``Q₁`` (p₁, p₁) is the PSD of the system's white ``w``, ``H₂`` (m, n₂).
    Returns ``F = blkdiag(F₁, F₂)``, ``G = blkdiag(G₁, G₂)``,
    ``Q = blkdiag(Q₁, Q₂)``, ``H = [H₁ H₂]`` and ``R`` = ``R_white`` (m, m),
    zeros if not given (eq. 15: all measurement noise is in the state).
    """
    F1m, G1m, Q1m, H1m = _matrix("F1", F1), _matrix("G1", G1), _matrix("Q1", Q1), _matrix("H1", H1)
    F2m, G2m, Q2m, H2m = _matrix("F2", F2), _matrix("G2", G2), _matrix("Q2", Q2), _matrix("H2", H2)
    m = H1m.shape[0]
    if H2m.shape[0] != m:
        raise ValueError(f"H1 {H1m.shape} and H2 {H2m.shape} must have the same rows")
    Rm = np.zeros((m, m)) if R_white is None else _matrix("R_white", R_white)
    return StateSpace(
        _blocks(F1m, F2m), _blocks(G1m, G2m), _blocks(Q1m, Q2m), np.hstack([H1m, H2m]), Rm
    )
