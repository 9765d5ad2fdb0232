"""The bounded sample bus between drivers (producers) and the estimator loop.

Drivers run their own reader threads and ``put`` samples without blocking; when
the bus is full the *new* sample is dropped and counted, so a stalled consumer
never stalls a reader and never loses silently. ``close`` wakes the consumer.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator

from navkf.samples import Sample

__all__ = ["SampleBus"]

_CLOSED = object()


class SampleBus:
    """A bounded multi-producer, single-consumer queue of samples."""

    def __init__(self, maxsize: int = 4096) -> None:
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        self._queue: queue.Queue[object] = queue.Queue(maxsize)
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self.put_count = 0
        self.dropped = 0

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def put(self, sample: Sample) -> bool:
        """Offer a sample; ``False`` (and ``dropped`` += 1) if full or closed."""
        try:
            if self._closed.is_set():
                raise queue.Full
            self._queue.put_nowait(sample)
        except queue.Full:
            with self._lock:
                self.dropped += 1
            return False
        with self._lock:
            self.put_count += 1
        return True

    def get(self, timeout_s: float | None = None) -> Sample | None:
        """Next sample, or ``None`` on timeout or once closed and drained."""
        try:
            item = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None
        if item is _CLOSED:
            self._queue.put_nowait(_CLOSED)  # keep waking later callers
            return None
        return item  # type: ignore[return-value]

    def close(self) -> None:
        """Stop accepting samples and wake the consumer after the backlog."""
        if self._closed.is_set():
            return
        self._closed.set()
        try:
            self._queue.put(_CLOSED, timeout=0.5)
        except queue.Full:
            # Nobody is draining: make room by dropping the oldest sample, counted.
            try:
                self._queue.get_nowait()
                with self._lock:
                    self.dropped += 1
            except queue.Empty:
                pass
            self._queue.put_nowait(_CLOSED)

    def drain(self, timeout_s: float = 0.1) -> Iterator[Sample]:
        """Yield samples until the bus is closed and empty."""
        while True:
            item = self.get(timeout_s)
            if item is None:
                if self._closed.is_set() and self._queue.qsize() <= 1:
                    return
                continue
            yield item

    def qsize(self) -> int:
        return self._queue.qsize()
