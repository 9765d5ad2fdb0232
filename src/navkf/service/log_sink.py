"""The MCAP log as a sink that can never stall estimation.

:class:`LogSink` owns a :class:`navkf.logs.LogWriter` and one writer thread
behind a bounded buffer. ``offer`` never blocks and never wakes anybody: it
appends to a deque (atomic under the GIL, no lock, no condition variable),
and the writer thread drains it every ``drain_interval_s``. So the 100 Hz
loop pays no thread hand-off per message, and the writer wakes a few times a
second instead of three hundred. When the buffer holds ``maxsize`` messages a
new one is dropped and counted (``log_dropped`` in the status).

Failures never stop the loop and are never silent: every exception a write
raises (:class:`LogError` for disk full..., anything else for a bug) is
counted in ``log_errors``, the first of each kind is logged (stderr), and the
thread goes on with the next message; messages of chunks a write error
discarded are ``log_lost``.

Only the writer thread ever touches the writer: ``close`` asks it to drain the
buffer and finish the file, and waits a bounded time. A thread still stuck in
a write after that (a hung disk) keeps the writer; the file is left
unfinished (valid up to its last chunk: :func:`navkf.logs.recover`), never
closed under the thread's feet.
"""

from __future__ import annotations

import collections
import logging
import threading
from pathlib import Path
from typing import Any

from navkf.core.samples import Sample
from navkf.errors import LogError
from navkf.logs import LogWriter

__all__ = ["DropBuffer", "Item", "LogSink"]

log = logging.getLogger("navkf.service")

# (sample, log_time_ns) or (topic, encoded payload, log_time_ns, publish_time_ns)
Item = tuple[Sample, int] | tuple[str, bytes, int, int]


class DropBuffer:
    """One producer's bounded buffer: ``offer`` never blocks; when full it drops, counted.

    A deque (atomic under the GIL, no lock, no wake-up) that a consumer thread
    drains from ``items``; beyond ``maxsize`` a new item is dropped, counted in
    ``dropped``, and ``warning`` is logged once. The log sink and the Foxglove
    live view both sit behind one.
    """

    __slots__ = ("dropped", "items", "maxsize", "queued", "warning")

    def __init__(self, maxsize: int, warning: str) -> None:
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        self.maxsize = maxsize
        self.warning = warning
        self.queued = 0
        self.dropped = 0
        self.items: collections.deque[Item] = collections.deque()

    def offer(self, item: Item) -> bool:
        """Buffer one item; ``False`` (counted) if the buffer is full."""
        # one producer (the estimation loop): len() then append() cannot overshoot
        if len(self.items) >= self.maxsize:
            if self.dropped == 0:
                log.warning(self.warning)
            self.dropped += 1
            return False
        self.items.append(item)
        self.queued += 1
        return True


class LogSink:
    """A :class:`LogWriter` fed from a bounded buffer by one thread."""

    def __init__(
        self, writer: LogWriter, maxsize: int = 8192, *, drain_interval_s: float = 0.05
    ) -> None:
        self.buffer = DropBuffer(
            maxsize, "log buffer full: dropping log messages (counted as log_dropped)"
        )
        self.offer = self.buffer.offer
        """Buffer one message for the log; ``False`` (counted) if the buffer is full."""
        self.writer = writer
        self.errors = 0
        self.last_error = ""
        self.finished = False
        """The writer closed its file(s) with summary and footer."""
        self.stuck = False
        """``close`` gave up waiting for the writer thread."""
        self._kinds_reported: set[str] = set()
        self._paths: list[Path] = list(writer.paths)
        self._interval_s = drain_interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="navkf-log", daemon=True)
        self._thread.start()

    @property
    def paths(self) -> list[Path]:
        return list(self._paths)

    # -- the writer thread ----------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stop.wait(self._interval_s):
                self._drain()
                self._guard(self.writer.maybe_flush)
            self._drain()
        except BaseException as exc:  # _guard catches Exception: this is SystemExit & co.
            self._failed(exc, "log writer thread ended")
        finally:
            try:
                self.writer.close()
                self.finished = True
            except BaseException as exc:
                self._failed(exc, "cannot finish the log")
            self._paths = list(self.writer.paths)

    def _drain(self) -> None:
        buffer, writer = self.buffer.items, self.writer
        while buffer:
            item = buffer.popleft()
            if len(item) == 2:
                self._guard(writer.write, *item)
            else:
                self._guard(writer.write_raw, *item)
        self._paths = list(writer.paths)  # rotation adds files

    def _guard(self, fn: Any, *args: Any) -> None:
        try:
            fn(*args)
        except Exception as exc:
            self._failed(exc, "log write failed")

    def _failed(self, exc: BaseException, what: str) -> None:
        """Count one failure; say it on stderr the first time its kind occurs."""
        text = str(exc) if isinstance(exc, LogError) else f"{type(exc).__name__}: {exc}"
        kind = "LogError" if isinstance(exc, LogError) else type(exc).__name__
        self.errors += 1
        self.last_error = text
        if kind not in self._kinds_reported:
            self._kinds_reported.add(kind)
            log.error("%s (counted as log_errors): %s", what, text)

    # -- shutdown -------------------------------------------------------------------------------
    def close(self, timeout_s: float = 10.0) -> bool:
        """Write what is buffered and finish the MCAP file(s), waiting at most ``timeout_s``.

        Never raises. Returns whether the log was finished; if not, why is in
        ``last_error`` (or ``stuck``: the thread is still in a write and keeps
        the writer; the file stays valid up to its last chunk).
        """
        self._stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            self.stuck = True
            self.last_error = f"log writer thread still busy after {timeout_s:g} s"
            return False
        return self.finished

    def counters(self) -> dict[str, int]:
        written = self.writer.counters
        return {
            "log_queued": self.buffer.queued,
            "log_dropped": self.buffer.dropped,
            "log_errors": self.errors,
            "log_lost": written.get("lost", 0),
            "log_messages": written.get("messages", 0),
            "log_files": written.get("files", 0),
            "log_bytes": written.get("bytes", 0),
        }
