"""Seeded, deterministic simulation of the seed's scenario.

Accelerometer at ``rate_hz`` (default 100 Hz): ``ã_k = ā_k + b_k + w_k`` where
``ā_k`` is the true mean acceleration over ``(t_{k-1}, t_k]``, ``b`` the
Gauss-Markov bias discretized exactly (``b_k = e^{-Δt/T_c} b_{k-1} +
N(0, σ_BI²(1 - e^{-2Δt/T_c}))``, ``b_0 ~ N(0, σ_BI²)``) and ``w_k ~ N(0, F_s·VRW²)``.
Position aid every ``1/aid_rate_hz`` s (default 1 Hz; the seed does not say):
``p(t) + N(0, σ_p²)``. ``trials`` > 1 draws that many independent noise
realisations on the same motion (arrays gain a trailing axis of that size).

:class:`Simulator` continues where it left off, so a real-time source can
draw it block by block; :func:`simulate` is one block from t = 0.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from navkf.estimator.model import AccelErrorModel
from navkf.sim.profiles import profile

__all__ = ["SimBlock", "SimConfig", "Simulator", "simulate"]

Array = NDArray[np.float64]


def _is_int(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_number(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Scenario parameters (SI). Defaults are the seed's."""

    profile: str = "sinusoid"
    rate_hz: float = 100.0
    aid_rate_hz: float = 1.0
    accel: AccelErrorModel = field(default_factory=AccelErrorModel)
    position_std_m: float = 2.5
    seed: int = 0
    trials: int = 1
    claimed_std_m: float | None = None
    """The σ each aid carries [m]; None: the true ``position_std_m`` (a receiver's claim
    that is wrong by a factor is what ``navkf tune`` finds as ``std_scale``)."""
    aid_noise_dof: float | None = None
    """Student-t aid errors of this many degrees of freedom, of scale ``position_std_m``
    (a receiver's heavy tails, which ``navkf tune`` fits); None: Gaussian."""

    def __post_init__(self) -> None:
        profile(self.profile)  # raises on an unknown name
        # Checked here, not when drawing: drivers build this from user config and map
        # ValueError to a config error; numpy would fail later, in a reader thread.
        for name in ("rate_hz", "aid_rate_hz", "position_std_m", "claimed_std_m"):
            value = getattr(self, name)
            if name == "claimed_std_m" and value is None:
                continue
            if not (_is_number(value) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if self.period_ns < 1:
            raise ValueError(f"rate_hz {self.rate_hz!r} gives a period below 1 ns")
        ratio = self.rate_hz / self.aid_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"aid_rate_hz ({self.aid_rate_hz:g}) must divide rate_hz ({self.rate_hz:g})"
            )
        dof = self.aid_noise_dof
        if dof is not None and not (_is_number(dof) and math.isfinite(dof) and dof > 0):
            raise ValueError(f"aid_noise_dof must be a finite number > 0 or None, got {dof!r}")
        if not (_is_int(self.trials) and self.trials >= 1):
            raise ValueError(f"trials must be an integer >= 1, got {self.trials!r}")
        if not (_is_int(self.seed) and self.seed >= 0):
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")

    @property
    def period_ns(self) -> int:
        return round(1e9 / self.rate_hz)

    @property
    def aid_every(self) -> int:
        """Accelerometer samples per aid."""
        return round(self.rate_hz / self.aid_rate_hz)


@dataclass(frozen=True, slots=True)
class SimBlock:
    """A block of simulated samples. (N,) or (N, trials) arrays."""

    stamp_ns: NDArray[np.int64]
    position_m: Array  # truth at stamp
    velocity_mps: Array
    accel_mps2: Array  # true mean acceleration over the interval ending at stamp
    accel_bias_mps2: Array  # (N,) or (N, trials)
    accel_meas_mps2: Array
    aid_position_m: Array  # NaN where no aid at that stamp
    position_std_m: float  # the σ each aid carries (SimConfig.claimed_std_m, else the true σ)

    @property
    def time_s(self) -> Array:
        return self.stamp_ns.astype(np.float64) * 1e-9

    @property
    def aid_mask(self) -> NDArray[np.bool_]:
        """Indices with an aid, shape (N,)."""
        aid = self.aid_position_m
        return np.isfinite(aid if aid.ndim == 1 else aid[:, 0])


class Simulator:
    """Draws consecutive :class:`SimBlock` s of one scenario, reproducibly."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.profile = profile(self.config.profile)
        # One stream per noise source, so that n1 + n2 samples drawn in two blocks
        # equal n1 + n2 drawn at once (each stream is consumed in sample order).
        bias_seed, white_seed, aid_seed = np.random.SeedSequence(self.config.seed).spawn(3)
        self._bias_rng = np.random.default_rng(bias_seed)
        self._white_rng = np.random.default_rng(white_seed)
        self._aid_rng = np.random.default_rng(aid_seed)
        self._k = 0
        shape = (self.config.trials,) if self.config.trials > 1 else ()
        sigma = self.config.accel.bias_instability_mps2
        self._bias: Array | float = (
            self._bias_rng.normal(0.0, sigma, shape)
            if shape
            else float(self._bias_rng.normal(0.0, sigma))
        )

    def generate(self, n: int) -> SimBlock:
        """The next ``n`` samples."""
        cfg = self.config
        dt = 1.0 / cfg.rate_hz
        k = np.arange(self._k, self._k + n)
        t = k.astype(np.float64) * dt
        stamp = k.astype(np.int64) * cfg.period_ns
        pos = self.profile.position(t)
        vel = self.profile.velocity(t)
        prev_vel = self.profile.velocity(t - dt)
        mean_accel = np.where(k == 0, self.profile.accel(t), (vel - prev_vel) / dt)

        trial_shape = (cfg.trials,) if cfg.trials > 1 else ()
        phi = math.exp(-dt / cfg.accel.bias_tau_s)
        drive_std = cfg.accel.bias_instability_mps2 * math.sqrt(1.0 - phi * phi)
        drive = self._bias_rng.normal(0.0, drive_std, (n, *trial_shape))
        bias = np.empty((n, *trial_shape))
        b = self._bias
        for i in range(n):
            if self._k + i > 0:
                b = phi * b + drive[i]
            bias[i] = b
        self._bias = b
        white = self._white_rng.normal(
            0.0, cfg.accel.white_std_mps2(cfg.rate_hz), (n, *trial_shape)
        )
        broadcast = (slice(None), *([None] * len(trial_shape)))
        meas = mean_accel[broadcast] + bias + white

        aid = np.full((n, *trial_shape), np.nan)
        has_aid = (k % cfg.aid_every) == 0
        shape = (int(has_aid.sum()), *trial_shape)
        if cfg.aid_noise_dof is None:
            noise = self._aid_rng.normal(0.0, cfg.position_std_m, shape)
        else:
            noise = cfg.position_std_m * self._aid_rng.standard_t(cfg.aid_noise_dof, shape)
        aid[has_aid] = pos[has_aid][broadcast] + noise
        self._k += n
        claimed = cfg.position_std_m if cfg.claimed_std_m is None else cfg.claimed_std_m
        return SimBlock(stamp, pos, vel, mean_accel, bias, meas, aid, claimed)


def simulate(duration_s: float, config: SimConfig | None = None) -> SimBlock:
    """``duration_s`` seconds of the scenario from t = 0 (inclusive of t = 0)."""
    if not (duration_s >= 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
    sim = Simulator(config)
    return sim.generate(round(duration_s * sim.config.rate_hz) + 1)
