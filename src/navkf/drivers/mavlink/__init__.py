"""MAVLink autopilot links and ``.tlog`` files as sample sources (driver ``"mavlink"``).

Modules: :mod:`.options` (the ``[sources.<name>]`` keys), :mod:`.link` (the
byte transports: UDP, TCP, serial, tlog), :mod:`.framing` (robust packet
splitting and decoding), :mod:`.signing` (MAVLink 2 signature checks),
:mod:`.timeline` (sensor time → one monotonic timeline), :mod:`.mapper`
(messages → :class:`~navkf.core.samples.AccelSample` / :class:`~navkf.core.samples.PositionFix`
through :mod:`navkf.drivers.axis`), :mod:`.driver` (the live source) and
:mod:`.tlog` (the log importer).

The one place that chooses pymavlink's protocol and dialect: ``MAVLINK20=1``
is set before pymavlink is imported (its ``mavutil`` reads it), and every
module decodes with the ``ardupilotmega`` dialect, which includes ``common``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as dialect

__all__ = ["MESSAGE_IDS", "MESSAGE_NAMES", "dialect"]

MESSAGE_NAMES: dict[int, str] = {msg_id: cls.msgname for msg_id, cls in dialect.mavlink_map.items()}
"""Message id → name (``HIGHRES_IMU``) of every message of the dialect."""

MESSAGE_IDS: dict[str, int] = {name: msg_id for msg_id, name in MESSAGE_NAMES.items()}
