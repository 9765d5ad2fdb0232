"""The `can` driver: samples from a bus, bus health, bad lines, interface loss and reconnect.

In-process with python-can's ``virtual`` bus where the link itself does not
matter, and with ``slcan`` on pseudo-terminals where it does (a line the
adapter protocol cannot parse, an adapter that disappears and comes back).
"""

from __future__ import annotations

import contextlib
import os
import pty
import time
import tty
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from navkf.core.bus import SampleBus
from navkf.core.samples import AccelSample, PositionFix, Sample
from navkf.drivers import make_driver
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.driver import CanDriver, classify_error_frame
from navkf.drivers.can.options import CanOptions
from navkf.errors import DriverError
from tests.conftest import free_port, run_navkf
from tests.drivers.can.ptyrelay import PtyRelay

ENCODER = make_codec(CanOptions(), "emulator")


def wait_for(cond: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def drain(bus: SampleBus) -> list[Sample]:
    out = []
    while (s := bus.get(0)) is not None:
        out.append(s)
    return out


@pytest.fixture
def virtual_channel() -> str:
    return f"drv-{uuid.uuid4().hex}"


@pytest.fixture
def started(virtual_channel: str) -> Iterator[tuple[CanDriver, SampleBus, can.BusABC]]:
    driver = make_driver("can", source="can", interface="virtual", channel=virtual_channel)
    assert isinstance(driver, CanDriver)
    bus = SampleBus(10_000)
    driver.start(bus)
    sender = can.Bus(interface="virtual", channel=virtual_channel)
    try:
        yield driver, bus, sender
    finally:
        sender.shutdown()
        driver.stop()


def test_frames_become_samples_stamped_with_the_receive_time(
    started: tuple[CanDriver, SampleBus, can.BusABC],
) -> None:
    driver, bus, sender = started
    before = time.time_ns()
    for s in (AccelSample(10_000_000, 1.5), PositionFix(10_000_000, -3.0, 2.5)):
        for f in ENCODER.encode(s):
            sender.send(f)
    assert wait_for(lambda: driver.counters["decoded"] == 2)
    after = time.time_ns()
    a, p = drain(bus)
    assert isinstance(a, AccelSample) and isinstance(p, PositionFix)
    assert a.accel_mps2 == pytest.approx(1.5) and (p.position_m, p.std_m) == (-3.0, 2.5)
    assert before <= a.stamp_ns <= p.stamp_ns <= after  # stamp_signal = "": receive time
    stats = driver.stats()
    assert stats["received"] == 2 and stats["bus_state"] == "active"
    assert stats["stamp_source"] == "receive_time"


def test_error_frames_are_rejected_and_bus_off_tracked(
    started: tuple[CanDriver, SampleBus, can.BusABC],
) -> None:
    driver, bus, sender = started
    # SocketCAN's encoding: class bits in the ID, controller detail in data[1]
    passive = can.Message(
        arbitration_id=0x04, is_error_frame=True, data=bytes([0, 0x20, 0, 0, 0, 0, 0, 0])
    )
    bus_off = can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8))
    restarted = can.Message(arbitration_id=0x100, is_error_frame=True, data=bytes(8))
    for f in (passive, bus_off, bus_off, restarted):
        sender.send(f)
    for f in ENCODER.encode(AccelSample(0, 0.25)):
        sender.send(f)
    assert wait_for(lambda: driver.counters["received"] == 5)
    stats = driver.stats()
    assert stats["rejected_by_reason"] == {"error_frame": 4} and stats["rejected"] == 4
    assert stats["bus_off"] == 1  # one transition into bus-off, the repeat is the same state
    assert stats["bus_state"] == "active" and stats["decoded"] == 1
    events = driver.take_events()
    assert events == [
        "source can: CAN bus active → error_passive",
        "source can: CAN bus error_passive → bus_off",
        "source can: CAN bus bus_off → active",
    ]
    assert [type(s) for s in drain(bus)] == [AccelSample]


def test_error_frame_classes() -> None:
    def err(flags: int, d1: int = 0) -> can.Message:
        return can.Message(arbitration_id=flags, is_error_frame=True, data=bytes([0, d1, 0, 0]))

    assert classify_error_frame(err(0x40)) == "bus_off"
    assert classify_error_frame(err(0x100)) == "active"
    assert classify_error_frame(err(0x04, 0x10)) == "error_passive"
    assert classify_error_frame(err(0x04, 0x08)) == "error_warning"
    assert classify_error_frame(err(0x04, 0x40)) == "active"
    assert classify_error_frame(err(0x08)) is None  # a protocol violation: counted, no state


def test_unparseable_slcan_lines_are_rejected_and_good_frames_kept(relay: PtyRelay) -> None:
    driver = make_driver(
        "can",
        source="can",
        interface="slcan",
        channel=relay.b,
        options={"sleep_after_open": 0},
        stamp_signal="TIMESTAMP",
    )
    bus = SampleBus(1000)
    driver.start(bus)
    fd = os.open(relay.a, os.O_RDWR | os.O_NOCTTY)
    try:
        good = [f for k in range(3) for f in ENCODER.encode(AccelSample(k * 10_000_000, 0.5))]

        def line(f: can.Message) -> bytes:
            return f"t{f.arbitration_id:03X}{f.dlc}{f.data.hex().upper()}\r".encode()

        os.write(fd, line(good[0]) + b"t12\r" + b"t1208ZZZZZZZZZZZZZZZZ\r" + line(good[1]))
        # noise on a UART: a byte that is not ASCII costs its line, not the link
        os.write(fd, b"T1\r" + b"t12\xff\r" + line(good[2]))
        assert wait_for(lambda: driver.counters["received"] == 7)
    finally:
        os.close(fd)
        driver.stop()
    stats = driver.stats()
    assert stats["rejected_by_reason"] == {"malformed": 4}
    assert stats.get("link_lost", 0) == 0
    assert [s.stamp_ns for s in drain(bus)] == [0, 10_000_000, 20_000_000]


def test_interface_loss_is_counted_and_the_bus_reopened_with_backoff(tmp_path: Path) -> None:
    """The adapter's device goes away (its pty closes) and comes back under the same name
    (a udev symlink such as /dev/serial/by-id/...): samples resume, counters say what happened."""
    link = tmp_path / "ttyCAN"

    def new_pty() -> tuple[int, int]:
        master, slave = pty.openpty()
        tty.setraw(slave)
        if link.is_symlink():
            link.unlink()
        link.symlink_to(os.ttyname(slave))
        return master, slave

    def send(master: int, k: int) -> None:
        for f in ENCODER.encode(AccelSample(k * 10_000_000, 0.5)):
            os.write(master, f"t{f.arbitration_id:03X}{f.dlc}{f.data.hex().upper()}\r".encode())

    master, slave = new_pty()
    driver = make_driver(
        "can",
        source="can",
        interface="slcan",
        channel=str(link),
        options={"sleep_after_open": 0},
        stamp_signal="TIMESTAMP",
    )
    assert isinstance(driver, CanDriver)
    bus = SampleBus(1000)
    driver.start(bus)
    try:
        send(master, 0)
        assert wait_for(lambda: driver.counters["decoded"] == 1)
        os.close(slave)
        os.close(master)  # the device is gone
        assert wait_for(lambda: driver.counters["link_lost"] == 1)
        assert driver.bus_state == "lost" and "lost" in driver.last_error
        time.sleep(0.5)  # it retries (0.1, 0.2, 0.4 s...) and fails: the device is absent
        assert driver.counters["reconnects"] == 0 and driver.bus_state == "lost"
        master, slave = new_pty()  # back, under the same name
        assert wait_for(lambda: driver.counters["reconnects"] == 1, timeout_s=10)
        assert driver.bus_state == "active"
        time.sleep(0.1)
        send(master, 1)
        assert wait_for(lambda: driver.counters["decoded"] == 2)
    finally:
        driver.stop()
        for fd in (master, slave):
            with contextlib.suppress(OSError):
                os.close(fd)
    assert [s.stamp_ns for s in drain(bus)] == [0, 10_000_000]
    events = driver.take_events()
    assert any("lost" in e and "reconnecting" in e for e in events)
    assert "source can: CAN bus reopened" in events
    assert driver.counters["link_lost"] == 1 and driver.counters.get("errors", 0) == 0


def test_a_bus_that_cannot_be_opened_is_one_line_at_start() -> None:
    driver = make_driver("can", source="can", interface="slcan", channel="/nonexistent/ttyACM9")
    with pytest.raises(DriverError, match=r"^CAN bus slcan:/nonexistent/ttyACM9: cannot open: "):
        driver.start(SampleBus(10))


def test_navkf_run_with_a_missing_adapter_exits_1_with_one_line(tmp_path: Path) -> None:
    config = tmp_path / "can.toml"
    config.write_text(
        '[sources.can]\ndriver = "can"\ninterface = "slcan"\nchannel = "/nonexistent/ttyACM9"\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n[log]\ndir = "{tmp_path / "logs"}"\n',
        encoding="utf-8",
    )
    done = run_navkf("run", "--config", config, timeout_s=60)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert "CAN bus slcan:/nonexistent/ttyACM9: cannot open" in done.stderr
