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

import numpy as np
from numpy.typing import NDArray

__all__ = ["discretize", "first_order", "van_loan"]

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
