"""`navkf sim --to can:INTERFACE:CHANNEL`: frames on the bus, options it refuses."""

from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

import can
import pytest

from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.emulator import CanEmulator
from navkf.drivers.can.options import CanOptions
from navkf.drivers.emulator import open_emulator
from navkf.errors import ConfigError
from tests.conftest import run_navkf
from tests.drivers.can.ptyrelay import PtyRelay


def test_samples_go_out_as_the_codecs_frames_in_order() -> None:
    channel = f"emu-{uuid.uuid4().hex}"
    listener = can.Bus(interface="virtual", channel=channel)
    samples: list[AccelSample | PositionFix | Truth] = [
        AccelSample(0, 0.5),
        PositionFix(0, 10.0, 2.5),
        Truth(0, 10.0, 0.0, 0.5, 0.0),
        AccelSample(10_000_000, -0.25),
    ]
    try:
        with open_emulator(f"can:virtual:{channel}", protocol="dbc", rate_hz=100.0) as emulator:
            assert isinstance(emulator, CanEmulator)
            for s in samples:
                emulator.send(s)
            got = [listener.recv(1.0) for _ in range(3)]
            assert listener.recv(0.05) is None  # truth is not sent
            assert emulator.describe() == (
                f"sent to can:virtual:{channel}: 2 accel frames, 1 position frames"
            )
    finally:
        listener.shutdown()
    reference = make_codec(CanOptions(), "ref")
    want = [f for s in samples for f in reference.encode(s)]
    assert [(m.arbitration_id, bytes(m.data)) for m in got if m is not None] == [
        (m.arbitration_id, bytes(m.data)) for m in want
    ]


@pytest.mark.parametrize(
    ("to", "options", "message"),
    [
        ("can:virtual:x", {"sign": Path("k")}, "--sign applies to mavlink links only"),
        ("can:virtual:x", {"protocol": "j1939"}, "--protocol 'j1939'"),
        ("can:virtual", {}, "expected can:INTERFACE:CHANNEL"),
        ("can:slcan:/nonexistent/ttyX", {}, "CAN bus slcan:/nonexistent/ttyX: cannot open"),
        ("can:virtual:x", {"baud": 9600}, "unsupported option(s) baud"),
        ("can:nosuch:x", {}, "interface 'nosuch' is not a python-can interface"),
    ],
)
def test_refused_with_one_clear_config_error(
    to: str, options: dict[str, object], message: str
) -> None:
    with pytest.raises(ConfigError) as info:
        open_emulator(to, **options)
    assert message in str(info.value)


def test_cli_refuses_sign_for_can_before_sending(tmp_path: Path) -> None:
    key = tmp_path / "key"
    key.write_bytes(bytes(32))
    done = run_navkf("sim", "--to", "can:virtual:x", "--sign", key, "--duration", "1")
    assert done.returncode == 2
    assert "--sign applies to mavlink links only" in done.stderr
    assert "Traceback" not in done.stderr


def test_cli_streams_the_scenario_at_max_speed() -> None:
    done = run_navkf("sim", "--to", "can:virtual:cli", "--duration", "3", "--max")
    assert done.returncode == 0, done.stderr
    assert "sent to can:virtual:cli: 301 accel frames, 4 position frames" in done.stdout


def test_bus_arguments_after_a_question_mark_reach_the_adapter(relay: PtyRelay) -> None:
    """``?bitrate=500000`` makes python-can's slcan send ``S6`` (500 kbit/s) to the adapter."""
    fd = os.open(relay.b, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        with open_emulator(f"can:slcan:{relay.a}?bitrate=500000&sleep_after_open=0") as emulator:
            emulator.send(AccelSample(0, 1.0))
            seen = b""
            deadline = time.monotonic() + 5
            while b"t120" not in seen and time.monotonic() < deadline:
                try:
                    seen += os.read(fd, 4096)
                except BlockingIOError:
                    time.sleep(0.01)
    finally:
        os.close(fd)
    assert b"S6\r" in seen and seen.index(b"S6\r") < seen.index(b"O\r") < seen.index(b"t120")
    with pytest.raises(ConfigError, match="bitrate must be a whole number"):
        open_emulator("can:virtual:x?bitrate=fast")
    with pytest.raises(ConfigError, match="expected key=value"):
        open_emulator("can:virtual:x?bitrate")
