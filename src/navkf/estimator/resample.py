"""Bring accelerometer samples of any rate to the filter rate, conserving delta-velocity.

Each input sample ``(t_i, ā_i)`` is the mean acceleration over ``(t_{i-1}, t_i]``
(what a delta-velocity IMU reports; see :class:`navkf.core.samples.AccelSample`), so
its delta-velocity is ``ā_i (t_i - t_{i-1})``. The :class:`Resampler` emits
filter steps ``(stamp_ns, ā, dt_ns)`` with ``ā`` the mean acceleration over the
step, in two regimes chosen per input sample by its interval ``Δt_in``:

* **grid** (``Δt_in < 9/8 T``, ``T`` the filter period): steps end on a grid of
  period ``T`` anchored at the last emitted step. An input sample that straddles a
  grid point is split there, assuming its acceleration constant over its own
  interval. Steps are exactly ``T`` long (``k T`` if one input spans several grid
  points), which keeps the filter's ``(Φ, Q_d)`` cache hot even with jittery
  timestamps. Input at exactly the filter rate, aligned with the grid, passes
  through unchanged (bit for bit).
* **pass-through** (``Δt_in ≥ 9/8 T``: a slower sensor, or a gap after a
  dropout): the step ends at the input stamp and spans everything since the last
  step; the filter steps at the sensor's own ``dt``.

At most one step is emitted per input sample (never up-sampling), and the total
delta-velocity is conserved exactly: ``Σ ā_out dt_out = Σ ā_in dt_in`` over any
span that ends on an emitted step. Pure and allocation-free: the step is
returned in attributes, not a new object.
"""

from __future__ import annotations

import math

__all__ = ["Resampler"]


class Resampler:
    """Integrate accelerometer samples into filter steps of ``1/rate_hz`` (see module doc).

    Usage::

        rs = Resampler(100.0)
        rs.start(t0_ns)                      # first sample: time origin only
        if rs.push(t_ns, accel_mps2):        # later samples, strictly increasing stamps
            step(rs.stamp_ns, rs.accel_mps2, rs.dt_ns)

    The caller guarantees finite values and strictly increasing stamps
    (:class:`navkf.estimator.navigator.Navigator` rejects the rest before).
    """

    __slots__ = (
        "_anchor_ns",
        "_dv",
        "_last_ns",
        "accel_mps2",
        "dt_ns",
        "passthrough_ns",
        "period_ns",
        "stamp_ns",
    )

    def __init__(self, rate_hz: object = 100.0) -> None:
        # ``object``: compiled, a ``float`` parameter would coerce True and refuse "100" with
        # a TypeError before this check could name the setting
        if not (
            isinstance(rate_hz, int | float)
            and not isinstance(rate_hz, bool)
            and math.isfinite(rate_hz)
            and rate_hz > 0
        ):
            raise ValueError(f"filter_rate_hz must be finite and > 0, got {rate_hz!r}")
        self.period_ns: int = round(1e9 / rate_hz)
        """Filter period ``T`` [ns]."""
        if self.period_ns < 1:
            raise ValueError(f"filter_rate_hz {rate_hz!r} gives a period below 1 ns")
        self.passthrough_ns: int = self.period_ns + self.period_ns // 8
        """Input intervals of at least 9/8 T [ns] pass through (sensors below ~89 % of the rate)."""
        self._anchor_ns = 0  # end of the last emitted step
        self._last_ns = 0  # stamp of the last input sample
        self._dv = 0.0  # Σ ā·Δt since the anchor [m/s² · ns]
        self.stamp_ns = 0
        """End of the last emitted step [ns]."""
        self.accel_mps2 = 0.0
        """Mean acceleration over the last emitted step [m/s²]."""
        self.dt_ns = 0
        """Length of the last emitted step [ns]."""

    def start(self, stamp_ns: int) -> None:
        """Set the time origin (first sample, re-initialisation); drops any partial step."""
        self._anchor_ns = self._last_ns = self.stamp_ns = stamp_ns
        self._dv = 0.0
        self.dt_ns = 0

    def push(self, stamp_ns: int, accel_mps2: float) -> bool:
        """Add the sample ending at ``stamp_ns``; True when a step is ready in the attributes."""
        last = self._last_ns
        anchor = self._anchor_ns
        dt_in = stamp_ns - last
        self._last_ns = stamp_ns
        if dt_in >= self.passthrough_ns:
            self.stamp_ns = self._anchor_ns = stamp_ns
            if last == anchor:  # nothing accumulated: the sample is the step
                self.accel_mps2 = accel_mps2
                self.dt_ns = dt_in
            else:
                span = stamp_ns - anchor
                self.accel_mps2 = (self._dv + accel_mps2 * dt_in) / span
                self.dt_ns = span
                self._dv = 0.0
            return True
        span = stamp_ns - anchor
        period = self.period_ns
        if span < period:
            self._dv += accel_mps2 * dt_in
            return False
        boundary = stamp_ns - span % period  # last grid point at or before stamp_ns
        if last == anchor and boundary == stamp_ns:
            self.accel_mps2 = accel_mps2  # aligned, nothing accumulated: exact pass-through
        else:
            self.accel_mps2 = (self._dv + accel_mps2 * (boundary - last)) / (boundary - anchor)
        self._dv = accel_mps2 * (stamp_ns - boundary)
        self.dt_ns = boundary - anchor
        self.stamp_ns = self._anchor_ns = boundary
        return True

    @property
    def pending_ns(self) -> int:
        """Input time accumulated but not yet emitted [ns] (0 after an aligned step)."""
        return self._last_ns - self._anchor_ns
