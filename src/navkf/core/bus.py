"""The bounded sample bus between drivers (producers) and the estimator loop.

Drivers run their own reader threads and ``put`` samples without blocking; when
the bus is full the *new* sample is dropped and counted, so a stalled consumer
never stalls a reader and never loses silently. ``close`` wakes the consumer.

One lock guards the closed flag, the backlog and the counters, so ``put`` and
``close`` cannot interleave: once ``close`` has returned no ``put`` succeeds,
and every sample a ``put`` accepted stays in the backlog for the consumer (no
sentinel in the queue, hence nothing to make room for and no ``queue.Full``).
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Iterator

from navkf.core.samples import Sample

__all__ = ["SampleBus"]


class SampleBus:
    """A bounded multi-producer, single-consumer queue of samples."""

    def __init__(self, maxsize: int = 4096) -> None:
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        self.maxsize = maxsize
        self._items: collections.deque[Sample] = collections.deque()
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)
        self._waiting = 0  # consumers in get(): notify only then (notify costs a lock probe)
        self._closed = False
        self.put_count = 0
        self.dropped = 0

    @property
    def closed(self) -> bool:
        return self._closed

    def put(self, sample: Sample) -> bool:
        """Offer a sample; ``False`` (and ``dropped`` += 1) if full or closed."""
        with self._lock:
            if self._closed or len(self._items) >= self.maxsize:
                self.dropped += 1
                return False
            self._items.append(sample)
            self.put_count += 1
            if self._waiting:
                self._ready.notify()
        return True

    def get(self, timeout_s: float | None = None) -> Sample | None:
        """Next sample, or ``None`` on timeout or once closed and drained."""
        with self._lock:
            if not self._items and not self._closed and timeout_s != 0:
                self._waiting += 1
                try:
                    self._ready.wait_for(lambda: self._items or self._closed, timeout_s)
                finally:
                    self._waiting -= 1
            return self._items.popleft() if self._items else None

    def close(self) -> None:
        """Stop accepting samples and wake the consumer; the backlog stays to be drained."""
        with self._lock:
            self._closed = True
            self._ready.notify_all()

    def drain(self, timeout_s: float = 0.1) -> Iterator[Sample]:
        """Yield samples until the bus is closed and empty."""
        while True:
            item = self.get(timeout_s)
            if item is None:
                if self._closed and not self._items:
                    return
                continue
            yield item

    def qsize(self) -> int:
        return len(self._items)
