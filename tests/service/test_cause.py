"""The status word's cause: the rules on hand-made statuses (end to end: test_status_cause.py)."""

from __future__ import annotations

from typing import Any

import pytest

from navkf.estimator.config import NavigatorConfig
from navkf.samples import Status
from navkf.service.cause import StatusCause, cause_of, status_cause

CFG = NavigatorConfig()  # accel_timeout_s 0.2, aid_timeout_s 3, max_dead_reckoning_s 30


def _status(word: str, accel: float | None, aid: float | None, **sources: Any) -> Status:
    return Status(0, word, {}, aid, accel, None, dict(sources), [])


@pytest.mark.parametrize(
    ("status", "cause"),
    [
        (
            _status("invalid", None, None, fc={"link": "waiting", "age_s": None}),
            "no accelerometer yet; no position aid yet; source fc: nothing heard yet",
        ),
        (
            _status(
                "invalid",
                26.46,
                27.0,
                fc={"link": "lost", "age_s": 26.5, "last_error": "no packet for 3 s"},
            ),
            "no accelerometer for 26 s; no position aid for 27 s (dead reckoning); "
            "source fc: link lost, no packet for 3 s",
        ),
        # the dead-reckoning limit, not the accelerometer: past 30 s without an aid
        (
            _status("invalid", 0.01, 31.0),
            "no position aid for 31 s (more than the 30 s of dead reckoning allowed)",
        ),
        (_status("dead_reckoning", 0.01, 4.25), "no position aid for 4.2 s (dead reckoning)"),
        (_status("initializing", 0.01, None), "no position aid yet"),
        # a 1 Hz aid 0.9 s old and a source heard 2.9 s ago are not problems; 3 s is silent
        (_status("ok", 0.01, 0.9, gps={"age_s": 2.9}), "accelerometer and position aid fresh"),
        (_status("ok", 0.01, 0.9, imu={"age_s": 3.0}), "source imu: silent for 3.0 s"),
        (_status("ok", 0.01, 0.9, can={"bus_state": "bus_off"}), "source can: CAN bus off"),
    ],
)
def test_the_cause_follows_the_health_rules(status: Status, cause: str) -> None:
    assert status_cause(status, CFG) == cause


def test_degraded_names_the_filters_last_event_within_the_hold() -> None:
    tracker = StatusCause(CFG)
    ok = _status("ok", 0.01, 0.5)
    assert tracker.update(ok, 0) == ["status ok: accelerometer and position aid fresh"]
    assert tracker.update(ok, 1_000_000_000) == []  # no change, no event
    # the filter's own note of the word change is not a cause: the rejection before it is
    tracker.filter_events(
        ["t=12.300s aid rejected: NIS 40.1 > gate 16", "t=12.300s status ok -> degraded"],
        2_000_000_000,
    )
    degraded = _status("degraded", 0.01, 0.5)
    assert tracker.update(degraded, 2_000_000_000) == [
        "status degraded (was ok): t=12.300s aid rejected: NIS 40.1 > gate 16"
    ]
    # past degraded_hold_s (5 s) the event no longer explains it: the rule's own words
    tracker.update(degraded, 7_500_000_000)
    assert tracker.standing is not None
    assert tracker.standing.endswith(
        ": an aid rejected, a reset or an accelerometer dropout in the last 5 s"
    )
    assert cause_of(Status(0, "degraded", events=["x", tracker.standing])).startswith(
        "an aid rejected, a reset"
    )
