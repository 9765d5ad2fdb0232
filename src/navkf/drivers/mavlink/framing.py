"""MAVLink packets out of a byte stream or datagrams, every bad byte counted.

:class:`Framer` splits bytes into packets and decodes each with pymavlink's
generated ``MAVLink.decode`` (CRC with the message's CRC-extra, payload
unpacking, MAVLink 1 and 2). It differs from pymavlink's ``parse_char`` loop
where damage is concerned:

* a frame that fails (wrong CRC, bad length or flags) is rejected and the
  search for the next start byte resumes at the byte after its start, not after
  its claimed length: a corrupted length byte does not swallow the good packets
  behind it;
* a datagram link (UDP) never carries a packet across datagrams, so what is
  left at the end of a datagram is a ``truncated`` packet, and it does not
  corrupt the next datagram; a stream link (TCP, serial) keeps the tail for
  the next read;
* bytes inside a frame already rejected are not counted again while the search
  for the next start byte walks through them: one damaged packet, one reject
  (a start byte inside it may still begin a good packet);
* a frame of an unknown message id (no CRC-extra to check it with) is one ``unknown_id``
  reject, searched inside like a failed one (a start byte in noise followed by bytes that
  read as an unknown id must not swallow the good packets behind it); bytes before a start
  byte are one ``garbage`` reject per run.

Rejection reasons: ``garbage``, ``truncated``, ``bad_crc``, ``bad_length``,
``bad_flags``, ``bad_payload``, ``unknown_id``.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from navkf.drivers.mavlink import dialect

__all__ = ["REJECT_REASONS", "Frame", "Framer"]

STX_V1 = 0xFE
STX_V2 = 0xFD
_SIGNED = 0x01
MAX_BUFFER = 1 << 16  # a stream link keeps at most this much undecoded tail

REJECT_REASONS = (
    "garbage",
    "truncated",
    "bad_crc",
    "bad_length",
    "bad_flags",
    "bad_payload",
    "unknown_id",
)

Frame = tuple[Any, bytes, str]
"""``(message or None, packet bytes, reject reason or "")``."""


def _reason(exc: Exception) -> str:
    text = str(exc)
    if "CRC" in text:
        return "bad_crc"
    if "length" in text:
        return "bad_length"
    return "bad_payload"


class Framer:
    """Packets from bytes. ``datagram``: every ``feed`` is whole packets (UDP)."""

    def __init__(self, *, datagram: bool) -> None:
        self.datagram = datagram
        # decode() only: no file, no signing key (signatures: navkf.drivers.mavlink.signing)
        self.parser = dialect.MAVLink(None)
        self._tail = b""

    def feed(self, data: bytes) -> Iterator[Frame]:
        """The frames in ``data`` (plus a stream's tail from before), in order."""
        buf = self._tail + data if self._tail else data
        self._tail = b""
        n = len(buf)
        i = 0
        decode = self.parser.decode
        known = dialect.mavlink_map
        reported = 0  # bytes before this are in a frame already rejected (resync inside it)
        while i < n:
            stx = buf[i]
            if stx != STX_V2 and stx != STX_V1:
                j2 = buf.find(b"\xfd", i)
                j1 = buf.find(b"\xfe", i)
                j = min(j for j in (j1, j2, n) if j >= 0)
                if j > reported:
                    yield None, buf[max(i, reported) : j], "garbage"
                i = j
                continue
            if stx == STX_V2:
                if n - i < 10:
                    length = 0
                else:
                    flags = buf[i + 2]
                    if flags & ~_SIGNED:
                        if i >= reported:
                            yield None, buf[i : i + 1], "bad_flags"
                            reported = i + 1
                        i += 1
                        continue
                    length = 12 + buf[i + 1] + (13 if flags & _SIGNED else 0)
                    msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            elif n - i < 6:
                length = 0
            else:
                length = 8 + buf[i + 1]
                msg_id = buf[i + 5]
            if length == 0 or n - i < length:
                if not self.datagram:
                    self._tail = buf[i:] if n - i <= MAX_BUFFER else b""
                    return
                # a start byte inside a frame already rejected is no new reject when what it
                # claims runs past the datagram: the bytes after that frame are still counted
                if i >= reported:
                    yield None, buf[i:], "truncated"
                    reported = n
                i += 1
                continue
            packet = buf[i : i + length]
            if msg_id not in known:
                # no CRC-extra to check it with: no more trusted than a bad CRC, so the search
                # resumes inside it (a stray start byte in noise must not swallow what follows)
                if i + length > reported:
                    yield None, packet, "unknown_id"
                    reported = i + length
                i += 1
                continue
            try:
                msg = decode(bytearray(packet))
            except Exception as exc:  # pymavlink's MAVError, struct errors: one bad frame
                if i + length > reported:
                    yield None, packet, _reason(exc)
                    reported = i + length
                i += 1
                continue
            yield msg, packet, ""
            i += length

    def finish(self) -> Iterator[Frame]:
        """A stream's undecodable tail at its end (EOF, link lost): ``truncated``."""
        if self._tail:
            tail, self._tail = self._tail, b""
            yield None, tail, "truncated"
