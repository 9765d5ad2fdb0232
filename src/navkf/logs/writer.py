"""Writing samples to MCAP logs: fast, crash-safe, rotating.

A :class:`LogWriter` writes one MCAP file (or a numbered series with rotation)
that any MCAP reader opens: JSON messages (``message_encoding="json"``) with
the JSON Schemas of :mod:`navkf.core.wire` (``encoding="jsonschema"``), chunked,
compressed, indexed, with a summary section when closed.

Why not :class:`mcap.writer.Writer`: its per-message path costs ≈ 4 µs
(a record object, a ``BytesIO`` write per field); replay must write hundreds
of thousands of messages per second. Here a message is one ``struct.pack``
appended to the open chunk (≈ 1-2 µs in all; ``benchmarks/bench_logs.py``
measures both). Every other record (header, schema, channel, chunk, chunk and
metadata indexes, statistics, footer) is built and serialized by the ``mcap``
package's record classes: only the message header and message index are ours.

Crash safety: schemas and channels go to the file as soon as they exist, and
a chunk is closed (compressed, written with its message indexes and the file
flushed to the OS) when it reaches ``chunk_size`` bytes or when its oldest
message is ``flush_interval_s`` of wall time old. A process killed with
SIGKILL therefore leaves a valid, unfinished file holding all but the last
``flush_interval_s`` of data; :func:`navkf.logs.recover` indexes it.

Power loss: flushed to the OS is not on the disk. With ``fsync=True`` every
closed chunk (and the header, channels, metadata and summary) is also
``os.fsync``-ed, and the folder once after the file is created, so a power
cut loses what a SIGKILL loses (at most ``flush_interval_s``); without it the
kernel writes back when it likes (Linux: within ≈ 30 s, ``vm.dirty_expire_centisecs``).

Write errors (disk full, file size limit): the file is written unbuffered and
the writer knows its true end. A record that fails part-way is cut off again
(``ftruncate`` back to the end of the last complete record), so the offsets and
the data CRC always match the bytes in the file, the chunk is counted in
``lost`` and the next chunk is tried afresh (space may come back). If even the
cut fails, the writer is *failed*: it refuses every later write with
:class:`~navkf.errors.LogError` and leaves the file as the valid, unfinished
prefix it had, for :func:`~navkf.logs.recover`.
"""

from __future__ import annotations

import contextlib
import io
import os
import struct
import time
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame  # type: ignore[import-untyped]
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from navkf import __version__
from navkf.core import wire
from navkf.core.samples import Sample
from navkf.errors import ConfigError, LogError
from navkf.util.closing import Closing

__all__ = ["COMPRESSIONS", "MAGIC", "LogWriter", "rotated_path"]

MAGIC = b"\x89MCAP0\r\n"
COMPRESSIONS = ("zstd", "lz4", "none")
LIBRARY = f"navkf {__version__}"
META_NAME = "navkf"
"""Name of the metadata record every file carries (wire version, writer, file index)."""

# opcode, record length, channel id, sequence, log time, publish time (MCAP spec, Message)
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_OP_MESSAGE = int(Opcode.MESSAGE)
_pack_message_head = _MESSAGE_HEAD.pack  # module-level names: the per-message path is hot
_monotonic = time.monotonic


def rotated_path(base: str | os.PathLike[str], index: int) -> Path:
    """The ``index``-th file (from 1) of a rotated log: ``run.mcap`` → ``run_0001.mcap``."""
    base = Path(base)
    suffix = base.suffix or ".mcap"
    return base.with_name(f"{base.stem if base.suffix else base.name}_{index:04d}{suffix}")


def _serialize(*records: McapRecord) -> bytes:
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    data: bytes = builder.end()  # type: ignore[no-untyped-call]
    return data


@dataclass(slots=True)
class _Channel:
    id: int
    topic: str
    schema: Schema
    record: Channel
    sequence: int = 0
    written: int = 0  # messages in closed chunks of this file
    index: list[int] = field(default_factory=list)  # flat log_time, offset pairs of the open chunk


@dataclass(slots=True)
class _TopicDef:
    schema_name: str
    schema_data: bytes
    schema_encoding: str
    message_encoding: str


def _navkf_topics() -> dict[str, _TopicDef]:
    return {
        topic: _TopicDef(
            spec.schema_name, wire.schema_bytes(topic), wire.SCHEMA_ENCODING, wire.MESSAGE_ENCODING
        )
        for topic, spec in wire.TOPICS.items()
    }


class LogWriter(Closing):
    """Writes samples (or pre-encoded wire messages) to an MCAP log.

    ``path`` is the file; with ``rotate_bytes`` or ``rotate_s`` the files are
    ``<stem>_0001.mcap``, ``<stem>_0002.mcap``... (:func:`rotated_path`), each
    complete and finished. ``log_time`` is the time a message was logged
    (the service passes receive time; default: the sample stamp);
    ``publish_time`` is the sample stamp. Readers order by log time, so write
    in processing order. Not thread-safe: one writer per thread.

    ``compression``: ``zstd``, ``lz4`` or ``none``. ``chunk_size``: uncompressed
    bytes per chunk before it is closed. ``flush_interval_s``: wall-clock age
    of the oldest unwritten message that closes the chunk (``None``: only by
    size; the bound on data lost to a crash). ``rotate_bytes``: start a new
    file once this many bytes are written (checked at chunk close, so files
    overshoot by at most one chunk plus the summary). ``rotate_s``: start a
    new file when a message's log time is this far past the file's first.
    ``metadata``: MCAP metadata records (name → string map) written to every
    file. ``profile``: the MCAP header profile. ``exclusive``: never replace
    an existing file (open with ``"xb"``; :class:`LogError` caused by
    :class:`FileExistsError` if it exists), so two writers cannot share one.
    ``fsync``: ``os.fsync`` each chunk and record group as it is flushed (power-loss safety).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        compression: str = "zstd",
        chunk_size: int = 1024 * 1024,
        flush_interval_s: float | None = 1.0,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        profile: str = "",
        exclusive: bool = False,
        fsync: bool = False,
    ) -> None:
        problems = []
        if compression not in COMPRESSIONS:
            problems.append(
                f"compression must be one of {', '.join(COMPRESSIONS)}: {compression!r}"
            )
        if not chunk_size > 0:
            problems.append(f"chunk_size must be > 0 bytes: {chunk_size!r}")
        if flush_interval_s is not None and not flush_interval_s > 0:
            problems.append(f"flush_interval_s must be > 0 s or None: {flush_interval_s!r}")
        if rotate_bytes is not None and not rotate_bytes > 0:
            problems.append(f"rotate_bytes must be > 0 or None: {rotate_bytes!r}")
        if rotate_s is not None and not rotate_s > 0:
            problems.append(f"rotate_s must be > 0 s or None: {rotate_s!r}")
        self._metadata = {str(k): dict(v) for k, v in (metadata or {}).items()}
        for name, values in self._metadata.items():
            if not all(isinstance(k, str) and isinstance(v, str) for k, v in values.items()):
                problems.append(f"metadata {name!r}: keys and values must be strings")
        if problems:
            raise ConfigError(problems)

        self.base_path = Path(path)
        self.compression = compression
        self.chunk_size = chunk_size
        self.flush_interval_s = flush_interval_s
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.profile = profile
        self.exclusive = exclusive
        self.fsync = fsync
        self.paths: list[Path] = []
        """Every file opened so far, in order (the last one is being written)."""
        self.topic_counts: dict[str, int] = {}
        """Messages written per topic, over all files."""
        self._counters = {
            "messages": 0,
            "chunks": 0,
            "files": 0,
            "bytes": 0,
            "out_of_order": 0,
            "lost": 0,
        }
        self._topics = _navkf_topics()
        # level 1: on navkf's JSON chunks twice as fast as level 3 and smaller (measured 5.6 vs
        # 5.4x on a 1 MiB sim chunk, 647 vs 324 MB/s): replay writes ~250 MB of chunks per hour
        self._zstd = zstandard.ZstdCompressor(level=1) if compression == "zstd" else None
        self._rotating = rotate_bytes is not None or rotate_s is not None
        self._rotate_ns = None if rotate_s is None else round(rotate_s * 1e9)
        self._closed = False
        self._last_chunk_end_ns = -1  # across chunks and files: for out_of_order
        # state of the file being written (reset by _open_next) and of its open chunk
        self._file: io.FileIO | None = None
        self._failed: str | None = None  # why the file is unusable (a failed write not undone)
        self._pos = 0
        self._crc = 0
        self._channels: dict[str, _Channel] = {}
        self._schemas: dict[str, Schema] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._file_messages = 0
        self._file_start_ns: int | None = None
        self._file_end_ns = 0
        self._rotate_at_ns: int | None = None
        self._buf = bytearray()
        self._chunk_start_ns = 0
        self._chunk_end_ns = 0
        self._flush_due: float | None = None
        self._open_next()

    # -- public API ---------------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The file being written."""
        return self.paths[-1]

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def counters(self) -> dict[str, int]:
        """``messages``, ``chunks``, ``files``, ``bytes`` written (closed chunks).

        ``out_of_order``: messages with a log time earlier than one already
        written; ``lost``: messages of chunks a write error discarded.
        """
        out = dict(self._counters)
        out["bytes"] += self._pos
        return out

    def add_topic(
        self,
        topic: str,
        schema_name: str,
        schema_data: bytes,
        *,
        schema_encoding: str = wire.SCHEMA_ENCODING,
        message_encoding: str = wire.MESSAGE_ENCODING,
    ) -> None:
        """Declare a topic besides the ``/navkf/...`` ones (registered on first write)."""
        if topic in self._channels:
            raise LogError(f"{self.path}: topic {topic!r} already has messages")
        self._topics[topic] = _TopicDef(schema_name, schema_data, schema_encoding, message_encoding)

    def write(self, sample: Sample, log_time_ns: int | None = None) -> None:
        """Log one sample on its topic (:func:`navkf.core.wire.topic_of`)."""
        try:
            topic = wire.topic_of(sample)
        except KeyError:
            raise TypeError(f"not a sample: {sample!r}") from None
        stamp_ns = sample.stamp_ns
        self.write_raw(
            topic,
            wire.encode(sample),
            stamp_ns if log_time_ns is None else log_time_ns,
            stamp_ns,
        )

    def write_raw(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Log one pre-encoded message (the fast path: no dict, no encoding).

        ``data`` must already be the wire form of ``topic``; nothing checks it.
        """
        if self._rotate_at_ns is not None and log_time_ns >= self._rotate_at_ns:
            self._rotate()
        channel = self._channels.get(topic) or self._register(topic)
        try:
            head = _pack_message_head(
                _OP_MESSAGE,
                _MESSAGE_FIXED + len(data),
                channel.id,
                channel.sequence & 0xFFFF_FFFF,
                log_time_ns,
                log_time_ns if publish_time_ns is None else publish_time_ns,
            )
        except struct.error:
            raise LogError(
                f"{self.path}: log and publish times must be integers in 0..2^64-1 ns, got "
                f"{log_time_ns!r} and {publish_time_ns!r}"
            ) from None
        buf = self._buf
        if not buf:
            self._start_chunk(log_time_ns)
        elif log_time_ns >= self._chunk_end_ns:
            self._chunk_end_ns = log_time_ns
        else:
            self._counters["out_of_order"] += 1
            if log_time_ns < self._chunk_start_ns:
                self._chunk_start_ns = log_time_ns
        index = channel.index
        index.append(log_time_ns)
        index.append(len(buf))
        buf += head
        buf += data
        channel.sequence += 1
        if len(buf) >= self.chunk_size or (
            self._flush_due is not None and _monotonic() >= self._flush_due
        ):
            self._close_chunk()

    def _start_chunk(self, log_time_ns: int) -> None:
        if log_time_ns < self._last_chunk_end_ns:
            self._counters["out_of_order"] += 1
        self._chunk_start_ns = self._chunk_end_ns = log_time_ns
        if self.flush_interval_s is not None:
            self._flush_due = time.monotonic() + self.flush_interval_s
        if self._rotate_at_ns is None and self._rotate_ns is not None:
            self._rotate_at_ns = log_time_ns + self._rotate_ns

    def maybe_flush(self) -> bool:
        """Close the open chunk if its oldest message is older than ``flush_interval_s``.

        Call it from a periodic loop when messages may stop arriving; returns
        whether a chunk was written.
        """
        if self._flush_due is not None and time.monotonic() >= self._flush_due:
            self._close_chunk()
            return True
        return False

    def flush(self) -> None:
        """Write the open chunk now and flush the file to the OS."""
        self._check_open()
        self._close_chunk()

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """Write one more metadata record into the current file now (e.g. what was written,
        known only at the end); it goes after the open chunk, which is closed first."""
        self._check_open()
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in values.items()):
            raise ConfigError([f"metadata {name!r}: keys and values must be strings"])
        self._close_chunk()
        record = _serialize(Metadata(name, dict(values)))
        self._emit(record)
        self._metadata_indexes.append(MetadataIndex(self._pos - len(record), len(record), name))
        self._sync()

    def close(self) -> None:
        """Finish the file (summary, footer): a complete, indexed MCAP. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._finish()
        finally:
            # every later write_raw misses the channel lookup and lands in _check_open
            self._channels = {}
            self._rotate_at_ns = None

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"<LogWriter {str(self.path)!r} {state} messages={self._counters['messages']}>"

    # -- one file -----------------------------------------------------------------------------

    def _open_next(self) -> None:
        index = len(self.paths) + 1
        path = rotated_path(self.base_path, index) if self._rotating else self.base_path
        try:
            # unbuffered: every write reaches the OS at once, so _pos is the file's true end
            self._file = open(path, "xb" if self.exclusive else "wb", buffering=0)  # noqa: SIM115
        except FileExistsError as exc:
            raise LogError(f"{path}: cannot create log: it already exists") from exc
        except OSError as exc:
            raise LogError(f"{path}: cannot create log: {exc.strerror or exc}") from exc
        self._failed = None
        self.paths.append(path)
        self._counters["files"] += 1
        self._pos = 0
        self._crc = 0
        self._channels = {}
        self._schemas = {}
        self._chunk_indexes = []
        self._metadata_indexes = []
        self._file_messages = 0
        self._file_start_ns = None
        self._file_end_ns = 0
        self._rotate_at_ns = None
        self._reset_chunk()
        try:
            self._emit(MAGIC + _serialize(Header(self.profile, LIBRARY)))
            meta = {
                "wire_schema_version": str(wire.SCHEMA_VERSION),
                "writer": LIBRARY,
                "file_index": str(index),
                "created_unix_ns": str(time.time_ns()),
            }
            for name, values in ((META_NAME, meta), *self._metadata.items()):
                record = _serialize(Metadata(name, values))
                self._emit(record)
                self._metadata_indexes.append(
                    MetadataIndex(self._pos - len(record), len(record), name)
                )
            self._sync()
            if self.fsync:  # the new name must survive a power cut too
                self._fsync_dir(path.parent)
        except LogError:
            # a file without its header is no MCAP: give it up (later writes fail, counted)
            file, self._file = self._file, None
            with contextlib.suppress(OSError):
                file.close()
                if self._pos == 0:
                    path.unlink()
            raise

    def _register(self, topic: str) -> _Channel:
        self._check_open()
        try:
            spec = self._topics[topic]
        except KeyError:
            raise LogError(
                f"{self.path}: unknown topic {topic!r} (known: {', '.join(self._topics)})"
            ) from None
        records: list[McapRecord] = []
        schema = self._schemas.get(spec.schema_name)
        new_schema = schema is None
        if schema is None:
            schema = Schema(
                len(self._schemas) + 1, spec.schema_data, spec.schema_encoding, spec.schema_name
            )
            records.append(schema)
        cid = len(self._channels) + 1
        record = Channel(cid, topic, spec.message_encoding, {}, schema.id)
        records.append(record)
        channel = _Channel(cid, topic, schema, record)
        # outside any chunk and flushed now: a crashed file always knows its channels.
        # Remembered only once written: no message may refer to a channel the file lacks.
        self._emit(_serialize(*records))
        self._sync()
        if new_schema:
            self._schemas[spec.schema_name] = schema
        self._channels[topic] = channel
        return channel

    def _reset_chunk(self) -> None:
        self._buf = bytearray()
        self._chunk_start_ns = 0
        self._chunk_end_ns = 0
        self._flush_due = None

    def _close_chunk(self) -> None:
        if not self._buf:
            return
        raw = bytes(self._buf)
        if self._zstd is not None:
            compressed, name = self._zstd.compress(raw), "zstd"
        elif self.compression == "lz4":
            compressed, name = lz4.frame.compress(raw), "lz4"
        else:
            compressed, name = raw, ""
        chunk = _serialize(
            Chunk(
                compression=name,
                data=compressed,
                message_start_time=self._chunk_start_ns,
                message_end_time=self._chunk_end_ns,
                uncompressed_crc=zlib.crc32(raw),
                uncompressed_size=len(raw),
            )
        )
        chunk_offset = self._pos
        index_offset = chunk_offset + len(chunk)
        offsets: dict[int, int] = {}
        indexes = bytearray()
        counts: list[tuple[_Channel, int]] = []
        for channel in self._channels.values():
            pairs = channel.index
            if not pairs:
                continue
            offsets[channel.id] = index_offset + len(indexes)
            indexes += struct.pack(
                f"<BQHI{len(pairs)}Q",
                Opcode.MESSAGE_INDEX,
                2 + 4 + 8 * len(pairs),
                channel.id,
                8 * len(pairs),
                *pairs,
            )
            channel.index = []
            counts.append((channel, len(pairs) // 2))
        messages = sum(n for _, n in counts)
        try:
            self._emit(chunk + indexes)
            self._sync()
        except LogError:
            # the chunk is gone (disk full...): count it and start afresh, never grow unbounded
            self._counters["lost"] += messages
            self._reset_chunk()
            raise
        for channel, n in counts:
            channel.written += n
            self.topic_counts[channel.topic] = self.topic_counts.get(channel.topic, 0) + n
        self._chunk_indexes.append(
            ChunkIndex(
                chunk_length=len(chunk),
                chunk_start_offset=chunk_offset,
                compression=name,
                compressed_size=len(compressed),
                message_end_time=self._chunk_end_ns,
                message_index_length=len(indexes),
                message_index_offsets=offsets,
                message_start_time=self._chunk_start_ns,
                uncompressed_size=len(raw),
            )
        )
        if self._file_start_ns is None or self._chunk_start_ns < self._file_start_ns:
            self._file_start_ns = self._chunk_start_ns
        self._file_end_ns = max(self._file_end_ns, self._chunk_end_ns)
        self._file_messages += messages
        self._counters["messages"] += messages
        self._last_chunk_end_ns = max(self._last_chunk_end_ns, self._chunk_end_ns)
        self._counters["chunks"] += 1
        self._reset_chunk()
        if self.rotate_bytes is not None and self._pos >= self.rotate_bytes:
            # the next message opens the next file: no empty trailing file
            self._rotate_at_ns = 0

    def _rotate(self) -> None:
        self._finish()
        self._counters["bytes"] += self._pos
        self._pos = 0  # counted: a next file that cannot be created must not count it again
        self._open_next()

    def _finish(self) -> None:
        file = self._file
        if file is None:
            return
        try:
            self._close_chunk()
            self._emit(_serialize(DataEnd(self._crc)))
            self._write_summary()
            if self.fsync:
                os.fsync(file.fileno())
            file.close()
        except OSError as exc:
            raise LogError(f"{self.path}: cannot finish log: {exc.strerror or exc}") from exc
        finally:
            self._file = None
            if not file.closed:  # a write failed: release the descriptor, keep the valid prefix
                with contextlib.suppress(OSError):
                    file.close()

    def _write_summary(self) -> None:
        start = self._pos
        channels = [c.record for c in self._channels.values()]
        counts = {c.id: c.written for c in self._channels.values()}
        groups: list[tuple[int, list[McapRecord]]] = [
            (Opcode.SCHEMA, list(self._schemas.values())),
            (Opcode.CHANNEL, list(channels)),
            (
                Opcode.STATISTICS,
                [
                    Statistics(
                        attachment_count=0,
                        channel_count=len(channels),
                        channel_message_counts=counts,
                        chunk_count=len(self._chunk_indexes),
                        message_count=self._file_messages,
                        message_end_time=self._file_end_ns,
                        message_start_time=self._file_start_ns or 0,
                        metadata_count=len(self._metadata_indexes),
                        schema_count=len(self._schemas),
                    )
                ],
            ),
            (Opcode.CHUNK_INDEX, list(self._chunk_indexes)),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]
        summary = bytearray()
        offsets: list[McapRecord] = []
        for opcode, records in groups:
            if not records:
                continue
            data = _serialize(*records)
            offsets.append(SummaryOffset(opcode, start + len(summary), len(data)))
            summary += data
        offsets_start = start + len(summary)
        summary += _serialize(*offsets)
        # the footer CRC covers the summary and the footer's own fields before the CRC
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, start, offsets_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._file_write(bytes(summary) + _serialize(Footer(start, offsets_start, crc)) + MAGIC)

    # -- bytes ----------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise LogError(f"{self.path}: log writer is closed")

    def _emit(self, data: bytes | bytearray) -> None:
        """Data-section bytes: counted in the data section CRC (DataEnd)."""
        self._file_write(data)
        # after the write: bytes a failed write dropped must not enter the CRC
        self._crc = zlib.crc32(data, self._crc)

    def _file_write(self, data: bytes | bytearray) -> None:
        """Write all of ``data`` or none of it: a failed record is cut off again."""
        file = self._file
        if file is None:
            state = "closed" if self._closed else "without an open file after an earlier error"
            raise LogError(f"{self.base_path}: log writer is {state}")
        if self._failed is not None:
            raise LogError(f"{self.path}: log file unusable since an earlier error: {self._failed}")
        view = memoryview(data)
        done = 0
        try:
            while done < len(view):
                n = file.write(view[done:])
                if not n:  # a raw file that accepts nothing and says nothing: out of space
                    raise OSError(28, os.strerror(28))
                done += n
        except OSError as exc:
            reason = f"cannot write log: {exc.strerror or exc}"
            if done:
                self._undo_partial(reason)
            raise LogError(f"{self.path}: {reason}") from exc
        self._pos += done

    def _undo_partial(self, reason: str) -> None:
        """Cut the file back to the end of its last complete record (``_pos``)."""
        assert self._file is not None
        try:
            os.ftruncate(self._file.fileno(), self._pos)
            self._file.seek(self._pos)
        except OSError as exc:
            self._failed = f"{reason}; could not undo a partial record: {exc.strerror or exc}"

    def _sync(self) -> None:
        assert self._file is not None
        try:
            self._file.flush()
            if self.fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:
            raise LogError(f"{self.path}: cannot write log: {exc.strerror or exc}") from exc

    def _fsync_dir(self, directory: Path) -> None:
        try:
            fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:
            raise LogError(f"{directory}: cannot sync log folder: {exc.strerror or exc}") from exc
