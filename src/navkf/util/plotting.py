"""What ``navkf demo`` and ``navkf report`` figures share: backend, names, colours, legends.

matplotlib is imported on first use (:func:`pyplot`, Agg backend: files only),
so importing this module costs nothing. Legends go outside the axes
(:func:`legend_outside`): a legend drawn inside hides data somewhere on some log.
Titles use one colon at most (``log: what``); approach names are
:data:`APPROACH_TITLES`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = [
    "APPROACH_COLORS",
    "APPROACH_TITLES",
    "DPI",
    "TRUTH_STYLE",
    "legend_outside",
    "pyplot",
    "save",
]

DPI = 110

APPROACH_TITLES = {
    "direct": "Approach 0, direct integration",
    "filtered": "Approach 1, filtered input",
    "open_loop": "Approach 2, open-loop error-state KF",
    "closed_loop": "Approach 3, closed-loop error-state KF",
}
"""The seed's approaches by pipeline name (no colon: titles put one after the log name)."""

APPROACH_COLORS = {
    "direct": "tab:gray",
    "filtered": "tab:purple",
    "open_loop": "tab:green",
    "closed_loop": "tab:blue",
    "raw_aid": "tab:red",
}

TRUTH_STYLE: dict[str, Any] = {"color": "black", "lw": 0.7, "alpha": 0.55, "zorder": 1}
"""Truth: thin and transparent, drawn underneath the estimate it is compared with."""


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def legend_outside(ax: Any, **kwargs: Any) -> Any:
    """The legend of ``ax`` to the right of it, top-aligned (constrained layout makes room)."""
    options: dict[str, Any] = {
        "loc": "upper left",
        "bbox_to_anchor": (1.01, 1.0),
        "borderaxespad": 0.0,
        "fontsize": 8,
    }
    options.update(kwargs)
    return ax.legend(**options)


def save(fig: Any, path: Path) -> Path:
    """Write ``fig`` as PNG and free it."""
    fig.savefig(path, dpi=DPI)
    pyplot().close(fig)
    return path
