"""The bounded sample bus: drops are counted, nothing accepted is lost, close wakes the consumer."""

from __future__ import annotations

import sys
import threading
import time

import pytest

from navkf.core.bus import SampleBus
from navkf.core.samples import AccelSample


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


def test_close_on_a_full_bus_keeps_the_whole_backlog() -> None:
    bus = SampleBus(maxsize=2)
    bus.put(_accel(0))
    bus.put(_accel(1))
    bus.close()
    assert bus.dropped == 0, "closing drops nothing that was accepted"
    assert [bus.get(0.01), bus.get(0.01), bus.get(0.01)] == [_accel(0), _accel(1), None]


def test_get_waits_at_most_its_timeout_and_returns_early_on_a_put() -> None:
    bus = SampleBus(maxsize=2)
    t0 = time.monotonic()
    assert bus.get(0.05) is None
    assert 0.04 <= time.monotonic() - t0 < 1.0
    timer = threading.Timer(0.05, bus.put, (_accel(3),))
    timer.start()
    t0 = time.monotonic()
    assert bus.get(5.0) == _accel(3)
    assert time.monotonic() - t0 < 2.0, "a put must wake the waiting consumer"
    timer.join()


def _race_close_against_producers(close_after_s: float) -> None:
    bus = SampleBus(maxsize=2)
    attempts = [0] * 4
    late_accepts = [0] * 4
    errors: list[BaseException] = []
    got: list[AccelSample] = []
    closed_returned = threading.Event()
    go = threading.Event()

    def produce(k: int) -> None:
        try:
            go.wait(2.0)
            for i in range(20_000):
                was_closed = closed_returned.is_set()
                attempts[k] += 1
                if bus.put(AccelSample(i, float(k))) and was_closed:
                    late_accepts[k] += 1
                if was_closed and i % 50 == 0:
                    return
        except BaseException as exc:  # pragma: no cover - the failure under test
            errors.append(exc)

    def consume() -> None:
        try:
            got.extend(bus.drain(timeout_s=0.01))  # type: ignore[arg-type]
        except BaseException as exc:  # pragma: no cover - the failure under test
            errors.append(exc)

    threads = [threading.Thread(target=produce, args=(k,)) for k in range(4)]
    threads.append(threading.Thread(target=consume))
    for thread in threads:
        thread.start()
    go.set()
    time.sleep(close_after_s)
    bus.close()
    closed_returned.set()
    for thread in threads:
        thread.join(10.0)
        assert not thread.is_alive()
    assert errors == []
    assert late_accepts == [0, 0, 0, 0], "a put succeeded after close() returned"
    assert bus.put_count + bus.dropped == sum(attempts)
    assert len(got) == bus.put_count, "an accepted sample never reached the consumer"
    for k in range(4):  # each producer's samples arrive in the order it put them
        mine = [s.stamp_ns for s in got if s.accel_mps2 == float(k)]
        assert mine == sorted(mine)


def test_concurrent_producers_racing_close_lose_nothing_accepted() -> None:
    """Producers hammer a tiny bus while it is closed: no exception in any thread, every
    accepted sample reaches the consumer, nothing is accepted once close() returned, and
    put_count + dropped accounts for every attempt."""
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: provoke the race
    try:
        for round_ in range(20):
            _race_close_against_producers(0.002 * (round_ % 5))
    finally:
        sys.setswitchinterval(old_interval)


def test_size_must_be_positive() -> None:
    with pytest.raises(ValueError, match="maxsize"):
        SampleBus(0)
