"""MAVLink 2 message signing: which packets a signed link accepts, and why not.

A signed packet ends with a 13-byte block: link id (1), timestamp (6, little
endian, units of 10 µs since 2015-01-01 UTC), signature (6): the first 6
bytes of ``SHA-256(secret_key + header + payload + CRC + link id +
timestamp)``. :class:`SignatureCheck` accepts a packet when

* it is signed, the signature matches the key (else ``bad_signature``), and
* its timestamp is newer than the last accepted one of its stream
  ``(link id, system, component)``; a stream seen for the first time must be
  at most one minute older than the newest timestamp accepted (or, live,
  than the local clock) — else ``replayed``;
* its timestamp is at most :data:`MAX_AHEAD_S` ahead of its arrival time
  (else ``future``, with an event): one genuine packet far in the future
  would otherwise lock its stream out until then;

or, unsigned (MAVLink 1 included), when its message name is in
``allow_unsigned`` (else ``unsigned``). These are the rules of the MAVLink
signing specification, which also asks that the timestamps outlive a
restart: :class:`TimestampStore` keeps them in a file per key. pymavlink's
own check (``MAVLink.signing``) is not used because it records a stream's
timestamp *before* it verifies the signature: one forged packet with a
far-future timestamp would make every later genuine packet of that stream
look replayed.

The key is held only by :class:`SigningKey`, whose ``repr`` and ``str`` do
not show it; errors name the key *file*, never its content.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
import time
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from navkf.errors import ConfigError
from navkf.util.inputs import SIGNING_KEY, read_input

__all__ = [
    "MAX_AHEAD_S",
    "MAX_STREAMS",
    "SIGNING_EPOCH_S",
    "SignatureCheck",
    "SigningKey",
    "TimestampStore",
    "default_state_path",
    "is_signed",
    "load_key",
    "signing_timestamp",
]

SIGNING_EPOCH_S = 1420070400
"""2015-01-01T00:00:00Z, the origin of MAVLink signing timestamps."""

IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
_NEW_STREAM_WINDOW = 6_000_000  # one minute in 10 µs units
MAX_AHEAD_S = 60.0
"""A signed timestamp further ahead of the local clock than this is refused (``future``)."""
_MAX_AHEAD = round(MAX_AHEAD_S * 1e5)
MAX_STREAMS = 4096
"""Streams (link id, system, component) remembered at most; a new one beyond: refused."""


def is_signed(packet: bytes | bytearray) -> bool:
    """The packet has a signature block (MAVLink 2, incompat flag 0x01); valid or not."""
    return bool(packet[0] == 0xFD and packet[2] & IFLAG_SIGNED and len(packet) > SIGNATURE_LEN)


def signing_timestamp(unix_ns: int) -> int:
    """A MAVLink signing timestamp (10 µs units since 2015) for a UNIX time in ns."""
    return max(0, (unix_ns - SIGNING_EPOCH_S * 10**9) // 10_000)


class SigningKey:
    """A 32-byte MAVLink signing secret; never shown by ``repr``/``str``."""

    __slots__ = ("_secret", "path")

    def __init__(self, secret: bytes, path: str = "") -> None:
        if len(secret) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        self._secret = bytes(secret)
        self.path = path

    @property
    def secret(self) -> bytes:
        return self._secret

    def __repr__(self) -> str:
        return f"SigningKey(<32 bytes from {self.path or 'memory'}>)"

    __str__ = __repr__


def load_key(path: str | os.PathLike[str]) -> SigningKey:
    """The key in ``path``: exactly 32 raw bytes, or 64 hex digits (whitespace around ignored).

    :class:`ConfigError` naming the file (and what is wrong with its size or
    form, never its content) otherwise.
    """
    where = str(path)
    data = read_input(path, SIGNING_KEY, where="signing_key")
    if len(data) == 32:
        return SigningKey(data, where)
    text = data.strip()
    if len(text) == 64:
        try:
            return SigningKey(bytes.fromhex(text.decode("ascii")), where)
        except (UnicodeDecodeError, ValueError):
            pass
    raise ConfigError(
        f"signing_key {where}: expected 32 raw bytes or 64 hex digits, the file has "
        f"{len(data)} bytes"
    )


class SignatureCheck:
    """Accept or reject each packet of a signed link; counts in ``counters``.

    ``initial_timestamp``: the local clock as a signing timestamp (live links:
    :func:`signing_timestamp` of the wall clock; logs: 0). ``events``: notes a
    user must see (the first packet refused as ``future``), each raised once.
    """

    def __init__(
        self, key: SigningKey, allow_unsigned: Iterable[str] = (), initial_timestamp: int = 0
    ) -> None:
        self._key = key
        self.allow_unsigned = frozenset(allow_unsigned)
        self.timestamp = initial_timestamp
        self.counters: Counter[str] = Counter()
        self.events: list[str] = []
        self.changed = False  # an accepted timestamp not yet persisted (:class:`TimestampStore`)
        self._streams: dict[tuple[int, int, int], int] = {}

    def check(
        self,
        packet: bytes | bytearray,
        name: str,
        system: int,
        component: int,
        now_ns: int | None = None,
    ) -> str | None:
        """``None`` if accepted, else why not (``unsigned``, ``bad_signature``, ``replayed``...).

        Also ``future`` and ``too_many_streams`` (more than :data:`MAX_STREAMS`).

        ``now_ns``: the packet's arrival (UNIX ns; a log's recorded time): a
        signed timestamp more than :data:`MAX_AHEAD_S` ahead of it is ``future``
        (one such packet would otherwise make every genuine one ``replayed``).
        """
        if not is_signed(packet):
            if name in self.allow_unsigned:
                self.counters["unsigned_allowed"] += 1
                return None
            return "unsigned"
        digest = hashlib.sha256(self._key.secret)
        digest.update(packet[:-6])
        if digest.digest()[:6] != bytes(packet[-6:]):
            return "bad_signature"
        link_id = packet[-13]
        timestamp = int.from_bytes(packet[-12:-6], "little")
        if now_ns is not None:
            ahead = timestamp - signing_timestamp(now_ns)
            if ahead > _MAX_AHEAD:
                if not self.counters["future"]:
                    self.events.append(
                        f"a signed packet of system {system} component {component} is "
                        f"{ahead / 1e5:.0f} s ahead of the local clock: refused as `future` "
                        f"(more than {MAX_AHEAD_S:g} s ahead; counted); is a clock wrong?"
                    )
                self.counters["future"] += 1
                return "future"
        stream = (link_id, system, component)
        last = self._streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return "replayed"
        elif timestamp + _NEW_STREAM_WINDOW < self.timestamp:
            return "replayed"
        if last is None and len(self._streams) >= MAX_STREAMS:
            return "too_many_streams"
        self._streams[stream] = timestamp
        if timestamp > self.timestamp:
            self.timestamp = timestamp
        self.changed = True
        self.counters["signed_accepted"] += 1
        return None

    @classmethod
    def live(cls, key: SigningKey, allow_unsigned: Iterable[str] = ()) -> SignatureCheck:
        """A check whose clock starts at the wall clock (an old capture is a replay)."""
        return cls(key, allow_unsigned, signing_timestamp(time.time_ns()))

    # -- persistence (TimestampStore) ---------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """The newest timestamp and each stream's, as JSON-able data."""
        self.changed = False
        streams = [[*stream, ts] for stream, ts in self._streams.items()]
        return {"version": 1, "timestamp": self.timestamp, "streams": streams}

    def restore(self, data: Any, now_ns: int) -> int:
        """Take the stored timestamps (those at most :data:`MAX_AHEAD_S` ahead of ``now_ns``).

        Returns how many stored streams were dropped as beyond the cap. :class:`ValueError`
        if ``data`` is not what :meth:`snapshot` writes.
        """
        if not isinstance(data, dict) or data.get("version") != 1:
            raise ValueError("not a navkf signing state (version 1)")
        limit = signing_timestamp(now_ns) + _MAX_AHEAD
        timestamp, streams = data.get("timestamp"), data.get("streams")
        if not isinstance(timestamp, int) or not isinstance(streams, list):
            raise ValueError("timestamp or streams missing")
        dropped = 0
        for entry in streams[:MAX_STREAMS]:
            if not (
                isinstance(entry, list)
                and len(entry) == 4
                and all(isinstance(v, int) and v >= 0 for v in entry)
            ):
                raise ValueError(f"bad stream entry {entry!r:.40}")
            link_id, system, component, ts = entry
            if ts > limit:
                dropped += 1
                continue
            key = (link_id, system, component)
            self._streams[key] = max(ts, self._streams.get(key, 0))
        self.timestamp = max(self.timestamp, min(timestamp, limit))
        return dropped


class TimestampStore:
    """The signing timestamps of one key, kept in ``path`` across restarts.

    The MAVLink signing specification asks a receiver to keep the last
    timestamp of each key in persistent storage: without it, packets captured
    in the minute before a restart are accepted again after it. The file is
    JSON (``version``, ``timestamp``, ``streams`` as ``[link_id, system,
    component, timestamp]``), written whole to a temporary file and renamed,
    so a crash leaves the previous one. It holds no key material; its default
    name is a digest of the key (:func:`default_state_path`).
    """

    MAX_BYTES = 1 << 20

    def __init__(self, path: Path) -> None:
        self.path = path

    def load(self) -> Any | None:
        """The stored data (``None``: no file yet). :class:`ValueError` if it is unreadable."""
        try:
            if not stat.S_ISREG(os.stat(self.path).st_mode):  # a FIFO would block the open
                raise ValueError("not a regular file")
            with open(self.path, "rb") as f:
                raw = f.read(self.MAX_BYTES + 1)
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise ValueError(exc.strerror or str(exc)) from None
        if len(raw) > self.MAX_BYTES:
            raise ValueError(f"larger than {self.MAX_BYTES} bytes")
        try:
            return json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise ValueError(f"not JSON ({exc})") from None

    def save(self, check: SignatureCheck) -> None:
        """Write ``check``'s timestamps (:class:`OSError` if it cannot be)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(check.snapshot()), encoding="utf-8")
        os.replace(tmp, self.path)


def default_state_path(key: SigningKey, state_dir: Path) -> Path:
    """``STATE_DIR/signing/<digest>.json``: one file per key, named without revealing it."""
    digest = hashlib.sha256(b"navkf signing state\0" + key.secret).hexdigest()[:16]
    return state_dir / "signing" / f"{digest}.json"
