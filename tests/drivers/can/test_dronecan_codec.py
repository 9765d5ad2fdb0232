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
from dronecan.transport import Transfer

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
from navkf.samples import AccelSample, PositionFix, Truth, VelocityFix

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
    assert feed(codec(), frames_of(sol, 9))[1] == ["bad_attitude"]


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
