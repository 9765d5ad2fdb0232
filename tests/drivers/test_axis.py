"""navkf.drivers.axis: rotations, gravity compensation and projections, against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navkf.drivers.axis import (
    AXES,
    G_MPS2,
    LEVEL,
    axis_unit_ned,
    dcm_from_euler,
    dcm_from_quaternion,
    geodetic_from_ned_deg,
    geodetic_to_ned_m,
    kinematic_accel_mps2,
    line_position_m,
    ned_along_axis,
    pressure_altitude_m,
    quaternion_from_euler,
)


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler → quaternion, the textbook formula (an independent path to the DCM)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def rot(axis: int, angle: float) -> np.ndarray:
    """Frame rotation matrices R_x, R_y, R_z (body-to-nav of one elementary rotation)."""
    c, s = math.cos(angle), math.sin(angle)
    if axis == 0:
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == 1:
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize("angles", [(0.3, -0.2, 1.1), (-1.2, 0.7, -2.9), (0.0, 0.0, 0.0)])
def test_euler_and_quaternion_give_the_same_rotation_as_composed_elementary_ones(
    angles: tuple[float, float, float],
) -> None:
    roll, pitch, yaw = angles
    expected = rot(2, yaw) @ rot(1, pitch) @ rot(0, roll)
    np.testing.assert_allclose(np.array(dcm_from_euler(*angles)), expected, atol=1e-15)
    w, x, y, z = quat_from_euler(*angles)
    np.testing.assert_allclose(np.array(dcm_from_quaternion(w, x, y, z)), expected, atol=1e-15)
    # a quaternion off unit length (telemetry rounding) is normalised, not a scaled rotation
    np.testing.assert_allclose(
        np.array(dcm_from_quaternion(2 * w, 2 * x, 2 * y, 2 * z)), expected, atol=1e-15
    )


def test_zero_or_nan_quaternion_is_refused() -> None:
    with pytest.raises(ValueError, match="no direction"):
        dcm_from_quaternion(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="no direction"):
        dcm_from_quaternion(math.nan, 0.0, 0.0, 1.0)


def test_a_level_vehicle_at_rest_reads_zero_on_every_axis() -> None:
    f_rest = (0.0, 0.0, -G_MPS2)  # an accelerometer at rest measures -g along body z (FRD)
    for axis in AXES:
        assert kinematic_accel_mps2(f_rest, LEVEL, axis) == pytest.approx(0.0, abs=1e-12)


def test_tilted_vehicle_at_rest_still_reads_zero_with_attitude_and_the_tilt_error_without() -> None:
    tilt = math.radians(20.0)
    c_bn = dcm_from_euler(tilt, 0.0, 0.7)
    # at rest the specific force is -g expressed in the body: C_bnᵀ (0, 0, -G)
    f_body = tuple(float(v) for v in np.array(c_bn).T @ np.array([0.0, 0.0, -G_MPS2]))
    assert kinematic_accel_mps2(f_body, c_bn, "up") == pytest.approx(0.0, abs=1e-12)  # type: ignore[arg-type]
    # assumed level, "up" reads -G (1 - cos θ): the tilted sensor sees only G cos θ of gravity
    level_up = kinematic_accel_mps2(f_body, LEVEL, "up")  # type: ignore[arg-type]
    assert level_up == pytest.approx(-G_MPS2 * (1 - math.cos(tilt)), rel=1e-12)


def test_climbing_at_2_mps2_reads_plus_2_up_minus_2_down() -> None:
    f_body = (0.0, 0.0, -(G_MPS2 + 2.0))
    assert kinematic_accel_mps2(f_body, LEVEL, "up") == pytest.approx(2.0, abs=1e-12)
    assert kinematic_accel_mps2(f_body, LEVEL, "down") == pytest.approx(-2.0, abs=1e-12)
    assert kinematic_accel_mps2(f_body, LEVEL, "body_z") == pytest.approx(-2.0, abs=1e-12)


def test_horizontal_axes_follow_the_bearing() -> None:
    # heading east (yaw 90°), accelerating forward at 1.5 m/s²
    c_bn = dcm_from_euler(0.0, 0.0, math.radians(90.0))
    f_body = (1.5, 0.0, -G_MPS2)
    assert kinematic_accel_mps2(f_body, c_bn, "east") == pytest.approx(1.5, abs=1e-12)
    assert kinematic_accel_mps2(f_body, c_bn, "north") == pytest.approx(0.0, abs=1e-12)
    assert kinematic_accel_mps2(f_body, c_bn, "body_x") == pytest.approx(1.5, abs=1e-12)
    # a line at bearing 60°: the eastward 1.5 m/s² projects by cos 30°
    along = kinematic_accel_mps2(f_body, c_bn, "north", line_bearing_deg=60.0)
    assert along == pytest.approx(1.5 * math.cos(math.radians(30.0)), abs=1e-12)
    assert axis_unit_ned("east", 60.0) == pytest.approx((math.cos(2.6179938779914944), 0.5, 0.0))
    with pytest.raises(ValueError, match="not a navigation-frame axis"):
        axis_unit_ned("body_x")


def test_ned_and_geodetic_projections() -> None:
    assert ned_along_axis(3.0, 4.0, -5.0, "up") == 5.0
    assert ned_along_axis(3.0, 4.0, -5.0, "down") == -5.0
    assert ned_along_axis(3.0, 4.0, -5.0, "north", 90.0) == pytest.approx(4.0)
    # one arc-minute of latitude at 45° N is 1852 m (the nautical mile) within 0.5 %
    north, east = geodetic_to_ned_m(45.0 + 1 / 60, 7.0, 45.0, 7.0)
    assert north == pytest.approx(1852.0, rel=5e-3) and east == 0.0
    # the geodesists' series for a degree of latitude: 111132.954 - 559.822 cos 2φ + 1.175 cos 4φ
    phi = math.radians(45.0)
    degree_m = 111132.954 - 559.822 * math.cos(2 * phi) + 1.175 * math.cos(4 * phi)
    assert north == pytest.approx(degree_m / 60, abs=0.01)
    # east: N cos φ dλ; across the antimeridian the short way round
    _, east = geodetic_to_ned_m(0.0, -179.999, 0.0, 179.999)
    assert east == pytest.approx(2 * 0.001 * math.pi / 180 * 6378137.0, rel=1e-9)
    assert line_position_m(45.0, 7.0, 312.5, "up") == 312.5
    assert line_position_m(45.0, 7.0, 312.5, "down") == -312.5
    pos = line_position_m(45.0 + 1 / 60, 7.0, 0.0, "north", (45.0, 7.0), line_bearing_deg=0.0)
    assert pos == pytest.approx(north, rel=1e-12)


def quat_mul(
    p: tuple[float, float, float, float], q: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    """Hamilton product p ⊗ q of (w, x, y, z) quaternions."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def random_angles(seed: int, n: int) -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(seed)
    rows = rng.uniform((-math.pi, -math.pi / 2, -math.pi), (math.pi, math.pi / 2, math.pi), (n, 3))
    return [(float(r), float(p), float(y)) for r, p, y in rows]


@pytest.mark.parametrize("angles", random_angles(20240, 8))
def test_quaternion_from_euler_of_a_multi_axis_rotation_is_the_composed_single_axis_ones(
    angles: tuple[float, float, float],
) -> None:
    roll, pitch, yaw = angles
    half = [a / 2 for a in angles]
    q_x = (math.cos(half[0]), math.sin(half[0]), 0.0, 0.0)
    q_y = (math.cos(half[1]), 0.0, math.sin(half[1]), 0.0)
    q_z = (math.cos(half[2]), 0.0, 0.0, math.sin(half[2]))
    expected = quat_mul(quat_mul(q_z, q_y), q_x)  # yaw, then pitch, then roll (ZYX)
    q = quaternion_from_euler(roll, pitch, yaw)
    np.testing.assert_allclose(q, expected, atol=1e-15)
    # and it is the rotation of the elementary matrices, as dcm_from_euler is
    matrix = rot(2, yaw) @ rot(1, pitch) @ rot(0, roll)
    np.testing.assert_allclose(np.array(dcm_from_quaternion(*q)), matrix, atol=1e-14)
    np.testing.assert_allclose(np.array(dcm_from_euler(*angles)), matrix, atol=1e-14)


@pytest.mark.parametrize(
    "q",
    [
        (math.inf, 0.0, 0.0, 0.0),
        (1.0, -math.inf, 0.0, 0.0),
        (1.0, 0.0, 0.0, math.nan),
        (1e200, 1e200, 0.0, 0.0),  # finite parts, but the norm overflows
    ],
)
def test_an_infinite_or_overflowing_quaternion_is_refused_not_a_nan_rotation(
    q: tuple[float, float, float, float],
) -> None:
    with pytest.raises(ValueError, match="no direction"):
        dcm_from_quaternion(*q)


def test_a_huge_but_finite_quaternion_is_normalised() -> None:
    c_bn = dcm_from_quaternion(3e150, 0.0, 0.0, 3e150)  # yaw 90°, norm near the float limit
    np.testing.assert_allclose(np.array(c_bn), rot(2, math.pi / 2), atol=1e-15)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_kinematic_accel_on_every_axis_matches_the_matrix_form(seed: int) -> None:
    rng = np.random.default_rng(seed)
    (angles,) = random_angles(seed, 1)
    c_bn = dcm_from_euler(*angles)
    matrix = np.array(c_bn)
    f_body = rng.normal(0.0, 5.0, 3) + np.array([0.0, 0.0, -G_MPS2])
    bearing = float(rng.uniform(-180.0, 180.0))
    a_ned = matrix @ f_body + np.array([0.0, 0.0, G_MPS2])
    a_body = matrix.T @ a_ned
    b = math.radians(bearing)
    expected = {
        "up": -a_ned[2],
        "down": a_ned[2],
        "north": math.cos(b) * a_ned[0] + math.sin(b) * a_ned[1],
        "east": -math.sin(b) * a_ned[0] + math.cos(b) * a_ned[1],
        "body_x": a_body[0],
        "body_y": a_body[1],
        "body_z": a_body[2],
    }
    f = (float(f_body[0]), float(f_body[1]), float(f_body[2]))
    for axis in AXES:
        got = kinematic_accel_mps2(f, c_bn, axis, bearing)
        assert got == pytest.approx(expected[axis], abs=1e-12), axis


def test_a_body_axis_has_no_navigation_direction_and_the_error_lists_the_axes() -> None:
    with pytest.raises(ValueError) as err:
        axis_unit_ned("body_y")
    assert "known: up, down, north, east, body_x, body_y, body_z" in str(err.value)


def test_projections_default_to_the_true_axes() -> None:
    assert ned_along_axis(3.0, 4.0, -5.0, "north") == 3.0
    assert ned_along_axis(3.0, 4.0, -5.0, "east") == pytest.approx(4.0, abs=1e-15)
    _, east = geodetic_to_ned_m(45.0, 7.0 + 1 / 60, 45.0, 7.0)
    assert line_position_m(45.0, 7.0 + 1 / 60, 0.0, "east", (45.0, 7.0)) == pytest.approx(
        east, rel=1e-12
    )
    assert line_position_m(45.0, 7.0 + 1 / 60, 0.0, "north", (45.0, 7.0)) == pytest.approx(
        0.0, abs=1e-9
    )


@pytest.mark.parametrize("lat_deg", [0.0, 30.0, 45.0, 60.0])
def test_east_offsets_follow_the_length_of_a_degree_of_longitude(lat_deg: float) -> None:
    # the geodesists' series for a degree of longitude on WGS-84 (independent of N cos φ)
    phi = math.radians(lat_deg)
    degree_m = 111412.84 * math.cos(phi) - 93.5 * math.cos(3 * phi) + 0.118 * math.cos(5 * phi)
    north, east = geodetic_to_ned_m(lat_deg, 10.0 + 1 / 60, lat_deg, 10.0)
    assert east == pytest.approx(degree_m / 60, abs=0.005) and north == 0.0
    # and back: the offset's latitude/longitude are the point's
    lat, lon = geodetic_from_ned_deg(north + 250.0, east, lat_deg, 10.0)
    n2, e2 = geodetic_to_ned_m(lat, lon, lat_deg, 10.0)
    assert (n2, e2) == pytest.approx((north + 250.0, east), abs=1e-6)
    assert lon == pytest.approx(10.0 + 1 / 60, abs=1e-12)


def test_geodetic_from_ned_wraps_across_the_antimeridian() -> None:
    _, east = geodetic_to_ned_m(0.0, -179.999, 0.0, 179.999)
    lat, lon = geodetic_from_ned_deg(0.0, east, 0.0, 179.999)
    assert lat == 0.0 and lon == pytest.approx(-179.999, abs=1e-9)
    lat, lon = geodetic_from_ned_deg(0.0, -east, 0.0, -179.999)
    assert lon == pytest.approx(179.999, abs=1e-9)


def isa_pressure_pa(altitude_m: float) -> float:
    """The standard atmosphere's troposphere from its constants (T0, L, g, M, R*: US 1976)."""
    t0_k, lapse_k_per_m, molar_kg, r_gas = 288.15, 0.0065, 0.0289644, 8.31432
    exponent = G_MPS2 * molar_kg / (r_gas * lapse_k_per_m)
    return 101_325.0 * (1.0 - lapse_k_per_m * altitude_m / t0_k) ** exponent


@pytest.mark.parametrize("altitude_m", [-400.0, 0.0, 1000.0, 5000.0, 10_000.0])
def test_pressure_altitude_inverts_the_standard_atmosphere(altitude_m: float) -> None:
    assert pressure_altitude_m(isa_pressure_pa(altitude_m)) == pytest.approx(altitude_m, abs=0.02)


@pytest.mark.parametrize("pressure_pa", [0.0, -1.0, math.nan, -math.inf])
def test_no_pressure_altitude_without_a_positive_pressure(pressure_pa: float) -> None:
    assert math.isnan(pressure_altitude_m(pressure_pa))


def test_the_line_follows_its_bearing_for_gnss_fixes_and_defaults_to_the_true_axes() -> None:
    assert axis_unit_ned("north") == (1.0, 0.0, 0.0)
    assert axis_unit_ned("east") == pytest.approx((0.0, 1.0, 0.0), abs=1e-15)
    north, east = geodetic_to_ned_m(45.001, 7.002, 45.0, 7.0)
    along = line_position_m(45.001, 7.002, 0.0, "north", (45.0, 7.0), line_bearing_deg=30.0)
    b = math.radians(30.0)
    assert along == pytest.approx(math.cos(b) * north + math.sin(b) * east, rel=1e-12)


def test_any_positive_pressure_has_an_altitude() -> None:
    high = pressure_altitude_m(0.5)  # far above the troposphere: the formula extrapolated
    assert math.isfinite(high) and 39_000.0 < high < 44_330.77  # below the formula's p → 0
