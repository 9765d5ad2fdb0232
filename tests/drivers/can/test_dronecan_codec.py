"""DronecanCodec: DroneCAN RawIMU / Fix2 / Solution transfers ⇄ samples, without a bus.

Frames come from the codec's own ``encode`` (the emulator's path) or from
``dronecan.transport.Transfer(...).to_frames()`` with payloads built here, so
the decoder is checked against the dronecan package's DSDL serialisation, not
against itself only.
"""

from __future__ import annotations

import math
from typing import Any

import can
import dronecan
import numpy as np
import pytest
from dronecan.transport import Frame, Transfer

from navkf.core.samples import AccelSample, PositionFix, Truth, VelocityFix
from navkf.drivers.axis import G_MPS2, dcm_from_euler, kinematic_accel_mps2
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.dronecan_codec import (
    EMULATOR_NODE_ID,
    DronecanCodec,
    effective_vrw_mg_per_rthz,
    float16_step,
)
from navkf.drivers.can.options import parse_can_options
from navkf.errors import ConfigError, DecodeError

T0_NS = 1_700_000_000_000_000_000


def codec(**table: Any) -> DronecanCodec:
    c = make_codec(parse_can_options({"protocol": "dronecan", **table}, "dc"), "dc")
    assert isinstance(c, DronecanCodec)
    return c


def feed(
    c: DronecanCodec, frames: list[can.Message], arrival_ns: int = T0_NS
) -> tuple[list[Any], list[str]]:
    """Decode every frame; the samples and the rejection reasons, in order."""
    samples: list[Any] = []
    reasons: list[str] = []
    for frame in frames:
        try:
            samples += c.decode(frame, arrival_ns)
        except DecodeError as exc:
            reasons.append(exc.reason)
    return samples, reasons


def frames_of(
    payload: Any, node: int, transfer_id: int = 0, priority: int = 16
) -> list[can.Message]:
    transfer = Transfer(
        transfer_id=transfer_id, source_node_id=node, payload=payload, transfer_priority=priority
    )
    return [
        can.Message(arbitration_id=f.message_id, is_extended_id=True, data=bytes(f.bytes))
        for f in transfer.to_frames()
    ]


def with_data(msg: can.Message, data: bytes) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=True, data=data)


# -- float16 model ---------------------------------------------------------------------------


def test_float16_step_matches_numpy_spacing() -> None:
    for x in (9.80665, 8.0, 15.99, 16.0, 0.3, -11.2, 1e-6):
        assert float16_step(x) == float(np.spacing(np.float16(abs(x)))), x
    assert float16_step(G_MPS2) == 2.0**-7  # 7.8 mm/s² near 1 g, the issue's ≈ 8 mm/s²


def test_effective_vrw_adds_q2_over_12_per_sample() -> None:
    # q = 2^-7 m/s² at 100 Hz: q/√(12·100) = 2.2553e-4 m/s²/√Hz = 0.022998 mg/√Hz
    extra_mg = 2.0**-7 / math.sqrt(1200.0) / G_MPS2 * 1e3
    assert 0.02299 < extra_mg < 0.02300
    got = effective_vrw_mg_per_rthz(1.0, 2.0**-7, 100.0)
    assert got == pytest.approx(math.sqrt(1.0 + extra_mg**2), rel=1e-12)
    assert 1.00026 < got < 1.00027
    # a low-noise IMU is where it matters: 0.02 mg/√Hz becomes ≈ 0.0305
    assert 0.0304 < effective_vrw_mg_per_rthz(0.02, 2.0**-7, 100.0) < 0.0306


# -- round trips -------------------------------------------------------------------------------


@pytest.mark.parametrize("axis", ["up", "down", "north", "east", "body_x", "body_z"])
def test_accel_round_trip_within_float16_resolution(axis: str, rng: np.random.Generator) -> None:
    enc, dec = codec(axis=axis), codec(axis=axis)
    accels = rng.uniform(-1.5, 1.5, 1500)
    errors = []
    for k, a in enumerate(accels):
        frames = enc.encode(AccelSample(T0_NS + k * 10_000_000, float(a), "sim"))
        assert len(frames) == 7  # a multi-frame transfer: 47-byte payload + CRC over 8-byte frames
        samples, reasons = feed(dec, frames, T0_NS + k)
        assert reasons == []
        assert len(samples) == 1 and samples[0].source == "dc"
        # the quantised component: the one carrying gravity on a vertical axis, else the accel
        carrier = a + G_MPS2 if axis in ("up", "down", "body_z") else a
        half_step = float16_step(carrier) / 2
        err = samples[0].accel_mps2 - a
        # + the float32 the value passes first on its way to float16 (half a float32 step)
        assert abs(err) <= half_step + 1e-6, (a, err)
        errors.append(err / float16_step(carrier))
    e = np.asarray(errors)
    # rounding, not truncation: the error is centred and uniform in ±q/2 (variance q²/12)
    assert abs(e.mean()) < 0.02
    assert 0.9 < 12 * np.mean(e**2) < 1.1
    assert 0.45 < np.abs(e).max() <= 0.5 + 1e-3
    assert dec.counters["messages.RawIMU"] == len(accels)


def test_quantisation_error_is_what_float16_makes(rng: np.random.Generator) -> None:
    # vertical: f_z = -(a + g) to float32 then float16, a back = -f_z - g: numpy's rounding
    enc, dec = codec(), codec()
    for k, a in enumerate(rng.uniform(-3, 3, 200)):
        (sample,), _ = feed(dec, enc.encode(AccelSample(T0_NS + k, float(a))))
        expected = -float(np.float16(np.float32(-(a + G_MPS2)))) - G_MPS2
        assert sample.accel_mps2 == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    ("axis", "bearing", "tol_m"),
    [("up", 0.0, 5e-4), ("down", 0.0, 5e-4), ("north", 30.0, 2e-3), ("east", -120.0, 2e-3)],
)
def test_fix_round_trip(axis: str, bearing: float, tol_m: float, rng: np.random.Generator) -> None:
    table = {"axis": axis, "line_bearing_deg": bearing, "line_origin": [47.4, 8.5]}
    enc, dec = codec(**table), codec(**table)
    for k in range(200):
        p = float(rng.uniform(-5000, 5000))
        std = float(rng.uniform(0.05, 20))
        frames = enc.encode(PositionFix(T0_NS + k * 10**9, p, std))
        assert len(frames) >= 6
        (fix,), reasons = feed(dec, frames, T0_NS + k)
        assert reasons == []
        # mm heights; 1e-8° lat/lon ≈ 1.1 mm; float16 variance: relative 2^-11 → σ 2^-12
        assert abs(fix.position_m - p) <= tol_m
        assert abs(fix.std_m / std - 1) <= 2.0**-12
        assert fix.std_m != std or std in (0.5, 1.0, 2.0, 4.0)  # quantised, not passed through


def test_encode_ignores_truth_and_numbers_transfers() -> None:
    enc, dec = codec(), codec()
    assert enc.encode(Truth(0, 1.0, 0.0, 0.0, 0.0)) == []
    ids = []
    for k in range(40):
        frames = enc.encode(AccelSample(T0_NS + k, 0.0))
        ids.append(frames[0].data[-1] & 0x1F)
        assert frames[0].arbitration_id & 0x7F == EMULATOR_NODE_ID
        assert (frames[0].arbitration_id >> 8) & 0xFFFF == 1003
        assert frames[0].timestamp == pytest.approx((T0_NS + k) / 1e9)
        feed(dec, frames)
    assert ids == [k % 32 for k in range(40)]
    assert dec.counters["lost_transfers"] == 0
    assert codec(node_id=7).encode(AccelSample(0, 0.0))[0].arbitration_id & 0x7F == 7


def test_fix2_covariance_projected_on_axis() -> None:
    # full 6x6 with off-diagonal N-E terms: σ² along bearing b = uᵀPu, u = (cos b, sin b, 0)
    p_ne = [[4.0, 1.5, 0.25], [1.5, 9.0, -0.5], [0.25, -0.5, 16.0]]
    full = [[0.0] * 6 for _ in range(6)]
    for i in range(3):
        for j in range(3):
            full[i][j] = p_ne[i][j]
    for i in range(3, 6):
        full[i][i] = 0.01
    variants = {
        36: [full[i][j] for i in range(6) for j in range(6)],
        21: [full[i][j] for i in range(6) for j in range(i, 6)],
    }
    for bearing in (0.0, 30.0, 90.0):
        b = math.radians(bearing)
        u = (math.cos(b), math.sin(b), 0.0)
        expected = math.sqrt(sum(u[i] * p_ne[i][j] * u[j] for i in range(3) for j in range(3)))
        for n, cov in variants.items():
            fix = dronecan.uavcan.equipment.gnss.Fix2()
            fix.status = 3
            fix.covariance = cov
            dec = codec(axis="north", line_bearing_deg=bearing)
            (out,), reasons = feed(dec, frames_of(fix, 9))
            assert reasons == [], n
            assert out.std_m == pytest.approx(expected, rel=1e-3), (n, bearing)
    # vertical: the D variance; scalar covariance (1 element) and the diagonal (6)
    for cov, std in (([16.0], 4.0), ([4.0, 9.0, 16.0, 0.0, 0.0, 0.0], 4.0)):
        fix = dronecan.uavcan.equipment.gnss.Fix2()
        fix.status = 3
        fix.height_msl_mm = 123456
        fix.height_ellipsoid_mm = 170000  # not the one used: MSL is
        fix.covariance = cov
        (out,), _ = feed(codec(axis="up"), frames_of(fix, 9))
        assert out.std_m == std and out.position_m == 123.456
        (out,), _ = feed(codec(axis="down"), frames_of(fix, 9))
        assert out.position_m == -123.456


def test_fix2_without_covariance_uses_position_std_m_and_bad_ones_are_rejected() -> None:
    fix = dronecan.uavcan.equipment.gnss.Fix2()
    fix.status = 3
    (out,), _ = feed(codec(position_std_m=3.5), frames_of(fix, 9))
    assert out.std_m == 3.5
    fix.covariance = [1.0] * 5
    assert feed(codec(), frames_of(fix, 9)) == ([], ["bad_covariance"])
    fix.covariance = [1.0, 1.0, 0.0, 1.0, 1.0, 1.0]  # zero vertical variance
    assert feed(codec(), frames_of(fix, 9)) == ([], ["bad_covariance"])
    assert feed(codec(axis="north"), frames_of(fix, 9))[1] == []  # horizontal is fine
    fix.status = 2  # 2D fix: no altitude
    assert feed(codec(), frames_of(fix, 9)) == ([], ["no_fix"])
    assert len(feed(codec(axis="north"), frames_of(fix, 9))[0]) == 1
    fix.status = 0
    assert feed(codec(axis="north"), frames_of(fix, 9)) == ([], ["no_fix"])


def test_integrated_acceleration_is_float32_not_float16() -> None:
    imu = dronecan.uavcan.equipment.ahrs.RawIMU()
    imu.integration_interval = 0.01
    imu.accelerometer_integral = [0.0, 0.0, -(G_MPS2 + 0.12345) * 0.01]
    imu.accelerometer_latest = [0.0, 0.0, -5.0]  # ignored when the integral is there
    c = codec()
    (out,), _ = feed(c, frames_of(imu, 9))
    assert abs(out.accel_mps2 - 0.12345) < 1e-5  # float32 over 0.01 s: ~1e-6, float16 would be 4e-3
    assert not any("float16" in e for e in c.events)


def test_stamps_from_arrival_or_message_timestamp() -> None:
    enc = codec()
    frames = enc.encode(AccelSample(T0_NS + 123_456_000, 0.5))
    (out,), _ = feed(codec(), frames, arrival_ns=42)
    assert out.stamp_ns == 42
    (out,), _ = feed(codec(stamp_signal="timestamp"), frames, arrival_ns=42)
    assert out.stamp_ns == T0_NS + 123_456_000
    zero = codec().encode(AccelSample(0, 0.5))
    assert feed(codec(stamp_signal="timestamp"), zero) == ([], ["no_timestamp"])


def test_transfer_stamp_is_its_first_frame_arrival() -> None:
    frames = codec().encode(AccelSample(T0_NS, 0.5))
    dec = codec()
    out = []
    for k, f in enumerate(frames):
        out += dec.decode(f, 1000 + k)
    assert [s.stamp_ns for s in out] == [1000]


def test_attitude_from_solution_and_level_assumption() -> None:
    roll, pitch = math.radians(20.0), math.radians(-35.0)
    c_bn = dcm_from_euler(roll, pitch, math.radians(50.0))
    a_up = 0.8
    # body specific force of a tilted vehicle accelerating up by a_up: f_b = C_bnᵀ (a_ned - g)
    a_ned = (0.0, 0.0, -a_up - G_MPS2)
    f_b = [sum(c_bn[i][j] * a_ned[i] for i in range(3)) for j in range(3)]
    assert kinematic_accel_mps2((f_b[0], f_b[1], f_b[2]), c_bn, "up") == pytest.approx(a_up)
    imu = dronecan.uavcan.equipment.ahrs.RawIMU()
    imu.accelerometer_latest = f_b
    # quaternion of C_bn (w, x, y, z), sent as xyzw
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(math.radians(25.0)), math.sin(math.radians(25.0))
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    sol = dronecan.uavcan.equipment.ahrs.Solution()
    sol.orientation_xyzw = [x, y, z, w]

    auto = codec()
    (before,), _ = feed(auto, frames_of(imu, 9, 0))
    assert sum("level" in e for e in auto.events) == 1
    assert feed(auto, frames_of(sol, 9, 0)) == ([], [])
    (after,), _ = feed(auto, frames_of(imu, 9, 1))
    (again,), _ = feed(auto, frames_of(imu, 9, 2))
    # float16 quaternion and force: ~1e-3 rad, ~8 mm/s²
    assert abs(after.accel_mps2 - a_up) < 0.03
    # level is wrong by what the tilt predicts (≈ g(1 - cos θ), here several m/s²)
    assert abs(before.accel_mps2 - a_up) > 1.0
    assert sum("level" in e for e in auto.events) == 1  # once
    assert auto.counters["messages.Solution"] == 1 and again.accel_mps2 == after.accel_mps2

    level = codec(attitude="level")
    feed(level, frames_of(sol, 9, 0))
    (lev,), _ = feed(level, frames_of(imu, 9, 1))
    assert lev.accel_mps2 == before.accel_mps2
    assert any('attitude = "level"' in e for e in level.events)
    # another node's attitude does not apply to node 9's IMU
    other = codec()
    feed(other, frames_of(sol, 10, 0))
    (o,), _ = feed(other, frames_of(imu, 9, 0))
    assert o.accel_mps2 == before.accel_mps2

    sol.orientation_xyzw = [0.0, 0.0, 0.0, 0.0]
    assert rejections(codec(), frames_of(sol, 9)) == [
        ("bad_attitude", "Solution from node 9: quaternion (0.0, 0.0, 0.0, 0.0) has no direction")
    ]


# -- reassembly and bad transfers ------------------------------------------------------------


def test_interleaved_transfers_of_two_nodes_reassemble() -> None:
    a = codec().encode(AccelSample(T0_NS, 0.25))
    b = codec(node_id=43).encode(PositionFix(T0_NS, 7.0, 1.0))
    mixed: list[can.Message] = []
    for k in range(max(len(a), len(b))):
        mixed += a[k : k + 1] + b[k : k + 1]
    dec = codec()
    samples, reasons = feed(dec, mixed)
    assert reasons == []
    kinds = sorted(type(s).__name__ for s in samples)
    assert kinds == ["AccelSample", "PositionFix"]
    fix = next(s for s in samples if isinstance(s, PositionFix))
    assert fix.position_m == 7.0 and fix.std_m == 1.0


def _accel_transfers(n: int) -> list[list[can.Message]]:
    enc = codec()
    return [enc.encode(AccelSample(T0_NS + k * 10**7, 0.1 * k)) for k in range(n)]


def test_crc_error_counted_and_next_transfer_decodes() -> None:
    t = _accel_transfers(2)
    bad = list(t[0])
    data = bytearray(bad[3].data)
    data[0] ^= 0x10
    bad[3] = with_data(bad[3], bytes(data))
    samples, reasons = feed(dec := codec(), bad + t[1])
    assert reasons == ["crc"]
    assert len(samples) == 1 and samples[0].accel_mps2 == pytest.approx(0.1, abs=4e-3)
    assert dec.counters["messages.RawIMU"] == 1


def test_toggle_error_counts_once_and_swallows_the_rest() -> None:
    t = _accel_transfers(2)
    bad = list(t[0])
    data = bytearray(bad[2].data)
    data[-1] ^= 0x20
    bad[2] = with_data(bad[2], bytes(data))
    samples, reasons = feed(dec := codec(), bad + t[1])
    assert reasons == ["toggle"]
    assert len(samples) == 1
    assert dec.counters["discarded_frames"] == len(bad) - 1  # every frame but the bad one
    # a first frame with its toggle set
    first = bytearray(t[0][0].data)
    first[-1] |= 0x20
    samples, reasons = feed(codec(), [with_data(t[0][0], bytes(first)), *t[0][1:], *t[1]])
    assert reasons == ["toggle"] and len(samples) == 1


def test_frame_of_another_transfer_id_rejected_transfer_kept() -> None:
    t = _accel_transfers(3)
    stray = bytearray(t[2][3].data)  # transfer 2's middle frame inside transfer 0
    samples, reasons = feed(
        dec := codec(), [*t[0][:3], with_data(t[2][3], bytes(stray)), *t[0][3:]]
    )
    assert reasons == ["transfer_id"]
    assert len(samples) == 1 and samples[0].accel_mps2 == pytest.approx(0.0, abs=4e-3)
    assert dec.counters["messages.RawIMU"] == 1


def test_truncated_and_headless_transfers() -> None:
    t = _accel_transfers(4)
    # transfer 0 loses its last frame; transfer 2 loses its first; 1 and 3 are whole
    frames = [*t[0][:-1], *t[1], *t[2][1:], *t[3]]
    samples, reasons = feed(dec := codec(), frames)
    assert reasons == ["truncated_transfer", "missing_start"]
    assert [round(s.accel_mps2, 1) for s in samples] == [0.1, 0.3]
    assert dec.counters["discarded_frames"] == len(t[2]) - 2
    # transfers 0 and 2 never completed: the ids go 1, 3: one transfer id gap
    assert dec.counters["lost_transfers"] == 1


def test_lost_transfers_counted_from_transfer_id_gaps() -> None:
    t = _accel_transfers(40)
    kept = [t[k] for k in range(40) if k not in (5, 6, 7, 20)]
    samples, reasons = feed(dec := codec(), [f for tr in kept for f in tr])
    assert reasons == [] and len(samples) == 36
    assert dec.counters["lost_transfers"] == 4


def test_too_long_transfer_and_empty_frames() -> None:
    t = _accel_transfers(1)[0]
    middle = t[1]
    frames = [t[0]]
    for k in range(80):
        toggle = 0x20 if k % 2 == 0 else 0x00
        frames.append(with_data(middle, bytes(middle.data[:-1]) + bytes([toggle])))
    frames.append(t[-1])
    samples, reasons = feed(codec(), frames)
    assert reasons == ["transfer_too_long"] and samples == []
    empty = with_data(t[0], b"")
    assert feed(codec(), [empty]) == ([], ["empty_frame"])


def test_payload_too_short_for_its_type_is_malformed() -> None:
    # a single-frame "RawIMU" of 3 bytes: valid tail, no CRC, but not a RawIMU
    frame = can.Message(arbitration_id=0x1003EB09, is_extended_id=True, data=b"\x01\x02\x03\xc0")
    assert feed(codec(), [frame]) == ([], ["malformed_transfer"])


def test_not_for_us_is_ignored_and_counted() -> None:
    dec = codec(node_id=42)
    ours = codec(node_id=42).encode(AccelSample(T0_NS, 0.5))
    theirs = codec(node_id=43).encode(AccelSample(T0_NS, 0.5))
    samples, reasons = feed(dec, theirs)
    assert samples == [] and reasons == []
    assert dec.counters["ignored.node_43"] == len(theirs)
    samples, _ = feed(dec, ours)
    assert len(samples) == 1
    other = [
        can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00\xc0"),
        can.Message(arbitration_id=0x1001552A, is_extended_id=True, data=b"\x00\xc0"),  # dtid 341
        can.Message(arbitration_id=0x1E01AA8A, is_extended_id=True, data=b"\x00\xc0"),  # service
        can.Message(arbitration_id=0x1003EB00, is_extended_id=True, data=b"\x00\xc0"),  # anonymous
        can.Message(arbitration_id=0x1003EB2A, is_extended_id=True, is_remote_frame=True),
    ]
    assert feed(dec, other) == ([], [])
    for kind in ("standard_id", "dtid_341", "service", "anonymous", "remote"):
        assert dec.counters[f"ignored.{kind}"] == 1, kind
    assert dec.counters["ignored"] == len(theirs) + len(other)
    err = can.Message(arbitration_id=0x20000004, is_extended_id=True, is_error_frame=True)
    assert feed(dec, [err]) == ([], ["error_frame"])


# -- the aid option: Fix2.ned_velocity, RawIMU.integration_interval (issue 19) --------------
def _fix2(v_down: float, cov: list[float]) -> Any:
    fix = dronecan.uavcan.equipment.gnss.Fix2()
    fix.status = 3
    fix.height_msl_mm = 123456
    fix.ned_velocity = [0.5, -0.25, v_down]
    fix.covariance = cov
    return fix


def test_fix2_ned_velocity_is_the_vertical_velocity_with_its_own_variance() -> None:
    p_v = [[4.0, 1.5, 0.25], [1.5, 9.0, -0.5], [0.25, -0.5, 16.0]]  # position block
    v_v = [[0.04, 0.01, 0.0], [0.01, 0.09, 0.02], [0.0, 0.02, 0.16]]  # velocity block: σd 0.4
    full = [[0.0] * 6 for _ in range(6)]
    for i in range(3):
        for j in range(3):
            full[i][j], full[3 + i][3 + j] = p_v[i][j], v_v[i][j]
    encodings = {
        36: [full[i][j] for i in range(6) for j in range(6)],
        21: [full[i][j] for i in range(6) for j in range(i, 6)],
        6: [4.0, 9.0, 16.0, 0.04, 0.09, 0.16],
    }
    for n, cov in encodings.items():
        (pos, vel), reasons = feed(
            codec(aid=["gps", "gps_velocity"]), frames_of(_fix2(1.25, cov), 9)
        )
        assert reasons == [] and type(pos) is PositionFix and type(vel) is VelocityFix, n
        assert (pos.std_m, vel.std_mps) == (pytest.approx(4.0), pytest.approx(0.4, rel=1e-3)), (
            n
        )  # float16
        assert vel.velocity_mps == pytest.approx(-1.25)  # NED down 1.25 m/s: up -1.25
    (vel,), _ = feed(codec(aid="gps_velocity", axis="down"), frames_of(_fix2(1.25, [16.0]), 9))
    assert (vel.velocity_mps, vel.std_mps) == (pytest.approx(1.25), 4.0)  # scalar: every σ²
    (vel,), _ = feed(codec(aid="gps_velocity", velocity_std_mps=0.7), frames_of(_fix2(-2.0, []), 9))
    assert (vel.velocity_mps, vel.std_mps) == (pytest.approx(2.0), 0.7)
    (only,), _ = feed(codec(), frames_of(_fix2(1.25, []), 9))  # default: the position, as before
    assert type(only) is PositionFix
    with pytest.raises(ConfigError, match="protocol 'dbc' carries 'gps' only"):
        parse_can_options({"protocol": "dbc", "aid": ["gps", "gps_velocity"]}, "x")
    with pytest.raises(ConfigError, match="axis must be up or down"):
        parse_can_options({"protocol": "dronecan", "aid": "gps_velocity", "axis": "east"}, "x")


def test_raw_imu_integration_interval_is_the_span_of_a_decimated_stream() -> None:
    c = codec()
    spans = []
    for k, (dt_s, interval_s) in enumerate(((0.0, 0.004), (0.1, 0.004), (0.2, 0.01), (0.21, 0.01))):
        imu = dronecan.uavcan.equipment.ahrs.RawIMU()
        imu.integration_interval = interval_s
        imu.accelerometer_integral = [0.0, 0.0, -G_MPS2 * interval_s]
        (out,), _ = feed(c, frames_of(imu, 9, transfer_id=k), T0_NS + round(dt_s * 1e9))
        spans.append(out.span_s)
    # first: no previous sample; 4 ms of a 100 ms interval; 10 ms of 100 ms; 10 ms of 10 ms
    assert spans == [0.0, pytest.approx(0.004), pytest.approx(0.01), 0.0]


# -- exact texts, bounds and the paths the round trips do not take ---------------------------


def rejections(
    c: DronecanCodec, frames: list[can.Message], arrival_ns: int = T0_NS
) -> list[tuple[str, str]]:
    """Decode every frame; the (reason, message) of each rejection, in order."""
    out: list[tuple[str, str]] = []
    for frame in frames:
        try:
            c.decode(frame, arrival_ns)
        except DecodeError as exc:
            out.append((exc.reason, str(exc)))
    return out


def fd_frames_of(payload: Any, node: int, transfer_id: int = 0) -> list[can.Message]:
    """A CAN FD transfer (64-byte frames, no tail array optimisation), as dronecan sends it."""
    transfer = Transfer(
        transfer_id=transfer_id,
        source_node_id=node,
        payload=payload,
        transfer_priority=16,
        canfd=True,
    )
    return [
        can.Message(
            arbitration_id=f.message_id, is_extended_id=True, is_fd=True, data=bytes(f.bytes)
        )
        for f in transfer.to_frames()
    ]


def with_tail(msg: can.Message, tail: int) -> can.Message:
    return with_data(msg, bytes(msg.data[:-1]) + bytes([tail]))


def decoded(frames: list[can.Message]) -> Any:
    """The payload of an emulator transfer, decoded by the dronecan package alone."""
    transfer = Transfer()
    transfer.from_frames([Frame(f.arbitration_id, bytes(f.data)) for f in frames])
    return transfer.payload


def _imu(latest: list[float], usec: int = 0) -> Any:
    imu = dronecan.uavcan.equipment.ahrs.RawIMU()
    imu.timestamp.usec = usec
    imu.accelerometer_latest = latest
    return imu


def test_float16_step_below_the_normal_range_is_the_subnormal_spacing() -> None:
    for x in (2.0**-14, 2.0**-14.5, 2.0**-15, 4e-5, 1e-7):
        assert float16_step(x) == float(np.spacing(np.float16(x))) == 2.0**-24, x
    assert float16_step(2.0**-13.5) == 2.0**-24  # [2^-14, 2^-13): the smallest normal step
    assert float16_step(2.0**-13) == 2.0**-23


def test_frame_rejections_name_the_type_the_node_and_the_transfer() -> None:
    t = _accel_transfers(3)
    # a frame without a tail byte
    assert rejections(codec(), [with_data(t[0][0], b"")]) == [
        ("empty_frame", "DroneCAN frame 0x1003eb2a without a tail byte")
    ]
    # the last frame lost: the next transfer's first frame tells
    assert rejections(codec(), [*t[0][:-1], t[1][0]]) == [
        ("truncated_transfer", "RawIMU transfer 0 from node 42 truncated after 6 frames")
    ]
    assert rejections(codec(), t[0][1:2]) == [
        ("missing_start", "RawIMU frame from node 42 without its transfer's first frame")
    ]
    assert rejections(codec(), [*t[0][:3], t[2][3]]) == [
        ("transfer_id", "RawIMU frame with transfer id 2 inside transfer 0 from node 42")
    ]
    bad = with_tail(t[0][2], t[0][2].data[-1] ^ 0x20)
    assert rejections(codec(), [*t[0][:2], bad]) == [
        ("toggle", "RawIMU transfer 0 from node 42: toggle bit wrong on frame 2")
    ]
    first = with_tail(t[1][0], t[1][0].data[-1] | 0x20)
    assert rejections(codec(), [first]) == [
        ("toggle", "RawIMU transfer 1 from node 42: toggle bit set on its first frame")
    ]
    malformed = can.Message(
        arbitration_id=0x1003EB09, is_extended_id=True, data=b"\x01\x02\x03\xc0"
    )
    assert rejections(codec(), [malformed]) == [
        (
            "malformed_transfer",
            "RawIMU from node 9: payload does not decode "
            "(ValueError: Not enough bits; need 56 but got 24)",
        )
    ]
    crc = list(t[0])
    crc[3] = with_data(crc[3], bytes([crc[3].data[0] ^ 0x10, *crc[3].data[1:]]))
    ((reason, text),) = rejections(codec(), crc)
    assert reason == "crc"
    assert text.startswith("RawIMU from node 42: CRC mismatch: expected ")
    assert text.endswith("(DTID 1003)")


def test_transfer_of_64_frames_is_checked_and_the_65th_frame_makes_it_too_long() -> None:
    t = _accel_transfers(1)[0]
    start, middle, last = t[0], t[1], t[-1]

    def transfer(n_frames: int) -> list[can.Message]:
        frames = [start]
        for k in range(1, n_frames - 1):
            frames.append(with_tail(middle, 0x20 if k % 2 else 0x00))
        end_toggle = 0x20 if (n_frames - 1) % 2 else 0x00
        return [*frames, with_tail(last, 0x40 | end_toggle)]

    # 64 frames: complete, its CRC (over a payload of repeated frames) is what fails
    dec = codec()
    assert [r for r, _ in rejections(dec, transfer(64))] == ["crc"]
    assert dec.counters["discarded_frames"] == 0
    # 65: the 64th frame without an end is one too many, the 65th is swallowed
    assert rejections(dec := codec(), transfer(65)) == [
        ("transfer_too_long", "RawIMU transfer 0 from node 42 longer than 64 frames")
    ]
    assert dec.counters["discarded_frames"] == 1


def test_discarded_frames_add_up_over_several_bad_transfers() -> None:
    t = _accel_transfers(2)
    frames = []
    for tr in t:
        frames += [*tr[:2], with_tail(tr[2], tr[2].data[-1] ^ 0x20), *tr[3:]]
    samples, reasons = feed(dec := codec(), frames)
    assert samples == [] and reasons == ["toggle", "toggle"]
    assert dec.counters["discarded_frames"] == 2 * (len(t[0]) - 1)


def test_first_frame_with_toggle_set_after_a_truncated_transfer_is_a_toggle_error() -> None:
    t = _accel_transfers(3)
    first = with_tail(t[1][0], t[1][0].data[-1] | 0x20)
    samples, reasons = feed(dec := codec(), [*t[0][:-1], first, *t[1][1:], *t[2]])
    assert reasons == ["toggle"]
    assert [round(s.accel_mps2, 1) for s in samples] == [0.2]
    assert dec.counters["discarded_frames"] == len(t[1]) - 1


def test_transfer_after_a_truncated_one_is_stamped_with_its_own_first_frame() -> None:
    t = _accel_transfers(2)
    dec, out, reasons = codec(), [], []
    for k, frame in enumerate([*t[0][:-1], *t[1]]):
        try:
            out += dec.decode(frame, 1000 + k)
        except DecodeError as exc:
            reasons.append(exc.reason)
    assert reasons == ["truncated_transfer"]
    assert [s.stamp_ns for s in out] == [1000 + len(t[0]) - 1]


def test_lost_transfers_are_counted_per_data_type_and_per_node() -> None:
    imu9, imu10 = codec(node_id=9), codec(node_id=10)
    fix9 = codec(node_id=9)
    for k in range(10):  # node 9's Fix2 transfer ids run 10, 11, 12: their own count
        fix9.encode(PositionFix(T0_NS + k, 1.0, 1.0))
    frames: list[can.Message] = []
    for k in range(3):
        frames += imu9.encode(AccelSample(T0_NS + k, 0.0))
        frames += fix9.encode(PositionFix(T0_NS + k, 1.0, 1.0))
        frames += imu10.encode(AccelSample(T0_NS + k, 0.0))
        imu10.encode(AccelSample(T0_NS + k, 0.0))  # node 10 skips every other transfer id
    samples, reasons = feed(dec := codec(), frames)
    assert reasons == [] and len(samples) == 9
    # node 9's RawIMU 0, 1, 2 and Fix2 10, 11, 12; node 10's RawIMU 0, 2, 4: two lost
    assert dec.counters["lost_transfers"] == 2
    assert dec.missed == 1


def test_can_fd_transfers_decode_without_tail_array_optimisation() -> None:
    # RawIMU in one 64-byte frame, a full-covariance Fix2 in two
    fix = dronecan.uavcan.equipment.gnss.Fix2()
    fix.status = 3
    fix.height_msl_mm = 2500
    fix.covariance = [0.0] * 36
    fix.covariance[14] = 6.25  # D variance in the 6x6
    fix.covariance[35] = 0.01
    frames = fd_frames_of(fix, 9, 3)
    assert len(frames) == 2
    (out,), reasons = feed(dec := codec(), frames, 77)
    assert reasons == []
    assert (out.stamp_ns, out.position_m, out.std_m, out.source) == (77, 2.5, 2.5, "dc")
    assert dec.counters["messages.Fix2"] == 1
    # single-frame RawIMUs: stamped, counted, their transfer ids followed
    dec = codec()
    out = []
    for tid, arrival in ((0, 500), (5, 600)):
        frames = fd_frames_of(_imu([0.0, 0.0, -G_MPS2 - 0.5]), 9, tid)
        assert len(frames) == 1
        out += dec.decode(frames[0], arrival)
    assert [(s.stamp_ns, s.source) for s in out] == [(500, "dc"), (600, "dc")]
    assert [s.accel_mps2 for s in out] == [pytest.approx(0.5, abs=4e-3)] * 2
    assert dec.counters["lost_transfers"] == 4 and dec.counters["messages.RawIMU"] == 2
    # a single-frame Fix2 names its node when it has no fix
    fix.status = 0
    fix.covariance = []
    assert rejections(codec(axis="north"), fd_frames_of(fix, 9)) == [
        ("no_fix", "Fix2 from node 9 has status 0: no 2D fix")
    ]


def test_a_whole_transfer_ends_the_swallowing_of_a_headless_one() -> None:
    t = _accel_transfers(1)[0]
    single = fd_frames_of(_imu([0.0, 0.0, -G_MPS2]), EMULATOR_NODE_ID, 1)
    samples, reasons = feed(codec(), [t[1], *single, t[2]])
    assert reasons == ["missing_start", "missing_start"]
    assert len(samples) == 1


def test_float16_event_once_with_the_step_of_the_largest_component() -> None:
    def event_of(latest: list[float]) -> list[str]:
        c = codec()
        feed(c, frames_of(_imu(latest), 9, 0))
        feed(c, frames_of(_imu(latest), 9, 1))
        return [e for e in c.events if "float16" in e]

    text = (
        "dc: RawIMU acceleration is float16 (accelerometer_latest): steps of {q} mm/s² near 1 g, "
        "quantisation noise σ = q/√12 = {s} mm/s² per sample"
    )
    # at least 1 g is taken: a vehicle at rest has |f| = g on some axis
    assert event_of([0.0, 0.0, 0.0]) == [text.format(q="7.81", s="2.26")]
    assert event_of([0.0, 0.0, -G_MPS2]) == [text.format(q="7.81", s="2.26")]
    # 16 ≤ |f| < 32: q = 2^-6, on whichever component it is
    for latest in ([20.0, 0.0, -G_MPS2], [0.0, -20.0, -G_MPS2], [0.0, 0.0, -20.0]):
        assert event_of(latest) == [text.format(q="15.62", s="4.51")], latest


def test_level_event_once_with_why() -> None:
    for table, why in (
        ({}, "no uavcan.equipment.ahrs.Solution from the node yet"),
        ({"attitude": "level"}, 'attitude = "level"'),
    ):
        c = codec(**table)
        feed(c, frames_of(_imu([0.0, 0.0, -G_MPS2]), 9, 0))
        feed(c, frames_of(_imu([0.0, 0.0, -G_MPS2]), 9, 1))
        assert [e for e in c.events if "level" in e] == [
            f"dc: RawIMU mapped to up with the vehicle taken as level ({why})"
        ]


def test_integrated_acceleration_on_each_body_axis_and_a_bearing() -> None:
    imu = dronecan.uavcan.equipment.ahrs.RawIMU()
    imu.integration_interval = 0.01
    imu.accelerometer_integral = [0.005, -0.0125, -G_MPS2 * 0.01]  # f = (0.5, -1.25, -g)
    for table, expected in (
        ({"axis": "body_x"}, 0.5),
        ({"axis": "body_y"}, -1.25),
        ({"axis": "north", "line_bearing_deg": 30.0}, 0.5 * math.cos(math.pi / 6) - 0.625),
    ):
        (out,), reasons = feed(codec(**table), frames_of(imu, 9))
        assert reasons == []
        assert out.accel_mps2 == pytest.approx(expected, abs=1e-5), table


def test_acceleration_at_the_float16_maximum_is_out_of_range() -> None:
    below = float(np.nextafter(np.float16(65504.0), np.float16(0.0)))  # 65472
    (out,), reasons = feed(codec(axis="body_x"), frames_of(_imu([below, 0.0, -G_MPS2]), 9))
    assert reasons == [] and out.accel_mps2 == pytest.approx(below, abs=1e-9)
    assert rejections(codec(), frames_of(_imu([65504.0, 0.0, -G_MPS2]), 9)) == [
        ("out_of_range", "RawIMU acceleration (65504.0, 0.0, -9.8046875) not finite")
    ]
    imu = dronecan.uavcan.equipment.ahrs.RawIMU()
    imu.integration_interval = 0.01
    imu.accelerometer_integral = [700.0, 0.0, 0.0]  # 70000 m/s²: finite, beyond float16
    assert [r for r, _ in rejections(codec(), frames_of(imu, 9))] == ["out_of_range"]


def test_span_is_the_whole_interval_at_exactly_0_8_of_the_time_since_the_last_sample() -> None:
    spans = {}
    for dt_ns in (625_000_000, 625_000_001):  # 0.8 × 625 ms = the 0.5 s interval, then just over
        c = codec()
        imu = dronecan.uavcan.equipment.ahrs.RawIMU()
        imu.integration_interval = 0.5
        imu.accelerometer_integral = [0.0, 0.0, -G_MPS2 * 0.5]
        feed(c, frames_of(imu, 9, 0), T0_NS)
        (out,), _ = feed(c, frames_of(imu, 9, 1), T0_NS + dt_ns)
        spans[dt_ns] = out.span_s
    assert spans == {625_000_000: 0.0, 625_000_001: 0.5}


def test_no_timestamp_messages_name_the_type() -> None:
    fix = _fix2(0.5, [])
    assert rejections(codec(stamp_signal="timestamp"), frames_of(_imu([0.0, 0.0, -G_MPS2]), 9)) == [
        ("no_timestamp", "RawIMU without a timestamp (0: not synchronised)")
    ]
    for aid in ("gps", "gps_velocity"):
        assert rejections(codec(stamp_signal="timestamp", aid=aid), frames_of(fix, 9)) == [
            ("no_timestamp", "Fix2 without a timestamp (0: not synchronised)")
        ], aid


def test_fix_fields_with_and_without_covariance() -> None:
    for cov, std in (([], 3.5), ([16.0], 4.0)):
        (fix,), _ = feed(codec(position_std_m=3.5), frames_of(_fix2(0.5, cov), 9), 4242)
        assert (fix.stamp_ns, fix.position_m, fix.std_m, fix.source) == (4242, 123.456, std, "dc")
        fix2 = _fix2(0.5, cov)
        fix2.timestamp.usec = 1_234_567
        (fix,), _ = feed(codec(stamp_signal="timestamp"), frames_of(fix2, 9), 4242)
        assert fix.stamp_ns == 1_234_567_000


def test_fix_rejections_and_their_texts() -> None:
    fix = _fix2(0.5, [])
    fix.status = 2
    for axis in ("up", "down", "body_z"):
        assert rejections(codec(axis=axis), frames_of(fix, 9)) == [
            ("no_fix", "Fix2 from node 9 has status 2: no 3D fix")
        ], axis
    fix.status = 1
    for axis in ("north", "body_x", "body_y"):
        assert rejections(codec(axis=axis), frames_of(fix, 9)) == [
            ("no_fix", "Fix2 from node 9 has status 1: no 2D fix")
        ], axis
    assert rejections(codec(), frames_of(_fix2(0.5, [1.0] * 5), 9)) == [
        ("bad_covariance", "Fix2 covariance of 5 elements (expected 0, 1, 6, 21 or 36)")
    ]
    assert rejections(codec(), frames_of(_fix2(0.5, [1.0, 1.0, 0.0, 1.0, 1.0, 1.0]), 9)) == [
        ("bad_covariance", "Fix2 position variance 0.0 along up")
    ]


def test_fix_on_body_axes_is_the_line_and_the_depth() -> None:
    # body_x: the line at the bearing, body_y: 90° to its right, body_z: the depth
    origin = {"line_origin": [47.4, 8.5], "line_bearing_deg": 30.0}
    for nav, body in (("north", "body_x"), ("east", "body_y"), ("down", "body_z")):
        frames = codec(axis=nav, **origin).encode(PositionFix(T0_NS, 321.0, 2.0))
        (ref,), _ = feed(codec(axis=nav, **origin), frames)
        (out,), reasons = feed(codec(axis=body, **origin), frames)
        assert reasons == [], body
        assert out.position_m == ref.position_m == pytest.approx(321.0, abs=2e-3), body
    # σ² = uᵀPu with u the body axis's NED direction: diagonal N 4, E 9, D 16
    cov = [4.0, 9.0, 16.0, 0.0, 0.0, 0.0]
    c30, s30 = math.cos(math.pi / 6) ** 2, math.sin(math.pi / 6) ** 2
    for axis, var in (
        ("body_x", 4.0 * c30 + 9.0 * s30),
        ("north", 4.0 * c30 + 9.0 * s30),
        ("body_y", 4.0 * s30 + 9.0 * c30),
        ("east", 4.0 * s30 + 9.0 * c30),
        ("body_z", 16.0),
    ):
        (out,), _ = feed(codec(axis=axis, line_bearing_deg=30.0), frames_of(_fix2(0.5, cov), 9))
        assert out.std_m == pytest.approx(math.sqrt(var), rel=1e-12), axis


def test_scalar_covariance_is_the_same_variance_along_any_bearing() -> None:
    for bearing in (30.0, 45.0, -120.0):
        for axis in ("north", "east"):
            (out,), _ = feed(
                codec(axis=axis, line_bearing_deg=bearing), frames_of(_fix2(0.5, [4.0]), 9)
            )
            assert out.std_m == pytest.approx(2.0, rel=1e-12), (axis, bearing)


def test_velocity_only_rejections_and_their_texts() -> None:
    vel = codec(aid="gps_velocity")
    fix = _fix2(0.5, [])
    fix.status = 2
    assert rejections(vel, frames_of(fix, 9)) == [
        ("no_fix", "Fix2 from node 9 has status 2: no 3D fix")
    ]
    assert rejections(codec(aid="gps_velocity"), frames_of(_fix2(0.5, [1.0] * 5), 9)) == [
        ("bad_covariance", "Fix2 covariance of 5 elements (expected 0, 1, 6, 21 or 36)")
    ]
    zero_down = [1.0, 1.0, 1.0, 0.04, 0.09, 0.0]
    assert rejections(codec(aid="gps_velocity"), frames_of(_fix2(0.5, zero_down), 9)) == [
        ("bad_covariance", "Fix2 velocity variance 0.0 (down)")
    ]


def test_vertical_velocity_bound_is_1000_mps_exclusive() -> None:
    (out,), reasons = feed(codec(aid="gps_velocity"), frames_of(_fix2(999.5, []), 9), 31)
    assert reasons == []
    assert (out.stamp_ns, out.velocity_mps, out.std_mps, out.source) == (31, -999.5, 0.5, "dc")
    for v_down in (1000.0, -1000.0, 1000.5):
        assert rejections(codec(aid="gps_velocity"), frames_of(_fix2(v_down, []), 9)) == [
            ("out_of_range", f"Fix2 vertical velocity {v_down} m/s")
        ], v_down


def test_velocity_stamp_from_the_message_and_its_source() -> None:
    fix = _fix2(-2.0, [1.0, 1.0, 1.0, 0.04, 0.09, 0.25])
    fix.timestamp.usec = 5_000_001
    (out,), _ = feed(codec(aid="gps_velocity", stamp_signal="timestamp"), frames_of(fix, 9), 7)
    assert (out.stamp_ns, out.velocity_mps, out.std_mps, out.source) == (
        5_000_001_000,
        2.0,
        0.5,
        "dc",
    )


def test_emulator_raw_imu_carries_the_axis_component_and_gravity() -> None:
    b = math.radians(30.0)
    for table, f in (
        ({"axis": "body_x"}, [0.75, 0.0, -G_MPS2]),
        ({"axis": "body_y"}, [0.0, 0.75, -G_MPS2]),
        ({"axis": "body_z"}, [0.0, 0.0, 0.75 - G_MPS2]),
        (
            {"axis": "north", "line_bearing_deg": 30.0},
            [0.75 * math.cos(b), 0.75 * math.sin(b), -G_MPS2],
        ),
        ({"axis": "up"}, [0.0, 0.0, -0.75 - G_MPS2]),
    ):
        frames = codec(**table).encode(AccelSample(T0_NS + 123_456_789, 0.75))
        imu = decoded(frames)
        assert list(imu.accelerometer_latest) == [float(np.float16(v)) for v in f], table
        assert float(imu.integration_interval) == 0.0
        assert int(imu.timestamp.usec) == (T0_NS + 123_456_789) // 1000


def test_emulator_fix2_fields() -> None:
    stamp = T0_NS + 123_456_789
    frames = codec(axis="north", line_origin=[47.4, 8.5]).encode(PositionFix(stamp, 0.0, 3.0))
    assert frames[0].timestamp == stamp / 1e9
    assert [(f.arbitration_id >> 24) & 0x1F for f in frames] == [16] * len(frames)  # priority
    fix = decoded(frames)
    assert int(fix.timestamp.usec) == stamp // 1000
    assert (int(fix.latitude_deg_1e8), int(fix.longitude_deg_1e8)) == (4_740_000_000, 850_000_000)
    assert int(fix.height_msl_mm) == int(fix.height_ellipsoid_mm) == 0
    assert (int(fix.status), int(fix.sats_used)) == (3, 12)
    assert list(fix.covariance) == [9.0, 9.0, 9.0] + [float(np.float16(0.01))] * 3


def test_a_whole_one_frame_transfer_after_a_truncated_one_gives_its_sample() -> None:
    # CAN FD: a Fix2 with its full covariance takes two frames and loses its last; the next
    # Fix2 fits one frame. Its fix comes out, and the truncation is still counted (beside it)
    big = dronecan.uavcan.equipment.gnss.Fix2()
    big.status = 3
    big.covariance = [1.0] * 36
    small = dronecan.uavcan.equipment.gnss.Fix2()
    small.status = 3
    small.height_msl_mm = 2000
    first, whole = fd_frames_of(big, 9, 3), fd_frames_of(small, 9, 4)
    assert (len(first), len(whole)) == (2, 1)
    dec = codec()
    samples, reasons = feed(dec, [first[0], *whole])
    assert reasons == []
    assert dec.take_rejections() == ["truncated_transfer"] and dec.take_rejections() == []
    ((fix,),) = ([s for s in samples if isinstance(s, PositionFix)],)
    assert fix.position_m == pytest.approx(2.0) and fix.source == "dc"
    # a truncation followed by a transfer that is not whole yet: raised, as before
    dec = codec()
    _, reasons = feed(dec, [first[0], first[0]])
    assert reasons == ["truncated_transfer"] and dec.take_rejections() == []
