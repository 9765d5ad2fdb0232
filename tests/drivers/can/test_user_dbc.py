"""A vehicle's own DBC, mapped by name in config, gives the same estimates as navkf.dbc.

``vehicle.dbc`` looks like a real vehicle's: other message and signal names,
accel in cm/s² (0.1 per bit, ``scale_to_si = 0.01``), position with an
offset and a 29-bit ID, big-endian (Motorola) signals, a multiplexed message
whose other page (a yaw rate) and an unmapped message are on the bus too.
The test plays the vehicle's ECUs: it encodes the seed scenario with cantools
from that DBC itself (not with navkf's encoder, so a symmetric encode/decode
bug could not hide), sends it on a python-can ``virtual`` bus to a ``can``
driver configured from TOML, and does the same with navkf.dbc frames (the
emulator's) to a second driver. Both sample streams through the pipeline
must give the same estimates: equal up to floating-point rounding of the two
scalings (1e-9), with every stamp identical.
"""

from __future__ import annotations

import itertools
import time
import uuid
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from navkf.config.service import load_config
from navkf.core.bus import SampleBus
from navkf.core.pipeline import Pipeline
from navkf.core.samples import AccelSample, Estimate, PositionFix, Sample, Truth
from navkf.drivers import make_driver
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.options import CanOptions
from tests.drivers.can.live import scenario

VEHICLE_DBC = Path(__file__).with_name("vehicle.dbc")
SEED, DURATION_S = 5, 12.0


def vehicle_frames(samples: list[Any]) -> list[can.Message]:
    """What the vehicle's ECUs put on the bus for the scenario (cantools + vehicle.dbc)."""
    db = cantools.database.load_file(VEHICLE_DBC)
    assert isinstance(db, cantools.database.can.Database)
    motion, track, status = (
        db.get_message_by_name(n) for n in ("VCU_Motion", "GNSS_Track", "VCU_Status")
    )
    frames = []
    alive = itertools.cycle(range(16))

    def frame(msg: Any, values: dict[str, Any]) -> can.Message:
        return can.Message(
            arbitration_id=msg.frame_id,
            is_extended_id=msg.is_extended_frame,
            data=msg.encode(values),
        )

    for k, s in enumerate(samples):
        if isinstance(s, AccelSample):
            t_us = s.stamp_ns // 1000
            ctr = next(alive)
            frames.append(
                frame(
                    motion,
                    {
                        "MotionMux": 1,
                        "LongAccel": s.accel_mps2 * 100.0,
                        "VCU_AliveCtr": ctr,
                        "SensorTime_us": t_us,
                    },
                )
            )
            frames.append(
                frame(
                    motion,
                    {"MotionMux": 2, "YawRate": 1.5, "VCU_AliveCtr": ctr, "SensorTime_us": t_us},
                )
            )
            if k % 10 == 0:
                frames.append(frame(status, {"Ready": 1}))
        elif isinstance(s, PositionFix):
            frames.append(
                frame(
                    track,
                    {
                        "TrackPos": s.position_m,
                        "TrackPosSigma": s.std_m,
                        "SensorTime_us": s.stamp_ns // 1000,
                    },
                )
            )
    return frames


def navkf_frames(samples: list[Any]) -> list[can.Message]:
    codec = make_codec(CanOptions(), "emulator")  # what `navkf sim --to can:...` sends
    return [f for s in samples if not isinstance(s, Truth) for f in codec.encode(s)]


def through_driver(
    tmp: Path, table: str, frames: list[can.Message]
) -> tuple[list[Sample], dict[str, Any], Pipeline]:
    """Frames on a virtual bus into a `can` driver built from a TOML source table."""
    channel = f"userdbc-{uuid.uuid4().hex}"
    config_path = tmp / f"{channel}.toml"
    config_path.write_text(
        f'[sources.v]\ndriver = "can"\ninterface = "virtual"\nchannel = "{channel}"\n{table}\n',
        encoding="utf-8",
    )
    config = load_config(config_path)
    (spec,) = config.sources
    driver = make_driver(spec.driver, source=spec.name, **spec.options)
    bus = SampleBus(100_000)
    driver.start(bus)
    sender = can.Bus(interface="virtual", channel=channel)
    try:
        for f in frames:
            sender.send(f)
        deadline = time.monotonic() + 30
        while driver.counters["received"] < len(frames) and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        sender.shutdown()
        driver.stop()
    out = []
    while (s := bus.get(0)) is not None:
        out.append(s)
    return out, driver.stats(), Pipeline(config.pipeline)


def estimates(pipeline: Pipeline, samples: list[Sample]) -> list[Estimate]:
    return [e for s in samples if (e := pipeline.feed(s)) is not None]  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("userdbc")
    samples = scenario(SEED, DURATION_S)
    user_table = f"""
dbc = "{VEHICLE_DBC}"
accel = {{ message = "VCU_Motion", signal = "LongAccel", scale_to_si = 0.01 }}
position = {{ message = "GNSS_Track", signal = "TrackPos", std_signal = "TrackPosSigma" }}
stamp_signal = "SensorTime_us"
"""
    frames = vehicle_frames(samples)
    user = through_driver(tmp, user_table, frames)
    ref = through_driver(tmp, 'stamp_signal = "TIMESTAMP"', navkf_frames(samples))
    n_status = sum(f.arbitration_id == 1300 for f in frames)
    return {"samples": samples, "user": user, "ref": ref, "n_status": n_status}


def test_every_vehicle_frame_is_accounted_for(runs: dict[str, Any]) -> None:
    samples = runs["samples"]
    n_accel = sum(isinstance(s, AccelSample) for s in samples)
    n_pos = sum(isinstance(s, PositionFix) for s in samples)
    _, stats, _ = runs["user"]
    n_status = runs["n_status"]
    assert stats["decoded"] == n_accel + n_pos
    assert stats["messages.VCU_Motion"] == 2 * n_accel and stats["messages.GNSS_Track"] == n_pos
    assert stats["ignored.other_mux"] == n_accel  # the yaw-rate page: ours by ID, not mapped
    assert stats["ignored.unknown_id"] == n_status  # VCU_Status: in the DBC, not mapped
    assert stats["ignored"] == stats["ignored.other_mux"] + stats["ignored.unknown_id"]
    assert stats.get("rejected", 0) == 0 and n_status > 100


def test_samples_are_the_same_up_to_the_scalings_rounding(runs: dict[str, Any]) -> None:
    user, _, _ = runs["user"]
    ref, _, _ = runs["ref"]
    assert len(user) == len(ref) > 1000
    for u, r in zip(user, ref, strict=True):
        assert type(u) is type(r) and u.stamp_ns == r.stamp_ns
        if isinstance(u, AccelSample):
            assert u.accel_mps2 == pytest.approx(r.accel_mps2, abs=1e-12)  # same 1 mm/s² LSB
        else:
            assert isinstance(u, PositionFix) and isinstance(r, PositionFix)
            assert u.position_m == pytest.approx(r.position_m, abs=1e-9)  # same 5 cm LSB
            assert u.std_m == r.std_m == 2.5
    # the sign and scale are right, not merely consistent: against the simulated values
    sim_accel = [s.accel_mps2 for s in runs["samples"] if isinstance(s, AccelSample)]
    got_accel = [s.accel_mps2 for s in user if isinstance(s, AccelSample)]
    assert max(abs(a - b) for a, b in zip(sim_accel, got_accel, strict=True)) <= 0.0005 + 1e-12


def test_estimates_are_the_same_as_with_navkf_dbc(runs: dict[str, Any]) -> None:
    user_samples, _, user_pipeline = runs["user"]
    ref_samples, _, ref_pipeline = runs["ref"]
    got = estimates(user_pipeline, user_samples)
    want = estimates(ref_pipeline, ref_samples)
    assert len(got) == len(want) == round(DURATION_S * 100) + 1
    for g, w in zip(got, want, strict=True):
        assert (g.stamp_ns, g.seq, g.status) == (w.stamp_ns, w.seq, w.status)
        for name in ("position_m", "velocity_mps", "accel_bias_mps2", "position_std_m"):
            a, b = getattr(g, name), getattr(w, name)
            assert a == pytest.approx(b, abs=1e-9, nan_ok=True), (name, g.seq)
    assert got[-1].status == "ok"
