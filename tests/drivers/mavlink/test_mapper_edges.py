"""The mapper at the edge of each check: bounds both sides, what each event says, the status."""

from __future__ import annotations

import math
from typing import Any

import pytest

from navkf.core.samples import AccelSample, PositionFix, VelocityFix
from navkf.drivers.mavlink import dialect
from navkf.drivers.mavlink.mapper import (
    ATTITUDE_STALE_S,
    ATTITUDE_SWITCH_EVENTS,
    MAX_ABS_POSITION_M,
    MAX_SPECIFIC_FORCE_MPS2,
    MavlinkMapper,
)
from navkf.drivers.mavlink.options import MavlinkOptions
from tests.drivers.mavlink.packets import G, Sender, decode

T0 = 1_700_000_000 * 10**9
LAT, LON = 47.3977418, 8.5455939


def mapper(**options: Any) -> MavlinkMapper:
    return MavlinkMapper(MavlinkOptions(**options), "fc")


def at(m: MavlinkMapper, packet: bytes, arrival_ns: int) -> list[Any]:
    return m.map(decode(packet), arrival_ns)


def rejected(m: MavlinkMapper, name: str) -> dict[str, int]:
    return dict(m.stats()["messages"][name].get("rejected", {}))


def test_the_events_say_what_was_picked_in_full() -> None:
    s = Sender()
    m = mapper(aid=["gps", "baro"])
    at(m, s.raw_imu(1_000, (0, 0, -1000)), T0)
    at(m, s.scaled_imu(2, (0, 0, -1000), "2"), T0 + 1)
    at(m, s.gps_raw_int(3_000, LAT, LON, 400.0), T0 + 2)
    at(m, s.highres_imu(4_000, (0.0, 0.0, -G)), T0 + 3)
    assert m.events[:5] == [
        "fc: following MAVLink system 1 (the first sensor stream heard)",
        "fc: accelerometer from RAW_IMU",
        "fc: no attitude heard (ATTITUDE_QUATERNION, ATTITUDE): the accelerometer is taken as "
        "level until one is (a tilt θ puts G·(1 − cos θ) of error on the vertical)",
        "fc: accelerometer from SCALED_IMU2 (better than RAW_IMU)",
        "fc: position aid from GPS_RAW_INT",
    ]
    assert "fc: accelerometer from HIGHRES_IMU (better than SCALED_IMU2)" in m.events


def test_the_start_events_of_a_body_axis_a_fused_kind_and_a_level_attitude() -> None:
    assert mapper(axis="body_x").events == [
        "fc: axis = 'body_x': no position aid along a body axis (MAVLink positions are in the "
        "navigation frame); dead reckoning only"
    ]
    assert mapper(position="LOCAL_POSITION_NED").events == [
        "fc: position aid from LOCAL_POSITION_NED, the autopilot's own fused estimate: fusing it "
        "double-counts the IMU (over-confident estimates); prefer GPS_RAW_INT"
    ]
    assert mapper(attitude="level").events == [
        "fc: attitude = 'level': the accelerometer is taken as level, heading north (a tilt θ "
        "puts G·(1 − cos θ) of error on the vertical)"
    ]


def test_a_vehicle_far_from_the_line_origin_is_told_once() -> None:
    s = Sender()
    m = mapper(axis="north", line_origin=(LAT - 1.0, LON))
    for k in range(2):
        (p,) = at(m, s.gps_raw_int(1_000 + k * 1000, LAT, LON, 400.0), T0 + k)
        assert p.position_m == pytest.approx(111_200.0, rel=2e-3)
    far = [e for e in m.events if "from line_origin" in e]
    assert far == [
        f"fc: the vehicle is 111 km from line_origin [{LAT - 1.0}, {LON}] along the line: "
        "set line_origin near it"
    ]
    near = mapper(axis="north", line_origin=(LAT - 0.5, LON))
    at(near, s.gps_raw_int(1_000, LAT, LON, 400.0), T0)
    assert not any("from line_origin" in e for e in near.events)


def test_specific_force_up_to_the_bound_is_taken_beyond_rejected() -> None:
    m = mapper(accel="HIGHRES_IMU")
    s = Sender()
    edge = MAX_SPECIFIC_FORCE_MPS2 * 0.999_999
    (a,) = at(m, s.highres_imu(1_000, (0.0, 0.0, -edge)), T0)
    assert isinstance(a, AccelSample)
    beyond = MAX_SPECIFIC_FORCE_MPS2 * 1.000_001
    assert at(m, s.highres_imu(2_000, (0.0, 0.0, -beyond)), T0 + 1) == []
    assert at(m, s.highres_imu(3_000, (MAX_SPECIFIC_FORCE_MPS2, 10.0, 0.0)), T0 + 2) == []
    assert rejected(m, "HIGHRES_IMU") == {"absurd_value": 2}


@pytest.mark.parametrize(
    ("norm", "taken"), [(0.9001, True), (1.0999, True), (0.8999, False), (1.1001, False)]
)
def test_a_quaternion_within_ten_percent_of_unit_length_is_taken(norm: float, taken: bool) -> None:
    m = mapper()
    s = Sender()
    at(m, s.attitude_quaternion(1, (norm, 0.0, 0.0, 0.0)), T0)
    counts = m.stats()["messages"]["ATTITUDE_QUATERNION"]
    assert counts.get("used", 0) == (1 if taken else 0)
    assert counts.get("rejected", {}) == ({} if taken else {"bad_quaternion": 1})


def test_an_infinite_quaternion_is_refused_and_counted_not_a_nan_rotation() -> None:
    m = mapper()
    s = Sender()
    at(m, s.attitude_quaternion(1, (math.inf, 0.0, 0.0, 0.0)), T0)
    (a,) = at(m, s.highres_imu(2_000, (0.0, 0.0, -G - 1.0)), T0 + 1)
    assert a.accel_mps2 == pytest.approx(1.0, abs=1e-5)  # still level, not NaN
    assert rejected(m, "ATTITUDE_QUATERNION") == {"non_finite": 1}
    assert m.rejected_by_reason["non_finite"] == 1 and m.counters["rejected"] == 1


@pytest.mark.parametrize(("angle", "taken"), [(2 * math.pi, True), (2 * math.pi + 0.02, False)])
def test_euler_angles_up_to_a_turn_are_taken(angle: float, taken: bool) -> None:
    m = mapper()
    at(m, Sender().attitude(1, 0.0, 0.0, -angle), T0)
    counts = m.stats()["messages"]["ATTITUDE"]
    assert counts.get("used", 0) == (1 if taken else 0)
    assert counts.get("rejected", {}) == ({} if taken else {"absurd_value": 1})


def test_an_attitude_is_stale_only_past_the_limit() -> None:
    m = mapper(accel="SCALED_IMU")
    s = Sender()
    at(m, s.attitude(1_000, 0.0, 0.0, 0.0), T0)
    limit_ms = round(ATTITUDE_STALE_S * 1000)
    at(m, s.scaled_imu(1_000 + limit_ms, (0, 0, -1000)), T0 + limit_ms * 10**6)
    assert m.counters["attitude_stale"] == 0
    at(m, s.scaled_imu(1_001 + limit_ms, (0, 0, -1000)), T0 + (limit_ms + 1) * 10**6)
    assert m.counters["attitude_stale"] == 1


def test_attitude_falls_back_to_euler_after_the_quaternion_goes_quiet_and_says_so() -> None:
    m = mapper()
    s = Sender()
    stale_ns = round(ATTITUDE_STALE_S * 1e9)
    at(m, s.attitude_quaternion(10, (1.0, 0.0, 0.0, 0.0)), T0)
    at(m, s.attitude(11, 0.1, 0.0, 0.0), T0 + stale_ns)  # exactly the limit: still fresh
    assert m.stats()["messages"]["ATTITUDE"] == {"received": 1, "unselected": 1}
    t = T0 + stale_ns + 500_000_000
    at(m, s.attitude(12, 0.1, 0.0, 0.0), t)
    assert m.attitude_kind == "ATTITUDE"
    assert m.events[-1] == "fc: attitude from ATTITUDE (no ATTITUDE_QUATERNION for 1.5 s)"
    at(m, s.attitude_quaternion(13, (1.0, 0.0, 0.0, 0.0)), t + 1)
    assert m.events[-1] == "fc: attitude from ATTITUDE_QUATERNION (heard again)"
    assert m.counters["attitude_switches"] == 2


def test_attitude_switches_beyond_the_event_limit_are_only_counted() -> None:
    m = mapper()
    s = Sender()
    t, ms = T0, 10
    at(m, s.attitude_quaternion(ms, (1.0, 0.0, 0.0, 0.0)), t)
    before = len(m.events)
    for _ in range(ATTITUDE_SWITCH_EVENTS):  # 2 switches a round
        t, ms = t + 2 * 10**9, ms + 2000
        at(m, s.attitude(ms, 0.0, 0.0, 0.0), t)
        at(m, s.attitude_quaternion(ms + 1, (1.0, 0.0, 0.0, 0.0)), t + 1)
    assert m.counters["attitude_switches"] == 2 * ATTITUDE_SWITCH_EVENTS
    said = m.events[before:]
    assert len(said) == ATTITUDE_SWITCH_EVENTS
    assert said[-1].endswith("; further switches are counted in attitude_switches only)")
    assert not any("further" in e for e in said[:-1])


def test_position_bounds_and_sigma_bounds_both_sides() -> None:
    s = Sender()
    m = mapper(position="LOCAL_POSITION_NED", axis="north")
    ok = at(m, s.local_position_ned(1, MAX_ABS_POSITION_M, 0.0, 0.0), T0)
    assert [p.position_m for p in ok] == [MAX_ABS_POSITION_M]
    assert at(m, s.local_position_ned(2, MAX_ABS_POSITION_M * 1.01, 0.0, 0.0), T0 + 1) == []
    assert at(m, s.local_position_ned(3, -MAX_ABS_POSITION_M * 1.01, 0.0, 0.0), T0 + 2) == []
    assert rejected(m, "LOCAL_POSITION_NED") == {"absurd_value": 2}
    g = mapper(position="GPS_INPUT")
    for k, (acc, std) in enumerate([(1e4, 1e4), (1e-6, 1e-3), (2.5, 2.5)]):
        (p,) = at(g, s.gps_input(1_000 + k, LAT, LON, 400.0, v_acc=acc), T0 + k)
        assert isinstance(p, PositionFix) and p.std_m == pytest.approx(std, rel=1e-6)
    assert at(g, s.gps_input(2_000, LAT, LON, 400.0, v_acc=1.1e4), T0 + 9) == []
    assert rejected(g, "GPS_INPUT") == {"inaccurate": 1}


@pytest.mark.parametrize(
    ("lat", "lon", "taken"),
    [(90.0, 0.0, True), (-90.0, 180.0, True), (0.0, -180.0, True), (90.5, 0.0, False),
     (0.0, 180.5, False), (-90.5, 0.0, False), (0.0, -180.5, False)],
)  # fmt: skip
def test_latitude_and_longitude_bounds(lat: float, lon: float, taken: bool) -> None:
    m = mapper(position="GPS_INPUT")
    out = at(m, Sender().gps_input(1_000, lat, lon, 10.0), T0)
    assert len(out) == (1 if taken else 0)
    if not taken:
        assert rejected(m, "GPS_INPUT") == {"absurd_value": 1}


@pytest.mark.parametrize(
    ("axis", "fix", "taken"),
    [("up", 2, False), ("up", 3, True), ("north", 1, False), ("north", 2, True)],
)
def test_a_vertical_aid_needs_a_3d_fix_a_horizontal_one_a_2d_fix(
    axis: str, fix: int, taken: bool
) -> None:
    for kind in ("GPS_RAW_INT", "GPS_INPUT"):
        m = mapper(axis=axis, position=kind, line_origin=(LAT, LON))
        s = Sender()
        packet = (
            s.gps_raw_int(1_000, LAT, LON, 5.0, fix=fix)
            if kind == "GPS_RAW_INT"
            else s.gps_input(1_000, LAT, LON, 5.0, fix=fix)
        )
        assert len(at(m, packet, T0)) == (1 if taken else 0), kind
        if not taken:
            assert rejected(m, kind) == {"no_fix": 1}


def test_a_baro_altitude_beyond_100_km_is_absurd() -> None:
    m = mapper(aid=["gps", "baro"], accel="SCALED_IMU")
    s = Sender()

    def imu(t_us: int, alt_m: float) -> bytes:
        return s.pack(
            dialect.MAVLink_highres_imu_message(
                t_us, 0, 0, -G, 0, 0, 0, 0, 0, 0, 1013.0, 0, alt_m, 20.0, 0x800, 0
            )
        )

    for k, alt in enumerate((99_000.0, -99_000.0)):
        (b,) = at(m, imu(1_000 + k, alt), T0 + k)
        assert isinstance(b, PositionFix) and b.kind == "baro"
        assert b.position_m == pytest.approx(alt)
    assert at(m, imu(3_000, 101_000.0), T0 + 3) == []
    assert at(m, imu(4_000, -101_000.0), T0 + 4) == []
    assert at(m, imu(5_000, math.nan), T0 + 5) == []
    assert rejected(m, "HIGHRES_IMU") == {"absurd_value": 2, "non_finite": 1}


def test_gnss_velocity_bounds_and_its_sigma() -> None:
    m = mapper(aid=["gps_velocity"], position="GPS_INPUT", velocity_std_mps=0.6)
    s = Sender()

    def gps_input(t_us: int, vd_mps: float, speed_accuracy: float) -> bytes:
        return s.pack(
            dialect.MAVLink_gps_input_message(
                t_us, 0, 0, 0, 0, 3, 0, 0, 0.0, 1.0, 1.0, 0, 0, vd_mps, speed_accuracy,
                0, 0, 10, 0,
            )
        )  # fmt: skip

    expected = [(-2.5, 0.0, 2.5, 0.6), (1000.0, -1.0, -1000.0, 0.6), (-1.0, 1e-6, 1.0, 1e-3),
                (0.5, 0.25, -0.5, 0.25)]  # fmt: skip
    for k, (vd, acc, up, std) in enumerate(expected):
        (v,) = at(m, gps_input(1_000 + k, vd, acc), T0 + k)
        assert isinstance(v, VelocityFix)
        assert (v.velocity_mps, v.std_mps) == (pytest.approx(up), pytest.approx(std, rel=1e-6))
    assert at(m, gps_input(2_000, 1000.5, 0.1), T0 + 9) == []  # beyond 1 km/s
    assert at(m, gps_input(2_001, -1000.5, 0.1), T0 + 10) == []
    assert at(m, gps_input(2_002, math.inf, 0.1), T0 + 11) == []
    assert rejected(m, "GPS_INPUT") == {"absurd_value": 2, "non_finite": 1}


def test_odometry_covariance_cases() -> None:
    nan = math.nan
    base = [0.0] * 21
    cases = [
        ([nan, *base[1:]], 0.5, None),  # NaN first: unknown → position_std_m
        (base, 0.5, None),  # all zero: unknown
        ([4.0, *base[1:]], 2.0, None),
        ([-4.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, *base[7:]], None, "bad_covariance"),
        ([1.0, math.inf, *base[2:]], None, "bad_covariance"),
        ([0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, *base[7:]], 0.5, None),  # variance exactly 0
    ]
    s = Sender()
    for k, (cov, std, reason) in enumerate(cases):
        m = mapper(axis="north", position="ODOMETRY", position_std_m=0.5)
        out = at(m, s.odometry(1_000 + k, (1.0, 2.0, 3.0), cov), T0)
        if reason is None:
            (p,) = out
            assert p.std_m == pytest.approx(std), k
        else:
            assert out == [] and rejected(m, "ODOMETRY") == {reason: 1}, k


def test_status_and_rejections_counted_by_the_caller() -> None:
    m = mapper()
    s = Sender()
    at(m, s.highres_imu(1_000, (0.0, 0.0, -G)), T0)
    m.reject("HIGHRES_IMU", "bad_signature")
    m.reject("HEARTBEAT", "unsigned", total=False)
    stats = m.stats()
    assert stats["system_id"] == 1 and stats["accel_message"] == "HIGHRES_IMU"
    assert stats["attitude_message"] == "level (none heard)" and stats["mapped"] == 1
    assert stats["rejected"] == 1
    assert stats["messages"]["HIGHRES_IMU"] == {
        "received": 2,
        "mapped": 1,
        "rejected": {"bad_signature": 1},
    }
    assert stats["messages"]["HEARTBEAT"] == {"received": 1, "rejected": {"unsigned": 1}}
    assert m.rejected_by_reason == {"bad_signature": 1}
    assert mapper(axis="body_x", position="GPS_RAW_INT").stats()["position_message"] is None
