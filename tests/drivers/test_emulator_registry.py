"""`navkf sim --to SCHEME:TARGET`: the emulator registry, its refusals and the describe line."""

from __future__ import annotations

from typing import Any

import pytest

from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.drivers.can.emulator import CanEmulator
from navkf.drivers.emulator import EMULATORS, Emulator, emulator_class, open_emulator
from navkf.drivers.mavlink.emulator import MavlinkEmulator
from navkf.errors import ConfigError


class StubEmulator(Emulator):
    """Records what it was opened with; sends nothing anywhere."""

    scheme = "stub"

    def __init__(self, target: str, **options: Any) -> None:
        super().__init__(target, **options)
        self.options = options
        self.closed = False

    def send(self, sample: AccelSample | PositionFix | Truth) -> None:
        self.counters[type(sample).__name__] += 1

    def close(self) -> None:
        self.closed = True


class NotAnEmulator:
    pass


@pytest.fixture
def stub(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(EMULATORS, "stub", (__name__, "StubEmulator"))


def test_each_scheme_names_its_emulator_class() -> None:
    assert emulator_class("mavlink") is MavlinkEmulator
    assert emulator_class("can") is CanEmulator


def test_an_unknown_scheme_is_refused_with_the_known_ones() -> None:
    with pytest.raises(ConfigError) as info:
        emulator_class("serial")
    assert info.value.problems == ["--to serial:...: unknown link (known: can:..., mavlink:...)"]


def test_a_registered_class_that_is_not_an_emulator_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(EMULATORS, "odd", (__name__, "NotAnEmulator"))
    with pytest.raises(TypeError, match=r"NotAnEmulator is not a Emulator$"):
        emulator_class("odd")


@pytest.mark.parametrize("to", ["mavlink", "mavlink:", ""])
def test_a_link_without_scheme_and_target_is_refused(to: str) -> None:
    with pytest.raises(ConfigError) as info:
        open_emulator(to)
    assert info.value.problems == [f"--to {to!r}: expected SCHEME:TARGET (can:..., mavlink:...)"]


def test_an_unknown_scheme_with_a_target_is_refused_by_scheme() -> None:
    with pytest.raises(ConfigError) as info:
        open_emulator("tcp:127.0.0.1:9")
    assert info.value.problems == ["--to tcp:...: unknown link (known: can:..., mavlink:...)"]


@pytest.mark.usefixtures("stub")
def test_the_target_is_all_after_the_first_colon_and_none_options_are_left_out() -> None:
    with open_emulator("stub:udpout:127.0.0.1:9", sign=None, protocol="x", rate_hz=0.0) as emu:
        assert isinstance(emu, StubEmulator)
        assert emu.target == "udpout:127.0.0.1:9"
        assert emu.options == {"protocol": "x", "rate_hz": 0.0}  # falsy values are kept
        assert not emu.closed
    assert emu.closed


@pytest.mark.usefixtures("stub")
def test_describe_lists_what_was_sent_by_kind_in_name_order() -> None:
    emu = open_emulator("stub:a:b")
    assert emu.describe() == "sent to stub:a:b: nothing"
    for sample in (Truth(0, 0.0, 0.0, 0.0, 0.0), AccelSample(0, 0.0), AccelSample(1, 0.0)):
        emu.send(sample)
    emu.send(PositionFix(0, 1.0, 2.5))
    assert emu.describe() == "sent to stub:a:b: 2 AccelSample, 1 PositionFix, 1 Truth"
