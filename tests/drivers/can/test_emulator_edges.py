"""`navkf sim --to can:...` in detail: what a target and its options become, each problem's
text, the frames and counters of each sample, and a transmit queue that stays full.

python-can's ``virtual`` bus where frames must really go out; ``can.Bus`` replaced by
:class:`RecordingBus` (and the emulator module's ``time`` by :class:`FakeTime`) where the
arguments of the bus or its refusals matter. Neighbour: ``test_emulator.py``.
"""

from __future__ import annotations

import errno
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar

import can
import pytest

from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.drivers.can import emulator as emulator_module
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.emulator import CanEmulator
from navkf.drivers.can.options import CanOptions
from navkf.errors import ConfigError, DriverError
from tests.drivers.can.fakeclock import FakeTime

EXPECTED_TARGET = (
    "expected can:INTERFACE:CHANNEL "
    "(e.g. can:socketcan:vcan0, can:slcan:/dev/ttyACM0, can:virtual:demo)"
)


class RecordingBus:
    """``can.Bus``: records how it was made and what it was asked to send.

    ``refuse`` frames are refused first (``CanError``, a full transmit queue), each refusal
    ``step_s`` later on ``clock``.
    """

    instances: ClassVar[list[RecordingBus]] = []

    def __init__(self, **kwargs: Any) -> None:
        self.kwargs = kwargs
        self.sent: list[tuple[can.Message, float | None]] = []
        self.attempts = 0
        self.refuse = 0
        self.step_s = 0.0
        self.clock: FakeTime | None = None
        self.shutdowns = 0
        self.fail_shutdown = False
        RecordingBus.instances.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts += 1
        if self.clock is not None:
            self.clock.now += self.step_s
        if self.refuse:
            self.refuse -= 1
            raise can.CanOperationError("Transmit buffer\n  full [Error Code 105]")
        self.sent.append((msg, timeout))

    def shutdown(self) -> None:
        self.shutdowns += 1
        if self.fail_shutdown:
            raise can.CanOperationError("adapter gone")


@pytest.fixture
def recording(monkeypatch: pytest.MonkeyPatch) -> Iterator[type[RecordingBus]]:
    RecordingBus.instances = []
    monkeypatch.setattr(can, "Bus", RecordingBus)
    yield RecordingBus


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> FakeTime:
    fake = FakeTime()
    monkeypatch.setattr(emulator_module, "time", fake)
    return fake


def problems(target: str, **options: Any) -> list[str]:
    with pytest.raises(ConfigError) as info:
        CanEmulator(target, **options)
    return info.value.problems


def bus_of(emulator: CanEmulator) -> RecordingBus:
    assert isinstance(emulator.bus, RecordingBus)
    return emulator.bus


def frames(msgs: Sequence[can.Message | None]) -> list[tuple[int, bool, bytes]]:
    return [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in msgs if m is not None]


# -- the target and its options --------------------------------------------------------------
@pytest.mark.parametrize("protocol", [None, "dbc", "dronecan"])
def test_frames_are_the_protocols_and_dbc_by_default(protocol: str | None) -> None:
    channel = f"emu-{uuid.uuid4().hex}"
    listener = can.Bus(interface="virtual", channel=channel)
    options = {} if protocol is None else {"protocol": protocol}
    sample = AccelSample(20_000_000, 0.75)
    try:
        with CanEmulator(f"virtual:{channel}", rate_hz=100.0, **options) as emulator:
            emulator.send(sample)
            codec_options = CanOptions(protocol="dronecan" if protocol == "dronecan" else "dbc")
            want = make_codec(codec_options, "ref").encode(sample)
            got = [listener.recv(1.0) for _ in want]
            assert listener.recv(0.05) is None
    finally:
        listener.shutdown()
    assert frames(got) == frames(want)
    assert emulator.counters == {"accel frames": len(want)}
    assert emulator.options.protocol == (protocol or "dbc")
    assert (emulator.options.interface, emulator.options.channel) == ("virtual", channel)


def test_the_channel_is_everything_after_the_interface(recording: type[RecordingBus]) -> None:
    emulator = CanEmulator("slcan:/dev/serial/by-id/usb-CANable:if00@115200?sleep_after_open=0")
    assert bus_of(emulator).kwargs == {
        "interface": "slcan",
        "channel": "/dev/serial/by-id/usb-CANable:if00@115200",
        "sleep_after_open": 0,
    }
    assert emulator.options.channel == "/dev/serial/by-id/usb-CANable:if00@115200"


def test_bus_arguments_are_converted_and_the_bitrate_given_apart(
    recording: type[RecordingBus],
) -> None:
    query = (
        "bitrate=500000&sleep_after_open=0&ratio=0.25&big=1e3&on=true&off=false"
        "&name=abc&empty=&caps=True&hex=0x10&&neg=-7&eq=a=b"
    )
    emulator = CanEmulator(f"slcan:/dev/ttyACM0?{query}")
    kwargs = bus_of(emulator).kwargs
    assert kwargs == {
        "interface": "slcan",
        "channel": "/dev/ttyACM0",
        "bitrate": 500_000,
        "sleep_after_open": 0,
        "ratio": 0.25,
        "big": 1000.0,
        "on": True,
        "off": False,
        "name": "abc",
        "empty": "",
        "caps": "True",
        "hex": "0x10",
        "neg": -7,
        "eq": "a=b",  # the key ends at the first "="
    }
    types = {k: type(v) for k, v in kwargs.items()}
    assert types["bitrate"] is int and types["sleep_after_open"] is int and types["neg"] is int
    assert types["ratio"] is float and types["big"] is float
    assert types["on"] is bool and types["off"] is bool


def test_no_bitrate_leaves_the_interfaces_own(recording: type[RecordingBus]) -> None:
    assert bus_of(CanEmulator("virtual:x")).kwargs == {"interface": "virtual", "channel": "x"}
    assert bus_of(CanEmulator("virtual:x?bitrate=0")).kwargs == {
        "interface": "virtual",
        "channel": "x",
    }
    assert bus_of(CanEmulator("virtual:x?")).kwargs == {"interface": "virtual", "channel": "x"}


@pytest.mark.parametrize(
    ("target", "options", "want"),
    [
        (
            "virtual:x",
            {"sign": Path("k")},
            ["--sign applies to mavlink links only: CAN frames carry no signature"],
        ),
        (
            "virtual:x",
            {"zeta": 1, "baud": 9600},
            ["--to can:...: unsupported option(s) baud, zeta"],
        ),
        ("virtual:x", {"protocol": "j1939"}, ["--protocol 'j1939': expected one of dbc, dronecan"]),
        ("virtual", {}, [f"--to can:virtual: {EXPECTED_TARGET}"]),
        (":x", {}, [f"--to can::x: {EXPECTED_TARGET}"]),
        ("virtual:", {}, [f"--to can:virtual:: {EXPECTED_TARGET}"]),
        ("virtual:?bitrate=1", {}, [f"--to can:virtual:?bitrate=1: {EXPECTED_TARGET}"]),
        (
            "virtual:x?bitrate=fast",
            {},
            ["--to can:virtual:x?bitrate=fast: bitrate must be a whole number of bit/s"],
        ),
        (
            "virtual:x?bitrate=-1",
            {},
            ["--to can:virtual:x?bitrate=-1: bitrate must be a whole number of bit/s"],
        ),
        (
            "virtual:x?bitrate=2.5",
            {},
            ["--to can:virtual:x?bitrate=2.5: bitrate must be a whole number of bit/s"],
        ),
        (
            "virtual:x?a=1&bitrate&=2",
            {},
            [
                "--to can:...?a=1&bitrate&=2: expected key=value, got 'bitrate'",
                "--to can:...?a=1&bitrate&=2: expected key=value, got '=2'",
            ],
        ),
        (
            "virtual?bitrate=x&y",
            {"sign": Path("k"), "protocol": "j1939", "baud": 1},
            [
                "--sign applies to mavlink links only: CAN frames carry no signature",
                "--to can:...: unsupported option(s) baud",
                "--protocol 'j1939': expected one of dbc, dronecan",
                "--to can:...?bitrate=x&y: expected key=value, got 'y'",
                "--to can:virtual?bitrate=x&y: bitrate must be a whole number of bit/s",
                f"--to can:virtual?bitrate=x&y: {EXPECTED_TARGET}",
            ],
        ),
    ],
)
def test_every_problem_is_said_once_in_one_config_error(
    recording: type[RecordingBus], target: str, options: dict[str, Any], want: list[str]
) -> None:
    assert problems(target, **options) == want
    assert RecordingBus.instances == []  # refused before any bus is opened


def test_the_frame_rate_option_is_taken_and_not_passed_on(recording: type[RecordingBus]) -> None:
    emulator = CanEmulator("virtual:x", rate_hz=50.0, protocol="dronecan")
    assert bus_of(emulator).kwargs == {"interface": "virtual", "channel": "x"}
    assert emulator.options.protocol == "dronecan"


def test_an_interface_python_can_does_not_know_is_a_config_error() -> None:
    (problem,) = problems("nosuch:x")
    assert problem.startswith("--to can:nosuch:x: interface 'nosuch' is not a python-can ")


def test_a_target_that_cannot_be_opened_is_a_config_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def refuse(**kwargs: Any) -> can.BusABC:
        raise OSError(errno.ENODEV, "No such device")

    monkeypatch.setattr(can, "Bus", refuse)
    with pytest.raises(ConfigError) as info:
        CanEmulator("virtual:x?bitrate=250000")
    assert info.value.problems == ["CAN bus virtual:x: cannot open: [Errno 19] No such device"]
    assert isinstance(info.value.__cause__, DriverError)


# -- sending ---------------------------------------------------------------------------------
def test_each_frame_is_counted_by_its_kind_and_truth_is_not_sent(
    recording: type[RecordingBus], clock: FakeTime
) -> None:
    emulator = CanEmulator("virtual:x", protocol="dronecan")
    reference = make_codec(CanOptions(protocol="dronecan"), "ref")
    samples: list[AccelSample | PositionFix | Truth] = [
        AccelSample(0, 0.5),
        PositionFix(0, 10.0, 2.5),
        Truth(0, 10.0, 0.0, 0.5, 0.0),
        AccelSample(10_000_000, -0.25),
    ]
    want = [f for s in samples for f in reference.encode(s)]
    n_accel = len(reference.encode(AccelSample(0, 0.5)))
    n_position = len(want) - 2 * n_accel
    assert n_accel > 1 and n_position > 1  # multi-frame transfers: counted per frame
    for s in samples:
        emulator.send(s)
    sent = bus_of(emulator).sent
    assert frames([m for m, _ in sent]) == frames(want)
    assert emulator.counters == {"accel frames": 2 * n_accel, "position frames": n_position}
    assert emulator.describe() == (
        f"sent to can:virtual:x: {2 * n_accel} accel frames, {n_position} position frames"
    )
    assert clock.sleeps == []


def test_a_sample_the_protocol_cannot_carry_is_counted_not_sent(
    recording: type[RecordingBus],
) -> None:
    emulator = CanEmulator("virtual:x")
    emulator.send(AccelSample(0, 1e9))  # beyond NAVKF_ACCEL's range
    emulator.send(PositionFix(0, 1e12, 2.5))
    emulator.send(AccelSample(0, 0.5))
    assert len(bus_of(emulator).sent) == 1
    assert emulator.counters == {"unsendable samples": 2, "accel frames": 1}
    assert emulator.describe() == "sent to can:virtual:x: 1 accel frames, 2 unsendable samples"


def test_a_refused_frame_is_retried_until_the_queue_has_room(
    recording: type[RecordingBus], clock: FakeTime
) -> None:
    emulator = CanEmulator("virtual:x")
    bus = bus_of(emulator)
    bus.clock, bus.step_s, bus.refuse = clock, 0.2, 4  # full for 0.8 s
    emulator.send(AccelSample(0, 0.5))
    assert bus.attempts == 5 and len(bus.sent) == 1
    (frame, timeout) = bus.sent[0]
    assert frames([frame]) == frames(make_codec(CanOptions(), "ref").encode(AccelSample(0, 0.5)))
    assert timeout == 1.0  # the interface may block as long as the retries go on
    assert len(clock.sleeps) == 4 and all(0 < s <= 0.01 for s in clock.sleeps)
    assert emulator.counters == {"accel frames": 1}


def test_a_queue_full_for_a_second_is_one_driver_error(
    recording: type[RecordingBus], clock: FakeTime
) -> None:
    emulator = CanEmulator("virtual:x")
    bus = bus_of(emulator)
    bus.clock, bus.step_s, bus.refuse = clock, 0.25, 100
    with pytest.raises(DriverError) as info:
        emulator.send(AccelSample(0, 0.5))
    assert str(info.value) == ("can:virtual:x: cannot send: Transmit buffer full [Error Code 105]")
    assert isinstance(info.value.__cause__, can.CanError)
    assert bus.attempts == 4  # refused at 0.25, 0.5, 0.75 s; at 1.0 s it gives up
    assert len(clock.sleeps) == 3 and bus.sent == []
    assert emulator.counters == {}


def test_a_refusal_just_before_the_second_is_retried(
    recording: type[RecordingBus], clock: FakeTime
) -> None:
    emulator = CanEmulator("virtual:x")
    bus = bus_of(emulator)
    bus.clock, bus.step_s, bus.refuse = clock, 0.999, 1
    emulator.send(AccelSample(0, 0.5))
    assert bus.attempts == 2 and len(bus.sent) == 1 and len(clock.sleeps) == 1


def test_closing_shuts_the_bus_down_even_when_the_adapter_is_gone(
    recording: type[RecordingBus],
) -> None:
    with CanEmulator("virtual:x") as emulator:
        bus = bus_of(emulator)
        bus.fail_shutdown = True
    assert bus.shutdowns == 1
    emulator.close()  # again: harmless
    assert bus.shutdowns == 2
