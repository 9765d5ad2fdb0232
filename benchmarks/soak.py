"""Soak: `navkf run` for minutes at 100 Hz; latency p99, RSS and CPU over time, nothing lost.

What runs (this machine, Zenoh over TCP loopback, no multicast): the daemon
(``python -m navkf run``, the built-in simulator at ``--rate-hz``, the MCAP log
on in a temporary folder, ``[log] fsync = --fsync``) and, in this process, one
subscriber recording each estimate's arrival (``time.time_ns()``) and a
sampler reading the daemon's RSS and CPU time (psutil) once a second. After
SIGTERM the log is read back: every estimate's *receive → subscriber* latency
(the log time of the accelerometer sample it came from, the daemon's receive
time, to the arrival here; as ``bench_latency.py``), gaps in ``seq`` in the
log and at the subscriber, the bounded queues' drop counters.

One row per minute: estimates, seq gaps, latency p50/p99/max, RSS, CPU.

``--fsync-bench`` instead measures the cost of ``[log] fsync = "chunk"``: the
same 100 Hz stream the daemon logs (inputs, estimates, 1 Hz status-size
messages) written with :class:`navkf.logs.LogWriter` to a file on this disk,
one chunk per second of data as the daemon's 1 s flush interval makes it,
without and with fsync, alternating, ``--repeats`` times.

    .venv/bin/python benchmarks/soak.py --minutes 10          # the soak (≈ 10.5 min)
    .venv/bin/python benchmarks/soak.py --minutes 2 --fsync chunk
    .venv/bin/python benchmarks/soak.py --fsync-bench --seconds 600 --repeats 5
"""

from __future__ import annotations

import argparse
import itertools
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from navkf.client import Client, Message
from navkf.core import wire
from navkf.core.pipeline import Pipeline, PipelineConfig
from navkf.core.samples import AccelSample, Estimate, PositionFix, Status
from navkf.logs import LogReader, LogWriter
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples

VEHICLE = "soak"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _gaps(seqs: list[int]) -> int:
    return sum(1 for a, b in itertools.pairwise(seqs) if b != a + 1)


def soak(minutes: float, rate_hz: float, fsync: str) -> int:
    tmp = Path(tempfile.mkdtemp(prefix="navkf-soak-"))
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    config = tmp / "soak.toml"
    config.write_text(
        f'[vehicle]\nname = "{VEHICLE}"\n[sources.sim]\ndriver = "sim"\nrate_hz = {rate_hz}\n'
        f'[filter]\nfilter_rate_hz = {rate_hz}\n[zenoh]\nlisten = ["{endpoint}"]\n'
        f'[log]\ndir = "{tmp / "logs"}"\nfsync = "{fsync}"\n',
        encoding="utf-8",
    )
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    daemon = subprocess.Popen(
        [sys.executable, "-m", "navkf", "run", "--config", str(config), "-q"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    arrivals: list[tuple[int, int, int]] = []  # seq, stamp_ns, arrival_ns
    samples: list[tuple[float, float, float]] = []  # t, rss MB, cpu s
    lock = threading.Lock()

    def on_estimate(message: Message) -> None:
        if isinstance(message.sample, Estimate):
            with lock:
                arrivals.append((message.sample.seq, message.sample.stamp_ns, message.received_ns))

    stop = threading.Event()

    def sample_daemon() -> None:
        proc = psutil.Process(daemon.pid)
        while not stop.wait(1.0):
            try:
                cpu = proc.cpu_times()
                samples.append(
                    (time.monotonic(), proc.memory_info().rss / 1e6, cpu.user + cpu.system)
                )
            except psutil.Error:
                return

    rc = None
    try:
        with Client(endpoint) as client:
            if not client.wait_alive(VEHICLE, 30.0):
                raise SystemExit("soak: the daemon never became alive")
            sub = client.subscribe(VEHICLE, callback=on_estimate)
            sampler = threading.Thread(target=sample_daemon, daemon=True)
            sampler.start()
            t0 = time.monotonic()
            end = t0 + minutes * 60.0
            while time.monotonic() < end and daemon.poll() is None:
                time.sleep(min(5.0, max(0.0, end - time.monotonic())))
                if sys.stdout.isatty():
                    minutes_done = (time.monotonic() - t0) / 60
                    print(f"  {minutes_done:5.1f} min, {len(arrivals)} estimates", end="\r")
            stop.set()
            daemon.send_signal(signal.SIGTERM)
            rc = daemon.wait(timeout=60)
            time.sleep(0.3)
            missed = sub.missed
    finally:
        stop.set()
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait(timeout=10)
    stderr = daemon.stderr.read().decode() if daemon.stderr else ""
    (path,) = sorted((tmp / "logs").glob("*.mcap"))
    receive_ns: dict[int, int] = {}
    logged: list[int] = []
    final: Status | None = None
    with LogReader(path) as reader:
        finished = reader.finished
        for log_ns, sample in reader.iter_samples():
            if isinstance(sample, AccelSample):
                receive_ns[sample.stamp_ns] = log_ns
            elif isinstance(sample, Estimate):
                logged.append(sample.seq)
            elif isinstance(sample, Status):
                final = sample
    size_mb = path.stat().st_size / 1e6
    shutil.rmtree(tmp, ignore_errors=True)

    seq = np.array([a[0] for a in arrivals])
    arrival = np.array([a[2] for a in arrivals])
    stamp = np.array([a[1] for a in arrivals])
    recv = np.array([receive_ns.get(int(s), -1) for s in stamp])
    ok = recv > 0
    lat_ms = (arrival - recv) * 1e-6
    first_ns = arrival[0]
    print(
        f"\nsoak: {minutes:g} min at {rate_hz:g} Hz, fsync = {fsync!r}; daemon exit {rc}, "
        f"log finished {finished}, {size_mb:.1f} MB\n"
    )
    print("| minute | estimates | seq gaps | p50 ms | p99 ms | max ms | RSS MB | CPU % of a core |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    t_samples = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples])
    cpu = np.array([s[2] for s in samples])
    t_rel = t_samples - t_samples[0] if len(samples) else t_samples
    n_minutes = max(
        1, int(np.ceil((arrival[-1] - first_ns) * 1e-9 / 60.0 - 0.02))
    )  # no 1 s tail row
    for m in range(n_minutes):
        sel = ((arrival - first_ns) >= m * 60e9) & ((arrival - first_ns) < (m + 1) * 60e9)
        lm = lat_ms[sel & ok]
        in_min = (t_rel >= m * 60) & (t_rel < (m + 1) * 60)
        cpu_pct = float("nan")
        if in_min.sum() >= 2:
            ts, cs = t_samples[in_min], cpu[in_min]
            cpu_pct = 100.0 * (cs[-1] - cs[0]) / (ts[-1] - ts[0])
        rss_m = rss[in_min][-1] if in_min.any() else float("nan")
        print(
            f"| {m + 1} | {int(sel.sum())} | {_gaps(list(seq[sel]))} | "
            f"{np.percentile(lm, 50):.3f} | {np.percentile(lm, 99):.3f} | {lm.max():.1f} | "
            f"{rss_m:.1f} | {cpu_pct:.1f} |"
        )
    lm = lat_ms[ok]
    counters: dict[str, Any] = final.counters if final else {}
    slope = np.polyfit(t_rel / 60.0, rss, 1)[0] if len(samples) > 10 else float("nan")
    print(
        f"\nwhole run: {len(arrivals)} received, {len(logged)} logged, seq gaps: log "
        f"{_gaps(logged)}, subscriber {_gaps(list(seq))} (missed {missed}); receive → subscriber "
        f"p50 {np.percentile(lm, 50):.3f} ms, p99 {np.percentile(lm, 99):.3f} ms, max "
        f"{lm.max():.1f} ms; RSS {rss[0]:.1f} → {rss[-1]:.1f} MB ({slope:+.3f} MB/min); "
        f"bus_dropped {counters.get('bus_dropped')}, log_dropped {counters.get('log_dropped')}, "
        f"log_errors {counters.get('log_errors')}"
    )
    if rc != 0 or "Traceback" in stderr:
        print(stderr)
        return 1
    return 0


# -- the cost of fsync ---------------------------------------------------------------------------


def _stream(seconds: float) -> list[tuple[str, bytes, int]]:
    """(topic, payload, log_time_ns) as the daemon logs them: inputs, estimates, status."""
    out: list[tuple[str, bytes, int]] = []
    pipeline = Pipeline(PipelineConfig())
    status = b"x" * 1500  # a status is ≈ 1.5 kB of JSON
    for sample in block_samples(simulate(seconds, SimConfig(seed=0))):
        if not isinstance(sample, AccelSample | PositionFix):
            continue
        t = sample.stamp_ns
        out.append((wire.topic_of(sample), wire.encode(sample), t))
        estimate = pipeline.feed(sample)
        if estimate is not None:
            out.append(("/navkf/estimate", wire.encode(estimate), t + 1))
        if isinstance(sample, PositionFix):
            out.append(("/navkf/status", status, t + 2))
    return out


def _write(stream: list[tuple[str, bytes, int]], path: Path, fsync: bool) -> dict[str, float]:
    closes: list[float] = []
    cpu0, wall0 = time.process_time(), time.perf_counter()
    with LogWriter(path, flush_interval_s=None, fsync=fsync) as writer:
        next_flush = stream[0][2] + 1_000_000_000
        for topic, data, t in stream:
            if t >= next_flush:  # the daemon's 1 s flush interval: one chunk per second
                c0 = time.perf_counter()
                writer.flush()
                closes.append(time.perf_counter() - c0)
                next_flush += 1_000_000_000
            writer.write_raw(topic, data, t, t)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    path.unlink()
    c = np.array(closes) * 1e3
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "chunks": len(closes),
        "close_p50_ms": float(np.percentile(c, 50)),
        "close_p99_ms": float(np.percentile(c, 99)),
    }


def fsync_bench(seconds: float, repeats: int, directory: Path) -> int:
    stream = _stream(seconds)
    print(f"fsync bench: {seconds:g} s of 100 Hz data, {len(stream)} messages, in {directory}")
    results: dict[bool, list[dict[str, float]]] = {False: [], True: []}
    for _ in range(repeats):
        for fsync in (False, True):
            results[fsync].append(
                _write(stream, directory / f"fsync-bench-{os.getpid()}.mcap", fsync)
            )
    print(
        "| fsync | wall s (min) | CPU s (min) | chunk close p50 ms | p99 ms "
        "| writer wall per s of data |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for fsync in (False, True):
        r = results[fsync]
        wall = min(x["wall_s"] for x in r)
        print(
            f"| {'chunk' if fsync else 'never'} | {wall:.3f} | {min(x['cpu_s'] for x in r):.3f} | "
            f"{np.median([x['close_p50_ms'] for x in r]):.3f} | "
            f"{np.median([x['close_p99_ms'] for x in r]):.3f} | "
            f"{1e3 * wall / seconds:.3f} ms |"
        )
    extra = min(x["wall_s"] for x in results[True]) - min(x["wall_s"] for x in results[False])
    print(
        f'fsync = "chunk" costs {1e3 * extra / seconds:.3f} ms of the writer thread\'s wall time '
        f"per second of data ({100 * extra / seconds:.3f} % of it), off the estimation loop"
    )
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--rate-hz", type=float, default=100.0)
    parser.add_argument("--fsync", choices=("never", "chunk"), default="never")
    parser.add_argument("--fsync-bench", action="store_true")
    parser.add_argument("--seconds", type=float, default=600.0, help="--fsync-bench: data length")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()))
    args = parser.parse_args()
    if args.fsync_bench:
        return fsync_bench(args.seconds, args.repeats, args.dir)
    return soak(args.minutes, args.rate_hz, args.fsync)


if __name__ == "__main__":
    sys.exit(main())
