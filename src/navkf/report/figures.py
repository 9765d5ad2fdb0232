"""The report's figures (matplotlib, Agg backend), one function per PNG.

Every figure has a title naming the log and what it shows (the approach on
a second line), axis labels with units and a legend outside the axes
(:func:`navkf.util.plotting.legend_outside`), so no legend covers data. Truth is
drawn thin and transparent underneath the estimate. Long logs are thinned for
drawing only (at most ``MAX_POINTS`` points per line; statistics use every
sample). An axis that clips data says so (how many points, and the largest).
Lines and σ bands break where the log has a gap (:func:`break_at_gaps`), so
no line is drawn across time the log does not cover.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navkf.core.samples import Status
from navkf.core.topics import STATUS_TOPIC
from navkf.report.accuracy import Start, errors_against
from navkf.report.reference import DOPPLER, Reference, at_stamps
from navkf.report.series import EstimateSeries, LogSeries
from navkf.util.plotting import (
    APPROACH_COLORS,
    APPROACH_TITLES,
    TRUTH_STYLE,
    legend_outside,
    pyplot,
)
from navkf.util.plotting import save as _save

__all__ = [
    "GAP_PERIODS",
    "MAX_POINTS",
    "NIS_WINDOW",
    "RATE_BIN_S",
    "break_at_gaps",
    "counter_rates",
    "plot_approaches",
    "plot_errors",
    "plot_innovations",
    "plot_states",
    "plot_status",
    "running_mean",
]

Array = NDArray[np.float64]

MAX_POINTS = 20_000
NIS_95 = (0.000982, 5.024)
"""Two-sided 95 % bounds of χ² with 1 degree of freedom (one scalar aid per NIS)."""
NIS_WINDOW = 21
"""Aids in the centred running NIS mean (10 either side; fewer at the ends of the log)."""
RATE_BIN_S = 5.0
"""Shortest interval of the status figure's rates [s]."""
GAP_PERIODS = 5.0
"""A step in time longer than this many median sample periods is a gap: lines break there."""

_EST = "tab:blue"
_AID = "tab:red"
_HEALTH_COLORS = {
    "initializing": "tab:gray",
    "ok": "tab:green",
    "degraded": "tab:orange",
    "dead_reckoning": "tab:red",
    "invalid": "black",
}


def _thin(n: int) -> slice:
    return slice(None, None, max(1, math.ceil(n / MAX_POINTS)))


def break_at_gaps(t: Array, *series: Array) -> tuple[Array, ...]:
    """``(t, *series)`` with one NaN point inside each gap (a step > ``GAP_PERIODS`` periods).

    The period is the median step of ``t`` (as drawn, after thinning); a NaN
    breaks a matplotlib line and a ``fill_between`` band there.
    """
    t = np.asarray(t, dtype=np.float64)
    arrays = tuple(np.asarray(y, dtype=np.float64) for y in series)
    if t.size < 3:
        return (t, *arrays)
    dt = np.diff(t)
    steps = dt[dt > 0]
    if not steps.size:
        return (t, *arrays)
    gap = np.flatnonzero(dt > GAP_PERIODS * float(np.median(steps)))
    if not gap.size:
        return (t, *arrays)
    at = gap + 1
    mid = 0.5 * (t[gap] + t[at])
    return (np.insert(t, at, mid), *(np.insert(y, at, np.nan) for y in arrays))


def _title(est: EstimateSeries) -> str:
    return APPROACH_TITLES.get(est.approach, est.approach)


def _suptitle(fig: Any, name: str, what: str, est: EstimateSeries | None = None) -> None:
    second = f"\n{_title(est)}" if est is not None else ""
    fig.suptitle(f"{name}: {what}{second}", fontsize=12)


def _band(ax: Any, t: Array, center: Array, sigma: Array, label: str) -> None:
    if np.isfinite(sigma).any():
        ax.fill_between(
            t, center - sigma, center + sigma, color=_EST, alpha=0.25, lw=0, zorder=2, label=label
        )


def _inside(err: Array, sigma: Array) -> float:
    ok = np.isfinite(err) & np.isfinite(sigma)
    return float(np.mean(np.abs(err[ok]) <= sigma[ok])) if ok.any() else math.nan


def _window(t: Array, span: tuple[float, float] | None) -> NDArray[np.bool_]:
    if span is None:
        return np.ones(t.shape, dtype=bool)
    return (t >= span[0]) & (t <= span[1])


def running_mean(values: Array, valid: NDArray[np.bool_], window: int = NIS_WINDOW) -> Array:
    """Centred mean over ``window`` consecutive *valid* samples, cut at the ends.

    Only ``values[valid]`` enter (no zero padding, invalid samples are not
    zeros); at sample i the mean is over the valid samples from ``window // 2``
    before to ``window // 2`` after it, fewer near the ends. NaN where not valid.
    """
    out = np.full(values.shape, np.nan)
    index = np.flatnonzero(valid)
    if not index.size:
        return out
    x = values[index].astype(np.float64)
    half = window // 2
    cum = np.concatenate(([0.0], np.cumsum(x)))
    rank = np.arange(x.size)
    lo = np.maximum(rank - half, 0)
    hi = np.minimum(rank + half + 1, x.size)
    out[index] = (cum[hi] - cum[lo]) / (hi - lo)
    return out


def counter_rates(
    statuses: Sequence[Status], keys: Sequence[str], min_interval_s: float = 0.0
) -> tuple[Array, dict[str, Array]]:
    """Per second between statuses: ``(edges_s since the first status, {key: rate})``.

    Counters are cumulative; a counter that goes down (a restarted daemon in
    the same log) counts from zero again. Interval ends are statuses at least
    ``min_interval_s`` (and half the median status period) apart; a last
    status closer than that to the previous end replaces it (the last interval
    grows, up to twice as long), so no rate is taken over a shorter stretch:
    counts of a 1 Hz aid are whole numbers, and 3 aids in a 2.5 s tail would
    read as 1.2 per second.
    """
    ordered = sorted(statuses, key=lambda s: s.stamp_ns)
    stamps = np.asarray([s.stamp_ns for s in ordered], dtype=np.int64)
    gaps = np.diff(stamps)
    median = float(np.median(gaps[gaps > 0])) if (gaps > 0).any() else 0.0
    min_gap = max(0.5 * median, min_interval_s * 1e9, 1.0)
    kept: list[int] = []  # indices into ordered of the interval ends
    for i, status in enumerate(ordered):
        if not kept or status.stamp_ns - ordered[kept[-1]].stamp_ns >= min_gap:
            kept.append(i)
    last = len(ordered) - 1
    if ordered and kept[-1] != last:
        if ordered[last].stamp_ns - ordered[kept[-1]].stamp_ns < min_gap and len(kept) > 1:
            kept[-1] = last
        else:
            kept.append(last)
    k_stamps = stamps[kept]
    edges = (k_stamps - (k_stamps[0] if k_stamps.size else 0)).astype(np.float64) * 1e-9
    dt = np.diff(edges)
    rates: dict[str, Array] = {}
    for key in keys:
        counts = np.asarray([s.counters.get(key, 0) for s in ordered], dtype=np.float64)
        step = np.diff(counts)
        step = np.where(step < 0, counts[1:], step)  # restarted: counts from zero again
        total = np.concatenate(([0.0], np.cumsum(step)))
        rates[key] = np.diff(total[kept]) / dt
    return edges, rates


def plot_states(
    log: LogSeries,
    name: str,
    path: Path,
    *,
    replayed: bool = False,
    span_s: tuple[float, float] | None = None,
) -> Path:
    """Position, velocity and bias estimates with ±1σ bands (truth and aids if present).

    ``span_s`` restricts the figure to a window of log time (a zoom).
    """
    plt = pyplot()
    est = log.estimates
    t_est = log.t_s(est.stamp_ns)
    keep = _window(t_est, span_s)
    sel = np.flatnonzero(keep)[_thin(int(keep.sum()))]
    t = t_est[sel]
    fig, axes = plt.subplots(3, 1, figsize=(12, 9), sharex=True, layout="constrained")
    how = " (replayed in memory, the log holds no estimates)" if replayed else ""
    what = "estimates with ±1σ" if est.has_std else "estimates (no covariance in this approach)"
    zoom = "" if span_s is None else f", {span_s[0]:g}–{span_s[1]:g} s"
    _suptitle(fig, name, f"{what}{zoom}{how}", est)
    truth = log.truth
    rows = (
        ("position", "m", est.position_m, est.position_std_m, "position_m"),
        ("velocity", "m/s", est.velocity_mps, est.velocity_std_mps, "velocity_mps"),
        ("accelerometer bias", "m/s²", est.accel_bias_mps2, est.accel_bias_std_mps2, "bias"),
    )
    for ax, (label, unit, value, sigma, key) in zip(axes, rows, strict=True):
        if truth is not None:
            t_truth = log.t_s(truth.stamp_ns)
            tkeep = _window(t_truth, span_s)
            tsel = np.flatnonzero(tkeep)[_thin(int(tkeep.sum()))]
            true = {
                "position_m": truth.position_m,
                "velocity_mps": truth.velocity_mps,
                "bias": truth.accel_bias_mps2,
            }[key]
            ax.plot(*break_at_gaps(t_truth[tsel], true[tsel]), **TRUTH_STYLE, label="truth")
        if key == "position_m" and log.aid_stamp_ns.size:
            t_aid = log.t_s(log.aid_stamp_ns)
            akeep = _window(t_aid, span_s)
            asel = np.flatnonzero(akeep)[_thin(int(akeep.sum()))]
            ax.plot(
                t_aid[asel],
                log.aid_position_m[asel],
                ".",
                color=_AID,
                ms=3,
                zorder=1,
                label="position aid",
            )
        t_line, v_line, s_line = break_at_gaps(t, value[sel], sigma[sel])
        _band(ax, t_line, v_line, s_line, "±1σ (filter)")
        ax.plot(t_line, v_line, color=_EST, lw=0.9, zorder=3, label="estimate")
        if log.smoothed is not None:
            _smoothed(ax, log, key, span_s)
        title = label.capitalize()
        if key == "bias" and not est.has_std:
            title += " (not estimated by this approach, 0 by construction)"
        ax.set(title=title, ylabel=f"{label} ({unit})")
        legend_outside(ax)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since start of log (s)")
    return _save(fig, path)


def _clip_note(ax: Any, t: Array, values: Array, top: float, color: str) -> str:
    """Mark points above ``top`` at the top edge; the text to say so ('' if none)."""
    over = np.isfinite(values) & (values > top)
    if not over.any():
        return ""
    ax.plot(
        t[over],
        np.full(int(over.sum()), top),
        "^",
        color=color,
        ms=5,
        clip_on=False,
        zorder=4,
        label=f"{int(over.sum())} above the axis\n(largest {np.max(values[over]):.3g})",
    )
    return f", axis clipped at {top:.3g}"


def plot_innovations(log: LogSeries, name: str, path: Path) -> Path:
    """Aid innovations with ±√S and the NIS with its 95 % χ² bounds and running mean.

    Aids the filter did not fuse (rejected by the gate, late, reset…) are
    drawn apart and stay out of every statistic: the shares, the mean and the
    running mean use fused aids only, like the daemon's ``nis_mean``.
    """
    plt = pyplot()
    inn = log.innovations
    t = log.t_s(inn.stamp_ns)
    has_s = bool(np.isfinite(inn.innovation_std_m).any())
    fused = log.innovation_fused() if has_s else np.isfinite(inn.innovation_m)
    other = np.isfinite(inn.innovation_m) & ~fused
    outcomes = log.aid_outcome
    rows = 2 if has_s else 1
    fig, axes = plt.subplots(
        rows, 1, figsize=(12, 3.8 * rows + 0.8), sharex=True, layout="constrained", squeeze=False
    )
    _suptitle(fig, name, "position aid innovations", log.estimates)
    ax = axes[0, 0]
    sd = inn.innovation_std_m
    if has_s:
        ax.fill_between(t, -sd, sd, color=_EST, alpha=0.2, lw=0, step="mid", label="±√S")
        share = _inside(inn.innovation_m[fused], sd[fused])
        label = f"fused aids\n({share:.0%} inside ±√S, 68% expected)"
        ax.set_title("Innovation z = aid − p̂⁻ (the estimate just before the aid)")
    else:
        why = (
            "no aid fused by the filter, no √S"
            if log.estimates.has_std
            else "no covariance in this approach, no √S"
        )
        label = f"aid − estimate\n({why})"
        ax.set_title("Aid − estimate")
    ax.plot(t[fused], inn.innovation_m[fused], ".", color=_AID, ms=3, label=label)
    if other.any():
        kinds = sorted({outcomes[i] for i in inn.aid_index[other]}) if outcomes else []
        ax.plot(
            t[other],
            inn.innovation_m[other],
            "x",
            color="black",
            ms=5,
            label=f"not fused ({', '.join(kinds) or 'unknown'}): {int(other.sum())}",
        )
    ax.axhline(0.0, color="black", lw=0.6)
    ax.set_ylabel("innovation (m)")
    legend_outside(ax)
    ax.grid(alpha=0.3)
    if has_s:
        _nis_panel(axes[1, 0], log, t, fused)
    axes[-1, 0].set_xlabel("time since start of log (s)")
    return _save(fig, path)


def _nis_panel(ax: Any, log: LogSeries, t: Array, fused: NDArray[np.bool_]) -> None:
    nis = log.innovations.nis
    ok = fused & np.isfinite(nis)
    values = nis[ok]
    mean = float(np.mean(values)) if values.size else math.nan
    inside = float(np.mean((values >= NIS_95[0]) & (values <= NIS_95[1]))) if values.size else 0
    ax.plot(
        t[ok], values, ".", color=_EST, ms=3, label=f"NIS = z²/S\n({inside:.0%} inside 95% bounds)"
    )
    running = running_mean(nis, ok)
    if ok.sum() >= 2:
        ax.plot(
            t[ok],
            running[ok],
            color="tab:orange",
            lw=1.4,
            label=f"centred mean of {NIS_WINDOW} fused aids\n(fewer at the ends)",
        )
    recorded = [(s.stamp_ns, s.nis_mean) for s in log.statuses if s.nis_mean is not None]
    if recorded:
        ts = log.t_s(np.asarray([r[0] for r in recorded], dtype=np.int64))
        ax.step(
            ts,
            [r[1] for r in recorded],
            where="post",
            color="tab:purple",
            lw=0.9,
            alpha=0.8,
            label="status nis_mean\n(filter, trailing window)",
        )
    ax.axhline(1.0, color="black", lw=0.8, label=f"expected mean 1\n(measured {mean:.2f})")
    for bound in NIS_95:
        ax.axhline(bound, color="gray", ls="--", lw=0.8)
    ax.plot([], [], color="gray", ls="--", lw=0.8, label="χ²(1) 95% bounds")
    top = max(float(np.percentile(values, 99)) if values.size else 0.0, NIS_95[1]) * 1.15
    clipped = _clip_note(ax, t[ok], values, top, _EST)
    ax.set_ylim(0.0, top)
    ax.set(title=f"Normalized innovation squared{clipped}", ylabel="NIS (dimensionless)")
    legend_outside(ax)
    ax.grid(alpha=0.3)


_AID_RATE_KEYS = (
    "aid_accepted",
    "aid_initialized",
    "aid_reset",
    "aid_rejected_gate",
    "aid_rejected_late",
    "aid_rejected_early",
    "aid_rejected_invalid",
)
_PROBLEM_WORDS = (
    "rejected",
    "reset",
    "reinit",
    "drop",
    "error",
    "late",
    "early",
    "timeout",
    "lost",
    "invalid",
    "gap",
    "unexpected",
)


def _problem(counter: str) -> bool:
    """Counters of things that went wrong outside the aid path (not traffic volumes)."""
    return not counter.startswith("aid_") and any(word in counter for word in _PROBLEM_WORDS)


def plot_status(log: LogSeries, name: str, path: Path) -> Path:
    """Health of each estimate as coloured bands; aid outcomes and problems per second.

    Rates come from the cumulative ``/navkf/status`` counters, over intervals
    of at least :data:`RATE_BIN_S` (``duration / 200`` on long logs), so a 1 Hz
    aid does not alias against the 1 Hz status into 0/2 per second.
    """
    plt = pyplot()
    est = log.estimates
    statuses = log.statuses
    keys = sorted({k for s in statuses for k in s.counters})
    bin_s = max(RATE_BIN_S, log.duration_s / 200.0)
    edges, rates = counter_rates(statuses, keys, bin_s) if len(statuses) >= 2 else (None, {})
    problems = [k for k in keys if _problem(k) and k in rates and rates[k].any()]
    fig, axes = plt.subplots(
        3,
        1,
        figsize=(12, 8 if problems else 7),
        sharex=True,
        layout="constrained",
        height_ratios=(0.6, 2, 1.4 if problems else 0.5),
    )
    _suptitle(fig, name, "health, and what happened to the inputs", est)
    _health_bands(axes[0], log)
    if edges is None:
        for ax in axes[1:]:
            ax.text(
                0.5,
                0.5,
                f"fewer than two {STATUS_TOPIC} messages: no rates",
                ha="center",
                va="center",
                transform=ax.transAxes,
            )
        axes[-1].set_xlabel("time since start of log (s)")
        return _save(fig, path)
    edges = edges + float(log.t_s(statuses[0].stamp_ns))
    final = statuses[-1].counters  # the closing status, in processing order
    moved = [k for k in _AID_RATE_KEYS if k in rates and rates[k].any()]
    ax = axes[1]
    for key in moved:
        if key == "aid_accepted":
            ax.stairs(
                rates[key],
                edges,
                fill=True,
                color="tab:green",
                alpha=0.3,
                label=f"{key} (final {final.get(key, 0)})",
            )
        else:
            ax.stairs(rates[key], edges, lw=1.6, label=f"{key} (final {final.get(key, 0)})")
    quiet = [k.removeprefix("aid_") for k in _AID_RATE_KEYS if k in rates and not final.get(k)]
    early = [
        f"{k.removeprefix('aid_')} {final[k]}"
        for k in _AID_RATE_KEYS
        if k in rates and k not in moved and final.get(k)
    ]
    notes = ([f"none: {', '.join(quiet)}"] if quiet else []) + (
        [f"before the first status: {', '.join(early)}"] if early else []
    )
    ax.set_title(
        f"Position aids per second by outcome, over {bin_s:.3g} s intervals"
        + (f"\n({'; '.join(notes)})" if notes else "")
    )
    ax = axes[2]
    for key in problems:
        ax.stairs(rates[key], edges, lw=1.2, label=f"{key} (final {final.get(key, 0)})")
    accel = rates.get("accel_accepted")
    span = float(edges[-1] - edges[0])
    accepted = (
        f"; accelerometer accepted {np.sum(accel * np.diff(edges)) / span:.1f}/s"
        if accel is not None and span > 0
        else ""
    )
    if problems:
        ax.set_title(f"Other problems per second{accepted}")
    else:
        ax.set_title(f"Other problems per second: none in this log{accepted}")
        ax.set_yticks([])
    for ax in axes[1:]:
        if ax.get_legend_handles_labels()[0]:
            legend_outside(ax)
            ax.set_ylabel("per second")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since start of log (s)")
    return _save(fig, path)


def _health_bands(ax: Any, log: LogSeries) -> None:
    """One row of coloured bands: the status word of each estimate over time."""
    est = log.estimates
    t = log.t_s(est.stamp_ns)
    states = [s for s in _HEALTH_COLORS if s in set(est.status)] + sorted(
        set(est.status) - set(_HEALTH_COLORS)
    )
    if len(est):
        step = float(np.median(np.diff(t))) if len(est) > 1 else 1.0
        codes = np.asarray([states.index(s) for s in est.status])
        change = np.flatnonzero(np.diff(codes)) + 1
        starts = np.concatenate(([0], change))
        ends = np.concatenate((change, [len(codes)]))
        for row, state in enumerate(states):
            spans = [
                (t[a], (t[b - 1] - t[a]) + step)
                for a, b in zip(starts, ends, strict=True)
                if codes[a] == row
            ]
            count = int(np.sum(codes == row))
            ax.broken_barh(
                spans,
                (0.0, 1.0),
                color=_HEALTH_COLORS.get(state, "tab:brown"),
                label=f"{state}: {count} ({count / len(codes):.1%})",
            )
        legend_outside(ax, title="share of estimates", title_fontsize=8)
    ax.set_yticks([])
    ax.set_ylim(0.0, 1.0)
    ax.set_title("Estimate health (status field of each estimate)")


_SMOOTHED = "tab:purple"
_SMOOTHED_KEYS = {
    "position_m": ("position_m", "position_std_m"),
    "position": ("position_m", "position_std_m"),
    "velocity_mps": ("velocity_mps", "velocity_std_mps"),
    "velocity": ("velocity_mps", "velocity_std_mps"),
    "bias": ("accel_bias_mps2", "accel_bias_std_mps2"),
    "accelerometer bias": ("accel_bias_mps2", "accel_bias_std_mps2"),
}


def _smoothed(
    ax: Any, log: LogSeries, key: str, span_s: tuple[float, float] | None, *, truth: bool = False
) -> None:
    """The ``/navkf/smoothed`` series (or its error against truth) with its ±1σ as lines."""
    sm = log.smoothed
    assert sm is not None
    t_all = log.t_s(sm.stamp_ns)
    keep = _window(t_all, span_s)
    sel = np.flatnonzero(keep)[_thin(int(keep.sum()))]
    value_key, std_key = _SMOOTHED_KEYS[key]
    value = getattr(sm, value_key)
    if truth:
        assert log.truth is not None
        value = getattr(errors_against(sm, log.truth), value_key)
    sigma = getattr(sm, std_key)[sel]
    center = np.zeros(sel.size) if truth else value[sel]
    t, line, center, sigma = break_at_gaps(t_all[sel], value[sel], center, sigma)
    label = "smoothed − truth" if truth else "smoothed (RTS)"
    ax.plot(t, line, color=_SMOOTHED, lw=0.9, zorder=4, label=label)
    ax.plot(t, center + sigma, color=_SMOOTHED, lw=0.6, ls="--", zorder=4, label="±1σ (smoothed)")
    ax.plot(t, center - sigma, color=_SMOOTHED, lw=0.6, ls="--", zorder=4)


def plot_errors(log: LogSeries, name: str, path: Path) -> Path:
    """Estimate − truth for position, velocity and bias, with the filter's ±1σ."""
    plt = pyplot()
    est = log.estimates
    assert log.truth is not None
    err = errors_against(est, log.truth)
    sel = _thin(len(est))
    t = log.t_s(est.stamp_ns)[sel]
    fig, axes = plt.subplots(3, 1, figsize=(12, 9), sharex=True, layout="constrained")
    _suptitle(fig, name, "errors against simulator truth", est)
    rows = (
        ("position", "m", err.position_m, est.position_std_m),
        ("velocity", "m/s", err.velocity_mps, est.velocity_std_mps),
        ("accelerometer bias", "m/s²", err.accel_bias_mps2, est.accel_bias_std_mps2),
    )
    for ax, (label, unit, e, sigma) in zip(axes, rows, strict=True):
        t_line, e_line, s_line = break_at_gaps(t, e[sel], sigma[sel])
        _band(ax, t_line, np.zeros_like(t_line), s_line, "±1σ (filter)")
        share = _inside(e, sigma)
        extra = "" if math.isnan(share) else f"\n({share:.0%} inside ±1σ, 68% expected)"
        ax.plot(t_line, e_line, color=_EST, lw=0.8, zorder=3, label=f"estimate − truth{extra}")
        if log.smoothed is not None:
            _smoothed(ax, log, label, None, truth=True)
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set(title=f"{label.capitalize()} error", ylabel=f"{label} error ({unit})")
        legend_outside(ax)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since start of log (s)")
    return _save(fig, path)


def _moving_rms(x: Array, window: int) -> Array:
    """Centered RMS over ``window`` samples (NaN-aware; NaN where the window is empty)."""
    ok = np.isfinite(x)
    # np.convolve(mode="same") returns max(len(x), window) values: clamp the window to a
    # log shorter than it
    kernel = np.ones(max(1, min(window, x.size)))
    total = np.convolve(np.where(ok, x * x, 0.0), kernel, mode="same")
    count = np.convolve(ok.astype(np.float64), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(total / count)


def plot_approaches(
    log: LogSeries,
    series: dict[str, EstimateSeries],
    name: str,
    path: Path,
    settle_s: float,
    window_s: float = 2.0,
    *,
    start: Start | None = None,
    note: str = "",
) -> Path:
    """Sliding-window RMS of the position and velocity errors of every approach (log scale).

    ``start`` (how all four started, :func:`~navkf.report.accuracy.common_start`)
    and ``note`` are written under the title.
    """
    plt = pyplot()
    assert log.truth is not None
    fig, axes = plt.subplots(2, 1, figsize=(12, 8), sharex=True, layout="constrained")
    if start is None:
        how = "all four from the configured start"
    elif start.aid_stamp_ns is None:
        how = f"all four from the configured position {start.position_m:.3g} m"
    else:
        how = (
            f"all four from the first aid ({start.position_m:.3g} m at "
            f"{float(log.t_s(start.aid_stamp_ns)):.2f} s) and {start.velocity_mps:g} m/s"
        )
    lines = [
        f"{name}: the four approaches re-run over the same recorded inputs",
        f"{how}",
        "closed loop = the production filter (χ² gating, resets); the others = the seed's "
        "approaches (no gating)",
    ]
    if note:
        lines.append(note)
    fig.suptitle("\n".join(lines), fontsize=11)
    styles: dict[str, dict[str, Any]] = {
        "open_loop": {"lw": 2.2, "alpha": 0.6},
        "closed_loop": {"lw": 1.0, "ls": "--"},
    }
    for approach, est in series.items():
        err = errors_against(est, log.truth)
        t_all = log.t_s(est.stamp_ns)
        step = float(np.median(np.diff(t_all))) if t_all.size > 1 else 1.0
        window = max(1, round(window_s / step)) if step > 0 else 1
        sel = _thin(len(est))
        style = {"lw": 1.0, **styles.get(approach, {})}
        for ax, e in zip(axes, (err.position_m, err.velocity_mps), strict=True):
            ax.plot(
                t_all[sel],
                _moving_rms(e, window)[sel],
                color=APPROACH_COLORS.get(approach),
                label=APPROACH_TITLES.get(approach, approach),
                **style,
            )
    for ax, (label, unit) in zip(axes, (("position", "m"), ("velocity", "m/s")), strict=True):
        ax.set_yscale("log")
        if settle_s > 0:
            ax.axvline(
                settle_s, color="gray", ls=":", lw=1.0, label=f"RMS table from {settle_s:g} s"
            )
        ax.set(
            title=f"{label.capitalize()} error, RMS over a sliding {window_s:g} s window",
            ylabel=f"RMS {label} error ({unit}, log)",
        )
        legend_outside(ax)
        ax.grid(alpha=0.3, which="both")
    axes[-1].set_xlabel("time since start of log (s)")
    return _save(fig, path)


_REFERENCE_COLORS = {DOPPLER: "tab:green"}


def plot_reference(
    log: LogSeries, references: Sequence[Reference], name: str, path: Path, from_s: float
) -> Path:
    """Vertical velocity of navkf beside the autopilot's and the GNSS Doppler's, and differences."""
    plt = pyplot()
    est = log.estimates
    t_est = log.t_s(est.stamp_ns)
    sel = np.arange(t_est.size)[_thin(t_est.size)]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 7), sharex=True, layout="constrained")
    _suptitle(fig, name, "vertical velocity against the vehicle's own references", est)
    t_line, v_line, s_line = break_at_gaps(
        t_est[sel], est.velocity_mps[sel], est.velocity_std_mps[sel]
    )
    _band(top, t_line, v_line, s_line, "±1σ (navkf)")
    top.plot(t_line, v_line, color=_EST, lw=0.9, zorder=3, label="navkf")
    doppler = next((r for r in references if r.label == DOPPLER), None)
    for ref in references:
        t_ref = log.t_s(ref.stamp_ns)
        color = _REFERENCE_COLORS.get(ref.label, "tab:orange")
        style = {"marker": ".", "ms": 3, "lw": 0} if ref is doppler else {"lw": 0.9}
        top.plot(*break_at_gaps(t_ref, ref.velocity_mps), color=color, label=ref.label, **style)
    top.set(title="Vertical velocity", ylabel="velocity (m/s)")
    if doppler is not None:
        t_dop = log.t_s(doppler.stamp_ns)
        diff = at_stamps(est.stamp_ns, est.velocity_mps, doppler.stamp_ns) - doppler.velocity_mps
        bottom.plot(t_dop, diff, ".", color=_EST, ms=3, label="navkf − Doppler")
        for ref in references:
            if ref is doppler:
                continue
            other = at_stamps(ref.stamp_ns, ref.velocity_mps, doppler.stamp_ns)
            bottom.plot(
                t_dop,
                other - doppler.velocity_mps,
                ".",
                color="tab:orange",
                ms=3,
                label=f"{ref.label} − Doppler",
            )
        bottom.axvline(from_s, color="0.5", ls=":", lw=1, label=f"RMS from {from_s:.1f} s")
    else:
        bottom.text(
            0.5, 0.5, "no GNSS Doppler velocity in the log", ha="center", transform=bottom.transAxes
        )
    bottom.axhline(0.0, color="0.6", lw=0.6)
    bottom.set(
        title="Difference from the GNSS Doppler vertical velocity",
        ylabel="m/s",
        xlabel="time since start of log (s)",
    )
    for ax in (top, bottom):
        legend_outside(ax)
        ax.grid(alpha=0.3)
    return _save(fig, path)
