"""The parameters ``navkf tune`` fits: their ``[filter]`` keys, bounds and coordinates.

The optimiser works in coordinates where a step means the same anywhere: the log of
the positive scales (VRW, bias instability, T_c, an aid's ``std_scale``) and seconds
for an aid's ``delay_s`` (0 is a value it takes: an aid on time). Each parameter's
value lives at a path in the ``[filter]`` table (``("aids", "gps", "std_scale")``) but
one: :data:`TAIL_PARAM`, the weight of the innovations' tails, is the likelihood's own.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["ACCEL_PARAMS", "TAIL_PARAM", "Param", "aid_params", "get_path", "with_values"]


@dataclass(frozen=True, slots=True)
class Param:
    """One fitted parameter."""

    path: tuple[str, ...]
    """Where it lives in the [filter] table."""
    unit: str
    low: float
    high: float
    log: bool
    """Fitted in log coordinates (a positive scale); else linear."""
    step: float
    """Finite-difference step in fitting coordinates."""
    natural_low: bool = False
    """``low`` is a value the parameter really takes (a delay of 0), not a fence."""
    in_filter: bool = True
    """A ``[filter]`` key; else a parameter of the likelihood alone (:data:`TAIL_PARAM`)."""

    @property
    def key(self) -> str:
        return ".".join(self.path)

    def to_x(self, value: float) -> float:
        return math.log(value) if self.log else value

    def from_x(self, x: float) -> float:
        return math.exp(x) if self.log else x

    @property
    def x_bounds(self) -> tuple[float, float]:
        return self.to_x(self.low), self.to_x(self.high)


ACCEL_PARAMS = (
    Param(("vrw_mg_per_rthz",), "mg/√Hz", 0.01, 100.0, True, 1e-4),
    Param(("bias_instability_mg",), "mg", 0.01, 300.0, True, 1e-4),
    Param(("bias_tau_s",), "s", 0.5, 5000.0, True, 1e-4),
)


TAIL_PARAM = Param(("innovation_tail",), "", 0.0, 1.0, False, 1e-3, True, False)
"""``1/ν`` of Student-t innovations: 0 is Gaussian (a value it takes), 1 Cauchy. Real
receivers' fixes have heavy tails (multipath, a jump on a satellite change): a Gaussian
likelihood widens σ until the outliers' ν²/S average 1, which leaves the bulk of the fixes
far inside 1σ; with the tails fitted, σ is the innovations' scale and the outliers weigh
as a t-distribution says they do."""


def aid_params(kind: str, max_delay_s: float) -> tuple[Param, ...]:
    """``std_scale`` and ``delay_s`` of one aid kind (the delay below ``max_aid_delay_s``)."""
    return (
        Param(("aids", kind, "std_scale"), "", 1e-3, 1e3, True, 1e-4),
        Param(("aids", kind, "delay_s"), "s", 0.0, 0.9 * max_delay_s, False, 1e-4, True),
    )


def get_path(table: Mapping[str, Any], path: Sequence[str], default: float) -> float:
    node: Any = table
    for part in path:
        if not isinstance(node, Mapping) or part not in node:
            return default
        node = node[part]
    return float(node)


def with_values(
    table: Mapping[str, Any], params: Sequence[Param], values: Sequence[float]
) -> dict[str, Any]:
    """A deep copy of ``table`` with each ``[filter]`` parameter set to its value."""
    out: dict[str, Any] = copy.deepcopy(dict(table))
    for param, value in zip(params, values, strict=True):
        if not param.in_filter:
            continue
        node = out
        for part in param.path[:-1]:
            node = node.setdefault(part, {})
        node[param.path[-1]] = float(value)
    return out
