"""The ``[ros2]`` table: the daemon as a ROS 2 node on rmw_zenoh's keys (off by default).

Its names are checked as ROS 2 checks them (:mod:`navkf.ros2.graph`), hence the data layer.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from navkf.config.tables import build
from navkf.ros2.graph import name_problem, namespace_problem

__all__ = ["Ros2Settings"]


@dataclass(frozen=True, slots=True)
class Ros2Settings:
    """The ``[ros2]`` table.

    ``namespace`` is the effective one: absolute (``/`` or ``/a/b``), the
    config's ``""`` already replaced by ``/<vehicle name>``.
    """

    enabled: bool = False
    domain_id: int = 0
    namespace: str = "/demo"
    node_name: str = "navkf"
    frame_id: str = "map"
    child_frame_id: str = "base_link"

    @classmethod
    def from_table(
        cls, table: Mapping[str, Any], vehicle: str | None, problems: list[str]
    ) -> Ros2Settings | None:
        """The section for ``vehicle`` (``None``: the vehicle's own table was wrong)."""
        keys = build(_Keys, table, "ros2", problems)
        if keys is None or vehicle is None:
            return None
        return _checked(keys, vehicle, problems)

    def to_table(self) -> dict[str, Any]:
        """The effective table: every key, ``namespace`` the derived one."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


_DEFAULT = Ros2Settings()


@dataclass(frozen=True, slots=True)
class _Keys:
    """The keys as TOML spells them (``namespace = ""``: ``/<vehicle name>``); the other
    defaults are :class:`Ros2Settings`'s."""

    enabled: bool = _DEFAULT.enabled
    domain_id: int = _DEFAULT.domain_id
    namespace: str = ""
    node_name: str = _DEFAULT.node_name
    frame_id: str = _DEFAULT.frame_id
    child_frame_id: str = _DEFAULT.child_frame_id


def _checked(keys: _Keys, vehicle: str, problems: list[str]) -> Ros2Settings | None:
    """The ``[ros2]`` names checked as ROS 2 checks them; ``""`` namespace = ``/<vehicle>``."""
    before = len(problems)  # domain_id: its range is checked by `build` (config.ranges)
    namespace = keys.namespace or f"/{vehicle}"
    why = namespace_problem(namespace)
    if why is not None and (keys.enabled or keys.namespace):  # the derived one only matters on
        hint = (
            f' (the default is "/<vehicle name>": vehicle {vehicle!r} is no ROS 2 name, '
            "so set [ros2] namespace)"
            if not keys.namespace
            else ""
        )
        problems.append(f"ros2.namespace: {why}{hint}")
    why = name_problem(keys.node_name)
    if why is not None:
        problems.append(f"ros2.node_name: {why}")
    for key in ("frame_id", "child_frame_id"):
        value = getattr(keys, key)
        if not value or any(c.isspace() for c in value):
            problems.append(f"ros2.{key}: {value!r}: a frame id is a non-empty word")
    if len(problems) > before:
        return None
    return Ros2Settings(
        keys.enabled,
        namespace=namespace,
        domain_id=keys.domain_id,
        node_name=keys.node_name,
        frame_id=keys.frame_id,
        child_frame_id=keys.child_frame_id,
    )
