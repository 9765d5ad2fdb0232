"""The error-state covariance arithmetic of the seed's filter, unrolled on floats.

``P`` is the flat upper triangle ``(P00, P01, P02, P11, P12, P22)`` of the
symmetric 3×3 covariance of ``[δp, δv, b]``; ``Φ`` and ``Q_d`` are flat the same
way (``Φ`` of the seed's ``F`` is upper triangular for both discretizations).
Fixed-length float tuples: compiled with mypyc they stay unboxed, and the
open-loop, closed-loop and streaming filters all share these two functions.
"""

from __future__ import annotations

from typing import Any

__all__ = ["Flat", "flat", "predict", "update"]

Flat = tuple[float, float, float, float, float, float]
"""A flat upper triangle ``(x00, x01, x02, x11, x12, x22)``."""


def flat(M: Any) -> Flat:
    """The upper triangle of a (3, 3) array-like, as floats."""
    return (
        float(M[0, 0]),
        float(M[0, 1]),
        float(M[0, 2]),
        float(M[1, 1]),
        float(M[1, 2]),
        float(M[2, 2]),
    )


def predict(P: Flat, phi: Flat, q: Flat) -> Flat:
    """``Φ P Φᵀ + Q_d`` (seed eq. 26's covariance), for upper-triangular ``Φ``."""
    a, b, c, d, e, f = phi
    p00, p01, p02, p11, p12, p22 = P
    A01 = a * p01 + b * p11 + c * p12
    A02 = a * p02 + b * p12 + c * p22
    A12 = d * p12 + e * p22
    return (
        (a * p00 + b * p01 + c * p02) * a + A01 * b + A02 * c + q[0],
        A01 * d + A02 * e + q[1],
        A02 * f + q[2],
        (d * p11 + e * p12) * d + A12 * e + q[3],
        A12 * f + q[4],
        f * p22 * f + q[5],
    )


def update(P: Flat, var_m2: float) -> tuple[Flat, float, float, float, float]:
    """Scalar update with ``H = [1 0 0]``, ``R = var_m2``, in Joseph form.

    Returns ``(P⁺, K0, K1, K2, S)``: the Joseph form ``(I-KH) P (I-KH)ᵀ + K R Kᵀ``
    keeps ``P`` symmetric and positive when ``R ≪ P00``, where the short form
    ``(I-KH) P`` loses it. ``ArithmeticError`` if ``S`` is not finite and > 0 (a
    diverged ``P`` must not reach the state).
    """
    p00, p01, p02, p11, p12, p22 = P
    S = p00 + var_m2
    if not 0.0 < S < 1.0e308:  # also false for NaN and inf
        raise ArithmeticError(f"innovation variance {S!r} is not finite and > 0")
    k0 = p00 / S
    k1 = p01 / S
    k2 = p02 / S
    # (I - K H) P, rows 0..2
    m00 = (1.0 - k0) * p00
    m01 = (1.0 - k0) * p01
    m02 = (1.0 - k0) * p02
    m10 = p01 - k1 * p00
    m11 = p11 - k1 * p01
    m12 = p12 - k1 * p02
    m20 = p02 - k2 * p00
    m22 = p22 - k2 * p02
    return (
        (
            m00 * (1.0 - k0) + var_m2 * k0 * k0,
            -m00 * k1 + m01 + var_m2 * k0 * k1,
            -m00 * k2 + m02 + var_m2 * k0 * k2,
            -m10 * k1 + m11 + var_m2 * k1 * k1,
            -m10 * k2 + m12 + var_m2 * k1 * k2,
            -m20 * k2 + m22 + var_m2 * k2 * k2,
        ),
        k0,
        k1,
        k2,
        S,
    )
