"""``navkf echo``: print estimates (or statuses) published by ``navkf run``."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections import deque
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

import click

from navkf.cli.zenoh_flags import ClientFlags, client_flags
from navkf.core.samples import Estimate, Status
from navkf.errors import NavkfError
from navkf.ros2.graph import data_key_expr, namespace_problem
from navkf.ros2.messages import to_plain
from navkf.service.cause import cause_of
from navkf.util.terminal import printable

if TYPE_CHECKING:
    from navkf.client import Client

if TYPE_CHECKING:
    from navkf.client import Ros2Message

__all__ = [
    "DEFAULT_TIMEOUT_S",
    "RateMeter",
    "echo",
    "format_line",
    "json_line",
    "ros2_json_line",
    "ros2_line",
]

_WALL_EPOCH_NS = 10**18  # stamps past 2001: sensor time is wall-clock time

DEFAULT_TIMEOUT_S = 10.0
"""Seconds without a message before echo gives up (exit 1): ten status periods."""

_WAITING_NOTE_S = 1.0  # say what echo waits for once nothing came for this long


class RateMeter:
    """Messages per second over the last ``window_s`` of arrivals.

    ``None`` until the arrivals seen span ``min_span_s``: the first messages
    often come in a burst (whatever Zenoh had queued), and a rate from them
    alone would be far from the real one.
    """

    def __init__(self, window_s: float = 2.0, min_span_s: float = 0.5) -> None:
        self.window_s = window_s
        self.min_span_s = min_span_s
        self._times: deque[float] = deque()

    def add(self, now_s: float) -> float | None:
        """Record one arrival at monotonic time ``now_s``; the current rate."""
        times = self._times
        times.append(now_s)
        while len(times) > 2 and now_s - times[1] >= self.window_s:
            times.popleft()
        return self.rate()

    def rate(self) -> float | None:
        times = self._times
        span = times[-1] - times[0] if times else 0.0
        if span < self.min_span_s:
            return None
        return (len(times) - 1) / span


def _stamp(stamp_ns: int) -> str:
    if stamp_ns >= _WALL_EPOCH_NS:
        when = datetime.fromtimestamp(stamp_ns / 1e9, tz=UTC)
        return when.strftime("%H:%M:%S.") + f"{when.microsecond // 1000:03d}Z"
    return f"t {stamp_ns * 1e-9:.3f} s"


def json_line(payload: bytes, vehicle: str) -> str:
    """The published JSON object with ``"vehicle"`` appended as its last key.

    Every byte of the payload but its closing brace is kept as published, so
    what a reader of one vehicle parsed before still parses the same; with
    ``--key 'navkf/*/estimate'`` the lines of several vehicles stay apart.
    """
    text = payload.decode("utf-8").rstrip()
    if not text.isprintable():  # raw control characters from the wire: JSON-escape them
        text = "".join(ch if ch.isprintable() else f"\\u{ord(ch):04x}" for ch in text)
    if not text.endswith("}") or '"vehicle":' in text:
        return text  # not an object navkf wrote, or it names its vehicle itself
    body = text[:-1].rstrip()
    sep = "" if body.endswith("{") else ","
    return f"{body}{sep}{json.dumps('vehicle')}:{json.dumps(vehicle)}}}"


def format_line(vehicle: str, sample: Estimate | Status, rate_hz: float | None = None) -> str:
    """The compact one-line rendering of an estimate or status; wire strings escaped."""
    vehicle = printable(vehicle)
    if isinstance(sample, Estimate):
        line = (
            f"{vehicle}  #{sample.seq}  {_stamp(sample.stamp_ns)}"
            f"  p {sample.position_m:+9.3f} m ±{sample.position_std_m:.3f}"
            f"  v {sample.velocity_mps:+7.3f} m/s ±{sample.velocity_std_mps:.3f}"
            f"  b {sample.accel_bias_mps2:+.4f} m/s² ±{sample.accel_bias_std_mps2:.4f}"
            f"  {printable(sample.status)}"
        )
    else:
        sources = "  ".join(
            f"{printable(name)} {src.get('rate_hz', 0.0):.1f} Hz"
            f" age {src.get('age_s') or 0.0:.3f} s"
            for name, src in sample.sources.items()
        )
        c = sample.counters
        nis = "" if sample.nis_mean is None else f"  NIS {sample.nis_mean:.2f}"
        line = (
            f"{vehicle}  status {printable(sample.status)}  {sources}  in {c.get('inputs', 0)}"
            f"  est {c.get('estimates', 0)}"
            f"  dropped {c.get('bus_dropped', 0)}/{c.get('log_dropped', 0)}{nis}"
        )
    if rate_hz is not None:
        line += f"  {rate_hz:.1f} msg/s"
    return line


def _silence(nk: Client, key: str, timeout_s: float, where: str) -> str:
    """Why nothing came: what the services' status says when they answer, else where we asked.

    Estimates stop while the service goes on (no accelerometer, a lost link): its status
    still flows and says why, so echo says that rather than asking if it is reachable.
    """
    silent = f"nothing on {key!r} for {timeout_s:g} s"
    if key.endswith("/estimate"):
        answers = nk.query(key.removesuffix("estimate") + "status", timeout_s=1.0)
        said = [
            f"{m.vehicle} status {m.sample.status}: {cause_of(m.sample)}"
            for m in answers
            if isinstance(m.sample, Status)
        ]
        if said:
            return f"{silent}; `navkf run` at {where} answers: " + "; ".join(said)
    return f"{silent} (is `navkf run` reachable at {where}?)"


def ros2_line(msg: Ros2Message, rate_hz: float | None = None) -> str:
    """The compact one-line rendering of a ROS 2 message (navkf's three types; others brief)."""
    m: Any = msg.message
    seq = f"#{msg.attachment.sequence_number}" if msg.attachment is not None else "#?"
    head = f"{msg.topic}  {seq}"
    stamp = getattr(getattr(m, "header", None), "stamp", None)
    if stamp is not None:
        head += f"  {_stamp(stamp.sec * 1_000_000_000 + stamp.nanosec)}"
    if msg.msgtype == "nav_msgs/msg/Odometry":
        p, v = m.pose.pose.position, m.twist.twist.linear
        line = (
            f"{head}  x {p.x:+9.3f} m ±{math.sqrt(max(m.pose.covariance[0], 0.0)):.3f}"
            f"  vx {v.x:+7.3f} m/s ±{math.sqrt(max(m.twist.covariance[0], 0.0)):.3f}"
            f"  [{m.header.frame_id} → {m.child_frame_id}]"
        )
    elif msg.msgtype == "geometry_msgs/msg/Vector3Stamped":
        line = f"{head}  x {m.vector.x:+.5f} y {m.vector.y:+.5f} z {m.vector.z:+.5f}"
    elif msg.msgtype == "diagnostic_msgs/msg/DiagnosticArray":
        levels = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
        parts = [f"{levels.get(st.level, st.level)} {st.name}: {st.message}" for st in m.status]
        line = f"{head}  " + "  |  ".join(parts)
    else:
        line = f"{head}  {msg.msgtype}"
    if rate_hz is not None:
        line += f"  {rate_hz:.1f} msg/s"
    return line


def ros2_json_line(msg: Ros2Message) -> str:
    """One JSON object: topic, type, the attachment's fields and the message as plain values."""
    meta = msg.attachment
    return json.dumps(
        {
            "topic": msg.topic,
            "type": msg.msgtype,
            "sequence_number": None if meta is None else meta.sequence_number,
            "source_timestamp_ns": None if meta is None else meta.source_timestamp_ns,
            "publisher_gid": None if meta is None else meta.gid.hex(),
            "message": to_plain(msg.message),
        }
    )


@click.command("echo")
@click.option("--vehicle", help="Vehicle name (default: every vehicle, navkf/*/estimate).")
@click.option("--key", "key_expr", help="Zenoh key expression, e.g. 'navkf/*/status'.")
@click.option("--status", "want_status", is_flag=True, help="Status messages instead of estimates.")
@click.option(
    "--ros2",
    "ros2_topic",
    metavar="TOPIC",
    help="A ROS 2 topic on an rmw_zenoh graph instead, e.g. /demo/navkf/odometry: CDR decoded "
    "without ROS (any standard type; navkf's three on one line).",
)
@click.option(
    "--domain-id",
    type=click.IntRange(0, 232),
    default=0,
    show_default=True,
    help="ROS_DOMAIN_ID of --ros2.",
)
@click.option("--count", type=click.IntRange(min=1), help="Exit after this many messages.")
@click.option(
    "--json",
    "as_json",
    is_flag=True,
    help='JSON lines: the payload as published plus a last key "vehicle"; default when '
    "stdout is not a terminal.",
)
@click.option(
    "--timeout",
    "timeout_s",
    type=click.FloatRange(min=0),
    metavar="S",
    default=DEFAULT_TIMEOUT_S,
    show_default=True,
    help="Exit 1 after this many seconds without a message (0: wait forever).",
)
@client_flags
def echo(
    vehicle: str | None,
    key_expr: str | None,
    want_status: bool,
    ros2_topic: str | None,
    domain_id: int,
    count: int | None,
    as_json: bool,
    timeout_s: float,
    zenoh_flags: ClientFlags,
) -> None:
    """Print estimates published by `navkf run` as they arrive.

    On a terminal: one compact line, rewritten in place. With --json or when
    stdout is not a terminal: one JSON object per line, exactly as published
    (navkf.core.wire) plus the vehicle it came from, a last key "vehicle" (the key's
    middle chunk). Ctrl-C exits cleanly. While nothing arrives it says on
    stderr what it waits for and where, and gives up after --timeout.

    With --ros2 TOPIC it prints the messages of a ROS 2 topic published in
    rmw_zenoh_cpp's form (by `navkf run --ros2` or any ROS 2 node on the same
    Zenoh network): JSON lines hold the topic, type, the attachment's sequence
    number, source timestamp and publisher GID, and the message's fields.
    """
    from navkf.client import Client, Message, key_for
    from navkf.config.zenoh import key_expr_problem

    if vehicle is not None and key_expr is not None:
        raise click.UsageError("give --vehicle or --key, not both")
    if ros2_topic is not None:
        if vehicle is not None or key_expr is not None or want_status:
            raise click.UsageError("--ros2 names the topic: drop --vehicle/--key/--status")
        why = namespace_problem(ros2_topic)  # a fully qualified topic has a namespace's form
        if why is not None:
            raise click.BadParameter(
                why.replace("namespace", "fully qualified topic"), param_hint="--ros2"
            )
    if key_expr is not None and not key_expr.strip():
        raise click.BadParameter("must not be empty", param_hint="--key")
    key = key_expr or key_for(vehicle, "status" if want_status else "estimate")
    if ros2_topic is not None:
        key = data_key_expr(domain_id, ros2_topic)
    why = key_expr_problem(key)
    if why is not None:  # a user's value: exit 2, before any session is opened
        hint = "--ros2" if ros2_topic is not None else "--key" if key_expr else "--vehicle"
        raise click.BadParameter(why, param_hint=hint)
    live = sys.stdout.isatty() and not as_json
    out = sys.stdout
    shown = 0
    try:
        with (
            Client(**zenoh_flags.client_kwargs()) as nk,
            (
                nk.subscribe_ros2(ros2_topic, domain_id=domain_id)
                if ros2_topic is not None
                else nk.subscribe(key=key)
            ) as sub,
        ):
            where = zenoh_flags.where(nk.endpoints)
            started = last = time.monotonic()
            noted = False
            meter = RateMeter()
            while count is None or shown < count:
                message = sub.get(0.2)
                now = time.monotonic()
                if message is None:
                    if not noted and not shown and now - started >= _WAITING_NOTE_S:
                        noted = True
                        limit = f"gives up after {timeout_s:g} s" if timeout_s else "no timeout"
                        click.echo(
                            f"navkf echo: waiting for {key!r} from `navkf run` at {where} "
                            f"({limit}; --timeout)",
                            err=True,
                        )
                    if timeout_s and now - last > timeout_s:
                        raise NavkfError(_silence(nk, key, timeout_s, where))
                    continue
                last = now
                rate = meter.add(now)
                if live:
                    if isinstance(message, Message):
                        line = format_line(message.vehicle, message.sample, rate)
                    else:
                        line = ros2_line(message, rate)
                    if sub.missed:
                        line += f"  missed {sub.missed}"
                    out.write("\r\x1b[K" + line)
                elif isinstance(message, Message):
                    out.write(json_line(message.payload, message.vehicle) + "\n")
                else:
                    out.write(ros2_json_line(message) + "\n")
                out.flush()
                shown += 1
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:
        # the reader went away (`| head -n 1`): a normal end. Point stdout at /dev/null so
        # that the interpreter's last flush does not fail again (Python docs, "SIGPIPE").
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return
    finally:
        if live and shown:
            out.write("\n")
            out.flush()
