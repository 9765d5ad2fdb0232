"""The DBC codec on navkf.dbc: values, quantisation, checks, counters, stamps, config errors."""

from __future__ import annotations

import math
import struct
from importlib import resources
from pathlib import Path

import can
import cantools
import pytest

from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.dbc_codec import DbcCodec, crc8_sae_j1850, load_dbc
from navkf.drivers.can.options import parse_can_options
from navkf.errors import ConfigError, DecodeError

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
    assert str(info.value) == (
        "NAVKF_POSITION: a 24-bit stamp before any frame with the full sensor clock"
    )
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
    with pytest.raises(
        ConfigError,
        match=r"POS\.T wraps every 6\.5536e\+07 µs, which does not divide the widest stamp's "
        r"4\.29497e\+09 µs: after a wrap the two would disagree$",
    ):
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


# -- a vehicle's DBC (multiplexed, extended ID, offset, σ signal) and the edges of each check ---
VEHICLE_DBC = Path(__file__).with_name("vehicle.dbc")
VEHICLE = cantools.database.load_file(VEHICLE_DBC)


def vehicle_codec(**options: object) -> DbcCodec:
    return codec(
        dbc=str(VEHICLE_DBC),
        accel={"message": "VCU_Motion", "signal": "LongAccel", "scale_to_si": 0.01},
        position={"message": "GNSS_Track", "signal": "TrackPos", "std_signal": "TrackPosSigma"},
        stamp_signal="SensorTime_us",
        **options,
    )


def vehicle_frame(name: str, values: dict[str, float]) -> can.Message:
    msg = VEHICLE.get_message_by_name(name)  # type: ignore[union-attr]
    return can.Message(
        arbitration_id=msg.frame_id, is_extended_id=msg.is_extended_frame, data=msg.encode(values)
    )


def test_a_vehicle_dbc_multiplexed_page_and_extended_id_decode_and_encode_like_cantools() -> None:
    c = vehicle_codec()
    page1 = {"MotionMux": 1, "LongAccel": -250.0, "VCU_AliveCtr": 3, "SensorTime_us": 5_000}
    (s,) = c.decode(vehicle_frame("VCU_Motion", page1), 0)
    assert s == AccelSample(5_000_000, pytest.approx(-2.5, abs=1e-12), "can")  # type: ignore[arg-type]
    page2 = {"MotionMux": 2, "YawRate": 1.5, "VCU_AliveCtr": 4, "SensorTime_us": 5_100}
    assert c.decode(vehicle_frame("VCU_Motion", page2), 0) == []
    assert c.counters["ignored.other_mux"] == 1 and c.counters["ignored"] == 1
    track = {"TrackPos": 123.45, "TrackPosSigma": 1.25, "SensorTime_us": 5_200}
    (p,) = c.decode(vehicle_frame("GNSS_Track", track), 0)
    assert isinstance(p, PositionFix) and p.source == "can" and p.stamp_ns == 5_200_000
    assert (p.position_m, p.std_m) == (pytest.approx(123.45, abs=1e-9), pytest.approx(1.25))
    # navkf's encoder selects the page and writes what cantools writes for the same values
    (f,) = vehicle_codec().encode(AccelSample(7_000_123_456, -2.5))
    assert f.arbitration_id == 1234 and not f.is_extended_id
    assert f.timestamp == pytest.approx(7.000123456, abs=1e-9)
    expected = {"MotionMux": 1, "LongAccel": -250.0, "VCU_AliveCtr": 0, "SensorTime_us": 7_000_123}
    assert bytes(f.data) == vehicle_frame("VCU_Motion", expected).data
    (f,) = vehicle_codec().encode(PositionFix(9_000_000, 123.45, 1.25))
    assert f.is_extended_id and f.arbitration_id == 2566869556 & 0x1FFFFFFF
    track_expected = {"TrackPos": 123.45, "TrackPosSigma": 1.25, "SensorTime_us": 9_000}
    assert bytes(f.data) == vehicle_frame("GNSS_Track", track_expected).data


def test_an_encoded_stamp_is_the_microsecond_below_the_sample_time() -> None:
    enc, dec = codec(), codec(stamp_signal="TIMESTAMP")
    (f,) = enc.encode(AccelSample(1_234_999, 0.0))
    (s,) = dec.decode(f, 0)
    assert s.stamp_ns == 1_234_000


@pytest.mark.parametrize("length", [0, 7, 9, 12, 64])
def test_a_frame_shorter_or_longer_than_the_dbc_message_is_wrong_dlc(length: int) -> None:
    c = codec(stamp_signal="TIMESTAMP")
    good = accel_payload(1.0, 0, 10)
    data = (good * 8)[:length]
    msg = can.Message(arbitration_id=ACCEL_ID, data=data, is_extended_id=False, is_fd=length > 8)
    with pytest.raises(DecodeError) as info:
        c.decode(msg, 0)
    assert info.value.reason == "wrong_dlc"
    assert f"NAVKF_ACCEL: {length} bytes, the DBC says 8" in str(info.value)
    assert c.counters["messages.NAVKF_ACCEL"] == 0


def test_an_aid_stamp_that_unwraps_before_zero_is_a_bad_stamp() -> None:
    c = codec(stamp_signal="TIMESTAMP")
    c.decode(frame(ACCEL_ID, accel_payload(0.0, 0, 100)), 0)  # the sensor clock at 100 µs
    pos = DB.get_message_by_name("NAVKF_POSITION")
    values = {"POSITION": 1.0, "POSITION_STD": 1.0, "COUNTER": 0, "CHECKSUM": 0}
    values["TIMESTAMP"] = (1 << 24) - 100  # 24-bit: nearest the clock is -100 µs
    raw = pos.encode(values)
    values["CHECKSUM"] = crc8_sae_j1850(POSITION_ID.to_bytes(2, "little") + raw)
    with pytest.raises(DecodeError) as info:
        c.decode(frame(POSITION_ID, pos.encode(values)), 0)
    assert info.value.reason == "bad_stamp" and "NAVKF_POSITION: stamp before 0" in str(info.value)
    values["TIMESTAMP"], values["COUNTER"] = 50, 1  # 50 µs: before the accel's, not before 0
    raw = pos.encode({**values, "CHECKSUM": 0})
    values["CHECKSUM"] = crc8_sae_j1850(POSITION_ID.to_bytes(2, "little") + raw)
    (p,) = c.decode(frame(POSITION_ID, pos.encode(values)), 0)
    assert p.stamp_ns == 50_000


def raw_accel_frame(raw_accel: int, counter: int) -> can.Message:
    msg = DB.get_message_by_name("NAVKF_ACCEL")
    values = {"ACCEL_X": raw_accel, "COUNTER": counter, "CHECKSUM": 0, "TIMESTAMP": 20 + counter}
    raw = msg.encode(values, scaling=False, strict=False)
    values["CHECKSUM"] = crc8_sae_j1850(ACCEL_ID.to_bytes(2, "little") + raw)
    return frame(ACCEL_ID, msg.encode(values, scaling=False, strict=False))


def test_the_dbc_range_is_inclusive_on_both_sides_for_decode_and_encode() -> None:
    c = codec(stamp_signal="TIMESTAMP")
    for k, (raw, ok) in enumerate(
        [(500_000, True), (500_001, False), (-500_000, True), (-500_001, False)]
    ):
        if ok:
            (s,) = c.decode(raw_accel_frame(raw, k), 0)
            assert s.accel_mps2 == pytest.approx(raw * 0.001)
        else:
            with pytest.raises(DecodeError) as info:
                c.decode(raw_accel_frame(raw, k), 0)
            assert info.value.reason == "out_of_range"
            assert f"NAVKF_ACCEL.ACCEL_X = {raw * 0.001:g}" in str(info.value)
    enc = codec()
    for value in (500.0, -500.0):
        (f,) = enc.encode(AccelSample(0, value))
        (s,) = codec().decode(f, 0)
        assert s.accel_mps2 == pytest.approx(value)
    for value in (500.5, -500.5, math.nan, math.inf):
        with pytest.raises(DecodeError, match="cannot be sent: outside") as info:
            enc.encode(AccelSample(0, value))
        assert info.value.reason == "out_of_range"


def test_the_position_range_is_checked_on_encode_too() -> None:
    with pytest.raises(DecodeError, match=r"NAVKF_POSITION\.POSITION = 30000") as info:
        codec().encode(PositionFix(0, 30_000.0, 1.0))
    assert info.value.reason == "out_of_range"
    with pytest.raises(DecodeError, match=r"NAVKF_POSITION\.POSITION_STD = 20") as info:
        codec().encode(PositionFix(0, 1.0, 20.0))


FLOAT_DBC = (
    'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n'
    'BO_ 16 IMU: 4 A\n SG_ AX : 0|32@1- (1,0) [0|0] "m/s^2" A\n\n'
    'BO_ 17 POS: 4 A\n SG_ P : 0|16@1- (0.01,0) [-300|300] "m" A\n'
    ' SG_ S : 16|16@1- ({scale},0) [0|0] "m" A\n\n'
    "SIG_VALTYPE_ 16 AX : 1;\n"
)


def float_codec(tmp_path: Path, scale: str = "0.01") -> DbcCodec:
    dbc = tmp_path / "float.dbc"
    dbc.write_text(FLOAT_DBC.replace("{scale}", scale), encoding="utf-8")
    return codec(
        dbc=str(dbc),
        accel={"message": "IMU", "signal": "AX"},
        position={"message": "POS", "signal": "P", "std_signal": "S"},
    )


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_non_finite_float_signal_is_not_finite(tmp_path: Path, value: float) -> None:
    c = float_codec(tmp_path)
    with pytest.raises(DecodeError) as info:
        c.decode(frame(16, struct.pack("<f", value)), 0)
    assert info.value.reason == "not_finite" and str(info.value).startswith("IMU.AX: ")
    (s,) = c.decode(frame(16, struct.pack("<f", 2.5)), 0)
    assert s.accel_mps2 == 2.5


def test_a_sigma_that_is_not_positive_is_refused_and_so_is_a_sigma_scale(
    tmp_path: Path,
) -> None:
    c = float_codec(tmp_path)
    (p,) = c.decode(frame(17, struct.pack("<hh", 150, 80)), 7_000_000_000)
    assert isinstance(p, PositionFix) and (p.position_m, p.std_m) == (1.5, pytest.approx(0.8))
    assert p.stamp_ns == 7_000_000_000  # no stamp signal: the receive time
    for raw in (-80, 0):  # a signed σ signal below 0; 0 would make the aid exact
        why = rf"POS\.S = {raw * 0.01}: a σ must be positive"
        with pytest.raises(DecodeError, match=why) as info:
            c.decode(frame(17, struct.pack("<hh", 150, raw)), 0)
        assert info.value.reason == "out_of_range"
    for scale in ("-0.01", "0"):  # a negative DBC scale makes every σ negative
        why = rf"POS\.S has the scale {scale}: a σ must be positive"
        with pytest.raises(ConfigError, match=why):
            float_codec(tmp_path, scale)


@pytest.mark.parametrize(
    ("signal", "why"),
    [
        ('SG_ T : 32|32@1- (1,0) [0|0] "us" A', "signed"),
        ('SG_ T : 32|32@1+ (1,5) [0|0] "us" A', "offset"),
    ],
)
def test_a_stamp_signal_must_be_unsigned_without_offset(
    tmp_path: Path, signal: str, why: str
) -> None:
    dbc = tmp_path / f"{why}.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n'
        f'BO_ 16 IMU: 8 A\n SG_ AX : 0|16@1- (0.01,0) [-300|300] "m/s^2" A\n {signal}\n',
        encoding="utf-8",
    )
    with pytest.raises(ConfigError, match=r"IMU\.T must be an unsigned integer signal"):
        codec(
            dbc=str(dbc),
            accel={"message": "IMU", "signal": "AX"},
            position={"message": "IMU", "signal": "AX", "std_signal": ""},
            stamp_signal="T",
        )


def test_each_counter_gap_is_counted_and_said_to_the_receive_clock() -> None:
    c = codec(stamp_signal="TIMESTAMP")
    for counter, missed in ((3, 0), (5, 1), (6, 0), (10, 3)):
        c.decode(frame(ACCEL_ID, accel_payload(0.0, counter, 10 * counter)), 0)
        assert c.missed == missed
    assert c.counters["lost_frames"] == 4
    with pytest.raises(DecodeError, match="NAVKF_ACCEL: counter 10 repeated"):
        c.decode(frame(ACCEL_ID, accel_payload(0.0, 10, 200)), 0)


def test_an_extended_id_checksum_covers_four_id_bytes(tmp_path: Path) -> None:
    dbc = tmp_path / "ext.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n'
        'BO_ 2147484432 EXT: 4 A\n SG_ AX : 0|16@1- (0.01,0) [-300|300] "m/s^2" A\n'
        ' SG_ COUNTER : 16|4@1+ (1,0) [0|15] "" A\n SG_ CHECKSUM : 24|8@1+ (1,0) [0|255] "" A\n',
        encoding="utf-8",
    )
    c = codec(
        dbc=str(dbc),
        accel={"message": "EXT", "signal": "AX"},
        position={"message": "EXT", "signal": "AX", "std_signal": ""},
    )
    (f,) = c.encode(AccelSample(0, 1.5))
    assert f.is_extended_id and f.arbitration_id == 0x310
    data = bytes(f.data)
    zeroed = data[:3] + b"\x00"
    assert data[3] == crc8_sae_j1850((0x310).to_bytes(4, "little") + zeroed)
    out = c.decode(f, 0)
    assert [type(s) for s in out] == [AccelSample, PositionFix]
    with pytest.raises(DecodeError, match="EXT: bad checksum"):
        forged = data[:3] + bytes([data[3] ^ 0x80])
        c.decode(can.Message(arbitration_id=0x310, data=forged, is_extended_id=True), 0)


def test_dbc_files_in_another_encoding_load_and_errors_say_where(tmp_path: Path) -> None:
    latin = tmp_path / "latin1.dbc"
    text = VEHICLE_DBC.read_text("utf-8").replace("A vehicle's own DBC", "Fahrzeug-DBC für")
    latin.write_bytes(text.encode("latin-1"))  # a byte that is not UTF-8: replaced, not refused
    assert [m.name for m in load_dbc(str(latin)).messages][:1] == ["VCU_Motion"]
    with pytest.raises(ConfigError, match=r"^dbc: '.*missing\.dbc' cannot be read"):
        load_dbc(str(tmp_path / "missing.dbc"))
    broken = tmp_path / "broken.dbc"
    broken.write_text("BO_ x y z\n garbage", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_dbc(str(broken))
    (problem,) = info.value.problems
    assert problem.startswith(f"dbc {str(broken)!r}: not a valid DBC file: ")
    detail = problem.split("not a valid DBC file: ", 1)[1]
    assert "line 1" in detail and "\n" not in detail and "  " not in detail


def test_a_missing_message_lists_at_most_20_known_or_none(tmp_path: Path) -> None:
    many = tmp_path / "many.dbc"
    body = "".join(
        f'BO_ {k} M{k:02d}: 1 A\n SG_ S : 0|8@1+ (1,0) [0|255] "" A\n\n' for k in range(25)
    )
    many.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n' + body, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        codec(dbc=str(many), accel={"message": "X", "signal": "S"})
    listing = next(p for p in info.value.problems if "accel.message" in p)
    known = listing.split("(known: ", 1)[1].rstrip(")")
    assert known.split(", ") == [f"M{k:02d}" for k in range(20)]
    empty = tmp_path / "empty.dbc"
    empty.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n', encoding="utf-8")
    with pytest.raises(ConfigError, match=r"no message 'NAVKF_ACCEL' in the DBC \(known: none\)"):
        codec(dbc=str(empty))
    with pytest.raises(ConfigError) as info:
        codec(dbc=str(many), accel={"message": "M01", "signal": "X"})
    assert any("no signal 'X' in M01 (known: S)" in p for p in info.value.problems)


MUX_DBC = (
    'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A\n\n'
    "BO_ 20 MUX: 8 A\n"
    ' SG_ M M : 0|8@1+ (1,0) [0|255] "" A\n'
    ' SG_ AX m1 : 8|16@1- (0.01,0) [-300|300] "m/s^2" A\n'
    ' SG_ P m2 : 8|16@1- (0.01,0) [-300|300] "m" A\n'
    ' SG_ S m3 : 8|16@1+ (0.01,0) [0|300] "m" A\n'
    ' SG_ T m1 : 32|32@1+ (10,0) [0|0] "us" A\n\n'
    "BO_ 21 EMPTY: 1 A\n\n"
    'VAL_ 20 AX 0 "zero" 100 "one_g_ish" ;\n'
)


def mux_codec(tmp_path: Path, *, std: str = "S", stamp: str = "") -> DbcCodec:
    dbc = tmp_path / "mux.dbc"
    dbc.write_text(MUX_DBC, encoding="utf-8")
    return codec(
        dbc=str(dbc),
        accel={"message": "MUX", "signal": "AX"},
        position={"message": "MUX", "signal": "P", "std_signal": std},
        stamp_signal=stamp,
    )


def mux_frame(page: int, raw: int, t_raw: int = 0) -> can.Message:
    return frame(20, struct.pack("<BhxI", page, raw, t_raw)[:8])


def test_a_multiplexed_message_is_checked_and_mapped_page_by_page(tmp_path: Path) -> None:
    c = mux_codec(tmp_path, std="")
    (a,) = c.decode(mux_frame(1, 100), 1_000)  # a value-table entry still decodes as the number
    assert isinstance(a, AccelSample) and a.accel_mps2 == pytest.approx(1.0)
    (p,) = c.decode(mux_frame(2, -150), 2_000)
    assert isinstance(p, PositionFix) and p.position_m == pytest.approx(-1.5)
    with pytest.raises(DecodeError, match=r"MUX\.P = 320") as info:  # page 2 is checked too
        c.decode(mux_frame(2, 32_000), 3_000)
    assert info.value.reason == "out_of_range"
    with pytest.raises(DecodeError, match=r"^MUX: ") as info:  # a page the DBC lacks
        c.decode(mux_frame(9, 0), 4_000)
    assert info.value.reason == "undecodable"
    assert c.decode(mux_frame(3, 5), 5_000) == []  # σ alone: nothing mapped
    assert c.counters["ignored.other_mux"] == 1


def test_a_sigma_or_stamp_on_another_page_is_undecodable(tmp_path: Path) -> None:
    with pytest.raises(DecodeError, match=r"^MUX: S is not in this multiplexer page$") as info:
        mux_codec(tmp_path).decode(mux_frame(2, 10), 0)
    assert info.value.reason == "undecodable"
    c = mux_codec(tmp_path, std="", stamp="T")
    (a,) = c.decode(mux_frame(1, 10, 123), 0)
    assert a.stamp_ns == 1_230_000  # 10 µs per bit
    with pytest.raises(DecodeError, match=r"^MUX: T is not in this multiplexer page$") as info:
        c.decode(mux_frame(2, 10), 0)
    assert info.value.reason == "undecodable"


def test_a_coarse_stamp_is_encoded_down_to_its_resolution(tmp_path: Path) -> None:
    enc, dec = mux_codec(tmp_path, std="", stamp="T"), mux_codec(tmp_path, std="", stamp="T")
    (f,) = enc.encode(AccelSample(1_234_567_891, 1.0))
    (a,) = dec.decode(f, 0)
    assert a.stamp_ns == 1_234_560_000


def test_position_scale_to_si_divides_on_encode(tmp_path: Path) -> None:
    scaled = codec(position={"message": "NAVKF_POSITION", "signal": "POSITION", "scale_to_si": 2.0})
    (f,) = scaled.encode(PositionFix(0, 10.0, 1.0))
    (p,) = codec().decode(f, 0)  # as the DBC carries it: half
    assert (p.position_m, p.std_m) == (pytest.approx(5.0), pytest.approx(0.5))
    (p,) = scaled.decode(f, 0)
    assert (p.position_m, p.std_m) == (pytest.approx(10.0), pytest.approx(1.0))


def test_config_errors_name_the_option_and_list_what_exists(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        codec(
            accel={"message": "NAVKF_ACCEL", "signal": "AY"},
            position={"message": "NAVKF_POSITION", "signal": "POS", "std_signal": "SIGMA"},
            stamp_signal="TIME",
        )
    problems = info.value.problems
    assert (
        "sources.can.accel.signal: no signal 'AY' in NAVKF_ACCEL "
        "(known: ACCEL_X, COUNTER, CHECKSUM, TIMESTAMP)"
    ) in problems
    assert any(p.startswith("sources.can.position.signal: no signal 'POS'") for p in problems)
    assert any(p.startswith("sources.can.position.std_signal: no signal 'SIGMA'") for p in problems)
    assert (
        "sources.can.stamp_signal: no signal 'TIME' in NAVKF_ACCEL "
        '(every mapped message needs it, or set stamp_signal = "")'
    ) in problems
    dbc = tmp_path / "mux.dbc"
    dbc.write_text(MUX_DBC, encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        codec(dbc=str(dbc), accel={"message": "EMPTY", "signal": "X"})
    assert any("no signal 'X' in EMPTY (known: none)" in p for p in info.value.problems)
