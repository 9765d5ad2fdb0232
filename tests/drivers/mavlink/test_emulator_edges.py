"""The MAVLink emulator in-process, field by field: what each option puts on the wire.

test_emulator.py runs most of its checks through a ``navkf sim`` subprocess; these run the
emulator in this process (loopback UDP, a pseudo-terminal for serial) with hand-made
samples, so that every field of every message is compared with the value it must carry.
"""

from __future__ import annotations

import errno
import itertools
import math
import os
import termios
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from navkf.core.samples import AccelSample, PositionFix
from navkf.drivers.axis import G_MPS2, dcm_from_euler
from navkf.drivers.mavlink import emulator as emulator_module
from navkf.drivers.mavlink.emulator import BOOT_S, EMULATED_AXES, MavlinkEmulator
from navkf.drivers.mavlink.signing import signing_timestamp
from navkf.errors import ConfigError, DriverError
from tests.drivers.mavlink._link import UdpSink, decode, is_signed, signature_fields, signature_ok

SEC = 1_000_000_000
BOOT_NS = round(BOOT_S * 1e9)


def f32(x: float) -> float:
    return float(np.float32(x))


def accel(n: int, step_ns: int = 10_000_000, start_ns: int = 0) -> list[AccelSample]:
    """``n`` samples with distinct values (0.1, 0.2, ...)."""
    return [AccelSample(start_ns + k * step_ns, 0.1 * (k + 1)) for k in range(n)]


def run(emulator: MavlinkEmulator, sink: UdpSink, samples: list[Any]) -> list[Any]:
    with emulator:
        for s in samples:
            emulator.send(s)
    sent = sum(emulator.counters.values())
    deadline = time.monotonic() + 10
    while len(sink.datagrams) < sent and time.monotonic() < deadline:
        time.sleep(0.01)
    sink.wait_quiet(0.1, timeout_s=10)  # and nothing more
    return decode(sink.datagrams)


def of(messages: list[Any], kind: str) -> list[Any]:
    return [m for m in messages if m.get_type() == kind]


def test_defaults_every_field_of_every_message() -> None:
    samples: list[Any] = accel(201)  # 0 .. 2 s at 100 Hz
    fixes = [PositionFix(k * SEC // 2, 10.0 + k, 2.5 + 0.25 * k) for k in range(5)]
    merged = sorted(samples + fixes, key=lambda s: s.stamp_ns)
    with UdpSink() as sink:
        emulator = MavlinkEmulator(sink.url)
        messages = run(emulator, sink, merged)
        datagrams = list(sink.datagrams)
    assert emulator.describe() == (
        f"sent to mavlink:{sink.url}: 201 ATTITUDE_QUATERNION, 5 GPS_RAW_INT, 3 HEARTBEAT, "
        "201 HIGHRES_IMU"
    )
    assert len(messages) == len(datagrams) == 201 + 201 + 5 + 3
    assert all(d[0] == 0xFD and not is_signed(d) for d in datagrams)
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in messages} == {(1, 1)}
    assert all((b.get_seq() - a.get_seq()) % 256 == 1 for a, b in itertools.pairwise(messages))
    # one heartbeat per simulated second, at 0, 1 s, 2 s exactly, before that stamp's IMU
    order = [m.get_type() for m in messages]
    for i, m in enumerate(messages):
        if m.get_type() == "HEARTBEAT":
            assert order[i + 1 : i + 3] == ["ATTITUDE_QUATERNION", "HIGHRES_IMU"]
    beats = [i for i, kind in enumerate(order) if kind == "HEARTBEAT"]
    after = [next(m for m in messages[i:] if m.get_type() == "HIGHRES_IMU") for i in beats]
    assert [m.time_usec for m in after] == [(BOOT_NS + s * SEC) // 1000 for s in range(3)]
    for hb in of(messages, "HEARTBEAT"):
        assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode) == (2, 3, 1, 0)
        assert (hb.system_status, hb.mavlink_version) == (4, 3)
    imus = of(messages, "HIGHRES_IMU")
    for m, s in zip(imus, samples, strict=True):
        assert m.time_usec == (s.stamp_ns + BOOT_NS) // 1000
        assert (m.xacc, m.yacc, m.zacc) == (0.0, 0.0, f32(-(s.accel_mps2 + G_MPS2)))
        assert (m.xgyro, m.ygyro, m.zgyro) == (0.0, 0.0, 0.0)
        assert (m.xmag, m.ymag, m.zmag) == (0.0, 0.0, 0.0)
        assert (m.abs_pressure, m.diff_pressure, m.pressure_alt) == (0.0, 0.0, 0.0)
        assert (m.temperature, m.fields_updated, m.id) == (25.0, 0b111111, 0)
    atts = of(messages, "ATTITUDE_QUATERNION")
    for m, s in zip(atts, samples, strict=True):
        assert m.time_boot_ms == (s.stamp_ns + BOOT_NS) // 1_000_000
        assert (m.q1, m.q2, m.q3, m.q4) == (1.0, 0.0, 0.0, 0.0)
        assert (m.rollspeed, m.pitchspeed, m.yawspeed) == (0.0, 0.0, 0.0)
    gps = of(messages, "GPS_RAW_INT")
    for m, fix in zip(gps, fixes, strict=True):
        mm = round(fix.position_m * 1000)
        acc = round(fix.std_m * 1000)
        assert m.time_usec == (fix.stamp_ns + BOOT_NS) // 1000
        assert (m.fix_type, m.lat, m.lon, m.alt) == (3, 0, 0, mm)
        assert (m.eph, m.epv, m.vel, m.cog) == (65535, 65535, 65535, 65535)
        assert (m.satellites_visible, m.alt_ellipsoid) == (12, mm)
        assert (m.h_acc, m.v_acc, m.vel_acc, m.hdg_acc) == (acc, acc, 0, 0)
    assert [m.h_acc for m in gps] == [2500, 2750, 3000, 3250, 3500]


def test_times_are_floored_to_the_field_unit_after_the_boot_offset() -> None:
    samples = [AccelSample(1_999_999, 0.5), AccelSample(2_000_999, 0.5)]
    fixes = [PositionFix(2_999_999, 1.0, 1.0)]
    with UdpSink() as sink:
        messages = run(MavlinkEmulator(sink.url, boot_s=0.0), sink, [*samples, *fixes])
    assert [m.time_usec for m in of(messages, "HIGHRES_IMU")] == [1999, 2000]
    assert [m.time_boot_ms for m in of(messages, "ATTITUDE_QUATERNION")] == [1, 2]
    assert [m.time_usec for m in of(messages, "GPS_RAW_INT")] == [2999]
    with UdpSink() as sink:
        messages = run(MavlinkEmulator(sink.url, boot_s=0.0015), sink, samples)
    assert [m.time_usec for m in of(messages, "HIGHRES_IMU")] == [3499, 3500]
    assert [m.time_boot_ms for m in of(messages, "ATTITUDE_QUATERNION")] == [3, 3]


def test_heartbeat_waits_a_whole_second_of_samples() -> None:
    # stamps 0, 0.6, 0.999999999, 1.0, 1.5, 1.999999, 2.2 s: heartbeats before 0, 1.0 and 2.2
    stamps = [0, 600_000_000, SEC - 1, SEC, 1_500_000_000, 2 * SEC - 1, 2_200_000_000]
    with UdpSink() as sink:
        messages = run(
            MavlinkEmulator(sink.url, boot_s=0.0),
            sink,
            [AccelSample(t, 0.0) for t in stamps],
        )
    order = [m.get_type() for m in messages]
    beats = [i for i, kind in enumerate(order) if kind == "HEARTBEAT"]
    after = [next(m for m in messages[i:] if m.get_type() == "HIGHRES_IMU") for i in beats]
    assert [m.time_usec for m in after] == [0, 1_000_000, 3_200_000 - 1_000_000]


def test_attitude_at_its_own_rate_and_other_options() -> None:
    samples = accel(12)
    with UdpSink() as sink:
        emulator = MavlinkEmulator(
            sink.url, rate_hz=100.0, attitude_rate_hz=25.0, system_id=42, autopilot="px4"
        )
        messages = run(emulator, sink, samples)
    atts = of(messages, "ATTITUDE_QUATERNION")
    assert [m.time_boot_ms for m in atts] == [BOOT_NS // 1_000_000 + 40 * k for k in range(3)]
    assert len(of(messages, "HIGHRES_IMU")) == 12
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in messages} == {(42, 1)}
    assert [hb.autopilot for hb in of(messages, "HEARTBEAT")] == [12]  # MAV_AUTOPILOT_PX4
    assert emulator.counters == {"HEARTBEAT": 1, "ATTITUDE_QUATERNION": 3, "HIGHRES_IMU": 12}
    # the ratio is rounded: 100 / 30 → every 3rd; 100 / 100 → every one; 100 / 70 → every one
    for hz, every in ((30.0, 3), (100.0, 1), (70.0, 1), (40.0, 2)):
        with UdpSink() as sink:
            got = run(MavlinkEmulator(sink.url, attitude_rate_hz=hz), sink, samples)
        assert len(of(got, "ATTITUDE_QUATERNION")) == math.ceil(12 / every), hz


@pytest.mark.parametrize("axis", ["north", "east", "down"])
def test_local_position_ned_on_each_axis(axis: str) -> None:
    fixes = [PositionFix(k * SEC // 4, 3.0 + k, 1.0) for k in range(3)]
    with UdpSink() as sink:
        emulator = MavlinkEmulator(
            sink.url,
            axis=axis,  # type: ignore[arg-type]
            position="LOCAL_POSITION_NED",
            boot_s=1.0,
        )
        messages = run(emulator, sink, fixes)
    local = of(messages, "LOCAL_POSITION_NED")
    assert emulator.counters == {"LOCAL_POSITION_NED": 3}
    assert [m.time_boot_ms for m in local] == [1000, 1250, 1500]
    column = {"north": 0, "east": 1, "down": 2}[axis]
    for m, fix in zip(local, fixes, strict=True):
        xyz = [m.x, m.y, m.z]
        assert xyz[column] == pytest.approx(fix.position_m, abs=1e-6)
        assert [v for i, v in enumerate(xyz) if i != column] == pytest.approx([0.0, 0.0], abs=1e-6)
        assert (m.vx, m.vy, m.vz) == (0.0, 0.0, 0.0)


def test_gps_north_of_an_origin_moves_the_latitude() -> None:
    origin = (47.0, 8.0)
    fixes = [PositionFix(0, 1000.0, 0.5), PositionFix(SEC // 2, -1000.0, 0.5)]
    with UdpSink() as sink:
        messages = run(MavlinkEmulator(sink.url, axis="north", line_origin=origin), sink, fixes)
    gps = of(messages, "GPS_RAW_INT")
    deg_per_m = 1.0 / 111_200.0  # about: one degree of latitude near 47° N
    assert gps[0].lat * 1e-7 - origin[0] == pytest.approx(1000 * deg_per_m, rel=0.01)
    assert gps[1].lat * 1e-7 - origin[0] == pytest.approx(-1000 * deg_per_m, rel=0.01)
    assert [m.lon for m in gps] == [80_000_000, 80_000_000]
    assert [(m.alt, m.alt_ellipsoid, m.h_acc, m.v_acc) for m in gps] == [(0, 0, 500, 500)] * 2


def test_each_bad_option_is_one_problem_and_all_are_reported() -> None:
    with pytest.raises(ConfigError) as err:
        MavlinkEmulator(
            "udpout:127.0.0.1:9",
            protocol="dbc",
            axis="body_x",  # type: ignore[arg-type]
            position="ODOMETRY",  # type: ignore[arg-type]
            autopilot="betaflight",  # type: ignore[arg-type]
            rate_hz=0.0,
            system_id=0,
            boot_s=86400.0,
            line_origin=(1.0, 2.0, 3.0),
        )
    assert err.value.problems == [
        "--protocol dbc applies to --to can:... only",
        "axis 'body_x': expected one of " + ", ".join(EMULATED_AXES),
        "position 'ODOMETRY': expected one of GPS_RAW_INT, LOCAL_POSITION_NED",
        "autopilot 'betaflight': expected one of ardupilot, px4",
        "rate_hz must be > 0, got 0.0",
        "attitude_rate_hz must be in (0, rate_hz], got 0.0",
        "system_id must be in 1..255, got 0",
        "boot_s must be in [0, 86400), got 86400.0",
        "line_origin must be [lat, lon], got [1.0, 2.0, 3.0]",
    ]


@pytest.mark.parametrize(
    ("options", "problem"),
    [
        ({"rate_hz": float("nan"), "attitude_rate_hz": 1.0}, "rate_hz must be > 0, got nan"),
        ({"rate_hz": float("inf"), "attitude_rate_hz": 1.0}, "rate_hz must be > 0, got inf"),
        ({"rate_hz": -5.0, "attitude_rate_hz": -6.0}, "rate_hz must be > 0, got -5.0"),
        ({"attitude_rate_hz": 0.0}, "attitude_rate_hz must be in (0, rate_hz], got 0.0"),
        ({"attitude_rate_hz": 100.5}, "attitude_rate_hz must be in (0, rate_hz], got 100.5"),
        (
            {"attitude_rate_hz": float("nan")},
            "attitude_rate_hz must be in (0, rate_hz], got nan",
        ),
        ({"system_id": 256}, "system_id must be in 1..255, got 256"),
        ({"boot_s": float("nan")}, "boot_s must be in [0, 86400), got nan"),
        ({"boot_s": -0.001}, "boot_s must be in [0, 86400), got -0.001"),
        ({"line_origin": (1.0,)}, "line_origin must be [lat, lon], got [1.0]"),
    ],
)
def test_one_bad_option_one_problem(options: dict[str, Any], problem: str) -> None:
    with pytest.raises(ConfigError) as err:
        MavlinkEmulator("udpout:127.0.0.1:9", **options)
    problems = err.value.problems
    assert problems[0] == problem
    if "rate_hz" in options and not math.isinf(options["rate_hz"]):
        # no attitude rate can be in (0, rate_hz] then
        assert problems[1:] == [
            f"attitude_rate_hz must be in (0, rate_hz], got {options['attitude_rate_hz']!r}"
        ]
    else:
        assert problems == [problem]


def test_the_edges_of_each_range_are_accepted() -> None:
    with UdpSink() as sink:
        for options in (
            {"system_id": 1, "boot_s": 0.0, "attitude_rate_hz": 100.0},
            {"system_id": 255, "boot_s": 86399.0, "rate_hz": 0.001},
        ):
            MavlinkEmulator(sink.url, **options).close()  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["flight.tlog", "FLIGHT.TLOG", "a.bin", "x.ulg", "y.mcap"])
def test_a_log_file_is_not_a_link(name: str) -> None:
    with pytest.raises(ConfigError) as err:
        MavlinkEmulator(name)
    assert err.value.problems == [f"--to mavlink:{name}: a file, not a link (write logs with -o)"]


def test_an_existing_file_is_not_a_link(tmp_path: Path) -> None:
    path = tmp_path / "capture"
    path.write_bytes(b"")
    with pytest.raises(ConfigError) as err:
        MavlinkEmulator(str(path))
    assert err.value.problems == [f"--to mavlink:{path}: a file, not a link (write logs with -o)"]


def test_a_device_that_cannot_be_opened_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as err:
        MavlinkEmulator("/dev/navkf-no-such-port")
    (problem,) = err.value.problems
    assert problem.startswith("--to mavlink:/dev/navkf-no-such-port: cannot open (")
    assert "No such file" in problem and problem.endswith(")")


def test_serial_opens_at_the_baud_rate() -> None:
    master, slave = os.openpty()
    try:
        device = os.ttyname(slave)
        for options, speed in (({}, termios.B57600), ({"baud": 115200}, termios.B115200)):
            emulator = MavlinkEmulator(device, **options)  # type: ignore[arg-type]
            try:
                assert termios.tcgetattr(slave)[5] == speed  # ospeed
                emulator.send(AccelSample(0, 1.0))
                os.set_blocking(master, False)
                data = b""
                deadline = time.monotonic() + 5
                while len(decode([data])) < 3 and time.monotonic() < deadline:
                    try:
                        data += os.read(master, 4096)
                    except BlockingIOError:
                        time.sleep(0.01)
                kinds = [m.get_type() for m in decode([data])]
                assert kinds == ["HEARTBEAT", "ATTITUDE_QUATERNION", "HIGHRES_IMU"]
            finally:
                emulator.close()
                emulator.close()  # twice is once
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize(
    ("error", "shown"),
    [(OSError(errno.EPIPE, "Broken pipe"), "Broken pipe"), (OSError("link gone"), "link gone")],
)
def test_a_write_that_fails_is_a_driver_error_naming_the_target(
    error: OSError, shown: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    with UdpSink() as sink:
        emulator = MavlinkEmulator(sink.url)
        try:

            def broken(_buf: bytes) -> int:
                raise error

            monkeypatch.setattr(emulator._link, "write", broken)  # a transport that raises
            for sample in (AccelSample(0, 1.0), PositionFix(0, 1.0, 1.0)):
                with pytest.raises(DriverError) as err:
                    emulator.send(sample)
                assert str(err.value) == f"--to mavlink:{sink.url}: {shown}"
                assert err.value.__cause__ is error
        finally:
            emulator.close()


class FakeClock:
    """``time.time_ns`` one millisecond later at each call, from one second ahead."""

    def __init__(self) -> None:
        self.now_ns = time.time_ns() + SEC
        self.calls: list[int] = []

    def time_ns(self) -> int:
        self.now_ns += 1_000_000
        self.calls.append(self.now_ns)
        return self.now_ns


def test_signed_packets_carry_the_wall_clock(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    key = np.random.default_rng(5).bytes(32)
    path = tmp_path / "fc.key"
    path.write_bytes(key)
    clock = FakeClock()
    monkeypatch.setattr(emulator_module, "time", clock)
    samples: list[Any] = [*accel(3), PositionFix(20_000_000, 1.0, 1.0)]
    samples.sort(key=lambda s: s.stamp_ns)
    with UdpSink() as sink:
        emulator = MavlinkEmulator(sink.url, sign=path)
        run(emulator, sink, samples)
        datagrams = list(sink.datagrams)
    assert emulator.signed and emulator.describe().endswith("3 HIGHRES_IMU (signed)")
    assert len(datagrams) == 1 + 3 + 3 + 1
    assert all(signature_ok(d, key) for d in datagrams)
    assert not any(signature_ok(d, bytes(32)) for d in datagrams)
    stamps = [signature_fields(d)[1] for d in datagrams]
    # each packet: the clock read just before it (the clock is ahead of the counter)
    assert stamps == [signing_timestamp(t) for t in clock.calls]
    assert all(b - a == 100 for a, b in itertools.pairwise(stamps))


def test_signing_never_goes_back_when_the_clock_does(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "fc.key"
    path.write_bytes(bytes(range(32)))

    class Behind:
        def time_ns(self) -> int:
            return 1420070400 * SEC + 10_000  # tick 1: far behind pymavlink's start

    monkeypatch.setattr(emulator_module, "time", Behind())
    with UdpSink() as sink:
        emulator = MavlinkEmulator(sink.url, sign=path)
        run(emulator, sink, accel(2))
        datagrams = list(sink.datagrams)
    stamps = [signature_fields(d)[1] for d in datagrams]
    assert len(stamps) == 5
    assert all(b - a == 1 for a, b in itertools.pairwise(stamps))  # one tick per packet
    assert abs(stamps[0] - signing_timestamp(time.time_ns())) < 60 * 100_000  # the wall clock


def test_unsigned_does_not_read_the_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = FakeClock()
    monkeypatch.setattr(emulator_module, "time", clock)
    with UdpSink() as sink:
        emulator = MavlinkEmulator(sink.url)
        messages = run(emulator, sink, accel(2))
    assert len(messages) == 5 and clock.calls == []
    assert not emulator.signed and not emulator.describe().endswith("(signed)")


def test_a_udp_target_is_sent_to_not_listened_on() -> None:
    """``udp:HOST:PORT`` (pymavlink's either-way form) is an outgoing link here."""
    with UdpSink() as sink:
        messages = run(MavlinkEmulator(f"udp:127.0.0.1:{sink.port}"), sink, accel(1))
    assert [m.get_type() for m in messages] == ["HEARTBEAT", "ATTITUDE_QUATERNION", "HIGHRES_IMU"]


def test_the_options_are_kept_as_given() -> None:
    with UdpSink() as sink:
        emulator = MavlinkEmulator(
            sink.url,
            axis="east",
            position="LOCAL_POSITION_NED",
            tilt_deg=30.0,
            spin_dps=-45.0,
            heading_deg=90.0,
            line_origin=[47, 8],
            line_bearing_deg=30.0,
            boot_s=2.5,
        )
        emulator.close()
    assert (emulator.axis, emulator.position) == ("east", "LOCAL_POSITION_NED")
    assert emulator.tilt_rad == pytest.approx(math.pi / 6)
    assert emulator.spin_rad_s == pytest.approx(-math.pi / 4)
    assert emulator.heading_rad == pytest.approx(math.pi / 2)
    assert emulator.line_origin == (47.0, 8.0) and isinstance(emulator.line_origin[0], float)
    assert emulator.line_bearing_deg == 30.0
    assert emulator.boot_ns == 2_500_000_000 and emulator.signed is False


@pytest.mark.parametrize("axis", ["north", "east"])
def test_a_horizontal_line_on_a_tilted_turning_vehicle(axis: str) -> None:
    """C_bnᵀ (a·u − g) with every row and column of C_bn at work: heading, tilt and spin,
    the line on a bearing (u has a north and an east part)."""
    heading, tilt, spin_dps, bearing = 40.0, 20.0, 30.0, 30.0
    samples = [AccelSample(k * 20_000_000, 0.5 + 0.1 * k) for k in range(30)]
    with UdpSink() as sink:
        emulator = MavlinkEmulator(
            sink.url,
            axis=axis,  # type: ignore[arg-type]
            tilt_deg=tilt,
            spin_dps=spin_dps,
            heading_deg=heading,
            line_bearing_deg=bearing,
        )
        messages = run(emulator, sink, samples)
    imus = of(messages, "HIGHRES_IMU")
    assert len(imus) == 30
    b = math.radians(bearing)
    u = np.array(
        [math.cos(b), math.sin(b), 0.0] if axis == "north" else [-math.sin(b), math.cos(b), 0.0]
    )
    for m, s in zip(imus, samples, strict=True):
        psi = math.radians(spin_dps) * s.stamp_ns * 1e-9
        c_bn = (
            np.array(dcm_from_euler(0.0, 0.0, math.radians(heading)))
            @ np.array(dcm_from_euler(math.radians(tilt), 0.0, 0.0))
            @ np.array(dcm_from_euler(0.0, 0.0, psi))
        )
        f_ned = s.accel_mps2 * u - np.array([0.0, 0.0, G_MPS2])
        expected = c_bn.T @ f_ned
        assert [m.xacc, m.yacc, m.zacc] == pytest.approx(list(expected), abs=2e-5)
        assert (m.xgyro, m.ygyro) == (0.0, 0.0)
        assert m.zgyro == pytest.approx(math.radians(spin_dps), rel=1e-6)


def test_close_releases_the_device() -> None:
    """Once the emulator is closed nothing holds the serial device: its other end reads EIO."""
    master, slave = os.openpty()
    try:
        emulator = MavlinkEmulator(os.ttyname(slave))
        os.close(slave)
        slave = -1
        os.set_blocking(master, False)
        with pytest.raises(BlockingIOError):  # still open: nothing to read yet
            os.read(master, 1)
        emulator.close()
        with pytest.raises(OSError) as err:
            os.read(master, 1)
        assert err.value.errno == errno.EIO
        emulator.close()  # twice is once
    finally:
        os.close(master)
        if slave >= 0:
            os.close(slave)
