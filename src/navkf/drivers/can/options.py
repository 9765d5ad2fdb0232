"""Options of the ``can`` driver: the ``[sources.<name>]`` table, validated in one pass.

The keys are the issue's (``interface``, ``channel``, ``bitrate``, ``options``,
``protocol``, ``dbc``, ``accel``, ``position``, ``stamp_signal``) plus, for
``protocol = "dronecan"``, the MAVLink driver's vocabulary for the 3-D → 1-D
mapping (``axis``, ``attitude``, ``position_std_m``, ``line_origin``,
``line_bearing_deg``: :mod:`navkf.drivers.axis`) and a ``node_id`` filter.
Every problem is collected into one :class:`~navkf.errors.ConfigError`
(:func:`parse_can_options`), as the other drivers do.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from can.interfaces import VALID_INTERFACES

from navkf.config.ranges import check_fields
from navkf.config.tables import build
from navkf.drivers.axis import AXES, Axis
from navkf.drivers.flightlog import VERTICAL_ONLY, aid_kinds
from navkf.errors import ConfigError

__all__ = [
    "PROTOCOLS",
    "AccelMapping",
    "CanOptions",
    "PositionMapping",
    "Protocol",
    "parse_can_options",
]

Protocol = Literal["dbc", "dronecan"]
PROTOCOLS: tuple[str, ...] = ("dbc", "dronecan")

_MAX_BITRATE = 10_000_000  # CAN FD data phase tops out at 8-10 Mbit/s


def _check_name(value: str, what: str) -> None:
    if not value or value != value.strip():
        raise ValueError(f"{what} must be a non-empty name without surrounding spaces")


@dataclass(frozen=True, slots=True)
class AccelMapping:
    """Which signal is the acceleration: ``SI = sign × scale_to_si × physical value``.

    ``physical value`` is the DBC's (raw × factor + offset, in the DBC's unit);
    ``scale_to_si`` turns that unit into m/s² (``0.00980665`` for mg), ``sign``
    flips an axis mounted backwards.
    """

    message: str = "NAVKF_ACCEL"
    signal: str = "ACCEL_X"
    scale_to_si: float = 1.0
    sign: int = 1

    def __post_init__(self) -> None:
        _check_name(self.message, "message")
        _check_name(self.signal, "signal")
        if not (math.isfinite(self.scale_to_si) and self.scale_to_si != 0.0):
            raise ValueError(f"scale_to_si must be finite and non-zero, got {self.scale_to_si}")
        if self.sign not in (1, -1):
            raise ValueError(f"sign must be 1 or -1, got {self.sign}")


@dataclass(frozen=True, slots=True)
class PositionMapping:
    """Which signals are the aid: ``position_m = scale_to_si × POSITION``, σ likewise.

    ``std_signal = ""``: the message carries no σ; ``position_std_m`` (the
    table's sibling key) is used.
    """

    message: str = "NAVKF_POSITION"
    signal: str = "POSITION"
    std_signal: str = "POSITION_STD"
    scale_to_si: float = 1.0

    def __post_init__(self) -> None:
        _check_name(self.message, "message")
        _check_name(self.signal, "signal")
        if self.std_signal:
            _check_name(self.std_signal, "std_signal")
        if not (math.isfinite(self.scale_to_si) and self.scale_to_si != 0.0):
            raise ValueError(f"scale_to_si must be finite and non-zero, got {self.scale_to_si}")


@dataclass(frozen=True, slots=True)
class CanOptions:
    """Options of the ``can`` driver (the ``[sources.<name>]`` table).

    * ``interface``, ``channel``, ``bitrate`` (0 = leave the interface's own
      setting), ``options`` (extra keyword arguments of ``can.Bus``): the bus;
    * ``protocol``: ``dbc`` (signals by name from ``dbc``, "" = the shipped
      ``navkf.dbc``, mapped by ``accel``/``position``/``stamp_signal``) or
      ``dronecan`` (``uavcan.equipment.ahrs.RawIMU`` and
      ``uavcan.equipment.gnss.Fix2``, mapped by ``axis``/``attitude``/
      ``line_origin``/``line_bearing_deg``; ``node_id`` 0 = any node);
    * ``stamp_signal``: the signal holding the sensor time in µs (DBC), "" =
      the bus receive time. DroneCAN uses its messages' own timestamp fields
      whenever it is not "" (any non-empty value means "the message's").
    * ``position_std_m``: the aid σ when the message carries none.
    * ``aid`` (DroneCAN): ``"gps"`` (default: ``Fix2``'s position, as before)
      and/or ``"gps_velocity"`` (``Fix2.ned_velocity`` along a vertical axis,
      σ from the velocity block of its covariance, else ``velocity_std_mps``).
      DBC maps the position only.
    """

    interface: str = "socketcan"
    channel: str = "vcan0"
    bitrate: int = 0
    options: dict[str, Any] = field(default_factory=dict)
    protocol: Protocol = "dbc"
    dbc: str = ""
    accel: AccelMapping = field(default_factory=AccelMapping)
    position: PositionMapping = field(default_factory=PositionMapping)
    stamp_signal: str = ""
    # -- DroneCAN (protocol = "dronecan"); names as in the MAVLink driver -----------------------
    node_id: int = 0
    axis: Axis = "up"
    attitude: Literal["auto", "level"] = "auto"
    position_std_m: float = 2.5
    line_origin: tuple[float, float] = (0.0, 0.0)
    line_bearing_deg: float = 0.0
    aid: str | tuple[str, ...] = ("gps",)
    velocity_std_mps: float = 0.5

    def __post_init__(self) -> None:
        check_fields(self)  # position_std_m: navkf.config.ranges.RANGES
        problems = self._problems()
        if problems:
            raise ValueError("; ".join(problems))  # build() reports them as one config line

    def _problems(self) -> list[str]:
        out = []
        if self.interface not in VALID_INTERFACES:
            known = ", ".join(sorted(VALID_INTERFACES))
            out.append(f"interface {self.interface!r} is not a python-can interface ({known})")
        if not self.channel:
            out.append("channel must not be empty")
        if not 0 <= self.bitrate <= _MAX_BITRATE:
            out.append(f"bitrate must be >= 0 and <= {_MAX_BITRATE}, got {self.bitrate}")
        if not isinstance(self.options, Mapping) or not all(
            isinstance(k, str) for k in self.options
        ):
            out.append("options must be a table of python-can Bus keyword arguments")
        else:
            reserved = sorted({"interface", "channel", "bitrate"} & set(self.options))
            if reserved:
                out.append(f"options must not repeat {', '.join(reserved)}: they are keys")
        if self.stamp_signal != self.stamp_signal.strip():
            out.append("stamp_signal must be a signal name without surrounding spaces")
        if not 0 <= self.node_id <= 127:
            out.append(f"node_id must be 0 (any) or 1..127, got {self.node_id}")
        if self.axis not in AXES:
            out.append(f"axis must be one of {', '.join(AXES)}, got {self.axis!r}")
        if len(self.line_origin) != 2 or not (
            -90.0 <= self.line_origin[0] <= 90.0 and -180.0 <= self.line_origin[1] <= 180.0
        ):
            out.append(f"line_origin must be [lat, lon] in degrees, got {list(self.line_origin)}")
        if not math.isfinite(self.line_bearing_deg):
            out.append(f"line_bearing_deg must be finite, got {self.line_bearing_deg}")
        try:
            kinds = aid_kinds(self.aid) or ()
        except ValueError as exc:
            out.append(str(exc))
            return out
        object.__setattr__(self, "aid", kinds)  # one form: a tuple of kinds
        carried = ("gps",) if self.protocol == "dbc" else ("gps", "gps_velocity")
        missing = [k for k in kinds if k not in carried]
        if missing:
            out.append(
                f"aid {', '.join(map(repr, missing))}: protocol {self.protocol!r} carries "
                f"{' and '.join(map(repr, carried))} only"
            )
        vertical_only = [k for k in kinds if k in VERTICAL_ONLY]
        if vertical_only and self.axis not in ("up", "down"):
            out.append(
                f"aid {', '.join(map(repr, vertical_only))} measures the vertical: "
                f"axis must be up or down, not {self.axis!r}"
            )
        if not (math.isfinite(self.velocity_std_mps) and 1e-3 <= self.velocity_std_mps <= 1e4):
            out.append(f"velocity_std_mps must be in 0.001 .. 1e+04, got {self.velocity_std_mps!r}")
        return out


def parse_can_options(table: Mapping[str, Any], source: str) -> CanOptions:
    """``CanOptions`` of ``[sources.<source>]``; :class:`ConfigError` with every problem."""
    problems: list[str] = []
    where = f"sources.{source}"
    opts = build(CanOptions, table, where, problems)
    if problems or opts is None:
        raise ConfigError(problems or [f"{where}: invalid options"])
    return opts
