"""The filter's own likelihood over one log: the prediction-error decomposition.

Every aid the closed-loop filter fuses as a Kalman update contributes its innovation
``ν`` and innovation variance ``S = H P Hᵀ + R`` (``Navigator.innovation_log``); with
the filter's model true, the ``ν`` are independent ``N(0, S)``, so the negative
log-likelihood of the log is ``½ Σ (log 2πS + ν²/S)`` over the accepted aids. With a
tail weight ``w = 1/n > 0`` each ``ν/√S`` is Student-t with ``n`` degrees of freedom
instead (:func:`term`): the same at ``w = 0``, and an outlier costs ``log`` of its
size rather than its square.

Every fifth fix of each aid kind is held out: never fed, only scored against the
filter's prediction at its instant (``|ν| ≤ k √S``, the share within 1σ and 3σ):
the σ coverage a tuned filter claims, on data it did not see.

:func:`load_log` reads a log (any format: a foreign one is converted first) into the
list of input samples once; :func:`evaluate` runs the same compiled
:class:`~navkf.core.pipeline.Pipeline` as ``navkf replay`` over it for one ``[filter]``
table. :func:`log_job` is the worker-side entry point: a log loaded once per process.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navkf.config.filter import filter_config
from navkf.core.pipeline import Pipeline
from navkf.core.samples import AID_KINDS, AccelSample, InputSample, PositionFix, VelocityFix
from navkf.core.topics import INPUT_TOPICS
from navkf.estimator.navigator import AID_CODES
from navkf.logs.source import LogSource
from navkf.replay.imports import convert_log, is_mcap, require_mapped

__all__ = [
    "HOLD_OUT_EVERY",
    "LogEval",
    "LogInputs",
    "evaluate",
    "load_cached",
    "load_log",
    "log_job",
    "tail_constant",
    "term",
]

HOLD_OUT_EVERY = 5
"""Every fifth fix of each kind is held out (not fused), scored for coverage."""

_LOG_2PI = math.log(2.0 * math.pi)


def tail_constant(tail: float) -> float:
    """``2 (log Γ(n/2) - log Γ((n+1)/2)) + log nπ`` for ``n = 1/tail`` (``log 2π`` at 0)."""
    if tail <= 0.0:
        return _LOG_2PI
    n = 1.0 / tail
    return 2.0 * (math.lgamma(0.5 * n) - math.lgamma(0.5 * (n + 1.0))) + math.log(n * math.pi)


def term(nu: float, s: float, tail: float, constant: float) -> float:
    """Twice the NLL of one innovation ``nu`` of scale² ``s``; ``constant`` is
    :func:`tail_constant` of ``tail``."""
    r = nu * nu / s
    if tail <= 0.0:
        return constant + math.log(s) + r
    return constant + math.log(s) + (1.0 + tail) / tail * math.log1p(r * tail)


@dataclass(frozen=True, slots=True)
class LogInputs:
    """A log's input samples and who wrote them (the refusal of mixed vehicles reads it)."""

    path: str
    samples: list[InputSample]
    importer: str
    """``navkf`` for a navkf MCAP, else the importer that converted it."""
    sources: tuple[str, ...]
    """The ``source`` names of its samples, sorted."""
    counts: dict[str, int]
    """Samples per kind: ``accel`` and each aid kind."""
    span_s: float

    @property
    def identity(self) -> tuple[str, tuple[str, ...]]:
        return self.importer, self.sources


@dataclass(slots=True)
class LogEval:
    """One evaluation of one log."""

    nll: float
    """½ Σ (log 2πS + ν²/S) over the fused aids."""
    fused: dict[str, int]
    """Aids fused as Kalman updates (the likelihood's terms), per kind."""
    held_out: dict[str, int]
    """Held-out fixes scored, per kind."""
    within_1: dict[str, int]
    within_3: dict[str, int]
    innovations: list[tuple[int, int, float, float]] = field(default_factory=list)
    """``(stamp_ns, kind code, ν, S)`` of every fused aid, when asked for."""
    held: list[tuple[int, int, float, float]] = field(default_factory=list)
    """The same of every held-out fix, when asked for."""


def _summary(path: str, samples: list[InputSample], importer: str) -> LogInputs:
    counts = {"accel": 0, **{kind: 0 for kind in AID_KINDS}}
    sources: set[str] = set()
    for s in samples:
        sources.add(s.source)
        if type(s) is AccelSample:
            counts["accel"] += 1
        elif type(s) is PositionFix:
            counts[s.kind] += 1
        else:
            counts["gps_velocity"] += 1
    span = (samples[-1].stamp_ns - samples[0].stamp_ns) / 1e9 if samples else 0.0
    return LogInputs(path, samples, importer, tuple(sorted(sources)), counts, span)


def _read(path: Path) -> list[InputSample]:
    with LogSource(path) as source:
        source.require_inputs()
        out: list[InputSample] = []
        for _, _, _, sample in source.records(INPUT_TOPICS):
            if (
                type(sample) is AccelSample
                or type(sample) is PositionFix
                or type(sample) is VelocityFix
            ):
                out.append(sample)
        return out


def load_log(path: str | os.PathLike[str], config_path: str | None = None) -> LogInputs:
    """A log's input samples in log-time order; a foreign log converted with ``config_path``."""
    src = Path(path)
    if src.suffix.lower() == ".mcap" or is_mcap(src):
        return _summary(str(src), _read(src), "navkf")
    with tempfile.TemporaryDirectory(prefix="navkf-tune-") as folder:
        target = Path(folder) / f"{src.name}.mcap"
        conversion = convert_log(src, target, config_path=config_path)
        require_mapped(conversion)
        return _summary(str(src), _read(target), conversion.importer)


_LOADED: dict[tuple[str, str | None], LogInputs] = {}
"""The logs this process has loaded (a worker keeps its own)."""


def load_cached(path: str, config_path: str | None) -> LogInputs:
    key = (path, config_path)
    if key not in _LOADED:
        _LOADED[key] = load_log(path, config_path)
    return _LOADED[key]


def log_job(
    path: str,
    config_path: str | None,
    table: Mapping[str, Any] | None,
    record: bool = False,
    tail: float = 0.0,
) -> LogEval | LogInputs:
    """Worker entry point: the log's summary (``table`` None, samples dropped) or one
    evaluation with that ``[filter]`` table and tail weight."""
    inputs = load_cached(path, config_path)
    if table is None:
        return LogInputs(
            inputs.path, [], inputs.importer, inputs.sources, inputs.counts, inputs.span_s
        )
    return evaluate(inputs.samples, table, record=record, tail=tail)


def evaluate(
    samples: Sequence[InputSample],
    table: Mapping[str, Any],
    *,
    record: bool = False,
    tail: float = 0.0,
) -> LogEval:
    """The NLL and held-out coverage of one run of the filter over ``samples``, its
    innovations Student-t of ``1/tail`` degrees of freedom (Gaussian at 0)."""
    # the gate open: every aid a term (a gate would let the fit drop the aids that disagree
    # with it, and the likelihood of fewer terms is no comparison); the tuned TOML keeps it
    config, _ = filter_config({**table, "nis_gate": math.inf})
    pipeline = Pipeline(config)
    navigator = pipeline.navigator
    if navigator is None:
        raise ValueError("tune fits the closed-loop filter (approach = closed_loop)")
    seen = [0, 0, 0]
    fused = [0, 0, 0]
    held = [0, 0, 0]
    in1 = [0, 0, 0]
    in3 = [0, 0, 0]
    total = 0.0
    constant = tail_constant(tail)
    innovations: list[tuple[int, int, float, float]] = []
    held_list: list[tuple[int, int, float, float]] = []
    feed = pipeline.feed
    # every aid fused as a Kalman update appends its (kind, ν, S): several may be fused by
    # one sample (buffered aids the accelerometer releases)
    fused_log: list[tuple[int, float, float]] = []
    navigator.innovation_log = fused_log

    for sample in samples:
        t = type(sample)
        if t is not AccelSample:
            if t is PositionFix:
                assert isinstance(sample, PositionFix)
                code, value, std = AID_CODES[sample.kind], sample.position_m, sample.std_m
            else:
                assert isinstance(sample, VelocityFix)
                code, value, std = AID_CODES["gps_velocity"], sample.velocity_mps, sample.std_mps
            seen[code] += 1
            if seen[code] % HOLD_OUT_EVERY == 0:
                # against the filter at the instant the fix describes, as it would be fused
                scored = navigator.score_aid(sample.stamp_ns, value, std, code)
                if scored is not None:
                    nu, s = scored
                    held[code] += 1
                    r = nu * nu / s
                    in1[code] += r <= 1.0
                    in3[code] += r <= 9.0
                    if record:
                        held_list.append((sample.stamp_ns, code, nu, s))
                continue
        feed(sample)
        if fused_log:
            for kind, nu, s in fused_log:
                total += term(nu, s, tail, constant)
                fused[kind] += 1
                if record:
                    innovations.append((sample.stamp_ns, kind, nu, s))
            fused_log.clear()
    return LogEval(
        0.5 * total,
        dict(zip(AID_KINDS, fused, strict=True)),
        dict(zip(AID_KINDS, held, strict=True)),
        dict(zip(AID_KINDS, in1, strict=True)),
        dict(zip(AID_KINDS, in3, strict=True)),
        innovations,
        held_list,
    )
