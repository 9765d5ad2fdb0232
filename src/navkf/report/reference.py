"""What the vehicle itself said, beside navkf: the autopilot's own estimate and the GNSS Doppler.

A flight log converted by ``navkf log convert`` (or on the fly by ``navkf
report FLIGHT.ulg``) keeps raw topics the estimator never fuses: PX4's EKF2
output (``vehicle_local_position``), ArduPilot's EKF (``XKF1``/``NKF1``) and
the receiver's Doppler velocity. On the vertical channel (``axis`` up or down)
they give what a real flight has in place of truth: the report plots navkf's
vertical velocity with the autopilot's and the Doppler's, and tables the RMS
of each estimator against the Doppler over the same steps.

Times: every reference is stamped with the same sensor clock the importer
gave the inputs (ULog ``timestamp_sample`` or ``timestamp``; DataFlash
``TimeUS``), so navkf's estimate is interpolated at each reference stamp.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import orjson
from numpy.typing import NDArray

from navkf.core.topics import IMPORT_METADATA
from navkf.logs import LogReader
from navkf.report.series import EstimateSeries
from navkf.util.metrics import rms

__all__ = [
    "DOPPLER",
    "Reference",
    "ReferenceRow",
    "at_stamps",
    "format_reference_table",
    "read_references",
    "reference_rows",
]

DOPPLER = "GNSS Doppler"

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class _Spec:
    topic: str
    label: str
    down_field: str  # a NED (down-positive) vertical velocity, m/s
    time_fields: tuple[str, ...]  # µs; the first non-zero one
    at_least: tuple[tuple[str, float], ...] = ()
    equal: tuple[tuple[str, float], ...] = ()


_SPECS = (
    _Spec("/ulog/vehicle_local_position", "PX4 EKF2", "vz", ("timestamp_sample", "timestamp")),
    _Spec("/ulog/vehicle_gps_position", DOPPLER, "vel_d_m_s", ("timestamp",), (("fix_type", 3),)),
    _Spec("/ulog/sensor_gps", DOPPLER, "vel_d_m_s", ("timestamp",), (("fix_type", 3),)),
    _Spec("/dataflash/XKF1", "ArduPilot EKF3", "VD", ("TimeUS",), equal=(("C", 0),)),
    _Spec("/dataflash/NKF1", "ArduPilot EKF2", "VD", ("TimeUS",)),
    _Spec("/dataflash/GPS", DOPPLER, "VZ", ("TimeUS",), (("Status", 3),), (("I", 0),)),
)


@dataclass(frozen=True, slots=True)
class Reference:
    """One reference's vertical velocity along the log's axis (up-positive for ``up``)."""

    label: str
    topic: str
    stamp_ns: NDArray[np.int64]
    velocity_mps: Array


@dataclass(frozen=True, slots=True)
class ReferenceRow:
    """RMS of one estimator's velocity against the Doppler at the Doppler's stamps."""

    estimator: str
    rms_mps: float
    n: int


def _axis_sign(metadata: dict[str, dict[str, str]]) -> float | None:
    """+1 for ``up``, -1 for ``down`` (velocities are NED down), None off the vertical."""
    record = metadata.get(IMPORT_METADATA)
    if record is None:
        return None
    try:
        options = json.loads(record.get("options", "{}"))
    except ValueError:
        options = {}
    axis = options.get("axis", "up") if isinstance(options, dict) else "up"
    return {"up": -1.0, "down": 1.0}.get(axis)


def _keep(doc: dict[str, object], spec: _Spec) -> bool:
    for name, low in spec.at_least:
        value = doc.get(name)
        if not isinstance(value, int | float) or value < low:
            return False
    return all(doc.get(name, value) == value for name, value in spec.equal)


def read_references(path: str | os.PathLike[str]) -> list[Reference]:
    """The references a converted flight log holds on its vertical axis ([] otherwise)."""
    with LogReader(Path(path)) as reader:
        sign = _axis_sign(reader.metadata)
        specs = {s.topic: s for s in _SPECS if s.topic in reader.topics}
        if sign is None or not specs:
            return []
        rows: dict[str, list[tuple[int, float]]] = {topic: [] for topic in specs}
        for topic, _, data in reader.iter_raw(list(specs)):
            spec = specs[topic]
            try:
                doc = orjson.loads(data)
            except orjson.JSONDecodeError:
                continue
            if not isinstance(doc, dict) or not _keep(doc, spec):
                continue
            stamp = next((doc[f] for f in spec.time_fields if doc.get(f)), None)
            value = doc.get(spec.down_field)
            if not isinstance(stamp, int) or not isinstance(value, int | float):
                continue
            if math.isfinite(value):
                rows[topic].append((stamp * 1000, sign * float(value)))
    out = []
    seen: set[str] = set()
    for topic, spec in specs.items():
        if rows[topic] and spec.label not in seen:  # one Doppler (the first GNSS topic found)
            seen.add(spec.label)
            stamps, values = zip(*sorted(rows[topic]), strict=True)
            out.append(
                Reference(
                    spec.label,
                    topic,
                    np.asarray(stamps, dtype=np.int64),
                    np.asarray(values, dtype=np.float64),
                )
            )
    return out


def at_stamps(stamp_ns: NDArray[np.int64], values: Array, at_ns: NDArray[np.int64]) -> Array:
    """``values`` interpolated at ``at_ns``; NaN outside the series (never extrapolated)."""
    if stamp_ns.size == 0:
        return np.full(at_ns.shape, np.nan)
    t = stamp_ns.astype(np.float64)
    q = at_ns.astype(np.float64)
    out = np.interp(q, t, values)
    out[(q < t[0]) | (q > t[-1])] = np.nan
    return out


def reference_rows(
    estimates: EstimateSeries, references: list[Reference], from_ns: int
) -> list[ReferenceRow]:
    """navkf's and each autopilot's RMS against the Doppler, at Doppler stamps ≥ ``from_ns``."""
    doppler = next((r for r in references if r.label == DOPPLER), None)
    if doppler is None:
        return []
    window = doppler.stamp_ns >= from_ns
    stamps, truth = doppler.stamp_ns[window], doppler.velocity_mps[window]
    rows = []
    candidates = [("navkf " + estimates.approach, estimates.stamp_ns, estimates.velocity_mps)]
    candidates += [(r.label, r.stamp_ns, r.velocity_mps) for r in references if r is not doppler]
    for label, stamp_ns, values in candidates:
        err = at_stamps(stamp_ns, values, stamps) - truth
        n = int(np.isfinite(err).sum())
        rows.append(ReferenceRow(label, rms(err) if n else math.nan, n))
    return rows


def format_reference_table(
    rows: list[ReferenceRow], from_s: float, *, doppler_fused: bool = False
) -> str:
    """A Markdown table (printed by ``navkf report`` and saved as ``reference.md``).

    ``doppler_fused``: navkf fused the same Doppler (aid ``gps_velocity``), so
    the table says it is no independent check.
    """
    fused = (
        [
            "",
            "navkf fused this Doppler (aid gps_velocity): not an independent check; for one, "
            'map the others only (--config with [sources.<name>] aid = ["gps", "baro"])',
        ]
        if doppler_fused
        else []
    )
    lines = [
        f"vertical velocity against the {DOPPLER}, from {from_s:.1f} s on",
        *fused,
        "",
        "| estimator | RMS (m/s) | samples |",
        "|---|---:|---:|",
    ]
    lines += [f"| {r.estimator} | {r.rms_mps:.3f} | {r.n} |" for r in rows]
    return "\n".join(lines)
