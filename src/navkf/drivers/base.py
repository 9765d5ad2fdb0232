"""The driver interface: one small base class for every sample source.

A driver owns one reader thread. ``start(bus)`` opens the source and begins
pushing :mod:`navkf.core.samples` records onto a :class:`~navkf.core.bus.SampleBus`;
``stop()`` asks the thread to end and joins it. Subclasses implement
:meth:`Driver.open`, :meth:`Driver.poll` and :meth:`Driver.close` only; the
base class runs the loop, counts what happened and maps errors.

Counters (``Driver.counters``) always include ``received`` (raw frames or
messages read), ``decoded`` (samples produced), ``rejected`` (frames that did
not decode, by reason in ``rejected_by_reason``), ``dropped`` (bus full) and
``errors`` (I/O errors the driver survived).
"""

from __future__ import annotations

import logging
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Iterable
from typing import Any, ClassVar

from navkf.core.bus import SampleBus
from navkf.core.samples import Sample
from navkf.errors import DecodeError, DriverError

__all__ = ["Driver"]

log = logging.getLogger("navkf.drivers")


class Driver(ABC):
    """Base class of every source. Subclasses set ``name`` and implement I/O."""

    name: ClassVar[str] = "driver"
    #: seconds the loop sleeps when ``poll`` returns nothing (and is not blocking)
    idle_sleep_s: ClassVar[float] = 0.001

    def __init__(self, *, source: str | None = None) -> None:
        """``source`` names the samples and the status entry (default: the driver name).

        Subclasses take their own options as keywords and validate them.
        """
        self.source = source or self.name
        self.counters: Counter[str] = Counter()
        self.rejected_by_reason: Counter[str] = Counter()
        self.last_error: str = ""
        self.finished = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus: SampleBus | None = None

    # -- subclass API ---------------------------------------------------------
    def open(self) -> None:  # noqa: B027 - optional hook
        """Open the underlying link; raise :class:`DriverError` on failure."""

    @abstractmethod
    def poll(self) -> Iterable[Sample] | None:
        """Read what is available (may block briefly, < 0.1 s) and return samples.

        Return ``None`` when the source is exhausted (end of log/simulation).
        Raise :class:`DecodeError` for one bad frame (counted, loop goes on).
        """

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the underlying link."""

    # -- lifecycle --------------------------------------------------------------
    def start(self, bus: SampleBus) -> None:
        """Open the source and start the reader thread."""
        if self._thread is not None:
            raise DriverError(f"driver {self.source!r} already started")
        self._bus = bus
        self.open()
        self._thread = threading.Thread(target=self._run, name=f"navkf-{self.source}", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Ask the reader thread to end, join it (at most ``timeout_s``) and close the source.

        :class:`DriverError` if the thread is still running after ``timeout_s``
        (the source is closed anyway: that may unblock a read stuck in I/O).
        """
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self.close()
        if self._thread is not None and self._thread.is_alive():
            raise DriverError(
                f"source {self.source!r}: reader thread did not end in {timeout_s:g} s"
            )

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def reject(self, reason: str) -> None:
        """Count one frame that was read but not turned into a sample."""
        self.counters["rejected"] += 1
        self.rejected_by_reason[reason] += 1

    def _emit(self, sample: Sample) -> None:
        assert self._bus is not None
        if self._bus.put(sample):
            self.counters["decoded"] += 1
        else:
            self.counters["dropped"] += 1

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    samples = self.poll()
                except DecodeError as exc:
                    # counted by its reason (a bounded set of names), never its message text
                    self.reject(exc.reason)
                    continue
                except DriverError as exc:
                    self.counters["errors"] += 1
                    self.last_error = str(exc)
                    time.sleep(0.1)
                    continue
                except Exception as exc:
                    # a bug in the driver ends this source only; the status says why
                    self.counters["errors"] += 1
                    self.last_error = f"{type(exc).__name__}: {exc}"
                    log.exception("source %s failed and has ended", self.source)
                    break
                if samples is None:
                    break
                produced = False
                for sample in samples:
                    self._emit(sample)
                    produced = True
                if not produced and self.idle_sleep_s > 0:
                    time.sleep(self.idle_sleep_s)
        finally:
            self.finished.set()

    def take_events(self) -> list[str]:
        """Notes for the status ``events`` raised since the last call (each given once)."""
        return []

    def stats(self) -> dict[str, Any]:
        """Counters and the last error, for the status message."""
        out: dict[str, Any] = dict(self.counters)
        if self.rejected_by_reason:
            out["rejected_by_reason"] = dict(self.rejected_by_reason)
        if self.last_error:
            out["last_error"] = self.last_error
        return out
