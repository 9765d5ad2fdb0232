"""The `can` driver against a scripted bus: what each recv outcome does, on a clock the test sets.

``can.Bus`` is replaced by :class:`ScriptedBus` (each ``recv`` returns or raises the next item
of a script) and the driver module's ``time`` by :class:`FakeTime`, so the reconnect backoff,
the recv timeouts and the receive-time checks are exact and instant. Neighbour:
``test_driver.py`` (the same driver on python-can's ``virtual`` bus and slcan ptys).
"""

from __future__ import annotations

import dataclasses
import errno
import logging
import time
import uuid
from collections.abc import Callable
from typing import Any

import can
import pytest

from navkf.core.bus import SampleBus
from navkf.core.samples import AccelSample, Sample
from navkf.drivers.can import driver as driver_module
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.driver import CanDriver, classify_error_frame, open_bus
from navkf.drivers.can.options import CanOptions
from navkf.errors import ConfigError, DriverError
from tests.drivers.can.fakeclock import WALL_NS, WALL_S, FakeTime

ENCODER = make_codec(CanOptions(), "emulator")


class ScriptedBus:
    """A ``can.BusABC`` stand-in: ``recv`` hands out the script, then None (nothing queued)."""

    def __init__(self, script: list[Any], *, fail_shutdown: bool = False) -> None:
        self.script = list(script)
        self.timeouts: list[float | None] = []
        self.shutdowns = 0
        self.fail_shutdown = fail_shutdown

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.timeouts.append(timeout)
        if not self.script:
            return None
        item = self.script.pop(0)
        if isinstance(item, BaseException):
            raise item
        assert item is None or isinstance(item, can.Message)
        return item

    def shutdown(self) -> None:
        self.shutdowns += 1
        if self.fail_shutdown:
            raise OSError(errno.ENODEV, "No such device")


class SlcanLike(ScriptedBus):
    """python-can's slcan reader keeps its undecoded line in ``_buffer``."""

    def __init__(self, script: list[Any], buffer: Any) -> None:
        super().__init__(script)
        self._buffer = buffer


class Opener:
    """``can.Bus``: hands out the buses queued in ``results`` (an exception is raised)."""

    def __init__(self, clock: FakeTime | None = None) -> None:
        self.results: list[Any] = []
        self.calls: list[dict[str, Any]] = []
        self.at: list[float] = []  # the monotonic time of each attempt
        self.clock = clock

    def __call__(self, **kwargs: Any) -> Any:
        self.calls.append(kwargs)
        if self.clock is not None:
            self.at.append(self.clock.now)
        result = self.results.pop(0)
        if isinstance(result, BaseException):
            raise result
        return result


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> FakeTime:
    fake = FakeTime()
    monkeypatch.setattr(driver_module, "time", fake)
    return fake


@pytest.fixture
def opener(monkeypatch: pytest.MonkeyPatch, clock: FakeTime) -> Opener:
    fake = Opener(clock)
    monkeypatch.setattr(can, "Bus", fake)
    return fake


def accel_frame(accel: float, timestamp: float = 0.0) -> can.Message:
    (frame,) = ENCODER.encode(AccelSample(0, accel))
    frame.timestamp = timestamp
    return frame


def other_frame(timestamp: float = 0.0) -> can.Message:
    """A frame for another node: read (``received``), ignored by the codec."""
    return can.Message(
        arbitration_id=0x7FF, is_extended_id=False, data=bytes(8), timestamp=timestamp
    )


def err(flags: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=flags, is_error_frame=True, data=data)


def opened(opener: Opener, bus: ScriptedBus, **options: Any) -> CanDriver:
    options.setdefault("interface", "virtual")
    options.setdefault("channel", "ch0")
    options.setdefault("source", "can")
    driver = CanDriver(**options)
    opener.results.append(bus)
    driver.open()
    return driver


def samples(out: object) -> list[Sample]:
    assert isinstance(out, list)
    return out


# -- classify_error_frame -----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("flags", "data", "state"),
    [
        (0x40, bytes(8), "bus_off"),
        (0x40 | 0x100 | 0x04, bytes([0, 0x10]), "bus_off"),  # bus-off comes first
        (0x100, bytes(8), "active"),
        (0x100 | 0x04, bytes([0, 0x20]), "active"),  # restarted comes before the controller
        (0x04, bytes([0, 0x10]), "error_passive"),  # RX passive
        (0x04, bytes([0, 0x20]), "error_passive"),  # TX passive
        (0x04, bytes([0, 0x10 | 0x04]), "error_passive"),  # passive comes before warning
        (0x04, bytes([0, 0x04]), "error_warning"),  # RX warning
        (0x04, bytes([0, 0x08]), "error_warning"),  # TX warning
        (0x04, bytes([0, 0x08 | 0x40]), "error_warning"),  # warning comes before active
        (0x04, bytes([0, 0x40]), "active"),
        (0x04, bytes([0, 0x40]) + bytes(6), "active"),
        (0x04 | 0x08, bytes([0, 0x40]), "active"),  # other class bits beside the controller's
        (0x04, bytes([0, 0x01]), None),  # a controller detail with no state in it
        (0x04, bytes([0, 0x80]), None),
        (0x04, bytes([0, 0x00]), None),
        (0x04, bytes([0x10, 0x00, 0x10, 0x10]), None),  # the detail is data[1], no other byte
        (0x04, bytes([0x40, 0x00, 0x40, 0x40]), None),
        (0x04, bytes([0x10]), None),  # no data[1]: no detail
        (0x04, b"", None),
        (0x04, bytes([0x00, 0x10]), "error_passive"),  # exactly two bytes: data[1] is there
        (0x08, bytes([0, 0x10]), None),  # a protocol violation: no controller detail to read
        (0x02, bytes([0, 0x10]), None),
        (0x20, bytes([0, 0x10]), None),
        (0x80, bytes(8), None),
        (0x200, bytes(8), None),
        (0x00, bytes([0, 0x10]), None),
    ],
)
def test_an_error_frame_announces_the_state_its_class_bits_and_detail_say(
    flags: int, data: bytes, state: str | None
) -> None:
    assert classify_error_frame(err(flags, data)) == state


# -- open_bus --------------------------------------------------------------------------------
def test_open_bus_passes_the_bitrate_only_when_set_and_the_options_as_given(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    opener = Opener()
    monkeypatch.setattr(can, "Bus", opener)
    bus: Any = ScriptedBus([])
    opener.results += [bus, bus]
    options: dict[str, Any] = {"sleep_after_open": 0, "tty_baudrate": 115200}
    assert open_bus("slcan", "/dev/ttyX", 0, options) is bus
    assert open_bus("slcan", "/dev/ttyX", 500_000, options) is bus
    assert opener.calls == [
        {
            "interface": "slcan",
            "channel": "/dev/ttyX",
            "sleep_after_open": 0,
            "tty_baudrate": 115200,
        },
        {
            "interface": "slcan",
            "channel": "/dev/ttyX",
            "sleep_after_open": 0,
            "tty_baudrate": 115200,
            "bitrate": 500_000,
        },
    ]
    assert options == {"sleep_after_open": 0, "tty_baudrate": 115200}  # the caller's, untouched


@pytest.mark.parametrize(
    ("exc", "text"),
    [
        (can.CanInitializationError("adapter\n   not   answering "), "adapter not answering"),
        (can.CanInterfaceNotImplementedError("no such interface"), "no such interface"),
        (OSError(errno.ENODEV, "No such device"), "[Errno 19] No such device"),
        (
            OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol"),
            "[Errno 97] Address family not supported by protocol"
            " (this kernel has no SocketCAN: AF_CAN is missing)",
        ),
        (FileNotFoundError(errno.ENOENT, "No such file"), "[Errno 2] No such file"),
        (ValueError(""), "ValueError"),
        (TypeError("unexpected keyword argument 'baud'"), "unexpected keyword argument 'baud'"),
        (ImportError("no module named vendorlib"), "no module named vendorlib"),
        (AttributeError(" \n"), "AttributeError"),
    ],
)
def test_a_bus_that_cannot_be_opened_is_one_driver_error_line(
    monkeypatch: pytest.MonkeyPatch, exc: BaseException, text: str
) -> None:
    opener = Opener()
    opener.results.append(exc)
    monkeypatch.setattr(can, "Bus", opener)
    with pytest.raises(DriverError) as info:
        open_bus("pcan", "PCAN_USBBUS1", 0, {})
    assert str(info.value) == f"CAN bus pcan:PCAN_USBBUS1: cannot open: {text}"
    assert info.value.__cause__ is exc


def test_an_unexpected_failure_to_open_is_not_made_a_driver_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    opener = Opener()
    opener.results.append(RuntimeError("a bug"))
    monkeypatch.setattr(can, "Bus", opener)
    with pytest.raises(RuntimeError, match="a bug"):
        open_bus("virtual", "x", 0, {})


# -- options, open, close --------------------------------------------------------------------
def test_effective_options_are_every_option_as_plain_values() -> None:
    driver = CanDriver(
        source="can",
        interface="virtual",
        channel=f"eff-{uuid.uuid4().hex}",
        bitrate=250_000,
        options={"receive_own_messages": True},
        stamp_signal="TIMESTAMP",
    )
    out = driver.effective_options()
    opts = driver.can_options
    assert list(out) == [f.name for f in dataclasses.fields(CanOptions)]
    assert out["interface"] == "virtual" and out["bitrate"] == 250_000
    assert out["options"] == {"receive_own_messages": True}
    assert out["stamp_signal"] == "TIMESTAMP" and out["protocol"] == "dbc"
    assert out["accel"] == dataclasses.asdict(opts.accel) and type(out["accel"]) is dict
    assert out["position"] == dataclasses.asdict(opts.position) and type(out["position"]) is dict
    assert out["line_origin"] == [0.0, 0.0] and type(out["line_origin"]) is list
    assert out["aid"] == ["gps"] and type(out["aid"]) is list
    assert out["position_std_m"] == 2.5 and out["node_id"] == 0


def test_open_and_close_set_the_bus_state_and_a_failing_shutdown_is_absorbed(
    opener: Opener, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG, logger="navkf.drivers.can")
    bus = ScriptedBus([], fail_shutdown=True)
    driver = CanDriver(source="can", interface="virtual", channel="ch0", bitrate=125_000)
    assert driver.bus_state == "closed"
    driver.close()  # never opened: nothing to close
    assert driver.bus_state == "closed" and caplog.records == []
    opener.results.append(bus)
    driver.open()
    assert driver.bus_state == "active"
    assert opener.calls == [{"interface": "virtual", "channel": "ch0", "bitrate": 125_000}]
    driver.close()  # the adapter is gone: its shutdown fails, nothing to do about it
    assert driver.bus_state == "closed" and bus.shutdowns == 1
    assert [(r.name, r.levelno, r.getMessage()) for r in caplog.records] == [
        (
            "navkf.drivers.can",
            logging.DEBUG,
            "source can: closing the bus: [Errno 19] No such device",
        )
    ]
    driver.close()
    assert bus.shutdowns == 1 and driver.bus_state == "closed"


# -- reading ---------------------------------------------------------------------------------
def test_a_poll_waits_briefly_for_the_first_frame_then_drains_without_waiting(
    opener: Opener, clock: FakeTime
) -> None:
    bus = ScriptedBus([accel_frame(0.5), other_frame(), accel_frame(0.75)])
    driver = opened(opener, bus)
    got = samples(driver.poll())
    assert [s.accel_mps2 for s in got if isinstance(s, AccelSample)] == [0.5, 0.75]
    assert len(got) == 2
    first, *rest = bus.timeouts
    assert first is not None and 0.0 < first <= 0.1  # stop() stays prompt
    assert rest == [0.0, 0.0, 0.0]  # the queue drained, then nothing left
    assert driver.counters["received"] == 3
    assert driver.stats()["ignored"] == 1  # the codec's counters beside the driver's
    assert clock.wall_reads == 1  # the wall clock once per poll, not per frame
    assert samples(driver.poll()) == []
    assert bus.timeouts[-1] == first and clock.wall_reads == 1  # nothing read: no clock read


def test_a_poll_reads_at_most_512_frames(opener: Opener) -> None:
    bus = ScriptedBus([other_frame() for _ in range(600)])
    driver = opened(opener, bus)
    assert samples(driver.poll()) == []
    assert driver.counters["received"] == 512 and len(bus.timeouts) == 512
    assert samples(driver.poll()) == []
    assert driver.counters["received"] == 600 and len(bus.timeouts) == 512 + 89


def test_lines_the_adapter_cannot_parse_are_malformed_and_the_rest_read(opener: Opener) -> None:
    bus = ScriptedBus([ValueError("bad hex"), IndexError("short line"), accel_frame(0.5)])
    driver = opened(opener, bus)
    got = samples(driver.poll())
    assert [type(s) for s in got] == [AccelSample]
    assert driver.counters["received"] == 3 and driver.counters["rejected"] == 2
    assert driver.rejected_by_reason == {"malformed": 2}
    assert bus.timeouts[1:] == [0.0, 0.0, 0.0]  # a bad line does not make it wait again
    assert driver.bus_state == "active" and driver.counters["link_lost"] == 0


def noise() -> can.CanOperationError:
    exc = can.CanOperationError("cannot decode the line")
    exc.__cause__ = UnicodeDecodeError("ascii", b"t12\xff", 3, 4, "ordinal not in range(128)")
    return exc


def test_a_non_ascii_byte_from_slcan_costs_its_line_only(opener: Opener) -> None:
    buffer = bytearray(b"t12\xff")
    bus = SlcanLike([noise(), noise(), accel_frame(0.5)], buffer)
    driver = opened(opener, bus)
    got = samples(driver.poll())
    assert [type(s) for s in got] == [AccelSample]
    assert buffer == bytearray()  # the undecodable line forgotten
    assert driver.counters["received"] == 3 and driver.rejected_by_reason == {"malformed": 2}
    assert bus.timeouts[1:] == [0.0, 0.0, 0.0]
    assert driver.counters["link_lost"] == 0 and bus.shutdowns == 0


@pytest.mark.parametrize(
    "make_bus",
    [
        lambda: ScriptedBus([noise()]),  # not python-can's slcan reader: nothing to clear
        lambda: SlcanLike([noise()], b"t12\xff"),  # a buffer of another kind
        lambda: SlcanLike([can.CanOperationError("read failed")], bytearray(b"t12")),  # no cause
    ],
    ids=["no-buffer", "bytes-buffer", "other-cause"],
)
def test_a_read_error_that_is_not_slcan_noise_loses_the_link(
    opener: Opener, make_bus: Callable[[], ScriptedBus]
) -> None:
    bus = make_bus()
    driver = opened(opener, bus)
    assert samples(driver.poll()) == []
    assert driver.counters["link_lost"] == 1 and driver.bus_state == "lost"
    assert driver.counters["received"] == 0 and not driver.rejected_by_reason
    if isinstance(bus, SlcanLike) and isinstance(bus._buffer, bytearray):
        assert bus._buffer == bytearray(b"t12")


@pytest.mark.parametrize(
    ("offset_s", "from_frame"),
    [
        (0.0, True),
        (-1.25, True),
        (-9.5, True),
        (9.5, True),  # a little ahead of the wall clock: still wall-clock time
        (-10.0, False),  # MAX_TIMESTAMP_SKEW_S away: not wall-clock time
        (10.0, False),
        (-10.5, False),
        (10.5, False),
        (-WALL_S + 5.0, False),  # an adapter's uptime
        (-WALL_S, False),  # no timestamp
    ],
)
def test_the_receive_time_is_the_frames_stamp_only_when_it_is_wall_clock_time(
    opener: Opener, offset_s: float, from_frame: bool
) -> None:
    stamp = WALL_S + offset_s
    driver = opened(opener, ScriptedBus([accel_frame(0.5, timestamp=stamp)]))
    (sample,) = samples(driver.poll())
    assert sample.stamp_ns == (round(stamp * 1e9) if from_frame else WALL_NS)


def test_error_frames_move_the_bus_state_and_count_each_bus_off(opener: Opener) -> None:
    script = [
        err(0x04, bytes([0, 0x08])),  # warning
        err(0x04, bytes([0, 0x08])),  # the same state: no event
        err(0x08),  # no state in it: rejected, state kept
        err(0x40),
        err(0x40),
        err(0x100),
        err(0x40),
    ]
    driver = opened(opener, ScriptedBus(script))
    assert samples(driver.poll()) == []
    assert driver.counters["bus_off"] == 2
    assert driver.counters["received"] == 7 and driver.rejected_by_reason == {"error_frame": 7}
    assert driver.take_events() == [
        "source can: CAN bus active → error_warning",
        "source can: CAN bus error_warning → bus_off",
        "source can: CAN bus bus_off → active",
        "source can: CAN bus active → bus_off",
    ]
    assert driver.take_events() == []  # each event given once
    assert driver.stats()["bus_state"] == "bus_off"


def test_the_codecs_events_reach_the_status_once(opener: Opener) -> None:
    sender = make_codec(CanOptions(protocol="dronecan"), "emulator")
    frames = sender.encode(AccelSample(0, 1.0))
    driver = opened(opener, ScriptedBus(frames), protocol="dronecan")
    assert len(samples(driver.poll())) == 1
    events = driver.take_events()
    assert len(events) == 2 and all(e.startswith("can: RawIMU ") for e in events)
    assert "taken as level" in events[1]
    assert samples(driver.poll()) == [] and driver.take_events() == []


def test_the_source_name_is_in_its_problems_samples_and_events(opener: Opener) -> None:
    with pytest.raises(ConfigError) as info:
        CanDriver(source="left", interface="virtual", channel="x", bitrate=-1)
    assert info.value.problems == ["sources.left: bitrate must be >= 0 and <= 10000000, got -1"]
    with pytest.raises(ConfigError) as info:
        CanDriver(source="left", interface="virtual", channel="x", stamp_signal="NOPE")
    assert info.value.problems[0].startswith("sources.left.stamp_signal: no signal 'NOPE' in ")
    script = [accel_frame(0.5), err(0x40), OSError(errno.ENETDOWN, "down")]
    driver = opened(opener, ScriptedBus(script), source="left")
    assert driver.source == "left"
    (sample,) = samples(driver.poll())
    assert isinstance(sample, AccelSample) and sample.source == "left"
    assert driver.take_events() == [
        "source left: CAN bus active → bus_off",
        "source left: CAN bus virtual:ch0 lost: [Errno 100] down; reconnecting",
    ]


def test_stats_say_where_the_stamps_come_from(opener: Opener) -> None:
    driver = opened(opener, ScriptedBus([]), stamp_signal="TIMESTAMP")
    assert driver.stats()["stamp_source"] == "TIMESTAMP"
    unnamed = CanDriver(interface="virtual", channel="x")
    assert unnamed.source == "can" and unnamed.codec.source == "can"  # the driver's name
    driver = opened(opener, ScriptedBus([]))
    stats = driver.stats()
    assert stats["stamp_source"] == "receive_time" and stats["bus_state"] == "active"


# -- interface loss and reconnect ------------------------------------------------------------
def test_a_lost_interface_is_closed_counted_and_said_once(
    opener: Opener, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="navkf.drivers.can")
    lost = OSError(errno.ENETDOWN, "Network is\n  down")
    bus = ScriptedBus([accel_frame(0.5), lost, accel_frame(0.75)])
    driver = opened(opener, bus, channel="can7")
    got = samples(driver.poll())
    assert [s.accel_mps2 for s in got if isinstance(s, AccelSample)] == [0.5]  # read before it
    assert driver.counters["link_lost"] == 1 and driver.counters["received"] == 1
    assert driver.last_error == "CAN bus virtual:can7 lost: [Errno 100] Network is down"
    assert driver.bus_state == "lost" and bus.shutdowns == 1
    assert driver.take_events() == [
        "source can: CAN bus virtual:can7 lost: [Errno 100] Network is down; reconnecting"
    ]
    assert driver.stats()["link_lost"] == 1 and driver.stats()["bus_state"] == "lost"
    assert [(r.name, r.levelno, r.getMessage()) for r in caplog.records] == [
        ("navkf.drivers.can", logging.WARNING, driver.last_error)
    ]


def test_a_loss_without_a_message_is_named_by_its_kind(opener: Opener) -> None:
    driver = opened(opener, ScriptedBus([can.CanOperationError("")]))
    driver.poll()
    assert driver.last_error == "CAN bus virtual:ch0 lost: CanOperationError"


def attempts_at(driver: CanDriver, opener: Opener, clock: FakeTime, t: float, result: Any) -> bool:
    """At monotonic time ``t``, does a poll of the lost driver try to open the bus?"""
    clock.now = t
    calls = len(opener.calls)
    opener.results.append(result)
    assert samples(driver.poll()) == []
    if len(opener.calls) == calls:
        opener.results.pop()
        return False
    return True


def absent() -> OSError:
    return FileNotFoundError(errno.ENOENT, "No such file")


def test_reopening_backs_off_from_0_1_s_doubling_to_5_s(
    opener: Opener, clock: FakeTime, caplog: pytest.LogCaptureFixture
) -> None:
    driver = opened(opener, ScriptedBus([OSError(errno.ENODEV, "gone")]))
    lost_at = clock.now
    driver.poll()
    assert driver.bus_state == "lost"
    # before the first attempt is due: sleep towards it (at most one recv timeout), no attempt
    assert not attempts_at(driver, opener, clock, lost_at + 0.02, absent())
    assert clock.sleeps[-1] == pytest.approx(0.05)
    assert not attempts_at(driver, opener, clock, lost_at + 0.09, absent())
    assert clock.sleeps[-1] == pytest.approx(0.01)
    # due (0.1 s after the loss): an attempt; it fails, the adapter is still absent
    assert attempts_at(driver, opener, clock, lost_at + 0.1, absent())
    assert driver.bus_state == "lost"
    assert driver.last_error == "CAN bus virtual:ch0: cannot open: [Errno 2] No such file"
    assert driver.counters["reconnects"] == 0 and driver.counters["errors"] == 0
    # each failure doubles the wait, up to 5 s
    waits = []
    for _ in range(8):
        last = clock.now
        sleeps = len(clock.sleeps)
        for _ in range(1000):  # 10 ms steps until it tries again
            if attempts_at(driver, opener, clock, round(clock.now + 0.01, 6), absent()):
                break
        waits.append(clock.now - last)
        assert all(0 < s <= 0.05 + 1e-9 for s in clock.sleeps[sleeps:])
    assert waits == pytest.approx([0.2, 0.4, 0.8, 1.6, 3.2, 5.0, 5.0, 5.0], abs=0.011)
    # the adapter is back: reopened, counted, said
    last = clock.now
    assert not attempts_at(driver, opener, clock, last + 4.9, absent())
    caplog.clear()
    caplog.set_level(logging.INFO, logger="navkf.drivers.can")
    assert attempts_at(driver, opener, clock, last + 5.0, ScriptedBus([accel_frame(0.5)]))
    assert driver.counters["reconnects"] == 1 and driver.bus_state == "active"
    assert driver.take_events()[-1] == "source can: CAN bus reopened"
    assert [(r.name, r.levelno, r.getMessage()) for r in caplog.records] == [
        ("navkf.drivers.can", logging.INFO, "source can: CAN bus reopened")
    ]
    assert [type(s) for s in samples(driver.poll())] == [AccelSample]
    assert driver.stats()["reconnects"] == 1


def test_a_bus_lost_again_soon_after_reopening_keeps_backing_off(
    opener: Opener, clock: FakeTime
) -> None:
    """A link that opens but does not read (down): the retries slow down, not stay at 10 Hz;
    lost 5 s or more after the reopen, the wait starts again at 0.1 s."""

    def down() -> ScriptedBus:
        return ScriptedBus([OSError(errno.ENETDOWN, "down")])

    def lose(at: float) -> None:
        clock.now = at
        assert samples(driver.poll()) == [] and driver.bus_state == "lost"

    driver = opened(opener, down())
    lose(1000.0)
    assert attempts_at(driver, opener, clock, 1000.0 + 0.1, down())
    lose(1004.0)  # 3.9 s after the reopen: soon
    assert not attempts_at(driver, opener, clock, 1004.0 + 0.1, down())
    assert attempts_at(driver, opener, clock, 1004.0 + 0.2, down())
    lose(1005.0)
    assert not attempts_at(driver, opener, clock, 1005.0 + 0.3, down())
    assert attempts_at(driver, opener, clock, 1005.0 + 0.4, down())
    lose(1009.0)
    assert not attempts_at(driver, opener, clock, 1009.0 + 0.7, down())
    assert attempts_at(driver, opener, clock, 1016.0, down())  # late: reopened at 1016.0
    lose(1016.0 + 4.5)  # 4.5 s after: soon
    assert not attempts_at(driver, opener, clock, 1016.0 + 4.5 + 1.5, down())
    assert attempts_at(driver, opener, clock, 1024.0, down())
    lose(1024.0 + 5.0)  # exactly 5 s after: not soon, the first wait again
    assert attempts_at(driver, opener, clock, 1029.0 + 0.1, down())
    lose(1040.0)
    assert attempts_at(driver, opener, clock, 1040.0 + 0.1, down())
    assert driver.counters["link_lost"] == 7 and driver.counters["reconnects"] == 7
    assert driver.stats()["reconnects"] == 7


def test_a_stopping_driver_does_not_reopen(opener: Opener, clock: FakeTime) -> None:
    driver = opened(opener, ScriptedBus([OSError(errno.ENETDOWN, "down")]))
    driver.poll()
    assert attempts_at(driver, opener, clock, clock.now + 0.1, ScriptedBus([]))
    driver.stop()  # closes the reopened bus
    assert driver.bus_state == "closed"
    clock.now += 10.0
    opener.results.append(ScriptedBus([]))
    assert driver.poll() == []
    assert len(opener.calls) == 2 and clock.sleeps == []


# -- the reader thread -----------------------------------------------------------------------
class SlowBus(ScriptedBus):
    """Blocks in recv for its timeout, as a real bus with nothing to read."""

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.timeouts.append(timeout)
        time.sleep(timeout or 0.0)
        return None


def test_the_reader_blocks_in_recv_only_not_in_an_idle_sleep(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """poll() blocks in recv itself: a quiet bus is polled every recv timeout (a frame is
    read as soon as it comes), with no sleep of the loop's between."""
    bus = SlowBus([])
    opener = Opener()
    opener.results.append(bus)
    monkeypatch.setattr(can, "Bus", opener)
    driver = CanDriver(source="can", interface="virtual", channel="quiet")
    driver.start(SampleBus(10))
    try:
        time.sleep(0.5)
    finally:
        driver.stop()
    assert len(bus.timeouts) >= 4  # 10 at 0.05 s each when idle; 1 s idle sleeps would give 1
