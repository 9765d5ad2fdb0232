"""The message → sample mapping, closed form: known inputs, exact expected values.

Messages are real pymavlink packets (encoded, then decoded as the driver does);
float32 fields carry ~1e-7 relative rounding, hence the tolerances.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from navkf.core.samples import AccelSample, PositionFix, VelocityFix
from navkf.drivers.axis import geodetic_to_ned_m
from navkf.drivers.importer import open_importer
from navkf.drivers.mavlink import dialect
from navkf.drivers.mavlink.mapper import FUSED_GRACE_S, MavlinkMapper
from navkf.drivers.mavlink.options import MavlinkOptions
from tests.drivers.mavlink.packets import G, Sender, decode

T0 = 1_700_000_000 * 10**9  # arrival time of the first message (wall-clock ns)
LAT, LON = 47.3977418, 8.5455939


def mapper(**options: Any) -> MavlinkMapper:
    return MavlinkMapper(MavlinkOptions(**options), "fc")


def feed(m: MavlinkMapper, packets: list[bytes], spacing_ns: int = 10_000_000) -> list[Any]:
    out: list[Any] = []
    for k, packet in enumerate(packets):
        out += m.map(decode(packet), T0 + k * spacing_ns)
    return out


def rejected(m: MavlinkMapper, name: str) -> dict[str, int]:
    return dict(m.stats()["messages"][name].get("rejected", {}))


# -- accelerometers -------------------------------------------------------------------------
@pytest.mark.parametrize("a", [-3.0, 0.0, 0.5, 12.25])
def test_highres_imu_level_up_is_the_kinematic_acceleration(a: float) -> None:
    s = Sender()
    m = mapper()
    out = feed(m, [s.highres_imu(1_000_000 + k * 10_000, (0.0, 0.0, -G - a)) for k in range(3)])
    assert [type(x) for x in out] == [AccelSample] * 3
    assert [x.accel_mps2 for x in out] == pytest.approx([a] * 3, abs=2e-6)
    # sensor spacing (10 ms) kept, anchored at the first arrival
    assert [x.stamp_ns for x in out] == [T0, T0 + 10_000_000, T0 + 20_000_000]
    assert {x.source for x in out} == {"fc"}


def test_down_axis_flips_the_sign_and_body_x_reads_the_body_axis() -> None:
    s = Sender()
    down = feed(mapper(axis="down"), [s.highres_imu(1_000, (0.0, 0.0, -G - 2.0))])
    assert down[0].accel_mps2 == pytest.approx(-2.0, abs=2e-6)
    body = feed(mapper(axis="body_x"), [s.highres_imu(1_000, (1.5, 0.0, -G))])
    assert body[0].accel_mps2 == pytest.approx(1.5, abs=2e-6)


def test_scaled_imu_is_milli_g_and_raw_imu_takes_the_configured_scale() -> None:
    s = Sender()
    scaled = feed(mapper(), [s.scaled_imu(1000, (0, 0, -1100))])  # -1.1 g: 0.1 g up
    assert scaled[0].accel_mps2 == pytest.approx(0.1 * G, abs=1e-9)
    raw = feed(mapper(), [s.raw_imu(1_000_000, (0, 0, -1100))])  # default = mG, like SCALED_IMU
    assert raw[0].accel_mps2 == pytest.approx(0.1 * G, abs=1e-9)
    # an MPU-6000 at ±8 g: 4096 LSB/g
    scale = G / 4096
    raw4096 = feed(
        mapper(accel_scale_mps2_per_lsb=scale), [s.raw_imu(1_000_000, (0, 0, -4096 - 409))]
    )
    assert raw4096[0].accel_mps2 == pytest.approx(409 * scale, abs=1e-9)


def test_auto_accel_maps_the_best_kind_only_and_a_better_one_takes_over() -> None:
    s = Sender()
    m = mapper()
    out = feed(
        m,
        [
            s.raw_imu(1_000_000, (0, 0, -1000)),  # first heard: mapped
            s.scaled_imu(1010, (0, 0, -1000), "2"),  # better: takes over
            s.raw_imu(1_020_000, (0, 0, -1000)),  # now worse: unselected
            s.scaled_imu(1030, (0, 0, -1000), "2"),
        ],
    )
    assert len(out) == 3
    stats = m.stats()
    assert stats["accel_message"] == "SCALED_IMU2"
    assert stats["messages"]["RAW_IMU"] == {"received": 2, "mapped": 1, "unselected": 1}
    assert stats["messages"]["SCALED_IMU2"] == {"received": 2, "mapped": 2}
    assert any("SCALED_IMU2 (better than RAW_IMU)" in e for e in m.events)


def test_explicit_accel_kind_ignores_the_others() -> None:
    s = Sender()
    m = mapper(accel="RAW_IMU")
    out = feed(m, [s.highres_imu(1_000, (0, 0, -G)), s.raw_imu(2_000, (0, 0, -1000))])
    assert len(out) == 1
    assert m.stats()["messages"]["HIGHRES_IMU"] == {"received": 1, "unselected": 1}


def test_highres_imu_without_new_accelerometer_bits_and_other_instances_are_skipped() -> None:
    s = Sender()
    m = mapper()
    out = feed(
        m,
        [
            s.highres_imu(1_000, (0, 0, -G), fields=0b111000),  # gyro only
            s.highres_imu(2_000, (0, 0, -G), imu=1),
            s.highres_imu(3_000, (0, 0, -G), fields=0),  # 0: not filled in, taken as all
        ],
    )
    assert len(out) == 1
    assert m.stats()["messages"]["HIGHRES_IMU"]["unselected"] == 2


# -- attitude -------------------------------------------------------------------------------
def quaternion_roll(theta: float) -> tuple[float, float, float, float]:
    return (math.cos(theta / 2), math.sin(theta / 2), 0.0, 0.0)


@pytest.mark.parametrize("theta_deg", [10.0, 30.0, 60.0])
def test_quaternion_attitude_projects_a_tilted_accelerometer(theta_deg: float) -> None:
    """Rolled by θ: the rotated specific force gives a exactly; level gives (G+a)cos θ - G."""
    theta = math.radians(theta_deg)
    a = 1.25  # and a vertical acceleration: f_b = R_bnᵀ (0, 0, -(G + a))
    f = (0.0, -(G + a) * math.sin(theta), -(G + a) * math.cos(theta))
    s = Sender()
    m = mapper()
    out = feed(m, [s.attitude_quaternion(1, quaternion_roll(theta)), s.highres_imu(2_000, f)])
    assert out[0].accel_mps2 == pytest.approx(a, abs=5e-6)
    assert m.attitude_kind == "ATTITUDE_QUATERNION"
    level = feed(
        mapper(attitude="level"),
        [s.attitude_quaternion(1, quaternion_roll(theta)), s.highres_imu(2_000, f)],
    )
    assert level[0].accel_mps2 == pytest.approx((G + a) * math.cos(theta) - G, abs=5e-6)


def test_euler_attitude_is_used_until_a_quaternion_is_heard() -> None:
    theta = math.radians(20.0)
    f = (G * math.sin(theta), 0.0, -G * math.cos(theta))  # pitched up θ, at rest
    s = Sender()
    m = mapper()
    out = feed(
        m,
        [
            s.attitude(1, 0.0, theta, 0.7),
            s.highres_imu(2_000, f),
            s.attitude_quaternion(3, (1.0, 0.0, 0.0, 0.0)),  # level from now on
            s.attitude(4, 0.0, theta, 0.7),  # ignored: the quaternion wins
            s.highres_imu(5_000, f),
        ],
    )
    assert out[0].accel_mps2 == pytest.approx(0.0, abs=5e-6)
    assert out[1].accel_mps2 == pytest.approx(G * math.cos(theta) - G, abs=5e-6)
    assert m.stats()["messages"]["ATTITUDE"] == {"received": 2, "used": 1, "unselected": 1}


def test_level_assumption_is_one_event_and_attitude_level_says_so_at_start() -> None:
    s = Sender()
    m = mapper()
    feed(m, [s.highres_imu(k * 10_000 + 1, (0, 0, -G)) for k in range(5)])
    assert sum("taken as level" in e for e in m.events) == 1
    assert any("taken as level" in e for e in mapper(attitude="level").events)


def test_bad_quaternions_and_angles_are_rejected_and_the_last_good_attitude_kept() -> None:
    theta = math.radians(30.0)
    s = Sender()
    m = mapper()
    f = (0.0, -G * math.sin(theta), -G * math.cos(theta))
    out = feed(
        m,
        [
            s.attitude_quaternion(1, quaternion_roll(theta)),
            s.attitude_quaternion(2, (float("nan"), 0.0, 0.0, 0.0)),
            s.attitude_quaternion(3, (3.0, 0.0, 0.0, 0.0)),  # |q| = 3
            s.attitude_quaternion(4, (0.0, 0.0, 0.0, 0.0)),
            s.highres_imu(5_000, f),
        ],
    )
    assert out[0].accel_mps2 == pytest.approx(0.0, abs=5e-6)
    assert rejected(m, "ATTITUDE_QUATERNION") == {"non_finite": 1, "bad_quaternion": 2}


# -- positions ------------------------------------------------------------------------------
def test_gps_raw_int_altitude_mm_to_m_and_v_acc_as_sigma() -> None:
    s = Sender()
    m = mapper()
    out = feed(
        m,
        [
            s.gps_raw_int(1_000_000, LAT, LON, 488.123, v_acc_mm=1500, h_acc_mm=700),
            s.gps_raw_int(1_200_000, LAT, LON, 489.0, v_acc_mm=0),  # unknown: position_std_m
        ],
    )
    assert out == [
        PositionFix(T0, pytest.approx(488.123, abs=1e-9), pytest.approx(1.5), "fc"),
        PositionFix(T0 + 200_000_000, pytest.approx(489.0, abs=1e-9), pytest.approx(2.5), "fc"),
    ]
    assert out[0].std_m == pytest.approx(1.5)  # the PositionFix comparison above, explicitly
    assert out[1].std_m == 2.5


def test_gps_down_axis_and_fix_type() -> None:
    s = Sender()
    m = mapper(axis="down", position_std_m=4.0)
    out = feed(m, [s.gps_raw_int(1, LAT, LON, 100.0, fix=2), s.gps_raw_int(2, LAT, LON, 100.0)])
    assert [(p.position_m, p.std_m) for p in out] == [(pytest.approx(-100.0), 4.0)]
    assert rejected(m, "GPS_RAW_INT") == {"no_fix": 1}  # a 2-D fix has no altitude


@pytest.mark.parametrize(("axis", "bearing"), [("north", 0.0), ("east", 0.0), ("north", 30.0)])
def test_gps_horizontal_is_projected_on_the_line_with_h_acc(axis: str, bearing: float) -> None:
    origin = (LAT - 0.001, LON - 0.002)
    north, east = geodetic_to_ned_m(LAT, LON, *origin)
    b = math.radians(bearing + (90.0 if axis == "east" else 0.0))
    expected = north * math.cos(b) + east * math.sin(b)
    s = Sender()
    m = mapper(axis=axis, line_origin=list(origin), line_bearing_deg=bearing)
    (fix,) = feed(m, [s.gps_raw_int(1, LAT, LON, 500.0, fix=2, h_acc_mm=900, v_acc_mm=3000)])
    assert fix.position_m == pytest.approx(expected, abs=0.02)  # lat/lon rounded to 1e-7 deg
    assert 100.0 < abs(north) < 120.0 and 140.0 < abs(east) < 160.0  # the check has teeth
    assert fix.std_m == pytest.approx(0.9)


@pytest.mark.parametrize(("axis", "expected"), [("up", 7.5), ("down", -7.5)])
def test_local_position_ned_z_sign(axis: str, expected: float) -> None:
    s = Sender()
    m = mapper(axis=axis, position="LOCAL_POSITION_NED")
    (fix,) = feed(m, [s.local_position_ned(100, 3.0, 4.0, -7.5)])  # 7.5 m above the origin
    assert fix.position_m == pytest.approx(expected)
    assert fix.std_m == 2.5
    assert any("LOCAL_POSITION_NED" in e and "double-counts" in e for e in m.events)


def test_local_position_ned_north_east_and_bearing() -> None:
    s = Sender()
    (east,) = feed(
        mapper(axis="east", position="LOCAL_POSITION_NED"),
        [s.local_position_ned(1, 3.0, 4.0, -1.0)],
    )
    assert east.position_m == pytest.approx(4.0)
    line = mapper(
        axis="north", position="LOCAL_POSITION_NED", line_bearing_deg=math.degrees(math.atan2(4, 3))
    )
    (along,) = feed(line, [s.local_position_ned(1, 3.0, 4.0, -1.0)])
    assert along.position_m == pytest.approx(5.0)


def test_odometry_sigma_from_its_covariance_and_frames() -> None:
    cov = [0.0] * 21
    cov[0], cov[1], cov[6], cov[11] = 4.0, 1.0, 9.0, 0.25  # σx 2, σy 3, ρxy, σz 0.5
    s = Sender()
    (up,) = feed(mapper(position="ODOMETRY"), [s.odometry(1_000, (1.0, 2.0, -3.0), cov)])
    assert (up.position_m, up.std_m) == (pytest.approx(3.0), pytest.approx(0.5))
    (flu,) = feed(mapper(position="ODOMETRY"), [s.odometry(1_000, (1.0, 2.0, 3.0), cov, frame=21)])
    assert flu.position_m == pytest.approx(3.0)  # FLU: z is up already
    # a 45° line: var = ½(σx² + 2 cov_xy + σy²) = ½(4 + 2 + 9)
    line = mapper(position="ODOMETRY", axis="north", line_bearing_deg=45.0)
    (d,) = feed(line, [s.odometry(1_000, (1.0, 2.0, 3.0), cov)])
    assert d.position_m == pytest.approx(3 / math.sqrt(2))
    assert d.std_m == pytest.approx(math.sqrt(7.5))
    unknown = [float("nan")] + [0.0] * 20
    (u,) = feed(
        mapper(position="ODOMETRY", position_std_m=0.3), [s.odometry(1_000, (0, 0, -1.0), unknown)]
    )
    assert u.std_m == 0.3
    frd = mapper(position="ODOMETRY", axis="north")
    assert feed(frd, [s.odometry(1_000, (1.0, 2.0, 3.0), cov, frame=20)]) == []
    assert rejected(frd, "ODOMETRY") == {"unsupported_frame": 1}


def test_vision_and_gps_input() -> None:
    cov = [0.0] * 21
    cov[11] = 0.01
    s = Sender()
    (v,) = feed(
        mapper(position="VISION_POSITION_ESTIMATE"),
        [s.vision_position_estimate(1_000, (0, 0, -2.0), cov)],
    )
    assert (v.position_m, v.std_m) == (pytest.approx(2.0), pytest.approx(0.1))
    m = mapper(position="GPS_INPUT")
    out = feed(
        m,
        [
            s.gps_input(1_000, LAT, LON, 321.5, v_acc=0.8),
            s.gps_input(2_000, LAT, LON, 321.5, v_acc=0.8, ignore=128),  # accuracy ignored
            s.gps_input(3_000, LAT, LON, 321.5, ignore=1),  # altitude ignored
        ],
    )
    assert [(p.position_m, p.std_m) for p in out] == [
        (pytest.approx(321.5), pytest.approx(0.8)),
        (pytest.approx(321.5), 2.5),
    ]
    assert rejected(m, "GPS_INPUT") == {"no_fix": 1}


def test_auto_position_prefers_raw_and_takes_a_fused_estimate_only_after_the_grace() -> None:
    s = Sender()
    m = mapper()
    grace_ns = round(FUSED_GRACE_S * 1e9)
    a = m.map(decode(s.local_position_ned(1, 0, 0, -5.0)), T0)
    b = m.map(decode(s.local_position_ned(2, 0, 0, -5.0)), T0 + grace_ns - 1)
    assert a == [] and b == []
    c = m.map(decode(s.local_position_ned(2000 + 10, 0, 0, -5.0)), T0 + grace_ns + 10_000_000)
    assert [p.position_m for p in c] == [pytest.approx(5.0)]
    assert any("double-counts" in e for e in m.events)
    d = m.map(decode(s.gps_raw_int(2_100_000, LAT, LON, 50.0)), T0 + grace_ns + 100_000_000)
    e = m.map(decode(s.local_position_ned(2200, 0, 0, -5.0)), T0 + grace_ns + 200_000_000)
    assert [p.position_m for p in d] == [pytest.approx(50.0)] and e == []
    assert m.position_kind == "GPS_RAW_INT"
    m2 = mapper()  # a raw position heard first: fused ones never mapped
    m2.map(decode(s.gps_raw_int(1, LAT, LON, 50.0)), T0)
    late = m2.map(decode(s.global_position_int(10_000, LAT, LON, 50.0)), T0 + 10 * grace_ns)
    assert late == [] and not any("double-counts" in e for e in m2.events)


def test_body_axis_has_no_position_aid() -> None:
    s = Sender()
    m = mapper(axis="body_y")
    assert feed(m, [s.gps_raw_int(1, LAT, LON, 5.0)]) == []
    assert any("no position aid along a body axis" in e for e in m.events)


# -- systems, bad values, time -------------------------------------------------------------
def test_follows_the_first_sensor_stream_never_a_heartbeat_and_rejects_other_systems() -> None:
    gcs = Sender(system=255, component=190)
    ap, other = Sender(system=7), Sender(system=8)
    m = mapper()
    out = feed(
        m,
        [
            gcs.heartbeat(autopilot=8),  # MAV_AUTOPILOT_INVALID: a ground station
            other.heartbeat(),  # an autopilot's heartbeat selects nothing either
            ap.highres_imu(1_000, (0, 0, -G)),
            other.highres_imu(1_000, (0, 0, -G)),
        ],
    )
    assert m.system_id == 7 and len(out) == 1
    assert rejected(m, "HIGHRES_IMU") == {"other_system": 1}
    assert m.events[0] == "fc: following MAVLink system 7 (the first sensor stream heard)"
    assert not any("now following" in e for e in m.events)
    fixed = mapper(system_id=8)
    assert (
        len(feed(fixed, [ap.highres_imu(1_000, (0, 0, -G)), other.highres_imu(1_000, (0, 0, -G))]))
        == 1
    )


def test_a_denser_sensor_stream_takes_over_from_a_few_forged_packets_with_an_event() -> None:
    forger, vehicle = Sender(system=99), Sender(system=1)
    m = mapper()
    packets = [forger.highres_imu(1_000 * k, (0, 0, -G)) for k in range(1, 4)]
    packets += [vehicle.highres_imu(10_000 * k, (0, 0, -G)) for k in range(1, 151)]
    out = feed(m, packets)  # 10 ms apart: the first window ends after 100 packets
    assert m.system_id == 1 and m.stats()["vehicle_switches"] == 1
    assert m.events[-1].startswith(
        "fc: now following MAVLink system 1 instead of 99: 97 sensor messages in 1 s against 3"
    )
    # the forger's 3 mapped; the vehicle's 97 of the first window are other_system, the rest mapped
    assert len(out) == 3 + (150 - 97)
    assert rejected(m, "HIGHRES_IMU") == {"other_system": 97}


def test_a_stream_of_fewer_than_twice_as_many_does_not_take_over() -> None:
    a, b = Sender(system=1), Sender(system=2)
    m = mapper()
    packets: list[bytes] = []
    for k in range(1, 301):  # 3 s: b sends 1.5 times a's rate
        packets.append(a.highres_imu(10_000 * k, (0, 0, -G)))
        if k % 2:
            packets.append(b.highres_imu(10_000 * k, (0, 0, -G)))
        packets.append(b.highres_imu(10_000 * k + 5_000, (0, 0, -G)))
    feed(m, packets, spacing_ns=4_000_000)
    assert m.system_id == 1 and m.stats()["vehicle_switches"] == 0


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 1e30])
def test_absurd_accelerometer_and_position_values_are_rejected(bad: float) -> None:
    s = Sender()
    m = mapper(position="LOCAL_POSITION_NED")
    out = feed(
        m,
        [
            s.highres_imu(1_000, (0.0, bad, -G)),
            s.local_position_ned(2, 0.0, 0.0, bad),
            s.highres_imu(3_000, (0.0, 0.0, -G)),
        ],
    )
    assert len(out) == 1 and out[0].accel_mps2 == pytest.approx(0.0, abs=1e-6)
    reason = "absurd_value" if math.isfinite(bad) else "non_finite"
    assert rejected(m, "HIGHRES_IMU") == {reason: 1}
    assert rejected(m, "LOCAL_POSITION_NED") == {reason: 1}
    assert m.rejected_by_reason[reason] == 2


def test_time_going_backwards_within_a_type_is_rejected() -> None:
    s = Sender()
    m = mapper()
    out = feed(
        m,
        [s.highres_imu(t, (0, 0, -G)) for t in (10_000, 20_000, 15_000, 20_000, 30_000)],
    )
    assert [x.stamp_ns - T0 for x in out] == [0, 10_000_000, 20_000_000]
    # 15 000 went back; the second 20 000 is the last stamp again: a repeat, counted apart
    assert rejected(m, "HIGHRES_IMU") == {"time_backwards": 1, "time_repeated": 1}


def test_a_repeated_time_boot_ms_is_a_repeat_not_time_going_back() -> None:
    s = Sender()
    m = mapper()
    out = feed(
        m,
        [s.scaled_imu(t, (0, 0, -1000)) for t in (1000, 1010, 1010, 1010, 1020, 1015)],
    )
    assert [x.stamp_ns - T0 for x in out] == [0, 10_000_000, 20_000_000]
    assert rejected(m, "SCALED_IMU") == {"time_repeated": 2, "time_backwards": 1}
    assert m.rejected_by_reason == {"time_repeated": 2, "time_backwards": 1}


def test_one_component_per_role_a_second_imu_is_not_mixed_in() -> None:
    autopilot, companion = Sender(component=1), Sender(component=197)
    m = mapper()
    out = feed(
        m,
        [
            autopilot.highres_imu(1_000, (0.0, 0.0, -G - 1.0)),
            companion.highres_imu(5_000_000_000, (0.0, 0.0, -G + 3.0)),  # its own clock
            autopilot.highres_imu(11_000, (0.0, 0.0, -G - 1.0)),
        ],
    )
    assert [x.accel_mps2 for x in out] == pytest.approx([1.0, 1.0], abs=2e-6)
    assert m.stats()["messages"]["HIGHRES_IMU"]["unselected"] == 1


def test_a_better_accelerometer_taking_over_never_steps_back_in_time() -> None:
    s = Sender()
    m = mapper()
    # RAW_IMU at 1.000234 s, then SCALED_IMU2 of the same instant at 1.000 s (ms resolution)
    out = feed(m, [s.raw_imu(1_000_234, (0, 0, -1000)), s.scaled_imu(1000, (0, 0, -1000), "2"),
                   s.scaled_imu(1010, (0, 0, -1000), "2")])  # fmt: skip
    stamps = [x.stamp_ns for x in out]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps) == 2
    assert rejected(m, "SCALED_IMU2") == {"time_backwards": 1}


# -- the aid option: baro and GNSS vertical velocity (issue 19) -----------------------------
def _pack(msg: Any) -> bytes:
    return Sender().pack(msg)


def test_default_aid_is_the_position_alone_as_before() -> None:
    s = Sender()
    out = feed(
        mapper(),
        [
            s.highres_imu(1_000, (0.0, 0.0, -G)),  # fields 0b111111: no pressure_alt bit
            _pack(dialect.MAVLink_scaled_pressure_message(2, 1013.25, 0.0, 2000)),
            s.gps_input(3_000, LAT, LON, 321.5, v_acc=0.8),
        ],
    )
    assert [type(x).__name__ for x in out] == ["AccelSample", "PositionFix"]
    assert out[1].kind == "gps"


def test_gps_input_and_hil_gps_vd_are_the_up_velocity() -> None:
    vel = dialect.MAVLink_gps_input_message(
        3_000_000,
        0,
        0,
        0,
        0,
        3,
        round(LAT * 1e7),
        round(LON * 1e7),
        321.5,
        1.0,
        1.0,
        0.5,
        -0.25,
        1.75,
        0.4,
        0.0,
        0.8,
        10,
        0,
    )  # fmt: skip  vd = +1.75 m/s: descending; speed_accuracy 0.4 m/s
    no_acc = dialect.MAVLink_gps_input_message(
        4_000_000, 0, dialect.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY, 0, 0, 3,
        round(LAT * 1e7), round(LON * 1e7), 321.5, 1.0, 1.0, 0.0, 0.0, -2.0, 0.4, 0.0, 0.8, 10, 0,
    )  # fmt: skip
    no_vert = dialect.MAVLink_gps_input_message(
        5_000_000, 0, dialect.GPS_INPUT_IGNORE_FLAG_VEL_VERT, 0, 0, 3,
        round(LAT * 1e7), round(LON * 1e7), 321.5, 1.0, 1.0, 0.0, 0.0, 9.0, 0.4, 0.0, 0.8, 10, 0,
    )  # fmt: skip
    hil = dialect.MAVLink_hil_gps_message(
        6_000_000, 3, round(LAT * 1e7), round(LON * 1e7), 321_500, 100, 100, 0, 0, 0, -150, 0, 10
    )  # vd = -150 cm/s: climbing
    m = mapper(position="GPS_INPUT", aid=["gps", "gps_velocity"], velocity_std_mps=0.6)
    out = feed(m, [_pack(x) for x in (vel, no_acc, no_vert, hil)])
    velocities = [(x.velocity_mps, x.std_mps) for x in out if type(x) is VelocityFix]
    assert velocities == [
        (pytest.approx(-1.75), pytest.approx(0.4)),
        (pytest.approx(2.0), 0.6),  # accuracy flagged as ignored: velocity_std_mps
        (pytest.approx(1.5), 0.6),  # HIL_GPS has no accuracy
    ]
    assert sum(type(x) is PositionFix for x in out) == 3  # the position goes on as before
    down = mapper(position="GPS_INPUT", aid="gps_velocity", axis="down")
    (only,) = feed(down, [_pack(vel)])
    assert type(only) is VelocityFix and only.velocity_mps == pytest.approx(1.75)


def test_baro_from_scaled_pressure_and_highres_imu_pressure_alt() -> None:
    m = mapper(aid=["gps", "baro"], baro_std_m=1.5)
    # ISA: 898.746 hPa is 1000 m; 1013.25 hPa is 0 m
    out = feed(
        m,
        [_pack(dialect.MAVLink_scaled_pressure_message(t, p, 0.0, 2000))
         for t, p in ((10, 898.746), (20, 1013.25))],
    )  # fmt: skip
    assert [(x.position_m, x.std_m, x.kind) for x in out] == [
        (pytest.approx(1000.0, abs=1.0), 1.5, "baro"),
        (pytest.approx(0.0, abs=0.1), 1.5, "baro"),
    ]
    imu = dialect.MAVLink_highres_imu_message(
        30_000, 0.0, 0.0, -G, 0, 0, 0, 0, 0, 0, 1013.0, 0, 123.5, 20.0, 0b111 | 0x800, 0
    )
    m = mapper(aid="baro")
    accel, baro = feed(m, [_pack(imu)])
    assert type(accel) is AccelSample and (baro.position_m, baro.kind) == (123.5, "baro")
    assert any("baro aid from HIGHRES_IMU" in e for e in m.events)
    # SCALED_PRESSURE after HIGHRES_IMU: one baro kind is used, the other unselected
    assert feed(m, [_pack(dialect.MAVLink_scaled_pressure_message(40, 900.0, 0.0, 2000))]) == []
    with pytest.raises(ValueError, match="aid 'baro' measures the vertical"):
        MavlinkOptions(aid="baro", axis="north")


def test_a_real_tlogs_baro_follows_its_gnss_altitude(shared_data: Path) -> None:
    """ArduPlane SITL (uavlogviewer_vtol.tlog): SCALED_PRESSURE against GPS_RAW_INT."""
    imp = open_importer(shared_data / "uavlogviewer_vtol.tlog", {"aid": ["gps", "baro"]})
    items = [x for _, x in imp.records() if type(x) is PositionFix]
    gps = [x for x in items if x.kind == "gps"]
    baro = [x for x in items if x.kind == "baro"]
    assert 780 <= len(gps) <= 815 and 775 <= len(baro) <= 810
    t_gps = np.asarray([x.stamp_ns for x in gps]) * 1e-9
    p_gps = np.asarray([x.position_m for x in gps])
    t_baro = np.asarray([x.stamp_ns for x in baro]) * 1e-9
    residual = np.asarray([x.position_m for x in baro]) - np.interp(t_baro, t_gps, p_gps)
    residual -= residual.mean()
    assert float(np.ptp(p_gps)) > 20.0  # it flies: the check is not one of two constants
    assert float(np.sqrt(np.mean(residual**2))) < 3.0


def test_on_a_signed_link_only_a_signed_packet_selects_the_vehicle() -> None:
    forger, vehicle = Sender(system=99), Sender(system=1)
    m = mapper(signing_key="key.bin")  # the driver checks signatures; here: signed or not
    out: list[Any] = []
    for k in range(50):  # unsigned packets the link let through (allow_unsigned) select nothing
        out += m.map(decode(forger.highres_imu(1_000 * (k + 1), (0, 0, -G))), T0 + k * 1000)
    assert m.system_id is None and out == []
    out += m.map(decode(vehicle.highres_imu(60_000, (0, 0, -G))), T0 + 60_000, signed=True)
    assert m.system_id == 1 and len(out) == 1
    assert m.events[0] == "fc: following MAVLink system 1 (the first signed sensor stream heard)"
