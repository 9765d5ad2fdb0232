"""Attitude: a tilted, turning emulated vehicle through the driver's own mapping.

The emulator (in-process) sends a vehicle tilted θ from the vertical and
turning at 90°/s about its own tilted z axis, so the body-frame specific force
turns round from sample to sample; a real UDP loopback socket receives it,
pymavlink decodes it and :class:`MavlinkMapper` maps it. With the attitude
stream the vertical acceleration is the simulated one to float32 precision
(an attitude one sample stale would be off by G·sin²θ·(1 − cos 0.9°) ≈ 3e-4
m/s² at 30°, thirty times the tolerance); with ``attitude = "level"`` the
error is the closed form of the tilt, ``−(a + G)(1 − cos θ)``, and so on
average ``−G(1 − cos θ)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from navkf.core.samples import AccelSample, PositionFix
from navkf.drivers.axis import G_MPS2
from navkf.drivers.mavlink.emulator import BOOT_S, MavlinkEmulator
from navkf.drivers.mavlink.mapper import MavlinkMapper
from navkf.drivers.mavlink.options import MavlinkOptions
from navkf.sim.scenario import SimConfig, Simulator
from navkf.sim.stream import block_samples
from tests.drivers.mavlink._link import UdpSink, decode

N = 301  # 3 s at 100 Hz
SPIN_DPS = 90.0
T0_NS = 1_765_000_000_000_000_000  # the arrival clock (wall-clock ns) at the autopilot's boot
BOOT_NS = round(BOOT_S * 1e9)
TOL_MPS2 = 1e-5  # float32 specific force (ulp 1e-6 at 10 m/s²) and quaternion


def emulated(
    tilt_deg: float, seed: int, profile: str = "sinusoid"
) -> tuple[list[Any], list[AccelSample], list[PositionFix]]:
    """The decoded messages of a tilted, turning vehicle and the samples they came from."""
    config = SimConfig(profile=profile, seed=seed, aid_rate_hz=2.0)
    samples = list(block_samples(Simulator(config).generate(N), "sim"))
    with UdpSink() as sink:
        with MavlinkEmulator(
            sink.url, tilt_deg=tilt_deg, spin_dps=SPIN_DPS, heading_deg=-35.0
        ) as emulator:
            for sample in samples:
                emulator.send(sample)
        sink.wait_quiet(0.2)
        messages = decode(sink.datagrams)
    accel = [s for s in samples if isinstance(s, AccelSample)]
    fixes = [s for s in samples if isinstance(s, PositionFix)]
    return messages, accel, fixes


def mapped(messages: list[Any], **options: Any) -> tuple[MavlinkMapper, list[Any]]:
    """Every message through a mapper, arriving exactly on the simulated clock."""
    mapper = MavlinkMapper(MavlinkOptions(**options), "fc")
    out = []
    for msg in messages:
        if msg.get_type() == "HEARTBEAT":
            arrival = out[-1].stamp_ns if out else T0_NS
        elif hasattr(msg, "time_usec"):
            arrival = T0_NS + msg.time_usec * 1000
        else:
            arrival = T0_NS + msg.time_boot_ms * 1_000_000
        out.extend(mapper.map(msg, arrival))
    return mapper, out


@pytest.mark.parametrize(("tilt_deg", "seed"), [(10.0, 1), (30.0, 2), (60.0, 3)])
def test_attitude_stream_gives_the_vertical_acceleration(tilt_deg: float, seed: int) -> None:
    messages, accel, fixes = emulated(tilt_deg, seed)
    mapper, out = mapped(messages, attitude="auto", axis="up")
    got = [s for s in out if isinstance(s, AccelSample)]
    assert len(got) == N
    # the first message anchors the timeline at its arrival, the others keep the IMU's spacing
    assert [s.stamp_ns for s in got] == [T0_NS + BOOT_NS + s.stamp_ns for s in accel]
    err = np.array([g.accel_mps2 - s.accel_mps2 for g, s in zip(got, accel, strict=True)])
    assert np.max(np.abs(err)) <= TOL_MPS2, np.max(np.abs(err))
    assert {g.source for g in got} == {"fc"}
    # the aids are not touched by the tilt: GPS altitude in mm, σ from v_acc
    aids = [s for s in out if isinstance(s, PositionFix)]
    assert [a.stamp_ns for a in aids] == [T0_NS + BOOT_NS + f.stamp_ns for f in fixes]
    for a, f in zip(aids, fixes, strict=True):
        assert a.position_m == pytest.approx(f.position_m, abs=5e-4)
        assert a.std_m == pytest.approx(2.5)
    assert mapper.attitude_kind == "ATTITUDE_QUATERNION"


@pytest.mark.parametrize(("tilt_deg", "seed"), [(5.0, 4), (20.0, 5), (45.0, 6)])
def test_level_assumption_errs_by_what_the_tilt_predicts(tilt_deg: float, seed: int) -> None:
    messages, accel, _ = emulated(tilt_deg, seed, "static")  # hovering: only bias and noise
    mapper, out = mapped(messages, attitude="level", axis="up")
    got = [s for s in out if isinstance(s, AccelSample)]
    assert len(got) == N
    a = np.array([s.accel_mps2 for s in accel])
    err = np.array([g.accel_mps2 for g in got]) - a
    one_minus_cos = 1.0 - math.cos(math.radians(tilt_deg))
    # per sample: the level reading is cos θ·(a + G) - G
    predicted = -(a + G_MPS2) * one_minus_cos
    assert np.max(np.abs(err - predicted)) <= TOL_MPS2
    # on average G·(1 - cos θ) too low, bounded on both sides (the mean of a is small here)
    assert abs(float(np.mean(a))) < 0.15  # within 1.5 % of G
    expected = G_MPS2 * one_minus_cos
    assert 0.98 * expected <= -float(np.mean(err)) <= 1.02 * expected
    # the error is real: far above the attitude-stream tolerance even at 5°
    assert -float(np.mean(err)) > 1000 * TOL_MPS2
    assert any("level" in e for e in mapper.events)
