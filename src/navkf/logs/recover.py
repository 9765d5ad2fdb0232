"""Rewriting an unfinished, truncated or damaged MCAP log into a valid, indexed one.

:func:`recover` reads every complete message with :class:`~navkf.logs.LogReader`
(which needs no summary and skips what is damaged) and writes them, in log-time
order and byte for byte, with the ``mcap`` package's own
:class:`mcap.writer.Writer`, keeping the header profile, schemas, channels and
metadata, plus a ``navkf.recovered`` metadata record. The output is written to
a temporary file, fsynced, then renamed (and the folder fsynced), so neither a
failed recovery nor a crash or power loss right after it leaves half a file.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.writer import CompressionType, Writer

from navkf.errors import LogError
from navkf.logs.reader import LogProblem, LogReader

__all__ = ["RECOVERED_METADATA", "RecoverReport", "recover"]

RECOVERED_METADATA = "navkf.recovered"


@dataclass(frozen=True, slots=True)
class RecoverReport:
    """What :func:`recover` kept and what it could not."""

    source: Path
    output: Path
    source_finished: bool
    source_bytes: int
    valid_bytes: int
    """Bytes of the source that formed complete records; the rest was discarded."""
    kept: dict[str, int]
    """Messages written to the output, per topic."""
    first_ns: int | None
    last_ns: int | None
    lost_spans: list[tuple[int, int]]
    """Log-time spans (ns) of chunks that were in the file but could not be read."""
    problems: list[LogProblem] = field(default_factory=list)
    problem_counts: dict[str, int] = field(default_factory=dict)

    @property
    def kept_messages(self) -> int:
        return sum(self.kept.values())

    @property
    def discarded_bytes(self) -> int:
        return self.source_bytes - self.valid_bytes

    @property
    def lossless(self) -> bool:
        """Nothing that reached the file was dropped (it may still have been unfinished)."""
        return not self.lost_spans and set(self.problem_counts) <= {"unfinished"}

    def describe(self) -> str:
        span = (
            f"log time {self.first_ns * 1e-9:.3f} .. {self.last_ns * 1e-9:.3f} s"
            if self.first_ns is not None and self.last_ns is not None
            else "no messages"
        )
        lines = [
            f"recovered {self.source} -> {self.output}",
            f"  kept {self.kept_messages} messages ({span})",
        ]
        lines += [f"    {topic}: {n}" for topic, n in sorted(self.kept.items())]
        state = "finished" if self.source_finished else "not finished (no summary)"
        lines.append(
            f"  source: {state}, {self.source_bytes} bytes, {self.valid_bytes} in complete "
            f"records, {self.discarded_bytes} discarded"
        )
        for start, end in self.lost_spans:
            lines.append(
                f"  lost: a chunk covering log time {start * 1e-9:.3f} .. {end * 1e-9:.3f} s"
            )
        for problem in self.problems:
            lines.append(f"  problem [{problem.kind}]: {problem.reason}")
        hidden = sum(self.problem_counts.values()) - len(self.problems)
        if hidden > 0:
            lines.append(f"  ... and {hidden} more problems ({self.problem_counts})")
        return "\n".join(lines)


def recover(
    source: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    overwrite: bool = False,
    compression: str = "zstd",
) -> RecoverReport:
    """Rewrite ``source`` into ``output``: every readable message, valid and indexed.

    Raises :class:`~navkf.errors.LogError` when ``output`` exists (unless
    ``overwrite``) or is the source, and
    :class:`~navkf.errors.LogFormatError` when the source is not MCAP at all.
    """
    source, output = Path(source), Path(output)
    if output.exists():
        if source.exists() and output.resolve() == source.resolve():
            raise LogError(f"{output}: the output must not be the file being recovered")
        if not overwrite:
            raise LogError(f"{output}: already exists (use --force to overwrite)")
    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    if compression not in kinds:
        raise LogError(f"compression must be one of {', '.join(kinds)}: {compression!r}")
    partial = output.with_name(output.name + ".partial")
    with LogReader(source) as reader:
        try:
            stream = open(partial, "wb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise LogError(f"{partial}: cannot create: {exc.strerror or exc}") from exc
        try:
            kept, first, last = _copy(reader, stream, kinds[compression])
            # on disk before the rename: a crash right after must not leave an empty output
            stream.flush()
            os.fsync(stream.fileno())
            stream.close()
            os.replace(partial, output)
        except OSError as exc:
            stream.close()
            partial.unlink(missing_ok=True)
            raise LogError(f"{output}: cannot write: {exc.strerror or exc}") from exc
        except BaseException:
            stream.close()
            partial.unlink(missing_ok=True)
            raise
        _sync_dir(output.parent)
        counts = dict(reader.counters)
        counts.pop("messages", None)
        counts.pop("chunks", None)
        return RecoverReport(
            source=source,
            output=output,
            source_finished=reader.finished,
            source_bytes=reader.size_bytes,
            valid_bytes=reader.valid_end,
            kept=kept,
            first_ns=first,
            last_ns=last,
            lost_spans=list(reader.lost_spans),
            problems=list(reader.problems),
            problem_counts=counts,
        )


def _copy(
    reader: LogReader, stream: BinaryIO, compression: CompressionType
) -> tuple[dict[str, int], int | None, int | None]:
    writer = Writer(stream, compression=compression)
    header = reader.header
    writer.start(profile=header.profile if header else "", library=_library(reader))
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    kept: dict[str, int] = {}
    first: int | None = None
    last: int | None = None
    for name, values in reader.metadata.items():
        writer.add_metadata(name, values)
    # channels found inside chunks only become known while reading, so register lazily
    for message in reader.iter_messages():
        new_id = channel_ids.get(message.channel_id)
        if new_id is None:
            channel = reader.channels[message.channel_id]
            schema_id = 0
            if channel.schema_id:
                schema = reader.schemas.get(channel.schema_id)
                if schema is not None:
                    schema_id = schema_ids.get(schema.id, 0)
                    if not schema_id:
                        schema_id = writer.register_schema(
                            schema.name, schema.encoding, schema.data
                        )
                        schema_ids[schema.id] = schema_id
            new_id = writer.register_channel(
                channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
            )
            channel_ids[message.channel_id] = new_id
        writer.add_message(
            new_id, message.log_time_ns, message.data, message.publish_time_ns, message.sequence
        )
        kept[message.topic] = kept.get(message.topic, 0) + 1
        if first is None:
            first = message.log_time_ns
        last = message.log_time_ns
    writer.add_metadata(
        RECOVERED_METADATA,
        {
            "source": str(reader.path),
            "source_finished": str(reader.finished).lower(),
            "messages": str(sum(kept.values())),
            "problems": str(
                sum(v for k, v in reader.counters.items() if k not in ("messages", "chunks"))
            ),
            "recovered_unix_ns": str(time.time_ns()),
        },
    )
    writer.finish()  # type: ignore[no-untyped-call]
    return kept, first, last


def _sync_dir(directory: Path) -> None:
    """Make the rename durable (best effort: not every file system opens folders)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _library(reader: LogReader) -> str:
    original = reader.header.library if reader.header else ""
    return f"{original} (recovered by navkf)".strip()
