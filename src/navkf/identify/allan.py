"""The accelerometer's noise from its Allan deviation: white noise plus a Gauss–Markov bias.

Pure computation (allantools, NumPy, SciPy), no I/O. The model is the seed's
(eqs. 17–20): ``ã = a + b + w_a`` with ``w_a`` white (density ``N``, the VRW)
and ``ḃ = -b/T_c + w_b``, ``E{b²} = σ²``. Its Allan variance is the sum of

* white noise: ``N² / τ`` (the ``-½`` slope of the deviation; at ``τ = 1 s``
  the line's value *is* ``N``, which is how the VRW is read);
* the first-order Gauss–Markov bias (closed form, ``x = τ / T_c``)::

      σ²_GM(τ) = (2 σ² T_c / τ) · [1 - (3 - 4 e^{-x} + e^{-2x}) / (2x)]

  a ``+½`` slope (rate random walk ``2σ²/T_c · τ/3``) for ``τ ≪ T_c``, a hump
  of ``0.617 σ`` at ``τ ≈ 1.89 T_c``, and ``-½`` again beyond.

**Method.** The overlapping Allan deviation (``allantools.oadev``) at octave
spaced ``τ = 2^k / F_s``; each point's equivalent degrees of freedom ``ν``
(``allantools.edf_greenhall``, overlapping, for the noise type of the local
slope of the fitted curve: white FM for a ``-½`` slope, random-walk FM for
``+½``). ``ln σ²_A`` of a point has variance ``2/ν`` (χ²_ν / ν), so the three
parameters ``(ln N, ln σ, ln T_c)`` are fitted by weighted least squares of
``ln σ²_A(τ)`` with weights ``ν/2`` (twice: the second pass with ``ν`` from
the first fit's slopes). Their confidence intervals come from the same
weights (Gauss–Newton covariance ``(JᵀWJ)⁻¹`` of the log-parameters, normal
quantile, mapped through ``exp``): the Allan variance's own χ² confidence,
propagated. The fit's ``χ²/dof`` says whether the model describes the curve
at all (motion, steps, vibration do not): :attr:`AllanFit.misfit`.

**The datasheet bias instability** is the flat minimum of the deviation
divided by ``0.664`` (IEEE Std 952 for *flicker* noise); printed with the
χ² interval of that point. It is not the Gauss–Markov ``σ`` the filter's
``bias_instability_mg`` means (``Q_b = 2σ²/T_c``, seed eq. 20): for the seed's
sensor the minimum (≈ 1.5 mg at τ ≈ 0.4 s) over 0.664 gives ≈ 2.3 mg where
``σ = 7 mg``. The fitted ``σ`` is what goes into ``[filter]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import allantools  # type: ignore[import-untyped]
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.special import digamma
from scipy.stats import norm

__all__ = [
    "FLICKER_FACTOR",
    "AllanFit",
    "ValueCI",
    "allan_fit",
    "gm_avar",
    "model_adev",
]

Array = NDArray[np.float64]

FLICKER_FACTOR = 0.664
"""Flat minimum of the Allan deviation of flicker noise ÷ its bias instability (IEEE 952)."""
CONFIDENCE = 0.95
"""Two-sided confidence of every printed interval."""
GM_PEAK_TAU = 1.893
"""τ / T_c at the maximum of the Gauss–Markov Allan deviation."""
GM_PEAK_ADEV = 0.6174
"""That maximum, in units of σ."""


def gm_avar(tau_s: Array, sigma: float, tc_s: float) -> Array:
    """Allan variance of a first-order Gauss–Markov process (module docstring)."""
    x = np.asarray(tau_s, dtype=np.float64) / tc_s
    small = x < 0.5
    xs = np.where(small, x, 0.5)
    # bracket = -Σ_{n≥3} (-1)^n (2^n - 4) x^(n-1) / (2 n!): the closed form cancels for small x
    series = np.zeros_like(x)
    for n in range(3, 26):
        series -= (-1) ** n * (2.0**n - 4.0) * xs ** (n - 1) / (2.0 * math.factorial(n))
    xl = np.where(small, 1.0, x)
    closed = 1.0 - (-4.0 * np.expm1(-xl) + np.expm1(-2.0 * xl)) / (2.0 * xl)
    bracket = np.where(small, series, closed)
    return np.asarray(2.0 * sigma**2 * tc_s / np.asarray(tau_s) * bracket, dtype=np.float64)


def model_adev(tau_s: Array, vrw: float, sigma: float, tc_s: float) -> Array:
    """Allan deviation of white noise (density ``vrw``) plus the Gauss–Markov bias."""
    tau = np.asarray(tau_s, dtype=np.float64)
    return np.asarray(np.sqrt(vrw**2 / tau + gm_avar(tau, sigma, tc_s)), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class ValueCI:
    """A value and its two-sided :data:`CONFIDENCE` interval; ``rel_std``: σ of ln(value)."""

    value: float
    low: float
    high: float
    rel_std: float

    @classmethod
    def lognormal(cls, value: float, rel_std: float) -> ValueCI:
        z = float(norm.ppf(0.5 + CONFIDENCE / 2.0))
        return cls(value, value * math.exp(-z * rel_std), value * math.exp(z * rel_std), rel_std)

    def scaled(self, factor: float) -> ValueCI:
        return ValueCI(self.value * factor, self.low * factor, self.high * factor, self.rel_std)


@dataclass(frozen=True, slots=True)
class AllanFit:
    """The Allan deviation of a static record and the fitted noise model (SI units).

    ``vrw`` [m/s²/√Hz], ``bias_sigma`` [m/s²] and ``bias_tau_s`` [s] are the
    fitted model; ``flat_min`` [m/s²] the minimum of the deviation at
    ``flat_min_tau_s`` with its χ² interval, ``flicker_bi`` = ``flat_min / 0.664``.
    ``misfit`` is the weighted ``χ²/dof`` of the fit (≈ 1 when the model holds).
    """

    rate_hz: float
    samples: int
    tau_s: Array
    adev: Array
    adev_low: Array
    adev_high: Array
    edf: Array
    vrw: ValueCI
    bias_sigma: ValueCI
    bias_tau_s: ValueCI
    flat_min: ValueCI
    flat_min_tau_s: float
    misfit: float
    dof: int

    @property
    def duration_s(self) -> float:
        return self.samples / self.rate_hz

    @property
    def flicker_bi(self) -> ValueCI:
        return self.flat_min.scaled(1.0 / FLICKER_FACTOR)

    def model(self, tau_s: Array) -> Array:
        return model_adev(tau_s, self.vrw.value, self.bias_sigma.value, self.bias_tau_s.value)


def _alpha(slope: float) -> int:
    """Power-law noise type of frequency data from the deviation's log-slope s: α = -1 - 2s."""
    return int(min(0, max(-2, round(-1.0 - 2.0 * slope))))


OCTAVE_CORRELATION = {0: 0.50, -1: 0.70, -2: 0.88}
"""Correlation of ``ln σ²_A`` at τ and 2τ (overlapping estimator) by noise type α:
white FM 0.50, random-walk FM 0.88 (Monte Carlo, 300 records of 2¹⁵ samples:
``tests/identify/test_allan.py::test_octave_correlation``), flicker FM between."""


def _covariance(edf: Array, alphas: NDArray[np.int_]) -> Array:
    """Covariance of ``ln σ²_A`` over the octave τ: variances ``2/ν``, correlation
    ``(ρ_i ρ_j)^{|i-j|/2}`` from :data:`OCTAVE_CORRELATION` (neighbouring octaves share data)."""
    sd = np.sqrt(2.0 / edf)
    rho = np.asarray([OCTAVE_CORRELATION[int(a)] for a in alphas])
    lag = np.abs(np.subtract.outer(np.arange(edf.size), np.arange(edf.size)))
    corr = np.sqrt(np.multiply.outer(rho, rho)) ** lag
    return np.asarray(np.outer(sd, sd) * corr, dtype=np.float64)


def _initial(tau: Array, avar: Array) -> tuple[float, float, float]:
    vrw = math.sqrt(avar[0] * tau[0])
    rest = avar - vrw**2 / tau
    k = int(np.argmax(rest))
    tc = max(tau[k] / GM_PEAK_TAU, tau[0])
    sigma = math.sqrt(max(rest[k], avar[k] * 0.1)) / GM_PEAK_ADEV
    return vrw, sigma, tc


def allan_fit(accel_mps2: Array, rate_hz: float) -> AllanFit:
    """Fit white noise + Gauss–Markov bias to the overlapping Allan deviation (module doc).

    ``accel_mps2``: evenly sampled at ``rate_hz``. ``ValueError`` with fewer than
    8 octaves of τ (a record shorter than ~1000 samples).
    """
    data = np.asarray(accel_mps2, dtype=np.float64)
    n = int(data.size)
    max_m = n // 4  # at least 4 averaging windows at the longest τ
    if max_m < 2**7:
        raise ValueError(f"{n} samples give fewer than 8 octaves of τ")
    ms = 2 ** np.arange(int(math.log2(max_m)) + 1)
    taus_in = ms / rate_hz
    tau, adev, _, _ = allantools.oadev(data, rate=rate_hz, data_type="freq", taus=taus_in)
    tau = np.asarray(tau, dtype=np.float64)
    adev = np.asarray(adev, dtype=np.float64)
    keep = np.isfinite(adev) & (adev > 0)
    tau, adev = tau[keep], adev[keep]
    m = np.rint(tau * rate_hz).astype(int)
    avar = adev**2
    theta = np.log(np.array(_initial(tau, avar)))
    edf = np.asarray([max(n / mm - 1.0, 1.0) for mm in m])  # first pass: white-noise count
    alphas = np.zeros(tau.size, dtype=int)
    result = None
    for _ in range(3):
        whiten = np.linalg.inv(np.linalg.cholesky(_covariance(edf, alphas)))
        # E{ln(χ²_ν/ν)} = ψ(ν/2) - ln(ν/2) < 0: a log fit is biased low without it
        log_bias = digamma(edf / 2.0) - np.log(edf / 2.0)

        def residual(p: Array, w: Array = whiten, bias: Array = log_bias) -> Array:
            model = model_adev(tau, *np.exp(p)) ** 2
            return np.asarray(w @ (np.log(avar) - np.log(model) - bias), dtype=np.float64)

        result = least_squares(residual, theta, method="lm", x_scale="jac")
        theta = result.x
        fitted = model_adev(tau, *np.exp(theta))
        slope = np.gradient(np.log(fitted), np.log(tau))
        alphas = np.asarray([_alpha(s) for s in slope], dtype=int)
        edf = np.asarray(
            [
                allantools.edf_greenhall(int(a), 2, int(mm), n, overlapping=True)
                for a, mm in zip(alphas, m, strict=True)
            ],
            dtype=np.float64,
        )
    assert result is not None
    J = result.jac
    cov = np.linalg.inv(J.T @ J)
    rel = np.sqrt(np.diag(cov))
    vrw, sigma, tc = (float(v) for v in np.exp(theta))
    dof = max(int(tau.size) - 3, 1)
    misfit = float(np.sum(result.fun**2)) / dof
    lows, highs = [], []
    for dev, nu in zip(adev, edf, strict=True):
        lo, hi = allantools.confidence_interval(dev, nu, ci=CONFIDENCE)
        lows.append(lo)
        highs.append(hi)
    before_hump = np.flatnonzero(tau <= GM_PEAK_TAU * tc)  # the flat part: not the -½ tail
    k = int(before_hump[np.argmin(adev[before_hump])]) if before_hump.size else int(np.argmin(adev))
    z = float(norm.ppf(0.5 + CONFIDENCE / 2.0))
    flat = ValueCI(
        float(adev[k]), float(lows[k]), float(highs[k]), 1.0 / z * math.log(highs[k] / adev[k])
    )
    return AllanFit(
        rate_hz=float(rate_hz),
        samples=n,
        tau_s=tau,
        adev=adev,
        adev_low=np.asarray(lows, dtype=np.float64),
        adev_high=np.asarray(highs, dtype=np.float64),
        edf=edf,
        vrw=ValueCI.lognormal(vrw, float(rel[0])),
        bias_sigma=ValueCI.lognormal(sigma, float(rel[1])),
        bias_tau_s=ValueCI.lognormal(tc, float(rel[2])),
        flat_min=flat,
        flat_min_tau_s=float(tau[k]),
        misfit=misfit,
        dof=dof,
    )
