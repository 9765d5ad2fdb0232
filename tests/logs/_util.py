"""Helpers shared by the log tests: a deterministic stream and independent readers."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader

from navkf.core import wire
from navkf.core.samples import AccelSample, PositionFix, Sample, Truth
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples


def sim_samples(duration_s: float = 4.0, seed: int = 1) -> list[AccelSample | PositionFix | Truth]:
    return list(block_samples(simulate(duration_s, SimConfig(seed=seed))))


def expected_raw(samples: list[Sample]) -> list[tuple[str, int, bytes]]:
    """(topic, log_time_ns, data) of samples written with log time = stamp."""
    return [(wire.topic_of(s), s.stamp_ns, wire.encode(s)) for s in samples]


def mcap_messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    """(topic, log_time, publish_time, data) as the mcap package's indexed reader sees them."""
    with open(path, "rb") as stream:
        return [
            (channel.topic, message.log_time, message.publish_time, message.data)
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=True)
        ]
