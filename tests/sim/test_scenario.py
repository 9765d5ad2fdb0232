"""The simulator: seeded, block-invariant, with the seed's noise statistics and exact truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navkf.estimator import AccelErrorModel, DirectIntegration
from navkf.sim import PROFILES, SimBlock, SimConfig, Simulator, profile, simulate

FIELDS = ("stamp_ns", "position_m", "velocity_mps", "accel_mps2", "accel_bias_mps2",
          "accel_meas_mps2", "aid_position_m")  # fmt: skip


def assert_blocks_equal(a: SimBlock, b: SimBlock) -> None:
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.position_std_m == b.position_std_m


@pytest.fixture(scope="module")
def many() -> SimBlock:
    """200 trials of 120 s on the static profile: noise only."""
    return simulate(120.0, SimConfig(profile="static", trials=200, seed=3))


def test_same_seed_same_data_other_seed_other_data() -> None:
    config = SimConfig(seed=42, trials=3)
    assert_blocks_equal(simulate(5.0, config), simulate(5.0, config))
    other = simulate(5.0, SimConfig(seed=43, trials=3))
    assert not np.array_equal(other.accel_meas_mps2, simulate(5.0, config).accel_meas_mps2)
    np.testing.assert_array_equal(other.position_m, simulate(5.0, config).position_m)


@pytest.mark.parametrize("trials", [1, 4])
def test_block_by_block_equals_one_shot(trials: int) -> None:
    config = SimConfig(seed=9, trials=trials, aid_rate_hz=2.0, profile="start_stop")
    one = simulate(10.0, config)
    sim = Simulator(config)
    sizes = [1, 49, 100, 333, 518]  # odd sizes, aids falling anywhere in a block
    assert sum(sizes) == len(one.stamp_ns)
    parts = [sim.generate(n) for n in sizes]
    arrays = {name: np.concatenate([getattr(p, name) for p in parts]) for name in FIELDS}
    joined = SimBlock(**arrays, position_std_m=parts[0].position_std_m)
    assert_blocks_equal(one, joined)


def test_shapes_stamps_and_aid_schedule() -> None:
    block = simulate(3.0, SimConfig(seed=1, aid_rate_hz=4.0, trials=2))
    n = 301
    assert block.stamp_ns.dtype == np.int64
    np.testing.assert_array_equal(block.stamp_ns, np.arange(n) * 10_000_000)
    np.testing.assert_allclose(block.time_s, np.arange(n) * 0.01, rtol=1e-15)
    assert block.position_m.shape == (n,) and block.accel_meas_mps2.shape == (n, 2)
    expected = np.zeros(n, dtype=bool)
    expected[::25] = True
    np.testing.assert_array_equal(block.aid_mask, expected)
    assert np.all(np.isfinite(block.aid_position_m[expected]))
    assert np.all(np.isnan(block.aid_position_m[~expected]))
    single = simulate(3.0, SimConfig(seed=1))
    assert single.accel_meas_mps2.shape == single.accel_bias_mps2.shape == (n,)


def test_bias_is_gauss_markov_with_the_seeds_statistics(many: SimBlock) -> None:
    accel = AccelErrorModel()
    b = many.accel_bias_mps2  # (N, 200)
    sigma2 = accel.bias_instability_mps2**2
    # Stationary from the first sample: b₀ ~ N(0, σ_BI²).
    assert float(np.mean(b[0] ** 2)) == pytest.approx(sigma2, rel=0.25)  # 200 samples
    assert float(np.mean(b**2)) == pytest.approx(sigma2, rel=0.1)  # ~4000 independent
    lag = round(accel.bias_tau_s / 0.01)  # one correlation time
    rho = float(np.mean(b[lag:] * b[:-lag]) / np.mean(b**2))
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)
    # The exact recurrence b_k = φ b_{k-1} + d_k with white d_k, var σ²(1 - φ²).
    phi = math.exp(-0.01 / accel.bias_tau_s)
    d = b[1:] - phi * b[:-1]
    assert float(np.var(d)) == pytest.approx(sigma2 * (1.0 - phi * phi), rel=0.01)
    assert abs(float(np.mean(d[1:] * d[:-1]) / np.mean(d * d))) < 0.01


def test_white_noise_variance_is_fs_vrw2(many: SimBlock) -> None:
    white = many.accel_meas_mps2 - many.accel_mps2[:, None] - many.accel_bias_mps2
    expected = 100.0 * AccelErrorModel().vrw_mps2_per_rthz ** 2  # F_s · VRW²
    assert expected == pytest.approx(9.617e-3, rel=1e-3)
    assert float(np.var(white)) == pytest.approx(expected, rel=0.01)  # 2.4 M samples
    assert abs(float(np.mean(white))) < 1e-3
    assert abs(float(np.mean(white[1:] * white[:-1]) / np.mean(white**2))) < 0.01


def test_aid_noise_is_white_with_sigma_p(many: SimBlock) -> None:
    mask = many.aid_mask
    err = many.aid_position_m[mask] - many.position_m[mask][:, None]
    assert err.size == 121 * 200
    assert float(np.std(err)) == pytest.approx(2.5, rel=0.03)
    assert abs(float(np.mean(err))) < 0.1
    assert abs(float(np.mean(err[1:] * err[:-1]) / np.mean(err**2))) < 0.05
    custom = simulate(2.0, SimConfig(position_std_m=0.5, aid_rate_hz=100.0, trials=50))
    assert custom.position_std_m == 0.5
    assert float(np.std(custom.aid_position_m - custom.position_m[:, None])) == pytest.approx(
        0.5, rel=0.05
    )


def test_heavy_tailed_aid_noise_is_student_t_of_its_scale() -> None:
    config = SimConfig(profile="static", aid_rate_hz=100.0, trials=40, seed=5, aid_noise_dof=3.0)
    block = simulate(100.0, config)
    err = (block.aid_position_m - block.position_m[:, None]).ravel() / 2.5
    assert err.size == 10001 * 40
    # t(3): 60.9 % within one scale, 94.2 % within three, variance 3 (Gaussian: 68 %, 99.7 %, 1)
    assert 0.600 < float(np.mean(np.abs(err) <= 1.0)) < 0.618
    assert 0.938 < float(np.mean(np.abs(err) <= 3.0)) < 0.946
    assert 2.3 < float(np.var(err)) < 3.9
    assert block.position_std_m == 2.5  # the claim is the scale
    same = simulate(100.0, SimConfig(profile="static", aid_rate_hz=100.0, trials=40, seed=5))
    assert not np.array_equal(same.aid_position_m, block.aid_position_m)
    np.testing.assert_array_equal(same.accel_meas_mps2, block.accel_meas_mps2)
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="aid_noise_dof must be a finite number > 0"):
            SimConfig(aid_noise_dof=bad)


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_mean_accel_integrates_to_velocity_exactly(name: str) -> None:
    block = simulate(80.0, SimConfig(profile=name))
    dv = np.diff(block.velocity_mps)
    np.testing.assert_allclose(dv, block.accel_mps2[1:] * 0.01, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(block.accel_mps2[0], profile(name).accel(np.zeros(1))[0])


def test_start_stop_truth_is_reproduced_by_the_ins_mechanization() -> None:
    """Piecewise-constant acceleration switching on the sample grid: the INS
    mechanization ``p ← p + vΔt + ½āΔt²`` on the true mean acceleration is exact."""
    block = simulate(80.0, SimConfig(profile="start_stop"))
    ins = DirectIntegration()
    worst_p = worst_v = 0.0
    for k in range(1, len(block.stamp_ns)):
        ins.propagate(float(block.accel_mps2[k]), 0.01)
        worst_p = max(worst_p, abs(ins.position_m - block.position_m[k]))
        worst_v = max(worst_v, abs(ins.velocity_mps - block.velocity_mps[k]))
    assert worst_p < 1e-9 and worst_v < 1e-11
    assert block.position_m[-1] > 100.0  # it did move: 2 cycles of 125 m + rest


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_profiles_are_self_consistent(name: str) -> None:
    prof = profile(name)
    t = np.linspace(0.0, 95.0, 9501) + 0.0031  # off the switching grid
    h = 1e-5
    dp = (prof.position(t + h) - prof.position(t - h)) / (2 * h)
    np.testing.assert_allclose(dp, prof.velocity(t), atol=1e-6)
    dv = (prof.velocity(t + h) - prof.velocity(t - h)) / (2 * h)
    np.testing.assert_allclose(dv, prof.accel(t), atol=1e-4)
    assert prof.position(np.zeros(1))[0] == 0.0 and prof.velocity(np.zeros(1))[0] == 0.0
    assert prof.name == name and prof.description


def test_bad_configs_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown profile 'loop'"):
        SimConfig(profile="loop")
    with pytest.raises(ValueError, match="must divide"):
        SimConfig(aid_rate_hz=3.0)
    with pytest.raises(ValueError, match="> 0"):
        SimConfig(aid_rate_hz=0.0)
    with pytest.raises(ValueError, match="trials"):
        SimConfig(trials=0)
    with pytest.raises(ValueError, match="must divide"):
        SimConfig(aid_rate_hz=200.0)  # faster than the accelerometer


@pytest.mark.parametrize(
    ("key", "bad"),
    [
        ("rate_hz", math.inf),  # round(inf) used to raise OverflowError, not ValueError
        ("rate_hz", math.nan),
        ("rate_hz", 3e9),  # period below 1 ns
        ("aid_rate_hz", math.inf),
        ("position_std_m", -1.0),  # numpy used to fail only when drawing
        ("position_std_m", math.nan),
        ("position_std_m", 0.0),
        ("trials", 2.5),
        ("seed", -1),
    ],
)
def test_bad_values_are_value_errors_naming_the_key(key: str, bad: object) -> None:
    with pytest.raises(ValueError, match=key):
        SimConfig(**{key: bad})  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [-1.0, math.inf, math.nan])
def test_simulate_rejects_a_bad_duration(bad: float) -> None:
    with pytest.raises(ValueError, match="duration_s"):
        simulate(bad)


def test_sinusoid_mean_accel_and_its_integrals_in_closed_form() -> None:
    """Not circular: against formulas, not against the block's own velocity.

    p = A(1 - cos ωt): the mean acceleration over (t - Δt, t] is
    (2Aω/Δt) sin(ωΔt/2) cos(ω(t - Δt/2)); its running sum times Δt is Aω sin ωt;
    the INS mechanization on it is the trapezoid rule on v, whose error is
    Δt²/12 (a(t) - a(0)) + O(Δt⁴) (Euler-Maclaurin).
    """
    amplitude, omega, dt = 10.0, 2.0 * math.pi / 10.0, 0.01
    block = simulate(120.0, SimConfig(profile="sinusoid"))
    t = np.arange(len(block.stamp_ns)) * dt
    mean = 2.0 * amplitude * omega / dt * math.sin(omega * dt / 2.0) * np.cos(omega * (t - dt / 2))
    np.testing.assert_allclose(block.accel_mps2[1:], mean[1:], rtol=0, atol=5e-11)
    assert block.accel_mps2[0] == pytest.approx(amplitude * omega**2, rel=1e-15)  # a(0)
    np.testing.assert_allclose(
        np.cumsum(block.accel_mps2[1:]) * dt, amplitude * omega * np.sin(omega * t[1:]), atol=1e-9
    )
    ins = DirectIntegration()
    position = [0.0]
    for a in block.accel_mps2[1:].tolist():
        ins.propagate(a, dt)
        position.append(ins.position_m)
    accel = amplitude * omega**2 * np.cos(omega * t)
    trapezoid_error = dt * dt / 12.0 * (accel - accel[0])
    error = np.array(position) - amplitude * (1.0 - np.cos(omega * t))
    assert np.max(np.abs(trapezoid_error)) > 5e-5  # the term is resolved ...
    np.testing.assert_allclose(error, trapezoid_error, rtol=0, atol=1e-9)  # ... and all there is


def test_start_stop_mean_accel_follows_the_schedule() -> None:
    """Rest 5 s, +1 m/s² 5 s, cruise 20 s, -1 m/s² 5 s, rest 5 s; the switches are
    on the 10 ms grid, so each interval's mean is the schedule at its midpoint."""
    block = simulate(100.0, SimConfig(profile="start_stop"))
    u = (np.arange(1, len(block.stamp_ns)) * 0.01 - 0.005) % 40.0  # interval midpoints
    expected = np.select([u < 5, u < 10, u < 30, u < 35], [0.0, 1.0, 0.0, -1.0], 0.0)
    np.testing.assert_allclose(block.accel_mps2[1:], expected, rtol=0, atol=1e-9)
    assert ((expected == 1.0).sum(), (expected == -1.0).sum()) == (1500, 1000)  # 2.5 cycles
    np.testing.assert_allclose(block.velocity_mps[np.array([1000, 3000, 4000])], [5.0, 5.0, 0.0])
