"""The live driver over real loopback sockets: pymavlink sender → MavlinkDriver → SampleBus.

Every test binds 127.0.0.1 only, bounds its waits and stops the driver in ``finally``.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from navkf.core.bus import SampleBus
from navkf.core.samples import AccelSample, PositionFix, Sample
from navkf.drivers import driver_class, make_driver
from navkf.drivers.mavlink import driver as driver_module
from navkf.drivers.mavlink.driver import MavlinkDriver
from navkf.drivers.mavlink.signing import signing_timestamp
from navkf.drivers.mavlink.timeline import RESYNC_AFTER
from navkf.errors import ConfigError, DriverError
from tests.conftest import free_udp_port
from tests.drivers.mavlink.packets import G, Sender, decode

KEY = bytes(range(7, 39))
LAT, LON = 47.3977418, 8.5455939


@contextmanager
def running(**options: Any) -> Iterator[tuple[MavlinkDriver, SampleBus]]:
    bus = SampleBus(200_000)
    driver = make_driver("mavlink", source="fc", **options)
    assert isinstance(driver, MavlinkDriver)
    driver.start(bus)
    try:
        yield driver, bus
    finally:
        driver.stop()


def collect(
    bus: SampleBus, until: Callable[[list[Sample]], bool], timeout_s: float = 10.0
) -> list[Sample]:
    out: list[Sample] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not until(out):
        sample = bus.get(0.05)
        if sample is not None:
            out.append(sample)
    return out


def wait_for(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


class UdpSender:
    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.target = ("127.0.0.1", port)

    def send(self, *packets: bytes) -> None:
        for packet in packets:
            self.sock.sendto(packet, self.target)

    def close(self) -> None:
        self.sock.close()


def test_registered_as_mavlink() -> None:
    assert driver_class("mavlink") is MavlinkDriver


def test_values_over_udp_loopback() -> None:
    port = free_udp_port()
    s = Sender(system=1)
    a = 0.75
    imu = [s.highres_imu(5_000_000 + k * 10_000, (0.0, 0.0, -G - a)) for k in range(50)]
    gps = [
        s.gps_raw_int(5_000_000 + k * 200_000, LAT, LON, 400.0 + k, v_acc_mm=1200) for k in range(3)
    ]
    tx = UdpSender(port)
    try:
        with running(url=f"udpin:127.0.0.1:{port}") as (driver, bus):
            tx.send(s.heartbeat())
            for k, packet in enumerate(imu):
                tx.send(packet)
                if k % 20 == 0:
                    tx.send(gps[k // 20])
            got = collect(bus, lambda out: len(out) >= 53)
            stats = driver.stats()
    finally:
        tx.close()
    accel = [x for x in got if isinstance(x, AccelSample)]
    fixes = [x for x in got if isinstance(x, PositionFix)]
    assert len(accel) == 50 and len(fixes) == 3
    assert [x.accel_mps2 for x in accel] == pytest.approx([a] * 50, abs=2e-6)
    assert {b.stamp_ns - a_.stamp_ns for a_, b in itertools.pairwise(accel)} == {10_000_000}
    assert [f.position_m for f in fixes] == pytest.approx([400.0, 401.0, 402.0])
    assert [f.std_m for f in fixes] == pytest.approx([1.2] * 3)
    # the fix at boot 5.2 s is 200 ms after the first IMU sample (one stream, one clock)
    assert fixes[1].stamp_ns - accel[0].stamp_ns == 200_000_000
    # stamped near the wall clock (the first message anchors the timeline)
    assert abs(accel[0].stamp_ns - time.time_ns()) < 30e9
    assert stats["received"] == 54 and stats["decoded"] == 53 and stats["rejected"] == 0
    assert stats["link"] == "connected" and stats["system_id"] == 1
    assert stats["messages"]["HIGHRES_IMU"] == {"received": 50, "mapped": 50}
    assert stats["messages"]["HEARTBEAT"] == {"received": 1}
    json.dumps(stats)  # goes into the status message


def test_a_burst_is_drained_without_loss() -> None:
    port = free_udp_port()
    s = Sender()
    packets = [s.highres_imu(1_000 + k * 1_000, (0.0, 0.0, -G)) for k in range(2000)]
    tx = UdpSender(port)
    try:
        with running(url=f"udpin:127.0.0.1:{port}") as (driver, bus):
            tx.send(*packets)  # as fast as the kernel takes them
            got = collect(bus, lambda out: len(out) >= 2000)
            received = driver.stats()["received"]
    finally:
        tx.close()
    assert len(got) == 2000 and received == 2000


def test_bad_input_at_the_socket_is_counted_and_good_packets_still_map() -> None:
    port = free_udp_port()
    s = Sender()
    bad_crc = bytearray(s.highres_imu(500, (0.0, 0.0, -G)))
    bad_crc[-2] ^= 0x55
    unknown = bytearray(s.highres_imu(600, (0.0, 0.0, -G)))
    unknown[7:10] = (65000).to_bytes(3, "little")
    tx = UdpSender(port)
    try:
        with running(url=f"udpin:127.0.0.1:{port}") as (driver, bus):
            tx.send(
                b"\x00" * 40,
                s.highres_imu(1_000, (0.0, 0.0, -G))[:15],
                bytes(bad_crc),
                bytes(unknown),
                s.highres_imu(2_000, (float("nan"), 0.0, -G)),
                s.highres_imu(3_000, (1e30, 0.0, -G)),
                s.highres_imu(4_000, (0.0, 0.0, -G - 1.0)),
                s.highres_imu(3_500, (0.0, 0.0, -G)),  # time going backwards
            )
            got = collect(bus, lambda out: len(out) >= 1, timeout_s=5)
            assert wait_for(lambda: driver.stats()["rejected"] >= 7, 5)
            stats = driver.stats()
            assert not driver.finished.is_set()
    finally:
        tx.close()
    assert [x.accel_mps2 for x in got] == [pytest.approx(1.0, abs=2e-6)]
    assert stats["rejected_by_reason"] == {
        "garbage": 1,
        "truncated": 1,
        "bad_crc": 1,
        "unknown_id": 1,
        "non_finite": 1,
        "absurd_value": 1,
        "time_backwards": 1,
    }
    assert stats["rejected"] == 7


def test_signing_accepts_signed_and_rejects_the_rest(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    key_file = tmp_path / "fc.key"
    key_file.write_bytes(KEY)
    port = free_udp_port()
    now = signing_timestamp(time.time_ns())
    signed = Sender(key=KEY, timestamp=now)
    good = [signed.highres_imu(1_000 + k * 10_000, (0.0, 0.0, -G - 0.5)) for k in range(5)]
    tx = UdpSender(port)
    caplog.set_level(logging.DEBUG)
    try:
        with running(
            url=f"udpin:127.0.0.1:{port}", signing_key=str(key_file), allow_unsigned=["HEARTBEAT"]
        ) as (driver, bus):
            tx.send(
                Sender().heartbeat(),  # allowed unsigned
                *good,
                Sender().highres_imu(60_000, (0.0, 0.0, -G)),  # unsigned
                Sender(key=bytes(32), timestamp=now + 100).highres_imu(70_000, (0.0, 0.0, -G)),
                good[2],  # replayed
                good[4],  # replayed
            )
            got = collect(bus, lambda out: len(out) >= 5, timeout_s=5)
            assert wait_for(lambda: driver.stats()["rejected"] >= 4, 5)
            stats = driver.stats()
    finally:
        tx.close()
    assert [x.accel_mps2 for x in got] == pytest.approx([0.5] * 5, abs=2e-6)
    assert stats["rejected_by_reason"] == {"unsigned": 1, "bad_signature": 1, "replayed": 2}
    assert stats["signed_accepted"] == 5 and stats["unsigned_allowed"] == 1
    assert stats["messages"]["HIGHRES_IMU"]["rejected"] == {
        "unsigned": 1,
        "bad_signature": 1,
        "replayed": 2,
    }
    shown = json.dumps(stats) + repr(driver.effective_options()) + caplog.text + driver.last_error
    for form in (KEY.hex(), KEY.hex().upper(), repr(KEY), str(list(KEY))):
        assert form not in shown


def test_an_autopilot_reboot_reinitialises_its_timeline() -> None:
    port = free_udp_port()
    s = Sender()
    before = [s.highres_imu(600_000_000 + k * 10_000, (0.0, 0.0, -G)) for k in range(20)]
    after = [s.highres_imu(1_000_000 + k * 10_000, (0.0, 0.0, -G)) for k in range(30)]
    tx = UdpSender(port)
    try:
        with running(url=f"udpin:127.0.0.1:{port}") as (driver, bus):
            tx.send(*before)
            first = collect(bus, lambda out: len(out) >= 20)
            tx.send(*after)
            second = collect(bus, lambda out: len(out) >= 30 - (RESYNC_AFTER - 1), timeout_s=5)
            stats = driver.stats()
            events = driver.take_events()
    finally:
        tx.close()
    assert len(first) == 20 and len(second) == 30 - (RESYNC_AFTER - 1)
    stamps = [x.stamp_ns for x in first + second]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    # after the reboot: the new boot's 10 ms spacing, from the re-anchoring on
    assert {b.stamp_ns - a.stamp_ns for a, b in itertools.pairwise(second)} == {10_000_000}
    assert stats["reboots"] == 1 and stats["time_drift"] == RESYNC_AFTER
    assert any("autopilot reboot" in e and e.startswith("fc: ") for e in events)
    assert driver.take_events() == []  # each event once


def test_udp_link_loss_and_return_are_counted(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(driver_module, "LINK_TIMEOUT_S", 0.3)
    port = free_udp_port()
    s = Sender()
    tx = UdpSender(port)
    try:
        with running(url=f"udpin:127.0.0.1:{port}") as (driver, _bus):
            assert driver.stats()["link"] == "waiting"
            tx.send(s.highres_imu(1_000, (0.0, 0.0, -G)))
            assert wait_for(lambda: driver.stats()["link"] == "connected", 5)
            assert wait_for(lambda: driver.stats()["link"] == "lost", 5)
            tx.send(s.highres_imu(700_000, (0.0, 0.0, -G)))
            assert wait_for(lambda: driver.stats()["link"] == "connected", 5)
            stats = driver.stats()
    finally:
        tx.close()
    assert stats["link_lost"] == 1 and stats["reconnects"] == 1


def test_tcp_link_is_reopened_after_the_peer_closes() -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(2)
    server.settimeout(10)
    port = server.getsockname()[1]
    s = Sender()
    sessions: list[int] = []

    def serve() -> None:
        t = 1_000
        for n in (10, 10):
            try:
                conn, _ = server.accept()
            except OSError:
                return
            data = b"".join(s.highres_imu(t + k * 10_000, (0.0, 0.0, -G)) for k in range(n))
            t += 10 * 10_000
            conn.sendall(data[:37])  # a packet split across two writes
            time.sleep(0.05)
            conn.sendall(data[37:])
            time.sleep(0.2)
            conn.close()
            sessions.append(n)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        with running(url=f"tcp:127.0.0.1:{port}") as (driver, bus):
            got = collect(bus, lambda out: len(out) >= 20, timeout_s=10)
            stats = driver.stats()
    finally:
        server.close()
        thread.join(5)
    assert len(got) == 20 and sessions == [10, 10]
    assert stats["link_lost"] >= 1 and stats["reconnects"] >= 1
    assert stats["rejected"] == 0


def test_config_problems_are_one_line_each_and_start_failures_are_driver_errors(
    tmp_path: Path,
) -> None:
    with pytest.raises(ConfigError) as err:
        make_driver(
            "mavlink",
            source="fc",
            url="mcast:",
            baud=0,
            signing_key=str(tmp_path / "none.key"),
        )
    text = str(err.value)
    assert "sources.fc.baud: must be an integer >= 50" in text
    with pytest.raises(ConfigError, match=r"sources\.fc\.url .*not a link"):
        make_driver("mavlink", source="fc", url="mcast:239.0.0.1:14550")
    with pytest.raises(ConfigError, match=r"sources\.fc\.signing_key: .*cannot be read"):
        make_driver("mavlink", source="fc", signing_key=str(tmp_path / "none.key"))
    with pytest.raises(ConfigError, match="cannot open tlog"):
        make_driver("mavlink", source="fc", url=str(tmp_path / "none.tlog"))
    with pytest.raises(ConfigError, match="udpin:HOST:PORT"):
        make_driver("mavlink", source="fc", url="udpin:127.0.0.1")
    # a port already taken is a start failure (exit 1), not a config problem
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        driver = make_driver("mavlink", source="fc", url=f"udpin:127.0.0.1:{port}")
        with pytest.raises(DriverError, match="cannot listen"):
            driver.start(SampleBus(10))


def test_serial_link_through_a_pty() -> None:
    """pyserial on a pseudo-terminal: the autopilot end writes packets split mid-way."""
    master, slave = os.openpty()
    s = Sender()
    data = b"".join(s.highres_imu(1_000 + k * 10_000, (0.0, 0.0, -G - 2.0)) for k in range(30))
    device = os.ttyname(slave)
    try:
        with running(url=device, baud=115200) as (driver, bus):
            for i in range(0, len(data), 50):
                os.write(master, data[i : i + 50])
                time.sleep(0.005)
            got = collect(bus, lambda out: len(out) >= 30, timeout_s=10)
            stats = driver.stats()
    finally:
        os.close(master)
        os.close(slave)
    assert [x.accel_mps2 for x in got] == pytest.approx([2.0] * 30, abs=2e-6)
    assert stats["rejected"] == 0 and stats["received"] == 30


def test_udpout_announces_itself_and_reads_the_replies() -> None:
    """``udpout:``: the autopilot learns the driver's address from its GCS heartbeat."""
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", 0))
    autopilot.settimeout(5)
    port = autopilot.getsockname()[1]
    s = Sender()
    try:
        with running(url=f"udpout:127.0.0.1:{port}") as (_driver, bus):
            hello, peer = autopilot.recvfrom(1024)
            gcs = decode(hello)
            assert gcs._type == "HEARTBEAT" and gcs.type == 6  # MAV_TYPE_GCS
            assert gcs._header.srcSystem == 255
            for k in range(10):
                autopilot.sendto(s.highres_imu(1_000 + k * 10_000, (0.0, 0.0, -G - 1.0)), peer)
            got = collect(bus, lambda out: len(out) >= 10)
    finally:
        autopilot.close()
    assert [x.accel_mps2 for x in got] == pytest.approx([1.0] * 10, abs=2e-6)


def test_tcpin_serves_one_client_after_another() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    s = Sender()
    with running(url=f"tcpin:127.0.0.1:{port}") as (driver, bus):
        for session in range(2):
            client = socket.create_connection(("127.0.0.1", port), timeout=5)
            t0 = 1_000 + session * 1_000_000
            client.sendall(
                b"".join(s.highres_imu(t0 + k * 10_000, (0.0, 0.0, -G)) for k in range(5))
            )
            got = collect(bus, lambda out: len(out) >= 5)
            client.close()
            assert len(got) == 5
            assert wait_for(lambda: driver.stats()["link"] == "lost", 5)
        stats = driver.stats()
    assert stats["link_lost"] == 2 and stats["reconnects"] == 1
