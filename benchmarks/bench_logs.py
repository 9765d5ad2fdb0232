"""Log write/read throughput against the mcap package's own Writer and reader, same run.

The messages are the wire form of a simulated run (default 1 hour at 100 Hz:
accel + 1 Hz position + truth ≈ 724k messages), encoded once up front. Timed:

* ``LogWriter.write_raw`` (pre-encoded bytes) vs ``mcap.writer.Writer.add_message``
  (peer), both zstd, 1 MiB chunks, to a file;
* ``LogReader.iter_raw`` vs ``mcap.reader.make_reader(...).iter_messages`` (peer,
  log-time order) over the file each wrote;
* ``LogWriter.write(sample)`` (encoding included) and ``LogReader.iter_samples``
  (decoding included), the full-object paths.

Repetitions are interleaved and medians reported. Run:
``.venv/bin/python benchmarks/bench_logs.py [--seconds 3600] [--repeats 3] [--json PATH]``.
Not a test: nothing is asserted; the goal printed is the replay budget of ≥ 500× real
time for the whole hour (read + write ≈ 724k messages each well under 7 s).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from navkf.core import wire
from navkf.core.samples import Sample
from navkf.logs import LogReader, LogWriter
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples

CHUNK = 1024 * 1024


def ours_write_raw(path: Path, raw: list[tuple[str, int, bytes]]) -> None:
    with LogWriter(path, chunk_size=CHUNK) as writer:
        write = writer.write_raw
        for topic, log_time, data in raw:
            write(topic, data, log_time, log_time)


def peer_write(path: Path, raw: list[tuple[str, int, bytes]]) -> None:
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=CHUNK, compression=CompressionType.ZSTD)
        writer.start()
        ids = {}
        for topic, spec in wire.TOPICS.items():
            sid = writer.register_schema(spec.schema_name, "jsonschema", wire.schema_bytes(topic))
            ids[topic] = writer.register_channel(topic, "json", sid)
        add = writer.add_message
        for topic, log_time, data in raw:
            add(ids[topic], log_time, data, log_time)
        writer.finish()


def ours_write_samples(path: Path, samples: list[Sample]) -> None:
    with LogWriter(path, chunk_size=CHUNK) as writer:
        write = writer.write
        for sample in samples:
            write(sample)


def ours_read_raw(path: Path) -> int:
    with LogReader(path) as reader:
        return sum(1 for _ in reader.iter_raw())


def peer_read(path: Path) -> int:
    with open(path, "rb") as stream:
        return sum(1 for _ in make_reader(stream).iter_messages(log_time_order=True))


def ours_read_samples(path: Path) -> int:
    with LogReader(path) as reader:
        return sum(1 for _ in reader.iter_samples())


def timed(fn: Callable[[], Any]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3600.0, help="simulated duration")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="write the results here too")
    args = parser.parse_args()

    samples: list[Sample] = list(block_samples(simulate(args.seconds, SimConfig(seed=1))))
    raw = [(wire.topic_of(s), s.stamp_ns, wire.encode(s)) for s in samples]
    n = len(raw)
    runs: dict[str, list[float]] = {}
    sizes: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        ours_file, peer_file = Path(tmp) / "ours.mcap", Path(tmp) / "peer.mcap"
        cases: list[tuple[str, Callable[[], Any]]] = [
            ("write_raw (ours)", lambda: ours_write_raw(ours_file, raw)),
            ("add_message (mcap Writer)", lambda: peer_write(peer_file, raw)),
            ("iter_raw (ours)", lambda: ours_read_raw(ours_file)),
            ("iter_messages (mcap make_reader)", lambda: peer_read(peer_file)),
            ("write(sample) with encoding (ours)", lambda: ours_write_samples(ours_file, samples)),
            ("iter_samples with decoding (ours)", lambda: ours_read_samples(ours_file)),
        ]
        for _ in range(args.repeats):
            for name, fn in cases:
                runs.setdefault(name, []).append(timed(fn))
        # both files hold every message, and the mcap package reads ours too
        assert ours_read_raw(ours_file) == peer_read(ours_file) == peer_read(peer_file) == n
        sizes = {"ours": ours_file.stat().st_size, "peer": peer_file.stat().st_size}

    median = {name: statistics.median(times) for name, times in runs.items()}
    print(f"{n} messages ({args.seconds:g} s simulated), median of {args.repeats} runs")
    for name, seconds in median.items():
        print(
            f"  {name:<38} {seconds:7.3f} s  {n / seconds / 1e6:6.3f} M msg/s  "
            f"{seconds / n * 1e6:6.2f} us/msg"
        )
    write_ratio = median["add_message (mcap Writer)"] / median["write_raw (ours)"]
    read_ratio = median["iter_messages (mcap make_reader)"] / median["iter_raw (ours)"]
    print(f"  write: {write_ratio:.2f}x the mcap Writer; read: {read_ratio:.2f}x make_reader")
    print(
        f"  file size: ours {sizes['ours'] / 1e6:.1f} MB, mcap Writer {sizes['peer'] / 1e6:.1f} MB"
    )
    io_s = median["write_raw (ours)"] + median["iter_raw (ours)"]
    print(
        f"  raw write + read of every message: {io_s:.2f} s = {args.seconds / io_s:.0f}x real time "
        f"(goal for the whole replay: >= 500x)"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "messages": n,
                    "seconds_simulated": args.seconds,
                    "median_s": median,
                    "write_ratio_vs_mcap": write_ratio,
                    "read_ratio_vs_mcap": read_ratio,
                    "file_bytes": sizes,
                    "python": sys.version.split()[0],
                    "machine": platform.machine(),
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
