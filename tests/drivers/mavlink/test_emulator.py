"""``navkf sim --to mavlink:...``: what the emulated autopilot puts on a real UDP socket.

The emulator runs as ``navkf sim`` in a subprocess (or in-process for the
test-only options); a loopback socket in this process receives the datagrams
and pymavlink decodes them. Expected values come from the simulator itself,
re-run with the same seed: every packet is checked against the sample it was
made from, not only counted.
"""

from __future__ import annotations

import itertools
import math
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.drivers.axis import (
    G_MPS2,
    Dcm,
    dcm_from_euler,
    dcm_from_quaternion,
    kinematic_accel_mps2,
    line_position_m,
)
from navkf.drivers.emulator import open_emulator
from navkf.drivers.mavlink.emulator import BOOT_S, MavlinkEmulator
from navkf.errors import ConfigError
from navkf.sim.scenario import SimConfig, Simulator
from navkf.sim.stream import block_samples
from tests.drivers.mavlink._link import (
    UdpSink,
    decode,
    is_signed,
    signature_fields,
    signature_ok,
)

SEED = 3
AID_HZ = 2.0
DURATION_S = 5.0
N_ACCEL = round(DURATION_S * 100) + 1  # t = 0 included
N_AID = round(DURATION_S * AID_HZ) + 1
N_HEARTBEAT = round(DURATION_S) + 1
SIGNING_EPOCH_S = 1420070400
NAVKF_SIM = [sys.executable, "-m", "navkf", "sim"]
BOOT_US = round(BOOT_S * 1e6)


def scenario(n: int, seed: int = SEED, aid_hz: float = AID_HZ) -> list[Any]:
    """The samples `navkf sim` streams for this seed: the first ``n`` stamps."""
    return list(block_samples(Simulator(SimConfig(seed=seed, aid_rate_hz=aid_hz)).generate(n)))


def sim_to(
    url: str, *extra: str, duration_s: float = DURATION_S, timeout_s: float = 60.0
) -> subprocess.CompletedProcess[str]:
    args = ["sim", "--to", f"mavlink:{url}", "--duration", f"{duration_s:g}"]
    args += ["--seed", str(SEED), "--aid-rate", f"{AID_HZ:g}", *extra]
    return subprocess.run(
        [sys.executable, "-m", "navkf", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def f32(x: float) -> float:
    return float(np.float32(x))


def by_type(messages: list[Any]) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for m in messages:
        out.setdefault(m.get_type(), []).append(m)
    return out


@pytest.fixture(scope="module")
def max_run() -> tuple[subprocess.CompletedProcess[str], list[bytes], int]:
    with UdpSink() as sink:
        done = sim_to(sink.url, "--max")
        sink.wait_quiet()
        return done, list(sink.datagrams), sink.port


def test_max_run_ends_with_exit_0_and_its_describe_line(
    max_run: tuple[subprocess.CompletedProcess[str], list[bytes], int],
) -> None:
    done, _, port = max_run
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == (
        f"streamed {DURATION_S:.2f} s of simulation; sent to mavlink:udpout:127.0.0.1:{port}: "
        f"{N_ACCEL} ATTITUDE_QUATERNION, {N_AID} GPS_RAW_INT, {N_HEARTBEAT} HEARTBEAT, "
        f"{N_ACCEL} HIGHRES_IMU"
    )
    assert "Traceback" not in done.stderr


def test_every_packet_arrives_once_as_mavlink2_from_the_autopilot(
    max_run: tuple[subprocess.CompletedProcess[str], list[bytes], int],
) -> None:
    _, datagrams, _ = max_run
    messages = decode(datagrams)
    assert len(messages) == len(datagrams)  # one message per datagram
    counts = Counter(m.get_type() for m in messages)
    assert counts == {
        "HIGHRES_IMU": N_ACCEL,
        "ATTITUDE_QUATERNION": N_ACCEL,
        "GPS_RAW_INT": N_AID,
        "HEARTBEAT": N_HEARTBEAT,
    }
    assert all(d[0] == 0xFD and not is_signed(d) for d in datagrams)  # MAVLink 2, unsigned
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in messages} == {(1, 1)}
    # the MAVLink sequence number runs on without a gap (mod 256): nothing lost or reordered
    seqs = [m.get_seq() for m in messages]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))


def test_message_rates_follow_the_simulated_clock(
    max_run: tuple[subprocess.CompletedProcess[str], list[bytes], int],
) -> None:
    messages = decode(max_run[1])
    kinds = by_type(messages)
    # time since boot: the autopilot has been up BOOT_S when the scenario starts
    imu_us = [m.time_usec for m in kinds["HIGHRES_IMU"]]
    assert imu_us == [BOOT_US + 10_000 * k for k in range(N_ACCEL)]  # 100 Hz from t = 0
    gps_us = [m.time_usec for m in kinds["GPS_RAW_INT"]]
    assert gps_us == [BOOT_US + round(1e6 / AID_HZ) * k for k in range(N_AID)]  # the aid rate
    att_ms = [m.time_boot_ms for m in kinds["ATTITUDE_QUATERNION"]]
    assert att_ms == [BOOT_US // 1000 + 10 * k for k in range(N_ACCEL)]
    # a heartbeat opens each simulated second: the IMU after it is at a whole second
    imu_after = []
    for i, m in enumerate(messages):
        if m.get_type() == "HEARTBEAT":
            imu = next(x for x in messages[i:] if x.get_type() == "HIGHRES_IMU")
            imu_after.append(imu.time_usec)
    assert imu_after == [BOOT_US + 1_000_000 * s for s in range(N_HEARTBEAT)]


def test_values_are_the_simulated_samples(
    max_run: tuple[subprocess.CompletedProcess[str], list[bytes], int],
) -> None:
    kinds = by_type(decode(max_run[1]))
    samples = scenario(N_ACCEL)
    accel = [s for s in samples if isinstance(s, AccelSample)]
    fixes = [s for s in samples if isinstance(s, PositionFix)]
    assert len(accel) == N_ACCEL and len(fixes) == N_AID
    for m, s in zip(kinds["HIGHRES_IMU"], accel, strict=True):
        assert m.time_usec * 1000 == s.stamp_ns + BOOT_US * 1000
        # level: specific force straight down the body z axis, exactly the float32 of -(a + G)
        assert (m.xacc, m.yacc) == (0.0, 0.0)
        assert m.zacc == f32(-(s.accel_mps2 + G_MPS2))
        # what a driver's gravity compensation gives back: a, to float32 precision
        assert abs(-m.zacc - G_MPS2 - s.accel_mps2) <= 1e-6
        assert (m.xgyro, m.ygyro, m.zgyro) == (0.0, 0.0, 0.0)
        assert m.fields_updated & 0b111 == 0b111
    spread = np.std([s.accel_mps2 for s in accel])
    assert spread > 0.05  # the check above compared varying values, not one constant
    for m, fix in zip(kinds["GPS_RAW_INT"], fixes, strict=True):
        assert m.time_usec * 1000 == fix.stamp_ns + BOOT_US * 1000
        assert m.alt == round(fix.position_m * 1000)  # mm
        assert m.v_acc == m.h_acc == round(fix.std_m * 1000) == 2500
        assert (m.lat, m.lon, m.fix_type) == (0, 0, 3)  # at line_origin, a 3-D fix
    assert len({m.alt for m in kinds["GPS_RAW_INT"]}) == N_AID
    for q in kinds["ATTITUDE_QUATERNION"]:
        assert (q.q1, q.q2, q.q3, q.q4) == (1.0, 0.0, 0.0, 0.0)  # level, heading north
    for hb in kinds["HEARTBEAT"]:
        assert hb.type == 2 and hb.autopilot == 3  # MAV_TYPE_QUADROTOR, ARDUPILOTMEGA
        assert hb.system_status == 4 and hb.mavlink_version == 3  # MAV_STATE_ACTIVE


@pytest.mark.slow
def test_real_time_by_default() -> None:
    """Without --max 1 s of simulation takes about 1 s of wall time (loose: a shared box)."""
    with UdpSink() as sink:
        done = sim_to(sink.url, duration_s=1.0)
        sink.wait_quiet()
        kinds = Counter(m.get_type() for m in decode(sink.datagrams))
        span_s = sink.arrival_s[-1] - sink.arrival_s[0]
    assert done.returncode == 0, done.stderr
    assert kinds["HIGHRES_IMU"] == 101
    assert 0.8 <= span_s <= 2.0, span_s


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, bytes, bytes]:
    rng = np.random.default_rng(99)
    key = rng.bytes(32)
    path = tmp_path_factory.mktemp("key") / "fc.key"
    path.write_bytes(key)
    return path, key, rng.bytes(32)


def test_signed_stream_verifies_with_the_key_and_is_refused_with_another(
    keys: tuple[Path, bytes, bytes],
) -> None:
    path, key, wrong = keys
    with UdpSink() as sink:
        before_s = time.time()
        done = sim_to(sink.url, "--max", "--sign", str(path), duration_s=2.0)
        sink.wait_quiet()
        after_s = time.time()
        datagrams = list(sink.datagrams)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().endswith("201 HIGHRES_IMU (signed)")
    n = 201 + 201 + 5 + 3
    assert len(datagrams) == n
    # the spec's signature, recomputed here: right with the key, wrong with another
    assert all(signature_ok(d, key) for d in datagrams)
    assert not any(signature_ok(d, wrong) for d in datagrams)
    fields = [signature_fields(d) for d in datagrams]
    assert len({link for link, _, _ in fields}) == 1
    stamps = [ts for _, ts, _ in fields]
    assert all(b > a for a, b in itertools.pairwise(stamps))  # never a replayed timestamp
    # on the wall clock (10 µs ticks since 2015), as a receiver's replay window expects
    assert (before_s - SIGNING_EPOCH_S - 1) * 1e5 <= stamps[0]
    assert stamps[-1] <= (after_s - SIGNING_EPOCH_S + 1) * 1e5
    # pymavlink as a receiver: all accepted and marked signed with the key, none with another
    good = decode(datagrams, key)
    assert [m.get_type() for m in good].count("BAD_DATA") == 0
    assert len(good) == n and all(m._signed for m in good)
    bad = decode(datagrams, wrong)
    assert len(bad) == n and {m.get_type() for m in bad} == {"BAD_DATA"}
    # a tampered payload byte breaks the signature
    tampered = bytearray(datagrams[10])
    tampered[12] ^= 0x01
    assert not signature_ok(bytes(tampered), key)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--to", "mavlink:udpout:127.0.0.1"], "UDP ports must be specified as host:port"),
        (["--to", "mavlink:"], "expected SCHEME:TARGET"),
        (["--to", "mavlunk:udpout:127.0.0.1:9"], "unknown link (known: can:..., mavlink:...)"),
        (["--to", "mavlink:/dev/navkf-no-such-port"], "cannot open"),
        (["--to", "mavlink:flight.tlog"], "a file, not a link"),
        (["--to", "mavlink:udpout:127.0.0.1:9", "--protocol", "dbc"], "applies to --to can:"),
    ],
)
def test_bad_to_or_protocol_is_a_one_line_usage_error(args: list[str], message: str) -> None:
    done = subprocess.run(
        [*NAVKF_SIM, *args, "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2
    errors = [line for line in done.stderr.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and message in errors[0], done.stderr
    assert "Traceback" not in done.stderr
    assert done.stdout == ""


def test_bad_key_file_is_a_usage_error_that_hides_the_key(tmp_path: Path) -> None:
    path = tmp_path / "fc.key"
    path.write_text("hunter2-not-a-key\n")
    done = subprocess.run(
        [*NAVKF_SIM, "--to", "mavlink:udpout:127.0.0.1:9", "--sign", str(path), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2
    assert "expected 32 raw bytes or 64 hex digits" in done.stderr
    assert "hunter2" not in done.stderr
    assert "Traceback" not in done.stderr


# -- in-process: the test-only options ------------------------------------------------------


def stream(emulator: MavlinkEmulator, samples: list[Any]) -> None:
    with emulator:
        for s in samples:
            emulator.send(s)


def test_refusals_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="--protocol dronecan applies to --to can:"):
        open_emulator("mavlink:udpout:127.0.0.1:9", protocol="dronecan")
    with pytest.raises(ConfigError, match="axis 'body_x'"):
        MavlinkEmulator("udpout:127.0.0.1:9", axis="body_x")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="attitude_rate_hz"):
        MavlinkEmulator("udpout:127.0.0.1:9", attitude_rate_hz=200.0)
    with pytest.raises(ConfigError, match="boot_s"):
        MavlinkEmulator("udpout:127.0.0.1:9", boot_s=-1.0)


def matmul(a: Dcm, b: Dcm) -> Dcm:
    rows = [tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3)]
    return (rows[0], rows[1], rows[2])  # type: ignore[return-value]


def test_tilted_spinning_vehicle_is_consistent() -> None:
    """Quaternion, body specific force and gyro describe one motion: heading 10°, tilted
    25° (roll), turning at 90°/s about its own tilted z axis, so the tilt from the vertical
    stays 25° while the specific force turns round in the body frame. Checked against the
    closed form, and mapped back with the shared axis helpers (the driver-independent
    oracle; test_attitude runs the driver's mapper)."""
    tilt_deg, spin_dps, heading_deg = 25.0, 90.0, 10.0
    samples = scenario(201)
    accel = [s for s in samples if isinstance(s, AccelSample)]
    with UdpSink() as sink:
        emulator = MavlinkEmulator(
            sink.url, tilt_deg=tilt_deg, spin_dps=spin_dps, heading_deg=heading_deg
        )
        stream(emulator, samples)
        sink.wait_quiet(0.2)
        kinds = by_type(decode(sink.datagrams))
    imus, atts = kinds["HIGHRES_IMU"], kinds["ATTITUDE_QUATERNION"]
    assert len(imus) == len(atts) == 201
    tilt, w = math.radians(tilt_deg), math.radians(spin_dps)
    turned = set()
    for s, imu, att in zip(accel, imus, atts, strict=True):
        psi = w * s.stamp_ns * 1e-9
        c_bn = dcm_from_quaternion(att.q1, att.q2, att.q3, att.q4)
        # C_bn = R_z(heading) R_x(tilt) R_z(ψ)
        expected = matmul(
            matmul(dcm_from_euler(0.0, 0.0, math.radians(heading_deg)), dcm_from_euler(tilt, 0, 0)),
            dcm_from_euler(0.0, 0.0, psi),
        )
        assert max(abs(c_bn[i][j] - expected[i][j]) for i in range(3) for j in range(3)) < 1e-6
        assert c_bn[2][2] == pytest.approx(math.cos(tilt), abs=1e-6)  # 25° from the vertical
        # specific force: -(a + G) (sin θ sin ψ, sin θ cos ψ, cos θ) in the body frame
        g = s.accel_mps2 + G_MPS2
        f_b = (imu.xacc, imu.yacc, imu.zacc)
        closed = (-g * math.sin(tilt) * math.sin(psi), -g * math.sin(tilt) * math.cos(psi))
        assert f_b[0] == pytest.approx(closed[0], abs=2e-6)
        assert f_b[1] == pytest.approx(closed[1], abs=2e-6)
        assert f_b[2] == pytest.approx(-g * math.cos(tilt), abs=2e-6)
        turned.add(round(math.degrees(math.atan2(f_b[0], f_b[1]))) % 360)
        assert kinematic_accel_mps2(f_b, c_bn, "up") == pytest.approx(s.accel_mps2, abs=2e-5)
        # nothing horizontal: the motion is vertical
        assert abs(kinematic_accel_mps2(f_b, c_bn, "north")) < 2e-5
        assert abs(kinematic_accel_mps2(f_b, c_bn, "east")) < 2e-5
        # gyro: the spin about body z only
        assert (imu.xgyro, imu.ygyro) == (0.0, 0.0)
        assert imu.zgyro == pytest.approx(w, rel=1e-6)
    assert len(turned) > 150  # the force went half way round the body (180° in 2 s)


@pytest.mark.parametrize("axis", ["north", "east", "down"])
def test_line_axes_put_the_aid_on_the_line(axis: str) -> None:
    origin, bearing = (47.3977, 8.5456), 30.0  # PX4 SITL's default home
    samples = scenario(301)
    fixes = [s for s in samples if isinstance(s, PositionFix)]
    accel = [s for s in samples if isinstance(s, AccelSample)]
    with UdpSink() as sink:
        stream(
            MavlinkEmulator(
                sink.url,
                axis=axis,  # type: ignore[arg-type]
                line_origin=origin,
                line_bearing_deg=bearing,
                autopilot="px4",
            ),
            samples,
        )
        sink.wait_quiet(0.2)
        kinds = by_type(decode(sink.datagrams))
    gps = kinds["GPS_RAW_INT"]
    assert len(gps) == len(fixes) == 7
    for m, fix in zip(gps, fixes, strict=True):
        got = line_position_m(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3, axis, origin, bearing)
        assert got == pytest.approx(fix.position_m, abs=0.012)  # 1e-7° ≈ 1.1 cm
        if axis != "down":
            assert m.alt == 0
    for m, s in zip(kinds["HIGHRES_IMU"], accel, strict=True):
        f_b = (m.xacc, m.yacc, m.zacc)
        got = kinematic_accel_mps2(f_b, dcm_from_euler(0.0, 0.0, 0.0), axis, bearing)
        assert got == pytest.approx(s.accel_mps2, abs=2e-6)
    assert {hb.autopilot for hb in kinds["HEARTBEAT"]} == {12}  # MAV_AUTOPILOT_PX4


def test_local_position_ned_instead_of_gps() -> None:
    samples = scenario(201)
    fixes = [s for s in samples if isinstance(s, PositionFix)]
    with UdpSink() as sink:
        stream(MavlinkEmulator(sink.url, position="LOCAL_POSITION_NED", boot_s=7.0), samples)
        sink.wait_quiet(0.2)
        kinds = by_type(decode(sink.datagrams))
    assert "GPS_RAW_INT" not in kinds
    local = kinds["LOCAL_POSITION_NED"]
    assert [m.time_boot_ms * 1_000_000 for m in local] == [f.stamp_ns + 7 * 10**9 for f in fixes]
    assert [m.z for m in local] == [f32(-f.position_m) for f in fixes]  # up = -z
    assert all(m.x == 0.0 and m.y == 0.0 for m in local)


def test_truth_is_not_sent() -> None:
    with UdpSink() as sink:
        emulator = MavlinkEmulator(sink.url)
        stream(emulator, [Truth(0, 1.0, 2.0, 3.0, 4.0)])
        sink.wait_quiet(0.2)
    assert sink.datagrams == [] and not emulator.counters
    assert emulator.describe().endswith(": nothing")
