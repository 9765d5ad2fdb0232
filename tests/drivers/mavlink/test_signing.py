"""MAVLink 2 signing: signed accepted; unsigned, wrong key, replayed rejected; the key hidden."""

from __future__ import annotations

import hashlib
import json
import socket
import time
from pathlib import Path

import pytest

from navkf.drivers import make_driver
from navkf.drivers.mavlink.framing import Framer
from navkf.drivers.mavlink.signing import (
    MAX_AHEAD_S,
    MAX_STREAMS,
    SIGNATURE_LEN,
    SIGNING_EPOCH_S,
    SignatureCheck,
    SigningKey,
    TimestampStore,
    default_state_path,
    is_signed,
    load_key,
    signing_timestamp,
)
from navkf.errors import ConfigError
from tests.conftest import free_udp_port
from tests.drivers.mavlink.packets import G, Sender

KEY = bytes(range(1, 33))
OTHER = bytes(range(101, 133))


def check_all(check: SignatureCheck, packets: list[bytes]) -> list[str | None]:
    out: list[str | None] = []
    framer = Framer(datagram=True)
    for packet in packets:
        ((msg, raw, why),) = list(framer.feed(packet))
        assert msg is not None, why
        header = msg._header
        out.append(check.check(raw, msg._type, header.srcSystem, header.srcComponent))
    return out


def imu(s: Sender, k: int) -> bytes:
    return s.highres_imu(1000 + k, (0.0, 0.0, -G))


def test_signed_packets_are_accepted_and_everything_else_rejected_by_reason() -> None:
    now = signing_timestamp(time.time_ns())
    signed = Sender(key=KEY, timestamp=now)
    first = [imu(signed, k) for k in range(3)]
    results = check_all(
        SignatureCheck(SigningKey(KEY), initial_timestamp=now),
        [
            *first,
            imu(Sender(), 3),  # unsigned MAVLink 2
            imu(Sender(mavlink1=True), 4),  # MAVLink 1 cannot be signed
            imu(Sender(key=OTHER, timestamp=now + 10), 5),  # wrong key
            first[1],  # replayed: the same packet again
            imu(Sender(key=KEY, system=2, timestamp=now - 7_000_000), 6),  # new stream, 70 s old
            imu(Sender(key=KEY, system=3, timestamp=now - 5_000_000), 7),  # 50 s old: accepted
        ],
    )
    assert results == [
        None,
        None,
        None,
        "unsigned",
        "unsigned",
        "bad_signature",
        "replayed",
        "replayed",
        None,
    ]


def test_allow_unsigned_lets_the_listed_messages_through() -> None:
    check = SignatureCheck(SigningKey(KEY), ["HEARTBEAT", "RADIO_STATUS"])
    results = check_all(check, [Sender().heartbeat(), imu(Sender(), 0)])
    assert results == [None, "unsigned"]
    assert check.counters["unsigned_allowed"] == 1


def test_a_forged_far_future_timestamp_does_not_lock_out_the_real_stream() -> None:
    """pymavlink's own check records the timestamp before the signature: ours after."""
    now = signing_timestamp(time.time_ns())
    forged = Sender(key=OTHER, timestamp=now + 10**12)
    genuine = Sender(key=KEY, timestamp=now)
    results = check_all(
        SignatureCheck(SigningKey(KEY), initial_timestamp=now),
        [imu(forged, 0), imu(genuine, 1), imu(genuine, 2)],
    )
    assert results == ["bad_signature", None, None]


def test_an_old_capture_is_a_replay_on_a_live_link() -> None:
    yesterday = signing_timestamp(time.time_ns() - 86_400 * 10**9)
    results = check_all(
        SignatureCheck.live(SigningKey(KEY)), [imu(Sender(key=KEY, timestamp=yesterday), 0)]
    )
    assert results == ["replayed"]


def test_key_files_raw_and_hex_and_the_key_never_shown(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    text = tmp_path / "hex.key"
    text.write_text(KEY.hex() + "\n")
    assert load_key(raw).secret == KEY and load_key(text).secret == KEY
    key = load_key(raw)
    for shown in (repr(key), str(key), f"{key}"):
        assert KEY.hex() not in shown and str(KEY) not in shown and str(raw) in shown
    bad = tmp_path / "bad.key"
    secret_text = "correct horse battery staple"
    bad.write_text(secret_text)
    with pytest.raises(ConfigError) as err:
        load_key(bad)
    assert secret_text not in str(err.value) and "28 bytes" in str(err.value)
    with pytest.raises(ConfigError, match="cannot be read"):
        load_key(tmp_path / "missing.key")


def test_restore_takes_stored_timestamps_but_none_beyond_the_cap(tmp_path: Path) -> None:
    now_ns = time.time_ns()
    now = signing_timestamp(now_ns)
    first = SignatureCheck.live(SigningKey(KEY))
    packet = imu(Sender(key=KEY, timestamp=now + 100), 0)
    assert first.check(packet, "HIGHRES_IMU", 1, 1, now_ns) is None
    store = TimestampStore(tmp_path / "s.json")
    store.save(first)
    again = SignatureCheck.live(SigningKey(KEY))
    assert again.restore(store.load(), now_ns) == 0
    assert again.check(packet, "HIGHRES_IMU", 1, 1, now_ns) == "replayed"  # the same packet
    # a stored stream beyond the cap (written by an older navkf, say) is dropped, not trusted
    cap = round(MAX_AHEAD_S * 1e5)
    data = {"version": 1, "timestamp": now + 10 * cap, "streams": [[0, 1, 1, now + 10 * cap]]}
    third = SignatureCheck.live(SigningKey(KEY))
    assert third.restore(data, now_ns) == 1
    assert now <= third.timestamp <= now + cap + 1
    ok = imu(Sender(key=KEY, timestamp=now + 200), 0)
    assert third.check(ok, "HIGHRES_IMU", 1, 1, now_ns) is None
    for bad in ({"version": 2}, [], {"version": 1, "timestamp": 1, "streams": [[0, 1]]}):
        with pytest.raises(ValueError):
            SignatureCheck(SigningKey(KEY)).restore(bad, now_ns)


def test_a_timestamp_just_inside_the_cap_is_accepted_just_beyond_refused() -> None:
    now_ns = time.time_ns()
    cap = round(MAX_AHEAD_S * 1e5)
    check = SignatureCheck(SigningKey(KEY))
    now = signing_timestamp(now_ns)
    beyond = imu(Sender(system=2, key=KEY, timestamp=now + cap + 10), 0)
    inside = imu(Sender(system=3, key=KEY, timestamp=now + cap - 10), 0)
    assert check.check(beyond, "HIGHRES_IMU", 2, 1, now_ns) == "future"
    assert check.check(inside, "HIGHRES_IMU", 3, 1, now_ns) is None
    assert len(check.events) == 1 and "refused as `future`" in check.events[0]


@pytest.mark.parametrize("content", [b"{not json", b"[]", b"x" * ((1 << 20) + 1)])
def test_a_damaged_signing_state_is_ignored_with_an_event_and_rewritten(
    tmp_path: Path, content: bytes
) -> None:
    key_file, state = tmp_path / "fc.key", tmp_path / "state.json"
    key_file.write_bytes(KEY)
    state.write_bytes(content)
    port = free_udp_port()
    driver = make_driver(
        "mavlink",
        source="fc",
        url=f"udpin:127.0.0.1:{port}",
        signing_key=str(key_file),
        signing_state=str(state),
    )
    driver.open()
    try:
        (event,) = driver.take_events()
        assert event.startswith(f"fc: signing state {state} ignored (") and "clock" in event
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(imu(Sender(key=KEY), 1), ("127.0.0.1", port))
            deadline = time.monotonic() + 5
            while not driver.stats().get("signed_accepted") and time.monotonic() < deadline:
                driver.poll()
    finally:
        driver.close()
    assert driver.stats()["signed_accepted"] == 1
    assert json.loads(state.read_text())["streams"][0][:3] == [0, 1, 1]  # rewritten at close


# -- the signature and the stream clocks, one rule at a time ---------------------------------
def exact_now_ns(timestamp: int) -> int:
    """The UNIX time in ns whose signing timestamp is exactly ``timestamp``."""
    return SIGNING_EPOCH_S * 10**9 + timestamp * 10_000


def test_signing_timestamps_count_10_us_from_2015() -> None:
    epoch_ns = SIGNING_EPOCH_S * 10**9
    assert signing_timestamp(epoch_ns) == 0
    assert signing_timestamp(epoch_ns + 10_000) == 1
    assert signing_timestamp(epoch_ns + 10**9) == 100_000
    assert signing_timestamp(epoch_ns + 86_400 * 10**9 + 9_999) == 8_640_000_000
    assert signing_timestamp(epoch_ns - 10**9) == 0  # before 2015: clamped, never negative


def test_a_forged_sixth_signature_byte_is_refused() -> None:
    now = signing_timestamp(time.time_ns())
    packet = bytearray(imu(Sender(key=KEY, timestamp=now), 0))
    for index in (-1, -6):  # the 6th and the 1st byte of the signature
        forged = bytearray(packet)
        forged[index] ^= 0x01
        check = SignatureCheck(SigningKey(KEY), initial_timestamp=now)
        assert check.check(bytes(forged), "HIGHRES_IMU", 1, 1) == "bad_signature"
        assert check.counters["signed_accepted"] == 0
    check = SignatureCheck(SigningKey(KEY), initial_timestamp=now)
    assert check.check(bytes(packet), "HIGHRES_IMU", 1, 1) is None  # the genuine one


def test_a_packet_too_short_for_a_signature_block_is_not_signed() -> None:
    head = bytes([0xFD, 0, 0x01])
    assert not is_signed(head + bytes(SIGNATURE_LEN - 3))  # 13 bytes: no room for a frame
    assert is_signed(head + bytes(SIGNATURE_LEN - 2))
    assert not is_signed(bytes([0xFD, 0, 0x00]) + bytes(40))  # the flag clear
    assert not is_signed(bytes([0xFE, 0, 0x01]) + bytes(40))  # MAVLink 1


def test_the_newest_timestamp_advances_so_a_new_stream_far_behind_it_is_a_replay() -> None:
    check = SignatureCheck(SigningKey(KEY))  # a log: no clock
    assert check.timestamp == 0 and check.changed is False
    t = 50_000_000
    assert check.check(imu(Sender(key=KEY, timestamp=t), 0), "HIGHRES_IMU", 1, 1) is None
    assert check.timestamp == t and check.changed
    old = imu(Sender(system=2, key=KEY, timestamp=t - 6_000_001), 0)
    assert check.check(old, "HIGHRES_IMU", 2, 1) == "replayed"
    edge = imu(Sender(system=3, key=KEY, timestamp=t - 6_000_000), 0)  # exactly a minute
    assert check.check(edge, "HIGHRES_IMU", 3, 1) is None
    assert check.timestamp == t  # an older stream does not move the newest back
    assert check.counters["signed_accepted"] == 2
    check.snapshot()
    assert check.changed is False


def test_each_component_and_link_is_its_own_stream() -> None:
    """The same timestamp from another component or link is not a replay of the first."""
    t = 80_000_000
    check = SignatureCheck(SigningKey(KEY), initial_timestamp=t)
    results = [
        check.check(imu(Sender(1, 1, key=KEY, timestamp=t), 0), "HIGHRES_IMU", 1, 1),
        check.check(imu(Sender(1, 2, key=KEY, timestamp=t), 0), "HIGHRES_IMU", 1, 2),
        check.check(imu(Sender(2, 1, key=KEY, timestamp=t), 0), "HIGHRES_IMU", 2, 1),
        check.check(imu(Sender(1, 1, key=KEY, link_id=7, timestamp=t), 0), "HIGHRES_IMU", 1, 1),
        check.check(imu(Sender(1, 2, key=KEY, timestamp=t), 0), "HIGHRES_IMU", 1, 2),
    ]
    assert results == [None, None, None, None, "replayed"]
    streams = sorted(tuple(s[:3]) for s in check.snapshot()["streams"])
    assert streams == [(0, 1, 1), (0, 1, 2), (0, 2, 1), (7, 1, 1)]


def test_a_timestamp_exactly_at_the_cap_is_accepted_and_each_future_one_counted() -> None:
    t = 90_000_000
    now_ns = exact_now_ns(t)
    cap = round(MAX_AHEAD_S * 1e5)
    check = SignatureCheck(SigningKey(KEY))
    at_cap = imu(Sender(system=2, key=KEY, timestamp=t + cap), 0)
    assert check.check(at_cap, "HIGHRES_IMU", 2, 1, now_ns) is None
    for ahead in (10_050_010, 2 * cap):  # 100.5001 s, then 120 s
        beyond = imu(Sender(system=3, key=KEY, timestamp=t + ahead), 0)
        assert check.check(beyond, "HIGHRES_IMU", 3, 1, now_ns) == "future"
    assert check.counters["future"] == 2
    (event,) = check.events  # said once, with the whole seconds ahead
    assert "system 3 component 1 is 101 s ahead of the local clock" in event


def test_allowed_unsigned_messages_are_each_counted() -> None:
    check = SignatureCheck(SigningKey(KEY), ["HEARTBEAT"])
    for _ in range(3):
        assert check.check(Sender().heartbeat(), "HEARTBEAT", 1, 1) is None
    assert check.counters["unsigned_allowed"] == 3


def test_beyond_max_streams_a_new_stream_is_refused_a_known_one_still_accepted() -> None:
    t = 70_000_000
    check = SignatureCheck(SigningKey(KEY), initial_timestamp=t)
    streams = [[0, s // 256 + 1, s % 256, t] for s in range(MAX_STREAMS)]
    assert check.restore({"version": 1, "timestamp": t, "streams": streams}, exact_now_ns(t)) == 0
    known = imu(Sender(1, 5, key=KEY, timestamp=t + 1), 0)
    assert check.check(known, "HIGHRES_IMU", 1, 5) is None
    new = imu(Sender(200, 1, key=KEY, timestamp=t + 1), 0)
    assert check.check(new, "HIGHRES_IMU", 200, 1) == "too_many_streams"


def test_restore_keeps_each_streams_newest_and_drops_only_those_beyond_the_cap() -> None:
    t = 60_000_000
    now_ns = exact_now_ns(t)
    limit = t + round(MAX_AHEAD_S * 1e5)
    check = SignatureCheck(SigningKey(KEY))
    streams = [
        [0, 1, 1, limit + 1],  # beyond: dropped
        [0, 1, 2, limit + 5],  # beyond: dropped
        [0, 1, 3, limit],  # at the cap: kept
        [0, 1, 4, 500],
        [0, 1, 4, 300],  # the same stream again, older: the newer stays
        [0, 1, 5, 0],
    ]
    assert check.restore({"version": 1, "timestamp": 10, "streams": streams}, now_ns) == 2
    assert check.timestamp == 10
    kept = {tuple(s[:3]): s[3] for s in check.snapshot()["streams"]}
    assert kept == {(0, 1, 3): limit, (0, 1, 4): 500, (0, 1, 5): 0}
    assert check.check(imu(Sender(1, 4, key=KEY, timestamp=400), 0), "HIGHRES_IMU", 1, 4) == (
        "replayed"
    )
    assert check.check(imu(Sender(1, 5, key=KEY, timestamp=1), 0), "HIGHRES_IMU", 1, 5) is None


@pytest.mark.parametrize(
    ("data", "why"),
    [
        ({"version": 1, "timestamp": "10", "streams": []}, "timestamp or streams missing"),
        ({"version": 1, "timestamp": 10, "streams": {}}, "timestamp or streams missing"),
        ({"version": 1, "timestamp": 10}, "timestamp or streams missing"),
        ({"version": 1, "timestamp": 10, "streams": [[]]}, "bad stream entry"),
        ({"version": 1, "timestamp": 10, "streams": [[0, 1, 1]]}, "bad stream entry"),
        ({"version": 1, "timestamp": 10, "streams": [[0, 1, "x", 5]]}, "bad stream entry"),
        ({"version": 1, "timestamp": 10, "streams": [[0, 1, 1, -5]]}, "bad stream entry"),
        ({"version": 1, "timestamp": 10, "streams": [[0, 1, 1, 2.5]]}, "bad stream entry"),
        ({"version": 2, "timestamp": 10, "streams": []}, "not a navkf signing state"),
    ],
)
def test_a_malformed_signing_state_is_refused_saying_what_is_wrong(data: object, why: str) -> None:
    check = SignatureCheck(SigningKey(KEY))
    with pytest.raises(ValueError, match=f"^{why}"):
        check.restore(data, time.time_ns())
    assert check.snapshot()["streams"] == [] and check.timestamp == 0  # nothing taken


def test_signing_key_length_and_what_it_shows() -> None:
    for length in (0, 31, 33, 64):
        with pytest.raises(ValueError, match=r"^a MAVLink signing key is 32 bytes$"):
            SigningKey(bytes(length))
    assert repr(SigningKey(KEY)) == "SigningKey(<32 bytes from memory>)"


def test_a_hex_key_file_is_named_by_its_path_and_a_missing_one_by_the_option(
    tmp_path: Path,
) -> None:
    text = tmp_path / "hex.key"
    text.write_text(f"  {KEY.hex().upper()}\n")
    key = load_key(text)
    assert key.secret == KEY and key.path == str(text) and str(text) in repr(key)
    with pytest.raises(ConfigError, match=r"^signing_key: .*missing.key"):
        load_key(tmp_path / "missing.key")


def test_the_state_file_is_one_per_key_with_a_name_stable_across_releases(tmp_path: Path) -> None:
    path = default_state_path(SigningKey(KEY), tmp_path)
    # the name is the documented digest, so that an upgraded navkf finds the file it wrote
    digest = hashlib.sha256(b"navkf signing state\0" + KEY).hexdigest()[:16]
    assert path == tmp_path / "signing" / f"{digest}.json"
    other = default_state_path(SigningKey(OTHER), tmp_path)
    assert other.parent == path.parent and other.name != path.name
    assert KEY.hex()[:16] not in path.name


def store_bytes(tmp_path: Path, content: bytes) -> TimestampStore:
    path = tmp_path / "state.json"
    path.write_bytes(content)
    return TimestampStore(path)


def test_a_state_file_of_exactly_the_maximum_size_is_read_one_byte_more_refused(
    tmp_path: Path,
) -> None:
    limit = TimestampStore.MAX_BYTES
    head = b'{"version": 1, "timestamp": 5, "streams": [], "pad": "'
    exact = head + b"x" * (limit - len(head) - 2) + b'"}'
    assert len(exact) == limit
    assert store_bytes(tmp_path, exact).load()["timestamp"] == 5  # type: ignore[index]
    with pytest.raises(ValueError, match=f"^larger than {limit} bytes$"):
        store_bytes(tmp_path, exact + b" ").load()
    # bytes, not characters: half as many two-byte characters are as large
    with pytest.raises(ValueError, match=r"^larger than"):
        store_bytes(tmp_path, b'"' + "é".encode() * (limit // 2) + b'"').load()


def test_an_unreadable_state_file_says_why(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"^not JSON"):
        store_bytes(tmp_path, b"{").load()
    (tmp_path / "folder").mkdir()
    with pytest.raises(ValueError, match=r"^not a regular file$"):
        TimestampStore(tmp_path / "folder").load()
    (tmp_path / "file").write_bytes(b"")
    with pytest.raises(ValueError, match=r"^Not a directory$"):
        TimestampStore(tmp_path / "file" / "state.json").load()
    assert TimestampStore(tmp_path / "none.json").load() is None


def test_save_makes_the_folders_and_load_gives_back_the_snapshot(tmp_path: Path) -> None:
    t = 40_000_000
    check = SignatureCheck(SigningKey(KEY), initial_timestamp=t)
    assert check.check(imu(Sender(key=KEY, timestamp=t + 3), 0), "HIGHRES_IMU", 1, 1) is None
    store = TimestampStore(tmp_path / "a" / "b" / "state.json")
    store.save(check)
    assert store.load() == {"version": 1, "timestamp": t + 3, "streams": [[0, 1, 1, t + 3]]}
    assert sorted(p.name for p in store.path.parent.iterdir()) == ["state.json"]  # no temp left
