"""Reading MCAP logs in log-time order, finished or not, and saying what is wrong.

:class:`LogReader` walks the file's records itself (so every problem has a
byte offset), parses each non-message record with the ``mcap`` package's
record classes and unpacks message records with one ``struct`` call, so it
reads finished files and files that were never finished (no summary: a
crashed writer) the same way, and keeps everything that is valid:

* chunks are visited in ``message_start_time`` order and merged, so messages
  come out in log-time order (ties keep their order in the file);
* a truncated or corrupt record ends the scan there, a chunk that fails to
  decompress or its CRC is skipped, a chunk declaring more than
  :attr:`LogReader.max_chunk_bytes` (default 64 MiB, ``$NAVKF_MAX_CHUNK_MB``)
  or compressed more than :attr:`LogReader.max_chunk_ratio` (100:1,
  ``$NAVKF_MAX_CHUNK_RATIO``) is skipped unread, no chunk decompresses to
  more than it declares (a decompression bomb costs nothing beyond that), a
  message whose channel is missing is skipped; each is a :class:`LogProblem`
  (kind, reason, byte offset), counted in :attr:`LogReader.counters` and,
  with ``strict=True``, raised at once as :class:`~navkf.errors.LogFormatError`.

:meth:`LogReader.iter_raw` yields ``(topic, log_time_ns, data)`` (the fast
path: decode only what you need); :meth:`LogReader.iter_samples` decodes
``/navkf/...`` messages with :func:`navkf.core.wire.decode` and also reports
non-finite measurements and stamps going backwards per topic.
"""

from __future__ import annotations

import bisect
import heapq
import io
import math
import os
import struct
import zlib
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any, BinaryIO

import lz4.frame  # type: ignore[import-untyped]
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Footer,
    Header,
    McapRecord,
    Metadata,
    Schema,
    Statistics,
)

from navkf.core import wire
from navkf.core.samples import AccelSample, PositionFix, Sample
from navkf.errors import ConfigError, DecodeError, LogError, LogFormatError
from navkf.logs.writer import MAGIC
from navkf.util.closing import Closing
from navkf.util.inputs import LOG, open_input

__all__ = [
    "MAX_CHUNK_BYTES",
    "MAX_CHUNK_ENV",
    "MAX_CHUNK_RATIO",
    "MAX_RATIO_ENV",
    "ChunkInfo",
    "LogProblem",
    "LogReader",
    "RawMessage",
    "chunk_ceiling_bytes",
    "chunk_ratio_limit",
    "read_samples",
]

MAX_CHUNK_BYTES = 64 * 1024 * 1024
"""Default ceiling of one chunk's uncompressed size (navkf writes 1 MiB chunks, the mcap
libraries and rosbag2 1-4 MiB). A chunk that declares more is skipped unread, and counted.
Not 256 MiB: a chunk of the smallest (31-byte) messages holds ~7x its size in Python
objects: 534 MB at 64 MiB, ~2 GB at 256 MiB (docs/reliability.md)."""
MAX_CHUNK_ENV = "NAVKF_MAX_CHUNK_MB"
"""Environment variable that sets the ceiling, in MiB, for every command that reads MCAP."""
MAX_CHUNK_RATIO = 100.0
"""Default largest compression ratio of a chunk (declared / stored bytes). navkf's logs
compress 5-8:1; zeros 32768:1, a bomb's repeated records ~10000:1. It bounds the work a
file can ask for to 100x its size: the ceiling alone would let every 6 kB chunk cost 64 MiB."""
MAX_RATIO_ENV = "NAVKF_MAX_CHUNK_RATIO"
"""Environment variable that sets the largest compression ratio (e.g. ``1000``)."""

_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_FIELDS = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, length, then the message fields: 31 bytes
_CHUNK_FIXED = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_MAX_PROBLEMS_PER_KIND = 20
_MAX_REPEATS = 2 * 65536  # schema and channel ids are 16-bit
_NAMES = {int(op): op.name for op in Opcode}

_RECORD_TYPES: dict[int, Any] = {
    Opcode.HEADER: Header,
    Opcode.FOOTER: Footer,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.METADATA: Metadata,
    Opcode.STATISTICS: Statistics,
}
# foreign exceptions a malformed record body can raise inside the mcap record parsers
_PARSE_ERRORS = (McapError, struct.error, UnicodeDecodeError, ValueError, IndexError)


def chunk_ceiling_bytes() -> int:
    """The chunk ceiling: ``$NAVKF_MAX_CHUNK_MB`` MiB if set, else :data:`MAX_CHUNK_BYTES`."""
    mib = _env_number(MAX_CHUNK_ENV, "a number of MiB")
    return MAX_CHUNK_BYTES if mib is None else int(mib * 1024 * 1024)


def chunk_ratio_limit() -> float:
    """The largest compression ratio: ``$NAVKF_MAX_CHUNK_RATIO`` or :data:`MAX_CHUNK_RATIO`."""
    ratio = _env_number(MAX_RATIO_ENV, "a ratio such as 100")
    return MAX_CHUNK_RATIO if ratio is None else ratio


def _env_number(name: str, what: str) -> float | None:
    text = os.environ.get(name, "").strip()
    if not text:
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= 2**40:
        raise ConfigError(f"{name}={text!r}: expected {what}, > 0")
    return value


def _opname(opcode: int) -> str:
    return _NAMES.get(opcode, f"unknown (opcode 0x{opcode:02x})")


@dataclass(frozen=True, slots=True)
class LogProblem:
    """One thing wrong with a log: ``kind`` (a counter name), reason and where."""

    kind: str
    reason: str
    path: str
    offset: int | None = None

    def error(self) -> LogFormatError:
        return LogFormatError(self.reason, path=self.path, offset=self.offset)

    def __str__(self) -> str:
        return str(self.error())


@dataclass(frozen=True, slots=True)
class RawMessage:
    """A message record as stored: ``data`` is the encoded wire message."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    channel_id: int
    data: bytes


@dataclass(slots=True)
class ChunkInfo:
    """Where a chunk is and what its header says (all offsets are file bytes)."""

    offset: int
    length: int
    message_start_ns: int
    message_end_ns: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data_offset: int
    data_length: int
    messages: int = 0
    """Messages read from it (after iteration); 0 if it was skipped."""


@dataclass(slots=True)
class _Scan:
    header: Header | None = None
    footer: Footer | None = None
    statistics: Statistics | None = None
    finished: bool = False
    valid_end: int = 0
    chunks: list[ChunkInfo] = field(default_factory=list)
    loose: list[tuple[int, bytes]] = field(default_factory=list)  # (offset, message body)


class LogReader(Closing):
    """An open MCAP log. The structure is scanned on open; messages on iteration.

    Raises :class:`~navkf.errors.LogError` if the file cannot be opened and
    :class:`~navkf.errors.LogFormatError` if it is not an MCAP file at all.
    Everything else wrong is collected in :attr:`problems` / :attr:`counters`
    (raised instead when ``strict``). ``validate_crcs`` checks each chunk's
    CRC (a chunk that fails is skipped: its bytes are not what was written).
    ``max_chunk_bytes``: the largest uncompressed chunk read (None:
    :func:`chunk_ceiling_bytes`); a larger one is skipped as ``oversized_chunk``, as is a
    compressed one declaring more than ``max_chunk_ratio`` times its stored size (None:
    :func:`chunk_ratio_limit`).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        strict: bool = False,
        validate_crcs: bool = True,
        max_chunk_bytes: int | None = None,
        max_chunk_ratio: float | None = None,
    ) -> None:
        self.path = Path(path)
        self.max_chunk_bytes = chunk_ceiling_bytes() if max_chunk_bytes is None else max_chunk_bytes
        self.max_chunk_ratio = chunk_ratio_limit() if max_chunk_ratio is None else max_chunk_ratio
        self.strict = strict
        self.validate_crcs = validate_crcs
        self.problems: list[LogProblem] = []
        """The first few problems of each kind (all of them are counted)."""
        self.counters: Counter[str] = Counter()
        """Problems by kind, plus ``messages`` read and ``chunks`` decoded."""
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.lost_spans: list[tuple[int, int]] = []
        """Log-time spans (ns) of chunks known to be lost: truncated, corrupt, bad CRC."""
        self._topic_of: dict[int, str] = {}
        self._visited: set[int] = set()  # chunks whose problems are already reported
        self._passed = False  # loose messages' problems already reported
        self._sampled: set[str] = set()  # topics whose sample problems are already reported
        self._warned: set[tuple[str, object]] = set()
        # one decompression context for every chunk: a fresh one costs 14 us, nearly as much
        # as decompressing a one-second chunk of a 100 Hz log (one thread reads a reader)
        self._zstd = zstandard.ZstdDecompressor()
        # a regular file only: a FIFO or a device is refused before any read
        self._file: BinaryIO = open_input(self.path, LOG, error=LogError)
        self.size_bytes = os.fstat(self._file.fileno()).st_size
        try:
            self._scan = self._scan_structure()
        except OSError as exc:  # e.g. /proc/self/mem: a "regular file" that cannot be read
            self._file.close()
            raise LogError(f"{self.path}: cannot read log: {exc.strerror or exc}") from None
        except BaseException:
            self._file.close()
            raise

    # -- structure ------------------------------------------------------------------------------

    @property
    def header(self) -> Header | None:
        """The MCAP header (profile, library), if it could be read."""
        return self._scan.header

    @property
    def finished(self) -> bool:
        """Whether the file ends with a footer and the closing magic (a clean close)."""
        return self._scan.finished

    @property
    def statistics(self) -> Statistics | None:
        """The summary's statistics record (finished files only)."""
        return self._scan.statistics

    @property
    def chunks(self) -> list[ChunkInfo]:
        return list(self._scan.chunks)

    @property
    def valid_end(self) -> int:
        """Bytes from the start of the file that form complete records."""
        return self._scan.valid_end

    @property
    def topics(self) -> dict[str, Channel]:
        """Channels by topic (the first channel of each topic)."""
        out: dict[str, Channel] = {}
        for channel in self.channels.values():
            out.setdefault(channel.topic, channel)
        return out

    def schema_of(self, channel: Channel) -> Schema | None:
        return self.schemas.get(channel.schema_id)

    def _problem(self, kind: str, reason: str, offset: int | None = None) -> None:
        problem = LogProblem(kind, reason, str(self.path), offset)
        if self.strict:
            raise problem.error()
        self.counters[kind] += 1
        if self.counters[kind] <= _MAX_PROBLEMS_PER_KIND:
            self.problems.append(problem)

    def _once(self, kind: str, key: object, reason: str, offset: int | None = None) -> None:
        if (kind, key) not in self._warned:
            self._warned.add((kind, key))
            self._problem(kind, reason, offset)

    def _scan_structure(self) -> _Scan:
        scan = _Scan()
        f = self._file
        size = self.size_bytes
        magic = f.read(len(MAGIC))
        if magic != MAGIC:
            why = "file too short" if len(magic) < len(MAGIC) else f"bad magic {magic!r}"
            raise LogFormatError(f"not an MCAP file ({why})", path=str(self.path), offset=0)
        pos = len(MAGIC)
        scan.valid_end = pos
        while True:
            if pos == size:
                self._problem(
                    "unfinished",
                    f"file ends after {size} bytes without a footer: never finished "
                    "(crashed writer?); `navkf log recover` rewrites it",
                    pos,
                )
                break
            head = f.read(_RECORD_HEAD.size)
            if len(head) < _RECORD_HEAD.size:
                self._problem(
                    "truncated", f"truncated: {len(head)}-byte partial record header", pos
                )
                break
            opcode, length = _RECORD_HEAD.unpack(head)
            body_at = pos + _RECORD_HEAD.size
            if length > size - body_at:
                if opcode == Opcode.CHUNK and size - body_at >= 16:
                    start, end = struct.unpack("<QQ", f.read(16))
                    if start <= end:
                        self.lost_spans.append((start, end))
                self._problem(
                    "truncated",
                    f"truncated {_opname(opcode)} record: declares {length} bytes, "
                    f"{size - body_at} remain",
                    pos,
                )
                break
            if opcode == Opcode.CHUNK:
                chunk = self._read_chunk_header(pos, length)
                if chunk is not None:
                    scan.chunks.append(chunk)
                f.seek(body_at + length)
            else:
                body = f.read(length)
                if opcode == Opcode.MESSAGE:
                    scan.loose.append((pos, body))
                elif opcode in _RECORD_TYPES:
                    self._structural(scan, opcode, body, pos)
                elif opcode not in _NAMES:
                    self.counters["unknown_records"] += 1
            pos = body_at + length
            scan.valid_end = pos
            if scan.footer is not None:
                tail = f.read(len(MAGIC))
                if tail == MAGIC:
                    scan.finished = True
                    scan.valid_end = pos + len(MAGIC)
                else:
                    self._problem("truncated", "footer not followed by the closing magic", pos)
                break
        if scan.header is None:
            self._problem("bad_record", "no header record at the start of the file", len(MAGIC))
        stats = scan.statistics
        if stats is not None and stats.chunk_count != len(scan.chunks):
            self._problem(
                "summary_mismatch",
                f"summary lists {stats.chunk_count} chunks, the file holds {len(scan.chunks)}",
            )
        for channel in self.channels.values():
            if channel.schema_id != 0 and channel.schema_id not in self.schemas:
                self._problem(
                    "unknown_schema",
                    f"channel {channel.id} ({channel.topic}) refers to schema id "
                    f"{channel.schema_id}, which is not in the file",
                )
        return scan

    def _read_chunk_header(self, pos: int, length: int) -> ChunkInfo | None:
        fixed = self._file.read(_CHUNK_FIXED.size)
        try:
            start, end, usize, crc, clen = _CHUNK_FIXED.unpack(fixed)
            name = self._file.read(clen).decode("utf-8") if clen <= 64 else None
            (data_length,) = struct.unpack("<Q", self._file.read(8))
        except (struct.error, UnicodeDecodeError):
            name = None
        if name is None:
            self._problem("corrupt_chunk", "chunk header is unreadable", pos)
            return None
        data_offset = pos + _RECORD_HEAD.size + _CHUNK_FIXED.size + clen + 8
        if data_offset + data_length > pos + _RECORD_HEAD.size + length:
            self._problem(
                "corrupt_chunk",
                f"chunk declares {data_length} data bytes, its record holds "
                f"{pos + _RECORD_HEAD.size + length - data_offset}",
                pos,
            )
            return None
        return ChunkInfo(pos, length, start, end, usize, crc, name, data_offset, data_length)

    def _structural(self, scan: _Scan, opcode: int, body: bytes, pos: int) -> None:
        """Parse a non-message record; an unreadable one is reported and skipped."""
        record = self._parse(opcode, body, pos)
        if record is None:
            return
        if isinstance(record, Header):
            if pos != len(MAGIC):
                self._problem("bad_record", "header record not at the start of the file", pos)
            scan.header = record
        elif isinstance(record, Footer):
            scan.footer = record
        elif isinstance(record, Statistics):
            scan.statistics = record
        elif isinstance(record, Metadata):
            self.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Schema | Channel):
            self._register(record)

    def _parse(self, opcode: int, body: bytes, pos: int, report: bool = True) -> McapRecord | None:
        try:
            record: McapRecord = _RECORD_TYPES[opcode].read(ReadDataStream(io.BytesIO(body)))
        except _PARSE_ERRORS as exc:
            if report:
                self._problem("bad_record", f"unreadable {_opname(opcode)} record ({exc!r})", pos)
            return None
        return record

    def _register(self, record: Schema | Channel) -> None:
        if isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif record.id not in self.channels:
            self.channels[record.id] = record
            self._topic_of[record.id] = record.topic

    # -- messages -------------------------------------------------------------------------------

    def iter_raw(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, bytes]]:
        """``(topic, log_time_ns, data)`` of every readable message, in log-time order."""
        return self._iter(topics, full=False)  # no wrapper generator: this is the hot path

    def iter_messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Every readable message with all its record fields, in log-time order."""
        for topic, log_time, data, publish, seq, cid in self._iter(topics, full=True):
            yield RawMessage(topic, log_time, publish, seq, cid, data)

    def iter_samples(self, topics: Iterable[str] | None = None) -> Iterator[tuple[int, Sample]]:
        """``(log_time_ns, sample)`` of every ``/navkf/...`` message that decodes.

        Messages that do not decode are skipped (``decode_error``). Non-finite
        measurements (``nonfinite``) and stamps going backwards on a topic
        (``stamp_backwards``) are reported and still yielded: the pipeline
        rejects and counts them exactly as it does live.
        """
        wanted = set(wire.TOPICS if topics is None else topics)
        for topic in wanted - set(wire.TOPICS):
            self._once("unknown_topic", topic, f"{topic}: not a navkf topic, cannot decode")
        for channel in self.channels.values():
            self._check_channel(channel)
        last_stamp: dict[str, int] = {}
        decode = wire.decode
        fresh = wanted - self._sampled  # a second pass over a topic does not count twice
        for topic, log_time, data in self._iter(wanted & set(wire.TOPICS), full=False):
            try:
                sample = decode(topic, data)
            except DecodeError as exc:
                if topic in fresh:
                    self._problem("decode_error", f"message at log time {log_time} ns: {exc}")
                continue
            stamp = sample.stamp_ns
            previous = last_stamp.get(topic)
            if previous is not None and stamp < previous and topic in fresh:
                self._problem(
                    "stamp_backwards",
                    f"{topic}: stamp {stamp} ns after {previous} ns (log time {log_time} ns)",
                )
            last_stamp[topic] = stamp
            if topic in fresh and (
                (type(sample) is AccelSample and not math.isfinite(sample.accel_mps2))
                or (
                    type(sample) is PositionFix
                    and not (math.isfinite(sample.position_m) and math.isfinite(sample.std_m))
                )
            ):
                self._problem("nonfinite", f"{topic}: non-finite value at stamp {stamp} ns")
            yield log_time, sample
        self._sampled |= wanted

    def _check_channel(self, channel: Channel) -> None:
        spec = wire.TOPICS.get(channel.topic)
        if spec is None:
            return
        if channel.message_encoding != wire.MESSAGE_ENCODING:
            self._once(
                "unknown_schema",
                channel.id,
                f"{channel.topic}: message encoding {channel.message_encoding!r}, expected json",
            )
        schema = self.schemas.get(channel.schema_id)
        if schema is not None and (
            schema.name != spec.schema_name or schema.encoding != wire.SCHEMA_ENCODING
        ):
            self._once(
                "unknown_schema",
                channel.id,
                f"{channel.topic}: schema {schema.name!r} ({schema.encoding}), "
                f"expected {spec.schema_name!r} (jsonschema)",
            )

    def _iter(self, topics: Iterable[str] | None, *, full: bool) -> Iterator[Any]:
        self._check_open()
        selected = None if topics is None else frozenset(topics)
        chunks = sorted(self._scan.chunks, key=lambda c: (c.message_start_ns, c.offset))
        # pending: held-back messages decorated as (log_time, file offset, index, message),
        # so merges order ties by position in the file
        pending: list[Any] = self._loose_messages(selected, full) if self._scan.loose else []
        total = len(pending)
        last_end = -1
        for i, chunk in enumerate(chunks):
            messages = self._chunk_messages(chunk, selected, full)
            chunk.messages = len(messages)
            total += len(messages)
            if chunk.message_start_ns < last_end:
                self._once(
                    "log_time_backwards",
                    "chunks",
                    "chunks overlap in log time (messages not written in log-time order); "
                    "reordered",
                    chunk.offset,
                )
            last_end = max(last_end, chunk.message_end_ns)
            after = chunks[i + 1] if i + 1 < len(chunks) else None
            if not pending and (
                after is None
                or not messages
                or messages[-1][1] < after.message_start_ns
                or (messages[-1][1] == after.message_start_ns and after.offset > chunk.offset)
            ):
                yield from messages  # the usual case: chunks in order, nothing to merge
                continue
            decorated = [(m[1], chunk.offset, k, m) for k, m in enumerate(messages)]
            merged = list(heapq.merge(pending, decorated)) if pending else decorated
            if after is None:
                cut = len(merged)
            else:
                # nothing in a later chunk sorts before (its start time, its offset)
                bound = (after.message_start_ns, after.offset)
                cut = bisect.bisect_left(merged, bound, key=itemgetter(0, 1))
            for item in merged[:cut]:
                yield item[3]
            pending = merged[cut:]
        for item in pending:
            yield item[3]
        self.counters["messages"] = total
        stats = self._scan.statistics
        if selected is None and stats is not None and stats.message_count != total:
            self._once(
                "summary_mismatch",
                "messages",
                f"summary counts {stats.message_count} messages, {total} were readable",
            )

    def _loose_messages(self, selected: frozenset[str] | None, full: bool) -> list[Any]:
        """Messages outside chunks (unchunked files), decorated and sorted."""
        out: list[Any] = []
        report = not self._passed
        for pos, body in self._scan.loose:
            if len(body) < _MESSAGE_FIELDS.size:
                if report:
                    self._problem("bad_record", "message record shorter than its fields", pos)
                continue
            cid, seq, log_time, publish = _MESSAGE_FIELDS.unpack_from(body)
            topic = self._topic_of.get(cid)
            if topic is None:
                if report:
                    self._missing(cid, pos)
                continue
            if selected is not None and topic not in selected:
                continue
            data = body[_MESSAGE_FIELDS.size :]
            message = (
                (topic, log_time, data, publish, seq, cid) if full else (topic, log_time, data)
            )
            out.append((log_time, pos, 0, message))
        self._passed = True
        out.sort()
        return out

    def _missing(self, channel_id: int, pos: int, inner: int | None = None) -> None:
        where = "" if inner is None else f" (uncompressed offset {inner} in the chunk)"
        self._problem(
            "missing_channel",
            f"message on channel id {channel_id}, which has no channel record{where}",
            pos,
        )

    def _chunk_problem(
        self, report: bool, kind: str, reason: str, chunk: ChunkInfo, *, lost: bool = False
    ) -> None:
        """A problem inside a chunk; reported on the first pass over that chunk only."""
        if not report:
            return
        if lost:
            self.lost_spans.append((chunk.message_start_ns, chunk.message_end_ns))
        self._problem(kind, reason, chunk.offset)

    def _chunk_messages(
        self, chunk: ChunkInfo, selected: frozenset[str] | None, full: bool
    ) -> list[Any]:
        report = chunk.offset not in self._visited
        self._visited.add(chunk.offset)
        data = self._decompress(chunk, report)
        if data is None:
            return []
        if report:
            self.counters["chunks"] += 1
        topic_of = self._topic_of
        # the selected channels by id; a channel record inside the chunk extends it
        wanted = {c: t for c, t in topic_of.items() if selected is None or t in selected}
        unpack_head = _RECORD_HEAD.unpack_from
        unpack_message = _MESSAGE_RECORD.unpack_from
        out: list[Any] = []
        append = out.append
        in_order = True
        last = -1
        short = repeats = 0
        missing: dict[int, int] = {}  # channel id -> messages after the first, this chunk
        pos = 0
        end = len(data)
        while pos < end:
            if end - pos >= 31:
                # the hot loop: a whole message record header in one unpack
                opcode, length, cid, seq, log_time, publish = unpack_message(data, pos)
                nxt = pos + 9 + length
                if opcode == 5 and length >= 22 and nxt <= end:
                    topic = wanted.get(cid)
                    if topic is not None:
                        if log_time < last:
                            in_order = False
                        last = log_time
                        if full:
                            append((topic, log_time, data[pos + 31 : nxt], publish, seq, cid))
                        else:
                            append((topic, log_time, data[pos + 31 : nxt]))
                    elif report and cid not in topic_of:
                        if cid in missing:  # counted, not reported again: a flood costs a loop
                            missing[cid] += 1
                        else:
                            missing[cid] = 0
                            self._missing(cid, chunk.offset, pos)
                    pos = nxt
                    continue
            # any other record, a short or overrunning one, or the chunk's last bytes
            if end - pos < 9:
                why = f"chunk ends in a {end - pos}-byte partial record (uncompressed offset {pos})"
                self._chunk_problem(report, "corrupt_chunk", why, chunk)
                break
            opcode, length = unpack_head(data, pos)
            body = pos + 9
            nxt = body + length
            if nxt > end:
                why = f"{_opname(opcode)} record overruns its chunk (uncompressed offset {pos})"
                self._chunk_problem(report, "corrupt_chunk", why, chunk)
                break
            if opcode == Opcode.MESSAGE:
                # a complete message of >= 22 field bytes took the fast path above
                why = f"message record too short (uncompressed offset {pos})"
                self._chunk_problem(report, "bad_record", why, chunk)
                short += 1
                if short >= _MAX_PROBLEMS_PER_KIND:
                    why = f"{short} message records too short: the rest of the chunk skipped"
                    self._chunk_problem(report, "corrupt_chunk", why, chunk)
                    break
            elif opcode == Opcode.SCHEMA or opcode == Opcode.CHANNEL:
                if length >= 2 and int.from_bytes(data[body : body + 2], "little") in (
                    self.schemas if opcode == Opcode.SCHEMA else self.channels
                ):
                    # a repeat: the first record of an id wins, no need to parse it; writers
                    # repeat each at most once per chunk, so more than ids exist is a flood
                    repeats += 1
                    if repeats > _MAX_REPEATS:
                        why = (
                            f"more than {_MAX_REPEATS} repeated schema/channel records: "
                            f"the rest of the chunk skipped (uncompressed offset {pos})"
                        )
                        self._chunk_problem(report, "corrupt_chunk", why, chunk)
                        break
                    pos = nxt
                    continue
                record = self._parse(opcode, data[body:nxt], chunk.offset, report)
                if isinstance(record, Schema | Channel):
                    self._register(record)
                    if isinstance(record, Channel):
                        topic = topic_of.get(record.id)
                        if topic is not None and (selected is None or topic in selected):
                            wanted[record.id] = topic
            else:
                # a chunk holds schemas, channels and messages only (the MCAP spec); anything
                # else (zeros: opcode 0x00, a bomb's filler) is not walked record by record
                why = (
                    f"{_opname(opcode)} record in a chunk, which holds schemas, channels and "
                    f"messages only (uncompressed offset {pos}): the rest of the chunk skipped"
                )
                self._chunk_problem(report, "corrupt_chunk", why, chunk)
                break
            pos = nxt
        if missing:
            self.counters["missing_channel"] += sum(missing.values())
        if not in_order:
            self._once(
                "log_time_backwards",
                "in_chunk",
                "log time goes backwards inside a chunk (messages not written in log-time "
                "order); reordered",
                chunk.offset,
            )
            out.sort(key=itemgetter(1))
        return out

    def _decompress(self, chunk: ChunkInfo, report: bool) -> bytes | None:
        span = f"log time {chunk.message_start_ns}..{chunk.message_end_ns} ns"
        size = chunk.uncompressed_size
        if max(size, chunk.data_length) > self.max_chunk_bytes:
            # a decompression bomb, or a writer with huge chunks: nothing is read or allocated
            why = (
                f"chunk declares {max(size, chunk.data_length)} bytes, more than the "
                f"{self.max_chunk_bytes // (1024 * 1024)} MiB a chunk may have "
                f"(${MAX_CHUNK_ENV} raises it); {span} skipped"
            )
            self._chunk_problem(report, "oversized_chunk", why, chunk, lost=True)
            return None
        if chunk.compression and size > self.max_chunk_ratio * chunk.data_length:
            why = (
                f"chunk declares {size} bytes from {chunk.data_length} "
                f"({size / max(chunk.data_length, 1):.0f}:1, more than the "
                f"{self.max_chunk_ratio:g}:1 a chunk may have; ${MAX_RATIO_ENV} raises it); "
                f"{span} skipped"
            )
            self._chunk_problem(report, "oversized_chunk", why, chunk, lost=True)
            return None
        try:
            self._file.seek(chunk.data_offset)
            raw = self._file.read(chunk.data_length)
        except OSError as exc:  # the file failed under us (a disk error, a file cut short)
            why = f"chunk cannot be read ({exc.strerror or exc}); {span} lost"
            self._chunk_problem(report, "corrupt_chunk", why, chunk, lost=True)
            return None
        try:
            if chunk.compression == "zstd":
                # a frame that states its size is decompressed into a buffer of that size
                # whatever max_output_size says: refuse one that states more than the chunk
                stated = zstandard.frame_content_size(raw)
                if stated > size:
                    why = (
                        f"zstd chunk decompresses to {stated} bytes, its header says {size}; "
                        f"{span} lost"
                    )
                    self._chunk_problem(report, "corrupt_chunk", why, chunk, lost=True)
                    return None
                data: bytes = self._zstd.decompress(raw, max_output_size=max(size, 1))
            elif chunk.compression == "lz4":
                # streamed with a limit: one byte past the declared size says it lies
                data = lz4.frame.LZ4FrameDecompressor().decompress(raw, max_length=size + 1)
            elif chunk.compression == "":
                data = raw
            else:
                why = f"unsupported chunk compression {chunk.compression!r} ({span} skipped)"
                self._chunk_problem(report, "corrupt_chunk", why, chunk, lost=True)
                return None
        except (zstandard.ZstdError, RuntimeError, ValueError) as exc:
            why = f"{chunk.compression} chunk does not decompress ({exc}); {span} lost"
            self._chunk_problem(report, "corrupt_chunk", why, chunk, lost=True)
            return None
        if len(data) != size:
            got = (
                f"more than the {size} bytes its header says"
                if len(data) > size
                else f"{len(data)} bytes, its header says {size}"
            )
            why = f"chunk decompresses to {got}; {span} lost"
            self._chunk_problem(report, "corrupt_chunk", why, chunk, lost=True)
            return None
        if (
            self.validate_crcs
            and chunk.uncompressed_crc
            and zlib.crc32(data) != chunk.uncompressed_crc
        ):
            why = f"chunk CRC mismatch: not what was written; {span} skipped"
            self._chunk_problem(report, "crc_mismatch", why, chunk, lost=True)
            return None
        return data

    # -- lifetime -------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._file.closed:
            raise LogError(f"{self.path}: log reader is closed")

    def close(self) -> None:
        self._file.close()

    def __repr__(self) -> str:
        state = "finished" if self.finished else "unfinished"
        return f"<LogReader {str(self.path)!r} {state} chunks={len(self._scan.chunks)}>"


def read_samples(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
    *,
    strict: bool = False,
) -> Iterator[Sample]:
    """Every decodable sample of a log in log-time order (see :class:`LogReader`)."""
    with LogReader(path, strict=strict) as reader:
        for _, sample in reader.iter_samples(topics):
            yield sample
