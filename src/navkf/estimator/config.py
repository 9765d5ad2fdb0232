"""The vocabulary of the streaming runners: their configuration, outcomes, health, counters.

Cold code (built once, validated on construction) kept apart from the hot runners of
:mod:`navkf.estimator.navigator`; see that module and ``docs/robustness.md`` for what each
setting does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from navkf.config.ranges import check_fields
from navkf.core.samples import AID_KINDS
from navkf.estimator.model import ErrorStateModel

__all__ = [
    "ACCEL_COUNTERS",
    "AID_COUNTERS",
    "AID_KIND_COUNTERS",
    "ZERO_VELOCITY_COUNTERS",
    "AccelOutcome",
    "AidConfig",
    "AidOutcome",
    "AidsConfig",
    "BaroConfig",
    "Health",
    "NavigatorConfig",
    "ZeroVelocityConfig",
]


class AccelOutcome(StrEnum):
    """What one accelerometer sample did."""

    STEP = "step"  # accepted; the filter stepped and an estimate was emitted
    ACCUMULATED = "accumulated"  # accepted into the resampler; no step yet
    INITIALIZED = "initialized"  # the first sample: time origin
    REINITIALIZED = "reinitialized"  # accepted as the origin of a new time base
    REJECTED_INVALID = "rejected_invalid"  # NaN, inf or beyond max_abs_accel_mps2
    REJECTED_BACKWARDS = "rejected_backwards"  # stamp before the last accepted one
    REJECTED_DUPLICATE = "rejected_duplicate"  # stamp equal to the last accepted one
    REJECTED_JUMP = "rejected_jump"  # more than max_time_jump_s after the last accepted one
    FAILED = "failed"  # the filter raised (numerical failure): contained, filter restarted


class AidOutcome(StrEnum):
    """What one position aid did (``BUFFERED`` is provisional, the rest final)."""

    ACCEPTED = "accepted"
    INITIALIZED = "initialized"  # the aid that set the position
    RESET = "reset"  # a rejected aid that reset the position to itself
    BUFFERED = "buffered"  # ahead of the filter: held until the accelerometer catches up
    IGNORED = "ignored"  # approaches that use no aid (direct, filtered)
    REJECTED_GATE = "rejected_gate"  # NIS above nis_gate
    REJECTED_LATE = "rejected_late"  # older than max_aid_delay_s or than the history
    REJECTED_EARLY = "rejected_early"  # more than max_aid_lead_s ahead, or buffer full
    REJECTED_INVALID = "rejected_invalid"  # |position| or std beyond max_abs_position_m, NaN
    FAILED = "failed"  # the filter raised (numerical failure): contained, filter restarted


class Health(StrEnum):
    """The ``status`` word of estimates and of :class:`~navkf.core.samples.Status`."""

    OK = "ok"
    DEGRADED = "degraded"
    DEAD_RECKONING = "dead_reckoning"
    INITIALIZING = "initializing"
    INVALID = "invalid"


ACCEL_COUNTERS = (
    "accel_in",
    "accel_accepted",
    "accel_rejected_invalid",
    "accel_rejected_duplicate",
    "accel_rejected_backwards",
    "accel_rejected_jump",
    "accel_dropouts",
    "estimates",
    "reinitialisations",
    "filter_failures",
)
"""Accelerometer counters: ``accel_in = accepted + Σ rejected_*``; ``estimates`` = filter steps."""

AID_COUNTERS = (
    "aid_in",
    "aid_accepted",
    "aid_initialized",
    "aid_reset",
    "aid_ignored",
    "aid_rejected_gate",
    "aid_rejected_late",
    "aid_rejected_early",
    "aid_rejected_invalid",
    "aid_buffered",
    "resets",
    "events_dropped",
)
"""Aid counters: ``aid_in`` = Σ of the final outcomes + aids still buffered;
``aid_buffered`` counts aids that were ever held; ``resets`` = ``aid_reset``."""

ZERO_VELOCITY_COUNTERS = ("zero_velocity_updates", "zero_velocity_skipped")
"""Zero-velocity updates fused at rest, and at-rest windows skipped (the filter's velocity
not near zero, or the update beyond the gate)."""

AID_KIND_COUNTERS = tuple(
    f"aid_{kind}_{what}" for kind in AID_KINDS for what in ("in", "accepted", "rejected")
)
"""Per aid kind (``gps``, ``baro``, ``gps_velocity``): in, accepted, rejected by any reason."""


@dataclass(frozen=True, slots=True)
class AidConfig:
    """How the navigator takes one kind of aid: a ``[filter.aids.<kind>]`` table."""

    delay_s: float = 0.0
    """How long before its stamp the instant an aid describes lies [s]: it is fused at
    ``stamp - delay_s`` (GNSS solutions arrive 0.1-0.2 s after their instant)."""
    std_scale: float = 1.0
    """The σ each aid carries is multiplied by this [-] (a receiver's ``epv`` is no
    white-noise σ)."""
    adapt_window: int = 0
    """Innovations of this kind the σ is checked against [count]; 0 (default): never. When the last
    ``adapt_window`` accepted aids show at 3σ confidence that their σ is wrong (their
    ``ν² - H P Hᵀ`` against ``R``), ``R`` is re-estimated from them; within that band
    nothing changes (see ``Navigator.on_aid``)."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True, slots=True)
class BaroConfig(AidConfig):
    """The barometer: an aid with an offset of its own, carried as a fourth state.

    The offset ``c`` (baro altitude minus the position) is its first fix's value plus a
    first-order Gauss-Markov process about it (seed eqs. 13-15): stationary σ
    ``offset_std_m``, correlation time ``offset_tau_s``. Precise over seconds, a barometer
    may wander by metres over minutes; the datum itself (a baro's zero at take-off against
    GNSS's MSL) is whatever the first fix says, never pulled towards 0.
    """

    offset_std_m: float = 2.0
    """Stationary σ of how far the baro's offset wanders [m]."""
    offset_tau_s: float = 300.0
    """Correlation time of the offset [s]."""


@dataclass(frozen=True, slots=True)
class ZeroVelocityConfig:
    """Zero-velocity updates while the vehicle is at rest: the ``[filter.zero_velocity]`` table.

    At rest: over each ``window_s`` the accelerometer's readings spread by at most
    ``max_accel_std_mps2`` (its noise floor; readings that do not vary at all are a stuck
    or synthetic stream, not a vehicle at rest), and the filter's own velocity is within
    3σ of zero (a vehicle already known to move at a steady speed is not stopped by a quiet
    accelerometer), and the position aids do not agree that it moves: a steady climb is as
    quiet to the accelerometer as the ground, so when GNSS altitude and baro, each with at
    least 4 fixes over the last three windows, both show a rate beyond 3σ (σ² = the rate's
    variance from the fixes' scatter about their line + ``std_mps²``), it is not at rest
    (one aid alone is no evidence: a GNSS receiver converging after start-up drifts at
    rest). Then a velocity of 0 with σ ``std_mps`` is fused at the window's end, as PX4 and
    ArduPilot do on the ground.
    """

    enabled: bool = True
    window_s: float = 0.5
    """How long a stretch each decision looks at [s]; three quiet ones in a row: at rest."""
    max_accel_std_mps2: float = 0.08
    """The spread of readings at rest, at most [m/s²] (1 mg/√Hz at 100 Hz is 0.098)."""
    std_mps: float = 0.05
    """The σ of each zero-velocity update [m/s]."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True, slots=True)
class AidsConfig:
    """The ``[filter.aids]`` tables, one per aid kind."""

    gps: AidConfig = field(default_factory=AidConfig)
    baro: BaroConfig = field(default_factory=BaroConfig)
    gps_velocity: AidConfig = field(default_factory=AidConfig)

    def __post_init__(self) -> None:
        for name in ("gps", "gps_velocity"):
            if type(getattr(self, name)) is not AidConfig:
                raise ValueError(f"{name} must be an AidConfig, got {getattr(self, name)!r}")
        if type(self.baro) is not BaroConfig:
            raise ValueError(f"baro must be a BaroConfig, got {self.baro!r}")


@dataclass(frozen=True, slots=True)
class NavigatorConfig:
    """Robustness settings of :class:`Navigator` (sensor-time seconds, SI). Keys = field names.

    Every field is validated on construction; a bad value raises ``ValueError``
    naming the field.
    """

    model: ErrorStateModel = field(default_factory=ErrorStateModel)
    """Error-state model: accelerometer noise, default aid σ, initial σ (the seed's)."""
    nis_gate: float = 16.0
    """χ²(1) gate on ``NIS = z²/S`` [-]; 16 = 4σ, false rejection 6e-5 per aid."""
    reset_after_rejections: int = 5
    """Consecutive gate rejections after which the aid resets the position [count]."""
    reset_after_s: float = 10.0
    """A gate rejection this long after the last accepted aid resets the position [s]."""
    reset_velocity_std_mps: float = 1.0
    """On a reset, the velocity σ is raised to at least this [m/s] (aids carry no velocity)."""
    max_aid_delay_s: float = 0.5
    """Aids older than the filter time by more than this are rejected (sizes the history) [s]."""
    max_aid_lead_s: float = 0.5
    """Aids newer than the filter time by more than this are rejected, not buffered [s]."""
    max_pending_aids: int = 8
    """Aids newer than the filter time held at once; more are rejected [count]."""
    accel_timeout_s: float = 0.2
    """No accelerometer for longer: status ``invalid``; a longer gap is a dropout [s]."""
    max_time_jump_s: float = 1.0
    """A forward accelerometer gap longer than this re-initialises the filter [s]."""
    reinit_after_samples: int = 20
    """Consecutive accelerometer samples on a new timeline (stamps before the last accepted
    one, or more than ``max_time_jump_s`` after it) that re-initialise the filter on it; fewer
    are rejected as bad stamps [count]."""
    reinit_velocity_std_mps: float = 10.0
    """After a re-initialisation the velocity is kept with this σ [m/s] (motion in the gap)."""
    max_abs_accel_mps2: float = 1000.0
    """Accelerometer readings beyond ±this are rejected as invalid [m/s²]."""
    max_abs_position_m: float = 1.0e7
    """Position aids beyond ±this (or with σ beyond it) are rejected as invalid [m]."""
    aid_timeout_s: float = 3.0
    """No accepted aid for longer: status ``dead_reckoning`` [s]."""
    max_dead_reckoning_s: float = 30.0
    """No accepted aid for longer: status ``invalid`` [s]."""
    degraded_hold_s: float = 5.0
    """Status ``degraded`` for this long after a reset, a gate rejection or a dropout [s]."""
    initial_position_m: float | None = None
    """Known start position [m]: initialized from the first sample; None: from the first aid."""
    initial_velocity_mps: float = 0.0
    """Velocity at the first sample [m/s] (σ: ``model.initial_velocity_std_mps``)."""
    nis_window: int = 20
    """Accepted aids in the running NIS mean of the status [count]."""
    max_events: int = 100
    """Events kept between two status reads; older ones are dropped and counted [count]."""
    unobserved_accel_std_mps2: float = 1.0
    """Where accelerometer samples cover only part of the time (``AccelSample.span_s``, a
    decimated log), how much the vehicle's own acceleration spreads by in the rest [m/s²]:
    it weighs each sample against the vibration it carries (see ``Navigator.on_accel``)."""
    zero_velocity: ZeroVelocityConfig = field(default_factory=ZeroVelocityConfig)
    """Zero-velocity updates at rest."""
    aids: AidsConfig = field(default_factory=AidsConfig)
    """Per aid kind: its delay, σ scale (and the barometer's offset model)."""

    def __post_init__(self) -> None:
        if not isinstance(self.model, ErrorStateModel):
            raise ValueError(f"model must be an ErrorStateModel, got {self.model!r}")
        if not isinstance(self.zero_velocity, ZeroVelocityConfig):
            raise ValueError(
                f"zero_velocity must be a ZeroVelocityConfig, got {self.zero_velocity!r}"
            )
        if not isinstance(self.aids, AidsConfig):
            raise ValueError(f"aids must be an AidsConfig, got {self.aids!r}")
        for kind in AID_KINDS:
            delay = getattr(self.aids, kind).delay_s
            if delay > self.max_aid_delay_s:
                raise ValueError(
                    f"aids.{kind}.delay_s ({delay!r}) must be <= max_aid_delay_s "
                    f"({self.max_aid_delay_s!r}): older aids are not kept"
                )
        # every numeric field against its range (navkf.config.ranges.RANGES), then the pairs
        check_fields(self)
        if self.max_time_jump_s < self.accel_timeout_s:
            raise ValueError(
                f"max_time_jump_s ({self.max_time_jump_s!r}) must be >= accel_timeout_s "
                f"({self.accel_timeout_s!r})"
            )
        if self.max_dead_reckoning_s < self.aid_timeout_s:
            raise ValueError(
                f"max_dead_reckoning_s ({self.max_dead_reckoning_s!r}) must be >= "
                f"aid_timeout_s ({self.aid_timeout_s!r})"
            )
        if (
            self.initial_position_m is not None
            and abs(self.initial_position_m) > self.max_abs_position_m
        ):
            raise ValueError(
                f"initial_position_m ({self.initial_position_m!r}) must be within "
                f"±max_abs_position_m ({self.max_abs_position_m!r})"
            )
