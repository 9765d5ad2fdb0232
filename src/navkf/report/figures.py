"""The report's figures (matplotlib, Agg backend), one function per PNG.

Every figure has a title naming the log and the approach, axis labels with
units and a legend. Long logs are thinned for drawing only (at most
``MAX_POINTS`` points per line; statistics use every sample).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navkf.demo import APPROACH_TITLES
from navkf.report.accuracy import errors_against
from navkf.report.series import EstimateSeries, LogSeries

__all__ = [
    "MAX_POINTS",
    "plot_approaches",
    "plot_errors",
    "plot_innovations",
    "plot_states",
    "plot_status",
]

Array = NDArray[np.float64]

MAX_POINTS = 20_000
DPI = 110
NIS_95 = (0.000982, 5.024)
"""Two-sided 95 % bounds of χ² with 1 degree of freedom (one scalar aid per NIS)."""

_EST = "tab:blue"
_AID = "tab:red"
_TRUTH = {"color": "black", "lw": 1.0, "label": "truth"}
_HEALTH_COLORS = {
    "initializing": "tab:gray",
    "ok": "tab:green",
    "degraded": "tab:orange",
    "dead_reckoning": "tab:red",
    "invalid": "black",
}
_APPROACH_COLORS = {
    "direct": "tab:gray",
    "filtered": "tab:purple",
    "open_loop": "tab:green",
    "closed_loop": "tab:blue",
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _thin(n: int) -> slice:
    return slice(None, None, max(1, math.ceil(n / MAX_POINTS)))


def _title(est: EstimateSeries) -> str:
    return APPROACH_TITLES.get(est.approach, est.approach)


def _save(fig: Any, path: Path) -> Path:
    plt = _pyplot()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _band(ax: Any, t: Array, center: Array, sigma: Array, label: str) -> None:
    if np.isfinite(sigma).any():
        ax.fill_between(
            t, center - sigma, center + sigma, color=_EST, alpha=0.25, lw=0, label=label
        )


def _inside(err: Array, sigma: Array) -> float:
    ok = np.isfinite(err) & np.isfinite(sigma)
    return float(np.mean(np.abs(err[ok]) <= sigma[ok])) if ok.any() else math.nan


def _window(t: Array, span: tuple[float, float] | None) -> NDArray[np.bool_]:
    if span is None:
        return np.ones(t.shape, dtype=bool)
    return (t >= span[0]) & (t <= span[1])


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
    plt = _pyplot()
    est = log.estimates
    t_est = log.t_s(est.stamp_ns)
    keep = _window(t_est, span_s)
    sel = np.flatnonzero(keep)[_thin(int(keep.sum()))]
    t = t_est[sel]
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True, layout="constrained")
    how = " (replayed in memory: the log holds no estimates)" if replayed else ""
    what = (
        "estimates with ±1σ" if est.has_std else "estimates (this approach has no covariance: no σ)"
    )
    zoom = "" if span_s is None else f", {span_s[0]:g}–{span_s[1]:g} s"
    fig.suptitle(f"{name}: {_title(est)} — {what}{zoom}{how}", fontsize=12)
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
            ax.plot(t_truth[tsel], true[tsel], **_TRUTH)
        if key == "position_m" and log.aid_stamp_ns.size:
            t_aid = log.t_s(log.aid_stamp_ns)
            akeep = _window(t_aid, span_s)
            asel = np.flatnonzero(akeep)[_thin(int(akeep.sum()))]
            ax.plot(
                t_aid[asel], log.aid_position_m[asel], ".", color=_AID, ms=3, label="position aid"
            )
        _band(ax, t, value[sel], sigma[sel], "±1σ (filter)")
        ax.plot(t, value[sel], color=_EST, lw=0.9, label="estimate")
        title = label.capitalize()
        if key == "bias" and not est.has_std:
            title += " (not estimated by this approach: 0 by construction)"
        ax.set(title=title, ylabel=f"{label} ({unit})")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since start of log (s)")
    return _save(fig, path)


def plot_innovations(log: LogSeries, name: str, path: Path) -> Path:
    """Aid innovations with ±√S and the NIS with its 95 % χ² bounds."""
    plt = _pyplot()
    inn = log.innovations
    t = log.t_s(inn.stamp_ns)
    has_s = bool(np.isfinite(inn.innovation_std_m).any())
    rows = 2 if has_s else 1
    fig, axes = plt.subplots(
        rows, 1, figsize=(11, 3.6 * rows + 0.6), sharex=True, layout="constrained", squeeze=False
    )
    fig.suptitle(f"{name}: {_title(log.estimates)} — position aid innovations", fontsize=12)
    ax = axes[0, 0]
    sd = inn.innovation_std_m
    if has_s:
        ax.fill_between(t, -sd, sd, color=_EST, alpha=0.2, lw=0, step="mid", label="±√S")
        share = _inside(inn.innovation_m, sd)
        label = f"aid − predicted position ({share:.0%} inside ±√S; 68% expected)"
        ax.set_title("Innovation z = aid − p̂⁻ (prediction just before the aid)")
    else:
        label = "aid − estimate (the approach has no covariance: no √S)"
        ax.set_title("Aid − estimate")
    ax.plot(t, inn.innovation_m, ".", color=_AID, ms=3, label=label)
    ax.axhline(0.0, color="black", lw=0.6)
    ax.set_ylabel("innovation (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    if has_s:
        ax = axes[1, 0]
        nis = inn.nis
        ok = np.isfinite(nis)
        mean = float(np.mean(nis[ok])) if ok.any() else math.nan
        inside = float(np.mean((nis[ok] >= NIS_95[0]) & (nis[ok] <= NIS_95[1]))) if ok.any() else 0
        ax.plot(t, nis, ".", color=_EST, ms=3, label=f"NIS = z²/S ({inside:.0%} inside 95% bounds)")
        window = 20
        if ok.sum() >= window:
            kernel = np.ones(window) / window
            running = np.convolve(np.where(ok, nis, 0.0), kernel, mode="same")
            ax.plot(t, running, color="tab:orange", lw=1.2, label=f"running mean ({window} aids)")
        ax.axhline(1.0, color="black", lw=0.8, label=f"expected mean 1 (measured {mean:.2f})")
        for bound in NIS_95:
            ax.axhline(bound, color="gray", ls="--", lw=0.8)
        ax.plot([], [], color="gray", ls="--", lw=0.8, label="χ²(1) 95% bounds")
        top = float(np.nanpercentile(nis, 99)) if ok.any() else NIS_95[1]
        ax.set_ylim(0.0, max(top, NIS_95[1]) * 1.15)
        ax.set(title="Normalized innovation squared", ylabel="NIS (dimensionless)")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time since start of log (s)")
    return _save(fig, path)


_PROBLEM_WORDS = (
    "rejected",
    "reset",
    "reinit",
    "drop",
    "error",
    "ignored",
    "late",
    "early",
    "timeout",
    "lost",
    "buffered",
    "initialized",
    "invalid",
    "gap",
)


def _interesting(counter: str) -> bool:
    """Aids accepted (context) and counters of things that went wrong; not traffic volumes."""
    return counter == "aid_accepted" or any(word in counter for word in _PROBLEM_WORDS)


def plot_status(log: LogSeries, name: str, path: Path) -> Path:
    """Health of each estimate over time, and the status counters that moved."""
    plt = _pyplot()
    est = log.estimates
    fig, axes = plt.subplots(
        2, 1, figsize=(11, 6.5), sharex=True, layout="constrained", height_ratios=(1, 2)
    )
    fig.suptitle(f"{name}: {_title(est)} — health and counters", fontsize=12)
    ax = axes[0]
    states = [s for s in _HEALTH_COLORS if s in set(est.status)] + sorted(
        set(est.status) - set(_HEALTH_COLORS)
    )
    t = log.t_s(est.stamp_ns)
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
            share = float(np.mean(codes == row))
            ax.broken_barh(
                spans,
                (row - 0.4, 0.8),
                color=_HEALTH_COLORS.get(state, "tab:brown"),
                label=f"{state} ({share:.1%} of estimates)",
            )
    ax.set_yticks(range(len(states)), states)
    ax.set_ylim(-0.6, max(len(states), 1) - 0.4)
    ax.set_title("Estimate health (status field of each estimate)")
    ax.legend(loc="upper right", fontsize=8, ncols=min(len(states), 3) or 1)
    ax.grid(alpha=0.3, axis="x")
    ax = axes[1]
    statuses = log.statuses
    names = sorted({k for s in statuses for k, v in s.counters.items() if v and _interesting(k)})
    if statuses and names:
        ts = log.t_s(np.asarray([s.stamp_ns for s in statuses], dtype=np.int64))
        for key in names:
            values = [s.counters.get(key, 0) for s in statuses]
            ax.step(ts, values, where="post", lw=1.2, label=f"{key} (final {values[-1]})")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.legend(loc="upper left", fontsize=8, ncols=2)
        ax.set_title("Counters from /navkf/status (cumulative): aids accepted and every problem")
    else:
        ax.text(
            0.5,
            0.5,
            "no status messages with non-zero counters",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
        ax.set_title("Counters from /navkf/status")
    ax.set(xlabel="time since start of log (s)", ylabel="count (symlog scale)")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_errors(log: LogSeries, name: str, path: Path) -> Path:
    """Estimate − truth for position, velocity and bias, with the filter's ±1σ."""
    plt = _pyplot()
    est = log.estimates
    assert log.truth is not None
    err = errors_against(est, log.truth)
    sel = _thin(len(est))
    t = log.t_s(est.stamp_ns)[sel]
    fig, axes = plt.subplots(3, 1, figsize=(11, 9), sharex=True, layout="constrained")
    fig.suptitle(f"{name}: {_title(est)} — errors against simulator truth", fontsize=12)
    rows = (
        ("position", "m", err.position_m, est.position_std_m),
        ("velocity", "m/s", err.velocity_mps, est.velocity_std_mps),
        ("accelerometer bias", "m/s²", err.accel_bias_mps2, est.accel_bias_std_mps2),
    )
    for ax, (label, unit, e, sigma) in zip(axes, rows, strict=True):
        _band(ax, t, np.zeros_like(t), sigma[sel], "±1σ (filter)")
        share = _inside(e, sigma)
        extra = "" if math.isnan(share) else f" ({share:.0%} inside ±1σ; 68% expected)"
        ax.plot(t, e[sel], color=_EST, lw=0.8, label=f"estimate − truth{extra}")
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set(title=f"{label.capitalize()} error", ylabel=f"{label} error ({unit})")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time since start of log (s)")
    return _save(fig, path)


def _moving_rms(x: Array, window: int) -> Array:
    """Centered RMS over ``window`` samples (NaN-aware; NaN where the window is empty)."""
    ok = np.isfinite(x)
    kernel = np.ones(window)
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
) -> Path:
    """Sliding-window RMS of the position and velocity errors of every approach (log scale)."""
    plt = _pyplot()
    assert log.truth is not None
    fig, axes = plt.subplots(2, 1, figsize=(11, 7.5), sharex=True, layout="constrained")
    fig.suptitle(f"{name}: the four approaches over the same recorded inputs", fontsize=12)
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
                color=_APPROACH_COLORS.get(approach),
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
        ax.legend(loc="upper left", fontsize=8)
        ax.grid(alpha=0.3, which="both")
    axes[-1].set_xlabel("time since start of log (s)")
    return _save(fig, path)
