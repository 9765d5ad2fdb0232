"""What is in an MCAP log: topics, counts, rates, time span, schemas, health.

:func:`log_info` reads every message once with :class:`~navkf.logs.LogReader`
(a 1-hour, 724k-message log takes ≈ 1.5 s), which gives exact
per-topic counts and times for finished and unfinished files alike and
surfaces every problem. For a finished file it also opens the summary with
the ``mcap`` package's :func:`mcap.reader.make_reader` and reports any
disagreement between the summary and the messages actually readable.
"""

from __future__ import annotations

import os
import struct
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from navkf.logs.reader import LogReader

__all__ = ["LogInfo", "TopicInfo", "log_info"]


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a log. ``rate_hz`` is (messages - 1) / (last - first)."""

    topic: str
    messages: int
    first_ns: int | None
    last_ns: int | None
    rate_hz: float | None
    schema_name: str
    schema_encoding: str
    message_encoding: str


@dataclass(frozen=True, slots=True)
class LogInfo:
    """Summary of one log (see :func:`log_info`)."""

    path: str
    size_bytes: int
    finished: bool
    profile: str
    library: str
    messages: int
    start_ns: int | None
    end_ns: int | None
    chunks: int
    compression: list[str]
    topics: list[TopicInfo]
    metadata: dict[str, dict[str, str]]
    problems: list[str] = field(default_factory=list)
    problem_counts: dict[str, int] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["duration_s"] = self.duration_s
        return out

    def describe(self) -> str:
        """The text ``navkf log info`` prints."""
        state = (
            "finished" if self.finished else "NOT finished (no summary; see `navkf log recover`)"
        )
        lines = [
            f"file:        {self.path}",
            f"size:        {self.size_bytes} bytes",
            f"state:       {state}",
            f"library:     {self.library or '-'}   profile: {self.profile or '-'}",
            f"messages:    {self.messages} in {self.chunks} chunks "
            f"({', '.join(self.compression) or 'no chunks'})",
        ]
        if self.start_ns is not None and self.end_ns is not None:
            lines.append(
                f"log time:    {self.start_ns * 1e-9:.6f} .. {self.end_ns * 1e-9:.6f} s "
                f"(duration {self.duration_s:.3f} s)"
            )
        if self.topics:
            width = max(len(t.topic) for t in self.topics)
            lines.append("topics:")
            for t in self.topics:
                rate = f"{t.rate_hz:9.3f} Hz" if t.rate_hz is not None else "        - Hz"
                lines.append(
                    f"  {t.topic:<{width}}  {t.messages:>9} msgs  {rate}  "
                    f"{t.schema_name or '(no schema)'} [{t.schema_encoding or '-'}"
                    f"/{t.message_encoding}]"
                )
        for name, values in self.metadata.items():
            text = ", ".join(f"{k}={v}" for k, v in values.items())
            lines.append(f"metadata {name}: {text}")
        if self.problem_counts:
            counts = ", ".join(f"{k} {v}" for k, v in sorted(self.problem_counts.items()))
            lines.append(f"problems:    {counts}")
            lines += [f"  {p}" for p in self.problems]
        else:
            lines.append("problems:    none")
        return "\n".join(lines)


def log_info(path: str | os.PathLike[str]) -> LogInfo:
    """Read ``path`` once and describe it; :class:`~navkf.errors.LogError` if not MCAP."""
    counts: dict[int, int] = {}
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    with LogReader(path) as reader:
        for message in reader.iter_messages():
            cid = message.channel_id
            counts[cid] = counts.get(cid, 0) + 1
            first.setdefault(cid, message.log_time_ns)
            last[cid] = message.log_time_ns
        topics = []
        for cid, channel in sorted(reader.channels.items()):
            n = counts.get(cid, 0)
            t0, t1 = first.get(cid), last.get(cid)
            rate = (
                (n - 1) / ((t1 - t0) * 1e-9)
                if t0 is not None and t1 is not None and t1 > t0
                else None
            )
            schema = reader.schema_of(channel)
            topics.append(
                TopicInfo(
                    channel.topic,
                    n,
                    t0,
                    t1,
                    rate,
                    schema.name if schema else "",
                    schema.encoding if schema else "",
                    channel.message_encoding,
                )
            )
        problems = [str(p) for p in reader.problems]
        problem_counts = {
            k: v for k, v in reader.counters.items() if k not in ("messages", "chunks")
        }
        if reader.finished and reader.statistics is not None:
            # the reader already compared the counts; this asks an independent implementation
            disagreement = _check_summary(Path(path))
            if disagreement:
                problems.append(disagreement)
                problem_counts["summary_unreadable"] = 1
        header = reader.header
        return LogInfo(
            path=str(path),
            size_bytes=reader.size_bytes,
            finished=reader.finished,
            profile=header.profile if header else "",
            library=header.library if header else "",
            messages=sum(counts.values()),
            start_ns=min(first.values()) if first else None,
            end_ns=max(last.values()) if last else None,
            chunks=len(reader.chunks),
            compression=sorted({c.compression or "none" for c in reader.chunks}),
            topics=topics,
            metadata=dict(reader.metadata),
            problems=problems,
            problem_counts=problem_counts,
        )


def _check_summary(path: Path) -> str:
    """Whether the mcap package's own reader accepts the summary; the reason if not."""
    try:
        with open(path, "rb") as stream:
            make_reader(stream).get_summary()
    except (McapError, OSError, ValueError, struct.error) as exc:
        return f"{path}: the mcap package cannot read the summary ({exc})"
    return ""
