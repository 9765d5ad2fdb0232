"""The closed-loop filter hardened for real data: gating, resets, delayed aids, timeouts.

:class:`Navigator` wraps :class:`~navkf.estimator.approaches.ClosedLoopKF` (the
seed's approach 3) for streams of live or logged samples. It is pure (sensor
time only, no clocks, I/O or logging), so a replay reproduces a live run bit
for bit. ``docs/robustness.md`` is the user-facing description; in short:

* **Accelerometer input** (:meth:`Navigator.on_accel`): values outside
  ``±max_abs_accel_mps2`` (NaN, inf included), duplicate and backward stamps are
  rejected and counted. A gap longer than ``accel_timeout_s`` is bridged by
  holding the last acceleration (a *dropout*, counted, marks ``degraded``); a
  gap longer than ``max_time_jump_s``, or more than ``reinit_after_backwards``
  consecutive backward stamps (a clock reset), re-initialises the filter. Samples
  are brought to the filter rate by :class:`~navkf.estimator.resample.Resampler`.
* **Aids** (:meth:`Navigator.on_position`): the first accepted aid sets the
  position (``initializing`` until then, unless ``initial_position_m`` is set).
  Later aids are gated on ``NIS = z²/S`` against ``nis_gate``. ``reset_after_rejections``
  consecutive rejections, or a rejection more than ``reset_after_s`` after the last
  accepted aid, reset the position to the aid. An aid older than the filter
  time is fused at its own time: the state of that time is restored from a
  ring of per-step snapshots, the aid applied, and the stored steps (and the
  aids fused on them) re-run; older than ``max_aid_delay_s`` it is rejected. An
  aid newer than the filter time is buffered (at most ``max_pending_aids``, at
  most ``max_aid_lead_s`` ahead) until the accelerometer reaches it.
* **Health** (:meth:`Navigator.health`), first match wins: ``invalid`` (no
  accelerometer yet, or none for ``accel_timeout_s``; or no aid for
  ``max_dead_reckoning_s``), ``initializing`` (no position yet),
  ``dead_reckoning`` (no aid for ``aid_timeout_s``), ``degraded`` (within
  ``degraded_hold_s`` of a reset, a gate rejection, a dropout or the first aid
  after a re-initialisation), else ``ok``.

An aid between two filter steps ``s_j ≤ t < s_{j+1}`` is applied at ``s_j``
with the measurement moved back along the INS motion,
``z' = z - (v̂ τ + ½ (ã_{j+1} - b̂) τ²)``, ``τ = t - s_j``: the same innovation as
a filter split at ``t``, at the cost of using ``P(s_j)`` for ``P(t)`` (less
than one step of process noise).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from navkf.estimator.approaches import ClosedLoopKF
from navkf.estimator.model import ErrorStateModel
from navkf.estimator.resample import Resampler
from navkf.samples import Estimate

__all__ = [
    "ACCEL_COUNTERS",
    "AID_COUNTERS",
    "AccelOutcome",
    "AidOutcome",
    "Health",
    "Navigator",
    "NavigatorConfig",
]

_NAN = float("nan")
_NEVER = -(2**62)  # "long ago" for stamps [ns]: now - _NEVER exceeds every hold time


class AccelOutcome(StrEnum):
    """What one accelerometer sample did."""

    STEP = "step"  # accepted; the filter stepped and an estimate was emitted
    ACCUMULATED = "accumulated"  # accepted into the resampler; no step yet
    INITIALIZED = "initialized"  # the first sample: time origin
    REINITIALIZED = "reinitialized"  # accepted as the origin of a new time base
    REJECTED_INVALID = "rejected_invalid"  # NaN, inf or beyond max_abs_accel_mps2
    REJECTED_BACKWARDS = "rejected_backwards"  # stamp before the last accepted one
    REJECTED_DUPLICATE = "rejected_duplicate"  # stamp equal to the last accepted one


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
    REJECTED_INVALID = "rejected_invalid"  # non-finite position, std not finite and > 0


class Health(StrEnum):
    """The ``status`` word of estimates and of :class:`~navkf.samples.Status`."""

    OK = "ok"
    DEGRADED = "degraded"
    DEAD_RECKONING = "dead_reckoning"
    INITIALIZING = "initializing"
    INVALID = "invalid"


_WORD = {h: h.value for h in Health}  # plain str for Estimate.status (wire, repr, pickling)
_STEP = AccelOutcome.STEP

ACCEL_COUNTERS = (
    "accel_in",
    "accel_accepted",
    "accel_rejected_invalid",
    "accel_rejected_duplicate",
    "accel_rejected_backwards",
    "accel_dropouts",
    "estimates",
    "reinitialisations",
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


def _check_float(
    name: str, value: Any, *, low: float = 0.0, strict: bool = True, inf: bool = False
) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if ok:
        ok = (math.isfinite(value) or (inf and value == math.inf)) and (
            value > low if strict else value >= low
        )
    if not ok:
        bound = f"> {low:g}" if strict else f">= {low:g}"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")


def _check_int(name: str, value: Any, low: int) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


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
    reinit_after_backwards: int = 50
    """After this many consecutive backward stamps the next one starts a new time base [count]."""
    reinit_velocity_std_mps: float = 10.0
    """After a re-initialisation the velocity is kept with this σ [m/s] (motion in the gap)."""
    max_abs_accel_mps2: float = 1000.0
    """Accelerometer readings beyond ±this are rejected as invalid [m/s²]."""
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

    def __post_init__(self) -> None:
        if not isinstance(self.model, ErrorStateModel):
            raise ValueError(f"model must be an ErrorStateModel, got {self.model!r}")
        _check_float("nis_gate", self.nis_gate)
        _check_int("reset_after_rejections", self.reset_after_rejections, 1)
        _check_float("reset_after_s", self.reset_after_s)
        _check_float("reset_velocity_std_mps", self.reset_velocity_std_mps, strict=False)
        _check_float("max_aid_delay_s", self.max_aid_delay_s, strict=False)
        _check_float("max_aid_lead_s", self.max_aid_lead_s, strict=False)
        _check_int("max_pending_aids", self.max_pending_aids, 0)
        _check_float("accel_timeout_s", self.accel_timeout_s)
        _check_float("max_time_jump_s", self.max_time_jump_s)
        if self.max_time_jump_s < self.accel_timeout_s:
            raise ValueError(
                f"max_time_jump_s ({self.max_time_jump_s!r}) must be >= accel_timeout_s "
                f"({self.accel_timeout_s!r})"
            )
        _check_int("reinit_after_backwards", self.reinit_after_backwards, 1)
        _check_float("reinit_velocity_std_mps", self.reinit_velocity_std_mps)
        _check_float("max_abs_accel_mps2", self.max_abs_accel_mps2, inf=True)
        _check_float("aid_timeout_s", self.aid_timeout_s)
        _check_float("max_dead_reckoning_s", self.max_dead_reckoning_s, inf=True)
        if self.max_dead_reckoning_s < self.aid_timeout_s:
            raise ValueError(
                f"max_dead_reckoning_s ({self.max_dead_reckoning_s!r}) must be >= "
                f"aid_timeout_s ({self.aid_timeout_s!r})"
            )
        _check_float("degraded_hold_s", self.degraded_hold_s, strict=False)
        if self.initial_position_m is not None:
            _check_float("initial_position_m", self.initial_position_m, low=-math.inf)
        _check_float("initial_velocity_mps", self.initial_velocity_mps, low=-math.inf)
        _check_int("nis_window", self.nis_window, 1)
        _check_int("max_events", self.max_events, 1)


def _ns(seconds: float) -> int:
    return round(seconds * 1e9) if math.isfinite(seconds) else 2**62


# A history entry, one per filter step (a list: the snapshot and aids are rewritten
# when a delayed aid re-runs the steps after it).
_STAMP, _SNAP, _ACCEL, _DT, _AIDS = range(5)


class Navigator:
    """Streaming closed-loop estimator for live and replayed samples (see module doc).

    ``filter_rate_hz`` is the rate the accelerometer is resampled to. Stamps are
    integer nanoseconds of sensor time and must be Python ``int``.
    """

    approach = "closed_loop"

    def __init__(self, config: NavigatorConfig | None = None, *, filter_rate_hz: float = 100.0):
        cfg = self.config = config or NavigatorConfig()
        self.resampler = Resampler(filter_rate_hz)
        self._lim = cfg.max_abs_accel_mps2
        self._gate = cfg.nis_gate
        self._accel_timeout_ns = _ns(cfg.accel_timeout_s)
        self._jump_ns = _ns(cfg.max_time_jump_s)
        self._aid_timeout_ns = _ns(cfg.aid_timeout_s)
        self._max_dr_ns = _ns(cfg.max_dead_reckoning_s)
        self._hold_ns = _ns(cfg.degraded_hold_s)
        self._max_delay_ns = _ns(cfg.max_aid_delay_s)
        self._max_lead_ns = _ns(cfg.max_aid_lead_s)
        self._reset_after_ns = _ns(cfg.reset_after_s)
        capacity = self._max_delay_ns // self.resampler.period_ns + 2
        self._ring: deque[list[Any]] = deque(maxlen=capacity)
        self._pending: list[tuple[int, float, float]] = []
        self._nis: deque[float] = deque(maxlen=cfg.nis_window)
        self._counts: dict[str, int] = dict.fromkeys(ACCEL_COUNTERS + AID_COUNTERS, 0)
        self.accel_in = 0
        self.accel_accepted = 0
        self.events: list[str] = []
        """Short texts (resets, re-initialisations, rejections...) since the last drain."""
        self.released: list[AidOutcome] = []
        """Final outcomes of buffered aids fused by the last call (only ``on_accel`` fuses them)."""
        self.seq = 0
        """Sequence number of the last emitted estimate (+1 per filter step, never reset):
        also the ``estimates`` counter."""
        self.stamp_ns: int | None = None
        """Filter time: the end of the last filter step [ns]; None before the first sample."""
        self.last_accel_ns: int | None = None
        """Stamp of the last accepted accelerometer sample [ns]."""
        self.last_aid_ns: int | None = None
        """Stamp of the last accepted / initializing / resetting aid [ns]."""
        self.initialized = False
        """True once the position is known (first aid, or ``initial_position_m``)."""
        self.last_nis: float | None = None
        self._last_reset_ns = _NEVER
        self._last_reject_ns = _NEVER
        self._last_dropout_ns = _NEVER
        self._streak = 0  # consecutive gate rejections
        self._backwards = 0  # consecutive backward stamps
        self._health = Health.INVALID  # status of the last estimate
        self.kf = self._new_filter(cfg.initial_position_m)

    # -- public API -------------------------------------------------------------------

    def on_accel(self, stamp_ns: int, accel_mps2: float) -> tuple[AccelOutcome, Estimate | None]:
        """Process one accelerometer sample: its outcome, and the estimate if the filter stepped."""
        self.accel_in += 1
        if self.released:
            self.released.clear()
        if not -self._lim <= accel_mps2 <= self._lim:  # also false for NaN
            self._counts["accel_rejected_invalid"] += 1
            return AccelOutcome.REJECTED_INVALID, None
        last = self.last_accel_ns
        if last is None:
            self._start(stamp_ns)
            return AccelOutcome.INITIALIZED, self._emit()
        gap = stamp_ns - last
        if gap <= 0:
            if gap == 0:
                self._counts["accel_rejected_duplicate"] += 1
                return AccelOutcome.REJECTED_DUPLICATE, None
            self._backwards += 1
            if self._backwards <= self.config.reinit_after_backwards:
                self._counts["accel_rejected_backwards"] += 1
                return AccelOutcome.REJECTED_BACKWARDS, None
            self._reinit(stamp_ns, f"clock went back {-gap / 1e9:.3f} s")
            return AccelOutcome.REINITIALIZED, self._emit()
        self._backwards = 0
        if gap > self._accel_timeout_ns:
            if gap > self._jump_ns:
                self._reinit(stamp_ns, f"time jump {gap / 1e9:.3f} s")
                return AccelOutcome.REINITIALIZED, self._emit()
            self._counts["accel_dropouts"] += 1
            self._last_dropout_ns = stamp_ns
            self._event(stamp_ns, f"accelerometer dropout of {gap / 1e9:.3f} s bridged")
        self.last_accel_ns = stamp_ns
        self.accel_accepted += 1
        rs = self.resampler
        if not rs.push(stamp_ns, accel_mps2):
            return AccelOutcome.ACCUMULATED, None
        # the common case, inlined: one filter step, its history entry, its estimate
        kf = self.kf
        step_ns = rs.stamp_ns
        step_accel = rs.accel_mps2
        dt_s = rs.dt_ns / 1e9
        kf.propagate(step_accel, dt_s)
        self._ring.append([step_ns, kf.snapshot(), step_accel, dt_s, None])
        self.stamp_ns = step_ns
        if self._pending:
            self._release()
        return _STEP, self._emit()

    def on_position(self, stamp_ns: int, position_m: float, std_m: float) -> AidOutcome:
        """Process one position aid (``std_m``: its 1-σ [m]); returns its outcome."""
        counts = self._counts
        counts["aid_in"] += 1
        if self.released:
            self.released.clear()
        if not (math.isfinite(position_m) and math.isfinite(std_m) and std_m > 0):
            counts["aid_rejected_invalid"] += 1
            self._event(stamp_ns, f"aid rejected: invalid (position {position_m!r}, std {std_m!r})")
            return AidOutcome.REJECTED_INVALID
        now = self.stamp_ns
        if now is None or stamp_ns > now:
            if now is not None and stamp_ns - now > self._max_lead_ns:
                why = f"{(stamp_ns - now) / 1e9:.3f} s ahead of the filter"
            elif len(self._pending) >= self.config.max_pending_aids:
                why = f"{len(self._pending)} aids already waiting for the accelerometer"
            else:
                self._pending.append((stamp_ns, position_m, std_m))
                self._pending.sort()
                counts["aid_buffered"] += 1
                return AidOutcome.BUFFERED
            counts["aid_rejected_early"] += 1
            self._event(stamp_ns, f"aid rejected: {why}")
            return AidOutcome.REJECTED_EARLY
        return self._fuse(stamp_ns, position_m, std_m)

    def health(self, now_ns: int) -> Health:
        """Status at sensor time ``now_ns`` (rules in the module doc, first match wins)."""
        last_accel = self.last_accel_ns
        if last_accel is None or now_ns - last_accel > self._accel_timeout_ns:
            return Health.INVALID
        if not self.initialized or self.last_aid_ns is None:
            return Health.INITIALIZING
        aid_age = now_ns - self.last_aid_ns
        if aid_age > self._max_dr_ns:
            return Health.INVALID
        if aid_age > self._aid_timeout_ns:
            return Health.DEAD_RECKONING
        hold = self._hold_ns
        if (
            now_ns - self._last_reset_ns < hold
            or now_ns - self._last_reject_ns < hold
            or now_ns - self._last_dropout_ns < hold
        ):
            return Health.DEGRADED
        return Health.OK

    def estimate(self) -> Estimate:
        """The current solution at the filter time, with the last step's ``seq``.

        Position and its σ are NaN while ``initializing``.
        """
        stamp = self.stamp_ns
        if stamp is None:
            raise ValueError("no estimate before the first accelerometer sample")
        return self._estimate(stamp, self.health(stamp))

    @property
    def counters(self) -> dict[str, int]:
        """All counters (names in :data:`ACCEL_COUNTERS`, :data:`AID_COUNTERS`), a fresh dict."""
        out = dict(self._counts)
        out["accel_in"] = self.accel_in
        out["accel_accepted"] = self.accel_accepted
        out["estimates"] = self.seq
        out["resets"] = out["aid_reset"]
        return out

    @property
    def pending_aids(self) -> int:
        """Aids buffered ahead of the filter time."""
        return len(self._pending)

    def nis_mean(self) -> float | None:
        """Mean NIS of the last ``nis_window`` accepted aids (≈ 1 when consistent), or None."""
        return sum(self._nis) / len(self._nis) if self._nis else None

    def drain_events(self) -> list[str]:
        """The events since the last drain, oldest first; clears them."""
        out = self.events
        self.events = []
        return out

    # -- accelerometer path -------------------------------------------------------------

    def _new_filter(self, position_m: float | None) -> ClosedLoopKF:
        return ClosedLoopKF(
            self.config.model,
            position_m=0.0 if position_m is None else float(position_m),
            velocity_mps=float(self.config.initial_velocity_mps),
        )

    def _start(self, stamp_ns: int) -> None:
        """First sample: time origin; position from the configuration or the first aid."""
        self.stamp_ns = self.last_accel_ns = stamp_ns
        self.resampler.start(stamp_ns)
        self._ring.clear()
        self._ring.append([stamp_ns, self.kf.snapshot(), 0.0, 0.0, None])
        self.accel_accepted += 1
        if self.config.initial_position_m is not None and self._counts["reinitialisations"] == 0:
            self.initialized = True
            self.last_aid_ns = stamp_ns
        if self._pending:
            self._release()

    def _reinit(self, stamp_ns: int, why: str) -> None:
        self._counts["reinitialisations"] += 1
        self._event(stamp_ns, f"re-initialised: {why}; waiting for an aid")
        # position from the next aid; velocity kept but uncertain; bias back to its prior
        velocity = self.kf.velocity_mps
        self.kf = self._new_filter(None)
        p00, _, _, _, _, p22 = self.kf.P
        std = self.config.reinit_velocity_std_mps
        self.kf.restore((0.0, velocity, 0.0, (p00, 0.0, 0.0, std * std, 0.0, p22)))
        keep = []
        for aid in self._pending:  # aids of the old time base
            if aid[0] > stamp_ns:
                self._counts["aid_rejected_early"] += 1
                self._event(aid[0], "aid rejected: ahead of the new time base")
            else:
                keep.append(aid)
        self._pending = keep
        self.initialized = False
        self.last_aid_ns = None
        self._streak = self._backwards = 0
        self._start(stamp_ns)

    def _emit(self) -> Estimate:
        """The estimate of the step just taken (``seq`` +1); records status changes."""
        self.seq += 1
        stamp: int = self.stamp_ns  # type: ignore[assignment]  # set by every caller
        health = self.health(stamp)
        if health is not self._health:
            self._event(stamp, f"status {self._health} -> {health}")
            self._health = health
        return self._estimate(stamp, health)

    def _estimate(self, stamp_ns: int, health: Health) -> Estimate:
        kf = self.kf
        sp, sv, sb = kf.stds()
        if not self.initialized:
            sp = _NAN
        return Estimate(
            stamp_ns,
            self.seq,
            kf.position_m if self.initialized else _NAN,
            kf.velocity_mps,
            kf.accel_bias_mps2,
            sp,
            sv,
            sb,
            _WORD[health],
        )

    # -- aid path ---------------------------------------------------------------------

    def _release(self) -> None:
        """Fuse the buffered aids the filter time has reached."""
        now: int = self.stamp_ns  # type: ignore[assignment]
        pending = self._pending
        while pending and pending[0][0] <= now:
            stamp, position, std = pending.pop(0)
            self.released.append(self._fuse(stamp, position, std))

    def _fuse(self, stamp_ns: int, position_m: float, std_m: float) -> AidOutcome:
        """Fuse an aid at its own time ``stamp_ns`` ≤ filter time."""
        counts = self._counts
        ring = self._ring
        now: int = self.stamp_ns  # type: ignore[assignment]
        if now - stamp_ns > self._max_delay_ns or stamp_ns < ring[0][_STAMP]:
            counts["aid_rejected_late"] += 1
            self._event(stamp_ns, f"aid rejected: {(now - stamp_ns) / 1e9:.3f} s late")
            return AidOutcome.REJECTED_LATE
        last = len(ring) - 1
        j = last
        while ring[j][_STAMP] > stamp_ns:
            j -= 1
        entry = ring[j]
        kf = self.kf
        current = None
        if j < last:  # go back to the aid's time
            current = kf.snapshot()
            kf.restore(entry[_SNAP])
            for z, s in entry[_AIDS] or ():
                kf.correct(z, s)
        tau_s = (stamp_ns - entry[_STAMP]) / 1e9
        if tau_s:  # move the measurement back to the step, along the INS motion
            accel = ring[j + 1][_ACCEL] - kf.accel_bias_mps2
            position_m = position_m - (kf.velocity_mps * tau_s + 0.5 * accel * tau_s * tau_s)
        if not self.initialized:
            self.initialized = True
            counts["aid_initialized"] += 1
            if counts["reinitialisations"]:  # not the start: degraded like after a reset
                self._last_reset_ns = stamp_ns
            self._event(stamp_ns, f"position initialized to {position_m:.3f} m from an aid")
            self._reset_to(j, stamp_ns, position_m, std_m, None)
            return AidOutcome.INITIALIZED
        residual, S = kf.innovation(position_m, std_m)
        nis = residual * residual / S
        if nis > self._gate:
            self._streak += 1
            self._last_reject_ns = stamp_ns
            last_aid = stamp_ns if self.last_aid_ns is None else self.last_aid_ns
            aid_age_ns = stamp_ns - last_aid
            if self._streak >= self.config.reset_after_rejections:
                why = f"{self._streak} consecutive gate rejections"
            elif aid_age_ns >= self._reset_after_ns:
                why = f"no accepted aid for {aid_age_ns / 1e9:.3f} s"
            else:
                if current is not None:
                    kf.restore(current)
                counts["aid_rejected_gate"] += 1
                self._event(stamp_ns, f"aid rejected: NIS {nis:.1f} > gate {self._gate:g}")
                return AidOutcome.REJECTED_GATE
            counts["aid_reset"] += 1
            self._last_reset_ns = stamp_ns
            self._event(stamp_ns, f"reset position to aid {position_m:.3f} m: {why}, NIS {nis:.1f}")
            self._reset_to(j, stamp_ns, position_m, std_m, self.config.reset_velocity_std_mps)
            return AidOutcome.RESET
        kf.correct(position_m, std_m)
        self._streak = 0
        self.last_nis = nis
        self._nis.append(nis)
        if self.last_aid_ns is None or stamp_ns > self.last_aid_ns:
            self.last_aid_ns = stamp_ns
        counts["aid_accepted"] += 1
        aids = entry[_AIDS]
        if aids is None:
            entry[_AIDS] = [(position_m, std_m)]
        else:
            aids.append((position_m, std_m))
        if j < last:
            self._rerun(j + 1)
        return AidOutcome.ACCEPTED

    def _reset_to(
        self,
        j: int,
        stamp_ns: int,
        position_m: float,
        std_m: float,
        velocity_std_mps: float | None,
    ) -> None:
        """Set the position at history entry ``j`` to the aid of ``stamp_ns``; drop older ones."""
        kf = self.kf
        p11, p12, p22 = kf.P[3:]
        if velocity_std_mps is not None:
            p11 = max(p11, velocity_std_mps * velocity_std_mps)
        snap = (
            position_m,
            kf.velocity_mps,
            kf.accel_bias_mps2,
            (std_m * std_m, 0.0, 0.0, p11, p12, p22),
        )
        kf.restore(snap)
        self._streak = 0
        if self.last_aid_ns is None or stamp_ns > self.last_aid_ns:
            self.last_aid_ns = stamp_ns
        ring = self._ring
        for _ in range(j):
            ring.popleft()
        ring[0][_SNAP] = snap
        ring[0][_AIDS] = None
        self._rerun(1)

    def _rerun(self, start: int) -> None:
        """Re-run history entries ``start``.. from the current state (after a past update)."""
        kf = self.kf
        ring = self._ring
        for i in range(start, len(ring)):
            entry = ring[i]
            kf.propagate(entry[_ACCEL], entry[_DT])
            entry[_SNAP] = kf.snapshot()
            for z, s in entry[_AIDS] or ():
                kf.correct(z, s)

    def _event(self, stamp_ns: int, text: str) -> None:
        if len(self.events) >= self.config.max_events:
            del self.events[0]
            self._counts["events_dropped"] += 1
        self.events.append(f"t={stamp_ns / 1e9:.3f}s {text}")
