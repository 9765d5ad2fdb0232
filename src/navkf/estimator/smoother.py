"""Fixed-interval Rauch–Tung–Striebel smoother over a filter's stored steps.

Step ``k`` of a forward Kalman filter leaves its prediction ``x⁻_k, P⁻_k`` and
its update ``x⁺_k, P⁺_k`` (equal to the prediction when no measurement came),
and ``Φ_k`` is the transition *into* step ``k`` (``x⁻_k = Φ_k x⁺_{k-1}``;
``Φ_0`` is unused). Backwards from ``x^s_{N-1} = x⁺_{N-1}``::

    C_k   = P⁺_k Φ_{k+1}ᵀ (P⁻_{k+1})⁻¹
    x^s_k = x⁺_k + C_k (x^s_{k+1} - x⁻_{k+1})
    P^s_k = P⁺_k + C_k (P^s_{k+1} - P⁻_{k+1}) C_kᵀ

(H. E. Rauch, F. Tung, C. T. Striebel, 1965). The stored ``P⁻`` are used as
they are, so a filter whose prediction differs from ``Φ x⁺`` (the closed-loop
filter's mechanization, which carries the total state) is smoothed on its own
terms: ``x⁻`` is whatever the filter predicted. Pure and O(N) in time and
memory: the gains are computed a block of steps at a time (one batched solve
each), the recursion is a loop of small matrix products.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["rts_smooth"]

Array = NDArray[np.float64]

_BLOCK = 4096  # steps whose gains are computed together


def rts_smooth(
    x_pred: Array, P_pred: Array, x_filt: Array, P_filt: Array, Phi: Array
) -> tuple[Array, Array]:
    """Smoothed ``(x^s, P^s)``, shapes ``(N, n)`` and ``(N, n, n)``.

    ``x_pred``/``x_filt``: ``(N, n)``; ``P_pred``/``P_filt``/``Phi``: ``(N, n, n)``
    (conventions in the module docstring). ``ValueError`` on inconsistent shapes;
    ``numpy.linalg.LinAlgError`` if a ``P⁻`` is singular.
    """
    x_filt = np.asarray(x_filt, dtype=np.float64)
    P_filt = np.asarray(P_filt, dtype=np.float64)
    n_steps, n = x_filt.shape
    for name, arr, shape in (
        ("x_pred", x_pred, (n_steps, n)),
        ("P_pred", P_pred, (n_steps, n, n)),
        ("P_filt", P_filt, (n_steps, n, n)),
        ("Phi", Phi, (n_steps, n, n)),
    ):
        if np.shape(arr) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {np.shape(arr)}")
    xs = x_filt.copy()
    Ps = P_filt.copy()
    if n_steps < 2:
        return xs, Ps
    x_pred = np.asarray(x_pred, dtype=np.float64)
    P_pred = np.asarray(P_pred, dtype=np.float64)
    x_next = xs[-1]
    P_next = Ps[-1]
    # the gains of a block of steps in one batched solve, blocks from the end: O(block) extra
    # memory. Cᵀ_k = (P⁻_{k+1})⁻¹ Φ_{k+1} P⁺_k (P symmetric)
    for hi in range(n_steps - 1, 0, -_BLOCK):
        lo = max(hi - _BLOCK, 0)
        rhs = np.matmul(Phi[lo + 1 : hi + 1], P_filt[lo:hi])
        C = np.swapaxes(np.linalg.solve(P_pred[lo + 1 : hi + 1], rhs), 1, 2)
        for k in range(hi - 1, lo - 1, -1):
            Ck = C[k - lo]
            x_next = xs[k] = x_filt[k] + Ck @ (x_next - x_pred[k + 1])
            P_next = Ps[k] = P_filt[k] + Ck @ (P_next - P_pred[k + 1]) @ Ck.T
    return xs, Ps
