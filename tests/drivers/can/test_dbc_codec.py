"""The DBC codec on navkf.dbc: values, quantisation, checks, counters, stamps, config errors."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import can
import cantools
import pytest

from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.dbc_codec import DbcCodec, crc8_sae_j1850, load_dbc
from navkf.drivers.can.options import parse_can_options
from navkf.errors import ConfigError, DecodeError
from navkf.samples import AccelSample, PositionFix, Truth

ACCEL_ID, POSITION_ID = 0x120, 0x121
DB = load_dbc("")


def codec(**options: object) -> DbcCodec:
    c = make_codec(parse_can_options(options, "can"), "can")
    assert isinstance(c, DbcCodec)
    return c


def frame(frame_id: int, data: bytes, **kw: object) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, **kw)  # type: ignore[arg-type]


def accel_payload(accel: float, counter: int, stamp_us: int, checksum: int | None = None) -> bytes:
    """NAVKF_ACCEL as a third party would write it: cantools encode, CRC per the DBC comment."""
    msg = DB.get_message_by_name("NAVKF_ACCEL")
    values = {"ACCEL_X": accel, "COUNTER": counter, "CHECKSUM": 0, "TIMESTAMP": stamp_us}
    if checksum is None:
        checksum = crc8_sae_j1850(ACCEL_ID.to_bytes(2, "little") + msg.encode(values))
    data: bytes = msg.encode({**values, "CHECKSUM": checksum})
    return data


def test_crc8_is_sae_j1850() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B  # the catalogue check value
    assert crc8_sae_j1850(b"") == 0x00


def test_shipped_dbc_defines_the_documented_frames() -> None:
    accel = DB.get_message_by_name("NAVKF_ACCEL")
    pos = DB.get_message_by_name("NAVKF_POSITION")
    assert (accel.frame_id, accel.length, pos.frame_id, pos.length) == (ACCEL_ID, 8, POSITION_ID, 8)
    assert {s.name for s in accel.signals} == {"ACCEL_X", "COUNTER", "CHECKSUM", "TIMESTAMP"}
    assert {s.name for s in pos.signals} == {
        "POSITION",
        "POSITION_STD",
        "COUNTER",
        "CHECKSUM",
        "TIMESTAMP",
    }
    a = accel.get_signal_by_name("ACCEL_X")
    assert (a.length, a.scale, a.is_signed, a.minimum, a.maximum) == (20, 0.001, True, -500, 500)


def test_third_party_frame_decodes_to_the_value_stamp_and_source() -> None:
    c = codec(stamp_signal="TIMESTAMP")
    out = c.decode(frame(ACCEL_ID, accel_payload(-9.80665, 5, 1_234_567)), arrival_ns=42)
    assert len(out) == 1
    (s,) = out
    assert isinstance(s, AccelSample)
    assert s.accel_mps2 == pytest.approx(-9.807, abs=1e-12)  # 1 mm/s² per bit
    assert s.stamp_ns == 1_234_567_000 and s.source == "can"


def test_receive_time_is_the_stamp_without_stamp_signal() -> None:
    c = codec()
    (s,) = c.decode(frame(ACCEL_ID, accel_payload(1.0, 0, 999)), arrival_ns=7_000_000_123)
    assert s.stamp_ns == 7_000_000_123


def test_encode_decode_round_trip_quantises_to_the_dbc_resolution() -> None:
    enc, dec = codec(), codec(stamp_signal="TIMESTAMP")
    for value in (-499.9994, -9.80665, -0.0004, 0.0, 0.0006, 3.14159, 499.999):
        (f,) = enc.encode(AccelSample(2_000_000_000, value))
        (s,) = dec.decode(f, 0)
        assert isinstance(s, AccelSample)
        assert s.accel_mps2 == pytest.approx(round(value / 0.001) * 0.001, abs=1e-12)
    (f,) = enc.encode(PositionFix(3_000_000_000, -1234.567, 2.5))
    (p,) = dec.decode(f, 0)
    assert isinstance(p, PositionFix)
    assert p.position_m == pytest.approx(-1234.55, abs=1e-9)  # 5 cm per bit
    assert (p.std_m, p.stamp_ns) == (2.5, 3_000_000_000)
    assert enc.encode(Truth(0, 1.0, 2.0, 3.0, 4.0)) == []


def test_encoded_checksum_is_the_crc_of_the_cantools_payload() -> None:
    (f,) = codec().encode(AccelSample(1_000, 1.5))
    msg = DB.get_message_by_name("NAVKF_ACCEL")
    values = msg.decode(bytes(f.data))
    assert isinstance(values, dict)
    zeroed = msg.encode({**values, "CHECKSUM": 0})
    assert values["CHECKSUM"] == crc8_sae_j1850(ACCEL_ID.to_bytes(2, "little") + zeroed)
    assert f.data == accel_payload(1.5, 0, 1)  # what an independent writer sends, byte for byte


def test_bad_checksum_wrong_dlc_out_of_range_error_frame_are_rejected_by_reason() -> None:
    c = codec(stamp_signal="TIMESTAMP")
    good = accel_payload(1.0, 0, 10)
    bad_crc = bytes([good[0], good[1], good[2], good[3] ^ 0x01, *good[4:]])
    cases = {
        "bad_checksum": frame(ACCEL_ID, bad_crc),
        "wrong_dlc": frame(ACCEL_ID, good[:7]),
        "error_frame": can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)),
    }
    for reason, f in cases.items():
        with pytest.raises(DecodeError) as info:
            c.decode(f, 0)
        assert info.value.reason == reason
    # out of range: a raw value the 20-bit signal holds but the DBC's [-500|500] excludes
    msg = DB.get_message_by_name("NAVKF_ACCEL")
    values = {"ACCEL_X": 510_000, "COUNTER": 1, "CHECKSUM": 0, "TIMESTAMP": 20}
    raw = msg.encode(values, scaling=False, strict=False)
    crc = crc8_sae_j1850(ACCEL_ID.to_bytes(2, "little") + raw)
    data = msg.encode({**values, "CHECKSUM": crc}, scaling=False, strict=False)
    with pytest.raises(DecodeError) as info:
        c.decode(frame(ACCEL_ID, data), 0)
    assert info.value.reason == "out_of_range"
    # nothing of that reached a sample, and a good frame still decodes after them
    (s,) = c.decode(frame(ACCEL_ID, accel_payload(2.0, 2, 30)), 0)
    assert isinstance(s, AccelSample) and s.accel_mps2 == pytest.approx(2.0)


def test_unknown_ids_and_remote_frames_are_ignored_and_counted() -> None:
    c = codec()
    assert c.decode(frame(0x7FF, bytes(8)), 0) == []
    assert c.decode(frame(0x122, bytes(8)), 0) == []
    extended_twin = can.Message(arbitration_id=ACCEL_ID, is_extended_id=True, data=bytes(8))
    assert c.decode(extended_twin, 0) == []  # 0x120 as a 29-bit ID is another frame
    assert c.decode(can.Message(arbitration_id=ACCEL_ID, is_remote_frame=True, dlc=8), 0) == []
    assert c.counters["ignored"] == 4
    assert c.counters["ignored.unknown_id"] == 3 and c.counters["ignored.remote"] == 1


def test_counter_jump_counts_lost_frames_and_a_repeat_is_rejected() -> None:
    c = codec(stamp_signal="TIMESTAMP")
    for counter, stamp in ((14, 10), (15, 20), (2, 50)):  # 15 → 2 wraps: 0 and 1 were lost
        assert len(c.decode(frame(ACCEL_ID, accel_payload(0.0, counter, stamp)), 0)) == 1
    assert c.counters["lost_frames"] == 2
    with pytest.raises(DecodeError) as info:  # a frozen sender repeats its counter
        c.decode(frame(ACCEL_ID, accel_payload(0.0, 2, 60)), 0)
    assert info.value.reason == "counter_repeated"
    assert len(c.decode(frame(ACCEL_ID, accel_payload(0.0, 3, 70)), 0)) == 1
    assert c.counters["lost_frames"] == 2
    # each message has its own counter: the position frame's first counter is no jump
    (f,) = codec().encode(PositionFix(60_000, 1.0, 1.0))
    c.decode(f, 0)
    assert c.counters["lost_frames"] == 2


def test_emulator_counter_rolls_over_every_16_frames() -> None:
    enc, dec = codec(), codec(stamp_signal="TIMESTAMP")
    for k in range(40):
        (f,) = enc.encode(AccelSample(k * 10_000_000, 0.1))
        assert len(dec.decode(f, 0)) == 1
    assert dec.counters["lost_frames"] == 0 and dec.counters["messages.NAVKF_ACCEL"] == 40


def test_32_bit_microsecond_stamp_unwraps_across_its_wrap() -> None:
    enc, dec = codec(), codec(stamp_signal="TIMESTAMP")
    wrap_ns = (1 << 32) * 1000
    stamps = [wrap_ns - 20_000_000, wrap_ns - 10_000_000, wrap_ns, wrap_ns + 10_000_000]
    got = []
    for t in stamps:
        (f,) = enc.encode(AccelSample(t, 0.0))
        (s,) = dec.decode(f, 0)
        got.append(s.stamp_ns)
    assert got == stamps


def test_position_24_bit_stamp_is_placed_on_the_accel_clock() -> None:
    enc, dec = codec(), codec(stamp_signal="TIMESTAMP")
    (p0,) = enc.encode(PositionFix(100_000_000_000, 5.0, 2.5))
    with pytest.raises(DecodeError) as info:  # no full clock yet: 100 s mod 16.8 s is ambiguous
        dec.decode(p0, 0)
    assert info.value.reason == "stamp_unresolved"
    (a,) = enc.encode(AccelSample(200_300_000_000, 0.0))
    dec.decode(a, 0)
    # aids 0.15 s old, 7.3 s old, at the clock: each where it belongs, to the µs
    for t in (200_150_000_000, 193_000_000_000, 200_300_000_000, 200_299_999_000):
        (f,) = enc.encode(PositionFix(t, 5.0, 2.5))
        (p,) = dec.decode(f, 0)
        assert p.stamp_ns == t
    # beyond half the 24-bit wrap (8.39 s) an aid is taken for the next wrap's: the limit
    (f,) = enc.encode(PositionFix(191_000_000_000, 5.0, 2.5))
    (p,) = dec.decode(f, 0)
    assert p.stamp_ns == 191_000_000_000 + (1 << 24) * 1000


def test_aid_stamps_stay_on_the_accel_clock_after_the_32_bit_wrap() -> None:
    """A sensor clock already past several 32-bit wraps (an epoch clock): both stamps are its
    low bits, 24 of the 32, so the aid lands on the accelerometer's decoded time exactly."""
    enc, dec = codec(), codec(stamp_signal="TIMESTAMP")
    t0 = 1_700_000_000 * 10**9  # µs clock ≈ 1.7e15: 395 812 wraps of 2^32
    decoded = {}
    for k in range(0, 301):
        t = t0 + k * 10_000_000
        for f in enc.encode(AccelSample(t, 0.0)):
            (s,) = dec.decode(f, 0)
            decoded[t] = s.stamp_ns
        if k % 100 == 0:
            (f,) = enc.encode(PositionFix(t, 1.0, 2.5))
            (p,) = dec.decode(f, 0)
            assert p.stamp_ns == decoded[t]
    offsets = {t - s for t, s in decoded.items()}
    assert len(offsets) == 1 and offsets.pop() % ((1 << 32) * 1000) == 0


def test_stamps_whose_wraps_disagree_are_a_config_error(tmp_path: Path) -> None:
    dbc = tmp_path / "ms.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n'
        'BO_ 16 IMU: 8 A\n SG_ AX : 0|16@1- (0.01,0) [-300|300] "m/s^2" A\n'
        ' SG_ T : 32|32@1+ (1,0) [0|4294967295] "us" A\n\n'
        'BO_ 17 POS: 8 A\n SG_ P : 0|32@1- (0.01,0) [-1e6|1e6] "m" A\n'
        ' SG_ T : 32|16@1+ (1000,0) [0|65535000] "us" A\n',
        encoding="utf-8",
    )
    with pytest.raises(ConfigError, match=r"POS\.T wraps every 6\.5536e\+07 µs, which does not"):
        codec(
            dbc=str(dbc),
            accel={"message": "IMU", "signal": "AX"},
            position={"message": "POS", "signal": "P", "std_signal": ""},
            stamp_signal="T",
        )


def test_position_without_std_signal_uses_position_std_m() -> None:
    c = codec(
        position={"message": "NAVKF_POSITION", "signal": "POSITION", "std_signal": ""},
        position_std_m=4.0,
    )
    (f,) = codec().encode(PositionFix(0, 7.0, 1.0))
    (p,) = c.decode(f, 0)
    assert isinstance(p, PositionFix) and (p.position_m, p.std_m) == (7.0, 4.0)


def test_sign_and_scale_to_si_map_the_physical_value() -> None:
    c = codec(accel={"message": "NAVKF_ACCEL", "signal": "ACCEL_X", "scale_to_si": 2.0, "sign": -1})
    (f,) = codec().encode(AccelSample(0, 1.25))
    (s,) = c.decode(f, 0)
    assert isinstance(s, AccelSample) and s.accel_mps2 == pytest.approx(-2.5)


def test_names_the_dbc_lacks_are_config_errors_listing_what_exists(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        codec(
            accel={"message": "NAVKF_ACCEL", "signal": "ACCEL_Y"},
            position={"message": "GPS", "signal": "POSITION"},
            stamp_signal="TIME",
        )
    problems = info.value.problems
    assert any(
        "accel.signal: no signal 'ACCEL_Y' in NAVKF_ACCEL" in p and "ACCEL_X" in p for p in problems
    )
    assert any(
        "position.message: no message 'GPS'" in p and "NAVKF_POSITION" in p for p in problems
    )
    assert any("stamp_signal: no signal 'TIME' in NAVKF_ACCEL" in p for p in problems)
    assert all(p.startswith("sources.can.") for p in problems)
    with pytest.raises(ConfigError, match="No such file or directory"):
        codec(dbc=str(tmp_path / "missing.dbc"))
    broken = tmp_path / "broken.dbc"
    broken.write_text("BO_ x y z\n garbage", encoding="utf-8")
    with pytest.raises(ConfigError, match="not a valid DBC file"):
        codec(dbc=str(broken))


def test_the_shipped_dbc_loads_with_cantools_from_the_package() -> None:
    path = resources.files("navkf.drivers.can").joinpath("navkf.dbc")
    db = cantools.database.load_string(path.read_text("utf-8"), database_format="dbc")
    assert isinstance(db, cantools.database.can.Database)
    assert [m.name for m in db.messages] == ["NAVKF_ACCEL", "NAVKF_POSITION"]
