"""Name → ``(module, class)`` registries whose modules are imported on first use.

As python-can finds its interfaces: the drivers (:data:`navkf.drivers.DRIVERS`),
log importers (by suffix), vehicle emulators (by ``--to`` scheme) and CAN codecs
(by protocol) are each such a table, so ``navkf run`` with the simulator never
imports pymavlink or python-can. Each table's lookup says in its own words what
an unknown key means; loading the class is this one function.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

__all__ = ["lazy_class"]


def lazy_class(registry: Mapping[str, tuple[str, str]], key: str, base: type) -> Any:
    """The subclass of ``base`` registered as ``key``, its module imported now (``KeyError``).

    ``Any``: the bases are abstract, which ``type[T]`` cannot take; callers annotate.
    """
    module_name, class_name = registry[key]
    cls = getattr(importlib.import_module(module_name), class_name)
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise TypeError(f"{module_name}.{class_name} is not a {base.__name__}")
    return cls
