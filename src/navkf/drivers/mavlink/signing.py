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

or, unsigned (MAVLink 1 included), when its message name is in
``allow_unsigned`` (else ``unsigned``). These are the rules of the MAVLink
signing specification. pymavlink's own check (``MAVLink.signing``) is not
used because it records a stream's timestamp *before* it verifies the
signature: one forged packet with a far-future timestamp would make every
later genuine packet of that stream look replayed.

The key is held only by :class:`SigningKey`, whose ``repr`` and ``str`` do
not show it; errors name the key *file*, never its content.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

from navkf.errors import ConfigError

__all__ = [
    "SIGNING_EPOCH_S",
    "SignatureCheck",
    "SigningKey",
    "is_signed",
    "load_key",
    "signing_timestamp",
]

SIGNING_EPOCH_S = 1420070400
"""2015-01-01T00:00:00Z, the origin of MAVLink signing timestamps."""

IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
_NEW_STREAM_WINDOW = 6_000_000  # one minute in 10 µs units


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
    try:
        data = Path(path).expanduser().read_bytes()
    except OSError as exc:
        raise ConfigError(f"signing_key {where}: cannot read it ({exc.strerror})") from None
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
    :func:`signing_timestamp` of the wall clock; logs: 0).
    """

    def __init__(
        self, key: SigningKey, allow_unsigned: Iterable[str] = (), initial_timestamp: int = 0
    ) -> None:
        self._key = key
        self.allow_unsigned = frozenset(allow_unsigned)
        self.timestamp = initial_timestamp
        self.counters: Counter[str] = Counter()
        self._streams: dict[tuple[int, int, int], int] = {}

    def check(
        self, packet: bytes | bytearray, name: str, system: int, component: int
    ) -> str | None:
        """``None`` if accepted, else why not: ``unsigned``, ``bad_signature``, ``replayed``."""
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
        stream = (link_id, system, component)
        last = self._streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return "replayed"
        elif timestamp + _NEW_STREAM_WINDOW < self.timestamp:
            return "replayed"
        self._streams[stream] = timestamp
        if timestamp > self.timestamp:
            self.timestamp = timestamp
        self.counters["signed_accepted"] += 1
        return None

    @classmethod
    def live(cls, key: SigningKey, allow_unsigned: Iterable[str] = ()) -> SignatureCheck:
        """A check whose clock starts at the wall clock (an old capture is a replay)."""
        return cls(key, allow_unsigned, signing_timestamp(time.time_ns()))
