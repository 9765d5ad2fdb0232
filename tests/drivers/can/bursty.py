"""A candump ``-L`` log of the seed scenario as a bursty reader receives it.

The sensor sends on time (RawIMU/DBC accel at 100 Hz, the aid at
``aid_rate_hz``; the frames of one transfer 0.1 ms apart); the reader is
handed what is queued at delivery instants ``gap_ms`` apart (uniform, seeded:
a loaded kernel, a USB adapter's packets), each frame stamped with its
delivery instant plus 20 µs per frame before it in that delivery. That is
what ``candump -L`` records on a busy machine (frame-to-frame 1–48 ms in the
issue's recording) and what a ``socketcan`` reader sees as kernel receive
times.
"""

from __future__ import annotations

import bisect
from pathlib import Path

import can
import numpy as np

from navkf.core.samples import AccelSample, PositionFix
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.options import parse_can_options
from navkf.sim.scenario import SimConfig, Simulator
from navkf.sim.stream import block_samples

__all__ = ["T0_NS", "bursty_frames", "sensor_samples", "write_candump"]

T0_NS = 1_750_000_000 * 10**9
"""Sensor time of the first sample (a wall-clock-like epoch, as DroneCAN nodes rarely have)."""


def sensor_samples(
    duration_s: float, *, seed: int = 7, aid_rate_hz: float = 5.0, rate_hz: float = 100.0
) -> list[AccelSample | PositionFix]:
    """The scenario's samples at sensor time, from ``T0_NS`` (accelerometer at ``rate_hz``)."""
    config = SimConfig(seed=seed, aid_rate_hz=aid_rate_hz, rate_hz=rate_hz)
    block = Simulator(config).generate(round(duration_s * rate_hz) + 1)
    return [
        s._replace(stamp_ns=s.stamp_ns + T0_NS)
        for s in block_samples(block)
        if isinstance(s, AccelSample | PositionFix)
    ]


def bursty_frames(
    protocol: str,
    samples: list[AccelSample | PositionFix],
    *,
    gap_ms: tuple[float, float] = (1.0, 48.0),
    seed: int = 11,
) -> list[can.Message]:
    """The frames of ``samples`` (the emulator's encoding) with bursty receive times."""
    codec = make_codec(parse_can_options({"protocol": protocol}, "emu"), "emu")
    frames: list[can.Message] = []
    send_ns: list[int] = []
    for sample in samples:
        for j, frame in enumerate(codec.encode(sample)):
            frames.append(frame)
            send_ns.append(sample.stamp_ns + j * 100_000 + (len(frames) % 3) * 1000)
    order = sorted(range(len(frames)), key=send_ns.__getitem__)
    rng = np.random.default_rng(seed)
    span = max(send_ns) - min(send_ns) + 10**9
    gaps = rng.uniform(gap_ms[0] * 1e6, gap_ms[1] * 1e6, size=int(span / (gap_ms[0] * 1e6)) + 2)
    deliveries = (min(send_ns) + np.cumsum(gaps)).astype(np.int64).tolist()
    out: list[can.Message] = []
    last_delivery, k = -1, 0
    for i in order:
        d = deliveries[bisect.bisect_left(deliveries, send_ns[i])]
        k = k + 1 if d == last_delivery else 0
        last_delivery = d
        f = frames[i]
        out.append(
            can.Message(
                timestamp=(d + k * 20_000) / 1e9,
                arbitration_id=f.arbitration_id,
                is_extended_id=f.is_extended_id,
                data=f.data,
                channel="vcan0",
            )
        )
    return out


def write_candump(path: Path, frames: list[can.Message]) -> Path:
    """``candump -L`` format (python-can's canutils writer)."""
    writer = can.CanutilsLogWriter(path, channel="vcan0")
    for f in frames:
        writer.on_message_received(f)
    writer.stop()
    return path
