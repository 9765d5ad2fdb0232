"""The MAVLink system followed: the first sensor stream, then a takeover by a clear majority."""

from __future__ import annotations

from navkf.drivers.mavlink.vehicle import (
    MIN_SWITCH_MESSAGES,
    SWITCH_RATIO,
    WINDOW_S,
    VehicleSelector,
)

WINDOW_NS = round(WINDOW_S * 1e9)
T0 = 1_000_000_000_000


def feed(selector: VehicleSelector, counts: dict[int, int], start_ns: int) -> list[bool]:
    """``counts[system]`` messages of each system, 1 ms apart, from ``start_ns``."""
    out, t = [], start_ns
    for system, n in counts.items():
        for _ in range(n):
            out.append(selector.offer(system, True, t))
            t += 1_000_000
    return out


def test_the_documented_thresholds() -> None:
    assert (WINDOW_S, MIN_SWITCH_MESSAGES, SWITCH_RATIO) == (1.0, 5, 2)


def test_the_first_system_heard_is_followed_at_once() -> None:
    s = VehicleSelector(0, signed_only=False)
    assert not s.fixed and s.system_id is None
    assert s.offer(4, False, T0) is True
    assert s.system_id == 4 and s.offer(4, False, T0 + 1) is False
    assert s.events == ["following MAVLink system 4 (the first sensor stream heard)"]


def test_a_fixed_system_id_never_changes_however_loud_another_is() -> None:
    s = VehicleSelector(3, signed_only=False)
    assert s.fixed and s.system_id == 3
    for window in range(3):
        assert not any(feed(s, {7: 50}, T0 + window * WINDOW_NS))
    assert s.system_id == 3 and s.switches == 0 and s.events == []


def test_on_a_signed_link_only_signed_messages_choose() -> None:
    s = VehicleSelector(0, signed_only=True)
    assert s.offer(9, False, T0) is False and s.system_id is None
    assert s.offer(2, True, T0 + 1) is True and s.system_id == 2
    assert s.events == ["following MAVLink system 2 (the first signed sensor stream heard)"]
    for k in range(20):  # a loud unsigned sender is not even counted
        assert s.offer(9, False, T0 + 2 + k) is False
    assert s.offer(2, True, T0 + WINDOW_NS) is False and s.system_id == 2


def test_a_takeover_needs_the_minimum_count_and_the_ratio_both_inclusive() -> None:
    s = VehicleSelector(0, signed_only=True)
    feed(s, {1: 3, 2: 6}, T0)  # the first window: 1 has 3, 2 has 6 = 2 × 3
    assert s.offer(1, True, T0 + WINDOW_NS) is True  # the window is compared: 2 takes over
    assert s.system_id == 2 and s.switches == 1
    assert s.events[-1] == (
        "now following MAVLink system 2 instead of 1: 6 signed sensor messages in 1 s against 3"
    )
    # the next window ends one window after that compare, exactly
    t1 = T0 + WINDOW_NS
    feed(s, {2: 2, 1: 2}, t1 + 1)  # with the one at t1 and the next: 4 of 1
    assert s.offer(1, True, t1 + WINDOW_NS - 1) is False  # still inside the window
    assert s.offer(1, True, t1 + WINDOW_NS) is False  # compared: 4 < 5 messages, not enough
    assert s.system_id == 2
    t2 = t1 + WINDOW_NS
    feed(s, {1: 4}, t2 + 1)  # with the one at t2: exactly the minimum, and 2 silent
    assert s.offer(1, True, t2 + WINDOW_NS) is True
    assert s.system_id == 1 and s.switches == 2
    assert s.events[-1].endswith("5 signed sensor messages in 1 s against 0")


def test_short_of_the_ratio_the_followed_system_stays() -> None:
    s = VehicleSelector(0, signed_only=False)
    feed(s, {1: 4, 2: 7}, T0)  # 7 < 2 × 4
    assert s.offer(1, False, T0 + WINDOW_NS) is False and s.system_id == 1
    feed(s, {1: 2, 2: 3}, T0 + WINDOW_NS + 1)  # more than twice, but fewer than the minimum
    assert s.offer(1, False, T0 + 2 * WINDOW_NS) is False and s.system_id == 1
    assert s.switches == 0


def test_a_tie_goes_to_the_lower_system_id_and_unsigned_takeovers_say_how_to_pin() -> None:
    s = VehicleSelector(0, signed_only=False)
    s.offer(5, False, T0)
    feed(s, {9: 8, 3: 8}, T0 + 1)  # 9 heard first, 3 as often
    assert s.offer(5, False, T0 + WINDOW_NS) is True and s.system_id == 3
    assert s.events[-1] == (
        "now following MAVLink system 3 instead of 5: 8 sensor messages in 1 s against 1; "
        "set system_id (or signing_key) to pin the vehicle"
    )
