"""The range of every numeric setting, in one table, and the one check that applies it.

Every config dataclass (:class:`~navkf.estimator.model.AccelErrorModel`,
:class:`~navkf.estimator.model.ErrorStateModel`,
:class:`~navkf.estimator.config.NavigatorConfig`,
:class:`~navkf.core.pipeline.PipelineConfig`, the ``[filter]`` datasheet, the
``sim`` and ``mcap`` driver options, ``[log]`` and ``[bus]``) validates its
numeric fields with :func:`check_fields` against :data:`RANGES`; the TOML
readers turn the ``ValueError`` into one config problem per key, and
``docs/service.md`` shows the same :meth:`Range.text` in its key tables (a test
keeps the two equal).

Why bounds and not just "finite and > 0": a value that is finite but absurd
(``max_dead_reckoning_s = 1e300``, ``vrw_mg_per_rthz = 1e200``) passed
validation and then overflowed inside the filter. Each bound below is the edge
of what the quantity can physically mean for this estimator, with margin;
``inf`` is accepted only where it means "never" (a timeout that never fires,
a limit that never rejects), for every such key alike. A key is named after
its quantity and unit everywhere it appears (``position_std_m`` is an aid σ in
``[filter]`` and in the simulator), so one name has one range.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

__all__ = ["RANGES", "Range", "check", "check_fields", "problem"]


@dataclass(frozen=True, slots=True)
class Range:
    """``low`` .. ``high`` in ``unit``; ``never``: ``inf`` is also accepted and means never."""

    low: float
    high: float
    unit: str = ""
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    never: bool = False
    never_means: str = "never"

    def text(self) -> str:
        """The range for people: ``> 0 and <= 86400 s, or inf (never)``."""
        low = f"{'>' if self.low_open else '>='} {_num(self.low)}"
        high = f"{'<' if self.high_open else '<='} {_num(self.high)}"
        unit = f" {self.unit}" if self.unit else ""
        kind = "an integer " if self.integer else ""
        out = f"{kind}{low} and {high}{unit}"
        return out + (f", or inf ({self.never_means})" if self.never else "")

    def problem(self, value: Any) -> str | None:
        """Why ``value`` is out of range (``None`` if it is in)."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"must be {self.text()}, got {type(value).__name__} {value!r}"
        if self.integer and not isinstance(value, int):
            return f"must be {self.text()}, got {value!r}"
        if self.never and value == math.inf:
            return None
        ok = not math.isnan(value)
        ok = ok and (value > self.low if self.low_open else value >= self.low)
        ok = ok and (value < self.high if self.high_open else value <= self.high)
        return None if ok else f"must be {self.text()}, got {_num(value)}"


def _num(value: float) -> str:
    """``86400``, ``0.001``, ``1e+07``: short, exact enough to state a bound."""
    if isinstance(value, int) and abs(value) < 10**7:
        return str(value)
    return f"{value:g}"


RANGES: dict[str, Range] = {
    # -- accelerometer (datasheet units in TOML; SI in AccelErrorModel) --------------------------
    # navigation grade ~0.01 mg/√Hz to the worst consumer MEMS; 1 g/√Hz is no sensor at all
    "vrw_mg_per_rthz": Range(1e-6, 1000.0, "mg/√Hz"),
    "bias_instability_mg": Range(1e-6, 1000.0, "mg"),
    "vrw_mps2_per_rthz": Range(1e-9, 10.0, "m/s²/√Hz"),  # ⊇ the mg range × 1 g
    "bias_instability_mps2": Range(1e-9, 10.0, "m/s²"),
    "gravity_mps2": Range(1.0, 100.0, "m/s²"),  # what "1 g" of a datasheet's mg is
    # the first-order Φ needs T_c > Δt at 100 Hz; beyond ~a day the bias is a constant
    "bias_tau_s": Range(0.01, 1e5, "s", low_open=True),
    # -- model and aids ----------------------------------------------------------------------
    "position_std_m": Range(1e-3, 1e4, "m"),  # 1 mm (motion capture) .. 10 km (a coarse fix)
    "rate_hz": Range(1.0, 10_000.0, "Hz"),
    "filter_rate_hz": Range(1.0, 10_000.0, "Hz"),
    "filtered_cutoff_hz": Range(1e-3, 1000.0, "Hz"),
    "initial_position_std_m": Range(1e-3, 1e6, "m"),
    "initial_velocity_std_mps": Range(1e-6, 1e4, "m/s"),
    "initial_bias_std_mps2": Range(1e-9, 100.0, "m/s²"),  # optional: unset = σ_BI
    # -- robustness (NavigatorConfig) ----------------------------------------------------------
    "nis_gate": Range(1.0, 1e6, never=True, never_means="never reject"),
    "reset_after_rejections": Range(1, 10_000, integer=True),
    "reset_after_s": Range(0.0, 86_400.0, "s", low_open=True, never=True),
    "reset_velocity_std_mps": Range(0.0, 1e4, "m/s"),
    # the history holds max_aid_delay_s of steps: a minute is already 6000 at 100 Hz
    "max_aid_delay_s": Range(0.0, 60.0, "s"),
    "max_aid_lead_s": Range(0.0, 60.0, "s"),
    "max_pending_aids": Range(0, 10_000, integer=True),
    "accel_timeout_s": Range(0.0, 60.0, "s", low_open=True),
    # one filter step may span this; a longer gap is a new timeline in any case
    "max_time_jump_s": Range(0.0, 3600.0, "s", low_open=True),
    "reinit_after_samples": Range(1, 10_000, integer=True),
    "reinit_velocity_std_mps": Range(0.0, 1e4, "m/s", low_open=True),
    "max_abs_accel_mps2": Range(
        0.0, 1e5, "m/s²", low_open=True, never=True, never_means="no limit"
    ),
    "max_abs_position_m": Range(0.0, 1e9, "m", low_open=True, never=True, never_means="no limit"),
    "aid_timeout_s": Range(0.0, 86_400.0, "s", low_open=True, never=True),
    "max_dead_reckoning_s": Range(0.0, 86_400.0, "s", low_open=True, never=True),
    "degraded_hold_s": Range(0.0, 3600.0, "s"),
    "initial_position_m": Range(-1e9, 1e9, "m"),  # optional: unset = from the first aid
    "initial_velocity_mps": Range(-1e4, 1e4, "m/s"),
    "nis_window": Range(1, 100_000, integer=True),
    "max_events": Range(1, 100_000, integer=True),
    "delay_s": Range(0.0, 60.0, "s"),
    "unobserved_accel_std_mps2": Range(1e-3, 1000.0, "m/s²"),
    "std_scale": Range(1e-3, 1e3),
    "adapt_window": Range(0, 100_000, integer=True),
    "window_s": Range(0.05, 60.0, "s"),
    "max_accel_std_mps2": Range(0.0, 100.0, "m/s²", low_open=True),
    "std_mps": Range(1e-4, 100.0, "m/s"),
    "offset_std_m": Range(1e-3, 1e4, "m"),
    "offset_tau_s": Range(1.0, 1e7, "s"),
    # -- sources -------------------------------------------------------------------------------
    "seed": Range(0, 10**18, integer=True),
    "aid_rate_hz": Range(1e-3, 10_000.0, "Hz"),
    "duration_s": Range(0.0, 1e7, "s", low_open=True, never=True, never_means="forever"),
    "aid_latency_s": Range(0.0, 60.0, "s", high_open=True),
    "speed": Range(0.0, 1e6, "× recorded"),  # 0 = unpaced
    # mavlink driver (navkf.drivers.mavlink.options)
    "baud": Range(50, 20_000_000, "baud", integer=True),
    "system_id": Range(0, 255, integer=True),  # 0 = the system carrying the sensor stream
    "accel_scale_mps2_per_lsb": Range(1e-9, 1.0, "m/s² per LSB", low_open=True),
    "max_time_drift_s": Range(0.001, 3600.0, "s"),
    # -- [log], [bus] --------------------------------------------------------------------------
    "rotate_mb": Range(0.001, 1e7, "MB", never=True),
    "rotate_s": Range(1.0, 1e7, "s", never=True),
    "queue_size": Range(1, 10_000_000, integer=True),
    "size": Range(1, 10_000_000, integer=True),
    # -- [ros2] ----------------------------------------------------------------------------------
    "domain_id": Range(0, 232, integer=True),  # ROS_DOMAIN_ID: the range ROS 2 documents
}


def problem(name: str, value: Any) -> str | None:
    """``"<name> must be ..., got ..."`` if ``value`` is out of ``name``'s range, else None."""
    why = RANGES[name].problem(value)
    return None if why is None else f"{name} {why}"


def check(name: str, value: Any) -> None:
    """``ValueError`` naming ``name`` if ``value`` is out of its range (see :data:`RANGES`)."""
    why = problem(name, value)
    if why is not None:
        raise ValueError(why)


def check_fields(obj: Any, names: Iterable[str] | None = None) -> None:
    """:func:`check` each named field of dataclass ``obj`` (default: every one in RANGES).

    A field whose value is ``None`` is an optional setting left unset and is
    not checked. The first field out of range raises.
    """
    if names is None:
        assert is_dataclass(obj)
        names = [f.name for f in fields(obj) if f.name in RANGES]
    for name in names:
        value = getattr(obj, name)
        if value is not None:
            check(name, value)
