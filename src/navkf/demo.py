"""The seed's demonstration: one scenario through all four approaches, figures and a table.

:func:`run_demo` simulates the seed scenario, runs direct integration, filtered
input, open-loop and closed-loop error-state KFs on the *same* samples, and
returns a :class:`DemoResult`; :func:`write_figures` renders the seed's figures
as PNG. RMS errors are taken after ``settle_s`` so that start-up transients
(the filters' prior) do not dominate.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from navkf.estimator import APPROACHES, ErrorStateModel, Trajectory, run_arrays
from navkf.sim import SimBlock, SimConfig, simulate

__all__ = ["APPROACH_TITLES", "DemoResult", "RmsRow", "run_demo", "write_figures", "write_table"]

Array = NDArray[np.float64]

APPROACH_TITLES = {
    "direct": "Approach 0: direct integration",
    "filtered": "Approach 1: filtered input",
    "open_loop": "Approach 2: open-loop error-state KF",
    "closed_loop": "Approach 3: closed-loop error-state KF",
}


@dataclass(frozen=True, slots=True)
class RmsRow:
    """RMS errors of one way after the settling time (NaN where not estimated)."""

    name: str
    position_m: float
    velocity_mps: float
    accel_bias_mps2: float


@dataclass(frozen=True, slots=True)
class DemoResult:
    block: SimBlock
    model: ErrorStateModel
    trajectories: dict[str, Trajectory]
    settle_s: float
    rms: list[RmsRow]


def _rms(x: Array) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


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
    rms = []
    for name, tr in trajectories.items():
        has_bias = name in ("open_loop", "closed_loop")
        rms.append(
            RmsRow(
                name,
                _rms((tr.position_m - block.position_m)[window]),
                _rms((tr.velocity_mps - block.velocity_mps)[window]),
                _rms((tr.accel_bias_mps2 - block.accel_bias_mps2)[window])
                if has_bias
                else math.nan,
            )
        )
    aided = window & block.aid_mask
    rms.append(
        RmsRow(
            "raw_aid", _rms((block.aid_position_m - block.position_m)[aided]), math.nan, math.nan
        )
    )
    return DemoResult(block, model, trajectories, settle_s, rms)


def format_table(rows: list[RmsRow], settle_s: float) -> str:
    """A Markdown table of the RMS errors."""

    def cell(value: float, digits: int) -> str:
        return "—" if math.isnan(value) else f"{value:.{digits}f}"

    lines = [
        f"RMS error for t ≥ {settle_s:g} s",
        "",
        "| way | position (m) | velocity (m/s) | accel bias (m/s²) |",
        "|---|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row.name} | {cell(row.position_m, 3)} | {cell(row.velocity_mps, 3)} "
            f"| {cell(row.accel_bias_mps2, 4)} |"
        )
    return "\n".join(lines)


def write_table(result: DemoResult, out_dir: Path) -> list[Path]:
    """``rms.md`` and ``rms.csv`` in ``out_dir``."""
    md = out_dir / "rms.md"
    md.write_text(format_table(result.rms, result.settle_s) + "\n", encoding="utf-8")
    path_csv = out_dir / "rms.csv"
    with path_csv.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["way", "position_rms_m", "velocity_rms_mps", "accel_bias_rms_mps2"])
        for row in result.rms:
            writer.writerow([row.name, row.position_m, row.velocity_mps, row.accel_bias_mps2])
    return [md, path_csv]


def write_figures(result: DemoResult, out_dir: Path) -> list[Path]:
    """Render the seed's figures into ``out_dir``; returns the PNG paths."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    blk = result.block
    t = blk.time_s
    aid = blk.aid_mask
    paths: list[Path] = []
    truth_style: dict[str, Any] = {"color": "black", "lw": 1.2, "label": "true"}

    def save(fig: object, name: str) -> None:
        path = out_dir / name
        fig.savefig(path, dpi=110)  # type: ignore[attr-defined]
        plt.close(fig)  # type: ignore[arg-type]
        paths.append(path)

    # 1. True acceleration and measured acceleration (whole run, and a zoom on the noise).
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), layout="constrained")
    zoom = t <= min(5.0, float(t[-1]))
    for ax, sel, title in (
        (axes[0], slice(None), "True acceleration and acceleration with noise"),
        (axes[1], zoom, "First 5 s: white noise and bias on the measurement"),
    ):
        ax.plot(t[sel], blk.accel_meas_mps2[sel], color="tab:orange", lw=0.6, label="measured")
        ax.plot(t[sel], blk.accel_mps2[sel], **truth_style)
        ax.set(title=title, xlabel="time (s)", ylabel="acceleration (m/s²)")
        ax.legend(loc="upper right")
        ax.grid(alpha=0.3)
    save(fig, "01_accel.png")

    # 2. Absolute position measurement corrupted with noise.
    fig, ax = plt.subplots(figsize=(10, 4), layout="constrained")
    ax.plot(t, blk.position_m, **truth_style)
    ax.plot(
        t[aid],
        blk.aid_position_m[aid],
        ".",
        color="tab:red",
        ms=4,
        label=f"position aid (σ = {blk.position_std_m:g} m)",
    )
    ax.set(
        title="Absolute position measurement corrupted with noise",
        xlabel="time (s)",
        ylabel="position (m)",
    )
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    save(fig, "02_position_aid.png")

    # 3. Direct integration: velocity and position drift.
    direct = result.trajectories["direct"]
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True, layout="constrained")
    axes[0].plot(t, direct.velocity_mps, color="tab:blue", label="directly computed")
    axes[0].plot(t, blk.velocity_mps, **truth_style)
    axes[0].set(title="Direct integration of the accelerometer: velocity", ylabel="velocity (m/s)")
    axes[1].plot(t, direct.position_m, color="tab:blue", label="directly computed")
    axes[1].plot(t, blk.position_m, **truth_style)
    axes[1].set(
        title="Direct integration of the accelerometer: position",
        xlabel="time (s)",
        ylabel="position (m)",
    )
    for ax in axes:
        ax.legend(loc="upper left")
        ax.grid(alpha=0.3)
    save(fig, "03_direct_integration.png")

    # 4. Approaches 1-3: estimates and their errors (±σ where the filter reports one).
    for index, name in enumerate(("filtered", "open_loop", "closed_loop"), start=4):
        tr = result.trajectories[name]
        fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True, layout="constrained")
        fig.suptitle(APPROACH_TITLES[name], fontsize=13)
        for col, (est, true, label, unit, k) in enumerate(
            (
                (tr.velocity_mps, blk.velocity_mps, "velocity", "m/s", 1),
                (tr.position_m, blk.position_m, "position", "m", 0),
            )
        ):
            ax = axes[0, col]
            ax.plot(t, est, color="tab:blue", label="estimate")
            ax.plot(t, true, **truth_style)
            ax.set(title=label.capitalize(), ylabel=f"{label} ({unit})")
            ax.legend(loc="upper left")
            ax = axes[1, col]
            ax.plot(t, est - true, color="tab:blue", lw=0.9, label="error (estimate − true)")
            sigma = tr.std[:, k]
            if np.isfinite(sigma).all():
                ax.fill_between(
                    t, -sigma, sigma, color="tab:blue", alpha=0.15, label="±1σ (filter)"
                )
            ax.axhline(0.0, color="black", lw=0.6)
            ax.set(
                title=f"{label.capitalize()} error",
                xlabel="time (s)",
                ylabel=f"{label} error ({unit})",
            )
            ax.legend(loc="upper left")
        for ax in axes.flat:
            ax.grid(alpha=0.3)
        save(fig, f"{index:02d}_{name}.png")

    # 5. KF approaches: position error vs aid error, bias estimate vs truth.
    for index, name in enumerate(("open_loop", "closed_loop"), start=7):
        tr = result.trajectories[name]
        fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True, layout="constrained")
        fig.suptitle(APPROACH_TITLES[name] + ": position error and bias estimate", fontsize=13)
        ax = axes[0]
        ax.plot(
            t[aid],
            (blk.aid_position_m - blk.position_m)[aid],
            ".",
            color="tab:red",
            ms=4,
            label="error in position measurement (aid − true)",
        )
        ax.plot(
            t,
            tr.position_m - blk.position_m,
            color="tab:blue",
            label="error in estimated position (KF)",
        )
        ax.fill_between(
            t, -tr.std[:, 0], tr.std[:, 0], color="tab:blue", alpha=0.15, label="±1σ (filter)"
        )
        ax.set(title="Position error", ylabel="position error (m)")
        ax.legend(loc="upper right", fontsize=8)
        ax = axes[1]
        ax.plot(t, tr.accel_bias_mps2, color="tab:blue", label="estimated bias")
        ax.fill_between(
            t,
            tr.accel_bias_mps2 - tr.std[:, 2],
            tr.accel_bias_mps2 + tr.std[:, 2],
            color="tab:blue",
            alpha=0.15,
            label="±1σ (filter)",
        )
        ax.plot(t, blk.accel_bias_mps2, color="black", label="true bias")
        ax.set(title="Accelerometer bias", xlabel="time (s)", ylabel="bias (m/s²)")
        ax.legend(loc="upper right", fontsize=8)
        for ax in axes:
            ax.grid(alpha=0.3)
        save(fig, f"{index:02d}_{name}_error_bias.png")

    # 6. Summary: RMS position error per way (log scale: direct integration is far off).
    rows = [row for row in result.rms if math.isfinite(row.position_m)]
    fig, ax = plt.subplots(figsize=(8, 4), layout="constrained")
    names = [row.name for row in rows]
    values = [row.position_m for row in rows]
    bars = ax.bar(names, values, color=["tab:gray", "tab:gray", "tab:blue", "tab:green", "tab:red"])
    ax.bar_label(bars, fmt="%.2f m")
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set(
        title=f"RMS position error, t ≥ {result.settle_s:g} s", ylabel="RMS error (m), log scale"
    )
    ax.grid(alpha=0.3, axis="y")
    save(fig, "09_rms_summary.png")
    return paths
