"""What ``navkf tune`` prints, writes (a ``[filter]`` TOML) and plots."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from navkf.config.toml import dump_toml
from navkf.core.samples import AID_KINDS
from navkf.tune.fit import Z95, Fitted, TuneResult
from navkf.tune.likelihood import LogEval
from navkf.tune.params import TAIL_PARAM
from navkf.util.plotting import legend_outside, pyplot, save

__all__ = ["coverage", "describe", "filter_toml", "plot"]

PROFILE_FIGURE = "likelihood_profiles.png"
INNOVATION_FIGURE = "innovations.png"


def _sig(value: float) -> float:
    return float(f"{value:.4g}")


def _value(f: Fitted) -> str:
    unit = f" {f.param.unit}" if f.param.unit else ""
    if not f.identifiable:
        scaled = " × the σ factor" if f.value != f.prior else ""
        return f"{f.value:.4g}{unit} (prior kept{scaled}: unidentifiable, {f.why})"
    return (
        f"{f.value:.4g}{unit} (95 % CI {f.low:.4g} – {f.high:.4g}; prior {f.prior:.4g})" + _tails(f)
    )


def _tails(f: Fitted) -> str:
    """What a fitted tail weight means, in words."""
    if f.param is not TAIL_PARAM:
        return ""
    if f.value <= 0.0:
        return ": Gaussian innovations"
    return f": Student-t innovations, {1.0 / f.value:.3g} degrees of freedom"


def coverage(e: LogEval) -> tuple[int, float, float]:
    """(held-out fixes, share within 1σ, share within 3σ) over every aid kind of a log."""
    n = sum(e.held_out.values())
    if not n:
        return 0, math.nan, math.nan
    return n, sum(e.within_1.values()) / n, sum(e.within_3.values()) / n


def _pct(share: float) -> str:
    return "n/a" if math.isnan(share) else f"{share:.0%}"


def describe(result: TuneResult) -> str:
    """The result for people: every value with its interval, likelihoods, coverage per log."""
    lines = []
    width = max(len(f.param.key) for f in result.fitted)
    for f in result.fitted:
        lines.append(f"  {f.param.key:<{width}}  {_value(f)}")
    if result.sigma_factor != 1.0:
        lines.append(f"  {_factor_text(result)}")
    n_fused = sum(sum(e.fused.values()) for e in result.after)
    lines.append(
        f"  log-likelihood {-result.nll_before:.2f} -> {-result.nll_after:.2f} "
        f"({n_fused} aids fused; {result.evaluations} likelihood evaluations, "
        f"{result.evaluations * len(result.logs)} filter runs)"
    )
    lines.append(
        "  held-out aids (every fifth fix, not fused) within 1σ / 3σ, before -> after "
        "(68 % / 99.7 % ideal):"
    )
    for log, b, a in zip(result.logs, result.before, result.after, strict=True):
        n, b1, b3 = coverage(b)
        _, a1, a3 = coverage(a)
        kinds = "+".join(k for k in AID_KINDS if a.held_out[k])
        lines.append(
            f"    {log.path}: {_pct(b1)} / {_pct(b3)} -> {_pct(a1)} / {_pct(a3)} "
            f"({n} {kinds or 'aid'} fixes)"
        )
    return "\n".join(lines)


def _factor_text(result: TuneResult) -> str:
    return (
        f"σ written × {result.sigma_factor:.4g} (VRW, bias instability, std_scale): the 68 % "
        "half-width of the Student-t innovations over their scale, so that 68 % fall within "
        "1σ; the filter's gain is the fit's"
    )


def filter_toml(result: TuneResult) -> str:
    """A ``[filter]`` table ``navkf run --config`` and ``navkf replay --config`` take."""
    table: dict[str, Any] = {}
    for f in result.fitted:
        if not f.param.in_filter:
            continue
        node = table
        for part in f.param.path[:-1]:
            node = node.setdefault(part, {})
        node[f.param.path[-1]] = _sig(f.value)
    header = [
        f"# navkf tune {' '.join(log.path for log in result.logs)}",
        f"# log-likelihood {-result.nll_before:.2f} (prior) -> {-result.nll_after:.2f} (tuned), "
        f"{result.evaluations} evaluations",
    ]
    for f in result.fitted:
        if f.identifiable and not f.param.in_filter:
            # the likelihood's own: no [filter] key, but it says what the σ above mean
            header.append(
                f"# {f.param.key} {f.value:.4g} (95 % CI {f.low:.4g} – {f.high:.4g}){_tails(f)}"
            )
        elif f.identifiable:
            header.append(f"# {f.param.key} 95 % CI {f.low:.4g} – {f.high:.4g}")
        else:
            header.append(f"# {f.param.key}: unidentifiable from these logs, prior kept")
    if result.sigma_factor != 1.0:
        header.append(f"# {_factor_text(result)}")
    return "\n".join(header) + "\n" + dump_toml({"filter": table})


def plot(result: TuneResult, out_dir: Path) -> list[Path]:
    """The likelihood profile of each parameter; the innovations before/after."""
    return [_plot_profiles(result, out_dir), _plot_innovations(result, out_dir)]


def _plot_profiles(result: TuneResult, out_dir: Path) -> Path:
    plt = pyplot()
    fitted = result.fitted
    cols = min(3, len(fitted))
    rows = math.ceil(len(fitted) / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.2 * cols, 3.2 * rows), layout="constrained", squeeze=False
    )
    for ax, f in zip(axes.flat, fitted, strict=False):
        key = f.param.key
        values, nll = result.profiles.get(key, ([], []))
        if values:
            best = min(nll)
            ax.plot(values, np.array(nll) - best, "o-", color="tab:blue", ms=4, label="NLL profile")
        curv = result.hessian_diag.get(key)
        # the profile is the likelihood's: drawn about its optimum, before any σ factor
        best_value = f.optimum if math.isfinite(f.optimum) else f.value
        ratio = f.value / best_value if best_value else 1.0
        if curv is not None and values:
            xs = np.linspace(min(values), max(values), 100)
            x0 = f.param.to_x(best_value)
            dx = np.array([f.param.to_x(v) for v in xs]) - x0
            ax.plot(xs, 0.5 * curv * dx**2, "--", color="tab:orange", label="Hessian (quadratic)")
        ax.axhline(0.5 * Z95**2, color="gray", lw=0.8, ls=":", label="95 % (ΔNLL 1.92)")
        ax.axvline(
            best_value,
            color="tab:green",
            lw=1.0,
            label="optimum" if f.identifiable else "prior kept",
        )
        if f.identifiable:
            low, high = f.low / ratio, f.high / ratio
            ax.axvspan(low, high, color="tab:green", alpha=0.12, label="95 % interval")
        if f.param.log:
            ax.set_xscale("log")
            ticker = plt.matplotlib.ticker
            ax.xaxis.set_major_formatter(ticker.FormatStrFormatter("%.3g"))
            ax.xaxis.set_minor_formatter(ticker.NullFormatter())
            ax.xaxis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.set_xlabel(f"{key} [{f.param.unit}]" if f.param.unit else key)
        ax.set_ylabel("NLL - min")
        ax.set_title(key + ("" if f.identifiable else " (unidentifiable)"), fontsize=9)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(fitted) :]:
        ax.set_visible(False)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=5, fontsize=8)
    fig.suptitle(
        f"likelihood profiles, {len(result.logs)} log(s), others at the optimum", fontsize=10
    )
    return save(fig, out_dir / PROFILE_FIGURE)


def _plot_innovations(result: TuneResult, out_dir: Path) -> Path:
    plt = pyplot()
    n = len(result.logs)
    fig, axes = plt.subplots(n, 2, figsize=(11, 2.8 * n), layout="constrained", squeeze=False)
    for row, (log, b, a) in enumerate(zip(result.logs, result.before, result.after, strict=True)):
        for col, (e, label) in enumerate(((b, "prior"), (a, "tuned"))):
            ax = axes[row][col]
            if not e.innovations:
                continue
            t0 = e.innovations[0][0]
            for code, kind in enumerate(AID_KINDS):
                rows = [(t, nu, s) for t, k, nu, s in e.innovations if k == code]
                if not rows:
                    continue
                t = (np.array([r[0] for r in rows]) - t0) / 1e9
                nu = np.array([r[1] for r in rows])
                sd = np.sqrt(np.array([r[2] for r in rows]))
                ax.plot(t, nu, ".", ms=2, label=f"{kind} ν")
                ax.plot(t, sd, color="black", lw=0.7, label="±√S")
                ax.plot(t, -sd, color="black", lw=0.7)
            z2 = np.array([nu * nu / s for _, _, nu, s in e.innovations])
            _, w1, _ = coverage(e)
            ax.set_title(
                f"{Path(log.path).name}: {label}, NIS mean {z2.mean():.2f}, held-out 1σ {_pct(w1)}",
                fontsize=9,
            )
            ax.set_xlabel("time [s]")
            ax.set_ylabel("innovation")
            ax.grid(True, alpha=0.3)
            if row == 0 and col == 1:
                legend_outside(ax)
    return save(fig, out_dir / INNOVATION_FIGURE)
