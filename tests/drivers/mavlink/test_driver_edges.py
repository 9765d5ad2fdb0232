"""MavlinkDriver's edges, driven by calling ``open``/``poll``/``close`` in the test's thread.

No reader thread: each ``poll`` is one step, so counters, link states, saved signing
state and events can be compared after each. Sockets are real and bound to 127.0.0.1;
a tlog's pacing runs on a fake clock.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import struct
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from navkf.core.samples import AccelSample, PositionFix, Sample
from navkf.drivers import make_driver
from navkf.drivers.mavlink import driver as driver_module
from navkf.drivers.mavlink.driver import MavlinkDriver
from navkf.drivers.mavlink.options import MavlinkOptions
from navkf.drivers.mavlink.signing import SigningKey, default_state_path, signing_timestamp
from navkf.errors import DriverError
from navkf.util.pacing import Pacer
from tests.conftest import free_udp_port
from tests.drivers.mavlink.packets import G, Sender

KEY = bytes(range(40, 72))
T0_US = 1_700_000_000 * 10**6


def new(**options: Any) -> MavlinkDriver:
    driver = make_driver("mavlink", source="fc", **options)
    assert isinstance(driver, MavlinkDriver)
    return driver


@contextmanager
def opened(**options: Any) -> Iterator[MavlinkDriver]:
    driver = new(**options)
    driver.open()
    try:
        yield driver
    finally:
        driver.close()


def poll_until(driver: MavlinkDriver, n: int, timeout_s: float = 5.0) -> list[Sample]:
    """Poll until ``n`` samples came (or the time is up)."""
    out: list[Sample] = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out.extend(driver.poll() or [])
    return out


def poll_for(driver: MavlinkDriver, seconds: float) -> list[Sample]:
    out: list[Sample] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        out.extend(driver.poll() or [])
    return out


def accels(samples: list[Sample]) -> list[float]:
    """The accelerations, all samples being AccelSample."""
    assert all(isinstance(x, AccelSample) for x in samples)
    return [x.accel_mps2 for x in samples if isinstance(x, AccelSample)]


def imu(s: Sender, k: int, a: float = 0.0) -> bytes:
    return s.highres_imu(1_000 + k * 10_000, (0.0, 0.0, -G - a))


def write_tlog(path: Path, records: list[tuple[int, bytes]]) -> Path:
    path.write_bytes(b"".join(struct.pack(">Q", t) + p for t, p in records))
    return path


class FakeTime:
    """A monotonic clock in ns that only moves when slept on."""

    def __init__(self) -> None:
        self.ns = 10**12
        self.sleeps: list[float] = []

    def clock(self) -> int:
        return self.ns

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.ns += round(seconds * 1e9)


def tlog_driver(path: Path, fake: FakeTime, **options: Any) -> MavlinkDriver:
    driver = new(url=str(path), **options)
    driver.open()
    driver._pacer = Pacer(1.0, clock=fake.clock, sleep=fake.sleep)
    return driver


# -- tlog ---------------------------------------------------------------------------------


def test_a_tlog_is_read_in_batches_of_256_then_ends(tmp_path: Path) -> None:
    s = Sender()
    records = [(T0_US + k * 10_000, imu(s, k)) for k in range(600)]
    fake = FakeTime()
    driver = tlog_driver(write_tlog(tmp_path / "burst.tlog", records), fake)
    driver._pacer = Pacer(None, clock=fake.clock, sleep=fake.sleep)  # every record due
    assert driver.stats()["link"] == "connected"
    sizes = []
    for _ in range(5):
        got = driver.poll()
        sizes.append(None if got is None else len(got))
    assert sizes == [256, 256, 88, None, None]
    assert fake.sleeps == []
    assert driver.stats()["received"] == 600
    driver.close()


def test_a_tlog_is_paced_by_its_record_times(tmp_path: Path) -> None:
    s = Sender()
    records = [(T0_US, imu(s, 0, 1.0)), (T0_US + 520_000, imu(s, 1, 2.0))]
    records.append((T0_US + 520_000, imu(s, 2, 3.0)))
    fake = FakeTime()
    driver = tlog_driver(write_tlog(tmp_path / "slow.tlog", records), fake)
    first = driver.poll()
    assert first is not None and accels(first) == pytest.approx([1.0], abs=1e-5)
    assert fake.sleeps == []  # the next one is not due: what was read goes out first
    second = driver.poll()
    assert second is not None
    assert accels(second) == pytest.approx([2.0, 3.0], abs=1e-5)
    assert fake.sleeps == pytest.approx([0.05] * 10 + [0.02], abs=1e-9)
    assert driver.poll() is None
    driver.close()


def test_a_damaged_tlog_record_is_rejected_and_the_rest_map(tmp_path: Path) -> None:
    s = Sender()
    bad = bytearray(imu(s, 1))
    bad[-2] ^= 0x55
    records = [(T0_US, imu(s, 0, 1.0)), (T0_US, bytes(bad)), (T0_US, imu(s, 2, 1.5))]
    fake = FakeTime()
    driver = tlog_driver(write_tlog(tmp_path / "bad.tlog", records), fake)
    got = driver.poll()
    assert got is not None and accels(got) == pytest.approx([1.0, 1.5], abs=1e-5)
    assert driver.poll() is None
    stats = driver.stats()
    assert stats["rejected"] == 1 and stats["rejected_by_reason"] == {"bad_crc": 1}
    driver.close()


def test_a_tlog_removed_before_open_is_a_driver_error(tmp_path: Path) -> None:
    s = Sender()
    path = write_tlog(tmp_path / "gone.tlog", [(T0_US, imu(s, 0))])
    driver = new(url=str(path))
    path.unlink()
    with pytest.raises(DriverError) as err:
        driver.open()
    assert str(err.value).startswith("mavlink source 'fc': ")
    assert "gone.tlog" in str(err.value)


def test_a_signed_tlog_is_checked_against_its_own_times(tmp_path: Path) -> None:
    """An old capture: signed long ago, still accepted from a log (not from a live link)."""
    key_file = tmp_path / "fc.key"
    key_file.write_bytes(KEY)
    then_ns = time.time_ns() - 1000 * 10**9  # about 17 minutes ago
    signed = Sender(key=KEY, timestamp=signing_timestamp(then_ns))
    t_us = then_ns // 1000
    records = [(t_us, imu(signed, k, 0.5)) for k in range(3)]
    records.append((t_us, imu(Sender(), 3)))  # unsigned
    records.append((t_us, records[1][1]))  # replayed
    records.append((t_us, Sender().heartbeat()))  # unsigned, allowed
    fake = FakeTime()
    state = tmp_path / "state.json"
    driver = tlog_driver(
        write_tlog(tmp_path / "signed.tlog", records),
        fake,
        signing_key=str(key_file),
        signing_state=str(state),
        allow_unsigned=["HEARTBEAT"],
    )
    got = driver.poll()
    assert driver.poll() is None
    driver.close()
    assert got is not None and len(got) == 3
    stats = driver.stats()
    assert stats["signing"] is True and stats["signed_accepted"] == 3
    assert stats["unsigned_allowed"] == 1
    assert stats["rejected_by_reason"] == {"unsigned": 1, "replayed": 1}
    assert not state.exists()  # a log's timestamps are not kept


# -- poll before open, options ------------------------------------------------------------


def test_poll_before_open_returns_nothing() -> None:
    driver = new(url=f"udpin:127.0.0.1:{free_udp_port()}")
    assert driver.poll() == []
    stats = driver.stats()
    assert stats["link"] == "waiting" and stats["signing"] is False
    assert stats["url"] == str(driver.url) and "udpin" in stats["url"]
    assert "rejected_by_reason" not in stats


def test_effective_options_are_every_field_with_lists(tmp_path: Path) -> None:
    key_file = tmp_path / "fc.key"
    key_file.write_bytes(KEY)
    driver = new(
        url="udpin:127.0.0.1:14550",
        line_origin=[47.0, 8.0],
        allow_unsigned=["HEARTBEAT"],
        signing_key=str(key_file),
    )
    options = driver.effective_options()
    names = [f.name for f in dataclasses.fields(MavlinkOptions)]
    assert list(options) == names
    assert options["line_origin"] == [47.0, 8.0] and isinstance(options["line_origin"], list)
    assert options["allow_unsigned"] == ["HEARTBEAT"]
    assert isinstance(options["allow_unsigned"], list)
    assert options["url"] == "udpin:127.0.0.1:14550"
    assert options["signing_key"] == str(key_file)
    assert KEY.hex() not in repr(options)


# -- UDP: datagrams, loss ------------------------------------------------------------------


def test_udp_datagrams_are_not_joined() -> None:
    """A packet split over two datagrams is two bad datagrams, not one packet."""
    port = free_udp_port()
    s = Sender()
    packet = imu(s, 0)
    with (
        opened(url=f"udpin:127.0.0.1:{port}") as driver,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
    ):
        tx.sendto(packet[:20], ("127.0.0.1", port))
        tx.sendto(packet[20:], ("127.0.0.1", port))
        tx.sendto(imu(s, 1, 1.0), ("127.0.0.1", port))
        got = poll_until(driver, 1)
        stats = driver.stats()
    assert accels(got) == pytest.approx([1.0], abs=1e-5)
    assert stats["received"] == 1 and stats["rejected"] >= 2


def test_udp_silence_is_lost_after_the_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(driver_module, "LINK_TIMEOUT_S", 0.4)
    port = free_udp_port()
    s = Sender()
    with (
        opened(url=f"udpin:127.0.0.1:{port}") as driver,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx,
    ):
        assert driver.link_state == "waiting"
        poll_for(driver, 0.6)
        assert driver.link_state == "waiting"  # never heard: not lost
        tx.sendto(imu(s, 0), ("127.0.0.1", port))
        assert len(poll_until(driver, 1)) == 1
        assert driver.link_state == "connected"
        assert driver.stats().get("reconnects", 0) == 0  # a first packet is no return
        heard = time.monotonic()
        while driver.link_state == "connected" and time.monotonic() < heard + 5:
            driver.poll()
        silent_s = time.monotonic() - heard
        assert driver.link_state == "lost"
        assert 0.35 <= silent_s <= 2.0
        assert driver.last_error == "link lost: no packet for 0.4 s"
        poll_for(driver, 0.2)
        assert driver.stats()["link_lost"] == 1  # counted once
        tx.sendto(imu(s, 1), ("127.0.0.1", port))
        assert len(poll_until(driver, 1)) == 1
        stats = driver.stats()
    assert stats["link"] == "connected" and stats["reconnects"] == 1 and stats["link_lost"] == 1


def _tcp_server(backlog: int) -> tuple[socket.socket, int]:
    """A TCP listener on 127.0.0.1 (a free port; accept bounded at 5 s) and its port."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(backlog)
    server.settimeout(5)
    return server, server.getsockname()[1]


# -- TCP: a cut packet, a peer that is gone -------------------------------------------------


def test_tcp_loss_rejects_the_cut_packet_and_retries_each_period(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(driver_module, "RECONNECT_PERIOD_S", 0.3)
    server, port = _tcp_server(1)
    s = Sender()
    driver = new(url=f"tcp:127.0.0.1:{port}")
    try:
        driver.open()
        conn, _ = server.accept()
        conn.sendall(imu(s, 0, 1.0) + imu(s, 1)[:20])
        got = poll_until(driver, 1)
        assert accels(got) == pytest.approx([1.0], abs=1e-5)
        conn.close()
        server.close()  # nobody to reconnect to
        deadline = time.monotonic() + 5
        while driver.link_state != "lost" and time.monotonic() < deadline:
            driver.poll()
        assert driver.link_state == "lost"
        assert driver.stats()["rejected_by_reason"] == {"truncated": 1}
        assert driver.last_error.startswith("link lost: ")
        assert driver.last_error.endswith("closed by the peer")
        # each poll waits at most 50 ms; a reconnect is tried once per period
        t0 = time.monotonic()
        durations = []
        while time.monotonic() < t0 + 1.0:
            start = time.monotonic()
            assert driver.poll() == []
            durations.append(time.monotonic() - start)
        assert max(durations) < 1.0  # (the exact waits: test_tcp_reconnects_once_per_period)
        assert len(durations) >= 5
        assert driver.last_error.startswith("link lost; reconnecting: ")
        stats = driver.stats()
        assert (
            stats["link"] == "lost" and stats["link_lost"] == 1 and stats.get("reconnects", 0) == 0
        )
    finally:
        driver.close()
        server.close()


def test_tcp_reconnect_waits_for_its_period(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(driver_module, "RECONNECT_PERIOD_S", 0.5)
    server, port = _tcp_server(2)
    s = Sender()
    driver = new(url=f"tcp:127.0.0.1:{port}")
    try:
        driver.open()
        conn, _ = server.accept()
        conn.sendall(imu(s, 0))
        assert len(poll_until(driver, 1)) == 1
        conn.close()
        deadline = time.monotonic() + 5
        while driver.link_state != "lost" and time.monotonic() < deadline:
            driver.poll()
        lost_at = time.monotonic()
        assert driver.link_state == "lost"
        server.settimeout(3)
        # the driver reconnects once the period is over, not before
        while driver.link_state == "lost" and time.monotonic() < lost_at + 5:
            driver.poll()
        waited = time.monotonic() - lost_at
        assert driver.link_state == "connected"
        assert 0.4 <= waited <= 2.0, waited
        again, _ = server.accept()
        again.sendall(imu(s, 50, 2.0))
        got = poll_until(driver, 1)
        again.close()
        assert accels(got) == pytest.approx([2.0], abs=1e-5)
        stats = driver.stats()
        assert stats["reconnects"] == 1 and stats["link_lost"] == 1
    finally:
        driver.close()
        server.close()


# -- signing state across restarts ----------------------------------------------------------


def signed_udp(tmp_path: Path, **options: Any) -> tuple[MavlinkDriver, int, Path]:
    key_file = tmp_path / "fc.key"
    key_file.write_bytes(KEY)
    port = free_udp_port()
    driver = new(url=f"udpin:127.0.0.1:{port}", signing_key=str(key_file), **options)
    return driver, port, key_file


def send(port: int, *packets: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for p in packets:
            tx.sendto(p, ("127.0.0.1", port))


def test_signing_state_is_saved_at_most_once_a_second_and_at_close(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(driver_module, "time", FakeMonotonic())  # a second never passes
    state = tmp_path / "st" / "fc.json"
    driver, port, _ = signed_udp(tmp_path, signing_state=str(state))
    now = signing_timestamp(time.time_ns())
    s = Sender(key=KEY, timestamp=now)
    driver.open()
    try:
        send(port, imu(s, 0))
        assert len(poll_until(driver, 1)) == 1
        first = json.loads(state.read_text())
        assert first["streams"] == [[0, 1, 1, now]]
        send(port, imu(s, 1))
        assert len(poll_until(driver, 1)) == 1
        assert json.loads(state.read_text()) == first  # not yet: within the second
    finally:
        driver.close()
    assert json.loads(state.read_text())["streams"] == [[0, 1, 1, now + 1]]
    assert driver.stats().get("signing_state_loaded", 0) == 0
    # no state file yet: nothing loaded, nothing dropped, nothing to note
    assert not [e for e in driver.take_events() if "signing state" in e]


def test_signing_state_is_saved_again_after_a_second(tmp_path: Path) -> None:
    state = tmp_path / "fc.json"
    driver, port, _ = signed_udp(tmp_path, signing_state=str(state))
    now = signing_timestamp(time.time_ns())
    s = Sender(key=KEY, timestamp=now)
    driver.open()
    try:
        send(port, imu(s, 0))
        assert len(poll_until(driver, 1)) == 1
        poll_for(driver, 1.1)
        send(port, imu(s, 1))
        assert len(poll_until(driver, 1)) == 1
        assert json.loads(state.read_text())["streams"] == [[0, 1, 1, now + 1]]
    finally:
        driver.close()


def test_a_restart_refuses_what_was_seen_before_it(tmp_path: Path) -> None:
    state = tmp_path / "fc.json"
    now = signing_timestamp(time.time_ns())
    s = Sender(key=KEY, timestamp=now)
    packets = [imu(s, k) for k in range(3)]
    driver, port, key_file = signed_udp(tmp_path, signing_state=str(state))
    driver.open()
    try:
        send(port, packets[1])
        assert len(poll_until(driver, 1)) == 1
    finally:
        driver.close()
    again = new(url=f"udpin:127.0.0.1:{port}", signing_key=str(key_file), signing_state=str(state))
    again.open()
    try:
        assert again.stats()["signing_state_loaded"] == 1
        send(port, packets[0], packets[1], packets[2])
        got = poll_until(again, 1)
        poll_for(again, 0.2)
        stats = again.stats()
    finally:
        again.close()
    assert len(got) == 1
    assert stats["rejected_by_reason"] == {"replayed": 2} and stats["signed_accepted"] == 1
    assert not [e for e in again.take_events() if "signing state" in e]


def test_the_default_state_file_is_under_the_state_folder(tmp_path: Path) -> None:
    driver, port, _ = signed_udp(tmp_path)
    s = Sender(key=KEY, timestamp=signing_timestamp(time.time_ns()))
    driver.open()
    try:
        send(port, imu(s, 0))
        assert len(poll_until(driver, 1)) == 1
    finally:
        driver.close()
    expected = default_state_path(SigningKey(KEY), Path(os.environ["XDG_STATE_HOME"]) / "navkf")
    assert expected.is_file()
    assert json.loads(expected.read_text())["version"] == 1


def test_a_home_relative_state_path_is_expanded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    driver, port, _ = signed_udp(tmp_path, signing_state="~/fc.json")
    s = Sender(key=KEY, timestamp=signing_timestamp(time.time_ns()))
    driver.open()
    try:
        send(port, imu(s, 0))
        assert len(poll_until(driver, 1)) == 1
    finally:
        driver.close()
    assert (tmp_path / "home" / "fc.json").is_file()


def test_an_unreadable_state_is_noted_once_and_ignored(tmp_path: Path) -> None:
    state = tmp_path / "fc.json"
    state.write_text("{not json")
    driver, port, _ = signed_udp(tmp_path, signing_state=str(state))
    s = Sender(key=KEY, timestamp=signing_timestamp(time.time_ns()))
    driver.open()
    try:
        events = driver.take_events()
        assert len(events) == 1
        assert events[0].startswith(f"fc: signing state {state} ignored (not JSON (")
        assert events[0].endswith("); starting from the clock")
        assert driver.stats().get("signing_state_loaded", 0) == 0
        send(port, imu(s, 0))
        assert len(poll_until(driver, 1)) == 1
        assert not [e for e in driver.take_events() if "signing state" in e]
    finally:
        driver.close()
    assert json.loads(state.read_text())["version"] == 1  # written over


def test_a_state_far_ahead_of_the_clock_is_dropped_with_a_note(tmp_path: Path) -> None:
    state = tmp_path / "fc.json"
    now = signing_timestamp(time.time_ns())
    ahead = now + 10**8  # about 17 minutes ahead
    state.write_text(
        json.dumps({"version": 1, "timestamp": now, "streams": [[0, 1, 1, ahead], [0, 2, 1, now]]})
    )
    driver, port, _ = signed_udp(tmp_path, signing_state=str(state))
    driver.open()
    try:
        assert driver.stats()["signing_state_loaded"] == 1
        events = driver.take_events()
        assert events == [
            f"fc: signing state {state}: 1 stream timestamp(s) more than 60 s ahead of the "
            "clock ignored"
        ]
        # system 1's stream was dropped: its next packet is accepted
        send(port, imu(Sender(key=KEY, timestamp=now + 5), 0))
        assert len(poll_until(driver, 1)) == 1
    finally:
        driver.close()


def test_a_state_that_cannot_be_written_is_counted_and_noted_once(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    state = blocker / "fc.json"  # under a file: cannot be created
    driver, port, _ = signed_udp(tmp_path, signing_state=str(state))
    now = signing_timestamp(time.time_ns())
    s = Sender(key=KEY, timestamp=now)
    driver.open()
    try:
        assert driver.take_events() == [
            f"fc: signing state {state} ignored (Not a directory); starting from the clock"
        ]
        send(port, imu(s, 0))
        assert len(poll_until(driver, 1)) == 1
        assert driver.stats()["signing_state_errors"] == 1
        events = [e for e in driver.take_events() if "signing state" in e]
        assert events == [f"fc: cannot write signing state {state}: File exists"]
    finally:
        driver.close()
    assert driver.stats()["signing_state_errors"] == 2
    assert not [e for e in driver.take_events() if "signing state" in e]  # noted once


def test_nothing_to_save_when_no_signed_packet_came(tmp_path: Path) -> None:
    state = tmp_path / "fc.json"
    driver, port, _ = signed_udp(tmp_path, signing_state=str(state), allow_unsigned=["HEARTBEAT"])
    driver.open()
    try:
        send(port, Sender().heartbeat())
        deadline = time.monotonic() + 5
        while driver.stats().get("unsigned_allowed", 0) < 1 and time.monotonic() < deadline:
            driver.poll()
    finally:
        driver.close()
    assert not state.exists()


# -- status and events ----------------------------------------------------------------------


def test_stats_merge_the_mapper_and_signing_counts(tmp_path: Path) -> None:
    driver, port, _ = signed_udp(tmp_path, signing_state=str(tmp_path / "st.json"))
    now = signing_timestamp(time.time_ns())
    s = Sender(key=KEY, timestamp=now)
    future = Sender(key=KEY, timestamp=now + 10**8)
    bad_crc = bytearray(imu(Sender(), 3))
    bad_crc[-2] ^= 0x55
    driver.open()
    try:
        send(
            port,
            imu(s, 0, 1.0),
            s.highres_imu(2_000, (float("nan"), 0.0, -G)),  # the mapper refuses it
            bytes(bad_crc),  # the framer does
            imu(future, 5),  # the signing check does
            imu(Sender(), 6),  # unsigned
        )
        got = poll_until(driver, 1)
        deadline = time.monotonic() + 5
        while driver.stats()["rejected"] < 4 and time.monotonic() < deadline:
            driver.poll()
        stats = driver.stats()
        events = driver.take_events()
    finally:
        driver.close()
    assert accels(got) == pytest.approx([1.0], abs=1e-5)
    assert stats["rejected"] == 4
    assert stats["rejected_by_reason"] == {
        "non_finite": 1,
        "bad_crc": 1,
        "future": 1,
        "unsigned": 1,
    }
    assert stats["signing"] is True and stats["signed_accepted"] == 2
    assert "future" not in {k for k in stats if k != "rejected_by_reason"}
    assert "mapped" not in stats
    assert stats["received"] == 4
    json.dumps(stats)
    signing_notes = [e for e in events if "ahead of the local clock" in e]
    assert len(signing_notes) == 1
    assert signing_notes[0].startswith("fc: a signed packet of system 1 component 1 is 1000 s ")


def test_events_of_every_kind_each_once_with_the_source(tmp_path: Path) -> None:
    """The mapper's notes already name the source; the timeline's get it prefixed."""
    port = free_udp_port()
    s = Sender()
    before = [s.highres_imu(600_000_000 + k * 10_000, (0.0, 0.0, -G)) for k in range(20)]
    after = [s.highres_imu(1_000_000 + k * 10_000, (0.0, 0.0, -G)) for k in range(30)]
    with opened(url=f"udpin:127.0.0.1:{port}", position="GPS_RAW_INT") as driver:
        send(port, *before)
        poll_until(driver, 20)
        send(port, *after)
        poll_for(driver, 0.3)
        events = driver.take_events()
        mapper_events = list(driver.mapper.events)
        time_events = list(driver.mapper.time.events)
        assert driver.take_events() == []
        assert time_events
        assert events == [*mapper_events, *(f"fc: {e}" for e in time_events)]
        send(port, Sender(system=1).gps_raw_int(9_000_000, 47.0, 8.0, 400.0, fix=1))
        poll_for(driver, 0.2)
        later = driver.take_events()
        assert later == driver.mapper.events[len(mapper_events) :] + [
            f"fc: {e}" for e in driver.mapper.time.events[len(time_events) :]
        ]


def test_received_packets_and_samples(tmp_path: Path) -> None:
    port = free_udp_port()
    s = Sender()
    with opened(url=f"udpin:127.0.0.1:{port}") as driver:
        send(port, s.heartbeat(), imu(s, 0, 0.5), s.gps_raw_int(5_000, 47.0, 8.0, 400.0))
        got = poll_until(driver, 2)
        stats = driver.stats()
    assert sorted(type(x).__name__ for x in got) == ["AccelSample", "PositionFix"]
    assert any(isinstance(x, AccelSample) for x in got)
    assert any(isinstance(x, PositionFix) for x in got)
    assert stats["received"] == 3 and stats["rejected"] == 0
    assert {x.source for x in got} == {"fc"}  # type: ignore[union-attr]


# -- link timing on a fake monotonic clock ------------------------------------------------


class FakeMonotonic:
    """Stands in for the driver module's ``time``: monotonic time moves only when set."""

    def __init__(self) -> None:
        self.t = 1000.0
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)

    def time_ns(self) -> int:
        return time.time_ns()


def test_udp_is_lost_after_exactly_the_link_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = FakeMonotonic()
    monkeypatch.setattr(driver_module, "time", clock)
    port = free_udp_port()
    s = Sender()
    with opened(url=f"udpin:127.0.0.1:{port}") as driver:
        clock.t = 1010.0
        driver.poll()
        assert driver.link_state == "waiting"
        send(port, imu(s, 0))
        assert len(poll_until(driver, 1)) == 1
        clock.t = 1013.0  # 3 s after the packet: not more than the timeout
        driver.poll()
        assert driver.link_state == "connected"
        clock.t = 1013.001
        driver.poll()
        assert driver.link_state == "lost"
        assert driver.last_error == "link lost: no packet for 3 s"
        assert driver.stats()["link_lost"] == 1


def test_tcp_reconnects_once_per_period(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = FakeMonotonic()
    monkeypatch.setattr(driver_module, "time", clock)
    server, port = _tcp_server(4)
    driver = new(url=f"tcp:127.0.0.1:{port}")
    try:
        driver.open()
        link = driver._link
        assert link is not None
        attempts: list[float] = []
        real = link.reconnect

        def counted() -> None:
            attempts.append(clock.t)
            real()

        monkeypatch.setattr(link, "reconnect", counted)
        conn, _ = server.accept()
        conn.close()
        deadline = time.monotonic() + 5
        while driver.link_state != "lost" and time.monotonic() < deadline:
            driver.poll()
        assert driver.link_state == "lost"  # at t = 1000: the next try at 1001
        server.close()  # nobody to reconnect to
        for t, slept in ((1000.5, 0.05), (1000.98, 0.02)):
            clock.t = t
            assert driver.poll() == []
            assert clock.sleeps[-1] == pytest.approx(slept, abs=1e-6)
        assert attempts == []
        clock.t = 1001.0
        n_sleeps = len(clock.sleeps)
        assert driver.poll() == []
        assert attempts == [1001.0] and len(clock.sleeps) == n_sleeps
        assert driver.last_error.startswith("link lost; reconnecting: ")
        clock.t = 1001.9
        driver.poll()
        assert attempts == [1001.0]
        clock.t = 1002.0
        driver.poll()
        assert attempts == [1001.0, 1002.0]
        assert driver.link_state == "lost" and driver.stats().get("reconnects", 0) == 0
    finally:
        driver.close()
        server.close()


def test_udpout_datagrams_are_not_joined() -> None:
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", 0))
    autopilot.settimeout(5)
    port = autopilot.getsockname()[1]
    s = Sender()
    packet = imu(s, 0)
    try:
        with opened(url=f"udpout:127.0.0.1:{port}") as driver:
            driver.poll()  # sends the GCS heartbeat
            _hello, peer = autopilot.recvfrom(1024)
            autopilot.sendto(packet[:20], peer)
            autopilot.sendto(packet[20:], peer)
            autopilot.sendto(imu(s, 1, 1.0), peer)
            got = poll_until(driver, 1)
            poll_for(driver, 0.1)
            stats = driver.stats()
    finally:
        autopilot.close()
    assert accels(got) == pytest.approx([1.0], abs=1e-5)
    assert stats["received"] == 1 and stats["rejected"] >= 2


def test_a_tlog_plays_in_real_time(tmp_path: Path) -> None:
    s = Sender()
    records = [
        (T0_US + k * 50_000, s.highres_imu(1_000 + k * 50_000, (0.0, 0.0, -G))) for k in range(9)
    ]
    driver = new(url=str(write_tlog(tmp_path / "rt.tlog", records)))
    driver.open()
    out: list[Sample] = []
    start = time.monotonic()
    while time.monotonic() < start + 5:
        got = driver.poll()
        if got is None:
            break
        out.extend(got)
    elapsed = time.monotonic() - start
    driver.close()
    assert len(out) == 9
    assert 0.38 <= elapsed <= 1.5, elapsed  # 0.4 s of records


def test_refused_packets_in_one_tcp_read_do_not_hide_the_rest(tmp_path: Path) -> None:
    key_file = tmp_path / "fc.key"
    key_file.write_bytes(KEY)
    server, port = _tcp_server(1)
    signed = Sender(key=KEY, timestamp=signing_timestamp(time.time_ns()))
    bad_crc = bytearray(imu(signed, 0))
    bad_crc[-16] ^= 0x55
    driver = new(
        url=f"tcp:127.0.0.1:{port}",
        signing_key=str(key_file),
        signing_state=str(tmp_path / "st.json"),
    )
    try:
        driver.open()
        conn, _ = server.accept()
        conn.sendall(bytes(bad_crc) + imu(Sender(), 1) + imu(signed, 2, 1.0) + imu(signed, 3, 2.0))
        got = poll_until(driver, 2)
        stats = driver.stats()
        conn.close()
    finally:
        driver.close()
        server.close()
    assert accels(got) == pytest.approx([1.0, 2.0], abs=1e-5)
    assert stats["rejected_by_reason"] == {"bad_crc": 1, "unsigned": 1}
    assert stats["messages"]["HIGHRES_IMU"]["rejected"] == {"unsigned": 1}


def test_a_tcpin_client_that_leaves_at_once_is_not_a_second_loss() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    s = Sender()
    with opened(url=f"tcpin:127.0.0.1:{port}") as driver:
        client = socket.create_connection(("127.0.0.1", port), timeout=5)
        client.sendall(imu(s, 0))
        assert len(poll_until(driver, 1)) == 1
        client.close()
        deadline = time.monotonic() + 5
        while driver.link_state != "lost" and time.monotonic() < deadline:
            driver.poll()
        assert driver.link_state == "lost"
        quick = socket.create_connection(("127.0.0.1", port), timeout=5)
        poll_for(driver, 0.3)  # accepted
        quick.close()
        poll_for(driver, 0.3)  # and gone again, while the link is lost
        stats = driver.stats()
    assert stats["link"] == "lost" and stats["link_lost"] == 1


def test_a_live_link_refuses_an_old_capture(tmp_path: Path) -> None:
    driver, port, _ = signed_udp(tmp_path, signing_state=str(tmp_path / "st.json"))
    old = Sender(key=KEY, timestamp=signing_timestamp(time.time_ns() - 1000 * 10**9))
    driver.open()
    try:
        send(port, imu(old, 0))
        deadline = time.monotonic() + 5
        while driver.stats()["rejected"] < 1 and time.monotonic() < deadline:
            driver.poll()
        stats = driver.stats()
    finally:
        driver.close()
    assert stats["rejected_by_reason"] == {"replayed": 1}


def test_udp_returns_are_each_counted(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = FakeMonotonic()
    monkeypatch.setattr(driver_module, "time", clock)
    port = free_udp_port()
    s = Sender()
    with opened(url=f"udpin:127.0.0.1:{port}") as driver:
        for k in range(2):
            send(port, imu(s, k))
            assert len(poll_until(driver, 1)) == 1
            clock.t += 3.5
            driver.poll()
            assert driver.link_state == "lost"
        send(port, imu(s, 5))
        assert len(poll_until(driver, 1)) == 1
        stats = driver.stats()
    assert stats["link"] == "connected" and stats["link_lost"] == 2 and stats["reconnects"] == 2
    # the first packet connects; each later return after a loss is a reconnect
    assert driver.last_error == "link lost: no packet for 3 s"


def test_tcp_reconnects_are_each_counted_and_restart_the_timeout(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    clock = FakeMonotonic()
    monkeypatch.setattr(driver_module, "time", clock)
    server, port = _tcp_server(4)
    driver = new(url=f"tcp:127.0.0.1:{port}")
    try:
        driver.open()
        for n in range(1, 3):
            conn, _ = server.accept()
            conn.close()
            deadline = time.monotonic() + 5
            while driver.link_state != "lost" and time.monotonic() < deadline:
                driver.poll()
            assert driver.link_state == "lost"
            clock.t += 1.0
            assert driver.poll() == []
            assert driver.link_state == "connected"
            assert driver.stats()["reconnects"] == n
            # a reconnect restarts the no-packet timeout: 2.5 s of silence is not a loss
            clock.t += 2.5
            driver.poll()
            assert driver.link_state == "connected"
        last, _ = server.accept()
        clock.t += 0.6  # 3.1 s of silence since the reconnect
        driver.poll()
        assert driver.link_state == "lost" and driver.last_error.endswith("no packet for 3 s")
        last.close()
        stats = driver.stats()
        assert stats["reconnects"] == 2 and stats["link_lost"] == 3
    finally:
        driver.close()
        server.close()


def test_signing_state_is_saved_again_a_period_after_the_last_save(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = FakeMonotonic()
    monkeypatch.setattr(driver_module, "time", clock)
    state = tmp_path / "fc.json"
    driver, port, _ = signed_udp(tmp_path, signing_state=str(state))
    now = signing_timestamp(time.time_ns())
    s = Sender(key=KEY, timestamp=now)
    driver.open()
    try:
        for k, (t, saved) in enumerate(((1000.0, 0), (1000.999, 0), (1001.0, 2), (1001.5, 2))):
            clock.t = t
            send(port, imu(s, k))
            assert len(poll_until(driver, 1)) == 1
            assert json.loads(state.read_text())["streams"] == [[0, 1, 1, now + saved]], t
    finally:
        driver.close()
    assert json.loads(state.read_text())["streams"] == [[0, 1, 1, now + 3]]


def test_damage_inside_a_tlog_is_one_rejection_and_the_batch_goes_on(tmp_path: Path) -> None:
    s = Sender()
    head = b"".join(struct.pack(">Q", T0_US) + imu(s, k, 1.0) for k in range(5))
    tail = b"".join(struct.pack(">Q", T0_US) + imu(s, k, 2.0) for k in range(5, 10))
    path = tmp_path / "junk.tlog"
    path.write_bytes(head + b"\xaa" * 20 + tail)
    fake = FakeTime()
    driver = tlog_driver(path, fake)
    driver._pacer = Pacer(None, clock=fake.clock, sleep=fake.sleep)
    got = driver.poll()
    assert got is not None and accels(got) == pytest.approx([1.0] * 5 + [2.0] * 5, abs=1e-5)
    assert driver.poll() is None
    stats = driver.stats()
    driver.close()
    assert stats["rejected_by_reason"] == {"garbage": 1} and stats["received"] == 10
