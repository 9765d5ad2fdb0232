"""The ``[vehicle]`` table: the name under which the service publishes (``navkf/<name>/...``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from navkf.config.names import check_name
from navkf.config.tables import build

__all__ = ["VehicleSettings"]


@dataclass(frozen=True, slots=True)
class VehicleSettings:
    """The ``[vehicle]`` table."""

    name: str = "demo"

    @classmethod
    def from_table(cls, table: Mapping[str, Any], problems: list[str]) -> VehicleSettings | None:
        """The section; ``None`` after a wrong key or type. A bad name is reported, yet the
        section is returned: ``[ros2]`` derives its namespace from it and says so."""
        vehicle = build(VehicleSettings, table, "vehicle", problems)
        if vehicle is not None:
            check_name(vehicle.name, "vehicle.name", problems)
        return vehicle

    def to_table(self) -> dict[str, Any]:
        return {"name": self.name}
