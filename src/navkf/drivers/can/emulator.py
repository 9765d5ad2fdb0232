"""``navkf sim --to can:INTERFACE:CHANNEL``: the seed scenario as CAN sensor frames.

``INTERFACE:CHANNEL`` is any python-can interface and its channel:
``virtual:demo`` (in-process), ``slcan:/dev/ttyACM0`` (a CANable or other
slcan adapter; ``slcan:/dev/pts/7`` for a pty pair; ``@BAUD`` after the
device sets the serial speed), ``socketcan:vcan0``; ``?key=value&...`` after
it passes ``can.Bus`` arguments (``?bitrate=500000`` for an slcan adapter,
``?sleep_after_open=0``; numbers and ``true``/``false`` are converted). The frames are those of
the chosen protocol's codec (``--protocol``, default ``dbc``: the shipped
``navkf.dbc``'s ``NAVKF_ACCEL`` per accelerometer sample and
``NAVKF_POSITION`` per aid, sensor time in ``TIMESTAMP``; ``dronecan``:
RawIMU and Fix2 transfers), so ``navkf run`` with a ``can`` source of the same
protocol decodes exactly what was sent. Truth is not sent (no frame carries it).

``--sign`` is refused (CAN frames carry no signature).
"""

from __future__ import annotations

import contextlib
import time
from typing import Any, ClassVar

import can

from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.drivers.can.codec import FrameCodec, make_codec
from navkf.drivers.can.driver import open_bus
from navkf.drivers.can.options import PROTOCOLS, CanOptions
from navkf.drivers.emulator import Emulator
from navkf.errors import ConfigError, DecodeError, DriverError

__all__ = ["SEND_RETRY_S", "CanEmulator"]

SEND_RETRY_S = 1.0
"""How long a frame the interface refuses (a full transmit queue) is retried before giving up."""
_SOURCE = "emulator"


class CanEmulator(Emulator):
    """Sends every sample as the frames of ``protocol`` on ``INTERFACE:CHANNEL``."""

    scheme: ClassVar[str] = "can"

    def __init__(self, target: str, **options: Any) -> None:
        super().__init__(target, **options)
        problems: list[str] = []
        protocol = options.pop("protocol", "dbc")
        options.pop("rate_hz", None)  # frames follow the samples' own rate
        if "sign" in options:
            options.pop("sign")
            problems.append("--sign applies to mavlink links only: CAN frames carry no signature")
        if options:
            problems.append(f"--to can:...: unsupported option(s) {', '.join(sorted(options))}")
        if protocol not in PROTOCOLS:
            problems.append(f"--protocol {protocol!r}: expected one of {', '.join(PROTOCOLS)}")
        address, _, query = target.partition("?")
        interface, sep, channel = address.partition(":")
        bus_options = _bus_options(query, problems)
        bitrate = bus_options.pop("bitrate", 0)
        if not isinstance(bitrate, int) or bitrate < 0:
            problems.append(f"--to can:{target}: bitrate must be a whole number of bit/s")
        if not sep or not interface or not channel:
            problems.append(
                f"--to can:{target}: expected can:INTERFACE:CHANNEL "
                "(e.g. can:socketcan:vcan0, can:slcan:/dev/ttyACM0, can:virtual:demo)"
            )
        if problems:
            raise ConfigError(problems)
        try:
            self.options = CanOptions(interface=interface, channel=channel, protocol=protocol)
        except ValueError as exc:  # an interface python-can does not know
            raise ConfigError(f"--to can:{target}: {exc}") from exc
        self.codec: FrameCodec = make_codec(self.options, _SOURCE)
        try:
            self.bus: can.BusABC = open_bus(interface, channel, bitrate, bus_options)
        except DriverError as exc:
            raise ConfigError(str(exc)) from exc  # a target that cannot be opened: usage error

    def send(self, sample: AccelSample | PositionFix | Truth) -> None:
        try:
            frames = self.codec.encode(sample)
        except DecodeError:
            self.counters["unsendable samples"] += 1
            return
        kind = "accel" if isinstance(sample, AccelSample) else "position"
        for frame in frames:
            self._send(frame)
            self.counters[f"{kind} frames"] += 1

    def _send(self, frame: can.Message) -> None:
        deadline = time.monotonic() + SEND_RETRY_S
        while True:
            try:
                self.bus.send(frame, timeout=SEND_RETRY_S)
                return
            except can.CanError as exc:
                # SocketCAN: ENOBUFS when the transmit queue is full (`--max`); wait for room
                if time.monotonic() >= deadline:
                    text = " ".join(str(exc).split())
                    raise DriverError(f"can:{self.target}: cannot send: {text}") from exc
                time.sleep(0.001)

    def close(self) -> None:
        with contextlib.suppress(Exception):  # a lost adapter cannot be closed any better
            self.bus.shutdown()


def _bus_options(query: str, problems: list[str]) -> dict[str, Any]:
    """``a=1&b=x`` → ``{"a": 1, "b": "x"}`` (ints, floats, true/false converted)."""
    out: dict[str, Any] = {}
    for item in filter(None, query.split("&")):
        key, sep, text = item.partition("=")
        if not sep or not key:
            problems.append(f"--to can:...?{query}: expected key=value, got {item!r}")
            continue
        value: Any = text
        if text in ("true", "false"):
            value = text == "true"
        else:
            for kind in (int, float):
                try:
                    value = kind(text)
                    break
                except ValueError:
                    continue
        out[key] = value
    return out
