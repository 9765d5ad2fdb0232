"""End-to-end ``navkf replay --max`` of a 1-hour 100 Hz log, against real time and a raw copy.

Simulates an hour of the seed scenario (360 001 accelerometer samples, 3 601
aids, 360 001 truth samples, written by ``navkf.sim.stream.write_sim_log``),
then times, each as a fresh subprocess pinned to one CPU core:

* ``replay``: ``navkf replay LOG --max --out OUT --force`` — MCAP read,
  decode, estimate, encode, MCAP write, interpreter start-up included;
* ``copy`` (the peer, the ceiling): the same file read with
  :class:`navkf.logs.LogReader` and every message written back unchanged with
  :class:`navkf.logs.LogWriter` (the writer settings ``navkf replay --max``
  uses: chunks closed by size only) — the MCAP I/O a replay cannot avoid, with
  nothing decoded or estimated.

Both for the navkf-written log and for the same hour written by another
program (``--no-foreign`` skips it): the ``mcap`` package's own ``Writer`` with
its defaults (1 MiB chunks, zstd), pretty-printed JSON (``indent=2``), keys in
another order, no ``source`` nor ``schema_version``, one extra key per
message, its own schema names — the wire contract's minimum
(docs/logs.md, "MCAP from other writers"). Each log's replay is judged
against the copy of that same file, in the same run.

Runs are interleaved (replay, copy, replay, ...); min and median are reported
as replay/copy (the goal: ≤ 2.5; a replay also writes the estimates, half as
much again as it reads, so ~1.5 is the floor) and × real time (log seconds /
wall seconds; ≥ 1000 where the copy runs at ~2500×). The load average before
and after says how shared the machine was. ``Pipeline.feed`` alone (the
decoded inputs fed in-process, unprofiled, min of the runs) separates the
estimator's share from the replay machinery's (read, decode, encode, write).
``--stages`` adds an unprofiled in-process ablation (read, + write, + decode,
+ estimate, + encode) that attributes the time to each component;
``--profile`` a cProfile of one in-process replay, grouped by package;
``--pacing`` paced replays (10 s at 1x, 20 s and 60 s at 10x) against the clock.

Run: ``.venv/bin/python benchmarks/bench_replay.py [--seconds 3600] [--repeats 3] [--no-foreign]
[--stages] [--profile] [--pacing] [--json PATH]``.
Not a test: nothing is asserted; the goal is printed.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import orjson

GOAL_X_REAL_TIME = 1000.0
GOAL_RATIO = 2.5
"""replay / copy, both end to end from the same file"""

COPY_SCRIPT = """
import sys
from navkf.logs import LogReader, LogWriter
with LogReader(sys.argv[1]) as reader, LogWriter(
    sys.argv[2], metadata=reader.metadata, flush_interval_s=None
) as writer:
    write = writer.write_raw
    for topic, log_time, data in reader.iter_raw():
        write(topic, data, log_time)
"""


def write_foreign(source: Path, path: Path) -> int:
    """``source``'s messages as another MCAP writer would store them; bytes written."""
    from mcap.writer import Writer

    from navkf.logs import LogReader

    with LogReader(source) as reader, open(path, "wb") as f:
        writer = Writer(f)  # the package's defaults: chunk_size 1 MiB, zstd
        writer.start(profile="", library="another-writer 1.0")
        channels: dict[str, int] = {}
        for topic, log_time, data in reader.iter_raw():
            channel = channels.get(topic)
            if channel is None:
                schema = writer.register_schema(f"other.{topic}", "jsonschema", b"{}")
                channel = channels[topic] = writer.register_channel(topic, "json", schema)
            msg = orjson.loads(data)
            del msg["schema_version"]
            msg.pop("source", None)
            body = {"frame_id": "base_link", **dict(reversed(list(msg.items())))}
            out = json.dumps(body, indent=2).encode()
            writer.add_message(channel, log_time=log_time, data=out, publish_time=log_time)
        writer.finish()  # type: ignore[no-untyped-call]
    return path.stat().st_size


def _pin_one_core() -> None:
    cores = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cores[-1]})


def timed(argv: list[str]) -> float:
    started = time.perf_counter()
    done = subprocess.run(
        argv, capture_output=True, text=True, check=False, preexec_fn=_pin_one_core
    )
    elapsed = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"failed ({done.returncode}): {' '.join(argv)}\n{done.stderr}")
    return elapsed


def profile_replay(source: Path, out: Path, top: int = 14) -> dict[str, float]:
    """cProfile one in-process replay; seconds of own time per package (profiler-inflated)."""
    from navkf.replay import replay_log, resolve_filter

    setup = resolve_filter()
    profiler = cProfile.Profile()
    profiler.enable()
    replay_log(source, out, setup=setup)
    profiler.disable()
    stats = pstats.Stats(profiler)
    groups: dict[str, float] = defaultdict(float)
    rows: list[tuple[float, float, int, str]] = []
    for (filename, line, func), (_, calls, own, cum, _) in stats.stats.items():  # type: ignore[attr-defined]
        path = filename.replace("\\", "/")
        if "/navkf/" in path:
            part = path.split("/navkf/", 1)[1]
            group = "navkf." + part.split("/")[0].removesuffix(".py")
        elif "zstandard" in path or "zstd" in func:
            group = "zstandard (chunk compression)"
        elif path.startswith("~") or path == "~":
            group = "builtins: " + func.split(" of ")[0].strip("<>'").replace(
                "built-in method ", ""
            )
        else:
            group = "other"
        groups[group] += own
        rows.append((own, cum, calls, f"{Path(filename).name}:{line}({func})"))
    total = sum(groups.values())
    print(f"\nprofile of one in-process replay (cProfile; {total:.2f} s of own time, inflated):")
    for group, own in sorted(groups.items(), key=lambda kv: -kv[1])[:top]:
        print(f"  {own / total:6.1%}  {own:6.2f} s  {group}")
    print("  top functions by own time:")
    for own, cum, calls, name in sorted(rows, reverse=True)[:top]:
        print(f"    {own:6.2f} s own {cum:6.2f} s cum {calls:>9} calls  {name}")
    return {k: v / total for k, v in groups.items()}


def feed_only(source: Path, repeats: int) -> float:
    """Seconds of ``Pipeline.feed`` alone over the log's decoded inputs (min of ``repeats``)."""
    from navkf.core.pipeline import Pipeline
    from navkf.logs.source import LogSource
    from navkf.replay import resolve_filter

    setup = resolve_filter()
    with LogSource(source) as log:
        inputs = [sample for _, sample in log.samples()]
    best = float("inf")
    for _ in range(repeats):
        feed = Pipeline(setup.pipeline).feed
        started = time.perf_counter()
        for sample in inputs:
            feed(sample)  # type: ignore[arg-type]
        best = min(best, time.perf_counter() - started)
    return best


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"{one:.2f} (1 min), {five:.2f} (5 min)"


def stages(source: Path, folder: Path, repeats: int) -> dict[str, float]:
    """Unprofiled in-process ablation: each stage adds one cost to the previous one.

    Median seconds per stage; the differences attribute the replay's time to
    reading, writing, decoding, estimating and encoding without profiler bias.
    """
    from navkf.core import wire
    from navkf.core.pipeline import Pipeline
    from navkf.core.topics import ESTIMATE_TOPIC, TRUTH_TOPIC
    from navkf.logs import LogReader, LogWriter
    from navkf.replay import replay_log, resolve_filter

    setup = resolve_filter()
    truth = TRUTH_TOPIC

    def read_only() -> None:
        with LogReader(source) as reader:
            for _ in reader.iter_raw():
                pass

    def run(level: int) -> None:
        decode, encode = wire.decode, wire.encode
        feed = Pipeline(setup.pipeline).feed
        with LogReader(source) as reader, LogWriter(folder / "stage.mcap") as writer:
            write = writer.write_raw
            for topic, log_time, data in reader.iter_raw():
                write(topic, data, log_time)
                if level >= 1 and topic != truth:
                    sample = decode(topic, data)
                    if level >= 2:
                        estimate = feed(sample)  # type: ignore[arg-type]
                        if level >= 3 and estimate is not None:
                            write(ESTIMATE_TOPIC, encode(estimate), log_time)

    plan: list[tuple[str, Any]] = [
        ("read (LogReader.iter_raw)", read_only),
        ("+ write every message (LogWriter.write_raw)", lambda: run(0)),
        ("+ decode inputs (wire.decode)", lambda: run(1)),
        ("+ estimate (Pipeline.feed)", lambda: run(2)),
        ("+ encode + write estimates (wire.encode)", lambda: run(3)),
        (
            "navkf.replay.replay_log (adds statuses, bookkeeping)",
            lambda: replay_log(source, folder / "stage_replay.mcap", setup=setup),
        ),
    ]
    times: dict[str, list[float]] = defaultdict(list)
    for _ in range(repeats):
        for name, fn in plan:
            started = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - started)
    out = {name: statistics.median(values) for name, values in times.items()}
    print(f"\nin-process stages on one core (median of {repeats}; no interpreter start-up):")
    previous = 0.0
    for name, seconds in out.items():
        print(f"  {seconds:6.2f} s  (+{seconds - previous:5.2f} s)  {name}")
        previous = seconds
    return out


def pacing(folder: Path) -> list[dict[str, float]]:
    """Paced replays on the real monotonic clock: wall time against log span / speed."""
    from navkf.replay import replay_log, resolve_filter
    from navkf.sim.stream import write_sim_log

    setup = resolve_filter()
    rows = []
    print("\npaced replay_log (config resolved beforehand):")
    for duration_s, speed in ((10.0, 1.0), (20.0, 10.0), (60.0, 10.0)):
        path = folder / f"pace-{duration_s:g}.mcap"
        write_sim_log(path, duration_s)
        started = time.monotonic()
        summary = replay_log(path, folder / "paced.mcap", setup=setup, speed=speed)
        wall = time.monotonic() - started
        expected = duration_s / speed
        print(
            f"  {duration_s:g} s at {speed:g}x: expected {expected:g} s, replay_log {wall:.4f} s "
            f"({100 * (wall - expected) / expected:+.2f} %), first->last input "
            f"{summary.paced_s:.4f} s ({100 * (summary.paced_s - expected) / expected:+.3f} %), "
            f"worst release {summary.max_late_s * 1e3:.1f} ms late"
        )
        rows.append(
            {"log_s": duration_s, "speed": speed, "wall_s": wall, "paced_s": summary.paced_s}
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3600.0, help="simulated log length")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", action="store_true", help="also cProfile one replay")
    parser.add_argument("--stages", action="store_true", help="also time in-process stages")
    parser.add_argument("--pacing", action="store_true", help="also time paced replays (~14 s)")
    parser.add_argument("--json", type=Path, help="write the numbers here")
    parser.add_argument(
        "--no-foreign", action="store_true", help="skip the log written by the mcap Writer"
    )
    args = parser.parse_args()

    from navkf.sim.stream import write_sim_log

    python = sys.executable
    with tempfile.TemporaryDirectory(prefix="navkf-bench-replay-") as tmp:
        folder = Path(tmp)
        log = folder / "hour.mcap"
        summary = write_sim_log(log, args.seconds)
        print(summary.describe())
        logs = {"navkf-written": log}
        if not args.no_foreign:
            started = time.perf_counter()
            foreign = folder / "foreign.mcap"
            size = write_foreign(log, foreign)
            logs["foreign-written"] = foreign
            print(
                f"wrote {foreign.name}: the same messages by mcap.writer.Writer, pretty JSON, "
                f"{size / 1e6:.0f} MB (navkf's: {log.stat().st_size / 1e6:.0f} MB) "
                f"in {time.perf_counter() - started:.1f} s"
            )

        def replay_argv(path: Path) -> list[str]:
            out = str(folder / "replayed.mcap")
            return [python, "-m", "navkf", "replay", str(path), "--max", "--force", "--out", out]

        def copy_argv(path: Path) -> list[str]:
            return [python, "-c", COPY_SCRIPT, str(path), str(folder / "copy.mcap")]

        startup_argv = [python, "-c", "import navkf.cli, navkf.replay"]
        replay_s: dict[str, list[float]] = {name: [] for name in logs}
        copy_s: dict[str, list[float]] = {name: [] for name in logs}
        startup_s: list[float] = []
        load_before = _load()
        for _ in range(args.repeats):
            for name, path in logs.items():
                replay_s[name].append(timed(replay_argv(path)))
                copy_s[name].append(timed(copy_argv(path)))
            startup_s.append(timed(startup_argv))
        load_after = _load()
        _pin_one_core()
        feed_s = feed_only(log, args.repeats)

        def verdict(ok: bool) -> str:
            return "met" if ok else "NOT met"

        result: dict[str, Any] = {
            "log_seconds": args.seconds,
            "messages": summary.messages,
            "log_mb": summary.bytes_written / 1e6,
            "startup_s": startup_s,
            "feed_only_s": feed_s,
            "load_before": load_before,
            "load_after": load_after,
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "logs": {},
        }
        print(
            f"\none core, {args.repeats} interleaved runs, {args.seconds:g} s of log "
            f"(load average before {load_before}; after {load_after}):"
        )
        for name, path in logs.items():
            runs, copies = replay_s[name], copy_s[name]
            replay_med, copy_med = statistics.median(runs), statistics.median(copies)
            replay_min, copy_min = min(runs), min(copies)
            ratio_med, ratio_min = replay_med / copy_med, replay_min / copy_min
            x_real, x_real_best = args.seconds / replay_med, args.seconds / replay_min
            result["logs"][name] = {
                "file_mb": path.stat().st_size / 1e6,
                "replay_s": runs,
                "copy_s": copies,
                "replay_x_real_time": x_real,
                "replay_x_real_time_best": x_real_best,
                "copy_x_real_time": args.seconds / copy_med,
                "replay_over_copy": ratio_med,
                "replay_over_copy_min": ratio_min,
            }
            print(f"  {name} log ({path.stat().st_size / 1e6:.0f} MB):")
            print(
                f"    navkf replay --max  : min {replay_min:6.2f} s, median {replay_med:6.2f} s "
                f"-> {x_real_best:5.0f}x / {x_real:5.0f}x real time "
                f"(goal >= {GOAL_X_REAL_TIME:g}x: {verdict(x_real >= GOAL_X_REAL_TIME)})"
            )
            print(
                f"    raw MCAP copy (peer): min {copy_min:6.2f} s, median {copy_med:6.2f} s "
                f"-> {args.seconds / copy_min:5.0f}x / {args.seconds / copy_med:5.0f}x real time"
            )
            print(
                f"    replay / copy       : {ratio_min:.2f} (min/min), {ratio_med:.2f} (median) "
                f"(goal <= {GOAL_RATIO:g}: {verdict(ratio_med <= GOAL_RATIO)}; floor ~1.5)"
            )
            print(
                f"    runs: replay {[round(x, 2) for x in runs]}, "
                f"copy {[round(x, 2) for x in copies]}"
            )
        own = result["logs"]["navkf-written"]
        own_median = statistics.median(replay_s["navkf-written"])
        for name, row in result["logs"].items():
            if name != "navkf-written":
                row["replay_over_own_replay"] = statistics.median(replay_s[name]) / own_median
                print(
                    f"  {name} / navkf-written replay: {row['replay_over_own_replay']:.2f} "
                    "(median; <= 1: at least as fast)"
                )
        replay_min = min(replay_s["navkf-written"])
        copy_min = min(copy_s["navkf-written"])
        print(
            f"  of which Pipeline.feed alone: {feed_s:5.2f} s in-process; replay without it "
            f"{(replay_min - feed_s) / copy_min:.2f}x the copy (min/min, navkf-written)"
        )
        print(f"  interpreter + imports: {statistics.median(startup_s):5.2f} s (included above)")
        # the keys earlier versions wrote, for the navkf-written log
        result.update({k: v for k, v in own.items() if k != "file_mb"})
        if args.pacing:
            result["pacing"] = pacing(folder)
        if args.stages:
            result["stages_s"] = stages(log, folder, args.repeats)
        if args.profile:
            result["profile_share"] = profile_replay(log, folder / "profiled.mcap")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
