"""The ``[bus]`` table: the in-process sample bus between the drivers and the estimator."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from navkf.config.tables import build

__all__ = ["BusSettings"]


@dataclass(frozen=True, slots=True)
class BusSettings:
    """The ``[bus]`` table (``size``: samples it holds; range in :mod:`navkf.config.ranges`)."""

    size: int = 4096

    @classmethod
    def from_table(cls, table: Mapping[str, Any], problems: list[str]) -> BusSettings | None:
        return build(BusSettings, table, "bus", problems)

    def to_table(self) -> dict[str, Any]:
        return {"size": self.size}
