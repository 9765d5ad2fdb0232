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

from navkf.core.samples import AID_KINDS, Estimate
from navkf.estimator import covariance
from navkf.estimator.approaches import Approach, DiscreteModelCache, make_approach
from navkf.estimator.config import (
    ACCEL_COUNTERS,
    AID_COUNTERS,
    AID_KIND_COUNTERS,
    ZERO_VELOCITY_COUNTERS,
    AccelOutcome,
    AidOutcome,
    Health,
    NavigatorConfig,
)
from navkf.estimator.covariance import NO_CROSS, Cross, Flat
from navkf.estimator.model import ErrorStateModel
from navkf.estimator.resample import Resampler

__all__ = [
    "AID_CODES",
    "BARO",
    "GPS",
    "GPS_VELOCITY",
    "ApproachRunner",
    "Navigator",
    "StreamRunner",
]

# Aid kinds as small integers on the hot path (samples.AID_KINDS order)
GPS: Final = 0
BARO: Final = 1
GPS_VELOCITY: Final = 2
AID_CODES: Final = {kind: code for code, kind in enumerate(AID_KINDS)}
"""``{"gps": 0, "baro": 1, "gps_velocity": 2}``: what :meth:`Navigator.on_aid` takes."""
_BARO_START: Final = 3  # in a step's aids: the barometer fix that started the offset state
_REJECTED: Final = frozenset(o for o in AidOutcome if o.value.startswith("rejected"))
# the accelerometer noise of a decimated stream: a running mean over about this many samples
_NOISE_SAMPLES: Final = 64.0
_COVERAGE_NOTE: Final = 0.5  # samples covering less of the time than this get the note
_REST_WINDOWS: Final = 3  # quiet windows in a row before the vehicle counts as at rest
_REST_FIXES: Final = 4  # position fixes of one kind over those windows before its rate counts
_REST_FIXES_KEPT: Final = 256  # per kind, bounding the memory of a fast aid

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
        self._counts: dict[str, int] = dict.fromkeys(
            ACCEL_COUNTERS + AID_COUNTERS + AID_KIND_COUNTERS + ZERO_VELOCITY_COUNTERS, 0
        )
        self._kind_in = [f"aid_{k}_in" for k in AID_KINDS]
        self._kind_accepted = [f"aid_{k}_accepted" for k in AID_KINDS]
        self._kind_rejected = [f"aid_{k}_rejected" for k in AID_KINDS]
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
        self._last_accel = _NAN  # the last accepted reading [m/s²]
        self._noise_var = 0.0  # running ½ mean square of successive differences [(m/s²)²]
        self._noise_n = 0.0
        self._motion_var = cfg.unobserved_accel_std_mps2 * cfg.unobserved_accel_std_mps2
        zv = cfg.zero_velocity
        self._rest_window_ns = _ns(zv.window_s) if zv.enabled else 0
        self._rest_var = zv.max_accel_std_mps2 * zv.max_accel_std_mps2
        self._rest_n = 0
        self._rest_start_ns = 0
        self._rest_first = 0.0
        self._rest_sum = 0.0
        self._rest_sum2 = 0.0
        self._rest_due = False  # a window just ended at rest: a zero-velocity update is due
        self._quiet_windows = 0
        # (stamp_ns, position_m) of the GPS and BARO fixes of the last rest windows
        self._rest_fixes: tuple[deque[tuple[int, float]], ...] = tuple(
            deque(maxlen=_REST_FIXES_KEPT) for _ in (GPS, BARO)
        )
        self._rest_rate_var = zv.std_mps * zv.std_mps
        self.at_rest = False
        """The last at-rest window's verdict (see ``ZeroVelocityConfig``)."""
        self._coverage_noted = False
        self._span_sum = 0.0  # Σ span_s and Σ Δt of the samples before the coverage note
        self._dt_sum = 0.0
        self.step_accel_var = 0.0
        """Variance of an error of the last step's acceleration, constant over the step
        [(m/s²)²]: the part of a decimated interval no sample saw, an accelerometer dropout
        (0 otherwise; see :meth:`on_accel`)."""

    # -- accelerometer path -------------------------------------------------------------

    def on_accel(
        self, stamp_ns: int, accel_mps2: float, span_s: float = 0.0
    ) -> tuple[AccelOutcome, Estimate | None]:
        """Process one accelerometer sample: its outcome, and the estimate if the filter stepped.

        ``span_s`` > 0: the reading averages only the last ``span_s`` of its interval (a
        decimated log) and is a noisy guess of the interval's mean: ``ā + e``, ``e`` of
        variance ``u σ_e²`` (``u = 1 - span/Δt`` the unobserved share, ``σ_e²`` the running
        ½ mean square of successive readings' differences: vibration and motion the
        samples do not resolve). The step integrates the best linear guess of ``ā``,
        ``λ ã`` with ``λ = σ_m² / (σ_m² + u σ_e²)`` (``σ_m``: ``unobserved_accel_std_mps2``,
        what the vehicle's own acceleration spreads by), and adds its error variance
        ``Δt² σ_m² u σ_e² / (σ_m² + u σ_e²)`` to the velocity; one event names the coverage.
        A full-coverage sensor (``span_s`` 0 or ≥ Δt) is integrated as it is.
        """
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
        accel_var = 0.0
        if gap > self._accel_timeout_ns:
            self._counts["accel_dropouts"] += 1
            self._dropout(stamp_ns, gap)
            # the step bridges the gap on this one reading: what the vehicle did meanwhile
            # is unknown by what its acceleration spreads by, and no evidence of rest
            accel_var = self._motion_var
            self._rest_n = self._quiet_windows = 0
            self.at_rest = self._rest_due = False
        self.last_accel_ns = stamp_ns
        self.accel_accepted += 1
        if self._rest_window_ns:
            self._rest_sample(stamp_ns, accel_mps2)
        if span_s > 0.0:
            accel_mps2, unobserved = self._unobserved(stamp_ns, gap, accel_mps2, span_s)
            if unobserved > accel_var:
                accel_var = unobserved
        rs = self.resampler
        if not rs.push(stamp_ns, accel_mps2):
            return AccelOutcome.ACCUMULATED, None
        self.step_accel_var = accel_var
        estimate = self._step(rs.stamp_ns, rs.accel_mps2, rs.dt_ns / 1e9)
        if self._failing:  # a step went through: a later failure is news again
            self._failing = False
        return _STEP, estimate

    def _rest_sample(self, stamp_ns: int, accel_mps2: float) -> None:
        """Accumulate the at-rest window; at its end, decide (:attr:`at_rest`)."""
        if self._rest_n == 0:
            self._rest_start_ns = stamp_ns
            self._rest_first = accel_mps2
        d = accel_mps2 - self._rest_first  # about the first: no cancellation in the variance
        self._rest_n += 1
        self._rest_sum += d
        self._rest_sum2 += d * d
        if stamp_ns - self._rest_start_ns < self._rest_window_ns:
            return
        n = self._rest_n
        mean = self._rest_sum / n
        var = self._rest_sum2 / n - mean * mean
        self._rest_n = 0
        self._rest_sum = self._rest_sum2 = 0.0
        # bit-identical readings: a stuck or synthetic stream, no vehicle at rest
        quiet = n >= 5 and 0.0 < var <= self._rest_var
        self._quiet_windows = self._quiet_windows + 1 if quiet else 0
        self.at_rest = self._quiet_windows >= _REST_WINDOWS and not self._aids_move(
            stamp_ns - _REST_WINDOWS * self._rest_window_ns
        )
        self._rest_due = self.at_rest

    def _aids_move(self, since_ns: int) -> bool:
        """True if both position aid kinds' fixes since ``since_ns`` say the vehicle moves.

        A steady climb keeps the accelerometer as quiet as the ground does; the fixes do
        not: per kind, the least-squares rate of its fixes is beyond 3σ, σ² the rate's own
        variance from their scatter about the line plus ``std_mps²`` (a rate a zero-velocity
        update explains is rest). GNSS and baro must agree: one alone is no evidence, since a
        GNSS receiver still converging after start-up drifts at 0.8 m/s at rest (the 6.5 s
        PX4 log) and a baro wanders with the propellers' wash.
        """
        verdicts = 0
        for fixes in self._rest_fixes:
            while fixes and fixes[0][0] <= since_ns:
                fixes.popleft()
            n = len(fixes)
            if n < _REST_FIXES:
                continue
            t0 = fixes[0][0]
            st = sy = 0.0
            for stamp, y in fixes:
                st += (stamp - t0) * 1e-9
                sy += y
            mt, my = st / n, sy / n
            sxx = sxy = syy = 0.0
            for stamp, y in fixes:
                dt = (stamp - t0) * 1e-9 - mt
                dy = y - my
                sxx += dt * dt
                sxy += dt * dy
                syy += dy * dy
            if sxx <= 0.0:
                continue
            rate = sxy / sxx
            rate_var = max(syy - rate * sxy, 0.0) / ((n - 2) * sxx)
            if rate * rate <= 9.0 * (rate_var + self._rest_rate_var):
                return False
            verdicts += 1
        return verdicts == len(self._rest_fixes)

    def _note_coverage(self, stamp_ns: int, span_s: float, dt: float) -> None:
        """Once, after a few samples: how much of the time the samples cover (typical values)."""
        n = self._noise_n
        self._span_sum += span_s
        self._dt_sum += dt
        if n < 16.0:
            return
        self._coverage_noted = True
        coverage = self._span_sum / self._dt_sum
        if coverage < _COVERAGE_NOTE:
            k = self._noise_n
            self._event(
                stamp_ns,
                f"accelerometer samples cover {coverage:.0%} of the time: each averages "
                f"{self._span_sum / k * 1e3:.1f} ms of a {self._dt_sum / k * 1e3:.0f} ms "
                f"interval; the motion between them (σ {math.sqrt(self._noise_var):.2g} "
                f"m/s²) is added as process noise",
            )

    def _unobserved(
        self, stamp_ns: int, gap: int, accel_mps2: float, span_s: float
    ) -> tuple[float, float]:
        """The acceleration to integrate over ``gap`` and the variance of its error."""
        last = self._last_accel
        self._last_accel = accel_mps2
        if last == last:  # not NaN: a difference to learn the acceleration's spread from
            d = accel_mps2 - last
            n = self._noise_n = min(self._noise_n + 1.0, _NOISE_SAMPLES)
            self._noise_var += (0.5 * d * d - self._noise_var) / n
        dt = gap / 1e9
        coverage = span_s / dt
        if not self._coverage_noted:
            self._note_coverage(stamp_ns, span_s, dt)
        if coverage >= 1.0:
            return accel_mps2, 0.0
        motion = self._motion_var
        noise = (1.0 - coverage) * self._noise_var
        if noise <= 0.0:
            return accel_mps2, 0.0
        gain = motion / (motion + noise)
        return gain * accel_mps2, motion * noise / (motion + noise)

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
        # the at-rest windows and fixes were on the old timeline (one started 100 s ahead
        # of a clock that went back would hold every decision off for those 100 s)
        self._rest_n = self._quiet_windows = 0
        self.at_rest = self._rest_due = False
        for fixes in self._rest_fixes:
            fixes.clear()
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

    def check_aid(self, stamp_ns: int, value: float, std: float, kind: int = GPS) -> bool:
        """Count the aid in; False (counted, with an event) if its values are implausible.

        ``value``, ``std``: a position [m] or, for ``gps_velocity``, a velocity [m/s]; both
        within ``±max_abs_position_m``.
        """
        counts = self._counts
        counts["aid_in"] += 1
        counts[self._kind_in[kind]] += 1
        if self.released:
            self.released.clear()
        lim = self._pos_lim
        if -lim <= value <= lim and 0.0 < std <= lim:  # also false for NaN
            if kind != GPS_VELOCITY and self._rest_window_ns:
                self._rest_fixes[kind].append((stamp_ns, value))
            return True
        counts["aid_rejected_invalid"] += 1
        counts[self._kind_rejected[kind]] += 1
        what, unit = ("velocity", "m/s") if kind == GPS_VELOCITY else ("position", "m")
        self._event(
            stamp_ns,
            f"{AID_KINDS[kind]} aid rejected: invalid ({what} {value:.6g} {unit}, std "
            f"{std:.6g} {unit}; limit ±{lim:.6g})",
        )
        return False

    def _tally(self, kind: int, outcome: AidOutcome) -> AidOutcome:
        """Count a final outcome under its aid kind; returns it."""
        if outcome is AidOutcome.ACCEPTED:
            self._counts[self._kind_accepted[kind]] += 1
        elif outcome in _REJECTED:
            self._counts[self._kind_rejected[kind]] += 1
        return outcome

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
    Monte Carlo; a test holds the two equal bit for bit (why twice: setup.py, by HOT_PATH).

    The state is augmented with a barometer's offset ``c`` (seed eqs. 13-15,
    :class:`~navkf.estimator.config.BaroConfig`) once a barometer is heard:
    until then ``C`` stays :data:`NO_CROSS` and the arithmetic is exactly the
    three-state filter's. Aids: GNSS ``H = [1 0 0 0]``, barometer ``[1 0 0 1]``,
    GNSS velocity ``[0 1 0 0]``.
    """

    def __init__(
        self, model: ErrorStateModel, position_m: float, velocity_mps: float, tau_c_s: float
    ) -> None:
        self.cache = DiscreteModelCache(model)
        self.position_m = position_m
        self.velocity_mps = velocity_mps
        self.accel_bias_mps2 = 0.0
        self.baro_offset_m = 0.0
        self.baro_mean_m = 0.0
        """The offset's datum: the Gauss-Markov part wanders about it (set by the first fix)."""
        self.P: Flat = covariance.flat(model.P0())
        self.C: Cross = NO_CROSS
        self.baro = False
        """True once the offset state exists (the first barometer fix)."""
        self.baro_var_m2 = 0.0  # stationary variance of the offset
        self._tau_c_s = tau_c_s
        self._dt_s = -1.0
        self._phi: Flat = (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)
        self._q: Flat = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._phi_c = 1.0
        self._q_c = 0.0

    def propagate(self, accel_mps2: float, dt_s: float, accel_var: float = 0.0) -> None:
        """One step; ``accel_var``: the variance of an error of ``accel_mps2`` held over the
        step (:func:`~navkf.estimator.covariance.add_accel_error`)."""
        if dt_s != self._dt_s:
            if not (dt_s > 0.0 and dt_s < 1.0e9):
                raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
            self._phi, self._q = self.cache.get(dt_s)
            self._phi_c, self._q_c = self.offset_discrete(dt_s)
            self._dt_s = dt_s
        accel = accel_mps2 - self.accel_bias_mps2
        v = self.velocity_mps
        self.position_m = self.position_m + (v + 0.5 * accel * dt_s) * dt_s
        self.velocity_mps = v + accel * dt_s
        self.accel_bias_mps2 = self._phi[5] * self.accel_bias_mps2
        if self.baro:
            mean = self.baro_mean_m
            self.baro_offset_m = mean + self._phi_c * (self.baro_offset_m - mean)
            self.C = covariance.predict_cross(self.P, self.C, self._phi, self._phi_c, self._q_c)
        P = covariance.predict(self.P, self._phi, self._q)
        if accel_var > 0.0:
            P = covariance.add_accel_error(P, dt_s, accel_var)
        self.P = P

    def offset_discrete(self, dt_s: float) -> tuple[float, float]:
        """``(Φ_c, Q_c)`` of the barometer's offset over ``dt_s`` (exact Gauss-Markov)."""
        phi_c = math.exp(-dt_s / self._tau_c_s)
        return phi_c, self.baro_var_m2 * (1.0 - phi_c * phi_c)

    def start_baro(self, offset_m: float, var_m2: float, stationary_var_m2: float) -> None:
        """The offset state from a first barometer fix: ``c = z - p̂`` (so ``δc = -δp - v``)."""
        p00, p01, p02, _, _, _ = self.P
        self.baro = True
        self.baro_offset_m = self.baro_mean_m = offset_m
        self.baro_var_m2 = stationary_var_m2
        self._dt_s = -1.0  # recompute the offset's Φ and Q_d
        self.C = (-p00, -p01, -p02, p00 + var_m2)

    def innovation_var(self, kind: int, var: float) -> float:
        """``H P Hᵀ + R`` of an aid of ``kind``."""
        P = self.P
        if kind == GPS:
            return P[0] + var
        if kind == GPS_VELOCITY:
            return P[3] + var
        C = self.C
        return P[0] + 2.0 * C[0] + C[3] + var

    def residual(self, kind: int, z: float) -> float:
        if kind == GPS:
            return z - self.position_m
        if kind == GPS_VELOCITY:
            return z - self.velocity_mps
        return z - (self.position_m + self.baro_offset_m)

    def correct(self, position_m: float, std_m: float) -> None:
        """A GNSS position (``H = [1 0 0 0]``)."""
        residual = position_m - self.position_m
        var = std_m * std_m
        P0 = self.P
        self.P, k0, k1, k2, S = covariance.update(P0, var)
        if self.baro:
            self.C, k3 = covariance.update_cross(P0, self.C, var, S)
            self.baro_offset_m = self.baro_offset_m + k3 * residual
        self.position_m = self.position_m + k0 * residual
        self.velocity_mps = self.velocity_mps + k1 * residual
        self.accel_bias_mps2 = self.accel_bias_mps2 + k2 * residual

    def apply(self, kind: int, z: float, std: float) -> None:
        """Fuse an aid of any kind (or, ``_BARO_START``, start the offset state from it)."""
        if kind == GPS:
            self.correct(z, std)
            return
        if kind == _BARO_START:
            self.start_baro(z - self.position_m, std * std, self.baro_var_m2)
            return
        residual = self.residual(kind, z)
        if kind == GPS_VELOCITY:
            h0, h1, h3 = 0.0, 1.0, 0.0
        else:
            h0, h1, h3 = 1.0, 0.0, 1.0
        self.P, self.C, k0, k1, k2, k3, _ = covariance.update_general(
            self.P, self.C, h0, h1, h3, std * std
        )
        self.position_m = self.position_m + k0 * residual
        self.velocity_mps = self.velocity_mps + k1 * residual
        self.accel_bias_mps2 = self.accel_bias_mps2 + k2 * residual
        if self.baro:
            self.baro_offset_m = self.baro_offset_m + k3 * residual

    def save(self, step: _Step) -> None:
        step.position_m = self.position_m
        step.velocity_mps = self.velocity_mps
        step.accel_bias_mps2 = self.accel_bias_mps2
        step.baro_offset_m = self.baro_offset_m
        step.baro_mean_m = self.baro_mean_m
        step.P = self.P
        step.C = self.C
        step.baro = self.baro

    def load(self, step: _Step) -> None:
        self.position_m = step.position_m
        self.velocity_mps = step.velocity_mps
        self.accel_bias_mps2 = step.accel_bias_mps2
        self.baro_offset_m = step.baro_offset_m
        self.baro_mean_m = step.baro_mean_m
        self.P = step.P
        self.C = step.C
        if step.baro != self.baro:
            self.baro = step.baro
            self._dt_s = -1.0


class _Step:
    """One filter step of the history (a reused ring slot): its end, its input, the
    state after its propagation and before its aids, and those aids."""

    def __init__(self) -> None:
        self.stamp_ns = 0
        self.accel_mps2 = 0.0
        self.dt_s = 0.0
        self.accel_var = 0.0
        self.position_m = 0.0
        self.velocity_mps = 0.0
        self.accel_bias_mps2 = 0.0
        self.baro_offset_m = 0.0
        self.baro_mean_m = 0.0
        self.P: Flat = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.C: Cross = NO_CROSS
        self.baro = False
        self.aids: list[tuple[int, float, float]] | None = None
        """Aids fused at the end of this step, ``(kind, value, std)``, re-applied on re-runs."""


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
        self._pending: list[tuple[int, int, float, float]] = []  # (stamp, kind, value, std)
        aids = cfg.aids
        kinds = (aids.gps, aids.baro, aids.gps_velocity)
        self._delay_ns = [_ns(a.delay_s) for a in kinds]
        self._std_scale = [a.std_scale for a in kinds]
        # the σ check of each kind: running means of ν², H P Hᵀ and R over its window
        self._adapt_n = [float(a.adapt_window) for a in kinds]
        self._seen = [0.0, 0.0, 0.0]
        self._nu2 = [0.0, 0.0, 0.0]
        self._hph = [0.0, 0.0, 0.0]
        self._r = [0.0, 0.0, 0.0]
        self.r_scale = [1.0, 1.0, 1.0]
        """Per kind: the σ factor the innovations have shown (1 until they show otherwise)."""
        self._baro_var = aids.baro.offset_std_m * aids.baro.offset_std_m
        self._streaks = [0, 0, 0]  # consecutive gate rejections per kind
        self._streak_start = (0, 0.0)  # (stamp, residual) of the first rejection of a streak
        self._last_accepted_ns = [_NEVER, _NEVER, _NEVER]
        self.baro_datum = False
        """True while the position's datum is the barometer's (no GNSS fix yet)."""
        self._zv_std = cfg.zero_velocity.std_mps
        self._zv_var = self._zv_std * self._zv_std
        self._resting = False
        self.step_zero_velocity = False
        """True when the last filter step ended with a zero-velocity update."""
        self.initialized = False
        """True once the position is known (first aid, or ``initial_position_m``)."""
        self.last_nis: float | None = None
        self.last_innovation = (-1, 0.0, 0.0)
        """``(kind, ν, S)`` of the last aid fused as a Kalman update (what ``navkf tune``'s
        likelihood sums); the kind is ``-1`` before the first."""
        self.innovation_log: list[tuple[int, float, float]] | None = None
        """Set to a list to have every ``(kind, ν, S)`` appended (several aids may be fused
        by one sample: released from the buffer); None (default): not kept."""
        self._last_reset_ns = _NEVER
        self._last_reject_ns = _NEVER
        self._health = Health.INVALID  # status of the last estimate
        self._ok_lo = 0  # stamps in [_ok_lo, _ok_hi) are known to be OK (fast path)
        self._ok_hi = 0
        self.kf = self._new_filter(cfg.initial_position_m)

    # -- public API -------------------------------------------------------------------

    def on_position(
        self, stamp_ns: int, position_m: float, std_m: float, kind: int = GPS
    ) -> AidOutcome:
        """Process one position aid (``std_m``: its 1-σ [m]; ``kind``: GPS or BARO)."""
        return self.on_aid(stamp_ns, position_m, std_m, kind)

    def on_velocity(self, stamp_ns: int, velocity_mps: float, std_mps: float) -> AidOutcome:
        """Process one velocity aid (a GNSS Doppler velocity; ``std_mps``: its 1-σ [m/s])."""
        return self.on_aid(stamp_ns, velocity_mps, std_mps, GPS_VELOCITY)

    def on_aid(self, stamp_ns: int, value: float, std: float, kind: int) -> AidOutcome:
        """Process one aid of ``kind`` (:data:`AID_CODES`); returns its outcome.

        The kind's ``delay_s`` moves the aid back to the instant it describes and its
        ``std_scale`` multiplies its σ, before anything else looks at it.
        """
        if not self.check_aid(stamp_ns, value, std, kind):
            return AidOutcome.REJECTED_INVALID
        stamp_ns -= self._delay_ns[kind]
        std *= self._std_scale[kind] * self.r_scale[kind]
        counts = self._counts
        now = self.stamp_ns
        if now is None or stamp_ns > now:
            if now is not None and stamp_ns - now > self._max_lead_ns:
                why = f"{_num((stamp_ns - now) / 1e9, 's')} ahead of the filter"
            elif len(self._pending) >= self.config.max_pending_aids:
                why = f"{len(self._pending)} aids already waiting for the accelerometer"
            else:
                self._pending.append((stamp_ns, kind, value, std))
                self._pending.sort()
                counts["aid_buffered"] += 1
                return AidOutcome.BUFFERED
            counts["aid_rejected_early"] += 1
            self._event(stamp_ns, f"{AID_KINDS[kind]} aid rejected: {why}")
            return self._tally(kind, AidOutcome.REJECTED_EARLY)
        return self._tally(kind, self._fuse(stamp_ns, kind, value, std))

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
        """``(position_m, velocity_mps, accel_bias_mps2, P)`` now, ``P`` the flat upper
        triangle of ``[δp, δv, b]`` (the barometer's offset: :attr:`baro_state`)."""
        kf = self.kf
        return (kf.position_m, kf.velocity_mps, kf.accel_bias_mps2, kf.P)

    @property
    def baro_state(self) -> tuple[float, float] | None:
        """``(offset_m, offset_std_m)`` of the barometer, None before its first fix."""
        kf = self.kf
        return (kf.baro_offset_m, math.sqrt(kf.C[3])) if kf.baro else None

    # -- accelerometer path -------------------------------------------------------------

    def _new_filter(self, position_m: float | None) -> _Filter:
        return _Filter(
            self.config.model,
            0.0 if position_m is None else float(position_m),
            float(self.config.initial_velocity_mps),
            self.config.aids.baro.offset_tau_s,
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
        step.accel_var = self.step_accel_var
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
        self.kf.propagate(accel_mps2, dt_s, self.step_accel_var)
        entry = self._push(stamp_ns, accel_mps2, dt_s)
        self.stamp_ns = stamp_ns
        if self._pending:
            self._release()
        self.step_zero_velocity = False
        if self._rest_due:
            self._rest_due = False
            self._zero_velocity(stamp_ns, entry)
        elif self._resting and not self.at_rest:
            self._resting = False
            self._event(stamp_ns, "moving: zero-velocity updates stopped")
        return self._emit()

    def _zero_velocity(self, stamp_ns: int, entry: _Step) -> None:
        """At rest: fuse a velocity of 0 now (recorded with the step, so re-runs keep it)."""
        kf = self.kf
        var = self._zv_var
        S = kf.P[3] + var
        nis = kf.velocity_mps * kf.velocity_mps / S
        if nis > 9.0:  # beyond 3σ: the filter knows it moves
            self._counts["zero_velocity_skipped"] += 1
            return
        kf.apply(GPS_VELOCITY, 0.0, self._zv_std)
        self._record(entry, GPS_VELOCITY, 0.0, self._zv_std)
        self.step_zero_velocity = True
        counts = self._counts
        if counts["zero_velocity_updates"] == 0 or not self._resting:
            self._event(stamp_ns, "at rest: zero-velocity updates")
        self._resting = True
        counts["zero_velocity_updates"] += 1

    def _start(self, stamp_ns: int) -> None:
        """First sample: time origin; position from the configuration or the first aid."""
        self.stamp_ns = self.last_accel_ns = stamp_ns
        self.resampler.start(stamp_ns)
        self._size = 0
        self.step_accel_var = 0.0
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
        self.baro_datum = False
        self.last_aid_ns = None
        self._streaks = [0, 0, 0]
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
            stamp, kind, value, std = pending.pop(0)
            self.released.append(self._tally(kind, self._fuse(stamp, kind, value, std)))

    def _fuse(self, stamp_ns: int, kind: int, value: float, std: float) -> AidOutcome:
        """Fuse an aid at its own time ``stamp_ns`` ≤ filter time."""
        counts = self._counts
        now: int = self.stamp_ns  # type: ignore[assignment]
        name = AID_KINDS[kind]
        if now - stamp_ns > self._max_delay_ns or stamp_ns < self._at(0).stamp_ns:
            counts["aid_rejected_late"] += 1
            self._event(stamp_ns, f"{name} aid rejected: {_num((now - stamp_ns) / 1e9, 's')} late")
            return AidOutcome.REJECTED_LATE
        last = self._size - 1
        j = self._go_back(stamp_ns)
        entry = self._at(j)
        kf = self.kf
        value = self._moved_to(j, stamp_ns, kind, value)
        if kind != GPS_VELOCITY:
            started = self._start_position(j, last, entry, stamp_ns, kind, value, std)
            if started is not None:
                return started
        var = std * std
        residual = kf.residual(kind, value)
        nis = residual * residual / kf.innovation_var(kind, var)
        if nis > self._gate:
            self._streaks[kind] += 1
            streak = self._streaks[kind]
            if streak == 1:
                self._streak_start = (stamp_ns, residual)
            self._last_reject_ns = stamp_ns
            self._ok_hi = 0
            last_ok = self._last_accepted_ns[kind]
            age_ns = stamp_ns - (stamp_ns if last_ok == _NEVER else last_ok)
            if streak >= self.config.reset_after_rejections:
                why = f"{streak} consecutive gate rejections"
            elif age_ns >= self._reset_after_ns:
                why = f"no accepted {name} aid for {_num(age_ns / 1e9, 's')}"
            else:
                if j < last:
                    kf.load(self._present)
                counts["aid_rejected_gate"] += 1
                self._event(stamp_ns, f"{name} aid rejected: NIS {nis:.4g} > gate {self._gate:g}")
                return AidOutcome.REJECTED_GATE
            counts["aid_reset"] += 1
            self._last_reset_ns = stamp_ns
            self._ok_hi = 0
            # the velocity error the streak implies: how fast its residuals grew (0 for an
            # outlier after a silence: no streak; a jump of the aid: residuals constant)
            t0, r0 = self._streak_start
            drift = abs(residual - r0) / ((stamp_ns - t0) / 1e9) if stamp_ns > t0 else 0.0
            self._reset_to(j, stamp_ns, kind, value, std, drift, why, nis)
            return AidOutcome.RESET
        if self._adapt_n[kind] > 0.0:
            self._adapt(stamp_ns, kind, residual * residual, kf.innovation_var(kind, 0.0), var)
        self.last_innovation = (kind, residual, kf.innovation_var(kind, var))
        if self.innovation_log is not None:
            self.innovation_log.append(self.last_innovation)
        kf.apply(kind, value, std)
        self._streaks[kind] = 0
        self.last_nis = nis
        self._nis.append(nis)
        if stamp_ns > self._last_accepted_ns[kind]:
            self._last_accepted_ns[kind] = stamp_ns
        if kind != GPS_VELOCITY and (self.last_aid_ns is None or stamp_ns > self.last_aid_ns):
            self.last_aid_ns = stamp_ns
        counts["aid_accepted"] += 1
        self._record(entry, kind, value, std)
        if j < last:
            self._rerun(j + 1)
        return AidOutcome.ACCEPTED

    def _go_back(self, stamp_ns: int) -> int:
        """The history entry of ``stamp_ns`` (≥ the oldest); the filter set to its state
        after its aids when it is not the present one (saved in ``_present``)."""
        last = self._size - 1
        j = last
        while self._at(j).stamp_ns > stamp_ns:
            j -= 1
        if j < last:  # slots hold the state before their aids
            kf = self.kf
            entry = self._at(j)
            kf.save(self._present)
            kf.load(entry)
            for k, z, s in entry.aids or ():
                kf.apply(k, z, s)
        return j

    def _moved_to(self, j: int, stamp_ns: int, kind: int, value: float) -> float:
        """An aid of ``stamp_ns`` moved back to the end of history entry ``j``, along the
        INS motion (the filter at that entry)."""
        entry = self._at(j)
        tau_s = (stamp_ns - entry.stamp_ns) / 1e9
        if not tau_s:
            return value
        kf = self.kf
        accel = self._at(j + 1).accel_mps2 - kf.accel_bias_mps2
        if kind == GPS_VELOCITY:
            return value - accel * tau_s
        return value - (kf.velocity_mps * tau_s + 0.5 * accel * tau_s * tau_s)

    def score_aid(
        self, stamp_ns: int, value: float, std: float, kind: int
    ) -> tuple[float, float] | None:
        """``(ν, S)`` of an aid against the filter at the instant it describes, not fused
        (a held-out fix scored): the delay, σ scale and look-back of :meth:`on_aid`, the
        state left as it was. None before the filter has a position (a barometer: its
        offset) or outside its history; ahead of the accelerometer, moved back along the
        velocity."""
        now = self.stamp_ns
        kf = self.kf
        if now is None or not self.initialized or (kind == BARO and not kf.baro):
            return None
        stamp_ns -= self._delay_ns[kind]
        std *= self._std_scale[kind] * self.r_scale[kind]
        var = std * std
        if stamp_ns > now:
            if kind != GPS_VELOCITY:
                value -= kf.velocity_mps * ((stamp_ns - now) / 1e9)
            return kf.residual(kind, value), kf.innovation_var(kind, var)
        if now - stamp_ns > self._max_delay_ns or stamp_ns < self._at(0).stamp_ns:
            return None
        j = self._go_back(stamp_ns)
        value = self._moved_to(j, stamp_ns, kind, value)
        scored = (kf.residual(kind, value), kf.innovation_var(kind, var))
        if j < self._size - 1:
            kf.load(self._present)
        return scored

    def _adapt(self, stamp_ns: int, kind: int, nu2: float, hph: float, var: float) -> None:
        """Check the σ of ``kind`` against its innovations; re-estimate it if they disagree.

        ``E[ν²] = H P Hᵀ + R`` when ``R`` is right, so ``R̂ = mean ν² - mean H P Hᵀ``. Only
        innovations of a settled filter count (``H P Hᵀ ≤ R``: the start-up transient would
        make ``R̂`` near 0), and ``R̂`` replaces ``R`` only when ``R̂/R`` is off by more than 3σ
        of its own spread, ``3 √(2/n) (1 + H P Hᵀ/R)``: a right σ stays exactly as it is.
        """
        if hph > var:
            return
        window = self._adapt_n[kind]
        scale2 = self.r_scale[kind] * self.r_scale[kind]
        seen = self._seen[kind] = self._seen[kind] + 1.0
        n = min(seen, window)
        self._nu2[kind] += (nu2 - self._nu2[kind]) / n
        self._hph[kind] += (hph - self._hph[kind]) / n
        self._r[kind] += (var / scale2 - self._r[kind]) / n  # R before this check's factor
        if seen < 0.5 * window:
            return
        r_hat = self._nu2[kind] - self._hph[kind]
        r = self._r[kind]
        want2 = min(max(r_hat / r, 1e-4), 1e4)
        spread = math.sqrt(2.0 / n) * (1.0 + self._hph[kind] / (r * scale2))
        if abs(want2 / scale2 - 1.0) <= 3.0 * spread:
            return
        self.r_scale[kind] = math.sqrt(want2)
        self._event(
            stamp_ns,
            f"{AID_KINDS[kind]} aid σ × {math.sqrt(want2):.3g}: the last {n:.0f} innovations "
            f"show it (σ {math.sqrt(r * want2):.3g} for {math.sqrt(r):.3g} claimed)",
        )

    @staticmethod
    def _record(entry: _Step, kind: int, value: float, std: float) -> None:
        if entry.aids is None:
            entry.aids = [(kind, value, std)]
        else:
            entry.aids.append((kind, value, std))

    def _start_position(
        self, j: int, last: int, entry: _Step, stamp_ns: int, kind: int, value: float, std: float
    ) -> AidOutcome | None:
        """The first position of a kind: the position, the barometer's offset, or the datum.

        * no position yet: the aid sets it (a barometer: its reading is the datum, offset 0,
          until a GNSS fix moves the datum to GNSS);
        * a barometer's first fix with a position: the offset state starts at ``z - p̂``;
        * the first GNSS fix on a barometer datum: the position moves to GNSS, the offset
          takes the difference (the barometer's prediction unchanged).
        Returns the outcome, or None when the aid is to be fused as usual.
        """
        kf = self.kf
        counts = self._counts
        if not self.initialized:
            self.initialized = True
            counts["aid_initialized"] += 1
            if counts["reinitialisations"] or counts["filter_failures"]:  # degraded as on a reset
                self._last_reset_ns = stamp_ns
                self._ok_hi = 0
            self._event(
                stamp_ns,
                f"position initialized to {_num(value, 'm')} from a {AID_KINDS[kind]} aid",
            )
            if kind == BARO:
                self.baro_datum = True
            self._reset_to(j, stamp_ns, GPS, value, std, 0.0, "", 0.0)
            if kind == BARO:  # the barometer is the datum: offset 0, known exactly
                kf.start_baro(0.0, 0.0, self._baro_var)
                kf.C = (0.0, 0.0, 0.0, 0.0)
                kf.save(self._at(0))
            self._last_accepted_ns[kind] = stamp_ns
            return AidOutcome.INITIALIZED
        if kind == BARO and not kf.baro:
            kf.start_baro(value - kf.position_m, std * std, self._baro_var)
            self._record(entry, _BARO_START, value, std)
            self._event(
                stamp_ns, f"barometer offset {_num(kf.baro_offset_m, 'm')} from its first fix"
            )
            self._last_accepted_ns[kind] = stamp_ns
            if j < last:
                self._rerun(j + 1)
            return AidOutcome.INITIALIZED
        if kind == GPS and self.baro_datum:
            self.baro_datum = False
            shift = value - kf.position_m
            offset = kf.baro_offset_m - shift
            p00 = kf.P[0]
            c33 = kf.C[3]
            counts["aid_initialized"] += 1
            self._event(
                stamp_ns,
                f"position moved to the GNSS datum by {_num(shift, 'm')} "
                f"(barometer offset {_num(offset, 'm')})",
            )
            self._reset_to(j, stamp_ns, GPS, value, std, 0.0, "", 0.0)
            kf.baro_mean_m = kf.baro_mean_m - shift
            kf.baro_offset_m = offset
            kf.C = (0.0, 0.0, 0.0, c33 + p00 + std * std)
            kf.save(self._at(0))
            self._rerun(1)
            self._last_accepted_ns[kind] = stamp_ns
            return AidOutcome.INITIALIZED
        return None

    def _reset_to(
        self,
        j: int,
        stamp_ns: int,
        kind: int,
        value: float,
        std: float,
        drift_mps: float,
        why: str,
        nis: float,
    ) -> None:
        """Set the state at history entry ``j`` to the aid of ``stamp_ns``; drop older ones.

        ``why`` non-empty: a reset after gate rejections (an event says so). A position
        reset keeps the velocity but raises its σ to at least ``reset_velocity_std_mps`` and
        to ``drift_mps``, the velocity error the rejected aids' growing residuals imply: a
        velocity that diverged must not stay with a confident σ.
        """
        kf = self.kf
        p00, p01, p02, p11, p12, p22 = kf.P
        p03, p13, p23, p33 = kf.C
        var = std * std
        name = AID_KINDS[kind]
        if kind == GPS:
            if why:
                floor = self.config.reset_velocity_std_mps
                p11 = max(p11, floor * floor, drift_mps * drift_mps)
            kf.position_m = value
            kf.P = (var, 0.0, 0.0, p11, p12, p22)
            kf.C = (0.0, p13, p23, p33)
            if self.last_aid_ns is None or stamp_ns > self.last_aid_ns:
                self.last_aid_ns = stamp_ns
            text = f"reset position to {name} aid {_num(value, 'm')}"
        elif kind == GPS_VELOCITY:
            kf.velocity_mps = value
            kf.P = (p00, 0.0, p02, var, 0.0, p22)
            kf.C = (p03, 0.0, p23, p33)
            text = f"reset velocity to {name} aid {_num(value, 'm/s')}"
        else:
            kf.baro_offset_m = kf.baro_mean_m = value - kf.position_m
            kf.C = (-p00, -p01, -p02, p00 + var)
            if self.last_aid_ns is None or stamp_ns > self.last_aid_ns:
                self.last_aid_ns = stamp_ns
            text = f"reset barometer offset to {_num(kf.baro_offset_m, 'm')}"
        if why:
            self._event(stamp_ns, f"{text}: {why}, NIS {nis:.4g}")
        self._streaks[kind] = 0
        self._last_accepted_ns[kind] = stamp_ns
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
            kf.propagate(entry.accel_mps2, entry.dt_s, entry.accel_var)
            kf.save(entry)
            for k, z, s in entry.aids or ():
                kf.apply(k, z, s)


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

    def on_position(
        self, stamp_ns: int, position_m: float, std_m: float, kind: int = GPS
    ) -> AidOutcome:
        """Every position kind is fused as the seed's position aid (no barometer offset)."""
        if not self.check_aid(stamp_ns, position_m, std_m, kind):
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
        return self._tally(kind, AidOutcome.ACCEPTED)

    def on_velocity(self, stamp_ns: int, velocity_mps: float, std_mps: float) -> AidOutcome:
        """The seed's approaches take no velocity aid: ignored (counted)."""
        if not self.check_aid(stamp_ns, velocity_mps, std_mps, GPS_VELOCITY):
            return AidOutcome.REJECTED_INVALID
        self._counts["aid_ignored"] += 1
        return AidOutcome.IGNORED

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
