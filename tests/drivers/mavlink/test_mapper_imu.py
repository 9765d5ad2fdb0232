"""The accelerometer side of the mapper: stamps, the IMU kinds, attitude and the vehicle followed.

Closed-form expectations: a specific force rotated by a known attitude, a sensor time
mapped to a stamp by the timeline's rule (a stream's first message at its arrival, the
sensor's spacing after), each bound checked on both sides. Messages are pymavlink's own
(encoded, then decoded as the driver does).
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from navkf.core.samples import AccelSample, PositionFix
from navkf.drivers.mavlink import dialect
from navkf.drivers.mavlink.mapper import ATTITUDE_STALE_S, FUSED_GRACE_S, MAX_SPECIFIC_FORCE_MPS2
from navkf.drivers.mavlink.timeline import EPOCH_MIN_US, RESYNC_AFTER
from tests.drivers.mavlink.packets import G, Sender, decode
from tests.drivers.mavlink.test_mapper import LAT, LON, T0, mapper, quaternion_roll
from tests.drivers.mavlink.test_mapper_edges import at, rejected

MS = 1_000_000  # ns
STALE_NS = round(ATTITUDE_STALE_S * 1e9)
GRACE_NS = round(FUSED_GRACE_S * 1e9)


def counts(m: Any, name: str) -> dict[str, Any]:
    return dict(m.stats()["messages"][name])


def highres_baro(s: Sender, t_us: int, f: tuple[float, float, float], alt_m: float,
                 fields: int = 0b111 | 0x800, comp_imu: int = 0) -> bytes:  # fmt: skip
    """A HIGHRES_IMU with a pressure altitude (``fields``: its fields_updated)."""
    return s.pack(
        dialect.MAVLink_highres_imu_message(
            t_us, *f, 0, 0, 0, 0, 0, 0, 1013.0, 0, alt_m, 20.0, fields, comp_imu
        )
    )


def raw_imu(s: Sender, t_us: int, lsb: tuple[int, int, int], imu: int = 0) -> bytes:
    return s.pack(dialect.MAVLink_raw_imu_message(t_us, *lsb, 0, 0, 0, 0, 0, 0, imu, 0))


# -- stamps ---------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["HIGHRES_IMU", "RAW_IMU"])
@pytest.mark.parametrize(("usec", "epoch"), [(EPOCH_MIN_US - 1, False), (EPOCH_MIN_US, True)])
def test_a_time_usec_from_epoch_min_on_is_unix_time_on_its_own_timeline(
    kind: str, usec: int, epoch: bool
) -> None:
    """After a boot-time message, one at EPOCH_MIN_US is a new (UNIX) stream, one below is not."""
    s = Sender()
    m = mapper()

    def imu(t_us: int) -> bytes:
        if kind == "HIGHRES_IMU":
            return s.highres_imu(t_us, (0.0, 0.0, -G - 1.0))
        return raw_imu(s, t_us, (0, 0, -1100))

    expected = 1.0 if kind == "HIGHRES_IMU" else 0.1 * G
    (first,) = at(m, imu(1_000), T0)
    assert isinstance(first, AccelSample) and first.stamp_ns == T0
    out = at(m, imu(usec), T0 + 10 * MS)
    if epoch:  # its own stream: anchored at its arrival
        assert [(x.stamp_ns, x.accel_mps2) for x in out] == [
            (T0 + 10 * MS, pytest.approx(expected, abs=2e-6))
        ]
        assert rejected(m, kind) == {}
    else:  # on the boot-time stream: ~31 years after the first message, far off its arrival
        assert out == [] and rejected(m, kind) == {"time_jump": 1}
        assert m.rejected_by_reason == {"time_jump": 1}


@pytest.mark.parametrize(("usec", "epoch"), [(EPOCH_MIN_US - 1, False), (EPOCH_MIN_US, True)])
def test_the_baro_of_a_highres_imu_is_on_the_same_timeline_rule(usec: int, epoch: bool) -> None:
    s = Sender()
    m = mapper(aid="baro")
    accel, baro = at(m, highres_baro(s, 1_000, (0.0, 0.0, -G), 10.0), T0)
    assert (accel.stamp_ns, baro.stamp_ns, baro.position_m) == (T0, T0, 10.0)
    out = at(m, highres_baro(s, usec, (0.0, 0.0, -G), 12.0), T0 + 10 * MS)
    if epoch:
        assert [(type(x), x.stamp_ns) for x in out] == [
            (AccelSample, T0 + 10 * MS),
            (PositionFix, T0 + 10 * MS),
        ]
        assert out[1].position_m == 12.0
    else:
        assert out == [] and rejected(m, "HIGHRES_IMU") == {"time_jump": 2}


def test_imu_stamps_keep_the_sensor_spacing_in_ns() -> None:
    """time_usec × 1000 and time_boot_ms × 10⁶: stamps 10 ms apart for samples 10 ms apart."""
    s = Sender()
    raw = mapper(accel="RAW_IMU")
    got = [at(raw, raw_imu(s, 1_000_000 + k * 10_000, (0, 0, -1000)), T0 + k * 7 * MS)
           for k in range(3)]  # fmt: skip
    assert [x.stamp_ns for (x,) in got] == [T0, T0 + 10 * MS, T0 + 20 * MS]
    baro = mapper(aid="baro")
    out = [at(baro, highres_baro(s, 1_000_000 + k * 10_000, (0, 0, -G), 5.0 + k), T0 + k * 7 * MS)
           for k in range(3)]  # fmt: skip
    fixes = [x for o in out for x in o if isinstance(x, PositionFix)]
    assert [(x.stamp_ns, x.position_m) for x in fixes] == [
        (T0, 5.0),
        (T0 + 10 * MS, 6.0),
        (T0 + 20 * MS, 7.0),
    ]


@pytest.mark.parametrize("drift_s", [2.0, 5.0])
def test_the_drift_bound_is_max_time_drift_s_to_the_nanosecond(drift_s: float) -> None:
    bound_ns = round(drift_s * 1e9)
    for late_ns, taken in ((bound_ns, True), (bound_ns + 1, False)):
        s = Sender()
        m = mapper(max_time_drift_s=drift_s)
        at(m, s.highres_imu(1_000_000, (0.0, 0.0, -G)), T0)
        # sensor time 1 s later: stamp T0 + 1 s, arriving late_ns after that
        out = at(m, s.highres_imu(2_000_000, (0.0, 0.0, -G)), T0 + 10**9 + late_ns)
        assert [x.stamp_ns for x in out] == ([T0 + 10**9] if taken else []), late_ns
        assert rejected(m, "HIGHRES_IMU") == ({} if taken else {"time_jump": 1})


@pytest.mark.parametrize(("system", "component"), [(3, 7), (0, 1)])
def test_a_re_anchored_timeline_names_the_system_and_component(system: int, component: int) -> None:
    """Sensor time 100 s ahead of arrival for RESYNC_AFTER messages: the last re-anchors."""
    s = Sender(system=system, component=component)
    m = mapper()
    assert len(at(m, s.highres_imu(1_000_000, (0.0, 0.0, -G)), T0)) == 1
    out: list[Any] = []
    for k in range(1, RESYNC_AFTER + 1):
        out += at(m, s.highres_imu(101_000_000 + k * 10_000, (0.0, 0.0, -G)), T0 + k * 10 * MS)
    assert [x.stamp_ns for x in out] == [T0 + RESYNC_AFTER * 10 * MS]
    assert rejected(m, "HIGHRES_IMU") == {"time_jump": RESYNC_AFTER - 1}
    assert m.stats()["rejected"] == RESYNC_AFTER - 1
    assert m.time.events == [
        f"system {system} component {component}: sensor time +100.000 s off its arrival time "
        f"for {RESYNC_AFTER} messages in a row: its timeline re-anchored"
    ]


def test_after_an_outlier_stamp_a_run_of_earlier_increasing_ones_resyncs() -> None:
    """One sensor time 3 s ahead (within the drift bound) is taken; the stamps after it look
    backwards until RESYNC_AFTER in a row, increasing among themselves, re-sync the stream.
    A repeated one restarts the run; each run starts anew after a resync."""
    s = Sender()
    m = mapper()
    t_us, arrival = 1_000_000, T0

    def send(sensor_us: int) -> list[int]:
        nonlocal arrival
        arrival += 10 * MS
        return [x.stamp_ns for x in at(m, s.highres_imu(sensor_us, (0.0, 0.0, -G)), arrival)]

    assert at(m, s.highres_imu(t_us, (0.0, 0.0, -G)), T0)[0].stamp_ns == T0
    # first episode: the outlier, then RESYNC_AFTER increasing stamps before it
    assert send(t_us + 3_000_000) == [T0 + 3 * 10**9]
    got = [send(t_us + 10_000 * k) for k in range(1, RESYNC_AFTER + 1)]
    assert got == [[]] * (RESYNC_AFTER - 1) + [[T0 + RESYNC_AFTER * 10 * MS]]
    assert m.time.counters["time_resyncs"] == 1
    assert send(t_us + 10_000 * (RESYNC_AFTER + 1)) == [T0 + (RESYNC_AFTER + 1) * 10 * MS]
    # second episode: another outlier; the first stamp after it is sent twice (a duplicate),
    # which restarts the run: RESYNC_AFTER more increasing ones are needed after it
    base = t_us + 10_000 * (RESYNC_AFTER + 1)
    assert send(base + 3_000_000) == [T0 + (RESYNC_AFTER + 1) * 10 * MS + 3 * 10**9]
    assert send(base + 10_000) == [] and send(base + 10_000) == []
    got = [send(base + 10_000 * k) for k in range(2, RESYNC_AFTER + 1)]
    assert got == [[]] * (RESYNC_AFTER - 2) + [[T0 + (base - t_us) * 1000 + 10**7 * RESYNC_AFTER]]
    assert m.time.counters["time_resyncs"] == 2
    n = (RESYNC_AFTER - 1) + RESYNC_AFTER
    assert rejected(m, "HIGHRES_IMU") == {"time_backwards": n}
    assert m.stats()["rejected"] == n


# -- accelerometers -------------------------------------------------------------------------
@pytest.mark.parametrize("axis_index", [0, 1, 2])
def test_a_nan_on_any_axis_is_non_finite(axis_index: int) -> None:
    f = [0.0, 0.0, -G]
    f[axis_index] = math.nan
    s = Sender()
    m = mapper()
    assert at(m, s.highres_imu(1_000, (f[0], f[1], f[2])), T0) == []
    assert rejected(m, "HIGHRES_IMU") == {"non_finite": 1}
    (ok,) = at(m, s.highres_imu(2_000, (0.0, 0.0, -G - 0.5)), T0 + 1 * MS)
    assert ok.accel_mps2 == pytest.approx(0.5, abs=2e-6)


def test_a_specific_force_of_exactly_the_bound_is_taken() -> None:
    s = Sender()
    m = mapper()
    (a,) = at(m, s.highres_imu(1_000, (0.0, 0.0, -MAX_SPECIFIC_FORCE_MPS2)), T0)  # float32-exact
    assert a.accel_mps2 == pytest.approx(MAX_SPECIFIC_FORCE_MPS2 - G)
    assert at(m, s.highres_imu(2_000, (0.0, 0.0, -MAX_SPECIFIC_FORCE_MPS2 - 1.0)), T0 + 1) == []
    assert rejected(m, "HIGHRES_IMU") == {"absurd_value": 1}


@pytest.mark.parametrize(("axis", "bearing"), [("north", 30.0), ("east", 30.0), ("north", -120.0)])
def test_a_level_accelerometer_along_a_line_at_a_bearing(axis: str, bearing: float) -> None:
    """Level, heading north: body x is north, y east; along the line: f_n cos b + f_e sin b."""
    b = math.radians(bearing + (90.0 if axis == "east" else 0.0))
    s = Sender()
    m = mapper(axis=axis, line_bearing_deg=bearing, line_origin=(LAT, LON))
    (a,) = at(m, s.highres_imu(1_000, (1.5, -2.25, -G)), T0)
    assert a.accel_mps2 == pytest.approx(1.5 * math.cos(b) - 2.25 * math.sin(b), abs=2e-6)


@pytest.mark.parametrize("kind", ["SCALED_IMU", "RAW_IMU"])
def test_each_body_axis_of_a_milli_g_imu_is_scaled(kind: str) -> None:
    """North reads x, east reads y (level, heading north): 500 mG and -250 mG."""
    s = Sender()
    for axis, expected in (("north", 0.5 * G), ("east", -0.25 * G)):
        m = mapper(axis=axis, line_origin=(LAT, LON))
        lsb = (500, -250, -1000)
        packet = s.scaled_imu(1_000, lsb) if kind == "SCALED_IMU" else raw_imu(s, 1_000, lsb)
        (a,) = at(m, packet, T0)
        assert a.accel_mps2 == pytest.approx(expected, abs=1e-9), axis


def test_a_raw_imu_of_another_instance_is_unselected_each_time() -> None:
    s = Sender()
    m = mapper()
    assert at(m, raw_imu(s, 1_000, (0, 0, -1000), imu=1), T0) == []
    assert at(m, raw_imu(s, 2_000, (0, 0, -1000), imu=2), T0 + 1) == []
    assert counts(m, "RAW_IMU") == {"received": 2, "unselected": 2}
    assert m.accel_kind is None
    (a,) = at(m, raw_imu(s, 3_000, (0, 0, -1100)), T0 + 2)
    assert a.accel_mps2 == pytest.approx(0.1 * G, abs=1e-9)


def test_unselected_kinds_and_components_are_each_counted() -> None:
    s, other = Sender(), Sender(component=197)
    m = mapper(accel="SCALED_IMU")
    for k in range(3):
        assert at(m, s.highres_imu(1_000 + k, (0.0, 0.0, -G)), T0 + k) == []
    assert len(at(m, s.scaled_imu(10, (0, 0, -1000)), T0 + 5)) == 1
    for k in range(2):
        assert at(m, other.scaled_imu(20 + k, (0, 0, -1000)), T0 + 6 + k) == []
    assert counts(m, "HIGHRES_IMU") == {"received": 3, "unselected": 3}
    assert counts(m, "SCALED_IMU") == {"received": 3, "mapped": 1, "unselected": 2}


def test_a_better_kind_from_another_component_takes_over_on_its_own_clock() -> None:
    autopilot, companion = Sender(component=1), Sender(component=197)
    m = mapper()
    (a,) = at(m, autopilot.raw_imu(1_000_000, (0, 0, -1000)), T0)
    (b,) = at(m, companion.highres_imu(500_000_000, (0.0, 0.0, -G - 2.0)), T0 + 10 * MS)
    (c,) = at(m, companion.highres_imu(500_010_000, (0.0, 0.0, -G - 2.0)), T0 + 20 * MS)
    assert [x.stamp_ns for x in (a, b, c)] == [T0, T0 + 10 * MS, T0 + 20 * MS]
    assert b.accel_mps2 == pytest.approx(2.0, abs=2e-6)
    assert m.accel_kind == "HIGHRES_IMU" and rejected(m, "HIGHRES_IMU") == {}
    assert at(m, autopilot.raw_imu(1_030_000, (0, 0, -1000)), T0 + 30 * MS) == []


# -- HIGHRES_IMU with a baro ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("fields", "accel", "baro"),
    [(0, True, True), (0b111, True, False), (0x800, False, True), (0b111 | 0x800, True, True),
     (0b111000, False, False)],
)  # fmt: skip
def test_fields_updated_says_which_of_accelerometer_and_baro_are_new(
    fields: int, accel: bool, baro: bool
) -> None:
    """0: not filled in, taken as all; else bits 0-2 the accelerometer, 0x800 the baro."""
    s = Sender()
    m = mapper(aid="baro")
    out = at(m, highres_baro(s, 1_000, (0.0, 0.0, -G - 1.0), 42.0, fields=fields), T0)
    assert [type(x) for x in out] == [AccelSample] * accel + [PositionFix] * baro
    if accel:
        assert out[0].accel_mps2 == pytest.approx(1.0, abs=2e-6)
    if baro:
        assert (out[-1].position_m, out[-1].kind) == (42.0, "baro")


def test_a_baro_whose_accelerometer_is_not_selected_comes_alone() -> None:
    s = Sender()
    m = mapper(aid="baro", accel="SCALED_IMU")
    (b,) = at(m, highres_baro(s, 1_000, (0.0, 0.0, -G), 42.0), T0)
    assert type(b) is PositionFix and b.position_m == 42.0
    assert counts(m, "HIGHRES_IMU") == {"received": 1, "mapped": 1, "unselected": 1}


def test_the_baro_comes_from_one_component() -> None:
    autopilot, companion = Sender(component=1), Sender(component=197)
    m = mapper(aid="baro")
    assert len(at(m, highres_baro(autopilot, 1_000, (0.0, 0.0, -G), 42.0), T0)) == 2
    assert at(m, highres_baro(companion, 900_000_000, (0.0, 0.0, -G), 7.0), T0 + MS) == []
    # the companion's accelerometer and baro are unselected, not rejected (its clock is its own)
    assert counts(m, "HIGHRES_IMU")["mapped"] == 2 and rejected(m, "HIGHRES_IMU") == {}
    out = at(m, highres_baro(autopilot, 11_000, (0.0, 0.0, -G), 43.0), T0 + 10 * MS)
    assert [(type(x), x.stamp_ns) for x in out] == [
        (AccelSample, T0 + 10 * MS),
        (PositionFix, T0 + 10 * MS),
    ]


# -- attitude -------------------------------------------------------------------------------
def test_attitude_level_leaves_every_attitude_message_unselected() -> None:
    theta = math.radians(30.0)
    s = Sender()
    m = mapper(attitude="level")
    for k in range(2):
        assert at(m, s.attitude(1 + 2 * k, theta, 0.0, 0.0), T0 + 2 * k) == []
        assert at(m, s.attitude_quaternion(2 + 2 * k, quaternion_roll(theta)), T0 + 2 * k + 1) == []
    assert counts(m, "ATTITUDE") == {"received": 2, "unselected": 2}
    assert counts(m, "ATTITUDE_QUATERNION") == {"received": 2, "unselected": 2}
    (a,) = at(m, s.highres_imu(10_000, (0.0, 0.0, -G - 1.0)), T0 + 10)
    assert a.accel_mps2 == pytest.approx(1.0, abs=2e-6)  # level: no rotation
    assert m.stats()["attitude_message"] == "level"


@pytest.mark.parametrize("which", [0, 1, 2])
def test_a_nan_euler_angle_is_non_finite_and_the_last_attitude_kept(which: int) -> None:
    theta = math.radians(30.0)
    angles = [0.0, 0.0, 0.0]
    angles[which] = math.nan
    s = Sender()
    m = mapper()
    at(m, s.attitude(1, theta, 0.0, 0.0), T0)
    at(m, s.attitude(2, angles[0], angles[1], angles[2]), T0 + 1)
    assert rejected(m, "ATTITUDE") == {"non_finite": 1}
    assert m.rejected_by_reason == {"non_finite": 1}
    f = (0.0, -(G + 1.0) * math.sin(theta), -(G + 1.0) * math.cos(theta))  # rolled θ, 1 m/s² up
    (a,) = at(m, s.highres_imu(3_000, f), T0 + 2)
    assert a.accel_mps2 == pytest.approx(1.0, abs=5e-6)


def _q_of_norm(norm: float) -> tuple[float, float, float, float]:
    """float32 components whose norm, as the mapper computes it, is exactly 0.9 or 1.1."""
    return {
        0.9: (0.8999099731445312, 0.012729499489068985, 8.818550668365788e-06,
              7.366080634341188e-09),
        1.1: (1.0998899936676025, 0.015556405298411846, 9.16912904358469e-06,
              7.0328489698567864e-09),
    }[norm]  # fmt: skip


@pytest.mark.parametrize("norm", [0.9, 1.1])
def test_a_quaternion_of_norm_exactly_the_bound_is_taken(norm: float) -> None:
    q = _q_of_norm(norm)
    assert math.sqrt(sum(v * v for v in q)) == norm  # as the wire carries it (float32-exact)
    s = Sender()
    m = mapper()
    at(m, s.attitude_quaternion(1, q), T0)
    assert counts(m, "ATTITUDE_QUATERNION") == {"received": 1, "used": 1}


def test_each_component_s_attitude_is_stamped_on_its_own_clock() -> None:
    """Attitude is not tied to a component: each one's messages are used on their own timeline."""
    theta = math.radians(20.0)
    autopilot, companion = Sender(component=1), Sender(component=197)
    m = mapper()
    at(m, autopilot.attitude(1_000, 0.0, 0.0, 0.0), T0)
    at(m, companion.attitude(900_000, theta, 0.0, 0.0), T0 + 10 * MS)
    at(m, autopilot.attitude_quaternion(1_020, (1.0, 0.0, 0.0, 0.0)), T0 + 20 * MS)
    at(m, companion.attitude_quaternion(900_030, quaternion_roll(theta)), T0 + 30 * MS)
    assert counts(m, "ATTITUDE") == {"received": 2, "used": 2}
    assert counts(m, "ATTITUDE_QUATERNION") == {"received": 2, "used": 2}
    f = (0.0, -G * math.sin(theta), -G * math.cos(theta))
    (a,) = at(m, autopilot.highres_imu(1_040_000, f), T0 + 40 * MS)
    assert a.accel_mps2 == pytest.approx(0.0, abs=5e-6)  # the companion's roll, the latest


def test_an_attitude_going_back_in_time_is_rejected_and_each_use_counted() -> None:
    s = Sender()
    m = mapper()
    for k, t_ms in enumerate((1_000, 1_010, 1_005, 1_010, 1_020)):
        at(m, s.attitude(t_ms, 0.0, 0.0, 0.0), T0 + k * 10 * MS)
    assert counts(m, "ATTITUDE") == {
        "received": 5,
        "used": 3,
        "rejected": {"time_backwards": 1, "time_repeated": 1},
    }


def test_a_quaternion_heard_again_at_the_instant_of_the_euler_attitude_is_taken() -> None:
    """An autopilot sends both each instant: after a quaternion gap the Euler angles are used;
    the quaternion of the same time_boot_ms is not a repeat of them (each kind its own order)."""
    theta = math.radians(25.0)
    s = Sender()
    m = mapper()
    at(m, s.attitude_quaternion(1_000, (1.0, 0.0, 0.0, 0.0)), T0)
    gap = STALE_NS + 500 * MS
    at(m, s.attitude(1_500, 0.0, 0.0, 0.0), T0 + gap)
    at(m, s.attitude_quaternion(1_500, quaternion_roll(theta)), T0 + gap + 1)
    assert m.attitude_kind == "ATTITUDE_QUATERNION"
    assert counts(m, "ATTITUDE_QUATERNION") == {"received": 2, "used": 2}
    f = (0.0, -G * math.sin(theta), -G * math.cos(theta))
    (a,) = at(m, s.highres_imu(1_510_000, f), T0 + gap + 10 * MS)
    assert a.accel_mps2 == pytest.approx(0.0, abs=5e-6)  # rotated by the quaternion's roll


def test_the_attitude_and_the_imu_share_the_autopilot_s_boot_clock() -> None:
    """ATTITUDE at boot 1 s and HIGHRES_IMU at boot 2 s are 1 s apart whatever their arrival:
    stale exactly past ATTITUDE_STALE_S of sensor time."""
    s = Sender()
    m = mapper()
    at(m, s.attitude(1_000, 0.0, 0.0, 0.0), T0)
    (a,) = at(m, s.highres_imu(1_000_000 + STALE_NS // 1000, (0.0, 0.0, -G)), T0 + 30 * MS)
    assert a.stamp_ns == T0 + STALE_NS and m.counters["attitude_stale"] == 0
    (b,) = at(m, s.highres_imu(1_000_001 + STALE_NS // 1000, (0.0, 0.0, -G)), T0 + 40 * MS)
    assert b.stamp_ns == T0 + STALE_NS + 1000 and m.counters["attitude_stale"] == 1


def test_an_attitude_is_stale_past_the_limit_to_the_nanosecond() -> None:
    """Without sensor times (0) stamps are the arrival times: exact to the ns."""
    s = Sender()
    m = mapper()
    at(m, s.attitude(0, 0.0, 0.0, 0.0), T0)
    for k, late in enumerate((0, 1, 2)):
        (a,) = at(m, s.highres_imu(0, (0.0, 0.0, -G)), T0 + STALE_NS + late)
        assert a.stamp_ns == T0 + STALE_NS + late
        assert m.counters["attitude_stale"] == k  # the limit itself is not stale; each after is


def test_a_quaternion_is_fresh_up_to_the_limit_to_the_nanosecond() -> None:
    for late, euler_used in ((0, False), (1, True)):
        s = Sender()
        m = mapper()
        at(m, s.attitude_quaternion(0, (1.0, 0.0, 0.0, 0.0)), T0)
        at(m, s.attitude(0, 0.1, 0.0, 0.0), T0 + STALE_NS + late)
        assert counts(m, "ATTITUDE").get("used", 0) == euler_used, late
        assert m.attitude_kind == ("ATTITUDE" if euler_used else "ATTITUDE_QUATERNION")


def test_the_first_attitudes_of_each_kind_are_said_once_and_are_no_switch() -> None:
    s = Sender()
    m = mapper()
    at(m, s.attitude(1_000, 0.0, 0.0, 0.0), T0)
    at(m, s.attitude(1_010, 0.0, 0.0, 0.0), T0 + 10 * MS)
    at(m, s.attitude_quaternion(1_020, (1.0, 0.0, 0.0, 0.0)), T0 + 20 * MS)
    said = [e for e in m.events if "attitude from" in e]
    assert said == ["fc: attitude from ATTITUDE", "fc: attitude from ATTITUDE_QUATERNION"]
    assert m.counters["attitude_switches"] == 0


def test_the_fallback_event_gives_the_quaternion_gap_to_a_tenth_of_a_second() -> None:
    s = Sender()
    m = mapper()
    at(m, s.attitude_quaternion(1_000, (1.0, 0.0, 0.0, 0.0)), T0)
    at(m, s.attitude(2_150, 0.0, 0.0, 0.0), T0 + 1_150_000_001)  # 1.150000001 s: 1.2
    assert m.events[-1] == "fc: attitude from ATTITUDE (no ATTITUDE_QUATERNION for 1.2 s)"
    assert m.counters["attitude_switches"] == 1


# -- the vehicle followed -------------------------------------------------------------------
def take_over(m: Any, new: Sender, start_ns: int, packet: bytes) -> list[Any]:
    """``new`` sends 8 ATTITUDE in the first 1 s window (other_system), then ``packet`` at
    1 s: 8 ≥ 5 and ≥ twice the followed system's few: ``new`` is followed from ``packet`` on."""
    for k in range(8):
        assert at(m, new.attitude(10 + k, 0.0, 0.0, 0.0), start_ns + (100 + 10 * k) * MS) == []
    before = m.stats()["vehicle_switches"]
    out = at(m, packet, start_ns + 10**9)
    assert m.stats()["vehicle_switches"] == before + 1 and m.system_id == new.mav.srcSystem
    return out


@pytest.mark.parametrize(("old_id", "new_id"), [(1, 2), (0, 1)])
def test_a_new_vehicle_starts_afresh_in_auto(old_id: int, new_id: int) -> None:
    """Its own clock, its own kinds (a worse accelerometer is taken), level until its own
    attitude, and the grace for a fused position counted from its first message."""
    roll = 0.5
    old, new = Sender(system=old_id), Sender(system=new_id)
    m = mapper()
    assert len(at(m, old.highres_imu(1_000, (0.0, 0.0, -G)), T0)) == 1
    at(m, old.attitude(2, roll, 0.0, 0.0), T0 + MS)
    assert len(at(m, old.gps_raw_int(3_000, LAT, LON, 50.0), T0 + 2 * MS)) == 1
    assert m.system_id == old_id and m.attitude_kind == "ATTITUDE"
    # its RAW_IMU on its own boot clock (50 s), at rest and level: 1.1 g reads 0.1 g up
    (a,) = take_over(m, new, T0, raw_imu(new, 50_000_000, (0, 0, -1100)))
    t1 = T0 + 10**9
    assert a.stamp_ns == t1 and a.accel_mps2 == pytest.approx(0.1 * G, abs=1e-9)
    stats = m.stats()
    assert (stats["accel_message"], stats["position_message"]) == ("RAW_IMU", None)
    assert stats["attitude_message"] == "level (none heard)"
    assert "fc: accelerometer from RAW_IMU" in m.events
    at(m, new.attitude(50_010, 0.0, 0.0, 0.0), t1 + 10 * MS)
    assert counts(m, "ATTITUDE")["used"] == 2 and m.attitude_kind == "ATTITUDE"
    assert m.counters["attitude_switches"] == 0
    # fused: only GRACE after the new vehicle's first message (not the old one's, nor its GPS)
    early = at(m, new.local_position_ned(50_000 + 1_999, 0.0, 0.0, -5.0), t1 + GRACE_NS - 1)
    late = at(m, new.local_position_ned(50_000 + 2_000, 0.0, 0.0, -5.0), t1 + GRACE_NS)
    assert early == [] and [p.position_m for p in late] == [pytest.approx(5.0)]
    assert m.stats()["position_message"] == "LOCAL_POSITION_NED"
    assert m.rejected_by_reason == {"other_system": 8}


def test_a_new_vehicle_keeps_the_kinds_set_in_the_options() -> None:
    old, new = Sender(system=1), Sender(system=2)
    m = mapper(accel="RAW_IMU", position="GPS_RAW_INT", attitude="level")
    assert len(at(m, raw_imu(old, 1_000, (0, 0, -1000)), T0)) == 1
    assert len(at(m, old.gps_raw_int(2_000, LAT, LON, 50.0), T0 + MS)) == 1
    (a,) = take_over(m, new, T0, raw_imu(new, 70_000_000, (0, 0, -1200)))
    assert a.accel_mps2 == pytest.approx(0.2 * G, abs=1e-9)
    (p,) = at(m, new.gps_raw_int(70_010_000, LAT, LON, 60.0), T0 + 10**9 + 10 * MS)
    assert p.position_m == pytest.approx(60.0)
    at(m, new.attitude(70_020, 0.5, 0.0, 0.0), T0 + 10**9 + 20 * MS)
    (b,) = at(m, raw_imu(new, 70_030_000, (0, 0, -1000)), T0 + 10**9 + 30 * MS)
    assert b.accel_mps2 == pytest.approx(0.0, abs=1e-9)  # still level
    stats = m.stats()
    assert (stats["accel_message"], stats["position_message"]) == ("RAW_IMU", "GPS_RAW_INT")
    assert stats["attitude_message"] == "level"
    assert not any("no attitude heard" in e for e in m.events)


def test_a_better_fused_estimate_taking_over_is_said_too() -> None:
    s = Sender()
    m = mapper()
    assert at(m, s.global_position_int(1, LAT, LON, 10.0), T0) == []  # within the grace
    (g,) = at(m, s.global_position_int(2_000, LAT, LON, 10.0), T0 + GRACE_NS)
    (loc,) = at(m, s.local_position_ned(2_010, 0.0, 0.0, -3.0), T0 + GRACE_NS + 10 * MS)
    assert (g.position_m, loc.position_m) == (pytest.approx(10.0), pytest.approx(3.0))
    fused = [e for e in m.events if "double-counts" in e]
    assert [e.split(",")[0] for e in fused] == [
        "fc: position aid from GLOBAL_POSITION_INT",
        "fc: position aid from LOCAL_POSITION_NED",
    ]


# -- the totals -----------------------------------------------------------------------------
def test_the_mapped_total_counts_each_sample_and_reject_counts_each_call() -> None:
    s = Sender()
    m = mapper(aid="baro")
    for k in range(2):  # an accelerometer sample and a baro fix each
        assert len(at(m, highres_baro(s, 1_000 + k * 10_000, (0.0, 0.0, -G), 5.0), T0 + k)) == 2
    for k in range(3):  # fields_updated without the baro bit: the accelerometer alone
        assert len(at(m, s.highres_imu(30_000 + k * 10_000, (0.0, 0.0, -G)), T0 + 9 + k)) == 1
    assert m.stats()["mapped"] == 2 * 2 + 3 and m.counters["mapped"] == 7
    assert counts(m, "HIGHRES_IMU") == {"received": 5, "mapped": 7}
    for _ in range(2):
        m.reject("HIGHRES_IMU", "bad_signature")
        m.reject("HIGHRES_IMU", "unsigned", total=False)
    assert rejected(m, "HIGHRES_IMU") == {"bad_signature": 2, "unsigned": 2}
    assert m.stats()["rejected"] == 2 and m.rejected_by_reason == {"bad_signature": 2}


def test_sensor_messages_before_a_vehicle_is_chosen_are_each_unselected() -> None:
    m = mapper(signing_key="key.bin")  # only a signed packet chooses the vehicle
    s = Sender()
    for k in range(3):
        assert at(m, s.highres_imu(1_000 + k, (0.0, 0.0, -G)), T0 + k) == []
    assert counts(m, "HIGHRES_IMU") == {"received": 3, "unselected": 3}
    assert m.system_id is None and m.counters["rejected"] == 0


def test_a_field_of_the_wrong_type_is_counted_absurd_and_mapping_goes_on() -> None:
    """A hand-made message (a caller's, not the link's) with a text field: not an exception."""
    s = Sender()
    m = mapper()
    bad = decode(s.highres_imu(1_000, (0.0, 0.0, -G)))
    bad.xacc = "0.5"
    assert m.map(bad, T0) == []
    assert rejected(m, "HIGHRES_IMU") == {"absurd_value": 1}
    assert m.rejected_by_reason == {"absurd_value": 1} and m.stats()["rejected"] == 1
    (a,) = at(m, s.highres_imu(2_000, (0.0, 0.0, -G - 1.0)), T0 + MS)
    assert a.accel_mps2 == pytest.approx(1.0, abs=2e-6)
