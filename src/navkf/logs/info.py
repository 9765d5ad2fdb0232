"""What is in an MCAP log: topics, counts, rates, time span, schemas, health.

:func:`log_info` reads every message once with :class:`~navkf.logs.LogReader`,
which gives exact per-topic counts and times for finished and unfinished
files alike and surfaces every problem, and (``decode=True``, the default)
decodes every ``/navkf/...`` message with :func:`navkf.core.wire.decode`, the
decoder replay and the service use, counting the failures by topic and
reason (``decode_error``); a 1-hour, 724k-message log takes a few seconds.
For a finished file it also opens the summary with the ``mcap`` package's
:func:`mcap.reader.make_reader` and reports any disagreement between the
summary and the messages actually readable.
"""

from __future__ import annotations

import os
import struct
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from navkf.core import wire
from navkf.core.samples import AID_KINDS, PositionFix, VelocityFix
from navkf.errors import DecodeError, LogError
from navkf.logs.reader import LogReader
from navkf.util.inputs import LOG, open_input

__all__ = [
    "WALL_CLOCK_NS",
    "DecodeFailure",
    "LogInfo",
    "TopicInfo",
    "iso_utc",
    "log_info",
    "plural",
]

WALL_CLOCK_NS = 10**18
"""Log times from here on (2001-09-09) are wall-clock Unix times, shown as ISO 8601 once;
smaller ones (simulated logs start at 0) are sensor time from the start."""

_LONG_VALUE = 120  # metadata values longer than this (or multi-line) are summarised


def iso_utc(unix_ns: int) -> str:
    """``2026-12-16T13:44:02.174Z``: millisecond ISO 8601 in UTC."""
    when = datetime.fromtimestamp(unix_ns // 1_000_000 / 1e3, tz=UTC)
    return when.strftime("%Y-%m-%dT%H:%M:%S.") + f"{when.microsecond // 1000:03d}Z"


def plural(count: int, word: str, many: str | None = None) -> str:
    """``1 message``, ``2 messages`` (``many``: an irregular plural); for every tool's text."""
    return f"{count} {word if count == 1 else (many or word + 's')}"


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
class DecodeFailure:
    """Messages of one topic that :func:`navkf.core.wire.decode` refused for one reason."""

    topic: str
    reason: str
    """The :class:`~navkf.errors.DecodeError` reason (:data:`navkf.core.wire.DECODE_REASONS`)."""
    messages: int
    first_log_time_ns: int
    example: str
    """The decoder's message for the first one."""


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
    decoded: bool = False
    """Every navkf message was decoded (``decode_failures`` is then complete)."""
    decode_failures: list[DecodeFailure] = field(default_factory=list)
    aids: dict[str, int] = field(default_factory=dict)
    """Aid messages by kind (``gps``, ``baro``, ``gps_velocity``), counted when decoded."""

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) * 1e-9

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["duration_s"] = self.duration_s
        return out

    def describe(self, *, verbose: bool = False) -> str:
        """The text ``navkf log info`` prints; ``verbose``: metadata values in full."""
        state = (
            "finished" if self.finished else "NOT finished (no summary; see `navkf log recover`)"
        )
        chunks = plural(self.chunks, "chunk")
        lines = [
            f"file:        {self.path}",
            f"size:        {self.size_bytes / 1e6:.2f} MB ({self.size_bytes} bytes)",
            f"state:       {state}",
            f"library:     {self.library or '-'}   profile: {self.profile or '-'}",
            f"messages:    {self.messages} in {chunks} ({', '.join(self.compression) or 'none'})",
        ]
        if self.start_ns is not None and self.end_ns is not None:
            if self.start_ns >= WALL_CLOCK_NS:
                start = f"{iso_utc(self.start_ns)} (log time {self.start_ns} ns)"
            else:
                start = f"log time {self.start_ns * 1e-9:.3f} s"
            lines.append(f"start:       {start}")
            lines.append(f"duration:    {self.duration_s:.3f} s (times below are from the start)")
        if self.topics:
            width = max(len(t.topic) for t in self.topics)
            lines.append("topics:")
            for t in self.topics:
                rate = f"{t.rate_hz:9.3f} Hz" if t.rate_hz is not None else "        - Hz"
                span = (
                    f"  {self._rel(t.first_ns)} .. {self._rel(t.last_ns)} s"
                    if t.first_ns is not None and t.last_ns is not None
                    else ""
                )
                lines.append(
                    f"  {t.topic:<{width}}  {t.messages:>9} {'msg ' if t.messages == 1 else 'msgs'}"
                    f"  {rate}  {t.schema_name or '(no schema)'} [{t.schema_encoding or '-'}"
                    f"/{t.message_encoding}]{span}"
                )
        if self.aids:
            kinds = ", ".join(f"{k} {n}" for k, n in self.aids.items())
            lines.append(f"aids:        {kinds}")
        for name, values in self.metadata.items():
            text = ", ".join(f"{k}={self._meta_value(k, v, verbose)}" for k, v in values.items())
            lines.append(f"metadata {name}: {text}")
        if not self.decoded:
            lines.append("decoded:     not checked (--no-check)")
        if self.problem_counts:
            counts = ", ".join(f"{k} {v}" for k, v in sorted(self.problem_counts.items()))
            lines.append(f"problems:    {counts}")
            lines += [f"  {p}" for p in self.problems]
            for f in self.decode_failures:
                lines.append(
                    f"  {f.topic}: {plural(f.messages, 'message')} do not decode ({f.reason}), "
                    f"first at {self._rel(f.first_log_time_ns)} s: {f.example}"
                )
        else:
            lines.append("problems:    none" + (", every message decodes" if self.decoded else ""))
        return "\n".join(lines)

    def _rel(self, log_time_ns: int | None) -> str:
        if log_time_ns is None or self.start_ns is None:
            return "-"
        return f"{(log_time_ns - self.start_ns) * 1e-9:.3f}"

    @staticmethod
    def _meta_value(key: str, value: str, verbose: bool) -> str:
        if verbose:
            return value
        if key.endswith("_unix_ns") and value.isdigit():
            return iso_utc(int(value))
        if "\n" in value or len(value) > _LONG_VALUE:
            lines = value.count("\n") + 1
            return f"<{plural(lines, 'line')}, {len(value)} chars; --verbose shows it>"
        return value


def log_info(path: str | os.PathLike[str], *, decode: bool = True) -> LogInfo:
    """Read ``path`` once and describe it; :class:`~navkf.errors.LogError` if not MCAP.

    ``decode``: also decode every ``/navkf/...`` message (:func:`navkf.core.wire.decode`)
    and count those that fail, by topic and reason, as the ``decode_error`` problem.
    """
    counts: dict[int, int] = {}
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    failures: dict[tuple[str, str], list[Any]] = {}  # (topic, reason) → [n, first_ns, example]
    known = wire.TOPICS if decode else {}
    aids: dict[str, int] = {}
    wire_decode = wire.decode
    with LogReader(path) as reader:
        for message in reader.iter_messages():
            cid = message.channel_id
            counts[cid] = counts.get(cid, 0) + 1
            first.setdefault(cid, message.log_time_ns)
            last[cid] = message.log_time_ns
            if message.topic in known:
                try:
                    sample = wire_decode(message.topic, message.data)
                    if type(sample) is PositionFix:
                        aids[sample.kind] = aids.get(sample.kind, 0) + 1
                    elif type(sample) is VelocityFix:
                        aids["gps_velocity"] = aids.get("gps_velocity", 0) + 1
                except DecodeError as exc:
                    seen = failures.get((message.topic, exc.reason))
                    if seen is None:
                        failures[(message.topic, exc.reason)] = [1, message.log_time_ns, str(exc)]
                    else:
                        seen[0] += 1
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
        decode_failures = [
            DecodeFailure(topic, reason, n, first_ns, example)
            for (topic, reason), (n, first_ns, example) in sorted(failures.items())
        ]
        if decode_failures:
            problem_counts["decode_error"] = sum(f.messages for f in decode_failures)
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
            decoded=decode,
            decode_failures=decode_failures,
            aids={k: aids[k] for k in AID_KINDS if k in aids},
        )


def _check_summary(path: Path) -> str:
    """Whether the mcap package's own reader accepts the summary; the reason if not.

    (Only the summary: that reader decompresses a chunk to whatever its frame says; navkf's
    reader bounds it.)
    """
    try:
        with open_input(path, LOG, error=LogError) as stream:
            make_reader(stream).get_summary()
    except (McapError, OSError, ValueError, struct.error, LogError) as exc:
        return f"{path}: the mcap package cannot read the summary ({exc})"
    return ""
