"""CAN frames decoded and mapped per second on one core, against cantools' bare decode.

The frames are the seed scenario as ``navkf sim --to can:...`` sends them
(navkf.dbc: ``NAVKF_ACCEL`` at 100 Hz, ``NAVKF_POSITION`` at 1 Hz, 8 bytes
each). Measured, on the same frames, best of ``--repeats`` runs:

* navkf: ``DbcCodec.decode`` (the driver's per-frame work: ID lookup, length,
  cantools decode, CRC-8 check, rolling counter, range checks, stamp
  unwrapping, the sample built);
* peer: ``cantools.database.Database.decode_message(frame_id, data)`` alone.

Goal: ≥ 3 × a saturated 1 Mbit/s bus (≈ 8 000 frames/s of 8 bytes) = 24 000
frames/s. The ratio navkf / peer says what the checks and mapping cost on
top of the decode itself (< 1: navkf does cantools' decode and more).

    .venv/bin/python benchmarks/bench_can.py [--seconds 60] [--repeats 5]
"""

from __future__ import annotations

import argparse
import gc
import time

import can

from navkf.core.bus import SampleBus
from navkf.core.samples import Truth
from navkf.drivers import make_driver
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.dbc_codec import load_dbc
from navkf.drivers.can.options import CanOptions
from navkf.sim import SimConfig, Simulator
from navkf.sim.stream import block_samples

GOAL_FPS = 3 * 8_000


def scenario_frames(seconds: float) -> list[can.Message]:
    encoder = make_codec(CanOptions(), "emulator")
    config = SimConfig(seed=0)
    samples = block_samples(Simulator(config).generate(round(seconds * config.rate_hz) + 1))
    return [f for s in samples if not isinstance(s, Truth) for f in encoder.encode(s)]


def time_navkf(frames: list[can.Message]) -> float:
    codec = make_codec(CanOptions(stamp_signal="TIMESTAMP"), "can")
    decode = codec.decode
    gc.disable()
    t0 = time.perf_counter()
    n = 0
    for f in frames:
        n += len(decode(f, 0))
    elapsed = time.perf_counter() - t0
    gc.enable()
    assert n == len(frames), (n, len(frames))  # every frame mapped to one sample
    return elapsed


def time_cantools(frames: list[can.Message]) -> float:
    db = load_dbc("")
    pairs = [(f.arbitration_id, bytes(f.data)) for f in frames]
    decode = db.decode_message
    gc.disable()
    t0 = time.perf_counter()
    for frame_id, data in pairs:
        decode(frame_id, data)
    elapsed = time.perf_counter() - t0
    gc.enable()
    return elapsed


def time_driver(frames: list[can.Message]) -> float:
    """The whole ``can`` driver on a python-can ``virtual`` bus: recv, decode, map, bus put.

    The sender runs in this process too (same GIL): an upper bound of the driver's cost.
    """
    channel = f"bench-{time.monotonic_ns()}"
    driver = make_driver("can", source="can", interface="virtual", channel=channel)
    bus = SampleBus(len(frames) + 1)
    driver.start(bus)
    sender = can.Bus(interface="virtual", channel=channel)
    try:
        t0 = time.perf_counter()
        for f in frames:
            sender.send(f)
        deadline = time.monotonic() + 120
        while driver.counters["decoded"] < len(frames) and time.monotonic() < deadline:
            time.sleep(0.0005)
        elapsed = time.perf_counter() - t0
    finally:
        sender.shutdown()
        driver.stop()
    assert driver.counters["decoded"] == len(frames), driver.stats()
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds of frames")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    frames = scenario_frames(args.seconds)
    ours = min(time_navkf(frames) for _ in range(args.repeats))
    peer = min(time_cantools(frames) for _ in range(args.repeats))
    whole = min(time_driver(frames) for _ in range(args.repeats))
    n = len(frames)
    fps, peer_fps = n / ours, n / peer
    print(
        f"{n} frames (navkf.dbc, {args.seconds:g} s of the seed scenario), best of {args.repeats}"
    )
    rows = [
        ("navkf DbcCodec.decode (decode + checks + map)", fps),
        ("cantools decode_message (bare)", peer_fps),
        ("whole driver on a virtual bus (sender in-process)", n / whole),
    ]
    for name, rate in rows:
        print(f"{name:<50} {rate:9.0f} frames/s ({1e6 / rate:6.2f} µs/frame)")
    print(f"ratio navkf / cantools: {fps / peer_fps:.2f}")
    verdict = "met" if fps >= GOAL_FPS else "NOT met"
    goal = f"goal >= {GOAL_FPS} frames/s (3 x a saturated 1 Mbit/s bus)"
    print(f"{goal}: {verdict}, {fps / GOAL_FPS:.1f}x")


if __name__ == "__main__":
    main()
