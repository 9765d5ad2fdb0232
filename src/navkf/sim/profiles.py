"""True motion profiles along the line: closed-form position and velocity of time.

Each profile gives ``p(t)`` [m] and ``v(t)`` [m/s] in closed form, so the
simulated accelerometer can be the exact mean acceleration over each sample
interval, ``(v(t_k) - v(t_{k-1})) / Δt`` (what a delta-velocity IMU reports),
and ``a(t)`` for plotting.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["PROFILES", "Profile", "profile"]

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Profile:
    """A named motion: ``position(t)``, ``velocity(t)``, ``accel(t)`` on arrays of seconds."""

    name: str
    description: str
    position: Callable[[Array], Array]
    velocity: Callable[[Array], Array]
    accel: Callable[[Array], Array]


def _sinusoid(amplitude_m: float = 10.0, period_s: float = 10.0) -> Profile:
    w = 2.0 * math.pi / period_s
    return Profile(
        "sinusoid",
        f"p = A(1 - cos ωt), A = {amplitude_m:g} m, period {period_s:g} s; starts at rest",
        lambda t: amplitude_m * (1.0 - np.cos(w * t)),
        lambda t: amplitude_m * w * np.sin(w * t),
        lambda t: amplitude_m * w * w * np.cos(w * t),
    )


def _start_cruise_stop(
    accel_mps2: float = 1.0, ramp_s: float = 5.0, cruise_s: float = 20.0, rest_s: float = 5.0
) -> Profile:
    """Rest, accelerate, cruise, brake, rest; repeats every cycle."""
    top = accel_mps2 * ramp_s
    cycle = 2 * rest_s + 2 * ramp_s + cruise_s
    leg = top * ramp_s + top * cruise_s  # distance of one cycle: two ramps + cruise

    def phase(t: Array) -> tuple[Array, Array]:
        n = np.floor(t / cycle)
        return n, t - n * cycle

    def velocity(t: Array) -> Array:
        _, u = phase(np.asarray(t, dtype=float))
        t1, t2, t3 = rest_s, rest_s + ramp_s, rest_s + ramp_s + cruise_s
        return np.select(
            [u < t1, u < t2, u < t3, u < t3 + ramp_s],
            [0.0 * u, accel_mps2 * (u - t1), top + 0.0 * u, top - accel_mps2 * (u - t3)],
            0.0 * u,
        )

    def position(t: Array) -> Array:
        n, u = phase(np.asarray(t, dtype=float))
        t1, t2, t3 = rest_s, rest_s + ramp_s, rest_s + ramp_s + cruise_s
        d_ramp = 0.5 * accel_mps2 * ramp_s**2
        x = np.select(
            [u < t1, u < t2, u < t3, u < t3 + ramp_s],
            [
                0.0 * u,
                0.5 * accel_mps2 * (u - t1) ** 2,
                d_ramp + top * (u - t2),
                d_ramp + top * cruise_s + top * (u - t3) - 0.5 * accel_mps2 * (u - t3) ** 2,
            ],
            leg + 0.0 * u,
        )
        return n * leg + x

    def accel(t: Array) -> Array:
        _, u = phase(np.asarray(t, dtype=float))
        t1, t2, t3 = rest_s, rest_s + ramp_s, rest_s + ramp_s + cruise_s
        return np.select(
            [u < t1, u < t2, u < t3, u < t3 + ramp_s],
            [0.0 * u, accel_mps2 + 0.0 * u, 0.0 * u, -accel_mps2 + 0.0 * u],
            0.0 * u,
        )

    return Profile(
        "start_stop",
        f"rest {rest_s:g} s, ±{accel_mps2:g} m/s² for {ramp_s:g} s, cruise {cruise_s:g} s; repeats",
        position,
        velocity,
        accel,
    )


def _static() -> Profile:
    return Profile(
        "static",
        "at rest at the origin",
        lambda t: 0.0 * np.asarray(t, dtype=float),
        lambda t: 0.0 * np.asarray(t, dtype=float),
        lambda t: 0.0 * np.asarray(t, dtype=float),
    )


PROFILES: dict[str, Callable[[], Profile]] = {
    "sinusoid": _sinusoid,
    "start_stop": _start_cruise_stop,
    "static": _static,
}
"""Profile name → factory (default parameters)."""


def profile(name: str) -> Profile:
    """The profile registered as ``name``; ``ValueError`` names the known ones."""
    try:
        return PROFILES[name]()
    except KeyError:
        raise ValueError(f"unknown profile {name!r} (known: {', '.join(PROFILES)})") from None
