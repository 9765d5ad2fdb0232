"""The seed's demonstration: one scenario through all four approaches, figures and a table.

:func:`run_demo` simulates the seed scenario, runs direct integration, filtered
input, open-loop and closed-loop error-state KFs on the *same* samples, and
returns a :class:`DemoResult`; :func:`write_figures` renders the seed's figures
as PNG. RMS errors (:func:`navkf.util.metrics.rms`) are taken after ``settle_s`` so
that start-up transients (the filters' prior) do not dominate.

The open- and closed-loop KFs give the same estimate for this linear model;
what tells them apart is their INS (:class:`InsTrace`): the open-loop INS
integrates the raw accelerometer and drifts without bound while the KF's
error estimate grows with it; the closed-loop INS is corrected at every aid
and stays at the estimate. Figures 05 and 06 show exactly that.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navkf.estimator import APPROACHES, ErrorStateModel, Trajectory, run_arrays
from navkf.estimator.approaches import ClosedLoopKF, OpenLoopKF
from navkf.sim import SimBlock, SimConfig, simulate
from navkf.util.metrics import RmsRow, format_rms_table, rms, write_rms_tables
from navkf.util.plotting import (
    APPROACH_COLORS,
    APPROACH_TITLES,
    TRUTH_STYLE,
    legend_outside,
    pyplot,
)
from navkf.util.plotting import save as save_figure

__all__ = [
    "APPROACH_TITLES",
    "DemoResult",
    "InsTrace",
    "RmsRow",
    "format_table",
    "integrated_accel",
    "lag_s",
    "run_demo",
    "split_scale",
    "write_figures",
    "write_table",
]

Array = NDArray[np.float64]

KF_APPROACHES = ("open_loop", "closed_loop")


@dataclass(frozen=True, slots=True)
class InsTrace:
    """The INS of a KF approach, after each accelerometer index; shape (N,).

    Open loop: ``OpenLoopKF.ins``, which integrates the raw accelerometer and
    is never corrected. Closed loop: the INS is the estimate (corrected at each
    aid). ``before_aid_*`` is the INS just before each aid's correction (NaN at
    indices without an aid), so ``estimate − before`` is what the KF feeds back.
    """

    approach: str
    position_m: Array
    velocity_mps: Array
    before_aid_position_m: Array
    before_aid_velocity_mps: Array


@dataclass(frozen=True, slots=True)
class DemoResult:
    block: SimBlock
    model: ErrorStateModel
    trajectories: dict[str, Trajectory]
    settle_s: float
    rms: list[RmsRow]
    ins: dict[str, InsTrace] = field(default_factory=dict)


def _ins_trace(name: str, block: SimBlock, model: ErrorStateModel, dt_s: float) -> InsTrace:
    """Run a KF approach the way :func:`~navkf.estimator.run_arrays` does, reading its INS."""
    kf: OpenLoopKF | ClosedLoopKF = (
        OpenLoopKF(model) if name == "open_loop" else ClosedLoopKF(model)
    )
    ins: Any = kf.ins if isinstance(kf, OpenLoopKF) else kf
    accel = block.accel_meas_mps2.tolist()
    aid = block.aid_position_m.tolist()
    scheduled = block.aid_mask.tolist()
    std_m = model.position_std_m
    n = len(accel)
    pos = np.empty(n)
    vel = np.empty(n)
    before_p = np.full(n, np.nan)
    before_v = np.full(n, np.nan)
    for k in range(n):
        if k:
            kf.propagate(accel[k], dt_s)
        if scheduled[k]:
            before_p[k] = ins.position_m
            before_v[k] = ins.velocity_mps
            kf.correct(aid[k], std_m)
        pos[k] = ins.position_m
        vel[k] = ins.velocity_mps
    return InsTrace(name, pos, vel, before_p, before_v)


def run_demo(
    duration_s: float = 120.0,
    *,
    seed: int = 0,
    profile: str = "sinusoid",
    aid_rate_hz: float = 1.0,
    discretization: str = "first_order",
    settle_s: float = 20.0,
) -> DemoResult:
    """Simulate and run the four approaches; RMS over ``t ≥ settle_s``."""
    if not 0 <= settle_s < duration_s:
        raise ValueError("settle_s must be in [0, duration_s)")
    config = SimConfig(profile=profile, aid_rate_hz=aid_rate_hz, seed=seed)
    block = simulate(duration_s, config)
    model = ErrorStateModel(
        accel=config.accel,
        position_std_m=config.position_std_m,
        rate_hz=config.rate_hz,
        discretization=discretization,
    )
    dt_s = 1.0 / config.rate_hz
    trajectories = {
        name: run_arrays(name, block.accel_meas_mps2, dt_s, block.aid_position_m, model=model)
        for name in APPROACHES
    }
    window = block.time_s >= settle_s
    rows = []
    for name, tr in trajectories.items():
        rows.append(
            RmsRow(
                name,
                rms((tr.position_m - block.position_m)[window]),
                rms((tr.velocity_mps - block.velocity_mps)[window]),
                rms((tr.accel_bias_mps2 - block.accel_bias_mps2)[window])
                if name in KF_APPROACHES
                else math.nan,
            )
        )
    aided = window & block.aid_mask
    rows.append(
        RmsRow("raw_aid", rms((block.aid_position_m - block.position_m)[aided]), math.nan, math.nan)
    )
    ins = {name: _ins_trace(name, block, model, dt_s) for name in KF_APPROACHES}
    return DemoResult(block, model, trajectories, settle_s, rows, ins)


def format_table(rows: list[RmsRow], settle_s: float) -> str:
    """A Markdown table of the RMS errors (:func:`navkf.util.metrics.format_rms_table`)."""
    return format_rms_table(rows, settle_s)


def write_table(result: DemoResult, out_dir: Path) -> list[Path]:
    """``rms.md`` and ``rms.csv`` in ``out_dir`` (:func:`navkf.util.metrics.write_rms_tables`)."""
    return write_rms_tables(result.rms, result.settle_s, out_dir)


def integrated_accel(trajectory: Trajectory, dt_s: float) -> Array:
    """The acceleration an approach integrated, ``Δv/Δt`` per step (NaN at index 0).

    For ``filtered`` this is the low-passed accelerometer; for ``direct`` the raw one.
    """
    out = np.full(trajectory.velocity_mps.shape, np.nan)
    out[1:] = np.diff(trajectory.velocity_mps) / dt_s
    return out


def lag_s(signal: Array, reference: Array, dt_s: float, max_lag_s: float = 1.0) -> float:
    """Delay of ``signal`` behind ``reference`` [s]: the shift of best correlation, ≥ 0.

    Pearson correlation of the overlapping parts at each shift (a constant
    offset such as the bias does not move the peak); NaN are skipped.
    """
    ok = np.isfinite(signal) & np.isfinite(reference)
    x, r = signal[ok], reference[ok]
    scores = []
    for lag in range(round(max_lag_s / dt_s) + 1):
        a = x[lag:] - np.mean(x[lag:])
        b = r[: r.size - lag] - np.mean(r[: r.size - lag])
        scores.append(float(np.dot(a, b)) / math.sqrt(float(np.dot(a, a) * np.dot(b, b))))
    return float(np.argmax(scores)) * dt_s


def split_scale(values: list[float], ratio: float = 4.0) -> tuple[float, float] | None:
    """Where to break a linear axis: ``(low_max, high_min)`` at the widest ratio gap.

    ``None`` when the finite positive values span less than ``ratio`` between
    neighbours (one linear axis shows them all honestly).
    """
    v = sorted(x for x in values if math.isfinite(x) and x > 0)
    best: tuple[float, float] | None = None
    best_ratio = ratio
    for low, high in itertools.pairwise(v):
        if high / low > best_ratio:
            best, best_ratio = (low, high), high / low
    return best


def write_figures(result: DemoResult, out_dir: Path) -> list[Path]:
    """Render the seed's figures into ``out_dir``; returns the PNG paths (01 … 09)."""
    plt = pyplot()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        paths.append(save_figure(fig, out_dir / name))

    for draw in (_fig_accel, _fig_aid, _fig_direct, _fig_filtered):
        save(*draw(plt, result))
    for name in KF_APPROACHES:
        save(*_fig_ins(plt, result, name))
    for name in KF_APPROACHES:
        save(*_fig_error_bias(plt, result, name))
    save(*_fig_rms(plt, result))
    return paths


def _grid(axes: Any) -> None:
    for ax in np.ravel(axes):
        ax.grid(alpha=0.3)


def _fig_accel(plt: Any, result: DemoResult) -> tuple[Any, str]:
    """01: true acceleration and the measurement (whole run, and a zoom on the noise)."""
    blk = result.block
    t = blk.time_s
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), layout="constrained")
    zoom = t <= min(5.0, float(t[-1]))
    for ax, sel, title in (
        (axes[0], slice(None), "True acceleration and acceleration with noise"),
        (axes[1], zoom, "First 5 s: white noise and bias on the measurement"),
    ):
        ax.plot(t[sel], blk.accel_meas_mps2[sel], color="tab:orange", lw=0.6, label="measured")
        ax.plot(t[sel], blk.accel_mps2[sel], color="black", lw=1.2, label="true")
        ax.set(title=title, xlabel="time (s)", ylabel="acceleration (m/s²)")
        legend_outside(ax)
    _grid(axes)
    return fig, "01_accel.png"


def _fig_aid(plt: Any, result: DemoResult) -> tuple[Any, str]:
    """02: the absolute position measurement."""
    blk = result.block
    t, aid = blk.time_s, blk.aid_mask
    fig, ax = plt.subplots(figsize=(11, 4), layout="constrained")
    ax.plot(t, blk.position_m, color="black", lw=1.0, label="true")
    ax.plot(
        t[aid],
        blk.aid_position_m[aid],
        ".",
        color="tab:red",
        ms=4,
        label=f"position aid\n(σ = {blk.position_std_m:g} m)",
    )
    ax.set(
        title="Absolute position measurement corrupted with noise",
        xlabel="time (s)",
        ylabel="position (m)",
    )
    legend_outside(ax)
    _grid(ax)
    return fig, "02_position_aid.png"


def _fig_direct(plt: Any, result: DemoResult) -> tuple[Any, str]:
    """03: direct integration, velocity and position drift."""
    blk = result.block
    t = blk.time_s
    direct = result.trajectories["direct"]
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True, layout="constrained")
    for ax, est, true, label, unit in (
        (axes[0], direct.velocity_mps, blk.velocity_mps, "velocity", "m/s"),
        (axes[1], direct.position_m, blk.position_m, "position", "m"),
    ):
        ax.plot(t, true, color="black", lw=1.0, label="true")
        ax.plot(t, est, color=APPROACH_COLORS["direct"], lw=1.2, label="directly computed")
        ax.set(
            title=f"Direct integration of the accelerometer, {label}",
            ylabel=f"{label} ({unit})",
        )
        legend_outside(ax)
    axes[1].set_xlabel("time (s)")
    _grid(axes)
    return fig, "03_direct_integration.png"


def _estimate_rows(axes: Any, result: DemoResult, name: str) -> None:
    """Velocity and position estimates (top row of ``axes``) and their errors (bottom row)."""
    blk = result.block
    t = blk.time_s
    tr = result.trajectories[name]
    color = APPROACH_COLORS[name]
    for col, (est, true, label, unit, k) in enumerate(
        (
            (tr.velocity_mps, blk.velocity_mps, "velocity", "m/s", 1),
            (tr.position_m, blk.position_m, "position", "m", 0),
        )
    ):
        ax = axes[0, col]
        ax.plot(t, true, **{**TRUTH_STYLE, "lw": 1.0, "alpha": 0.8}, label="true")
        ax.plot(t, est, color=color, lw=1.0, label="estimate")
        ax.set(title=label.capitalize(), ylabel=f"{label} ({unit})")
        legend_outside(ax)
        ax = axes[1, col]
        sigma = tr.std[:, k]
        if np.isfinite(sigma).all():
            ax.fill_between(t, -sigma, sigma, color=color, alpha=0.15, lw=0, label="±1σ (filter)")
        ax.plot(t, est - true, color=color, lw=0.9, label="estimate − true")
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set(title=f"{label.capitalize()} error", xlabel="time (s)", ylabel=f"error ({unit})")
        legend_outside(ax)


def _fig_filtered(plt: Any, result: DemoResult) -> tuple[Any, str]:
    """04: the filtered input: what the low-pass does to the acceleration, and the drift."""
    blk = result.block
    t = blk.time_s
    dt_s = float(np.median(np.diff(t)))
    tr = result.trajectories["filtered"]
    filtered = integrated_accel(tr, dt_s)
    delay = lag_s(filtered, blk.accel_mps2, dt_s)
    fig, axes = plt.subplots(3, 2, figsize=(13, 10), layout="constrained")
    offset = delay * float(blk.accel_mps2[0])
    fig.suptitle(
        f"{APPROACH_TITLES['filtered']}\nthe low-pass removes noise, not the bias, and delays the "
        f"acceleration by τ = {delay:.2f} s;\nintegrated, the lag leaves a velocity offset "
        f"≈ τ·a(0) = {offset:.2f} m/s that the position integrates (worse than direct)",
        fontsize=12,
    )
    start = min(result.settle_s, max(0.0, float(t[-1]) - 4.0))
    zoom = (t >= start) & (t <= start + 4.0)
    for ax, sel, title in (
        (axes[0, 0], slice(None), "Filtered vs measured acceleration"),
        (axes[0, 1], zoom, f"{start:g}–{start + 4:g} s: the low-pass lags the true acceleration"),
    ):
        ax.plot(
            t[sel],
            blk.accel_meas_mps2[sel],
            color="tab:orange",
            lw=0.5,
            alpha=0.7,
            label="measured",
        )
        ax.plot(t[sel], blk.accel_mps2[sel], color="black", lw=1.0, label="true")
        ax.plot(
            t[sel],
            filtered[sel],
            color=APPROACH_COLORS["filtered"],
            lw=1.4,
            label=f"filtered (1st-order low-pass)\nlags true by {delay:.2f} s",
        )
        ax.set(title=title, xlabel="time (s)", ylabel="acceleration (m/s²)")
        legend_outside(ax)
    _estimate_rows(axes[1:], result, "filtered")
    axes[1, 0].set_xlabel("")
    axes[1, 1].set_xlabel("")
    _grid(axes)
    return fig, "04_filtered.png"


def _fig_ins(plt: Any, result: DemoResult, name: str) -> tuple[Any, str]:
    """05/06: what tells open from closed loop: the INS against the corrected estimate."""
    blk = result.block
    t = blk.time_s
    aid = blk.aid_mask
    tr = result.trajectories[name]
    ins = result.ins[name]
    color = APPROACH_COLORS[name]
    closed = name == "closed_loop"
    fig, axes = plt.subplots(3, 2, figsize=(13, 10), sharex=True, layout="constrained")
    how = (
        "the KF's error estimate is fed back: the INS is corrected at every aid and stays at "
        "the estimate"
        if closed
        else "the INS integrates the raw accelerometer, uncorrected; estimate = INS + KF error "
        "estimate"
    )
    fig.suptitle(f"{APPROACH_TITLES[name]}\n{how}", fontsize=12)
    ins_label = "INS output (= the estimate)" if closed else "INS output (uncorrected)"
    for col, (est, ins_out, before, true, sigma, label, unit) in enumerate(
        (
            (
                tr.position_m,
                ins.position_m,
                ins.before_aid_position_m,
                blk.position_m,
                tr.std[:, 0],
                "position",
                "m",
            ),
            (
                tr.velocity_mps,
                ins.velocity_mps,
                ins.before_aid_velocity_mps,
                blk.velocity_mps,
                tr.std[:, 1],
                "velocity",
                "m/s",
            ),
        )
    ):
        ax = axes[0, col]
        ax.plot(t, true, **{**TRUTH_STYLE, "lw": 1.0, "alpha": 0.8}, label="true")
        ax.plot(
            t, ins_out, color="tab:orange", lw=3.0 if closed else 1.2, alpha=0.6, label=ins_label
        )
        ax.plot(t, est, color=color, lw=0.9, label="estimate")
        ax.set(title=f"{label.capitalize()}: INS output and estimate", ylabel=f"{label} ({unit})")
        legend_outside(ax)

        ax = axes[1, col]
        ins_err = ins_out - true
        ax.plot(
            t,
            ins_err,
            color="tab:orange",
            lw=3.0 if closed else 1.2,
            alpha=0.6,
            label=f"INS − true (max |·| {np.nanmax(np.abs(ins_err)):.3g} {unit})",
        )
        ax.fill_between(t, -sigma, sigma, color=color, alpha=0.2, lw=0, label="±1σ (filter)")
        err = est - true
        ax.plot(
            t,
            err,
            color=color,
            lw=0.8,
            label=f"estimate − true (max |·| {np.max(np.abs(err)):.3g} {unit})",
        )
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set(title=f"{label.capitalize()} errors", ylabel=f"error ({unit})")
        legend_outside(ax)

        ax = axes[2, col]
        if closed:
            jump = (est - before)[aid]
            ax.vlines(t[aid], 0.0, jump, color=color, lw=1.0)
            ax.plot(
                t[aid],
                jump,
                ".",
                color=color,
                ms=4,
                label=f"fed back at each aid\n(max |·| {np.max(np.abs(jump)):.3g} {unit}, 0 "
                "between)",
            )
            title = f"{label.capitalize()} correction (estimate − INS before the aid)"
        else:
            gap = est - ins_out
            ax.plot(
                t,
                gap,
                color=color,
                lw=1.0,
                label=f"KF error estimate\n(max |·| {np.max(np.abs(gap)):.3g} {unit})",
            )
            title = f"{label.capitalize()} correction, never fed back"
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set(title=title, xlabel="time (s)", ylabel=f"correction ({unit})")
        legend_outside(ax)
    _grid(axes)
    index = 5 if name == "open_loop" else 6
    return fig, f"{index:02d}_{name}.png"


def _fig_error_bias(plt: Any, result: DemoResult, name: str) -> tuple[Any, str]:
    """07/08: position error against the aid's, and the bias estimate with ±1σ over truth."""
    blk = result.block
    t = blk.time_s
    aid = blk.aid_mask
    tr = result.trajectories[name]
    color = APPROACH_COLORS[name]
    fig, axes = plt.subplots(2, 1, figsize=(11, 7.5), sharex=True, layout="constrained")
    same = (
        "(the same estimate as approach 3 for this linear model: the INS differs, see figure 05)"
        if name == "open_loop"
        else "(the same estimate as approach 2 for this linear model: the INS differs, see 06)"
    )
    fig.suptitle(f"{APPROACH_TITLES[name]}, position error and bias estimate\n{same}", fontsize=12)
    ax = axes[0]
    ax.plot(
        t[aid],
        (blk.aid_position_m - blk.position_m)[aid],
        ".",
        color=APPROACH_COLORS["raw_aid"],
        ms=4,
        zorder=1,
        label="error in position\nmeasurement (aid − true)",
    )
    ax.fill_between(
        t, -tr.std[:, 0], tr.std[:, 0], color=color, alpha=0.2, lw=0, label="±1σ (filter)"
    )
    ax.plot(
        t,
        tr.position_m - blk.position_m,
        color=color,
        lw=1.2,
        label="error in estimated\nposition (KF)",
    )
    ax.axhline(0.0, color="black", lw=0.6)
    ax.set(title="Position error", ylabel="position error (m)")
    legend_outside(ax)
    ax = axes[1]
    ax.plot(t, blk.accel_bias_mps2, **TRUTH_STYLE, label="true bias")
    ax.fill_between(
        t,
        tr.accel_bias_mps2 - tr.std[:, 2],
        tr.accel_bias_mps2 + tr.std[:, 2],
        color=color,
        alpha=0.25,
        lw=0,
        zorder=2,
        label="±1σ (filter)",
    )
    ax.plot(t, tr.accel_bias_mps2, color=color, lw=1.6, zorder=3, label="estimated bias")
    ax.set(title="Accelerometer bias", xlabel="time (s)", ylabel="bias (m/s²)")
    legend_outside(ax)
    _grid(axes)
    index = 7 if name == "open_loop" else 8
    return fig, f"{index:02d}_{name}_error_bias.png"


def _fig_rms(plt: Any, result: DemoResult) -> tuple[Any, str]:
    """09: RMS of position, velocity and bias errors per way, dots on linear (broken) axes."""
    rows = result.rms
    blk = result.block
    window = blk.time_s >= result.settle_s
    fig = plt.figure(figsize=(14, 4.2), layout="constrained")
    fig.suptitle(
        f"RMS error for t ≥ {result.settle_s:g} s (linear axes; a break // skips empty range)",
        fontsize=12,
    )
    panels = fig.subfigures(1, 3, width_ratios=(1.5, 1.0, 1.0))
    bias_reference = rms(blk.accel_bias_mps2[window])
    for panel, (title, unit, digits, key, reference) in zip(
        panels,
        (
            ("Position", "m", 2, "position_m", None),
            ("Velocity", "m/s", 3, "velocity_mps", None),
            (
                "Accelerometer bias",
                "m/s²",
                4,
                "accel_bias_mps2",
                (bias_reference, f"estimate ≡ 0: {bias_reference:.4f}"),
            ),
        ),
        strict=True,
    ):
        _dot_panel(
            panel,
            [row.name for row in rows],
            [float(getattr(row, key)) for row in rows],
            f"{title} ({unit})",
            digits,
            reference,
        )
    return fig, "09_rms_summary.png"


def _dot_panel(
    panel: Any,
    names: list[str],
    values: list[float],
    title: str,
    digits: int,
    reference: tuple[float, str] | None = None,
) -> None:
    """One dot per way on a linear axis starting at 0, broken at a wide gap."""
    finite = [v for v in values if math.isfinite(v)]
    if reference is not None:
        finite.append(reference[0])
    split = split_scale(finite)
    top = max(finite) if finite else 1.0
    if split is None:
        spans = [(0.0, top * 1.3)]
    else:
        low, high = split
        high_span = max(top - high, 0.05 * top)
        spans = [(0.0, low * 1.45), (high - 0.35 * high_span, top + 0.45 * high_span)]
    axes = panel.subplots(1, len(spans), sharey=True, squeeze=False)[0]
    panel.suptitle(title, fontsize=11)
    y = np.arange(len(names))[::-1]
    for i, (ax, span) in enumerate(zip(axes, spans, strict=True)):
        for yi, name, value in zip(y, names, values, strict=True):
            if not math.isfinite(value):
                if i == 0:
                    ax.text(0.02 * span[1], yi, "no value", va="center", color="gray", fontsize=8)
                continue
            ax.hlines(yi, span[0], span[1], color="0.85", lw=0.8, zorder=0)
            if span[0] <= value <= span[1]:
                ax.plot(value, yi, "o", color=APPROACH_COLORS.get(name, "black"), ms=7)
                ax.annotate(
                    f"{value:.{digits}f}",
                    (value, yi),
                    xytext=(6, 5),
                    textcoords="offset points",
                    fontsize=8,
                )
        if reference is not None and span[0] <= reference[0] <= span[1]:
            ax.axvline(reference[0], color="black", ls="--", lw=0.8)
            ax.annotate(
                reference[1],
                (reference[0], y[-1] - 0.9),
                xytext=(-4, 0),
                textcoords="offset points",
                fontsize=7,
                ha="right",
                va="center",
            )
        ax.set_xlim(*span)
        ax.set_ylim(y[-1] - (1.4 if reference is not None else 0.6), y[0] + 0.6)
        ax.grid(alpha=0.3, axis="x")
    axes[0].set_yticks(y, names)
    if len(axes) == 2:  # the break: hide the facing spines and draw // marks
        axes[0].spines["right"].set_visible(False)
        axes[1].spines["left"].set_visible(False)
        axes[1].tick_params(left=False)
        marks: dict[str, Any] = {
            "marker": [(-0.5, -1.0), (0.5, 1.0)],
            "markersize": 10,
            "linestyle": "none",
            "color": "black",
            "mec": "black",
            "mew": 1,
            "clip_on": False,
        }
        axes[0].plot([1, 1], [0, 1], transform=axes[0].transAxes, **marks)
        axes[1].plot([0, 0], [0, 1], transform=axes[1].transAxes, **marks)
