"""The closed-loop filter hardened for real data: gating, resets, delayed aids, timeouts.

:class:`Navigator` wraps :class:`~navkf.estimator.approaches.ClosedLoopKF` (the
seed's approach 3) for streams of live or logged samples. It is pure (sensor
time only, no clocks, I/O or logging), so a replay reproduces a live run bit
for bit. ``docs/robustness.md`` is the user-facing description; in short:

* **Accelerometer input** (:meth:`StreamRunner.on_accel`, shared by every
  runner): values outside ``±max_abs_accel_mps2`` (NaN, inf included) and
  duplicate stamps are rejected and counted. A gap longer than
  ``accel_timeout_s`` is bridged by integrating the sample that ends it over the
  whole gap (its delta-velocity: a *dropout*, counted, marks ``degraded``). A
  stamp off the timeline — before the last accepted one, or more than
  ``max_time_jump_s`` after it — is rejected as a bad stamp; only
  ``reinit_after_samples`` consecutive samples that continue one another on such
  a new timeline (a clock reset, a long outage) re-initialise the filter there.
  Samples are brought to the filter rate by
  :class:`~navkf.estimator.resample.Resampler`.
* **Aids** (:meth:`Navigator.on_position`): an aid beyond ``±max_abs_position_m``
  (or with σ beyond it, NaN, inf, σ ≤ 0) is rejected as invalid. The first accepted aid sets the
  position (``initializing`` until then, unless ``initial_position_m`` is set).
  Later aids are gated on ``NIS = z²/S`` against ``nis_gate``. ``reset_after_rejections``
  consecutive rejections, or a rejection more than ``reset_after_s`` after the last
  accepted aid, reset the position to the aid. An aid older than the filter
  time is fused at its own time: the state of that time is restored from a
  ring of per-step snapshots, the aid applied, and the stored steps (and the
  aids fused on them) re-run; older than ``max_aid_delay_s`` it is rejected. An
  aid newer than the filter time is buffered (at most ``max_pending_aids``, at
  most ``max_aid_lead_s`` ahead) until the accelerometer reaches it.
* **Numerical failure** (an exception inside a step or update, e.g. a model
  whose ``Q_d`` overflows): :meth:`StreamRunner.contain`, called by the
  pipeline, counts ``filter_failures`` and starts a new filter at the next sample.
* **Health** (:meth:`Navigator.health`), first match wins: ``invalid`` (no
  accelerometer yet, or none for ``accel_timeout_s``, or after a filter failure; or no aid for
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
from typing import Final

from navkf.estimator import covariance
from navkf.estimator.approaches import Approach, DiscreteModelCache, make_approach
from navkf.estimator.config import (
    ACCEL_COUNTERS,
    AID_COUNTERS,
    AccelOutcome,
    AidOutcome,
    Health,
    NavigatorConfig,
)
from navkf.estimator.covariance import Flat
from navkf.estimator.model import ErrorStateModel
from navkf.estimator.resample import Resampler
from navkf.samples import Estimate

__all__ = ["ApproachRunner", "Navigator", "StreamRunner"]

# Final: compiled, these are C statics rather than module-dict lookups
_NAN: Final = float("nan")
_NEVER: Final = -(2**62)  # "long ago" for stamps [ns]: now - _NEVER exceeds every hold time

_WORD: Final = {h: h.value for h in Health}  # plain str for Estimate.status (wire, pickling)
_STEP: Final = AccelOutcome.STEP


def _ns(seconds: float) -> int:
    return round(seconds * 1e9) if math.isfinite(seconds) else 2**62


def _num(value: float, unit: str) -> str:
    """A number for people: 3 decimals while short, 4 significant digits beyond."""
    return f"{value:.3f} {unit}" if abs(value) < 1e6 else f"{value:.4g} {unit}"


_new_estimate: Final = tuple.__new__  # Estimate is a NamedTuple: skip its Python __new__


class StreamRunner:
    """Input checks, timeline, resampling, counters and events shared by every runner.

    :meth:`on_accel` and :meth:`check_aid` are the one place where samples are
    validated, live and in replay, whatever the approach: values beyond
    ``±max_abs_accel_mps2`` / ``±max_abs_position_m`` (NaN, inf included),
    duplicate stamps, and stamps off the timeline (before the last accepted one,
    or more than ``max_time_jump_s`` after it) are rejected and counted; only
    ``reinit_after_samples`` consecutive samples that agree on a new timeline
    re-initialise the filter on it, so one bad stamp either way costs one sample.
    A subclass implements :meth:`_step` (one filter step), :meth:`_start` (time
    origin), :meth:`_restart` (new filter), :meth:`_emit` and the aid path.
    """

    approach = "closed_loop"

    def __init__(self, config: NavigatorConfig | None, filter_rate_hz: float) -> None:
        cfg = self.config = config or NavigatorConfig()
        self.resampler = Resampler(filter_rate_hz)
        self._lim = cfg.max_abs_accel_mps2
        self._pos_lim = cfg.max_abs_position_m
        self._accel_timeout_ns = _ns(cfg.accel_timeout_s)
        self._jump_ns = _ns(cfg.max_time_jump_s)
        self._counts: dict[str, int] = dict.fromkeys(ACCEL_COUNTERS + AID_COUNTERS, 0)
        self._nis: deque[float] = deque(maxlen=cfg.nis_window)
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
        self._last_dropout_ns = _NEVER
        self._off_ns = 0  # last stamp of the candidate new timeline
        self._off_count = 0  # consecutive samples on it
        self._failing = False  # the last sample raised inside the filter

    # -- accelerometer path -------------------------------------------------------------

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
        if not 0 < gap <= self._jump_ns:
            return self._off_timeline(stamp_ns, gap)
        if self._off_count:
            self._off_count = 0  # an isolated bad stamp: back on the timeline
        if gap > self._accel_timeout_ns:
            self._counts["accel_dropouts"] += 1
            self._dropout(stamp_ns, gap)
        self.last_accel_ns = stamp_ns
        self.accel_accepted += 1
        rs = self.resampler
        if not rs.push(stamp_ns, accel_mps2):
            return AccelOutcome.ACCUMULATED, None
        estimate = self._step(rs.stamp_ns, rs.accel_mps2, rs.dt_ns / 1e9)
        if self._failing:  # a step went through: a later failure is news again
            self._failing = False
        return _STEP, estimate

    def _off_timeline(self, stamp_ns: int, gap: int) -> tuple[AccelOutcome, Estimate | None]:
        if gap == 0:
            self._counts["accel_rejected_duplicate"] += 1
            return AccelOutcome.REJECTED_DUPLICATE, None
        if self._off_count and 0 < stamp_ns - self._off_ns <= self._accel_timeout_ns:
            self._off_count += 1
        else:
            self._off_count = 1
            where = "behind" if gap < 0 else "ahead of"
            self._event(
                stamp_ns, f"accelerometer stamp {_num(abs(gap) / 1e9, 's')} {where} the timeline"
            )
        self._off_ns = stamp_ns
        if self._off_count >= self.config.reinit_after_samples:
            self._off_count = 0
            why = (
                f"clock went back {_num(-gap / 1e9, 's')}"
                if gap < 0
                else f"time jump {_num(gap / 1e9, 's')}"
            )
            self._reinit(stamp_ns, why)
            return AccelOutcome.REINITIALIZED, self._emit()
        if gap < 0:
            self._counts["accel_rejected_backwards"] += 1
            return AccelOutcome.REJECTED_BACKWARDS, None
        self._counts["accel_rejected_jump"] += 1
        return AccelOutcome.REJECTED_JUMP, None

    def _dropout(self, stamp_ns: int, gap: int) -> None:
        self._last_dropout_ns = stamp_ns
        self._event(stamp_ns, f"accelerometer dropout of {_num(gap / 1e9, 's')} bridged")

    def _reinit(self, stamp_ns: int, why: str) -> None:
        self._counts["reinitialisations"] += 1
        self._event(stamp_ns, f"re-initialised: {why}; waiting for an aid")
        self._restart(stamp_ns)
        self._start(stamp_ns)

    def contain(self, stamp_ns: int, exc: BaseException) -> None:
        """After ``exc`` escaped a filter step or update: count it and start a new filter.

        The estimates stop until the next accelerometer sample starts the new filter
        (status ``invalid`` meanwhile); a failure on every sample is counted every time
        but reported once per run of failures.
        """
        self._counts["filter_failures"] += 1
        if not self._failing:
            self._failing = True
            self._event(stamp_ns, f"filter failure ({type(exc).__name__}: {exc}); restarted")
        self._restart(None)
        self.last_accel_ns = None
        self._off_count = 0

    # -- aid path ---------------------------------------------------------------------

    def check_aid(self, stamp_ns: int, position_m: float, std_m: float) -> bool:
        """Count the aid in; False (counted, with an event) if its values are implausible."""
        counts = self._counts
        counts["aid_in"] += 1
        if self.released:
            self.released.clear()
        lim = self._pos_lim
        if -lim <= position_m <= lim and 0.0 < std_m <= lim:  # also false for NaN
            return True
        counts["aid_rejected_invalid"] += 1
        self._event(
            stamp_ns,
            f"aid rejected: invalid (position {position_m:.6g} m, std {std_m:.6g} m; "
            f"limit ±{lim:.6g} m)",
        )
        return False

    # -- status -------------------------------------------------------------------------

    @property
    def counters(self) -> dict[str, int]:
        """All counters (names in :data:`ACCEL_COUNTERS`, :data:`AID_COUNTERS`), a fresh dict."""
        out = dict(self._counts)
        out["accel_in"] = self.accel_in
        out["accel_accepted"] = self.accel_accepted
        out["estimates"] = self.seq
        out["resets"] = out["aid_reset"]
        return out

    def nis_mean(self) -> float | None:
        """Mean NIS of the last ``nis_window`` accepted aids (≈ 1 when consistent), or None."""
        return sum(self._nis) / len(self._nis) if self._nis else None

    def drain_events(self) -> list[str]:
        """The events since the last drain, oldest first; clears them."""
        out = self.events
        self.events = []
        return out

    def _event(self, stamp_ns: int, text: str) -> None:
        if len(self.events) >= self.config.max_events:
            del self.events[0]
            self._counts["events_dropped"] += 1
        self.events.append(f"t={stamp_ns / 1e9:.3f}s {text}")

    # -- for subclasses -----------------------------------------------------------------

    def _start(self, stamp_ns: int) -> None:
        raise NotImplementedError

    def _restart(self, origin_ns: int | None) -> None:
        """A new filter; ``origin_ns``: the stamp of the new time base, if there is one."""
        raise NotImplementedError

    def _step(self, stamp_ns: int, accel_mps2: float, dt_s: float) -> Estimate:
        raise NotImplementedError

    def _emit(self) -> Estimate:
        raise NotImplementedError


class _Filter:
    """The closed-loop filter of :class:`~navkf.estimator.approaches.ClosedLoopKF` on floats.

    The same mechanization, feedback and covariance arithmetic (shared through
    :mod:`navkf.estimator.covariance`); typed ``float`` so that, compiled, the
    hot path stays unboxed. ``ClosedLoopKF`` keeps the array-capable form for
    Monte Carlo; a test holds the two equal bit for bit.
    """

    def __init__(self, model: ErrorStateModel, position_m: float, velocity_mps: float) -> None:
        self.cache = DiscreteModelCache(model)
        self.position_m = position_m
        self.velocity_mps = velocity_mps
        self.accel_bias_mps2 = 0.0
        self.P: Flat = covariance.flat(model.P0())
        self._dt_s = -1.0
        self._phi: Flat = (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)
        self._q: Flat = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def propagate(self, accel_mps2: float, dt_s: float) -> None:
        if dt_s != self._dt_s:
            if not (dt_s > 0.0 and dt_s < 1.0e9):
                raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
            self._phi, self._q = self.cache.get(dt_s)
            self._dt_s = dt_s
        accel = accel_mps2 - self.accel_bias_mps2
        v = self.velocity_mps
        self.position_m = self.position_m + (v + 0.5 * accel * dt_s) * dt_s
        self.velocity_mps = v + accel * dt_s
        self.accel_bias_mps2 = self._phi[5] * self.accel_bias_mps2
        self.P = covariance.predict(self.P, self._phi, self._q)

    def correct(self, position_m: float, std_m: float) -> None:
        residual = position_m - self.position_m
        self.P, k0, k1, k2, _ = covariance.update(self.P, std_m * std_m)
        self.position_m = self.position_m + k0 * residual
        self.velocity_mps = self.velocity_mps + k1 * residual
        self.accel_bias_mps2 = self.accel_bias_mps2 + k2 * residual

    def save(self, step: _Step) -> None:
        step.position_m = self.position_m
        step.velocity_mps = self.velocity_mps
        step.accel_bias_mps2 = self.accel_bias_mps2
        step.P = self.P

    def load(self, step: _Step) -> None:
        self.position_m = step.position_m
        self.velocity_mps = step.velocity_mps
        self.accel_bias_mps2 = step.accel_bias_mps2
        self.P = step.P


class _Step:
    """One filter step of the history (a reused ring slot): its end, its input, the
    state after its propagation and before its aids, and those aids."""

    def __init__(self) -> None:
        self.stamp_ns = 0
        self.accel_mps2 = 0.0
        self.dt_s = 0.0
        self.position_m = 0.0
        self.velocity_mps = 0.0
        self.accel_bias_mps2 = 0.0
        self.P: Flat = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.aids: list[tuple[float, float]] | None = None
        """Aids fused at the end of this step, ``(position_m, std_m)``, re-applied on re-runs."""


class Navigator(StreamRunner):
    """Streaming closed-loop estimator for live and replayed samples (see module doc).

    ``filter_rate_hz`` is the rate the accelerometer is resampled to. Stamps are
    integer nanoseconds of sensor time and must be Python ``int``.
    """

    approach = "closed_loop"

    def __init__(self, config: NavigatorConfig | None = None, *, filter_rate_hz: float = 100.0):
        super().__init__(config, filter_rate_hz)
        cfg = self.config
        self._gate = cfg.nis_gate
        self._aid_timeout_ns = _ns(cfg.aid_timeout_s)
        self._max_dr_ns = _ns(cfg.max_dead_reckoning_s)
        self._hold_ns = _ns(cfg.degraded_hold_s)
        self._max_delay_ns = _ns(cfg.max_aid_delay_s)
        self._max_lead_ns = _ns(cfg.max_aid_lead_s)
        self._reset_after_ns = _ns(cfg.reset_after_s)
        # history ring of reused slots: oldest at _head, _size in use
        capacity = self._max_delay_ns // self.resampler.period_ns + 2
        self._ring = [_Step() for _ in range(capacity)]
        self._head = 0
        self._size = 0
        self._present = _Step()  # the state while a delayed aid looks back
        self._pending: list[tuple[int, float, float]] = []
        self.initialized = False
        """True once the position is known (first aid, or ``initial_position_m``)."""
        self.last_nis: float | None = None
        self._last_reset_ns = _NEVER
        self._last_reject_ns = _NEVER
        self._streak = 0  # consecutive gate rejections
        self._health = Health.INVALID  # status of the last estimate
        self._ok_lo = 0  # stamps in [_ok_lo, _ok_hi) are known to be OK (fast path)
        self._ok_hi = 0
        self.kf = self._new_filter(cfg.initial_position_m)

    # -- public API -------------------------------------------------------------------

    def on_position(self, stamp_ns: int, position_m: float, std_m: float) -> AidOutcome:
        """Process one position aid (``std_m``: its 1-σ [m]); returns its outcome."""
        if not self.check_aid(stamp_ns, position_m, std_m):
            return AidOutcome.REJECTED_INVALID
        counts = self._counts
        now = self.stamp_ns
        if now is None or stamp_ns > now:
            if now is not None and stamp_ns - now > self._max_lead_ns:
                why = f"{_num((stamp_ns - now) / 1e9, 's')} ahead of the filter"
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
        last_aid = self.last_aid_ns
        if not self.initialized or last_aid is None:
            return Health.INITIALIZING
        aid_age = now_ns - last_aid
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
        return self._estimate(stamp, _WORD[self.health(stamp)])

    @property
    def pending_aids(self) -> int:
        """Aids buffered ahead of the filter time."""
        return len(self._pending)

    @property
    def state(self) -> tuple[float, float, float, tuple[float, ...]]:
        """``(position_m, velocity_mps, accel_bias_mps2, P)`` now, ``P`` flat upper triangle."""
        kf = self.kf
        return (kf.position_m, kf.velocity_mps, kf.accel_bias_mps2, kf.P)

    # -- accelerometer path -------------------------------------------------------------

    def _new_filter(self, position_m: float | None) -> _Filter:
        return _Filter(
            self.config.model,
            0.0 if position_m is None else float(position_m),
            float(self.config.initial_velocity_mps),
        )

    def _push(self, stamp_ns: int, accel_mps2: float, dt_s: float) -> _Step:
        """The next history slot (the oldest one once the ring is full), filled in."""
        ring = self._ring
        size = self._size
        if size < len(ring):
            index = self._head + size
            self._size = size + 1
        else:
            index = self._head
            self._head += 1
            if self._head == len(ring):
                self._head = 0
        if index >= len(ring):
            index -= len(ring)
        step = ring[index]
        step.stamp_ns = stamp_ns
        step.accel_mps2 = accel_mps2
        step.dt_s = dt_s
        step.aids = None
        self.kf.save(step)
        return step

    def _at(self, i: int) -> _Step:
        """History slot ``i`` (0 = oldest)."""
        index = self._head + i
        ring = self._ring
        return ring[index - len(ring) if index >= len(ring) else index]

    def _step(self, stamp_ns: int, accel_mps2: float, dt_s: float) -> Estimate:
        # the common case: one filter step, its history entry, its estimate
        self.kf.propagate(accel_mps2, dt_s)
        self._push(stamp_ns, accel_mps2, dt_s)
        self.stamp_ns = stamp_ns
        if self._pending:
            self._release()
        return self._emit()

    def _start(self, stamp_ns: int) -> None:
        """First sample: time origin; position from the configuration or the first aid."""
        self.stamp_ns = self.last_accel_ns = stamp_ns
        self.resampler.start(stamp_ns)
        self._size = 0
        self._push(stamp_ns, 0.0, 0.0)
        self.accel_accepted += 1
        counts = self._counts
        if (
            self.config.initial_position_m is not None
            and counts["reinitialisations"] == 0
            and counts["filter_failures"] == 0
        ):
            self.initialized = True
            self.last_aid_ns = stamp_ns
        if self._pending:
            self._release()

    def _restart(self, origin_ns: int | None) -> None:
        """A new filter: position from the next aid; velocity kept but uncertain; bias prior.

        Buffered aids stamped after a new time base's ``origin_ns`` belong to the old one:
        rejected (``early``); the others are judged against the new history.
        """
        velocity = self.kf.velocity_mps
        if not math.isfinite(velocity):
            velocity = float(self.config.initial_velocity_mps)
        kf = self.kf = self._new_filter(None)
        kf.velocity_mps = velocity
        std = self.config.reinit_velocity_std_mps
        kf.P = (kf.P[0], 0.0, 0.0, std * std, 0.0, kf.P[5])
        keep = []
        for aid in self._pending:
            if origin_ns is not None and aid[0] > origin_ns:
                self._counts["aid_rejected_early"] += 1
                self._event(aid[0], "aid rejected: ahead of the new time base")
            else:
                keep.append(aid)
        self._pending = keep
        self.initialized = False
        self.last_aid_ns = None
        self._streak = 0
        self._ok_hi = 0

    def _dropout(self, stamp_ns: int, gap: int) -> None:
        super()._dropout(stamp_ns, gap)
        self._ok_hi = 0

    def _emit(self) -> Estimate:
        """The estimate of the step just taken (``seq`` +1); records status changes."""
        self.seq += 1
        stamp: int = self.stamp_ns  # type: ignore[assignment]  # set by every caller
        if self._ok_lo <= stamp < self._ok_hi:  # known OK, and so was the last estimate
            return self._estimate(stamp, "ok")
        health = self.health(stamp)
        if health is not self._health:
            self._event(stamp, f"status {self._health} -> {health}")
            self._health = health
        if health is Health.OK:  # OK until the aid times out or something happens
            self._ok_lo = stamp
            self._ok_hi = self.last_aid_ns + self._aid_timeout_ns + 1  # type: ignore[operator]
        return self._estimate(stamp, _WORD[health])

    def _estimate(self, stamp_ns: int, status: str) -> Estimate:
        kf = self.kf
        P = kf.P
        if self.initialized:
            position = kf.position_m
            std_p = math.sqrt(P[0])
        else:
            position = std_p = _NAN
        return _new_estimate(
            Estimate,
            (
                stamp_ns,
                self.seq,
                position,
                kf.velocity_mps,
                kf.accel_bias_mps2,
                std_p,
                math.sqrt(P[3]),
                math.sqrt(P[5]),
                status,
                "closed_loop",
            ),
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
        now: int = self.stamp_ns  # type: ignore[assignment]
        if now - stamp_ns > self._max_delay_ns or stamp_ns < self._at(0).stamp_ns:
            counts["aid_rejected_late"] += 1
            self._event(stamp_ns, f"aid rejected: {_num((now - stamp_ns) / 1e9, 's')} late")
            return AidOutcome.REJECTED_LATE
        last = self._size - 1
        j = last
        while self._at(j).stamp_ns > stamp_ns:
            j -= 1
        entry = self._at(j)
        kf = self.kf
        if j < last:  # go back to the aid's time (slots hold the state before their aids)
            kf.save(self._present)
            kf.load(entry)
            for z, s in entry.aids or ():
                kf.correct(z, s)
        tau_s = (stamp_ns - entry.stamp_ns) / 1e9
        if tau_s:  # move the measurement back to the step, along the INS motion
            accel = self._at(j + 1).accel_mps2 - kf.accel_bias_mps2
            position_m = position_m - (kf.velocity_mps * tau_s + 0.5 * accel * tau_s * tau_s)
        if not self.initialized:
            self.initialized = True
            counts["aid_initialized"] += 1
            if counts["reinitialisations"] or counts["filter_failures"]:  # degraded as on a reset
                self._last_reset_ns = stamp_ns
                self._ok_hi = 0
            self._event(stamp_ns, f"position initialized to {_num(position_m, 'm')} from an aid")
            self._reset_to(j, stamp_ns, position_m, std_m, None)
            return AidOutcome.INITIALIZED
        residual = position_m - kf.position_m
        nis = residual * residual / (kf.P[0] + std_m * std_m)
        if nis > self._gate:
            self._streak += 1
            self._last_reject_ns = stamp_ns
            self._ok_hi = 0
            last_aid = stamp_ns if self.last_aid_ns is None else self.last_aid_ns
            aid_age_ns = stamp_ns - last_aid
            if self._streak >= self.config.reset_after_rejections:
                why = f"{self._streak} consecutive gate rejections"
            elif aid_age_ns >= self._reset_after_ns:
                why = f"no accepted aid for {_num(aid_age_ns / 1e9, 's')}"
            else:
                if j < last:
                    kf.load(self._present)
                counts["aid_rejected_gate"] += 1
                self._event(stamp_ns, f"aid rejected: NIS {nis:.4g} > gate {self._gate:g}")
                return AidOutcome.REJECTED_GATE
            counts["aid_reset"] += 1
            self._last_reset_ns = stamp_ns
            self._ok_hi = 0
            self._event(
                stamp_ns, f"reset position to aid {_num(position_m, 'm')}: {why}, NIS {nis:.4g}"
            )
            self._reset_to(j, stamp_ns, position_m, std_m, self.config.reset_velocity_std_mps)
            return AidOutcome.RESET
        kf.correct(position_m, std_m)
        self._streak = 0
        self.last_nis = nis
        self._nis.append(nis)
        if self.last_aid_ns is None or stamp_ns > self.last_aid_ns:
            self.last_aid_ns = stamp_ns
        counts["aid_accepted"] += 1
        if entry.aids is None:
            entry.aids = [(position_m, std_m)]
        else:
            entry.aids.append((position_m, std_m))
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
        _, _, _, p11, p12, p22 = kf.P
        if velocity_std_mps is not None:
            p11 = max(p11, velocity_std_mps * velocity_std_mps)
        kf.position_m = position_m
        kf.P = (std_m * std_m, 0.0, 0.0, p11, p12, p22)
        self._streak = 0
        if self.last_aid_ns is None or stamp_ns > self.last_aid_ns:
            self.last_aid_ns = stamp_ns
        self._head = (self._head + j) % len(self._ring)
        self._size -= j
        first = self._at(0)
        kf.save(first)
        first.aids = None
        self._rerun(1)

    def _rerun(self, start: int) -> None:
        """Re-run history entries ``start``.. from the current state (after a past update)."""
        kf = self.kf
        for i in range(start, self._size):
            entry = self._at(i)
            kf.propagate(entry.accel_mps2, entry.dt_s)
            kf.save(entry)
            for z, s in entry.aids or ():
                kf.correct(z, s)


class ApproachRunner(StreamRunner):
    """A seed approach (``direct``, ``filtered``, ``open_loop``, ``closed_loop``) on a stream.

    The same input checks, timeline and resampling as :class:`Navigator` (one
    :class:`StreamRunner`), and nothing else: every gap is integrated through,
    aids are fused on arrival whatever their stamp, ``direct``/``filtered``
    ignore them. Position starts at ``initial_position_m`` (0 if unset).
    Status: ``invalid`` before the first sample or after ``accel_timeout_s``
    without one, or ever after a filter failure (it restarts from the start values),
    else ``ok``.
    """

    def __init__(
        self,
        approach: str,
        config: NavigatorConfig | None = None,
        *,
        filter_rate_hz: float = 100.0,
        filtered_cutoff_hz: float = 1.0,
    ) -> None:
        super().__init__(config, filter_rate_hz)
        self.approach = approach
        self._options = {"cutoff_hz": filtered_cutoff_hz} if approach == "filtered" else {}
        self._restart(None)

    def _restart(self, origin_ns: int | None) -> None:
        cfg = self.config
        self.estimator: Approach = make_approach(
            self.approach,
            cfg.model,
            position_m=0.0 if cfg.initial_position_m is None else float(cfg.initial_position_m),
            velocity_mps=float(cfg.initial_velocity_mps),
            **self._options,
        )

    def _start(self, stamp_ns: int) -> None:
        self.last_accel_ns = self.stamp_ns = stamp_ns
        self.resampler.start(stamp_ns)
        self.accel_accepted += 1

    def _step(self, stamp_ns: int, accel_mps2: float, dt_s: float) -> Estimate:
        self.estimator.propagate(accel_mps2, dt_s)
        self.stamp_ns = stamp_ns
        return self._emit()

    def on_position(self, stamp_ns: int, position_m: float, std_m: float) -> AidOutcome:
        if not self.check_aid(stamp_ns, position_m, std_m):
            return AidOutcome.REJECTED_INVALID
        counts = self._counts
        nis = self.estimator.correct(position_m, std_m)
        if nis is None:
            counts["aid_ignored"] += 1
            return AidOutcome.IGNORED
        self._nis.append(float(nis))
        counts["aid_accepted"] += 1
        if self.last_aid_ns is None or stamp_ns > self.last_aid_ns:
            self.last_aid_ns = stamp_ns
        return AidOutcome.ACCEPTED

    def health(self, now_ns: int) -> Health:
        last = self.last_accel_ns
        if last is None or now_ns - last > self._accel_timeout_ns:
            return Health.INVALID
        if self._counts["filter_failures"]:  # restarted from the configured start: meaningless
            return Health.INVALID
        return Health.OK

    def _emit(self) -> Estimate:
        self.seq += 1
        est = self.estimator
        stamp: int = self.stamp_ns  # type: ignore[assignment]  # set before every call
        sp, sv, sb = est.stds()
        return Estimate(
            stamp,
            self.seq,
            float(est.position_m),
            float(est.velocity_mps),
            float(est.accel_bias_mps2),
            sp,
            sv,
            sb,
            self.health(stamp).value,
            self.approach,
        )
