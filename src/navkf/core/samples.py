"""Typed samples of the common sample bus.

Every driver (simulator, MAVLink, CAN, MCAP log) produces these records and
every sink (estimator pipeline, MCAP writer, Zenoh publisher) consumes them.
Times are integer nanoseconds of *sensor* time (``stamp_ns``); quantities are
SI with the unit in the field name. :class:`AccelSample`, :class:`PositionFix`,
:class:`Truth` and :class:`Estimate` are named tuples of numbers and strings:
immutable, safe to share between threads, and cheap to create — each message of
a replay makes one, and a frozen dataclass costs ~0.4-1 µs to build where a named
tuple costs ~0.15 µs (``_replace``/``_fields`` stand in for
``dataclasses.replace``/``fields``; records of different types never compare
equal, their lengths differ). :class:`Status` is frozen at the top level
only: its ``counters`` and ``sources`` are dicts and ``events`` a list, built
fresh for every status and never changed after it is handed on; a consumer
must treat them as read-only (copy before changing) — nothing stops a write.

The JSON wire form of each record (``/navkf/...`` MCAP topics and Zenoh keys)
is defined in :mod:`navkf.core.wire` and documented in ``docs/wire-contract.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

__all__ = [
    "AID_KINDS",
    "POSITION_KINDS",
    "AccelSample",
    "Estimate",
    "InputSample",
    "PositionFix",
    "Sample",
    "Status",
    "Truth",
    "VelocityFix",
]


class AccelSample(NamedTuple):
    """One accelerometer reading along the line of motion.

    ``accel_mps2`` is the specific force along the axis, as the sensor reports
    it (bias and noise included). With delta-velocity sensors it is the mean
    acceleration over the interval that ends at ``stamp_ns``.

    ``span_s`` is how long a time the reading averages, ending at ``stamp_ns``
    [s]: 0 (the default) means the whole interval since the previous sample (a
    delta-velocity IMU). A logger that keeps one short average out of every
    few (PX4 ``sensor_combined.accelerometer_integral_dt`` at a decimated log
    rate) says so here, and the estimator adds the process noise of the part
    of each interval no sample saw.
    """

    stamp_ns: int
    accel_mps2: float
    source: str = ""
    span_s: float = 0.0


class PositionFix(NamedTuple):
    """One absolute position aid along the line, with its 1-σ uncertainty.

    ``kind`` is what measured it (:data:`POSITION_KINDS`): ``gps`` (a GNSS
    position or altitude: white noise about the truth) or ``baro`` (a
    barometric altitude: precise over seconds, with an offset that wanders
    over minutes, which the estimator carries as a state of its own).
    """

    stamp_ns: int
    position_m: float
    std_m: float
    source: str = ""
    kind: str = "gps"


class VelocityFix(NamedTuple):
    """One velocity aid along the line (a GNSS Doppler velocity), with its 1-σ uncertainty.

    Its aid kind is ``gps_velocity``.
    """

    stamp_ns: int
    velocity_mps: float
    std_mps: float
    source: str = ""


class Truth(NamedTuple):
    """Simulator ground truth at ``stamp_ns`` (simulated logs only)."""

    stamp_ns: int
    position_m: float
    velocity_mps: float
    accel_mps2: float
    accel_bias_mps2: float


class Estimate(NamedTuple):
    """One corrected navigation solution, emitted once per filter step.

    ``status`` is one short word: ``ok``, ``degraded``, ``dead_reckoning``,
    ``initializing``, ``invalid`` (see :mod:`navkf.estimator.navigator`);
    ``approach`` names the estimator that produced it. What each aid did
    (``accepted``, ``rejected_gate``...) goes to the status counters and events.
    """

    stamp_ns: int
    seq: int
    position_m: float
    velocity_mps: float
    accel_bias_mps2: float
    position_std_m: float
    velocity_std_mps: float
    accel_bias_std_mps2: float
    status: str
    approach: str = "closed_loop"


@dataclass(frozen=True, slots=True)
class Status:
    """Health and counters, published at 1 Hz and logged.

    ``counters`` maps a counter name (``accel_in``, ``aid_rejected_gate``...)
    to its running total; ``sources`` maps a source name to its rate and age.
    Frozen fields, mutable containers: read-only by contract (module docstring).
    """

    stamp_ns: int
    status: str
    counters: dict[str, int] = field(default_factory=dict)
    aid_age_s: float | None = None
    accel_age_s: float | None = None
    nis_mean: float | None = None
    sources: dict[str, dict[str, Any]] = field(default_factory=dict)
    events: list[str] = field(default_factory=list)


POSITION_KINDS: tuple[str, ...] = ("gps", "baro")
"""The values of :attr:`PositionFix.kind`."""
AID_KINDS: tuple[str, ...] = ("gps", "baro", "gps_velocity")
"""Every aid kind: the position kinds, then :class:`VelocityFix` (``gps_velocity``).
The names the ``aid`` option and ``[filter.aids.<kind>]`` tables take."""

InputSample = AccelSample | PositionFix | VelocityFix
"""What the estimator consumes."""

Sample = AccelSample | PositionFix | VelocityFix | Truth | Estimate | Status
"""Anything that travels on the bus or into a log."""
