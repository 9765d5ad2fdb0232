"""Continuous → discrete conversion of ``ẋ = F x + G w``, ``E{w wᵀ} = Q δ(t-τ)``.

Two methods:

* ``first_order`` — the seed's eqs. 3/27 and 29:
  ``Φ ≈ I + F Δt`` and ``Q_d ≈ ½ (Φ G Q Gᵀ Φᵀ + G Q Gᵀ) Δt``. Cheap and accurate
  when ``Δt`` is small against the fastest time constant (100 Hz here).
* ``van_loan`` — exact for time-invariant ``F, G, Q`` over the step
  (C. F. Van Loan, 1978): with ``M = [[-F, G Q Gᵀ], [0, Fᵀ]] Δt``,
  ``e^M = [[·, Φ⁻¹ Q_d], [0, Φᵀ]]`` so ``Φ = (e^M)₂₂ᵀ`` and ``Q_d = Φ (e^M)₁₂``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["discretize", "first_order", "seed_exact", "van_loan"]

Matrix = NDArray[np.float64]


def first_order(F: Matrix, G: Matrix, Q: Matrix, dt_s: float) -> tuple[Matrix, Matrix]:
    """Seed eqs. 27 and 29. ``F``, ``Q`` (n, n), ``G`` (n, m); returns (Φ, Q_d), (n, n)."""
    n = F.shape[0]
    Phi = np.eye(n) + F * dt_s
    GQG = G @ Q @ G.T
    Qd = 0.5 * (Phi @ GQG @ Phi.T + GQG) * dt_s
    return Phi, 0.5 * (Qd + Qd.T)


def van_loan(F: Matrix, G: Matrix, Q: Matrix, dt_s: float) -> tuple[Matrix, Matrix]:
    """Exact discretization. Shapes as :func:`first_order`."""
    n = F.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -F
    M[:n, n:] = G @ Q @ G.T
    M[n:, n:] = F.T
    from scipy.linalg import expm  # lazy: scipy costs ~0.3 s of every CLI start

    E = expm(M * dt_s)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


def discretize(
    F: Matrix, G: Matrix, Q: Matrix, dt_s: float, *, method: str = "first_order"
) -> tuple[Matrix, Matrix]:
    """Dispatch to :func:`first_order` or :func:`van_loan` by name."""
    if not dt_s > 0:
        raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
    if method == "first_order":
        return first_order(F, G, Q, dt_s)
    if method == "van_loan":
        return van_loan(F, G, Q, dt_s)
    raise ValueError(f"unknown discretization {method!r} (first_order, van_loan)")


def _phi1(z: Matrix) -> Matrix:
    """``(e^z - 1)/z`` (1 at 0), for z ≤ 0, without cancellation."""
    small = np.abs(z) < 1e-8
    safe = np.where(small, 1.0, z)
    return np.where(small, 1.0 + z / 2.0, np.expm1(safe) / safe)


def _phi2(z: Matrix) -> Matrix:
    """``(e^z - 1 - z)/z²`` (½ at 0), for z ≤ 0: a series where the closed form cancels."""
    small = np.abs(z) < 0.5
    safe = np.where(small, 1.0, z)
    series = np.zeros_like(z)
    term = np.full_like(z, 0.5)  # z^n/(n+2)!, n = 0
    for n in range(22):  # |z| < 0.5: the 23rd term is below 1e-30 of the first
        series = series + term
        term = term * z / (n + 3)
    return np.where(small, series, (np.expm1(safe) - safe) / (safe * safe))


_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(12)


def seed_exact(
    tau_s: float, white_psd: float, bias_psd: float, dt_s: float
) -> tuple[Matrix, Matrix]:
    """Exact ``(Φ, Q_d)`` of the seed's model (eq. 24–25), without a matrix exponential.

    ``F = [[0,1,0],[0,0,-1],[0,0,-1/τ]]`` has the closed-form transition (with
    ``φ₁(z) = (e^z-1)/z``, ``φ₂(z) = (e^z-1-z)/z²``, evaluated without cancellation)
    ``Φ(s) = [[1, s, -s²φ₂(-s/τ)], [0, 1, -sφ₁(-s/τ)], [0, 0, e^{-s/τ}]]``, and
    ``Q_d = ∫₀^Δt Φ(s) GQGᵀ Φ(s)ᵀ ds = q_a ∫ uuᵀ + q_b ∫ wwᵀ`` with ``u``, ``w`` the
    columns 1 and 2 of ``Φ(s)``: the first in closed form, the second by 12-point
    Gauss–Legendre on pieces no longer than τ/2 (exact to rounding: the integrand is
    entire and varies on the scale τ). Equal to :func:`van_loan` to ~1e-15, and
    needs no SciPy (whose import costs ~0.15 s at the first step of a run).
    """
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    beta = 1.0 / tau_s
    one = np.array([-dt_s * beta])
    Phi = np.array(
        [
            [1.0, dt_s, -dt_s * dt_s * float(_phi2(one)[0])],
            [0.0, 1.0, -dt_s * float(_phi1(one)[0])],
            [0.0, 0.0, math.exp(-dt_s * beta)],
        ]
    )
    pieces = max(1, math.ceil(2.0 * dt_s * beta))
    h = dt_s / pieces
    starts = np.arange(pieces)[:, None] * h
    s = (starts + 0.5 * h * (_GAUSS_NODES + 1.0)).ravel()
    weights = np.tile(0.5 * h * _GAUSS_WEIGHTS, pieces)
    z = -beta * s
    w = np.stack([-s * s * _phi2(z), -s * _phi1(z), np.exp(z)])  # (3, n)
    B = (w * weights) @ w.T
    A = np.array([[dt_s**3 / 3.0, dt_s**2 / 2.0, 0.0], [dt_s**2 / 2.0, dt_s, 0.0], [0.0, 0.0, 0.0]])
    Qd = white_psd * A + bias_psd * B
    return Phi, 0.5 * (Qd + Qd.T)
