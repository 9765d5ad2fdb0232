"""The MCAP log as a sink that can never stall estimation.

:class:`LogSink` owns a :class:`navkf.logs.LogWriter` and one writer thread
behind a bounded buffer. ``offer`` never blocks and never wakes anybody: it
appends to a deque (atomic under the GIL, no lock, no condition variable),
and the writer thread drains it every ``drain_interval_s``. So the 100 Hz
loop pays no thread hand-off per message, and the writer wakes a few times a
second instead of three hundred. When the buffer holds ``maxsize`` messages a
new one is dropped and counted (``log_dropped`` in the status). Write errors
(disk full...) are counted too and the loop goes on; the first of each kind
is logged. ``close`` drains the buffer and finishes the file.
"""

from __future__ import annotations

import collections
import logging
import threading
from pathlib import Path
from typing import Any

from navkf.errors import LogError
from navkf.logs import LogWriter
from navkf.samples import Sample

__all__ = ["LogSink"]

log = logging.getLogger("navkf.service")

# (sample, log_time_ns) or (topic, encoded payload, log_time_ns, publish_time_ns)
Item = tuple[Sample, int] | tuple[str, bytes, int, int]


class LogSink:
    """A :class:`LogWriter` fed from a bounded buffer by one thread."""

    def __init__(
        self, writer: LogWriter, maxsize: int = 8192, *, drain_interval_s: float = 0.05
    ) -> None:
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        self.writer = writer
        self.maxsize = maxsize
        self.queued = 0
        self.dropped = 0
        self.errors = 0
        self.last_error = ""
        self._buffer: collections.deque[Item] = collections.deque()
        self._interval_s = drain_interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="navkf-log", daemon=True)
        self._thread.start()

    @property
    def paths(self) -> list[Path]:
        return list(self.writer.paths)

    def offer(self, item: Item) -> bool:
        """Buffer one message for the log; ``False`` (counted) if the buffer is full."""
        # one producer (the estimation loop): len() then append() cannot overshoot
        if len(self._buffer) >= self.maxsize:
            if self.dropped == 0:
                log.warning("log buffer full: dropping log messages (counted as log_dropped)")
            self.dropped += 1
            return False
        self._buffer.append(item)
        self.queued += 1
        return True

    def _run(self) -> None:
        while not self._stop.wait(self._interval_s):
            self._drain()
            self._guard(self.writer.maybe_flush)
        self._drain()

    def _drain(self) -> None:
        buffer, writer = self._buffer, self.writer
        while buffer:
            item = buffer.popleft()
            if len(item) == 2:
                self._guard(writer.write, *item)
            else:
                self._guard(writer.write_raw, *item)

    def _guard(self, fn: Any, *args: Any) -> None:
        try:
            fn(*args)
        except LogError as exc:
            if self.errors == 0:
                log.error("log write failed (counted as log_errors): %s", exc)
            self.errors += 1
            self.last_error = str(exc)

    def close(self, timeout_s: float = 10.0) -> None:
        """Write what is buffered, finish the MCAP file(s)."""
        self._stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.error("log writer thread is stuck; finishing the file anyway")
        try:
            self.writer.close()
        except LogError as exc:
            self.errors += 1
            self.last_error = str(exc)
            raise

    def counters(self) -> dict[str, int]:
        written = self.writer.counters
        return {
            "log_queued": self.queued,
            "log_dropped": self.dropped,
            "log_errors": self.errors,
            "log_messages": written.get("messages", 0),
            "log_files": written.get("files", 0),
            "log_bytes": written.get("bytes", 0),
        }
