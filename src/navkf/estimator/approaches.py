"""The seed's four ways of estimating position and velocity, one sample at a time.

0. :class:`DirectIntegration` — integrate the raw accelerometer twice.
1. :class:`FilteredInput` — low-pass the accelerometer, then integrate twice.
2. :class:`OpenLoopKF` — an INS integrates the raw accelerometer; a KF on the
   error model estimates ``[δp, δv, b]`` from ``z = p_aid - p̂_INS``; best
   estimate = INS + KF error estimate; nothing is fed back.
3. :class:`ClosedLoopKF` — the KF's error estimates correct the INS position,
   velocity and bias after each aid, the INS uses ``â = ã - b̂``, and the error
   states are reset to zero (seed, "Closed-loop Correction").

All four share one interface (:class:`Approach`): ``propagate(accel_mps2,
dt_s)`` per accelerometer sample, ``correct(position_m, std_m)`` per aid.

Choices where the seed is silent, and why:

* INS mechanization ``v ← v + â Δt``, ``p ← p + v Δt + ½ â Δt²``: exact for
  delta-velocity samples (mean acceleration over the step), as IMUs deliver.
* The fed-back bias estimate decays with the Gauss-Markov mean,
  ``b̂ ← Φ₃₃ b̂``, so that the error ``b - b̂`` obeys the same model as ``b``.
* The filters are written on Python scalars with ``Φ`` upper triangular (true
  of both discretizations); ``p, v, b`` may be NumPy arrays of shape (M,) to
  run M Monte Carlo trials that share one covariance at once.
* The covariance is predicted at every step (unrolled for upper-triangular Φ):
  every product path reads σ at every step.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Protocol

import numpy as np

from navkf.estimator import covariance
from navkf.estimator.covariance import Flat
from navkf.estimator.model import ErrorStateModel

__all__ = [
    "APPROACHES",
    "Approach",
    "ClosedLoopKF",
    "DirectIntegration",
    "DiscreteModelCache",
    "FilteredInput",
    "OpenLoopKF",
    "make_approach",
]

# p, v, b and innovations are floats, or arrays of Monte Carlo trials.
Value = Any

_NAN = float("nan")
_sqrt = math.sqrt

Snapshot = tuple[Value, Value, Value, Flat]
"""``(position_m, velocity_mps, accel_bias_mps2, P)`` of :meth:`ClosedLoopKF.snapshot`."""


class Approach(Protocol):
    """What every approach offers the runners (arrays, replay, service)."""

    name: ClassVar[str]
    position_m: Value
    velocity_mps: Value
    accel_bias_mps2: Value

    def propagate(self, accel_mps2: Value, dt_s: float) -> None: ...

    def correct(self, position_m: Value, std_m: float) -> Value | None:
        """Fuse one aid; return its NIS (None where the approach uses no aid)."""

    def stds(self) -> tuple[float, float, float]:
        """1-σ of position, velocity, bias (NaN where not estimated)."""


class DiscreteModelCache:
    """``(Φ, Q_d)`` of a model as flat float tuples, cached by step length.

    Live timestamps jitter, so the step is keyed to the nanosecond and the
    cache is bounded; a miss costs one discretization (~50 µs). The resampler
    keeps the step length constant in the common case, so one entry is hot.
    """

    def __init__(self, model: ErrorStateModel, max_entries: int = 512) -> None:
        self.model = model
        self.max_entries = max_entries
        self._cache: dict[int, tuple[Flat, Flat]] = {}

    def get(self, dt_s: float) -> tuple[Flat, Flat]:
        """``((Φ00, Φ01, Φ02, Φ11, Φ12, Φ22), (Q00, Q01, Q02, Q11, Q12, Q22))``."""
        key = round(dt_s * 1e9)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        Phi, Qd = self.model.discrete(key * 1e-9)
        # Φ of the seed's F is upper triangular; expm leaves ~1e-15 rounding below.
        lower = max(abs(Phi[1, 0]), abs(Phi[2, 0]), abs(Phi[2, 1]))
        if lower > 1e-12 * float(np.abs(Phi).max()):
            raise ValueError("the scalar-unrolled filters need an upper-triangular Φ")
        value = (covariance.flat(Phi), covariance.flat(Qd))
        if not all(math.isfinite(v) for v in value[0] + value[1]):
            raise ArithmeticError(f"the model's Φ or Q_d over {key * 1e-9:g} s is not finite")
        if len(self._cache) >= self.max_entries:
            self._cache.clear()
        self._cache[key] = value
        return value


class DirectIntegration:
    """Approach 0: double integration of the raw accelerometer."""

    name: ClassVar[str] = "direct"

    def __init__(
        self,
        model: ErrorStateModel | None = None,
        position_m: Value = 0.0,
        velocity_mps: Value = 0.0,
    ) -> None:
        self.position_m = position_m
        self.velocity_mps = velocity_mps
        self.accel_bias_mps2: Value = 0.0

    def _integrate(self, accel_mps2: Value, dt_s: float) -> None:
        self.position_m = (
            self.position_m + self.velocity_mps * dt_s + 0.5 * accel_mps2 * dt_s * dt_s
        )
        self.velocity_mps = self.velocity_mps + accel_mps2 * dt_s

    def propagate(self, accel_mps2: Value, dt_s: float) -> None:
        self._integrate(accel_mps2, dt_s)

    def correct(self, position_m: Value, std_m: float) -> Value | None:
        return None

    def stds(self) -> tuple[float, float, float]:
        return (_NAN, _NAN, _NAN)


class FilteredInput(DirectIntegration):
    """Approach 1: first-order low-pass of the accelerometer, then integrate.

    ``cutoff_hz`` sets ``y ← y + α (ã - y)`` with ``α = 1 - e^{-2π f_c Δt}``.
    Filtering removes white noise but neither the bias nor the drift it causes,
    and it delays the true acceleration.
    """

    name: ClassVar[str] = "filtered"

    def __init__(
        self,
        model: ErrorStateModel | None = None,
        position_m: Value = 0.0,
        velocity_mps: Value = 0.0,
        cutoff_hz: float = 1.0,
    ) -> None:
        super().__init__(model, position_m, velocity_mps)
        if not cutoff_hz > 0:
            raise ValueError(f"cutoff_hz must be > 0, got {cutoff_hz!r}")
        self.cutoff_hz = cutoff_hz
        self._filtered: Value = None

    def propagate(self, accel_mps2: Value, dt_s: float) -> None:
        if self._filtered is None:
            self._filtered = accel_mps2
        else:
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt_s)
            self._filtered = self._filtered + alpha * (accel_mps2 - self._filtered)
        self._integrate(self._filtered, dt_s)


class _ErrorStateKF:
    """Covariance bookkeeping shared by the open- and closed-loop filters.

    ``P`` is the flat upper triangle ``(P00, P01, P02, P11, P12, P22)``, brought
    up to date at every step (every product path reads σ at every step); the
    arithmetic is :mod:`navkf.estimator.covariance`. ``P`` is a tuple, so a
    reference to it is a snapshot.
    """

    def __init__(self, model: ErrorStateModel) -> None:
        self.model = model
        self.discrete = DiscreteModelCache(model)
        P0 = model.P0()
        self.P: Flat = covariance.flat(P0)
        self._dt_s = _NAN  # step length of the last propagate (fast path)
        self._phi: Flat = (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)  # Φ, Q_d of that step
        self._q: Flat = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def _step(self, dt_s: float) -> None:
        """Switch to a new step length (slow path of ``propagate``)."""
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
        self._phi, self._q = self.discrete.get(dt_s)  # may raise: the state is untouched
        self._dt_s = dt_s

    def covariance(self) -> np.ndarray:
        """``P`` as a (3, 3) array."""
        p00, p01, p02, p11, p12, p22 = self.P
        return np.array([[p00, p01, p02], [p01, p11, p12], [p02, p12, p22]])

    def set_covariance(self, P: np.ndarray) -> None:
        self.P = covariance.flat(P)

    def stds(self) -> tuple[float, float, float]:
        P = self.P
        return (_sqrt(P[0]), _sqrt(P[3]), _sqrt(P[5]))

    def _update(self, residual: Value, var_m2: float) -> tuple[Value, Value, Value, Value]:
        """Scalar update with ``H = [1 0 0]`` (Joseph form); returns (δp, δv, δb, NIS)."""
        self.P, k0, k1, k2, S = covariance.update(self.P, var_m2)
        return k0 * residual, k1 * residual, k2 * residual, residual * residual / S


class OpenLoopKF(_ErrorStateKF):
    """Approach 2: INS on the raw accelerometer + error-state KF, no feedback."""

    name: ClassVar[str] = "open_loop"

    def __init__(
        self,
        model: ErrorStateModel | None = None,
        position_m: Value = 0.0,
        velocity_mps: Value = 0.0,
    ) -> None:
        super().__init__(model or ErrorStateModel())
        self.ins = DirectIntegration(None, position_m, velocity_mps)
        self.error: list[Value] = [0.0, 0.0, 0.0]  # [δp, δv, b]

    def propagate(self, accel_mps2: Value, dt_s: float) -> None:
        self.ins.propagate(accel_mps2, dt_s)
        if dt_s != self._dt_s:
            self._step(dt_s)
        self.P = covariance.predict(self.P, self._phi, self._q)
        a, b, c, d, e, f = self._phi
        dp, dv, bias = self.error
        self.error = [a * dp + b * dv + c * bias, d * dv + e * bias, f * bias]

    def correct(self, position_m: Value, std_m: float) -> Value:
        residual = (position_m - self.ins.position_m) - self.error[0]
        dp, dv, db, nis = self._update(residual, std_m * std_m)
        self.error = [self.error[0] + dp, self.error[1] + dv, self.error[2] + db]
        return nis

    @property
    def position_m(self) -> Value:
        return self.ins.position_m + self.error[0]

    @property
    def velocity_mps(self) -> Value:
        return self.ins.velocity_mps + self.error[1]

    @property
    def accel_bias_mps2(self) -> Value:
        return self.error[2]


class ClosedLoopKF(_ErrorStateKF):
    """Approach 3: the closed-loop error-state KF of the seed, one sample at a time.

    ``propagate`` runs the INS on ``â = ã - b̂`` and predicts ``P``; ``correct``
    computes ``z = p_aid - p̂``, the error estimate ``K z``, feeds it back into
    ``p̂, v̂, b̂`` and resets the error state to zero. ``snapshot``/``restore``
    copy the whole state, for re-processing delayed aids.
    """

    name: ClassVar[str] = "closed_loop"

    def __init__(
        self,
        model: ErrorStateModel | None = None,
        position_m: Value = 0.0,
        velocity_mps: Value = 0.0,
        accel_bias_mps2: Value = 0.0,
    ) -> None:
        super().__init__(model or ErrorStateModel())
        self.position_m = position_m
        self.velocity_mps = velocity_mps
        self.accel_bias_mps2 = accel_bias_mps2

    def propagate(self, accel_mps2: Value, dt_s: float) -> None:
        # Hot path (the service calls it per filter step).
        if dt_s != self._dt_s:
            self._step(dt_s)
        self.P = covariance.predict(self.P, self._phi, self._q)
        accel = accel_mps2 - self.accel_bias_mps2
        velocity = self.velocity_mps
        self.position_m = self.position_m + (velocity + 0.5 * accel * dt_s) * dt_s
        self.velocity_mps = velocity + accel * dt_s
        self.accel_bias_mps2 = self._phi[5] * self.accel_bias_mps2

    def innovation(self, position_m: Value, std_m: float) -> tuple[Value, float]:
        """``(z, S)`` for an aid, without applying it (for gating)."""
        return position_m - self.position_m, self.P[0] + std_m * std_m

    def correct(self, position_m: Value, std_m: float) -> Value:
        dp, dv, db, nis = self._update(position_m - self.position_m, std_m * std_m)
        self.position_m = self.position_m + dp
        self.velocity_mps = self.velocity_mps + dv
        self.accel_bias_mps2 = self.accel_bias_mps2 + db
        return nis

    def snapshot(self) -> Snapshot:
        """The whole state (``P`` is an immutable tuple: shared, not copied)."""
        return (self.position_m, self.velocity_mps, self.accel_bias_mps2, self.P)

    def restore(self, snap: Snapshot) -> None:
        self.position_m, self.velocity_mps, self.accel_bias_mps2, self.P = snap


APPROACHES: dict[str, type[Any]] = {
    cls.name: cls for cls in (DirectIntegration, FilteredInput, OpenLoopKF, ClosedLoopKF)
}
"""Approach name → class, in the seed's order."""


def make_approach(name: str, model: ErrorStateModel | None = None, **kwargs: Any) -> Approach:
    """Instantiate an approach by name: direct, filtered, open_loop or closed_loop."""
    try:
        cls = APPROACHES[name]
    except KeyError:
        raise ValueError(f"unknown approach {name!r} (known: {', '.join(APPROACHES)})") from None
    approach: Approach = cls(model, **kwargs)
    return approach
