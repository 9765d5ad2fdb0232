"""``navkf replay --smooth``: the RTS smoother over the closed-loop filter of a replay.

:class:`StepRecorder` drives the same :class:`~navkf.core.pipeline.Pipeline` a
replay runs and keeps, per filter step, what the smoother needs: the
prediction ``x⁻, P⁻`` (re-computed with the filter's own mechanization and
covariance arithmetic, :mod:`navkf.estimator.covariance`, so it equals the
filter's state bit for bit; a difference is counted in ``mismatches`` and the
filter's value kept), the state after the aids of that step ``x⁺, P⁺``, and
``Φ`` of the step. The state is the closed-loop filter's *total* state
``[p, v, b]`` (the error state is reset to zero after every aid), so
``x^s - x⁻`` in the smoother is the error state the RTS gain maps back.

Where the filter did something that is no Kalman update — the first
sample, a re-initialisation, the aid that initialised the position, a reset
to an aid, a restart after a numerical failure — a new *segment* starts:
the smoother never runs backwards through it. An aid fused in the past (a
delayed aid: the filter re-ran its history) is taken as an update of the
step at which it arrived; the history it re-ran holds at most
``max_aid_delay_s`` of process noise, which the smoother then spreads back.

:func:`smooth_log` rewrites a replay's output log with every message as it
was plus, right after each ``/navkf/estimate``, the smoothed estimate of the
same step on ``/navkf/smoothed`` (same schema and ``seq``; position NaN
wherever the filter's is, i.e. while ``initializing``). It checks while
copying that the log's estimates are the recorder's, bit for bit.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from navkf.core import wire
from navkf.core.pipeline import Pipeline, PipelineConfig
from navkf.core.samples import AccelSample, Estimate, InputSample
from navkf.core.topics import ESTIMATE_TOPIC, INPUT_TOPICS, SMOOTHED_TOPIC
from navkf.estimator import covariance
from navkf.estimator.approaches import DiscreteModelCache
from navkf.estimator.config import AccelOutcome, AidOutcome
from navkf.estimator.covariance import Cross, Flat
from navkf.estimator.navigator import Navigator
from navkf.estimator.smoother import rts_smooth
from navkf.logs import LogWriter
from navkf.logs.source import LogSource
from navkf.replay.engine import ReplayError
from navkf.replay.filter_setup import REPLAY_METADATA, FilterSetup, resolve_filter
from navkf.replay.replayer import Replayer, replay_records

__all__ = [
    "SMOOTH_METADATA",
    "SmoothSummary",
    "Smoothed",
    "StepRecorder",
    "smooth_log",
]

SMOOTH_METADATA = "navkf.smooth"
"""Metadata record of a log with /navkf/smoothed: method, steps, segments."""

Array = NDArray[np.float64]

_SEGMENT_STARTS = (AidOutcome.INITIALIZED, AidOutcome.RESET)
_UPPER3 = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])  # flat upper triangle → full symmetric
# navkf.estimator.covariance's (P00 P01 P02 P11 P12 P22) then Cross (P03 P13 P23 P33)
_UPPER = np.array([[0, 1, 2, 6], [1, 3, 4, 7], [2, 4, 5, 8], [6, 7, 8, 9]])
_NO_OFFSET: Cross = (0.0, 0.0, 0.0, 1.0)  # before the offset state exists: uncoupled, σ 1


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@dataclass(frozen=True, slots=True)
class Smoothed:
    """Per filter step: stamp, ``seq``, smoothed ``[p, v, b]`` and their σ, shapes (N,)/(N, 3)."""

    stamp_ns: NDArray[np.int64]
    seq: NDArray[np.int64]
    x: Array
    std: Array
    segments: int


class StepRecorder:
    """A closed-loop :class:`Pipeline` whose every step is recorded for the smoother.

    :meth:`feed` is :meth:`Pipeline.feed` (the same estimates); given the
    ``pipeline`` something else feeds (a replay: :func:`_record`), :meth:`record`
    takes each step after its feed. :meth:`smooth` runs
    :func:`~navkf.estimator.smoother.rts_smooth` over each segment.
    Memory: 39 floats per step in flat arrays (≈ 110 MB per hour at 100 Hz).
    """

    def __init__(
        self, config: PipelineConfig | None = None, *, pipeline: Pipeline | None = None
    ) -> None:
        self.pipeline = pipeline if pipeline is not None else Pipeline(config)
        navigator = self.pipeline.navigator
        if navigator is None:
            raise ValueError(
                f"the smoother runs over the closed-loop filter, not {self.pipeline.approach}"
            )
        self._nav: Navigator = navigator
        self._cache = DiscreteModelCache(self.pipeline.config.navigator.model)
        self.stamp_ns = array("q")
        self.seq = array("q")
        self.emitted_position_m = array("d")
        """Position of the estimate each step emitted (NaN while initializing)."""
        self.x_pred = array("d")
        self.P_pred = array("d")
        self.x_filt = array("d")
        self.P_filt = array("d")
        self.phi = array("d")
        self.start = array("b")
        """1 where a segment starts (no Kalman prediction into this step)."""
        self.mismatches = 0
        """Steps whose re-computed prediction differed from the filter's state (0 expected)."""

    def __len__(self) -> int:
        return len(self.seq)

    def feed(self, sample: InputSample) -> Estimate | None:
        estimate = self.pipeline.feed(sample)
        self.record(sample, estimate)
        return estimate

    def record(self, sample: InputSample, estimate: Estimate | None) -> None:
        """Record the step of ``sample``, just fed to :attr:`pipeline` (which gave ``estimate``)."""
        outcome = self.pipeline.last_outcome
        if type(sample) is AccelSample:
            if estimate is not None:
                released = self.pipeline.deferred_outcomes
                if outcome is AccelOutcome.STEP:
                    # aids released by this sample, or a zero-velocity update: x⁺ ≠ x⁻
                    self._step(bool(released) or self._nav.step_zero_velocity)
                else:  # INITIALIZED / REINITIALIZED: a fresh filter
                    self._begin()
                if any(o in _SEGMENT_STARTS for o in released):
                    self._restart_here()
                self.seq.append(estimate.seq)
                self.stamp_ns.append(estimate.stamp_ns)
                self.emitted_position_m.append(estimate.position_m)
        elif len(self.seq):  # an aid: a position or a velocity
            if outcome is AidOutcome.ACCEPTED:
                self._set_filt()
            elif outcome in _SEGMENT_STARTS:
                self._restart_here()

    # -- recording ------------------------------------------------------------------------
    # The state is the four-state filter's [p, v, b, c] (c: the barometer's offset). Before
    # the first barometer fix c does not exist: it is recorded as 0 with a variance of 1,
    # uncoupled (Φ_c = 1), which leaves the other three states' smoothing exactly as it is.
    def _state(self) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
        kf = self._nav.kf
        if kf.baro:
            return (kf.position_m, kf.velocity_mps, kf.accel_bias_mps2, kf.baro_offset_m), (
                *kf.P,
                *kf.C,
            )
        return (kf.position_m, kf.velocity_mps, kf.accel_bias_mps2, 0.0), (*kf.P, *_NO_OFFSET)

    def _begin(self) -> None:
        x, P = self._state()
        self.x_pred.extend(x)
        self.P_pred.extend(P)
        self.x_filt.extend(x)
        self.P_filt.extend(P)
        self.phi.extend((1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0))
        self.start.append(1)

    def _step(self, released: bool) -> None:
        """A prediction from the last step's x⁺, P⁺, as ``_Filter.propagate`` computes it."""
        nav = self._nav
        kf = nav.kf
        rs = nav.resampler
        dt_s = rs.dt_ns / 1e9
        phi, q = self._cache.get(dt_s)
        p, v, b, c = self.x_filt[-4:]
        P_prev = tuple(self.P_filt[-10:])
        P3: Flat = P_prev[:6]  # type: ignore[assignment]
        accel = rs.accel_mps2 - b
        P_pred3 = covariance.predict(P3, phi, q)
        accel_var = nav.step_accel_var  # a decimated accelerometer's unobserved motion, a dropout
        if accel_var > 0.0:
            P_pred3 = covariance.add_accel_error(P_pred3, dt_s, accel_var)
        if kf.baro:
            phi_c, q_c = kf.offset_discrete(dt_s)
            mean = kf.baro_mean_m
            c_pred = mean + phi_c * (c - mean)
            C_prev: Cross = P_prev[6:]  # type: ignore[assignment]
            cross = covariance.predict_cross(P3, C_prev, phi, phi_c, q_c)
        else:
            phi_c, c_pred, cross = 1.0, 0.0, _NO_OFFSET
        x_pred = (p + (v + 0.5 * accel * dt_s) * dt_s, v + accel * dt_s, phi[5] * b, c_pred)
        P_pred = (*P_pred3, *cross)
        x_now, P_now = self._state()
        if not released and (x_now != x_pred or P_now != P_pred):
            self.mismatches += 1
            x_pred, P_pred = x_now, P_now  # type: ignore[assignment]
        self.x_pred.extend(x_pred)
        self.P_pred.extend(P_pred)
        self.x_filt.extend(x_now)
        self.P_filt.extend(P_now)
        self.phi.extend((*phi, phi_c))
        self.start.append(0)

    def _set_filt(self) -> None:
        x, P = self._state()
        self.x_filt[-4:] = array("d", x)
        self.P_filt[-10:] = array("d", P)

    def _restart_here(self) -> None:
        """This step's state is no Kalman update of its prediction: a segment starts."""
        self._set_filt()
        self.x_pred[-4:] = self.x_filt[-4:]
        self.P_pred[-10:] = self.P_filt[-10:]
        self.start[-1] = 1

    # -- smoothing ------------------------------------------------------------------------
    def arrays(self) -> tuple[Array, Array, Array, Array, Array]:
        """``(x⁻, P⁻, x⁺, P⁺, Φ)`` of every step, shapes (N, 4) and (N, 4, 4)."""
        n = len(self)

        def full(flat: array[float]) -> Array:
            return np.frombuffer(flat, dtype=np.float64).reshape(n, 10)[:, _UPPER]

        phi_flat = np.frombuffer(self.phi, dtype=np.float64).reshape(n, 7)
        phi = np.zeros((n, 4, 4))
        phi[:, :3, :3] = phi_flat[:, :6][:, _UPPER3]
        phi[:, 1, 0] = phi[:, 2, 0] = phi[:, 2, 1] = 0.0  # Φ is upper triangular
        phi[:, 3, 3] = phi_flat[:, 6]
        return (
            np.frombuffer(self.x_pred, dtype=np.float64).reshape(n, 4),
            full(self.P_pred),
            np.frombuffer(self.x_filt, dtype=np.float64).reshape(n, 4),
            full(self.P_filt),
            phi,
        )

    def smooth(self) -> Smoothed:
        """The RTS-smoothed states of every recorded step, segment by segment."""
        n = len(self)
        x_pred, P_pred, x_filt, P_filt, phi = self.arrays()
        x_s = np.empty((n, 3))
        std = np.empty((n, 3))
        starts = [int(i) for i in np.flatnonzero(np.frombuffer(self.start, dtype=np.int8))]
        bounds = [*starts, n] if starts and starts[0] == 0 else [0, *starts, n]
        for lo, hi in itertools.pairwise(bounds):
            xs, Ps = rts_smooth(
                x_pred[lo:hi], P_pred[lo:hi], x_filt[lo:hi], P_filt[lo:hi], phi[lo:hi]
            )
            x_s[lo:hi] = xs[:, :3]
            std[lo:hi] = np.sqrt(np.diagonal(Ps, axis1=1, axis2=2))[:, :3]
            del xs, Ps
        return Smoothed(
            np.frombuffer(self.stamp_ns, dtype=np.int64).copy(),
            np.frombuffer(self.seq, dtype=np.int64).copy(),
            x_s,
            std,
            len(bounds) - 1,
        )


@dataclass(slots=True)
class SmoothSummary:
    """What :func:`smooth_log` did."""

    path: Path
    steps: int
    segments: int
    mismatches: int
    wall_s: float

    def describe(self) -> str:
        return (
            f"  smoothed {self.steps} estimates (fixed-interval RTS, {self.segments} "
            f"segment{'s' if self.segments != 1 else ''}) to {SMOOTHED_TOPIC} in "
            f"{self.wall_s:.3f} s"
        )


def _record(log: LogSource, config: PipelineConfig) -> StepRecorder:
    replayer = Replayer(config)
    recorder = StepRecorder(pipeline=replayer.pipeline)
    record = recorder.record
    for _, _, _, sample, estimate, _ in replay_records(
        replayer, log.reader.iter_raw(INPUT_TOPICS), log.decode_failed
    ):
        if sample is not None:
            record(sample, estimate)  # type: ignore[arg-type]
    return recorder


def smooth_log(path: str | os.PathLike[str], setup: FilterSetup | None = None) -> SmoothSummary:
    """Add ``/navkf/smoothed`` to the replay output ``path`` (rewritten in place).

    ``setup`` defaults to the filter the log records (:func:`resolve_filter`).
    :class:`ReplayError` when the log's estimates are not the closed-loop filter's
    re-run (another approach, another configuration, an edited file); the file is
    then left as it was.
    """
    target = Path(path)
    started = time.perf_counter()
    tmp = target.with_name(f".{target.name}.smooth.tmp")
    with LogSource(target) as log:
        setup = setup or resolve_filter(metadata=log.metadata)
        if setup.approach != "closed_loop":
            raise ReplayError(
                f"{target}: --smooth smooths the closed-loop filter, not {setup.approach}"
            )
        recorder = _record(log, setup.pipeline)
        smoothed = recorder.smooth()
        n = len(recorder)
        metadata = {k: dict(v) for k, v in log.metadata.items() if k != "navkf"}
        metadata[SMOOTH_METADATA] = {
            "method": "fixed-interval Rauch-Tung-Striebel over the closed-loop filter",
            "steps": str(n),
            "segments": str(smoothed.segments),
            "filter_origin": metadata.get(REPLAY_METADATA, {}).get("filter_origin", setup.origin),
        }
        x, std = smoothed.x, smoothed.std
        emitted = recorder.emitted_position_m
        seqs = recorder.seq
        i = 0
        try:
            with LogWriter(tmp, metadata=metadata, flush_interval_s=None) as writer:
                for channel in log.reader.channels.values():
                    if channel.topic not in wire.TOPICS:
                        schema = log.reader.schema_of(channel)
                        writer.add_topic(
                            channel.topic,
                            schema.name if schema else "",
                            bytes(schema.data) if schema else b"",
                            schema_encoding=schema.encoding if schema else "",
                            message_encoding=channel.message_encoding,
                        )
                for msg in log.reader.iter_messages():
                    if msg.topic == SMOOTHED_TOPIC:  # smoothed again: the new ones replace them
                        continue
                    writer.write_raw(msg.topic, msg.data, msg.log_time_ns, msg.publish_time_ns)
                    if msg.topic != ESTIMATE_TOPIC:
                        continue
                    est = wire.decode(ESTIMATE_TOPIC, msg.data)
                    assert isinstance(est, Estimate)
                    if i >= n or seqs[i] != est.seq or not _same(emitted[i], est.position_m):
                        raise ReplayError(
                            f"{target}: estimate seq {est.seq} is not the re-run closed-loop "
                            "filter's: the log was not written by this filter configuration"
                        )
                    (p, v, b), (sp, sv, sb) = x[i].tolist(), std[i].tolist()
                    if math.isnan(est.position_m):
                        p = sp = math.nan
                    out = Estimate(
                        est.stamp_ns, est.seq, p, v, b, sp, sv, sb, est.status, est.approach
                    )
                    writer.write_raw(
                        SMOOTHED_TOPIC, wire.encode(out), msg.log_time_ns, est.stamp_ns
                    )
                    i += 1
            if i != n:
                raise ReplayError(f"{target}: {n} filter steps re-run but {i} estimates in the log")
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    os.replace(tmp, target)
    return SmoothSummary(
        target, n, smoothed.segments, recorder.mismatches, time.perf_counter() - started
    )
