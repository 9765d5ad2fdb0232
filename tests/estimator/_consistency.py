"""Monte Carlo consistency checks sized for the averages actually taken.

A filter is consistent when its errors are as large as its covariance says.
Every check here compares an average with the value a consistent filter
gives, inside a band sized for THAT average:

* **NEES** ``ε = eᵀ P⁻¹ e`` (mean 3) and the per-component normalized error
  ``e_i² / P_ii`` (mean 1), averaged over time and trials. Consecutive steps
  are strongly correlated (over seconds), so the band does not come from the
  one-step χ² law: each of the M independent trials gives one time average
  (a *batch mean*), and the band is ``expected ± t₀.₉₉₉₅(M-1) · s / √M`` with
  ``s`` the spread of the M batch means (a two-sided 99.9 % t-interval).
* **fraction of steps with |e_i| < σ_i**: expected 0.6827 (Gaussian errors),
  band from batch means as above. Two-sided: an over-cautious σ (fraction →
  1) fails as surely as an over-confident one.
* **NIS** ``ν² / S`` of the aids (mean 1): the innovations of a consistent
  filter are white, so the n NIS values are independent χ²(1) and their mean is
  exactly χ²(n)/n; the band is its 99.9 % interval.
* **RMS error / RMS σ** per component, at the precision reported in the README:
  ``1.00 ± 0.03`` (its batch-means standard error is ≈ 0.011 with 200 trials).

With about ten checks at 99.9 % each, a consistent filter fails one of them
with probability ≈ 1 %. A band too wide to mean anything fails too: its half
width must stay below ``MAX_REL_HALF_WIDTH`` of the expected value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2, t

from navkf.estimator import ErrorStateModel, Trajectory, run_arrays
from navkf.sim import SimBlock, SimConfig, simulate

Array = NDArray[np.float64]

CONFIDENCE = 0.999
"""Two-sided confidence of every band."""
MAX_REL_HALF_WIDTH = 0.1
"""A batch-means band wider than ±10 % of the expected value has no resolution."""
RATIO_TOLERANCE = 0.03
"""RMS error / RMS σ must be within 1 ± this (the precision the README reports)."""
WITHIN_1_SIGMA = math.erf(1.0 / math.sqrt(2.0))  # 0.6827
COMPONENTS = ("position", "velocity", "bias")


@dataclass(frozen=True, slots=True)
class Check:
    """One average and the band a consistent filter puts it in."""

    name: str
    value: float
    lo: float
    hi: float
    resolved: bool = True  # False: the band is too wide to be a test

    @property
    def inside(self) -> bool:
        return self.lo <= self.value <= self.hi

    @property
    def ok(self) -> bool:
        return self.resolved and self.inside

    def __str__(self) -> str:
        verdict = "ok" if self.ok else ("FAIL" if not self.inside else "UNRESOLVED")
        return f"{self.name} {self.value:.4f} in [{self.lo:.4f}, {self.hi:.4f}] {verdict}"


def batch_mean_check(name: str, per_trial: Array, expected: float) -> Check:
    """Mean of M independent per-trial averages against ``expected`` (t-interval)."""
    m = per_trial.size
    half = float(t.ppf(0.5 + CONFIDENCE / 2, m - 1) * per_trial.std(ddof=1) / math.sqrt(m))
    return Check(
        name,
        float(per_trial.mean()),
        expected - half,
        expected + half,
        resolved=half <= MAX_REL_HALF_WIDTH * expected,
    )


def nis_check(nis: Array) -> Check:
    """Mean of n independent χ²(1) values: the exact χ²(n)/n interval."""
    n = nis.size
    lo, hi = chi2.ppf([(1 - CONFIDENCE) / 2, (1 + CONFIDENCE) / 2], n) / n
    return Check("NIS", float(nis.mean()), float(lo), float(hi))


@dataclass(frozen=True)
class Consistency:
    checks: list[Check]

    @property
    def failed(self) -> list[str]:
        return [c.name for c in self.checks if not c.ok]

    def get(self, name: str) -> Check:
        return next(c for c in self.checks if c.name == name)

    def __str__(self) -> str:
        return "\n".join(str(c) for c in self.checks)


def errors(block: SimBlock, tr: Trajectory) -> Array:
    """(N, 3, M): truth - estimate of position, velocity, bias."""
    return np.stack(
        [
            block.position_m[:, None] - tr.position_m,
            block.velocity_mps[:, None] - tr.velocity_mps,
            block.accel_bias_mps2 - tr.accel_bias_mps2,
        ],
        axis=1,
    )


def nees_per_step(e: Array, covariance: Array) -> Array:
    """(N, M): ``eᵀ P⁻¹ e`` of every step and trial."""
    solved = np.linalg.solve(covariance, e)
    out: Array = np.einsum("kim,kim->km", e, solved)
    return out


def consistency(block: SimBlock, tr: Trajectory, window: NDArray[np.bool_]) -> Consistency:
    """Every check of the module doc over the steps of ``window`` (shape (N,))."""
    e = errors(block, tr)[window]  # (n, 3, M)
    std = tr.std[window]  # (n, 3)
    checks = [batch_mean_check("NEES", nees_per_step(e, tr.covariance[window]).mean(axis=0), 3.0)]
    normalized = e / std[:, :, None]
    for i, name in enumerate(COMPONENTS):
        checks.append(
            batch_mean_check(f"{name} e²/σ²", np.mean(normalized[:, i] ** 2, axis=0), 1.0)
        )
    for i, name in enumerate(COMPONENTS):
        inside = np.mean(np.abs(normalized[:, i]) < 1.0, axis=0)
        checks.append(batch_mean_check(f"{name} within 1σ", inside, WITHIN_1_SIGMA))
    nis = tr.nis[window & block.aid_mask]
    checks.append(nis_check(nis[np.isfinite(nis)]))
    for i, name in enumerate(COMPONENTS):
        ratio = math.sqrt(float(np.mean(e[:, i] ** 2)) / float(np.mean(std[:, i] ** 2)))
        checks.append(Check(f"{name} RMS/σ", ratio, 1.0 - RATIO_TOLERANCE, 1.0 + RATIO_TOLERANCE))
    return Consistency(checks)


@dataclass(frozen=True)
class MonteCarlo:
    """M seeded trials of one scenario; the filter's initial error drawn from the true P₀."""

    config: SimConfig
    block: SimBlock
    true_model: ErrorStateModel
    p0: Array
    v0: Array
    settle_s: float

    @property
    def window(self) -> NDArray[np.bool_]:
        return self.block.time_s >= self.settle_s

    def run(
        self, model: ErrorStateModel | None = None, approach: str = "closed_loop"
    ) -> Trajectory:
        aid = self.block.aid_position_m if approach in ("open_loop", "closed_loop") else None
        return run_arrays(
            approach,
            self.block.accel_meas_mps2,
            1.0 / self.true_model.rate_hz,
            aid,
            model=model or self.true_model,
            position0_m=self.p0,
            velocity0_mps=self.v0,
        )

    def consistency(self, model: ErrorStateModel | None = None) -> Consistency:
        return consistency(self.block, self.run(model), self.window)


def monte_carlo(config: SimConfig, duration_s: float = 120.0, settle_s: float = 10.0) -> MonteCarlo:
    """Simulate ``config.trials`` trials; the true model is the simulator's own."""
    block = simulate(duration_s, config)
    model = ErrorStateModel(
        accel=config.accel, position_std_m=config.position_std_m, rate_hz=config.rate_hz
    )
    rng = np.random.default_rng(config.seed + 1000)
    P0 = model.P0()
    p0 = block.position_m[0] + rng.normal(0.0, math.sqrt(P0[0, 0]), config.trials)
    v0 = block.velocity_mps[0] + rng.normal(0.0, math.sqrt(P0[1, 1]), config.trials)
    return MonteCarlo(config, block, model, p0, v0, settle_s)
