"""The navkf exception tree.

Every error navkf raises on purpose derives from :class:`NavkfError`; adapters
wrap third-party exceptions (``mcap``, ``zenoh``, ``can``, ``pymavlink``,
``serial``, TOML) with ``raise ... from exc`` at the boundary::

    NavkfError
    ├── ConfigError            invalid configuration (one message per problem)
    ├── SampleError            a sample the filter cannot accept (NaN, bad time)
    ├── LogError               an MCAP file cannot be read or written
    │   └── LogFormatError     corrupt / truncated / inconsistent file content
    ├── DriverError            a source cannot be opened or read
    │   └── DecodeError        a frame or message that does not decode
    └── TransportError         Zenoh session, publisher or query failure

The CLI turns any :class:`NavkfError` into one clear line on stderr and a
non-zero exit code; a traceback means a bug in navkf, never a user mistake.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "DecodeError",
    "DriverError",
    "LogError",
    "LogFormatError",
    "NavkfError",
    "SampleError",
    "TransportError",
]


class NavkfError(Exception):
    """Root of every error navkf raises on purpose."""


class ConfigError(NavkfError):
    """Invalid configuration. ``problems`` lists one message per problem."""

    def __init__(self, problems: list[str] | str) -> None:
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("; ".join(self.problems))


class SampleError(NavkfError):
    """A sample that cannot reach the filter (non-finite, bad timestamp...)."""


class LogError(NavkfError):
    """An MCAP log cannot be opened, read or written."""


class LogFormatError(LogError):
    """The content of an MCAP log is corrupt, truncated or inconsistent.

    ``path`` and ``offset`` (bytes from the start, when known) say where.
    """

    def __init__(self, message: str, *, path: str = "", offset: int | None = None) -> None:
        self.path = path
        self.offset = offset
        where = path + (f" at byte {offset}" if offset is not None else "")
        super().__init__(f"{where}: {message}" if where else message)


class DriverError(NavkfError):
    """A source (simulator, MAVLink link, CAN bus, log) cannot be opened or read."""


class DecodeError(DriverError):
    """A frame or message that does not decode into a sample.

    ``reason`` is a short counter name (``bad_stamp``, ``stamp_out_of_range``,
    ``not_json``...: :data:`navkf.core.wire.DECODE_REASONS`) for counting by kind.
    """

    def __init__(self, message: str, *, reason: str = "malformed") -> None:
        self.reason = reason
        super().__init__(message)


class TransportError(NavkfError):
    """A Zenoh session, publisher, subscriber or query failed."""
