"""The position, velocity and baro aids of the mapper: exact values, both sides of each bound.

Each message is a real pymavlink packet (built with the dialect's own message classes,
encoded and decoded as the driver does); each expected value is computed here in closed
form (or with the projection :func:`geodetic_to_ned_m` the other mapper tests use), never
read back from the mapper.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest

from navkf.core.samples import AccelSample, PositionFix, VelocityFix
from navkf.drivers.axis import geodetic_to_ned_m
from navkf.drivers.mavlink import dialect
from navkf.drivers.mavlink.mapper import FUSED_GRACE_S, MavlinkMapper
from navkf.drivers.mavlink.timeline import EPOCH_MIN_US
from tests.drivers.mavlink.packets import G, Sender, decode
from tests.drivers.mavlink.test_mapper import LAT, LON, T0, mapper, rejected

GRACE_NS = round(FUSED_GRACE_S * 1e9)
MS = 1_000_000  # ns
LAT_E7, LON_E7 = round(LAT * 1e7), round(LON * 1e7)
NAN, INF = math.nan, math.inf


def at(m: MavlinkMapper, packet: bytes, arrival_ns: int) -> list[Any]:
    return m.map(decode(packet), arrival_ns)


def counts(m: MavlinkMapper, name: str) -> dict[str, Any]:
    return dict(m.stats()["messages"][name])


# -- packets with every field the aids read ----------------------------------------------------
def global_position_int(
    t_ms: int, lat_e7: int = LAT_E7, lon_e7: int = LON_E7, alt_mm: int = 400_000,
    relative_alt_mm: int = 0, *, comp: int = 1,
) -> bytes:  # fmt: skip
    return Sender(component=comp).pack(
        dialect.MAVLink_global_position_int_message(
            t_ms, lat_e7, lon_e7, alt_mm, relative_alt_mm, 0, 0, 0, 0
        )
    )


def gps_raw_int(t_us: int, *, comp: int = 1, **kw: Any) -> bytes:
    return Sender(component=comp).gps_raw_int(t_us, LAT, LON, kw.pop("alt_m", 400.0), **kw)


def gps_input(
    t_us: int, *, lat_e7: int = LAT_E7, lon_e7: int = LON_E7, alt_m: float = 400.0,
    vd: float = 0.0, speed_acc: float = 0.0, h_acc: float = 0.0, v_acc: float = 0.0,
    ignore: int = 0, fix: int = 3, comp: int = 1,
) -> bytes:  # fmt: skip
    return Sender(component=comp).pack(
        dialect.MAVLink_gps_input_message(
            t_us, 0, ignore, 0, 0, fix, lat_e7, lon_e7, alt_m, 1.0, 1.0, 0.0, 0.0, vd,
            speed_acc, h_acc, v_acc, 10, 0,
        )
    )  # fmt: skip


def hil_gps(t_us: int, vd_cm_s: int = 0, fix: int = 3, *, comp: int = 1) -> bytes:
    return Sender(component=comp).pack(
        dialect.MAVLink_hil_gps_message(
            t_us, fix, LAT_E7, LON_E7, 400_000, 100, 100, 0, 0, 0, vd_cm_s, 0, 10
        )
    )


def scaled_pressure(t_ms: int, hpa: float = 1013.25, *, comp: int = 1) -> bytes:
    return Sender(component=comp).pack(
        dialect.MAVLink_scaled_pressure_message(t_ms, hpa, 0.0, 2000)
    )


def highres_baro(t_us: int, pressure_alt_m: float) -> bytes:
    """A HIGHRES_IMU at rest, level, with a new accelerometer reading and a pressure altitude."""
    return Sender().pack(
        dialect.MAVLink_highres_imu_message(
            t_us, 0.0, 0.0, -G, 0, 0, 0, 0, 0, 0, 1013.0, 0, pressure_alt_m, 20.0,
            0b111 | 0x800, 0,
        )
    )  # fmt: skip


def cov_z(var_z: float = 0.25) -> list[float]:
    cov = [0.0] * 21
    cov[11] = var_z
    return cov


def odometry(
    t_us: int, xyz: tuple[float, float, float] = (1.0, 2.0, -3.0), cov: list[float] | None = None,
    frame: int = dialect.MAV_FRAME_LOCAL_NED, *, comp: int = 1,
) -> bytes:  # fmt: skip
    return Sender(component=comp).odometry(t_us, xyz, cov_z() if cov is None else cov, frame)


def vision(
    t_us: int, xyz: tuple[float, float, float] = (1.0, 2.0, -3.0), cov: list[float] | None = None,
    *, comp: int = 1,
) -> bytes:  # fmt: skip
    return Sender(component=comp).vision_position_estimate(
        t_us, xyz, cov_z() if cov is None else cov
    )


def local_ned(t_ms: int, z: float = -3.0, *, comp: int = 1) -> bytes:
    return Sender(component=comp).local_position_ned(t_ms, 1.0, 2.0, z)


# -- GLOBAL_POSITION_INT ----------------------------------------------------------------------
@pytest.mark.parametrize(("axis", "sign"), [("up", 1.0), ("down", -1.0)])
def test_global_position_int_altitude_is_alt_in_mm_not_relative_alt(axis: str, sign: float) -> None:
    m = mapper(axis=axis, position="GLOBAL_POSITION_INT", position_std_m=1.75)
    (fix,) = at(m, global_position_int(1_500, alt_mm=488_123, relative_alt_mm=12_000), T0)
    assert isinstance(fix, PositionFix)
    assert fix.position_m == pytest.approx(sign * 488.123, abs=1e-9)
    assert (fix.std_m, fix.stamp_ns, fix.source, fix.kind) == (1.75, T0, "fc", "gps")
    assert counts(m, "GLOBAL_POSITION_INT") == {"received": 1, "mapped": 1}


@pytest.mark.parametrize(
    ("axis", "lat_e7", "lon_e7", "taken"),
    [("north", 0, 0, False), ("east", 0, 0, False), ("north", 1, 0, True), ("north", 0, 1, True),
     ("east", 0, 1, True), ("north", LAT_E7, 0, True), ("north", 0, LON_E7, True),
     ("up", 0, 0, True), ("up", 0, LON_E7, True), ("down", LAT_E7, 0, True)],
)  # fmt: skip
def test_global_position_int_at_0_0_is_no_fix_only_off_the_vertical(
    axis: str, lat_e7: int, lon_e7: int, taken: bool
) -> None:
    """0°, 0° is what autopilots send before they have a position: no horizontal fix, but its
    altitude is still one (and any other point, however near 0°, 0°, is a position)."""
    m = mapper(axis=axis, position="GLOBAL_POSITION_INT")
    out = at(m, global_position_int(1_000, lat_e7, lon_e7, 250_500), T0)
    if not taken:
        assert out == [] and rejected(m, "GLOBAL_POSITION_INT") == {"no_fix": 1}
        assert m.rejected_by_reason == {"no_fix": 1} and m.counters["rejected"] == 1
        return
    north, east = geodetic_to_ned_m(lat_e7 * 1e-7, lon_e7 * 1e-7, 0.0, 0.0)
    expected = {"up": 250.5, "down": -250.5, "north": north, "east": east}[axis]
    (fix,) = out
    assert fix.position_m == pytest.approx(expected, rel=1e-12, abs=1e-9)
    assert rejected(m, "GLOBAL_POSITION_INT") == {}


@pytest.mark.parametrize(("axis", "bearing"), [("north", 0.0), ("east", 0.0), ("north", -60.0)])
def test_global_position_int_lat_lon_are_1e7_degrees_on_the_line(axis: str, bearing: float) -> None:
    origin = (LAT - 0.002, LON + 0.003)
    north, east = geodetic_to_ned_m(LAT_E7 * 1e-7, LON_E7 * 1e-7, *origin)
    b = math.radians(bearing + (90.0 if axis == "east" else 0.0))
    m = mapper(axis=axis, position="GLOBAL_POSITION_INT", line_origin=origin,
               line_bearing_deg=bearing)  # fmt: skip
    (fix,) = at(m, global_position_int(1_000), T0)
    assert fix.position_m == pytest.approx(north * math.cos(b) + east * math.sin(b), abs=1e-6)
    assert 200.0 < abs(north) < 250.0 and 200.0 < abs(east) < 250.0  # not a constant


@pytest.mark.parametrize(
    ("lat_e7", "lon_e7", "taken"),
    [(900_000_000, 0, True), (900_000_001, 0, False), (-900_000_001, 5, False),
     (0, 1_800_000_000, True), (1, 1_800_000_001, False), (1, -1_800_000_001, False)],
)  # fmt: skip
def test_global_position_int_beyond_the_poles_or_the_antimeridian_is_absurd_on_any_axis(
    lat_e7: int, lon_e7: int, taken: bool
) -> None:
    m = mapper(position="GLOBAL_POSITION_INT")
    out = at(m, global_position_int(1_000, lat_e7, lon_e7, 10_000), T0)
    assert [p.position_m for p in out] == ([10.0] if taken else [])
    assert rejected(m, "GLOBAL_POSITION_INT") == ({} if taken else {"absurd_value": 1})


# -- stamps: every aid is on its sender's timeline ------------------------------------------------
# name, options, packet of a sensor time in µs, the kinds of sample one message gives
KINDS: dict[str, tuple[dict[str, Any], Callable[[int], bytes], list[type]]] = {
    "GPS_RAW_INT": ({"position": "GPS_RAW_INT"}, gps_raw_int, [PositionFix]),
    "GPS_INPUT": (
        {"position": "GPS_INPUT", "aid": ["gps", "gps_velocity"]},
        lambda us: gps_input(us, vd=-1.25, speed_acc=0.3, v_acc=0.7),
        [PositionFix, VelocityFix],
    ),
    "GLOBAL_POSITION_INT": (
        {"position": "GLOBAL_POSITION_INT"},
        lambda us: global_position_int(us // 1000),
        [PositionFix],
    ),
    "LOCAL_POSITION_NED": (
        {"position": "LOCAL_POSITION_NED"},
        lambda us: local_ned(us // 1000),
        [PositionFix],
    ),
    "ODOMETRY": ({"position": "ODOMETRY"}, odometry, [PositionFix]),
    "VISION_POSITION_ESTIMATE": ({"position": "VISION_POSITION_ESTIMATE"}, vision, [PositionFix]),
    "HIL_GPS": ({"aid": ["gps_velocity"]}, lambda us: hil_gps(us, -120), [VelocityFix]),
    "SCALED_PRESSURE": (
        {"aid": ["gps", "baro"]},
        lambda us: scaled_pressure(us // 1000),
        [PositionFix],
    ),
}
USEC_KINDS = ["GPS_RAW_INT", "GPS_INPUT", "ODOMETRY", "VISION_POSITION_ESTIMATE", "HIL_GPS"]


@pytest.mark.parametrize("kind", list(KINDS))
def test_an_aid_shares_its_senders_clock_keeps_the_sensor_spacing_and_refuses_a_repeat(
    kind: str,
) -> None:
    """The accelerometer anchors the sender's boot-time stream at its arrival (T0 for 1.000 s):
    an aid 100 ms later by its sensor clock is stamped T0 + 100 ms, whatever its latency (3 ms,
    then 1 ms), and the same sensor time again is a repeat, refused."""
    options, make, types = KINDS[kind]
    m = mapper(**options)
    (accel,) = at(m, Sender().scaled_imu(1_000, (0, 0, -1000)), T0)
    assert isinstance(accel, AccelSample) and accel.stamp_ns == T0
    first = at(m, make(1_100_000), T0 + 103 * MS)
    second = at(m, make(1_300_000), T0 + 301 * MS)
    assert [type(x) for x in first] == types and [type(x) for x in second] == types
    assert {x.stamp_ns for x in first} == {T0 + 100 * MS}
    assert {x.stamp_ns for x in second} == {T0 + 300 * MS}
    assert {x.source for x in first + second} == {"fc"}
    assert at(m, make(1_300_000), T0 + 320 * MS) == []
    assert rejected(m, kind) == {"time_repeated": len(types)}
    assert m.rejected_by_reason == {"time_repeated": len(types)}
    assert counts(m, kind)["mapped"] == 2 * len(types)


@pytest.mark.parametrize("kind", USEC_KINDS)
def test_a_time_usec_from_epoch_min_us_on_is_unix_time_below_it_boot_time(kind: str) -> None:
    options, make, types = KINDS[kind]
    m = mapper(**options)
    # at EPOCH_MIN_US and 100 ms later: one UNIX-time stream, the sensor spacing kept
    a = at(m, make(EPOCH_MIN_US), T0)
    b = at(m, make(EPOCH_MIN_US + 100_000), T0 + 103 * MS)
    assert {x.stamp_ns for x in a} == {T0} and {x.stamp_ns for x in b} == {T0 + 100 * MS}
    assert [type(x) for x in a + b] == types * 2
    # 100 ms below it a boot time: EPOCH_MIN_US after it is another stream, anchored at arrival
    m = mapper(**options)
    c = at(m, make(EPOCH_MIN_US - 100_000), T0)
    d = at(m, make(EPOCH_MIN_US), T0 + 103 * MS)
    assert {x.stamp_ns for x in c} == {T0} and {x.stamp_ns for x in d} == {T0 + 103 * MS}
    assert [type(x) for x in c + d] == types * 2


# -- which position is used ----------------------------------------------------------------------
FUSED = {
    "GLOBAL_POSITION_INT": lambda ms, comp=1: global_position_int(ms, comp=comp),
    "LOCAL_POSITION_NED": lambda ms, comp=1: local_ned(ms, comp=comp),
    "ODOMETRY": lambda ms, comp=1: odometry(ms * 1000, comp=comp),
}


@pytest.mark.parametrize("kind", list(FUSED))
def test_auto_takes_a_fused_estimate_from_the_grace_on_and_a_raw_one_over_it(kind: str) -> None:
    make = FUSED[kind]
    m = mapper()
    assert at(m, make(1_000), T0) == []
    assert at(m, make(2_999), T0 + GRACE_NS - 1) == []  # 1 ns before the grace: still waiting
    assert counts(m, kind) == {"received": 2, "unselected": 2}
    assert m.position_kind is None and m.events == [
        "fc: following MAVLink system 1 (the first sensor stream heard)"
    ]
    (p,) = at(m, make(3_000), T0 + GRACE_NS)  # exactly the grace: taken
    up = 400.0 if kind == "GLOBAL_POSITION_INT" else 3.0  # alt 400 m; z = -3 m
    assert (p.stamp_ns, p.position_m) == (T0 + GRACE_NS, pytest.approx(up))
    assert m.position_kind == kind
    assert m.events[1:] == [
        f"fc: position aid from {kind}",
        f"fc: position aid from {kind}, the autopilot's own fused estimate: fusing it "
        "double-counts the IMU (over-confident estimates); prefer GPS_RAW_INT",
    ]
    # the component that gave it is the one used from then on: another one is not mixed in
    assert at(m, make(3_050, 7), T0 + GRACE_NS + 50 * MS) == []
    (q,) = at(m, make(3_100), T0 + GRACE_NS + 100 * MS)
    assert q.stamp_ns == T0 + GRACE_NS + 100 * MS
    assert at(m, make(3_300, 7), T0 + GRACE_NS + 300 * MS) == []
    assert counts(m, kind) == {"received": 6, "unselected": 4, "mapped": 2}
    # a raw position takes over, said so; the fused one is unselected from then on
    (r,) = at(m, gps_raw_int(3_400_000), T0 + GRACE_NS + 400 * MS)
    assert r.position_m == pytest.approx(400.0) and m.position_kind == "GPS_RAW_INT"
    assert m.events[-1] == f"fc: position aid from GPS_RAW_INT (better than {kind})"
    assert at(m, make(3_500), T0 + GRACE_NS + 500 * MS) == []
    assert counts(m, kind)["unselected"] == 5


RAW = {
    "GPS_RAW_INT": lambda us, comp=1: gps_raw_int(us, comp=comp),
    "GPS_INPUT": lambda us, comp=1: gps_input(us, comp=comp),
    "VISION_POSITION_ESTIMATE": lambda us, comp=1: vision(us, (0.0, 0.0, -400.0), comp=comp),
}


def test_auto_takes_a_raw_position_at_once_and_a_better_raw_one_over_it() -> None:
    m = mapper()
    t = T0
    for k, kind in enumerate(reversed(list(RAW))):  # worst first: each next one is better
        make = RAW[kind]
        us = 1_000_000 * (k + 1)
        (a,) = at(m, make(us), t)
        # the component that gave it is the one used from then on: another one is not mixed in
        assert at(m, make(us + 50_000, 2), t + 50 * MS) == []
        (b,) = at(m, make(us + 100_000), t + 100 * MS)
        assert a.position_m == b.position_m == pytest.approx(400.0)
        assert at(m, make(us + 300_000, 2), t + 300 * MS) == []
        assert counts(m, kind) == {"received": 4, "mapped": 2, "unselected": 2}
        assert m.position_kind == kind
        t += 1_000 * MS
    assert m.events[1:] == [
        "fc: position aid from VISION_POSITION_ESTIMATE",
        "fc: position aid from GPS_INPUT (better than VISION_POSITION_ESTIMATE)",
        "fc: position aid from GPS_RAW_INT (better than GPS_INPUT)",
    ]
    # worse ones now: unselected, each counted
    for kind in ("GPS_INPUT", "VISION_POSITION_ESTIMATE"):
        assert at(m, RAW[kind](9_000_000), t) == [] and at(m, RAW[kind](9_100_000), t + 1) == []
        assert counts(m, kind)["unselected"] == 4
    assert m.position_kind == "GPS_RAW_INT"


def test_an_explicit_position_kind_refuses_every_other_even_a_better_one() -> None:
    m = mapper(position="LOCAL_POSITION_NED")
    assert at(m, gps_raw_int(1_000_000), T0) == []
    assert at(m, gps_raw_int(1_100_000), T0 + 1) == []
    assert at(m, gps_input(1_200_000), T0 + 2) == []
    assert counts(m, "GPS_RAW_INT") == {"received": 2, "unselected": 2}
    assert counts(m, "GPS_INPUT") == {"received": 1, "unselected": 1}
    (p,) = at(m, local_ned(1_300), T0 + 3)
    assert p.position_m == pytest.approx(3.0) and m.position_kind == "LOCAL_POSITION_NED"
    assert at(m, local_ned(1_400, comp=2), T0 + 4) == []  # one component
    assert at(m, local_ned(1_500, comp=2), T0 + 5) == []
    assert counts(m, "LOCAL_POSITION_NED") == {"received": 3, "mapped": 1, "unselected": 2}


POSITION_PACKETS: dict[str, Callable[[int], bytes]] = {
    "GPS_RAW_INT": gps_raw_int,
    "GPS_INPUT": gps_input,
    "GLOBAL_POSITION_INT": lambda us: global_position_int(us // 1000),
    "LOCAL_POSITION_NED": lambda us: local_ned(us // 1000),
    "ODOMETRY": odometry,
    "VISION_POSITION_ESTIMATE": vision,
}


@pytest.mark.parametrize(
    "options", [{"aid": ["baro"]}, {"aid": ["gps_velocity"]}, {"axis": "body_x"}]
)
def test_no_position_without_the_gps_aid_or_along_a_body_axis(options: dict[str, Any]) -> None:
    for kind, make in POSITION_PACKETS.items():
        if kind == "GPS_INPUT" and "aid" in options:
            continue  # without the gps aid its position is not looked at (velocity: below)
        m = mapper(**options)
        for k in range(2):
            assert at(m, make(1_000_000 + k * 100_000), T0 + GRACE_NS * 2 * k) == [], kind
        assert counts(m, kind) == {"received": 2, "unselected": 2}, kind
        assert m.position_kind is None


def test_gnss_velocity_alone_maps_gps_input_velocity_without_a_position() -> None:
    m = mapper(aid="gps_velocity")
    (v,) = at(m, gps_input(1_000_000, vd=0.75, speed_acc=0.2), T0)
    assert isinstance(v, VelocityFix) and v.velocity_mps == pytest.approx(-0.75)
    assert counts(m, "GPS_INPUT") == {"received": 1, "mapped": 1}


# -- baro -------------------------------------------------------------------------------------
def isa_altitude_m(hpa: float) -> float:
    """The ISA troposphere: h = T0/L · (1 − (p/p0)^(R·L/g)), 288.15 K, 6.5 K/km, 1013.25 hPa."""
    exponent = 8.314_462_618 * 0.0065 / (9.80665 * 0.028_964_4)
    return 288.15 / 0.0065 * (1.0 - (hpa / 1013.25) ** exponent)


@pytest.mark.parametrize(("axis", "sign"), [("up", 1.0), ("down", -1.0)])
def test_scaled_pressure_is_the_isa_altitude_with_baro_std(axis: str, sign: float) -> None:
    m = mapper(axis=axis, aid=["gps", "baro"], baro_std_m=0.8)
    (b,) = at(m, scaled_pressure(1_000, 954.6), T0)
    assert isinstance(b, PositionFix)
    assert b.position_m == pytest.approx(sign * isa_altitude_m(954.6), abs=0.05)
    assert 500.0 < isa_altitude_m(954.6) < 520.0  # ~510 m: not 0
    assert (b.std_m, b.source, b.kind, b.stamp_ns) == (0.8, "fc", "baro", T0)
    assert m.baro_kind == "SCALED_PRESSURE"
    assert m.events[1:] == ["fc: baro aid from SCALED_PRESSURE"]


def test_baro_comes_from_one_component_and_one_kind() -> None:
    m = mapper(aid=["gps", "baro"])
    (b,) = at(m, scaled_pressure(1_000, comp=1), T0)
    assert b.position_m == pytest.approx(0.0, abs=0.01)
    for k in range(2):  # another barometer
        assert at(m, scaled_pressure(1_100 + k, 900.0, comp=2), T0 + (k + 1) * MS) == []
    (c,) = at(m, scaled_pressure(1_200, comp=1), T0 + 200 * MS)
    assert c.stamp_ns == T0 + 200 * MS
    assert counts(m, "SCALED_PRESSURE") == {"received": 4, "mapped": 2, "unselected": 2}
    # a HIGHRES_IMU's pressure altitude is another kind: its accelerometer alone is mapped
    for k in range(2):
        out = at(m, highres_baro(1_300_000 + k * 10_000, 55.0), T0 + (300 + k * 10) * MS)
        assert [type(x) for x in out] == [AccelSample]
    assert counts(m, "HIGHRES_IMU") == {"received": 2, "mapped": 2, "unselected": 2}
    assert m.baro_kind == "SCALED_PRESSURE"
    assert sum("baro aid from" in e for e in m.events) == 1


@pytest.mark.parametrize(
    ("alt", "taken"),
    [(1e5, True), (-1e5, True), (100_000.5, False), (-100_000.5, False), (NAN, False)],
)
def test_a_baro_altitude_up_to_100_km_is_taken_and_the_accelerometer_always(
    alt: float, taken: bool
) -> None:
    m = mapper(aid="baro")
    out = at(m, highres_baro(1_000_000, alt), T0)
    assert type(out[0]) is AccelSample and out[0].accel_mps2 == pytest.approx(0.0, abs=1e-5)
    if taken:
        assert [(type(x), x.position_m) for x in out[1:]] == [(PositionFix, alt)]
        assert rejected(m, "HIGHRES_IMU") == {}
    else:
        reason = "absurd_value" if math.isfinite(alt) else "non_finite"
        assert len(out) == 1 and rejected(m, "HIGHRES_IMU") == {reason: 1}
        assert m.counters["rejected"] == 1
    assert counts(m, "HIGHRES_IMU")["mapped"] == len(out)


# -- GNSS velocity ----------------------------------------------------------------------------
def test_hil_gps_needs_a_3d_fix_and_its_vd_is_cm_per_s() -> None:
    m = mapper(aid="gps_velocity", velocity_std_mps=0.4)
    assert at(m, hil_gps(1_000_000, 250, fix=2), T0) == []
    assert rejected(m, "HIL_GPS") == {"no_fix": 1} and m.rejected_by_reason == {"no_fix": 1}
    (v,) = at(m, hil_gps(1_100_000, 250, fix=3), T0 + 100 * MS)
    assert (v.velocity_mps, v.std_mps, v.source) == (pytest.approx(-2.5), 0.4, "fc")
    down = mapper(aid="gps_velocity", axis="down")
    (d,) = at(down, hil_gps(1_000_000, -325), T0)
    assert d.velocity_mps == pytest.approx(-3.25)


AID_ALL = {"position": "GPS_INPUT", "aid": ["gps", "gps_velocity"]}


@pytest.mark.parametrize(
    ("fields", "kept", "reason"),
    [({"vd": 1000.5}, PositionFix, "absurd_value"),  # the velocity refused, the position kept
     ({"vd": -INF}, PositionFix, "non_finite"),
     ({"lat_e7": 900_000_001}, VelocityFix, "absurd_value"),  # the position refused
     ({"alt_m": 1.5e8}, VelocityFix, "absurd_value"),
     ({"alt_m": NAN}, VelocityFix, "non_finite"),
     ({"v_acc": INF}, VelocityFix, "non_finite"),
     ({"v_acc": 1.5e4}, VelocityFix, "inaccurate")],
)  # fmt: skip
def test_one_bad_gps_input_field_costs_its_own_aid_only(
    fields: dict[str, Any], kept: type, reason: str
) -> None:
    m = mapper(**AID_ALL)
    out = at(m, gps_input(1_000_000, **{"vd": 0.5, "v_acc": 0.6, **fields}), T0)
    assert [type(x) for x in out] == [kept]
    assert rejected(m, "GPS_INPUT") == {reason: 1}
    assert m.rejected_by_reason == {reason: 1} and m.counters["rejected"] == 1
    assert counts(m, "GPS_INPUT")["mapped"] == 1


def test_a_non_finite_altitude_is_refused_also_off_the_vertical() -> None:
    m = mapper(axis="north", position="GPS_INPUT", line_origin=(LAT, LON))
    assert at(m, gps_input(1_000_000, alt_m=NAN, h_acc=0.5), T0) == []
    assert rejected(m, "GPS_INPUT") == {"non_finite": 1}
    (p,) = at(m, gps_input(1_100_000, alt_m=12.0, h_acc=0.5), T0 + 100 * MS)
    assert p.position_m == pytest.approx(0.0, abs=0.01) and p.std_m == pytest.approx(0.5)


# -- σ of the GNSS fixes ----------------------------------------------------------------------
@pytest.mark.parametrize(("v_acc_mm", "std"), [(0, 2.5), (1, 0.001), (2, 0.002), (1234, 1.234)])
def test_gps_raw_int_v_acc_in_mm_is_sigma_0_unknown(v_acc_mm: int, std: float) -> None:
    m = mapper(position="GPS_RAW_INT")
    (p,) = at(m, gps_raw_int(1_000_000, v_acc_mm=v_acc_mm, h_acc_mm=5000), T0)
    assert p.std_m == pytest.approx(std, rel=1e-12)


@pytest.mark.parametrize(
    ("axis", "ignore", "std"),
    [("up", 0, 0.7), ("up", dialect.GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY, 2.5),
     ("up", dialect.GPS_INPUT_IGNORE_FLAG_HORIZONTAL_ACCURACY, 0.7),
     ("north", 0, 0.9), ("north", dialect.GPS_INPUT_IGNORE_FLAG_HORIZONTAL_ACCURACY, 2.5),
     ("north", dialect.GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY, 0.9),
     ("north", dialect.GPS_INPUT_IGNORE_FLAG_ALT, 0.9)],
)  # fmt: skip
def test_gps_input_sigma_is_the_accuracy_of_the_axis_unless_flagged(
    axis: str, ignore: int, std: float
) -> None:
    m = mapper(axis=axis, position="GPS_INPUT", line_origin=(LAT, LON))
    (p,) = at(m, gps_input(1_000_000, h_acc=0.9, v_acc=0.7, ignore=ignore), T0)
    assert p.std_m == pytest.approx(std, rel=1e-6)


@pytest.mark.parametrize(
    ("axis", "acc", "std"),
    [("up", 0.0, 2.5), ("north", 0.0, 2.5), ("up", -1.0, 2.5), ("north", NAN, 2.5)],
)
def test_gps_input_accuracy_0_negative_or_nan_is_unknown(axis: str, acc: float, std: float) -> None:
    m = mapper(axis=axis, position="GPS_INPUT", line_origin=(LAT, LON))
    (p,) = at(m, gps_input(1_000_000, h_acc=acc, v_acc=acc), T0)
    assert p.std_m == std


# -- local frames and covariances -------------------------------------------------------------
@pytest.mark.parametrize(
    ("frame", "axis", "expected"),
    [(1, "up", 3.0), (14, "up", 3.0), (16, "down", -3.0), (18, "east", 2.0),
     (20, "up", 3.0), (21, "up", -3.0),  # FRD: z down; FLU: z up
     (20, "north", None), (21, "north", None), (21, "east", None), (0, "up", None),
     (8, "up", None), (19, "north", None)],
)  # fmt: skip
def test_odometry_frames(frame: int, axis: str, expected: float | None) -> None:
    m = mapper(axis=axis, position="ODOMETRY")
    out = at(m, odometry(1_000_000, (1.0, 2.0, -3.0), frame=frame), T0)
    if expected is None:
        assert out == [] and rejected(m, "ODOMETRY") == {"unsupported_frame": 1}
        assert m.rejected_by_reason == {"unsupported_frame": 1}
    else:
        assert [p.position_m for p in out] == [pytest.approx(expected)]


@pytest.mark.parametrize("i", [0, 1, 2])
@pytest.mark.parametrize("kind", ["ODOMETRY", "VISION_POSITION_ESTIMATE"])
def test_a_non_finite_point_is_non_finite_whatever_its_covariance(kind: str, i: int) -> None:
    xyz = [1.0, 2.0, -3.0]
    xyz[i] = NAN
    bad = cov_z()
    bad[0] = INF  # a covariance that alone is bad_covariance
    m = mapper(position=kind)
    make = odometry if kind == "ODOMETRY" else vision
    assert at(m, make(1_000_000, (xyz[0], xyz[1], xyz[2]), bad), T0) == []
    assert rejected(m, kind) == {"non_finite": 1}
    assert at(m, make(1_100_000, (1.0, 2.0, -3.0), bad), T0 + 1) == []
    assert rejected(m, kind) == {"non_finite": 1, "bad_covariance": 1}


@pytest.mark.parametrize("k", [0, 1, 6, 11, 2, 7, 12, 20])
@pytest.mark.parametrize("kind", ["ODOMETRY", "VISION_POSITION_ESTIMATE"])
def test_an_infinite_covariance_element_of_x_y_or_z_is_bad_the_others_are_not_read(
    kind: str, k: int
) -> None:
    cov = cov_z(0.36)
    cov[k] = INF
    m = mapper(position=kind)
    out = at(m, (odometry if kind == "ODOMETRY" else vision)(1_000_000, cov=cov), T0)
    if k in (0, 1, 6, 11):  # xx, xy, yy, zz of the upper-triangular 6x6
        assert out == [] and rejected(m, kind) == {"bad_covariance": 1}
    else:
        assert [p.std_m for p in out] == [pytest.approx(0.6)]


@pytest.mark.parametrize(
    ("axis", "bearing", "variance"),
    [("north", 0.0, 4.0), ("east", 0.0, 9.0),
     ("east", 30.0, 0.25 * 4.0 + 2 * -0.5 * math.sqrt(0.75) * 1.0 + 0.75 * 9.0),
     ("north", 30.0, 0.75 * 4.0 + 2 * math.sqrt(0.75) * 0.5 * 1.0 + 0.25 * 9.0),
     ("up", 30.0, 0.25), ("down", 0.0, 0.25)],
)  # fmt: skip
def test_vision_sigma_along_the_axis_from_its_covariance(
    axis: str, bearing: float, variance: float
) -> None:
    cov = cov_z()
    cov[0], cov[1], cov[6] = 4.0, 1.0, 9.0  # var x, cov xy, var y
    m = mapper(axis=axis, position="VISION_POSITION_ESTIMATE", line_bearing_deg=bearing)
    (p,) = at(m, vision(1_000_000, cov=cov), T0)
    assert p.std_m == pytest.approx(math.sqrt(variance), rel=1e-9)


# -- the vehicle far from the line origin --------------------------------------------------------
def test_far_from_the_line_origin_is_told_past_100_km_along_either_horizontal_axis() -> None:
    meridian = geodetic_to_ned_m(1.0, 0.0, 0.0, 0.0)[0]  # m per degree of latitude at 0°
    inside = math.floor(1e5 / meridian * 1e7)  # the last 1e-7° within 100 km
    for lat_e7, far in [(inside, False), (inside + 1, True)]:
        m = mapper(axis="north", position="GLOBAL_POSITION_INT")
        (p,) = at(m, global_position_int(1_000, lat_e7, 0), T0)
        assert (p.position_m > 1e5) is far and abs(p.position_m - 1e5) < 0.02
        assert any("from line_origin" in e for e in m.events) is far
    m = mapper(axis="east", position="GLOBAL_POSITION_INT")
    (e,) = at(m, global_position_int(1_000, 0, 90_000_000), T0)  # 9° east of the origin
    km = geodetic_to_ned_m(0.0, 9.0, 0.0, 0.0)[1] / 1e3
    assert e.position_m == pytest.approx(km * 1e3) and 995 < km < 1005
    assert m.events[-1] == (
        f"fc: the vehicle is {km:.0f} km from line_origin [0.0, 0.0] along the line: "
        "set line_origin near it"
    )


def _origin_at(north_m: float, lat_deg: float, above: bool) -> float:
    """The origin latitude (0° longitude) that puts ``lat_deg`` exactly ``north_m`` north of it
    (``above``: the nearest one just beyond), by Newton's method then float by float."""

    def along(o: float) -> float:
        return geodetic_to_ned_m(lat_deg, 0.0, o, 0.0)[0]

    o = lat_deg - north_m / 111_000.0
    for _ in range(20):
        o -= (along(o) - north_m) / ((along(o + 1e-9) - along(o)) / 1e-9)
    for _ in range(10_000):
        if (along(o) > north_m) if above else (along(o) == north_m):
            return o
        o = math.nextafter(o, -math.inf if above or along(o) < north_m else math.inf)
    raise AssertionError("no such origin")  # pragma: no cover


@pytest.mark.parametrize("above", [False, True])
def test_exactly_100_km_from_the_line_origin_is_not_far_beyond_it_is(above: bool) -> None:
    lat_e7 = 9_000_000
    origin = _origin_at(1e5, lat_e7 * 1e-7, above)
    m = mapper(axis="north", position="GLOBAL_POSITION_INT", line_origin=(origin, 0.0))
    (p,) = at(m, global_position_int(1_000, lat_e7, 0), T0)
    assert (p.position_m > 1e5) if above else (p.position_m == 1e5)
    assert p.position_m - 1e5 < 1e-6
    assert any("100 km from line_origin" in e for e in m.events) is above
