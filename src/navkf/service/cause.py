"""Why the status word is what it is, in a person's words.

The 1 Hz status says ``invalid`` with ages and per-source states; this module turns
them into a cause (``no accelerometer for 26 s; source fc: link lost``) by the same
rules the filter's health follows (docs/service.md, "Status words"), with the
thresholds of the running config. :class:`StatusCause` remembers the word and, on
every change, gives the event ``status invalid (was ok): <cause>``; its ``standing``
line (``status invalid since 12:00:01Z: <cause>``) is what a get of the status
answers with, so ``navkf health`` and ``navkf echo`` can say why long after the
change.
"""

from __future__ import annotations

import re
import time
from typing import Any

from navkf.core.samples import Status
from navkf.estimator.config import NavigatorConfig

__all__ = ["StatusCause", "cause_of", "describe_age", "source_problems", "status_cause"]

_BUS_PROBLEMS = {
    "lost": "CAN adapter lost",
    "bus_off": "CAN bus off",
    "error_passive": "CAN bus error-passive",
}
_WORD_CHANGE = re.compile(r"\bstatus \S+ -> \S+$")
SILENT_S = 3.0
"""A source with no input for this long is said to be silent (a 1 Hz aid is not)."""


def describe_age(age_s: float) -> str:
    """``0.4 s``, ``26 s``: a tenth below 10 s, whole seconds above."""
    return f"{age_s:.1f} s" if age_s < 10 else f"{age_s:.0f} s"


def source_problems(name: str, entry: dict[str, Any]) -> str | None:
    """``source fc: link lost`` for a source that is not delivering, else ``None``."""
    problems: list[str] = []
    if entry.get("finished"):
        problems.append("ended")
    link = entry.get("link")
    if link == "lost":
        problems.append("link lost")
    elif link == "waiting":
        problems.append("nothing heard yet")
    bus_state = entry.get("bus_state")
    if bus_state in _BUS_PROBLEMS and not entry.get("finished"):
        problems.append(_BUS_PROBLEMS[bus_state])
    age = entry.get("age_s")
    if not problems and isinstance(age, int | float) and age >= SILENT_S:
        problems.append(f"silent for {describe_age(float(age))}")
    if not problems:
        return None
    error = entry.get("last_error")
    if error and (link == "lost" or bus_state == "lost" or entry.get("finished")):
        # the driver's own words, without saying "link lost" twice
        problems.append(str(error).removeprefix("link lost: ").removeprefix("link lost; "))
    return f"source {name}: {', '.join(problems)}"


def status_cause(
    status: Status,
    config: NavigatorConfig,
    *,
    failure: str | None = None,
    recent_event: str | None = None,
) -> str:
    """The cause of ``status.status``, every reason that applies joined by ``; ``.

    ``failure``: what stopped estimation (the daemon's own ``invalid``);
    ``recent_event``: the filter's last event within ``degraded_hold_s`` (why
    ``degraded``).
    """
    word = status.status
    parts: list[str] = []
    if failure is not None:
        parts.append(failure)
    accel, aid = status.accel_age_s, status.aid_age_s
    if accel is None:
        parts.append("no accelerometer yet")
    elif accel > config.accel_timeout_s:
        parts.append(f"no accelerometer for {describe_age(accel)}")
    if aid is None:
        if word in ("initializing", "invalid"):
            parts.append("no position aid yet")
    elif aid > config.max_dead_reckoning_s:
        parts.append(
            f"no position aid for {describe_age(aid)} (more than the "
            f"{config.max_dead_reckoning_s:g} s of dead reckoning allowed)"
        )
    elif aid > config.aid_timeout_s:
        parts.append(f"no position aid for {describe_age(aid)} (dead reckoning)")
    if word == "invalid" and not parts and status.counters.get("filter_failures"):
        parts.append("the filter failed and restarted from its configured start")
    if word == "degraded":
        parts.append(
            recent_event
            or f"an aid rejected, a reset or an accelerometer dropout in the last "
            f"{config.degraded_hold_s:g} s"
        )
    if word == "initializing" and not parts:
        parts.append("waiting for the filter to initialise from the position aid")
    parts += [p for p in (source_problems(n, e) for n, e in status.sources.items()) if p]
    if not parts:
        return "accelerometer and position aid fresh" if word == "ok" else f"status {word}"
    return "; ".join(parts)


class StatusCause:
    """The status word's history: an event on each change, the standing cause meanwhile."""

    def __init__(self, config: NavigatorConfig) -> None:
        self.config = config
        self.word: str | None = None
        self.since_ns = 0
        self.standing: str | None = None
        """``status W since HH:MM:SSZ: cause`` of the latest status (``None`` before one)."""
        self._recent: tuple[int, str] | None = None  # (monotonic ns, the filter's last event)

    def filter_events(self, events: list[str], mono_ns: int) -> None:
        """The filter's events of this status period: the last that is not the filter's own
        note of a word change (``t=12.300s status ok -> degraded``) explains ``degraded``."""
        for event in reversed(events):
            if not _WORD_CHANGE.search(event):
                self._recent = (mono_ns, event)
                return

    def update(self, status: Status, mono_ns: int, *, failure: str | None = None) -> list[str]:
        """The events this status adds: one when its word differs from the previous one."""
        recent = None
        if self._recent is not None:
            at_ns, text = self._recent
            if mono_ns - at_ns <= self.config.degraded_hold_s * 1e9:
                recent = text
        cause = status_cause(status, self.config, failure=failure, recent_event=recent)
        word, previous = status.status, self.word
        events: list[str] = []
        if word != previous:
            self.word = word
            self.since_ns = time.time_ns()
            was = "" if previous is None else f" (was {previous})"
            events.append(f"status {word}{was}: {cause}")
        since = time.strftime("%H:%M:%SZ", time.gmtime(self.since_ns / 1e9))
        self.standing = f"status {word} since {since}: {cause}"
        return events


def cause_of(status: Status) -> str:
    """Why ``status`` has its word, as a reader of a get's answer sees it.

    The service's standing cause (the answer's last event, :attr:`StatusCause.standing`)
    as ``cause (since HH:MM:SSZ)``; a service older than that answers without one: its
    events then, or that it gives none.
    """
    for event in reversed(status.events):
        head, sep, cause = event.partition(": ")
        if sep and head.startswith(f"status {status.status} since "):
            return f"{cause} (since {head.rsplit(' ', 1)[-1]})"
    return "; ".join(status.events) or "the service gives no cause"
