"""Vehicle emulators: the simulator's samples sent as a real vehicle's link would.

``navkf sim --to SCHEME:REST`` streams the seed scenario to a live link so
that ``navkf run`` (or any other consumer) can be tested against it: MAVLink
as an autopilot (``mavlink:udpout:127.0.0.1:14550``), CAN frames as vehicle
sensors (``can:slcan:/dev/pts/7``). An :class:`Emulator` receives every
simulated sample in stamp order (truth included: an emulator of a tilted
vehicle needs the true motion) and turns it into link messages.

Found by scheme in :data:`EMULATORS` (``scheme → (module, class)``), imported
on first use like the drivers.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import Counter
from typing import Any, ClassVar

from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.drivers.registry import lazy_class
from navkf.errors import ConfigError
from navkf.util.closing import Closing

__all__ = ["EMULATORS", "Emulator", "emulator_class", "open_emulator"]

#: ``--to`` scheme → (module, class)
EMULATORS: dict[str, tuple[str, str]] = {
    "mavlink": ("navkf.drivers.mavlink.emulator", "MavlinkEmulator"),
    "can": ("navkf.drivers.can.emulator", "CanEmulator"),
}


class Emulator(Closing, ABC):
    """One outgoing link. ``target`` is what follows ``SCHEME:`` in ``--to``.

    ``options`` are the ``navkf sim`` flags that apply to links (``sign``,
    ``protocol``, ``rate_hz``...); an emulator refuses, with a
    :class:`ConfigError`, a flag it does not take or a target it cannot open.
    """

    scheme: ClassVar[str] = ""

    def __init__(self, target: str, **options: Any) -> None:
        self.target = target
        self.counters: Counter[str] = Counter()
        """Messages or frames sent, by type."""

    @abstractmethod
    def send(self, sample: AccelSample | PositionFix | Truth) -> None:
        """Emit what the vehicle would for this sample (called in stamp order)."""

    def describe(self) -> str:
        """One line for the end of ``navkf sim``: what was sent where."""
        sent = ", ".join(f"{n} {kind}" for kind, n in sorted(self.counters.items()))
        return f"sent to {self.scheme}:{self.target}: {sent or 'nothing'}"


def emulator_class(scheme: str) -> type[Emulator]:
    if scheme not in EMULATORS:
        known = ", ".join(f"{s}:..." for s in sorted(EMULATORS))
        raise ConfigError(f"--to {scheme}:...: unknown link (known: {known})")
    cls: type[Emulator] = lazy_class(EMULATORS, scheme, Emulator)
    return cls


def open_emulator(to: str, **options: Any) -> Emulator:
    """The emulator for ``--to SCHEME:TARGET`` (options with value ``None`` are left out)."""
    scheme, sep, target = to.partition(":")
    if not sep or not target:
        known = ", ".join(f"{s}:..." for s in sorted(EMULATORS))
        raise ConfigError(f"--to {to!r}: expected SCHEME:TARGET ({known})")
    given = {k: v for k, v in options.items() if v is not None}
    return emulator_class(scheme)(target, **given)
