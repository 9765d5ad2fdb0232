"""The status word's cause: the rules on hand-made statuses (end to end: test_status_cause.py)."""

from __future__ import annotations

from typing import Any

import pytest

from navkf.core.samples import Status
from navkf.estimator.config import NavigatorConfig
from navkf.service.cause import StatusCause, cause_of, describe_age, source_problems, status_cause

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


@pytest.mark.parametrize(
    ("age_s", "text"),
    [
        (0.04, "0.0 s"),
        (9.94, "9.9 s"),
        (9.96, "10.0 s"),
        (10.0, "10 s"),
        (10.5, "10 s"),
        (26.6, "27 s"),
    ],
)
def test_an_age_has_a_tenth_below_10_s_and_whole_seconds_from_10_s(age_s: float, text: str) -> None:
    assert describe_age(age_s) == text


@pytest.mark.parametrize(
    ("entry", "said"),
    [
        ({"finished": True}, "source x: ended"),
        # an ended source's bus state is history, not a problem
        ({"finished": True, "bus_state": "bus_off"}, "source x: ended"),
        ({"finished": True, "last_error": "EOF at byte 12"}, "source x: ended, EOF at byte 12"),
        (
            {"link": "lost", "last_error": "link lost: no packet for 3 s"},
            "source x: link lost, no packet for 3 s",
        ),
        (
            {"link": "lost", "last_error": "link lost; reopen failed"},
            "source x: link lost, reopen failed",
        ),
        ({"bus_state": "lost", "last_error": "ENODEV"}, "source x: CAN adapter lost, ENODEV"),
        ({"bus_state": "error_passive"}, "source x: CAN bus error-passive"),
        # the driver's last error is said only where it explains a lost or ended source
        ({"bus_state": "bus_off", "last_error": "ENOBUFS"}, "source x: CAN bus off"),
        ({"link": "waiting", "last_error": "timed out"}, "source x: nothing heard yet"),
        ({"age_s": 12.0, "last_error": "old"}, "source x: silent for 12 s"),
        ({"age_s": 2.99, "last_error": "old"}, None),
        ({"link": "ok", "bus_state": "active", "age_s": 0.1}, None),
    ],
)
def test_a_source_problem_is_said_in_the_drivers_words_only_where_it_explains(
    entry: dict[str, Any], said: str | None
) -> None:
    assert source_problems("x", entry) == said


def _aged(word: str, accel: float | None, aid: float | None, **counters: int) -> Status:
    return Status(0, word, dict(counters), aid, accel, None, {}, [])


@pytest.mark.parametrize(
    ("status", "cause"),
    [
        # each threshold is "more than": at the limit itself the input is still fresh
        (_aged("ok", CFG.accel_timeout_s, 0.5), "accelerometer and position aid fresh"),
        (_aged("ok", CFG.accel_timeout_s + 1e-9, 0.5), "no accelerometer for 0.2 s"),
        (_aged("dead_reckoning", 0.01, CFG.aid_timeout_s), "status dead_reckoning"),
        (
            _aged("dead_reckoning", 0.01, CFG.max_dead_reckoning_s),
            "no position aid for 30 s (dead reckoning)",
        ),
        # a filter failure explains an invalid status only when nothing else does
        (
            _aged("invalid", 0.01, 0.5, filter_failures=1),
            "the filter failed and restarted from its configured start",
        ),
        (_aged("ok", 0.01, 0.5, filter_failures=1), "accelerometer and position aid fresh"),
        (
            _aged("invalid", None, None, filter_failures=1),
            "no accelerometer yet; no position aid yet",
        ),
        (_aged("invalid", 0.01, 0.5), "status invalid"),
        (
            _aged("degraded", 0.01, None),
            "an aid rejected, a reset or an accelerometer dropout in the last 5 s",
        ),
        (
            _aged("initializing", 0.01, 0.5),
            "waiting for the filter to initialise from the position aid",
        ),
    ],
)
def test_the_cause_at_each_threshold_and_rule(status: Status, cause: str) -> None:
    assert status_cause(status, CFG) == cause


def test_what_stopped_estimation_comes_first() -> None:
    status = _aged("invalid", None, 0.5)
    assert status_cause(status, CFG, failure="the log cannot be written") == (
        "the log cannot be written; no accelerometer yet"
    )
    tracker = StatusCause(CFG)
    assert tracker.standing is None  # no status yet: nothing to answer with
    assert tracker.update(status, 0, failure="the log cannot be written") == [
        "status invalid: the log cannot be written; no accelerometer yet"
    ]


def test_the_standing_cause_says_since_when_in_utc(monkeypatch: pytest.MonkeyPatch) -> None:
    # 1_700_000_000 s after the epoch is 2023-11-14 22:13:20 UTC
    monkeypatch.setattr("navkf.service.cause.time.time_ns", lambda: 1_700_000_000_999_000_000)
    tracker = StatusCause(CFG)
    tracker.update(_aged("ok", 0.01, 0.5), 0)
    assert tracker.standing == "status ok since 22:13:20Z: accelerometer and position aid fresh"
    assert tracker.since_ns == 1_700_000_000_999_000_000
    monkeypatch.setattr("navkf.service.cause.time.time_ns", lambda: 1_700_000_061_000_000_000)
    tracker.update(_aged("ok", 0.01, 0.6), 10**9)  # same word: the time it began stays
    assert tracker.standing.startswith("status ok since 22:13:20Z: ")
    tracker.update(_aged("invalid", None, 0.6), 2 * 10**9)
    assert tracker.standing == "status invalid since 22:14:21Z: no accelerometer yet"


@pytest.mark.parametrize(("after_ns", "explains"), [(5 * 10**9, True), (5 * 10**9 + 1, False)])
def test_the_filters_event_explains_degraded_for_degraded_hold_s_inclusive(
    after_ns: int, explains: bool
) -> None:
    tracker = StatusCause(CFG)  # degraded_hold_s = 5
    tracker.filter_events(["t=3.000s reset: 4 aids rejected"], 10**9)
    events = tracker.update(_aged("degraded", 0.01, 0.5), 10**9 + after_ns)
    rule = "an aid rejected, a reset or an accelerometer dropout in the last 5 s"
    assert events == [f"status degraded: {'t=3.000s reset: 4 aids rejected' if explains else rule}"]


@pytest.mark.parametrize(
    ("events", "cause"),
    [
        (
            [
                "t=1s x",
                "status invalid since 12:00:01Z: no accelerometer for 26 s; source fc: link lost",
            ],
            "no accelerometer for 26 s; source fc: link lost (since 12:00:01Z)",
        ),
        # another word's standing line, an event with a colon, a line without one: not standing
        (["status ok since 11:00:00Z: fresh"], "status ok since 11:00:00Z: fresh"),
        (
            ["t=1.000s aid rejected: NIS 40.1 > gate 16"],
            "t=1.000s aid rejected: NIS 40.1 > gate 16",
        ),
        (["status invalid since 12:00:01Z"], "status invalid since 12:00:01Z"),
        (["a", "b"], "a; b"),
        ([], "the service gives no cause"),
    ],
)
def test_cause_of_reads_the_standing_line_of_the_answers_word(
    events: list[str], cause: str
) -> None:
    assert cause_of(Status(0, "invalid", events=events)) == cause
