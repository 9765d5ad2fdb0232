"""The bounded sample bus: drops are counted, nothing accepted is lost, close wakes the consumer."""

from __future__ import annotations

import threading
import time

import pytest

from navkf.bus import SampleBus
from navkf.samples import AccelSample


def _accel(i: int) -> AccelSample:
    return AccelSample(i * 10_000_000, float(i))


def test_full_bus_drops_the_new_sample_and_counts_it() -> None:
    bus = SampleBus(maxsize=3)
    accepted = [bus.put(_accel(i)) for i in range(5)]
    assert accepted == [True, True, True, False, False]
    assert (bus.put_count, bus.dropped) == (3, 2)
    # What was accepted comes out, in order.
    assert [bus.get(0.1) for _ in range(3)] == [_accel(0), _accel(1), _accel(2)]
    assert bus.get(0.01) is None


def test_close_wakes_a_blocked_consumer_after_the_backlog() -> None:
    bus = SampleBus(maxsize=8)
    for i in range(3):
        bus.put(_accel(i))
    got: list[AccelSample] = []

    def consume() -> None:
        got.extend(bus.drain(timeout_s=0.05))  # type: ignore[arg-type]

    thread = threading.Thread(target=consume)
    thread.start()
    time.sleep(0.05)
    bus.close()
    thread.join(2.0)
    assert not thread.is_alive()
    assert got == [_accel(0), _accel(1), _accel(2)]
    assert bus.put(_accel(9)) is False, "a closed bus accepts nothing"
    assert bus.dropped == 1, "and counts what it refused"
    assert bus.get(0.01) is None


def test_close_on_a_full_bus_nobody_drains_counts_the_sample_it_makes_room_from() -> None:
    bus = SampleBus(maxsize=2)
    bus.put(_accel(0))
    bus.put(_accel(1))
    bus.close()
    assert bus.dropped == 1
    assert bus.get(0.01) == _accel(1)
    assert bus.get(0.01) is None


def test_size_must_be_positive() -> None:
    with pytest.raises(ValueError, match="maxsize"):
        SampleBus(0)
