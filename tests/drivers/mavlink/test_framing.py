"""Packets out of damaged bytes: every bad byte counted, no good packet lost behind it."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from pymavlink.generator.mavcrc import x25crc

from navkf.drivers.mavlink import dialect
from navkf.drivers.mavlink.framing import Framer, _reason
from tests.drivers.mavlink.packets import G, Sender


def frames(framer: Framer, *chunks: bytes) -> tuple[list[str], list[str]]:
    """(names of decoded messages, reject reasons) over the chunks."""
    names: list[str] = []
    reasons: list[str] = []
    for chunk in chunks:
        for msg, _packet, reason in framer.feed(chunk):
            if msg is None:
                reasons.append(reason)
            else:
                names.append(msg._type)
    for _msg, _packet, reason in framer.finish():
        reasons.append(reason)
    return names, reasons


def good(s: Sender, k: int) -> bytes:
    return s.highres_imu(1000 + k, (0.0, 0.0, -G))


def test_a_clean_stream_of_mavlink_1_and_2_decodes_whole() -> None:
    v2, v1 = Sender(), Sender(mavlink1=True)
    data = b"".join([good(v2, 0), v1.heartbeat(), good(v2, 1), v1.attitude(5, 0.1, 0.2, 0.3)])
    names, reasons = frames(Framer(datagram=True), data)
    assert names == ["HIGHRES_IMU", "HEARTBEAT", "HIGHRES_IMU", "ATTITUDE"]
    assert reasons == []


def test_garbage_between_packets_is_one_reject_per_run() -> None:
    s = Sender()
    data = b"\x00\x11\x22" + good(s, 0) + b"hello" + good(s, 1)
    names, reasons = frames(Framer(datagram=True), data)
    assert names == ["HIGHRES_IMU", "HIGHRES_IMU"]
    assert reasons == ["garbage", "garbage"]


def test_a_wrong_crc_does_not_swallow_the_next_packet() -> None:
    s = Sender()
    bad = bytearray(good(s, 0))
    bad[-1] ^= 0xFF  # CRC
    names, reasons = frames(Framer(datagram=True), bytes(bad) + good(s, 1))
    assert names == ["HIGHRES_IMU"]
    assert reasons[0] == "bad_crc"


def test_a_corrupted_length_byte_does_not_swallow_what_follows() -> None:
    s = Sender()
    bad = bytearray(good(s, 0))
    bad[1] = 250  # claims a 262-byte packet: longer than the datagram
    names, reasons = frames(Framer(datagram=True), bytes(bad) + good(s, 1) + good(s, 2))
    assert names == ["HIGHRES_IMU", "HIGHRES_IMU"]
    assert reasons[0] == "truncated"


def test_truncated_datagrams_are_counted_and_do_not_corrupt_the_next_one() -> None:
    s = Sender()
    packet = good(s, 0)
    names, reasons = frames(Framer(datagram=True), packet[:20], good(s, 1))
    assert names == ["HIGHRES_IMU"]
    assert reasons[0] == "truncated"


def test_a_stream_link_reassembles_packets_split_across_reads() -> None:
    s = Sender()
    data = good(s, 0) + good(s, 1) + good(s, 2)
    cuts = [0, 5, 41, 42, 100, len(data)]
    chunks = [data[a:b] for a, b in itertools.pairwise(cuts)]
    names, reasons = frames(Framer(datagram=False), *chunks)
    assert names == ["HIGHRES_IMU"] * 3 and reasons == []
    # a stream that ends inside a packet: its tail is truncated at the end
    names, reasons = frames(Framer(datagram=False), data[:-4])
    assert names == ["HIGHRES_IMU"] * 2 and reasons == ["truncated"]


def test_unknown_message_ids_and_bad_flags() -> None:
    s = Sender()
    unknown = bytearray(good(s, 0))
    unknown[7:10] = (0x00FFFE).to_bytes(3, "little")  # id 65534: not in the dialect
    flags = bytearray(good(s, 1))
    flags[2] = 0x80  # an incompatibility flag nobody defined
    names, reasons = frames(Framer(datagram=True), bytes(unknown) + bytes(flags) + good(s, 2))
    assert names == ["HIGHRES_IMU"]
    assert reasons[:2] == ["unknown_id", "bad_flags"]


def test_random_bytes_and_bit_flips_never_raise_and_good_packets_survive() -> None:
    rng = np.random.default_rng(9)
    s = Sender()
    framer = Framer(datagram=True)
    decoded = 0
    for k in range(3000):
        packet = bytearray(good(s, k))
        kind = k % 3
        if kind == 0:
            packet = bytearray(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8))
        elif kind == 1:
            for _ in range(int(rng.integers(1, 4))):
                i = int(rng.integers(0, len(packet)))
                packet[i] ^= 1 << int(rng.integers(0, 8))
        for msg, _p, _r in framer.feed(bytes(packet)):
            decoded += msg is not None
    # every third packet is untouched and decodes; flipped bits fail the CRC-16 (a random
    # buffer may hold a valid packet by chance: at most a handful)
    assert 1000 <= decoded <= 1010


# -- exact frames: every yield's message, bytes and reason --------------------------------------


def everything(framer: Framer, *chunks: bytes) -> list[tuple[str | None, bytes, str]]:
    """Every frame over the chunks then ``finish``: (message name or None, bytes, reason)."""
    out: list[tuple[str | None, bytes, str]] = []
    for chunk in [*chunks, None]:
        yielded = framer.finish() if chunk is None else framer.feed(chunk)
        for msg, packet, reason in yielded:
            out.append((None if msg is None else msg._type, bytes(packet), reason))
    return out


def v2_frame(msg_id: int, payload: bytes, *, flags: int = 0, seq: int = 0) -> bytes:
    """A MAVLink 2 frame packed here from the spec (CRC-16/MCRF4XX over header, payload and the
    message's CRC-extra; 0 for an id the dialect lacks)."""
    body = bytes([len(payload), flags, 0, seq, 1, 1]) + msg_id.to_bytes(3, "little") + payload
    known = dialect.mavlink_map.get(msg_id)
    crc = x25crc(body + bytes([known.crc_extra if known else 0])).crc
    return b"\xfd" + body + crc.to_bytes(2, "little")


def corrupt_crc(packet: bytes) -> bytes:
    bad = bytearray(packet)
    bad[-1] ^= 0xFF
    return bytes(bad)


def test_garbage_rejects_hold_exactly_the_bytes_before_the_next_start_byte() -> None:
    v2, v1 = Sender(), Sender(mavlink1=True)
    g0, g1, h0, h1 = good(v2, 0), good(v2, 1), v1.heartbeat(), v1.heartbeat()
    assert everything(Framer(datagram=True), b"\x00" + g0, b"\x00\x11\x22" + g1) == [
        (None, b"\x00", "garbage"),
        ("HIGHRES_IMU", g0, ""),
        (None, b"\x00\x11\x22", "garbage"),
        ("HIGHRES_IMU", g1, ""),
    ]
    # MAVLink 1 start bytes end a run as well, the first of them (no MAVLink 2 byte behind)
    assert everything(Framer(datagram=True), b"hello" + h0 + h1 + b"\x07") == [
        (None, b"hello", "garbage"),
        ("HEARTBEAT", h0, ""),
        ("HEARTBEAT", h1, ""),
        (None, b"\x07", "garbage"),
    ]


def test_a_rejected_frame_is_one_reject_and_the_packet_right_behind_it_decodes() -> None:
    s = Sender()
    bad, g1 = corrupt_crc(good(s, 0)), good(s, 1)
    assert everything(Framer(datagram=True), bad + g1) == [
        (None, bad, "bad_crc"),
        ("HIGHRES_IMU", g1, ""),
    ]
    assert everything(Framer(datagram=False), bad, g1) == [
        (None, bad, "bad_crc"),
        ("HIGHRES_IMU", g1, ""),
    ]


def test_a_bad_flags_byte_right_after_a_rejected_frame_is_counted() -> None:
    s = Sender()
    bad, flagged, g2 = corrupt_crc(good(s, 0)), bytearray(good(s, 1)), good(s, 2)
    flagged[2] = 0x02  # unknown incompatibility flag beside the signed one
    assert (
        everything(Framer(datagram=True), bad + bytes(flagged) + g2)
        == [
            (None, bad, "bad_crc"),
            (None, b"\xfd", "bad_flags"),  # the length cannot be trusted: its start byte only
            (None, bytes(flagged[1:]), "garbage"),
            ("HIGHRES_IMU", g2, ""),
        ]
    )


def test_each_start_byte_with_bad_flags_is_its_own_one_byte_reject() -> None:
    g = good(Sender(), 0)
    data = b"\xfd\xfd\x80\x80" + bytes(8) + g
    assert everything(Framer(datagram=True), data) == [
        (None, b"\xfd", "bad_flags"),
        (None, b"\xfd", "bad_flags"),
        (None, b"\x80\x80" + bytes(8), "garbage"),
        ("HIGHRES_IMU", g, ""),
    ]


def test_flags_are_read_once_the_ten_byte_header_is_there() -> None:
    header = b"\xfd\x00\x80" + bytes(7)  # a whole MAVLink 2 header, undefined flag 0x80
    assert everything(Framer(datagram=True), header) == [
        (None, b"\xfd", "bad_flags"),
        (None, header[1:], "garbage"),
    ]
    # one byte short of a header: nothing to judge the flags by yet, the rest is truncated
    assert everything(Framer(datagram=True), header[:9]) == [(None, header[:9], "truncated")]
    stream = Framer(datagram=False)
    assert everything(stream, header[:9]) == [(None, header[:9], "truncated")]
    assert everything(stream, header[:9], header[9:]) == [
        (None, b"\xfd", "bad_flags"),
        (None, header[1:], "garbage"),
    ]


def test_short_mavlink_1_fragments_are_truncated_whole() -> None:
    h = Sender(mavlink1=True).heartbeat()
    for cut in (1, 5, 6, 7, len(h) - 1):
        assert everything(Framer(datagram=True), h[:cut]) == [(None, h[:cut], "truncated")]
        assert everything(Framer(datagram=False), h[:cut], h[cut:]) == [("HEARTBEAT", h, "")]


def test_a_frame_inside_a_rejected_frame_is_not_counted_again_if_it_ends_with_it() -> None:
    g = good(Sender(), 5)
    payload = bytearray(range(1, 31))  # no start byte of its own
    payload[10] = 0xFE  # a MAVLink 1 start at offset 20 of the 42-byte outer frame
    payload[15] = 0  # its message id: HEARTBEAT, known
    for extra in (0, 1):
        payload[11] = 42 - 20 - 8 + extra  # it ends with the outer frame, or one byte later
        outer = corrupt_crc(v2_frame(105, bytes(payload)))
        inner = (outer + g)[20 : 42 + extra]
        expected = [(None, outer, "bad_crc")] + ([(None, inner, "bad_crc")] if extra else [])
        assert everything(Framer(datagram=True), outer + g) == [*expected, ("HIGHRES_IMU", g, "")]


def test_a_truncated_frame_is_one_reject_holding_the_rest_of_the_datagram() -> None:
    s = Sender()
    bad = bytearray(good(s, 0))
    bad[1] = 250  # claims a 262-byte packet: longer than the datagram
    g1, g2 = good(s, 1), good(s, 2)
    data = bytes(bad) + g1 + b"\x00" + g2 + b"\xfe\xff\x00"  # a short fragment at its end
    assert everything(Framer(datagram=True), data) == [
        (None, data, "truncated"),
        ("HIGHRES_IMU", g1, ""),
        ("HIGHRES_IMU", g2, ""),
    ]


def test_a_packet_starting_one_byte_after_a_truncated_start_byte_decodes() -> None:
    g = good(Sender(), 0)
    # 0xFE then the packet: a MAVLink 1 frame claiming 8 + 0xFD bytes, longer than the datagram
    assert everything(Framer(datagram=True), b"\xfe" + g) == [
        (None, b"\xfe" + g, "truncated"),
        ("HIGHRES_IMU", g, ""),
    ]


def test_a_packet_starting_one_byte_after_a_failed_frame_decodes() -> None:
    s = Sender()
    packets = [good(s, k) for k in range(4)]
    data = b"\xfe" + b"".join(packets)  # 0xFE claims 8 + 0xFD bytes, id = packet 0's seq: 0
    assert everything(Framer(datagram=True), data) == [
        (None, data[:261], "bad_crc"),
        *[("HIGHRES_IMU", p, "") for p in packets],
    ]


def test_signed_packets_are_framed_with_their_13_byte_signature() -> None:
    signed = Sender(key=bytes(range(32)), timestamp=1_000_000).highres_imu(7, (0.0, 0.0, -G))
    g = good(Sender(), 0)
    assert len(signed) == len(g) + 13
    assert everything(Framer(datagram=True), signed + g) == [
        ("HIGHRES_IMU", signed, ""),
        ("HIGHRES_IMU", g, ""),
    ]
    assert everything(Framer(datagram=False), signed[:-1], signed[-1:] + g) == [
        ("HIGHRES_IMU", signed, ""),
        ("HIGHRES_IMU", g, ""),
    ]


def test_message_ids_are_read_from_all_three_header_bytes() -> None:
    known = [
        v2_frame(331, b"\x01" * 5, seq=1),  # ODOMETRY: 0x00014B
        v2_frame(42000, b"\x02" * 3, seq=2),  # ICAROUS_HEARTBEAT: 0x00A410
        v2_frame(50001, b"\x03" * 4, seq=3),  # CUBEPILOT_RAW_RC: 0x00C351
    ]
    unknown = [
        v2_frame(272, b"\x04", seq=4),  # 0x000110: its low or middle byte alone is known
        v2_frame(0x010069, b"\x05", seq=5),  # HIGHRES_IMU's id with a third byte
        v2_frame(0x01014B, b"\x06", seq=6),  # ODOMETRY's with a third byte
    ]
    assert all(int.from_bytes(p[7:10], "little") not in dialect.mavlink_map for p in unknown)
    names = ["ODOMETRY", "ICAROUS_HEARTBEAT", "CUBEPILOT_RAW_RC"]
    for order in (known + unknown, unknown + known, [known[0], unknown[0], known[1]]):
        expected = [
            (names[known.index(p)], p, "") if p in known else (None, p, "unknown_id") for p in order
        ]
        assert everything(Framer(datagram=True), b"".join(order)) == expected


def test_a_stream_keeps_a_split_packet_behind_a_read_longer_than_64_kib() -> None:
    s = Sender()
    packets = [good(s, k) for k in range(1000)]
    data = b"".join(packets)
    assert len(data) == 73_000
    framer = Framer(datagram=False)
    out = everything(framer, data[:-30], data[-30:])
    assert out == [("HIGHRES_IMU", p, "") for p in packets]


def test_finish_empties_the_tail_so_the_stream_can_go_on() -> None:
    s = Sender()
    g0, g1 = good(s, 0), good(s, 1)
    framer = Framer(datagram=False)
    assert list(framer.feed(g0[:20])) == []
    assert [(m, p, r) for m, p, r in framer.finish()] == [(None, g0[:20], "truncated")]
    assert list(framer.finish()) == []
    assert everything(framer, g1) == [("HIGHRES_IMU", g1, "")]


def test_pymavlink_errors_are_counted_by_what_they_say() -> None:
    g = good(Sender(), 0)
    parser = dialect.MAVLink(None)
    errors = {}
    for what, packet in {
        "crc": corrupt_crc(g),
        "length": g + b"\x00",  # one byte more than its length byte says
        "header": g[:5],
    }.items():
        with pytest.raises(dialect.MAVError) as info:
            parser.decode(bytearray(packet))
        errors[what] = info.value
    signing = dialect.MAVLink(None)
    signing.signing.secret_key = bytes(32)
    with pytest.raises(dialect.MAVError) as info:
        signing.decode(bytearray(g))  # unsigned, to a parser that checks signatures
    errors["signature"] = info.value
    assert {what: _reason(exc) for what, exc in errors.items()} == {
        "crc": "bad_crc",
        "length": "bad_length",
        "header": "bad_payload",
        "signature": "bad_payload",
    }


@pytest.mark.parametrize("datagram", [True, False])
def test_a_stray_start_byte_reading_as_an_unknown_id_does_not_swallow_a_good_packet(
    datagram: bool,
) -> None:
    # noise: 0xFD, a length of 64, flags 0, and three bytes that read as id 0xFFFFFF (no such
    # message): it claims the 73-byte packet behind it, which must still decode
    v2 = Sender()
    noise = bytes([0xFD, 0x40, 0, 0, 0, 0, 0, 0xFF, 0xFF, 0xFF])
    g0, g1 = good(v2, 0), good(v2, 1)
    data = noise + g0 + g1
    got = everything(Framer(datagram=datagram), data)
    assert got == [
        (None, data[:76], "unknown_id"),
        ("HIGHRES_IMU", g0, ""),
        ("HIGHRES_IMU", g1, ""),
    ]


def test_an_unknown_id_frame_inside_a_rejected_frame_is_not_counted_again() -> None:
    # a bad-CRC packet whose payload holds a 14-byte frame of an unknown id: one reject
    v2 = Sender()
    inner = v2_frame(0x00FFFE, b"\x01\x02")
    outer = corrupt_crc(v2_frame(105, inner + bytes(62 - len(inner))))
    after = good(v2, 2)
    got = everything(Framer(datagram=True), outer + after)
    assert got == [(None, outer, "bad_crc"), ("HIGHRES_IMU", after, "")]


def test_a_good_packet_right_after_the_start_byte_of_an_unknown_id_frame_decodes() -> None:
    # 0xFD, then a 13-byte SYSTEM_TIME: read from the first byte its header says "signed,
    # length 253, id 0x000201" (no such message): 278 bytes claimed, the packet at byte 1
    packet = v2_frame(2, b"\x00")
    data = b"\xfd" + packet + bytes(278 - 1 - len(packet))
    assert everything(Framer(datagram=True), data) == [
        (None, data, "unknown_id"),
        ("SYSTEM_TIME", packet, ""),
    ]


def test_an_unknown_id_frame_ending_with_the_rejected_frame_it_is_in_is_not_counted() -> None:
    # an unknown-id frame of 52 bytes holding, from its byte 15, the header of another whose
    # claimed 37 bytes end exactly where it ends: one reject, then the good packet behind
    inner_header = bytes([0xFD, 25, 0, 0, 0, 0, 0, 0xFE, 0xFF, 0x00])
    payload = bytes(5) + inner_header + bytes(40 - 5 - len(inner_header))
    outer = v2_frame(0x00FFFE, payload)
    assert len(outer) == 52 and len(outer) == 15 + 12 + 25
    after = good(Sender(), 3)
    assert everything(Framer(datagram=True), outer + after) == [
        (None, outer, "unknown_id"),
        ("HIGHRES_IMU", after, ""),
    ]
