"""MAVLink 2 signing: signed accepted; unsigned, wrong key, replayed rejected; the key hidden."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import pytest

from navkf.drivers import make_driver
from navkf.drivers.mavlink.framing import Framer
from navkf.drivers.mavlink.signing import (
    MAX_AHEAD_S,
    SignatureCheck,
    SigningKey,
    TimestampStore,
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
