"""What ``navkf identify`` prints, writes (a ``[filter]`` TOML) and plots (the Allan deviation)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navkf.config.toml import dump_toml
from navkf.estimator.model import STANDARD_GRAVITY_MPS2
from navkf.identify.allan import CONFIDENCE, FLICKER_FACTOR, ValueCI, gm_avar
from navkf.identify.record import Identification
from navkf.util.plotting import legend_outside, pyplot, save

__all__ = ["ADEV_FIGURE", "describe", "filter_toml", "plot_adev"]

ADEV_FIGURE = "allan_deviation.png"
_MG = 1e-3 * STANDARD_GRAVITY_MPS2  # 1 mg in m/s²


def _sig(value: float) -> float:
    """Four significant digits: the intervals are a few % wide at best."""
    return float(f"{value:.4g}")


def _ci(v: ValueCI, scale: float, unit: str) -> str:
    pct = round(CONFIDENCE * 100)
    return f"{v.value / scale:.4g} {unit} ({pct} % CI {v.low / scale:.4g} – {v.high / scale:.4g})"


def describe(ident: Identification) -> str:
    """The result for people: every number with its interval, and how it was read."""
    fit = ident.fit
    aids = (
        f"{ident.aids} aids spread {ident.aid_spread_m:.3g} m (they report {ident.aid_std_m:.3g} m)"
        if ident.aids >= 2
        else "no position aids in the stretch"
    )
    return "\n".join(
        [
            f"identified {ident.source}: {fit.samples} accelerometer samples at "
            f"{fit.rate_hz:.4g} Hz, {ident.start_s:.3f} – {ident.end_s:.3f} s",
            f"  static: {aids}; Allan deviation fit χ²/dof {fit.misfit:.3g} "
            f"(limit {ident.misfit_limit:.3g}) over {fit.tau_s.size} octaves of τ",
            f"  velocity random walk  {_ci(fit.vrw, _MG, 'mg/√Hz')}: the -½ slope at τ = 1 s",
            f"  bias instability      {_ci(fit.bias_sigma, _MG, 'mg')}: Gauss-Markov σ",
            f"  bias time constant    {_ci(fit.bias_tau_s, 1.0, 's')}: Gauss-Markov T_c",
            f"  flat minimum / {FLICKER_FACTOR}  {_ci(fit.flicker_bi, _MG, 'mg')} at τ = "
            f"{fit.flat_min_tau_s:.3g} s: the datasheet (flicker) convention, not the filter's σ",
        ]
    )


def filter_toml(ident: Identification) -> str:
    """A ``[filter]`` table ``navkf run --config`` and ``navkf replay --config`` take."""
    fit = ident.fit
    table = {
        "filter": {
            "vrw_mg_per_rthz": _sig(fit.vrw.value / _MG),
            "bias_instability_mg": _sig(fit.bias_sigma.value / _MG),
            "bias_tau_s": _sig(fit.bias_tau_s.value),
        }
    }
    pct = round(CONFIDENCE * 100)
    header = [
        f"# navkf identify {ident.source} ({ident.start_s:.3f} – {ident.end_s:.3f} s, "
        f"{fit.samples} samples at {fit.rate_hz:.4g} Hz)",
        f"# vrw_mg_per_rthz {pct} % CI {fit.vrw.low / _MG:.4g} – {fit.vrw.high / _MG:.4g}",
        f"# bias_instability_mg (Gauss-Markov sigma) {pct} % CI "
        f"{fit.bias_sigma.low / _MG:.4g} – {fit.bias_sigma.high / _MG:.4g}",
        f"# bias_tau_s {pct} % CI {fit.bias_tau_s.low:.4g} – {fit.bias_tau_s.high:.4g}",
        f"# flat minimum / {FLICKER_FACTOR} (datasheet convention) "
        f"{fit.flicker_bi.value / _MG:.4g} mg",
    ]
    return "\n".join(header) + "\n" + dump_toml(table)


def plot_adev(ident: Identification, out_dir: Path) -> Path:
    """ADEV (points with their χ² intervals), the fit and its parts, log–log, in mg."""
    fit = ident.fit
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 5.0), layout="constrained")
    tau = fit.tau_s
    dense = np.geomspace(tau[0], tau[-1], 200)
    pct = round(CONFIDENCE * 100)
    ax.errorbar(
        tau,
        fit.adev / _MG,
        yerr=[(fit.adev - fit.adev_low) / _MG, (fit.adev_high - fit.adev) / _MG],
        fmt="o",
        ms=4,
        color="black",
        capsize=2,
        label=f"overlapping ADEV ({pct} % χ² interval)",
    )
    ax.plot(dense, fit.model(dense) / _MG, color="tab:blue", lw=1.6, label="fit: white + GM")
    vrw = fit.vrw.value
    ax.plot(
        dense,
        vrw / np.sqrt(dense) / _MG,
        "--",
        color="tab:green",
        label=f"white noise, slope -½: VRW {vrw / _MG:.3g} mg/√Hz",
    )
    ax.plot([1.0], [vrw / _MG], "s", color="tab:green", ms=7, label="VRW read at τ = 1 s")
    sigma, tc = fit.bias_sigma.value, fit.bias_tau_s.value
    ax.plot(
        dense,
        np.sqrt(gm_avar(dense, sigma, tc)) / _MG,
        "-.",
        color="tab:orange",
        label=f"Gauss-Markov bias: σ {sigma / _MG:.3g} mg, T_c {tc:.3g} s",
    )
    ax.axvline(tc, color="tab:orange", lw=0.8, alpha=0.6, label=f"τ = T_c = {tc:.3g} s")
    flat = fit.flat_min.value
    ax.axhline(flat / _MG, color="tab:red", lw=0.8, ls=":")
    ax.plot(
        [fit.flat_min_tau_s],
        [flat / _MG],
        "v",
        color="tab:red",
        ms=7,
        label=f"flat minimum {flat / _MG:.3g} mg (/0.664 = {fit.flicker_bi.value / _MG:.3g} mg)",
    )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("averaging time τ [s]")
    ax.set_ylabel("Allan deviation [mg]")
    ax.set_title(
        f"{ident.source.name}: {fit.samples} samples at {fit.rate_hz:.4g} Hz "
        f"({ident.start_s:.0f} – {ident.end_s:.0f} s)",
        fontsize=10,
    )
    ax.grid(True, which="both", alpha=0.3)
    legend_outside(ax)
    return save(fig, out_dir / ADEV_FIGURE)
