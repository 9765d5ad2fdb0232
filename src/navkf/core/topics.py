"""Every name a navkf message travels under: MCAP topics and Zenoh keys.

The MCAP log and Zenoh carry the same JSON bytes (:mod:`navkf.core.wire`); this
module is the one place their names are spelled. Zenoh keys of vehicle ``V``::

    navkf/V/estimate   put at every filter step; get → the latest estimate
    navkf/V/status     put at 1 Hz;               get → the latest status
    navkf/V/alive      liveliness token while the daemon runs
    navkf/V/link       the daemon's own 1 Hz probe of its routers (nobody serves it)

With ``[ros2] enabled`` the daemon is also a ROS 2 node (rmw_zenoh's keys, built
by :mod:`navkf.ros2.graph` from the names below, relative to the node); a bag
written by ``--ros2`` uses the same names under the node ``/navkf``.
"""

from __future__ import annotations

from typing import Final, Literal

__all__ = [
    "ACCEL_TOPIC",
    "ESTIMATE_TOPIC",
    "IMPORT_ACCEL_RATE",
    "IMPORT_METADATA",
    "INPUT_TOPICS",
    "KEY_ROOT",
    "POSITION_TOPIC",
    "REQUIRED_INPUT_TOPICS",
    "ROS2_ACCEL_BIAS",
    "ROS2_BAG_NAMESPACE",
    "ROS2_BAG_NODE",
    "ROS2_IMU",
    "ROS2_ODOMETRY",
    "ROS2_POSITION",
    "ROS2_STATUS",
    "SMOOTHED_TOPIC",
    "STATUS_TOPIC",
    "TOPIC_OF_KIND",
    "TRUTH_TOPIC",
    "VELOCITY_TOPIC",
    "Kind",
    "alive_key",
    "estimate_key",
    "key_for",
    "link_key",
    "status_key",
]

# -- MCAP topics -----------------------------------------------------------------------------
# Final: the compiled modules (setup.py) inline them instead of a globals lookup per message
ACCEL_TOPIC: Final = "/navkf/accel"
POSITION_TOPIC: Final = "/navkf/position"
VELOCITY_TOPIC: Final = "/navkf/velocity"
ESTIMATE_TOPIC: Final = "/navkf/estimate"
STATUS_TOPIC: Final = "/navkf/status"
TRUTH_TOPIC: Final = "/navkf/truth"
SMOOTHED_TOPIC: Final = "/navkf/smoothed"
"""RTS-smoothed estimates (``navkf replay --smooth``): the estimate schema, never live."""
INPUT_TOPICS: frozenset[str] = frozenset((ACCEL_TOPIC, POSITION_TOPIC, VELOCITY_TOPIC))
"""What the estimator consumes."""
REQUIRED_INPUT_TOPICS: frozenset[str] = frozenset((ACCEL_TOPIC, POSITION_TOPIC))
"""Inputs every log needs; a velocity aid is optional, its absence not worth a word."""

# -- ROS 2 topics (private to the node: ~ = /<namespace>/<node>) -------------------------------
ROS2_ODOMETRY: Final = "~/odometry"
"""nav_msgs/msg/Odometry: every estimate."""
ROS2_ACCEL_BIAS: Final = "~/accel_bias"
"""geometry_msgs/msg/Vector3Stamped: every estimate's accelerometer bias."""
ROS2_STATUS: Final = "~/status"
"""diagnostic_msgs/msg/DiagnosticArray: every status (1 Hz)."""
ROS2_IMU: Final = "~/imu"
"""sensor_msgs/msg/Imu: the accelerometer input (bags only)."""
ROS2_POSITION: Final = "~/position"
"""geometry_msgs/msg/PointStamped: the position aid (bags only)."""
ROS2_BAG_NAMESPACE: Final = "/"
ROS2_BAG_NODE: Final = "navkf"
"""A bag's topics are the node ``/navkf``'s: ``/navkf/odometry``..."""

# -- MCAP metadata records --------------------------------------------------------------------
IMPORT_METADATA: Final = "navkf.import"
"""What a foreign log's conversion records (``navkf.replay.imports``): importer, mapping..."""
IMPORT_ACCEL_RATE: Final = "accel_rate_hz"
"""Its key for the accelerometer's mean rate [Hz] (a slow one sets the replay's filter rate)."""

# -- Zenoh keys ------------------------------------------------------------------------------
KEY_ROOT = "navkf"
Kind = Literal["estimate", "status"]
TOPIC_OF_KIND: dict[str, str] = {"estimate": ESTIMATE_TOPIC, "status": STATUS_TOPIC}
"""The MCAP topic (hence wire type) of what a Zenoh key's last chunk names."""


def estimate_key(vehicle: str) -> str:
    return f"{KEY_ROOT}/{vehicle}/estimate"


def status_key(vehicle: str) -> str:
    return f"{KEY_ROOT}/{vehicle}/status"


def alive_key(vehicle: str) -> str:
    return f"{KEY_ROOT}/{vehicle}/alive"


def link_key(vehicle: str) -> str:
    """What the daemon gets once a second to see a router answer (no queryable: only routers)."""
    return f"{KEY_ROOT}/{vehicle}/link"


def key_for(vehicle: str | None, kind: Kind = "estimate") -> str:
    """``navkf/<vehicle>/<kind>``; every vehicle (``navkf/*/<kind>``) when ``vehicle`` is None."""
    if kind not in TOPIC_OF_KIND:
        raise ValueError(f"kind must be 'estimate' or 'status', got {kind!r}")
    return f"{KEY_ROOT}/{'*' if vehicle is None else vehicle}/{kind}"
