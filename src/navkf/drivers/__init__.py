"""Sample sources behind one interface, found by name.

Like python-can's interface registry: a name maps to ``(module, class)`` and
the module is imported only when the driver is used, so ``navkf run`` with
the simulator never imports pymavlink or python-can.
"""

from __future__ import annotations

from typing import Any

from navkf.drivers.base import Driver
from navkf.drivers.registry import lazy_class
from navkf.errors import ConfigError

__all__ = ["DRIVERS", "Driver", "driver_class", "make_driver"]

DRIVERS: dict[str, tuple[str, str]] = {
    "sim": ("navkf.drivers.sim", "SimDriver"),
    "mcap": ("navkf.drivers.mcap_source", "McapDriver"),
    "mavlink": ("navkf.drivers.mavlink.driver", "MavlinkDriver"),
    "can": ("navkf.drivers.can.driver", "CanDriver"),
}


def driver_class(name: str) -> type[Driver]:
    """The driver class registered as ``name`` (imports its module lazily)."""
    if name not in DRIVERS:
        known = ", ".join(sorted(DRIVERS))
        raise ConfigError(f"unknown driver {name!r} (known: {known})")
    cls: type[Driver] = lazy_class(DRIVERS, name, Driver)
    return cls


def make_driver(name: str, **options: Any) -> Driver:
    """Instantiate the driver registered as ``name`` with its options."""
    return driver_class(name)(**options)
