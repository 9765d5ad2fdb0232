"""FrameCodec's own part, the same for every protocol: receive-time stamps, error frames, lookup."""

from __future__ import annotations

import itertools

import can
import pytest

from navkf.core.samples import AccelSample, PositionFix
from navkf.drivers.can.codec import FrameCodec, codec_class, make_codec
from navkf.drivers.can.dbc_codec import DbcCodec
from navkf.drivers.can.dronecan_codec import DronecanCodec
from navkf.drivers.can.options import parse_can_options
from navkf.errors import ConfigError, DecodeError

MS = 1_000_000
T0_NS = 1_000_000_000


def dbc(stamp_signal: str = "") -> FrameCodec:
    return make_codec(
        parse_can_options({"protocol": "dbc", "stamp_signal": stamp_signal}, "can"), "can"
    )


def test_a_late_burst_gets_its_rhythm_back_and_the_lateness_is_counted_in_whole_ms() -> None:
    """100 Hz accelerometer frames on time, then 5 held back 45 ms and delivered at once, then a
    200 ms stall; a 10 Hz aid on time throughout, on its own clock."""
    enc = make_codec(parse_can_options({"protocol": "dbc"}, "emu"), "emu")
    dec = dbc()
    arrivals_ms = [*range(0, 200, 10), *[245] * 5, *range(250, 300, 10), *[490] * 10]
    accel: list[tuple[int, int]] = []  # (arrival, stamp)
    aid: list[tuple[int, int]] = []
    lateness_ms: list[int] = []
    for k, a_ms in enumerate(arrivals_ms):
        arrival = T0_NS + a_ms * MS
        if k % 10 == 0 and a_ms < 300:  # the aid frame due with this sample, on time
            (f,) = enc.encode(PositionFix(arrival, 12.5, 2.0))
            (p,) = dec.decode(f, T0_NS + k * 10 * MS)
            assert isinstance(p, PositionFix)
            aid.append((T0_NS + k * 10 * MS, p.stamp_ns))
        (f,) = enc.encode(AccelSample(T0_NS + k * 10 * MS, 0.5))
        (s,) = dec.decode(f, arrival)
        assert isinstance(s, AccelSample) and s.accel_mps2 == pytest.approx(0.5)
        accel.append((arrival, s.stamp_ns))
        lateness_ms.append(dec.counters["receive_lateness_ms"])
    stamps = [s for _, s in accel]
    # on time: the receive times unchanged, the accelerometer's and the aid's
    assert accel[:20] == [(a, a) for a, _ in accel[:20]]
    assert aid == [(a, a) for a, _ in aid] and len(aid) == 3
    # never after its frame arrived, always forward
    assert all(s <= a for a, s in accel)
    assert all(b > a for a, b in itertools.pairwise(stamps[:30]))
    # the held-back five: spread between their predecessor and their delivery, ~10 ms apart
    burst = stamps[19:25]
    assert burst[-1] == T0_NS + 245 * MS
    assert all(8 * MS < b - a < 13 * MS for a, b in itertools.pairwise(burst))
    late_ns = max(a - s for a, s in accel[:30])
    assert 42 * MS < late_ns < 43 * MS  # the first of them: 42.6 ms late
    assert lateness_ms[:20] == [0] * 20
    assert lateness_ms[20:30] == [42] * 10  # whole ms, rounded down, kept after the burst
    # the stall: the first frame is stamped at most 100 ms before its delivery, exactly
    assert stamps[30] == T0_NS + 390 * MS
    assert all(b > a for a, b in itertools.pairwise(stamps[29:37]))
    assert lateness_ms[30:] == [100] * 10
    assert all(type(n) is int for n in lateness_ms)


def test_sensor_stamps_are_kept_as_sent_whatever_the_delivery() -> None:
    """With stamp_signal the sensor's clock is the stamp: an irregular one (a 35 ms step)
    delivered in bursts is neither smoothed nor moved to the receive times."""
    enc = make_codec(parse_can_options({"protocol": "dbc"}, "emu"), "emu")
    dec = dbc("TIMESTAMP")
    sensor_ms = [*range(0, 100, 10), *range(125, 225, 10)]
    sent = [T0_NS + t * MS for t in sensor_ms]
    got = []
    for k, stamp in enumerate(sent):
        (f,) = enc.encode(AccelSample(stamp, -1.0))
        arrival = 5 * T0_NS + (k // 5) * 50 * MS  # five at a time, every 50 ms
        (s,) = dec.decode(f, arrival)
        got.append(s.stamp_ns)
    assert got == sent
    assert dec.counters["receive_lateness_ms"] == 0


def test_an_error_frame_is_refused_with_its_flags_for_every_protocol() -> None:
    for protocol in ("dbc", "dronecan"):
        c = make_codec(parse_can_options({"protocol": protocol}, "can"), "can")
        err = can.Message(arbitration_id=0x20000004, is_extended_id=True, is_error_frame=True)
        with pytest.raises(DecodeError) as caught:
            c.decode(err, 0)
        assert caught.value.reason == "error_frame"
        assert str(caught.value) == "error frame (flags 0x20000004)"
        assert c.counters["ignored"] == 0  # refused, not ignored
        got: list[str] = []
        assert c.decode_counted(err, 0, got.append) == [] and got == ["error_frame"]


def test_codec_class_finds_both_protocols_and_names_them_for_an_unknown_one() -> None:
    assert codec_class("dbc") is DbcCodec
    assert codec_class("dronecan") is DronecanCodec
    with pytest.raises(ConfigError) as caught:
        codec_class("j1939")
    assert caught.value.problems == ["unknown CAN protocol 'j1939' (known: dbc, dronecan)"]
