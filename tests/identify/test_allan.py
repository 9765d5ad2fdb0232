"""The Allan-deviation fit: the Gauss–Markov closed form, the intervals' calibration, the
octave correlation it relies on, and recovery of known noise from seeded static records."""

from __future__ import annotations

import math

import allantools  # type: ignore[import-untyped]
import numpy as np
import pytest

from navkf.estimator.model import AccelErrorModel
from navkf.identify.allan import (
    FLICKER_FACTOR,
    GM_PEAK_ADEV,
    GM_PEAK_TAU,
    OCTAVE_CORRELATION,
    allan_fit,
    gm_avar,
)
from navkf.sim import SimConfig, simulate

MG = 9.80665e-3


def test_gm_allan_variance_closed_form() -> None:
    """Limits of σ²_GM: 2σ²/T_c · τ/3 for τ ≪ T_c, 2σ²T_c/τ for τ ≫ T_c; the hump at
    1.893 T_c of 0.6174 σ; the series and the closed form meet at x = 0.5."""
    sigma, tc = 0.07, 6.0
    tiny = np.array([1e-4, 1e-3])
    np.testing.assert_allclose(gm_avar(tiny, sigma, tc), 2 * sigma**2 / tc * tiny / 3, rtol=1e-3)
    huge = np.array([1e5])
    np.testing.assert_allclose(gm_avar(huge, sigma, tc), 2 * sigma**2 * tc / huge, rtol=1e-3)
    tau = np.geomspace(0.1, 100, 20001)
    adev = np.sqrt(gm_avar(tau, sigma, tc))
    k = int(np.argmax(adev))
    assert tau[k] / tc == pytest.approx(GM_PEAK_TAU, rel=1e-3)
    assert adev[k] / sigma == pytest.approx(GM_PEAK_ADEV, rel=1e-4)
    edge = np.array([0.5 * tc * (1 - 1e-12), 0.5 * tc * (1 + 1e-12)])
    below, above = gm_avar(edge, sigma, tc)
    assert below == pytest.approx(above, rel=1e-10)


def test_gm_allan_variance_matches_a_simulated_process() -> None:
    """The closed form against the overlapping ADEV of a long simulated Gauss–Markov bias
    (pure bias, no white noise), within each point's 99 % χ² interval."""
    block = simulate(
        4000.0,
        SimConfig(profile="static", accel=AccelErrorModel(1e-9, 0.05, 5.0), seed=11),
    )
    bias = block.accel_bias_mps2
    taus = np.array([0.5, 2.0, 8.0, 32.0])
    tau, adev, _, _ = allantools.oadev(bias, rate=100.0, data_type="freq", taus=taus)
    expected = np.sqrt(gm_avar(tau, 0.05, 5.0))
    for t, a, e in zip(tau, adev, expected, strict=True):
        m = round(t * 100)
        edf = allantools.edf_greenhall(-2 if t < 5 else 0, 2, m, bias.size, overlapping=True)
        lo, hi = allantools.confidence_interval(e, edf, ci=0.99)
        assert lo <= a <= hi, (t, a, e)


@pytest.mark.slow
def test_octave_correlation() -> None:
    """The correlation of ln σ²_A between neighbouring octaves that the fit's covariance
    uses: white FM 0.50 and random-walk FM 0.88, measured again on 150 seeded records
    (the standard error of a correlation near 0.5 from 150 pairs is ≈ 0.06, averaged over
    8 octave pairs ≈ 0.03: ± 0.08 is ~3 standard errors)."""
    rng = np.random.default_rng(2)
    ms = (2 ** np.arange(10)).astype(float)
    for alpha, make in (
        (0, lambda: rng.normal(size=2**13)),
        (-2, lambda: np.cumsum(rng.normal(size=2**13))),
    ):
        logs = np.array(
            [
                np.log(allantools.oadev(make(), rate=1.0, data_type="freq", taus=ms)[1] ** 2)
                for _ in range(150)
            ]
        )
        corr = np.corrcoef(logs.T)
        lag1 = float(np.mean(np.diag(corr, 1)[1:9]))
        assert lag1 == pytest.approx(OCTAVE_CORRELATION[alpha], abs=0.08), (alpha, lag1)


def _fit(vrw: float, bi: float, tc: float, seed: int, duration_s: float = 3600.0):  # type: ignore[no-untyped-def]
    config = SimConfig(
        profile="static", accel=AccelErrorModel.from_datasheet(vrw, bi, tc), seed=seed
    )
    return allan_fit(simulate(duration_s, config).accel_meas_mps2, 100.0)


SETS = [(1.0, 7.0, 6.0), (0.2, 2.0, 30.0), (3.0, 15.0, 2.0)]
"""The seed's sensor (VRW mg/√Hz, BI mg, T_c s), a better one, a worse one."""


@pytest.mark.parametrize(("vrw", "bi", "tc"), SETS)
def test_fit_recovers_known_noise(vrw: float, bi: float, tc: float) -> None:
    """Seeded 1-hour static records: every parameter within 4 of its own σ(ln θ).

    Tolerance: the fit's σ(ln θ) is the Allan variance's χ² confidence (ν from
    edf_greenhall per τ, Var ln σ²_A = 2/ν, octave correlation) propagated through the
    weighted fit; |ln(θ̂/θ)| ≤ 4 σ fails a calibrated interval with p ≈ 6e-5 per value.
    Teeth: 4 σ must be below ln 2, so a VRW, BI or T_c off by 2× (a unit slip, a wrong
    √2, the flicker factor used for σ) cannot pass.
    """
    fit = _fit(vrw, bi, tc, seed=42)
    for name, got, true in (
        ("vrw", fit.vrw, vrw * MG),
        ("bias_sigma", fit.bias_sigma, bi * MG),
        ("bias_tau_s", fit.bias_tau_s, tc),
    ):
        assert 4 * got.rel_std < math.log(2.0), (name, got)
        assert abs(math.log(got.value / true)) <= 4 * got.rel_std, (name, got.value, true)
        assert got.low < got.value < got.high
    assert fit.misfit < 3.0  # χ²/dof of a static record: ~1
    # the datasheet convention is a different number for a Gauss–Markov bias (docs/identify.md)
    assert fit.flicker_bi.value == pytest.approx(fit.flat_min.value / FLICKER_FACTOR)
    assert fit.flat_min_tau_s < GM_PEAK_TAU * tc
    assert fit.flat_min.value == pytest.approx(
        float(fit.model(np.array([fit.flat_min_tau_s]))[0]), rel=0.1
    )


@pytest.mark.slow
def test_intervals_are_calibrated() -> None:
    """Over 24 seeded 20-minute records of the seed's sensor, z = ln(θ̂/θ)/σ(ln θ) has an
    RMS in [0.55, 1.5] for each parameter: 1 for a calibrated interval; the RMS of 24
    N(0,1) values has a standard deviation of ≈ 0.15, so the band is ~3 of them below and
    ~3 above. An interval 2× too narrow (points taken as independent: RMS ≈ 1.7–2.4
    measured) or 2× too wide (RMS ≈ 0.5) fails."""
    z = []
    for seed in range(24):
        fit = _fit(1.0, 7.0, 6.0, seed=500 + seed, duration_s=1200.0)
        z.append(
            [
                math.log(fit.vrw.value / MG) / fit.vrw.rel_std,
                math.log(fit.bias_sigma.value / (7.0 * MG)) / fit.bias_sigma.rel_std,
                math.log(fit.bias_tau_s.value / 6.0) / fit.bias_tau_s.rel_std,
            ]
        )
    rms = np.sqrt(np.mean(np.square(z), axis=0))
    print("RMS z (vrw, sigma, tc):", np.round(rms, 3))
    assert np.all((rms >= 0.55) & (rms <= 1.5)), rms


def test_too_few_samples_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="octaves"):
        allan_fit(np.zeros(300), 100.0)
