"""Maximum likelihood of the filter's innovations over its noise parameters, jointly
over several logs of one vehicle type.

SciPy's bounded quasi-Newton (L-BFGS-B) in the coordinates of :mod:`.params`, its
gradient by forward differences evaluated as one batch (every point × every log is an
independent filter run: :class:`~navkf.util.batch.Batch` spreads them over processes or a
Dask cluster, and sums in a fixed order, so the numbers do not depend on where they
ran). The 95 % intervals come from the observed Fisher information: the numerical
Hessian of the NLL at the optimum. A parameter the logs do not pin down (the Hessian
flat along it, or its interval wider than a factor of ten) is reported unidentifiable
and kept at its prior; the others are fitted again with it fixed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.stats import norm, t

from navkf.core.samples import AID_KINDS
from navkf.errors import NavkfError
from navkf.estimator.config import NavigatorConfig
from navkf.tune.likelihood import LogEval, LogInputs, load_cached, log_job
from navkf.tune.params import (
    ACCEL_PARAMS,
    TAIL_PARAM,
    Param,
    aid_params,
    get_path,
    with_values,
)
from navkf.util.batch import Batch

__all__ = [
    "MIN_AIDS_PER_PARAM",
    "Fitted",
    "TuneError",
    "TuneResult",
    "tune",
]

MIN_AIDS_PER_PARAM = 25
"""Fused aids needed per fitted parameter, over all logs."""
MIN_AIDS_PER_KIND = 50
"""An aid kind with fewer fixes (over all logs) has its std_scale and delay_s left alone."""
Z95 = 1.959964
UNIDENTIFIABLE_LOG_HALF_WIDTH = math.log(10.0)
"""A log-coordinate parameter whose 95 % half-width exceeds this (a factor of 10 either
way) is unidentifiable."""
_HESSIAN_STEP = {True: 0.1, False: 0.02}  # log coordinates / seconds
_SIGMAS = frozenset({"vrw_mg_per_rthz", "bias_instability_mg", "std_scale"})
"""The σ-valued parameters: each scaled alike, the filter's gain stays the same."""
ONE_SIGMA = float(norm.cdf(1.0))
_DEFAULTS = NavigatorConfig()


class TuneError(NavkfError):
    """A tune refused: mixed vehicles, too little aid data, a parameter at its bound."""


@dataclass(slots=True)
class Fitted:
    """One parameter's result."""

    param: Param
    prior: float
    value: float
    low: float = math.nan
    high: float = math.nan
    identifiable: bool = True
    why: str = ""
    optimum: float = math.nan
    """The likelihood's optimum (``value`` before the σ factor of heavy tails)."""


@dataclass(slots=True)
class TuneResult:
    logs: list[LogInputs]
    base_table: dict[str, Any]
    table: dict[str, Any]
    """The tuned [filter] table (the base with the fitted values)."""
    fitted: list[Fitted]
    nll_before: float
    nll_after: float
    before: list[LogEval]
    after: list[LogEval]
    evaluations: int = 0
    """Likelihood evaluations (each one filter run per log)."""
    optimiser: list[str] = field(default_factory=list)
    """What SciPy said, per fit."""
    profiles: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)
    """Per parameter key: (values, NLL) along it, the others at the optimum (--plot)."""
    hessian_diag: dict[str, float] = field(default_factory=dict)
    """Per identifiable key: the NLL's curvature in fitting coordinates."""
    sigma_factor: float = 1.0
    """Every σ-valued parameter written × this: the 68 % half-width of Student-t
    innovations over their scale (1 when they are Gaussian)."""


class _Objective:
    """The joint NLL at points in fitting coordinates, counted, run on a batch."""

    def __init__(
        self,
        batch: Batch,
        logs: Sequence[tuple[str, str | None]],
        base: Mapping[str, Any],
        params: Sequence[Param],
    ) -> None:
        self.batch, self.logs, self.base, self.params = batch, list(logs), base, list(params)
        self.evaluations = 0
        self.memo: dict[tuple[float, ...], float] = {}

    def table(self, x: Sequence[float]) -> dict[str, Any]:
        return with_values(
            self.base, self.params, [p.from_x(v) for p, v in zip(self.params, x, strict=True)]
        )

    def tail(self, x: Sequence[float]) -> float:
        """The tail weight at ``x`` (0, Gaussian, when it is not fitted or was dropped)."""
        for p, v in zip(self.params, x, strict=True):
            if p is TAIL_PARAM:
                return p.from_x(v)
        return 0.0

    def many(self, points: Sequence[Sequence[float]]) -> list[float]:
        keys = [tuple(float(v) for v in x) for x in points]
        todo = list(dict.fromkeys(k for k in keys if k not in self.memo))
        if todo:
            calls = [
                (path, cfg, self.table(k), False, self.tail(k))
                for k in todo
                for path, cfg in self.logs
            ]
            results = self.batch.map(log_job, calls)
            n = len(self.logs)
            for i, k in enumerate(todo):
                evals = results[i * n : (i + 1) * n]
                total = 0.0
                for e in evals:  # a fixed order: the same sum wherever they ran
                    assert isinstance(e, LogEval)
                    total += e.nll
                self.memo[k] = total if math.isfinite(total) else math.inf
            self.evaluations += len(todo)
        return [self.memo[k] for k in keys]

    def detailed(self, x: Sequence[float]) -> list[LogEval]:
        calls = [(path, cfg, self.table(x), True, self.tail(x)) for path, cfg in self.logs]
        out = []
        for e in self.batch.map(log_job, calls):
            assert isinstance(e, LogEval)
            out.append(e)
        self.evaluations += 1
        return out


def _fd_steps(params: Sequence[Param], x: Sequence[float], scale: float = 1.0) -> list[float]:
    """Per coordinate: a step that stays inside the bounds (negative near the upper one)."""
    steps = []
    for p, v in zip(params, x, strict=True):
        h = p.step * scale
        _, hi = p.x_bounds
        steps.append(-h if v + h > hi else h)
    return steps


def _minimise(
    obj: _Objective, x0: Sequence[float], ftol: float, scale: Sequence[float]
) -> tuple[np.ndarray, str]:
    """L-BFGS-B in ``u = (x - x0) / scale`` (``scale``: 1/√curvature, so that every
    coordinate bends alike and the line search seldom needs a second try)."""
    params = obj.params
    x0a, sc = np.asarray(x0, dtype=float), np.asarray(scale, dtype=float)

    def fun(u: np.ndarray) -> tuple[float, np.ndarray]:
        x = x0a + u * sc
        steps = _fd_steps(params, list(x))
        points = [list(x)]
        for i, h in enumerate(steps):
            p = list(x)
            p[i] += h
            points.append(p)
        values = obj.many(points)
        f0 = values[0]
        grad = np.array([(fi - f0) / h for fi, h in zip(values[1:], steps, strict=True)]) * sc
        if not np.all(np.isfinite(grad)):
            grad = np.nan_to_num(grad, nan=0.0, posinf=1e6, neginf=-1e6)
        return f0, grad

    bounds = [
        ((lo - x) / s, (hi - x) / s)
        for (lo, hi), x, s in zip((p.x_bounds for p in params), x0a, sc, strict=True)
    ]
    result = minimize(
        fun,
        np.zeros(len(params)),
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"ftol": ftol, "gtol": 0.05, "maxiter": 40, "maxls": 10},
    )
    lows = np.array([p.x_bounds[0] for p in params])
    highs = np.array([p.x_bounds[1] for p in params])
    x = np.minimum(np.maximum(x0a + np.asarray(result.x, dtype=float) * sc, lows), highs)
    return x, f"{result.message} ({result.nit} iterations, {result.nfev} calls)"


def _curvatures(obj: _Objective, x: Sequence[float]) -> list[float]:
    """The NLL's second difference along each coordinate at ``x`` (2n + 1 points, a batch)."""
    params = obj.params
    points: list[list[float]] = [list(x)]
    moves = []
    for i, p in enumerate(params):
        step = _HESSIAN_STEP[p.log]
        lo, hi = p.x_bounds
        central = lo <= x[i] - step and x[i] + step <= hi
        d = step if x[i] + step <= hi else -step
        a, b = (d, -d) if central else (d, 2 * d)
        moves.append((central, d))
        for m in (a, b):
            q = list(x)
            q[i] += m
            points.append(q)
    values = obj.many(points)
    f0 = values[0]
    out = []
    for i, (central, d) in enumerate(moves):
        f1, f2 = values[1 + 2 * i], values[2 + 2 * i]
        out.append((f1 + f2 - 2 * f0) / d**2 if central else (f2 - 2 * f1 + f0) / d**2)
    return out


def _hessian(obj: _Objective, x: Sequence[float]) -> np.ndarray:
    """Observed information: second differences of the NLL, one batch of points."""
    params = obj.params
    n = len(params)
    h = []
    for p, v in zip(params, x, strict=True):
        step = _HESSIAN_STEP[p.log]
        hi = p.x_bounds[1]
        h.append(step if v + step <= hi else -step)
    central = [
        params[i].x_bounds[0] <= x[i] - abs(h[i]) and x[i] + abs(h[i]) <= params[i].x_bounds[1]
        for i in range(n)
    ]

    def at(*moves: tuple[int, float]) -> tuple[float, ...]:
        p = [float(v) for v in x]
        for i, d in moves:
            p[i] += d
        return tuple(p)

    points: list[tuple[float, ...]] = [at()]
    for i in range(n):
        points += [at((i, h[i])), at((i, -h[i]) if central[i] else (i, 2 * h[i]))]
        points += [at((i, h[i]), (j, h[j])) for j in range(i + 1, n)]
    values = dict(zip(points, obj.many(points), strict=True))
    f0 = values[at()]
    H = np.zeros((n, n))
    for i in range(n):
        f1, f2 = values[at((i, h[i]))], values[at((i, -h[i]) if central[i] else (i, 2 * h[i]))]
        H[i, i] = (f1 + f2 - 2 * f0) / h[i] ** 2 if central[i] else (f2 - 2 * f1 + f0) / h[i] ** 2
    for i in range(n):
        for j in range(i + 1, n):
            fij = values[at((i, h[i]), (j, h[j]))]
            H[i, j] = H[j, i] = (fij - values[at((i, h[i]))] - values[at((j, h[j]))] + f0) / (
                h[i] * h[j]
            )
    return H


def _intervals(
    params: Sequence[Param], x: Sequence[float], H: np.ndarray
) -> list[tuple[float, float, bool, str]]:
    """Per parameter: (low, high, identifiable, why not) of its 95 % interval."""
    out = []
    n = len(params)
    diag = np.diag(H)
    try:
        cov = np.linalg.inv(H) if n else H
        ok_inv = bool(np.all(np.linalg.eigvalsh(H) > 0)) if n else True
    except np.linalg.LinAlgError:
        cov, ok_inv = np.full((n, n), np.nan), False
    for i, p in enumerate(params):
        var = cov[i, i] if ok_inv else (1.0 / diag[i] if diag[i] > 0 else math.nan)
        if not (var > 0 and math.isfinite(var)):
            out.append((math.nan, math.nan, False, "the likelihood is flat along it"))
            continue
        half = Z95 * math.sqrt(var)
        limit = UNIDENTIFIABLE_LOG_HALF_WIDTH if p.log else 0.5 * (p.high - p.low)
        lo_x, hi_x = p.x_bounds
        low, high = (
            p.from_x(max(x[i] - half, lo_x) if not p.log else x[i] - half),
            p.from_x(min(x[i] + half, hi_x) if not p.log else x[i] + half),
        )
        if not p.log:
            low = max(low, p.low)
        if half > limit:
            out.append(
                (
                    low,
                    high,
                    False,
                    f"its 95 % interval {low:.3g} – {high:.3g} is wider than "
                    + ("a factor of 10 either way" if p.log else "half its range"),
                )
            )
            continue
        out.append((low, high, True, ""))
    return out


def _params_for(logs: Sequence[LogInputs], base: Mapping[str, Any]) -> list[Param]:
    max_delay = get_path(base, ("max_aid_delay_s",), _DEFAULTS.max_aid_delay_s)
    params = list(ACCEL_PARAMS)
    for kind in AID_KINDS:
        if sum(log.counts[kind] for log in logs) >= MIN_AIDS_PER_KIND:
            params += aid_params(kind, max_delay)
    return params


def _prior(p: Param, base: Mapping[str, Any]) -> float:
    defaults: dict[str, float] = {
        "vrw_mg_per_rthz": 1.0,
        "bias_instability_mg": 7.0,
        "bias_tau_s": 6.0,
        "std_scale": 1.0,
        "delay_s": 0.0,
        "innovation_tail": 0.0,
    }
    value = get_path(base, p.path, defaults[p.path[-1]])
    return min(max(value, p.low), p.high)


def check_logs(logs: Sequence[LogInputs]) -> None:
    """Refuse logs of different vehicles (sources or importer) mixed in one tune."""
    first = logs[0]
    for log in logs[1:]:
        if log.identity != first.identity:
            raise TuneError(
                f"logs of different vehicles: {first.path} ({first.importer}, sources "
                f"{', '.join(first.sources) or 'none'}) vs {log.path} ({log.importer}, sources "
                f"{', '.join(log.sources) or 'none'}); tune one vehicle type at a time"
            )


def tune(
    logs: Sequence[tuple[str, str | None]],
    base: Mapping[str, Any],
    batch: Batch,
    *,
    profiles: bool = False,
    on_stage: Callable[[str], None] | None = None,
) -> TuneResult:
    """Fit the noise parameters to ``logs`` ((path, mapping config) each), from ``base``."""
    say = on_stage or (lambda text: None)
    batch.warm(load_cached, logs)  # every worker decodes every log once, up front
    summaries = []
    for got in batch.map(log_job, [(path, cfg, None) for path, cfg in logs]):
        assert isinstance(got, LogInputs)
        summaries.append(got)
    check_logs(summaries)
    params = _params_for(summaries, base)
    priors = [_prior(p, base) for p in params]
    base_table = with_values(base, params, priors)
    obj = _Objective(batch, logs, base_table, params)
    x0 = [p.to_x(v) for p, v in zip(params, priors, strict=True)]
    before = obj.detailed(x0)
    nll_before = sum(e.nll for e in before)
    fused = sum(sum(e.fused.values()) for e in before)
    need = MIN_AIDS_PER_PARAM * len(params)
    if fused < need:
        raise TuneError(
            f"too little aid data: {fused} aids fused over {len(logs)} log(s), at least {need} "
            f"needed to identify {len(params)} parameters"
        )
    if fused >= need + MIN_AIDS_PER_PARAM:
        # the tails too (the filter's noise first: fewer aids identify that, not both)
        params.append(TAIL_PARAM)
        priors.append(_prior(TAIL_PARAM, base))
        x0.append(TAIL_PARAM.to_x(priors[-1]))
        evaluations = obj.evaluations
        obj = _Objective(batch, logs, base_table, params)
        obj.evaluations = evaluations
    else:
        say(
            f"innovations taken as Gaussian: {fused} aids fused, "
            f"{need + MIN_AIDS_PER_PARAM} needed to fit their tails too"
        )
    # start values: each aid kind's σ scale from its innovations (NIS mean → 1)
    start = list(x0)
    for i, p in enumerate(params):
        if p.path[-1] == "std_scale":
            kind = p.path[1]
            code = AID_KINDS.index(kind)
            nis = [nu * nu / s for e in before for _, k, nu, s in e.innovations if k == code]
            if nis:
                lo, hi = p.x_bounds
                start[i] = min(
                    max(start[i] + 0.5 * math.log(max(float(np.mean(nis)), 1e-6)), lo), hi
                )
    ftol = 0.02 / max(abs(nll_before), 1.0)
    say(f"fitting {len(params)} parameters over {len(logs)} log(s) on {batch.where}")
    x = np.asarray(start, dtype=float)
    fitted = [Fitted(p, prior, prior) for p, prior in zip(params, priors, strict=True)]
    messages: list[str] = []
    hess_diag: dict[str, float] = {}
    # curvature along each coordinate at the start: the scale of the fit (no screen: far
    # from the optimum a parameter may look flat that is not, T_c at a wrong σ_BI)
    curv = _curvatures(obj, list(x))
    free = list(range(len(params)))
    scale = [1.0 / math.sqrt(c) if c > 0 else 1.0 for c in curv]
    for _round in range(3):
        sub = _Objective(batch, logs, base_table, [params[i] for i in free])
        # one memo: each round's keys have their own length (fewer free parameters)
        sub.memo, sub.base = obj.memo, obj.table(list(x))
        xs, message = _minimise(sub, [x[i] for i in free], ftol, [scale[i] for i in free])
        obj.evaluations += sub.evaluations
        messages.append(message)
        for k, i in enumerate(free):
            x[i] = xs[k]
        sub.evaluations = 0
        H = _hessian(sub, list(xs))
        obj.evaluations += sub.evaluations
        dropped = []
        for k, (i, (low, high, ok, why)) in enumerate(
            zip(free, _intervals(sub.params, list(xs), H), strict=True)
        ):
            f = fitted[i]
            f.value, f.low, f.high, f.identifiable, f.why = (
                params[i].from_x(x[i]),
                low,
                high,
                ok,
                why,
            )
            if ok:
                hess_diag[params[i].key] = float(H[k, k])
            else:
                dropped.append(i)
        if not dropped:
            break
        say("unidentifiable, kept at the prior: " + ", ".join(params[i].key for i in dropped))
        for i in dropped:
            x[i] = params[i].to_x(priors[i])
            fitted[i].value = priors[i]
            hess_diag.pop(params[i].key, None)
        free = [i for i in free if i not in dropped]
        if not free:
            break
    for i in free:
        # at its bound: there, or its 95 % interval reaches it (the logs cannot exclude it)
        p, f = params[i], fitted[i]
        lo, hi = p.x_bounds
        reach = 1e-3 * (hi - lo)
        at_low = not p.natural_low and (x[i] - lo < reach or f.low <= p.low)
        if at_low or hi - x[i] < reach or f.high >= p.high:
            bound = p.low if at_low else p.high
            if p.path[-1] == "delay_s":
                hint = "raise max_aid_delay_s in --config's [filter] if the aid is that late"
            elif p is TAIL_PARAM:
                hint = "the innovations' tails are heavier than Cauchy: check the aids' mapping"
            else:
                hint = "check the logs and the mapping, or set it by hand"
            raise TuneError(
                f"{p.key} ran to its bound {bound:g}{' ' + p.unit if p.unit else ''} "
                f"(tuned {f.value:.4g}, 95 % CI {f.low:.4g} – {f.high:.4g}): {hint}"
            )
    for f, v in zip(fitted, x, strict=True):
        f.optimum = f.param.from_x(v)
    profile_x = x.copy()
    factor = _sigma_factor(fitted)
    if factor != 1.0:
        # heavy tails: the fit's σ are the innovations' scale, inside which only 60–66 % of
        # them fall; each σ × the t's 68 % half-width holds 68 % and keeps the gain (P, Q
        # and R all scale by factor²)
        for i, f in enumerate(fitted):
            if f.param.path[-1] in _SIGMAS:
                f.value, f.low, f.high = f.value * factor, f.low * factor, f.high * factor
                x[i] = params[i].to_x(f.value)
    after = obj.detailed(list(x))
    result = TuneResult(
        summaries,
        base_table,
        obj.table(list(x)),
        fitted,
        nll_before,
        sum(e.nll for e in after),
        before,
        after,
        obj.evaluations,
        messages,
        hessian_diag=hess_diag,
        sigma_factor=factor,
    )
    if profiles:
        result.profiles = _profiles(obj, params, profile_x, hess_diag)
        result.evaluations = obj.evaluations
    return result


def _sigma_factor(fitted: Sequence[Fitted]) -> float:
    """The Student-t's 68 % half-width over its scale, at the fitted tail (1: Gaussian)."""
    for f in fitted:
        if f.param is TAIL_PARAM and f.identifiable and f.value > 0.0:
            return float(t.ppf(ONE_SIGMA, 1.0 / f.value))
    return 1.0


def _profiles(
    obj: _Objective, params: Sequence[Param], x: np.ndarray, curvature: Mapping[str, float]
) -> dict[str, tuple[list[float], list[float]]]:
    """The NLL along each parameter through the optimum (9 points each, one batch)."""
    grids: dict[str, list[float]] = {}
    points = []
    for i, p in enumerate(params):
        lo, hi = p.x_bounds
        curv = curvature.get(p.key, 0.0)
        # past the 95 % interval (ΔNLL 1.92) on both sides; a flat one: a factor e either way
        width = 1.4 * Z95 / math.sqrt(curv) if curv > 0 else (1.0 if p.log else 0.2)
        grid = [min(max(x[i] + width * (k - 4) / 4, lo), hi) for k in range(9)]
        grid = sorted(set(grid))
        grids[p.key] = grid
        for g in grid:
            q = list(x)
            q[i] = g
            points.append(q)
    values = obj.many(points)
    out: dict[str, tuple[list[float], list[float]]] = {}
    k = 0
    for p in params:
        grid = grids[p.key]
        out[p.key] = ([p.from_x(g) for g in grid], values[k : k + len(grid)])
        k += len(grid)
    return out
