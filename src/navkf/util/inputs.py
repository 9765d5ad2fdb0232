"""Files a user names, read under one rule: regular files only, a size cap per kind.

Every file navkf reads because a user or a config named it (a config, a
signing key, a TLS file, a DBC, a tlog, a CAN or flight log, an MCAP log)
goes through here. A FIFO, a socket, a device (``/dev/zero``, ``/dev/full``)
or a directory is refused before anything is read, so nothing blocks on it
or reads it without end; a regular file is read up to its kind's cap (a
``/proc`` file says it is empty and is not: the read itself is bounded). The
open is non-blocking, so even a file swapped for a FIFO after the check does
not hang. Each refusal is one line naming the file; the caller chooses the
exception (:class:`~navkf.errors.ConfigError`, exit 2, for a config or a file
a config names and ``--check`` reads; :class:`~navkf.errors.LogError`, exit 1,
for a log).
"""

from __future__ import annotations

import fcntl
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from navkf.errors import ConfigError, NavkfError

__all__ = [
    "CONFIG",
    "DBC",
    "LOG",
    "SIGNING_KEY",
    "TLOG",
    "TLS",
    "FileKind",
    "not_regular",
    "open_input",
    "read_input",
    "read_text_input",
    "regular_file",
]

_MIB = 1024 * 1024


@dataclass(frozen=True, slots=True)
class FileKind:
    """What a file is for (its name in messages) and how many bytes it may have (None: streamed)."""

    label: str
    max_bytes: int | None


CONFIG = FileKind("config", 1 * _MIB)
"""A TOML config (the embedded default is 1.5 kB: a megabyte of config is a mistake)."""
SIGNING_KEY = FileKind("signing key", 4096)
"""A MAVLink signing key: 32 raw bytes or 64 hex digits (and whitespace)."""
TLS = FileKind("TLS file", 1 * _MIB)
"""A PEM certificate, CA bundle or key."""
DBC = FileKind("DBC", 64 * _MIB)
"""A CAN database (the largest public vehicle DBCs are a few MB)."""
TLOG = FileKind("tlog", 1024 * _MIB)
"""A MAVLink telemetry log, read whole (1 GiB: some 50 hours of a 57600-baud link)."""
LOG = FileKind("log", None)
"""An MCAP, CAN or flight log: read by a streaming reader, so no cap here."""


def _what(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    return "not a file"


def _refuse(
    kind: FileKind, path: Path, why: str, error: type[NavkfError], where: str
) -> NavkfError:
    if where:
        return error(f"{where}: {str(path)!r} {why}")
    return error(f"{path}: {why}")


def _unopened(kind: FileKind, exc: OSError, where: str) -> str:
    return f"cannot {'be read' if where else 'open ' + kind.label} ({exc.strerror or exc})"


def regular_file(
    path: str | os.PathLike[str],
    kind: FileKind,
    *,
    error: type[NavkfError] = ConfigError,
    where: str = "",
) -> Path:
    """``path`` (``~`` expanded) if it is a regular file, else ``error`` with one line.

    For libraries that open the file themselves (python-can, pyulog); :func:`open_input`
    also guards the open.
    """
    target = Path(path).expanduser()
    why = _why_not(target, kind, where)
    if why:
        raise _refuse(kind, target, why, error, where)
    return target


def not_regular(path: str | os.PathLike[str]) -> str:
    """Why ``path`` is refused (``"is a FIFO, not a regular file"``); "" for a regular file.

    For checks that report rather than raise (command-line arguments).
    """
    return _why_not(Path(path).expanduser(), LOG, "-")


def _why_not(target: Path, kind: FileKind, where: str) -> str:
    try:
        mode = os.stat(target).st_mode
    except OSError as exc:
        return _unopened(kind, exc, where)
    return "" if stat.S_ISREG(mode) else f"is {_what(mode)}, not a regular file"


def open_input(
    path: str | os.PathLike[str],
    kind: FileKind,
    *,
    error: type[NavkfError] = ConfigError,
    where: str = "",
) -> BinaryIO:
    """``path`` opened for reading if it is a regular file, else ``error`` with one line."""
    target = Path(path).expanduser()
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer (the check comes after)
        fd = os.open(target, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as exc:
        raise _refuse(kind, target, _unopened(kind, exc, where), error, where) from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise _refuse(kind, target, f"is {_what(mode)}, not a regular file", error, where)
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_input(
    path: str | os.PathLike[str],
    kind: FileKind,
    *,
    error: type[NavkfError] = ConfigError,
    where: str = "",
) -> bytes:
    """The bytes of a regular file of at most ``kind.max_bytes``; else ``error``, one line."""
    with open_input(path, kind, error=error, where=where) as stream:
        try:
            data = stream.read() if kind.max_bytes is None else stream.read(kind.max_bytes + 1)
        except OSError as exc:
            raise _refuse(
                kind, Path(path), f"cannot be read ({exc.strerror or exc})", error, where
            ) from None
    if kind.max_bytes is not None and len(data) > kind.max_bytes:
        raise _refuse(
            kind,
            Path(path),
            f"is larger than the {_size(kind.max_bytes)} a {kind.label} may have",
            error,
            where,
        )
    return data


def read_text_input(
    path: str | os.PathLike[str],
    kind: FileKind,
    *,
    error: type[NavkfError] = ConfigError,
    where: str = "",
) -> str:
    """:func:`read_input` decoded as UTF-8; not UTF-8 is ``error`` too."""
    data = read_input(path, kind, error=error, where=where)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _refuse(kind, Path(path), f"is not UTF-8 text ({exc})", error, where) from None


def _size(n: int) -> str:
    return f"{n // _MIB} MiB" if n >= _MIB and n % _MIB == 0 else f"{n} bytes"
