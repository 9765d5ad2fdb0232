"""The error-state covariance arithmetic of the seed's filter, unrolled on floats.

``P`` is the flat upper triangle ``(P00, P01, P02, P11, P12, P22)`` of the
symmetric 3×3 covariance of ``[δp, δv, b]``; ``Φ`` and ``Q_d`` are flat the same
way (``Φ`` of the seed's ``F`` is upper triangular for both discretizations).
Fixed-length float tuples: compiled with mypyc they stay unboxed, and the
open-loop, closed-loop and streaming filters all share these two functions.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "NO_CROSS",
    "Cross",
    "Flat",
    "add_accel_error",
    "flat",
    "predict",
    "predict_cross",
    "update",
    "update_cross",
    "update_general",
]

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


def add_accel_error(P: Flat, dt_s: float, accel_var: float) -> Flat:
    """``P`` plus an acceleration error of variance ``accel_var`` held over ``dt_s``.

    Integrated twice, a constant error ``ε`` moves the velocity by ``ε dt`` and the
    position by ``ε dt²/2``: it adds ``[dt⁴/4, dt³/2; dt³/2, dt²]·accel_var`` to the
    position-velocity block (the unobserved part of a decimated interval, a dropout).
    """
    w = dt_s * dt_s * accel_var
    return (P[0] + 0.25 * w * dt_s * dt_s, P[1] + 0.5 * w * dt_s, P[2], P[3] + w, P[4], P[5])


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


# -- the augmented state [δp, δv, b, c]: c, a barometer's offset (seed eqs. 13-15) -----------
# The 3×3 block stays the Flat ``P`` above, so a filter that never sees a barometer runs the
# very arithmetic of the three-state one; ``Cross`` holds the fourth row ``(P03, P13, P23, P33)``.

Cross = tuple[float, float, float, float]
"""The covariance of the offset state with ``δp``, ``δv``, ``b``, and its variance."""

NO_CROSS: Cross = (0.0, 0.0, 0.0, 0.0)


def predict_cross(P: Flat, C: Cross, phi: Flat, phi_c: float, q_c: float) -> Cross:
    """The fourth row after ``Φ P Φᵀ + Q_d`` with ``Φ = diag(Φ₃, φ_c)`` (``P``: before)."""
    a, b, c, d, e, f = phi
    p03, p13, p23, p33 = C
    return (
        (a * p03 + b * p13 + c * p23) * phi_c,
        (d * p13 + e * p23) * phi_c,
        f * p23 * phi_c,
        phi_c * p33 * phi_c + q_c,
    )


def update_cross(P: Flat, C: Cross, var_m2: float, S: float) -> tuple[Cross, float]:
    """The fourth row after :func:`update` (``H = [1 0 0 0]``), Joseph form; and ``K3``.

    ``P`` and ``C`` are the values before the update, ``S`` its innovation variance.
    """
    p00, p01, p02, _, _, _ = P
    p03, p13, p23, p33 = C
    k0 = p00 / S
    k1 = p01 / S
    k2 = p02 / S
    k3 = p03 / S
    m00 = (1.0 - k0) * p00
    m10 = p01 - k1 * p00
    m20 = p02 - k2 * p00
    m30 = p03 - k3 * p00
    return (
        (
            -m00 * k3 + (1.0 - k0) * p03 + var_m2 * k0 * k3,
            -m10 * k3 + (p13 - k1 * p03) + var_m2 * k1 * k3,
            -m20 * k3 + (p23 - k2 * p03) + var_m2 * k2 * k3,
            -m30 * k3 + (p33 - k3 * p03) + var_m2 * k3 * k3,
        ),
        k3,
    )


def update_general(
    P: Flat, C: Cross, h0: float, h1: float, h3: float, var: float
) -> tuple[Flat, Cross, float, float, float, float, float]:
    """Scalar update with ``H = [h0 h1 0 h3]`` on the four-state covariance, Joseph form.

    For a velocity aid (``H = [0 1 0 0]``) and a barometer (``H = [1 0 0 1]``).
    Returns ``(P⁺, C⁺, K0, K1, K2, K3, S)``; ``ArithmeticError`` if ``S`` is not
    finite and > 0.
    """
    p00, p01, p02, p11, p12, p22 = P
    p03, p13, p23, p33 = C
    # u = P h
    u0 = p00 * h0 + p01 * h1 + p03 * h3
    u1 = p01 * h0 + p11 * h1 + p13 * h3
    u2 = p02 * h0 + p12 * h1 + p23 * h3
    u3 = p03 * h0 + p13 * h1 + p33 * h3
    S = h0 * u0 + h1 * u1 + h3 * u3 + var
    if not 0.0 < S < 1.0e308:  # also false for NaN and inf
        raise ArithmeticError(f"innovation variance {S!r} is not finite and > 0")
    k0 = u0 / S
    k1 = u1 / S
    k2 = u2 / S
    k3 = u3 / S
    # M = (I - K h') P, row by row; then P+ = M (I - K h')' + K var K'
    m = (
        (p00 - k0 * u0, p01 - k0 * u1, p02 - k0 * u2, p03 - k0 * u3),
        (p01 - k1 * u0, p11 - k1 * u1, p12 - k1 * u2, p13 - k1 * u3),
        (p02 - k2 * u0, p12 - k2 * u1, p22 - k2 * u2, p23 - k2 * u3),
        (p03 - k3 * u0, p13 - k3 * u1, p23 - k3 * u2, p33 - k3 * u3),
    )
    mh0 = m[0][0] * h0 + m[0][1] * h1 + m[0][3] * h3
    mh1 = m[1][0] * h0 + m[1][1] * h1 + m[1][3] * h3
    mh2 = m[2][0] * h0 + m[2][1] * h1 + m[2][3] * h3
    mh3 = m[3][0] * h0 + m[3][1] * h1 + m[3][3] * h3
    return (
        (
            m[0][0] - mh0 * k0 + var * k0 * k0,
            m[0][1] - mh0 * k1 + var * k0 * k1,
            m[0][2] - mh0 * k2 + var * k0 * k2,
            m[1][1] - mh1 * k1 + var * k1 * k1,
            m[1][2] - mh1 * k2 + var * k1 * k2,
            m[2][2] - mh2 * k2 + var * k2 * k2,
        ),
        (
            m[0][3] - mh0 * k3 + var * k0 * k3,
            m[1][3] - mh1 * k3 + var * k1 * k3,
            m[2][3] - mh2 * k3 + var * k2 * k3,
            m[3][3] - mh3 * k3 + var * k3 * k3,
        ),
        k0,
        k1,
        k2,
        k3,
        S,
    )
