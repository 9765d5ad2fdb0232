"""Packets out of damaged bytes: every bad byte counted, no good packet lost behind it."""

from __future__ import annotations

import itertools

import numpy as np

from navkf.drivers.mavlink.framing import Framer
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
