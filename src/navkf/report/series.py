"""A log's samples as NumPy time series, ready to plot or score.

:class:`LogSeries` is built from one pass over ``(log_time_ns, sample)``
records in processing order. Times are seconds of sensor time since the
first input (``t_s``). Innovations are taken the way the filter saw them: for
each position aid, ``z = aid - p̂⁻`` where ``p̂⁻`` is the last estimate
emitted *before* that aid was processed, and ``S = σ_p̂⁻² + σ_aid²`` when
the estimate carries a finite position σ (NaN otherwise).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from navkf.core.samples import AccelSample, Estimate, PositionFix, Sample, Status, Truth
from navkf.report.outcomes import FUSED

__all__ = ["SMOOTHED_NAME", "EstimateSeries", "InnovationSeries", "LogSeries", "TruthSeries"]

SMOOTHED_NAME = "smoothed"
"""Name of the ``/navkf/smoothed`` series in figures and the RMS table."""

Array = NDArray[np.float64]


def _arr(values: list[float]) -> Array:
    return np.asarray(values, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class EstimateSeries:
    """Estimates of one approach; every array has shape (N,)."""

    approach: str
    stamp_ns: NDArray[np.int64]
    seq: NDArray[np.int64]
    position_m: Array
    velocity_mps: Array
    accel_bias_mps2: Array
    position_std_m: Array
    velocity_std_mps: Array
    accel_bias_std_mps2: Array
    status: list[str]

    @classmethod
    def from_estimates(
        cls, estimates: list[Estimate], approach: str | None = None
    ) -> EstimateSeries:
        name = approach or (estimates[0].approach if estimates else "closed_loop")
        return cls(
            name,
            np.asarray([e.stamp_ns for e in estimates], dtype=np.int64),
            np.asarray([e.seq for e in estimates], dtype=np.int64),
            _arr([e.position_m for e in estimates]),
            _arr([e.velocity_mps for e in estimates]),
            _arr([e.accel_bias_mps2 for e in estimates]),
            _arr([e.position_std_m for e in estimates]),
            _arr([e.velocity_std_mps for e in estimates]),
            _arr([e.accel_bias_std_mps2 for e in estimates]),
            [e.status for e in estimates],
        )

    def __len__(self) -> int:
        return int(self.stamp_ns.size)

    @property
    def has_std(self) -> bool:
        """Whether the approach estimates its uncertainty (the KFs do): any σ of any state.

        A KF that never saw an aid has no position σ yet but has velocity and
        bias σ: it still has a covariance (the titles and panels must agree).
        """
        return any(
            bool(np.isfinite(std).any())
            for std in (self.position_std_m, self.velocity_std_mps, self.accel_bias_std_mps2)
        )


@dataclass(frozen=True, slots=True)
class TruthSeries:
    """Simulator ground truth; arrays of shape (N,)."""

    stamp_ns: NDArray[np.int64]
    position_m: Array
    velocity_mps: Array
    accel_bias_mps2: Array

    def at(self, stamp_ns: NDArray[np.int64]) -> tuple[Array, Array, Array]:
        """Truth at the given stamps: exact where stamps coincide, linear in between."""
        if self.stamp_ns.size == 0:
            nan = np.full(stamp_ns.shape, np.nan)
            return nan, nan.copy(), nan.copy()
        t = self.stamp_ns.astype(np.float64)
        q = stamp_ns.astype(np.float64)
        inside = (q >= t[0]) & (q <= t[-1])
        out = []
        for values in (self.position_m, self.velocity_mps, self.accel_bias_mps2):
            v = np.interp(q, t, values)
            v[~inside] = np.nan  # never extrapolate truth
            out.append(v)
        return out[0], out[1], out[2]


@dataclass(frozen=True, slots=True)
class InnovationSeries:
    """One row per aid that had an estimate before it; arrays of shape (K,)."""

    stamp_ns: NDArray[np.int64]
    innovation_m: Array  # aid - predicted position
    innovation_std_m: Array  # √S; NaN when the estimate has no σ
    aid_std_m: Array
    aid_index: NDArray[np.int64]  # row of the aid in LogSeries.aid_* (and aid_outcome)

    @property
    def nis(self) -> Array:
        """Normalized innovation squared z²/S (NaN without S)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.square(self.innovation_m / self.innovation_std_m)


@dataclass(frozen=True, slots=True)
class LogSeries:
    """Everything a report plots, from one log (``estimates`` may be replayed)."""

    t0_ns: int
    accel_stamp_ns: NDArray[np.int64]
    accel_mps2: Array
    aid_stamp_ns: NDArray[np.int64]
    aid_position_m: Array
    aid_std_m: Array
    estimates: EstimateSeries
    innovations: InnovationSeries
    truth: TruthSeries | None
    statuses: list[Status]
    aid_outcome: tuple[str, ...] = ()
    """Final outcome of each aid (:func:`navkf.report.outcomes.aid_outcomes`); () if unknown."""
    smoothed: EstimateSeries | None = None
    """``/navkf/smoothed`` (``navkf replay --smooth``), when the log holds it."""

    def innovation_fused(self) -> NDArray[np.bool_]:
        """Per innovation: the filter fused that aid (unknown outcomes: every finite NIS)."""
        inn = self.innovations
        finite = np.isfinite(inn.nis)
        if not self.aid_outcome:
            return finite
        fused = np.asarray([self.aid_outcome[i] in FUSED for i in inn.aid_index], dtype=bool)
        return np.asarray(finite & fused, dtype=bool)

    def t_s(self, stamp_ns: NDArray[np.int64] | int) -> Array:
        """Seconds since the first input."""
        return (np.asarray(stamp_ns, dtype=np.int64) - self.t0_ns).astype(np.float64) * 1e-9

    @property
    def duration_s(self) -> float:
        stamps = [s for s in (self.accel_stamp_ns, self.aid_stamp_ns) if s.size]
        if not stamps:
            return 0.0
        return float(max(int(s.max()) for s in stamps) - self.t0_ns) * 1e-9

    @classmethod
    def from_records(cls, records: Iterable[tuple[int, Sample]]) -> LogSeries:
        """One pass over ``(log_time_ns, sample)`` in processing order."""
        accel_t: list[int] = []
        accel_v: list[float] = []
        aid_t: list[int] = []
        aid_p: list[float] = []
        aid_s: list[float] = []
        estimates: list[Estimate] = []
        truth: list[Truth] = []
        statuses: list[Status] = []
        inn_t: list[int] = []
        inn_z: list[float] = []
        inn_sd: list[float] = []
        inn_aid_sd: list[float] = []
        inn_index: list[int] = []
        last: Estimate | None = None
        for _, sample in records:
            if isinstance(sample, AccelSample):
                accel_t.append(sample.stamp_ns)
                accel_v.append(sample.accel_mps2)
            elif isinstance(sample, PositionFix):
                aid_t.append(sample.stamp_ns)
                aid_p.append(sample.position_m)
                aid_s.append(sample.std_m)
                if last is not None and math.isfinite(sample.position_m):
                    inn_t.append(sample.stamp_ns)
                    inn_z.append(sample.position_m - last.position_m)
                    inn_aid_sd.append(sample.std_m)
                    inn_sd.append(math.hypot(last.position_std_m, sample.std_m))
                    inn_index.append(len(aid_t) - 1)
            elif isinstance(sample, Estimate):
                estimates.append(sample)
                last = sample
            elif isinstance(sample, Truth):
                truth.append(sample)
            elif isinstance(sample, Status):
                statuses.append(sample)
        firsts = [s[0] for s in (accel_t, aid_t) if s]
        if not firsts:
            firsts = [s[0].stamp_ns for s in (estimates, truth) if s]
        t0 = min(firsts) if firsts else 0
        truth_series = None
        if truth:
            truth.sort(key=lambda x: x.stamp_ns)
            truth_series = TruthSeries(
                np.asarray([x.stamp_ns for x in truth], dtype=np.int64),
                _arr([x.position_m for x in truth]),
                _arr([x.velocity_mps for x in truth]),
                _arr([x.accel_bias_mps2 for x in truth]),
            )
        return cls(
            t0,
            np.asarray(accel_t, dtype=np.int64),
            _arr(accel_v),
            np.asarray(aid_t, dtype=np.int64),
            _arr(aid_p),
            _arr(aid_s),
            EstimateSeries.from_estimates(estimates),
            InnovationSeries(
                np.asarray(inn_t, dtype=np.int64),
                _arr(inn_z),
                _arr(inn_sd),
                _arr(inn_aid_sd),
                np.asarray(inn_index, dtype=np.int64),
            ),
            truth_series,
            statuses,
        )
