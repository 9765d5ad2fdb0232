"""End-to-end latency, CPU and memory of `navkf run`, against a bare Zenoh peer in the same run.

What runs (all on this machine, Zenoh over TCP loopback, no multicast):

* the daemon: ``python -m navkf run`` with the built-in simulator at 100 Hz,
  logging to MCAP in a temporary folder (the default configuration otherwise);
* the peer: a bare zenoh-python publisher process putting a payload of the
  same size at 100 Hz, each carrying its ``time.time_ns()`` send time;
* this process: one Zenoh session subscribed to both, recording
  ``time.time_ns()`` on arrival, and sampling the daemon's CPU time and RSS
  (psutil) once a second.

Latency of the daemon, two ways, both on the one system clock:

* **receive → subscriber**: the daemon logs every input with log time = the
  wall-clock time its estimation loop received it from the bus; after the run
  the MCAP is read and each estimate's arrival here is matched to the log time
  of the accelerometer sample with the same stamp. This covers pipeline,
  encoding, Zenoh put, transport and the subscriber's callback.
* **stamp → subscriber**: the sim stamps a sample with the wall time at which
  it was due; this adds the driver's wake-up lateness and the bus hand-off.

The peer's send → subscriber latency is the floor any Zenoh publisher pays on
this box; the report gives the daemon's figures as ratios to it.

``--foxglove idle`` runs the daemon with its Foxglove live view on (a free
loopback port, nobody connected); ``--foxglove client`` also starts a
WebSocket client process that subscribes to every channel and reads every
frame, as Foxglove does. ``benchmarks/bench_foxglove.py`` alternates the modes.

    .venv/bin/python benchmarks/bench_latency.py --duration 110
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import math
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
import zenoh

PEER_KEY = "bench/peer"
WARMUP_S = 5.0


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def zenoh_config(listen: list[str], connect: list[str]) -> zenoh.Config:
    return zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "peer",
                "listen": {"endpoints": listen},
                "connect": {"endpoints": connect},
                "scouting": {"multicast": {"enabled": False}},
                # as navkf's default (zenoh-default.json5): room for a burst after a stall
                "transport": {"link": {"tx": {"queue": {"size": {"data": 16}}}}},
            }
        )
    )


# -- the peer: a bare publisher ---------------------------------------------------------------
def run_peer(port: int, payload_size: int, rate_hz: float) -> None:
    session = zenoh.open(zenoh_config([f"tcp/127.0.0.1:{port}"], []))
    publisher = session.declare_publisher(
        PEER_KEY, encoding=zenoh.Encoding.APPLICATION_JSON, express=True
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    period_ns = round(1e9 / rate_hz)
    pad = "x" * max(0, payload_size - 40)
    t0 = time.monotonic_ns()
    k = 0
    while not stop.is_set():
        due = t0 + k * period_ns
        wait = due - time.monotonic_ns()
        if wait > 0:
            time.sleep(wait * 1e-9)
        publisher.put(json.dumps({"k": k, "sent_ns": time.time_ns(), "pad": pad}))
        k += 1
    session.close()


# -- a Foxglove client: subscribes to every channel, counts the frames -------------------------
def run_ws_client(port: int) -> None:
    import websockets

    async def main() -> dict[str, int]:
        stop = asyncio.Event()
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
        url = f"ws://127.0.0.1:{port}"
        for _ in range(150):
            try:
                ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"])  # type: ignore[list-item]
                break
            except OSError:
                await asyncio.sleep(0.2)
        else:
            raise SystemExit(f"no Foxglove server at {url}")
        topics: dict[int, str] = {}
        while len(topics) < 5:  # accel, position, truth, estimate, status
            message = json.loads(await asyncio.wait_for(ws.recv(), 10))
            topics |= {c["id"]: c["topic"] for c in message.get("channels", [])}
        subs = [{"id": cid, "channelId": cid} for cid in topics]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        print("subscribed", flush=True)
        counts = dict.fromkeys(topics.values(), 0)
        while not stop.is_set():
            try:
                data = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            if isinstance(data, bytes) and data[0] == 0x01:
                counts[topics[int.from_bytes(data[1:5], "little")]] += 1
        await ws.close()
        return counts

    print(json.dumps(asyncio.run(main())), flush=True)


# -- measurement --------------------------------------------------------------------------------
def percentiles_ms(values_ns: list[int]) -> dict[str, float]:
    if not values_ns:
        return {"n": 0}
    arr = np.asarray(values_ns, dtype=np.float64) * 1e-6
    return {
        "n": int(arr.size),
        "p50_ms": float(np.percentile(arr, 50)),
        "p99_ms": float(np.percentile(arr, 99)),
        "max_ms": float(arr.max()),
        "mean_ms": float(arr.mean()),
    }


def read_receive_times(log_dir: Path) -> dict[int, int]:
    """accel stamp_ns → daemon receive wall time (the MCAP log time), read with the mcap package."""
    from mcap.reader import make_reader

    from navkf.core import wire

    out: dict[int, int] = {}
    for path in sorted(log_dir.glob("*.mcap")):
        with open(path, "rb") as f:
            for _, _, message in make_reader(f).iter_messages(topics=["/navkf/accel"]):
                stamp_ns = wire.stamp_to_ns(json.loads(message.data)["stamp"])
                out[stamp_ns] = message.log_time
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=120.0, help="measured seconds")
    parser.add_argument("--json-out", type=Path, help="also write the results as JSON")
    parser.add_argument("--keep-log", action="store_true", help="keep the daemon's MCAP log")
    parser.add_argument("--peer", type=int, help=argparse.SUPPRESS)  # internal: run the peer
    parser.add_argument("--peer-size", type=int, default=330, help=argparse.SUPPRESS)
    parser.add_argument(
        "--foxglove",
        choices=["off", "idle", "client"],
        default="off",
        help="the daemon's Foxglove live view: off, on with nobody connected, on with a client",
    )
    parser.add_argument("--ws-client", type=int, help=argparse.SUPPRESS)  # internal
    args = parser.parse_args()
    if args.peer is not None:
        run_peer(args.peer, args.peer_size, 100.0)
        return 0
    if args.ws_client is not None:
        run_ws_client(args.ws_client)
        return 0
    if args.duration < 3:
        parser.error("--duration: at least 3 s (CPU and RSS are sampled once a second)")

    daemon_port, peer_port = free_port(), free_port()
    tmp = Path(tempfile.mkdtemp(prefix="navkf-bench-"))
    log_dir = tmp / "logs"
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    ws_port = free_port()
    live = [] if args.foxglove == "off" else ["--foxglove-listen", f"127.0.0.1:{ws_port}"]
    daemon = subprocess.Popen(
        [sys.executable, "-m", "navkf", "run", "--quiet", "--vehicle", "bench",
         "--listen", f"tcp/127.0.0.1:{daemon_port}", "--log-dir", str(log_dir), *live],
        env=env,
    )  # fmt: skip
    ws_client: subprocess.Popen[str] | None = None
    ws_frames: dict[str, int] = {}
    peer = subprocess.Popen(
        [sys.executable, __file__, "--peer", str(peer_port)],
        env=env,
    )
    est: list[tuple[int, int, int]] = []  # (seq, stamp_ns, recv_ns)
    peer_lat: list[tuple[int, int]] = []  # (recv_ns, latency_ns)
    samples: list[tuple[float, float, float, float]] = []  # t, daemon cpu s, rss MB, peer cpu s
    try:
        from navkf.client import Client

        with Client([f"tcp/127.0.0.1:{daemon_port}", f"tcp/127.0.0.1:{peer_port}"]) as nk:
            if not nk.wait_alive("bench", timeout_s=30):
                raise SystemExit("daemon did not come up")
            if args.foxglove == "client":
                ws_client = subprocess.Popen(
                    [sys.executable, __file__, "--ws-client", str(ws_port)],
                    stdout=subprocess.PIPE,
                    text=True,
                    env=env,
                )
                assert ws_client.stdout is not None
                if ws_client.stdout.readline().strip() != "subscribed":
                    raise SystemExit("the Foxglove client did not subscribe")

            def on_estimate(message: Any) -> None:
                sample = message.sample
                est.append((sample.seq, sample.stamp_ns, message.received_ns))

            def on_peer(sample: zenoh.Sample) -> None:
                now = time.time_ns()
                sent = json.loads(sample.payload.to_bytes())["sent_ns"]
                peer_lat.append((now, now - sent))

            nk.subscribe("bench", callback=on_estimate)
            peer_sub = nk.session.declare_subscriber(PEER_KEY, on_peer)
            proc, peer_proc = psutil.Process(daemon.pid), psutil.Process(peer.pid)
            start = time.monotonic()
            print(f"measuring for {args.duration:g} s (+{WARMUP_S:g} s warm-up) ...", flush=True)
            end = start + WARMUP_S + args.duration
            while time.monotonic() < end:
                now = time.monotonic()
                cpu = proc.cpu_times()
                pcpu = peer_proc.cpu_times()
                samples.append(
                    (
                        now - start,
                        cpu.user + cpu.system,
                        proc.memory_info().rss / 1e6,
                        pcpu.user + pcpu.system,
                    )
                )
                time.sleep(1.0)
            window_start_ns = time.time_ns() - round(args.duration * 1e9)
            peer_sub.undeclare()
            if ws_client is not None:  # before the daemon stops: what it read while measured
                ws_client.send_signal(signal.SIGTERM)
                out, _ = ws_client.communicate(timeout=30)
                ws_frames = json.loads(out.strip().splitlines()[-1])
    finally:
        if ws_client is not None and ws_client.poll() is None:
            ws_client.kill()
            ws_client.wait(timeout=10)
        for p in (daemon, peer):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (daemon, peer):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)

    received = read_receive_times(log_dir)
    log_bytes = sum(p.stat().st_size for p in log_dir.glob("*.mcap"))
    if args.keep_log:
        print(f"log kept in {log_dir}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    measured = [(s, st, r) for s, st, r in est if r >= window_start_ns]
    from_receive = [r - received[st] for _, st, r in measured if st in received]
    from_stamp = [r - st for _, st, r in measured]
    seqs = [s for s, _, _ in measured]
    gaps = sum(1 for a, b in itertools.pairwise(seqs) if b != a + 1)
    peer_window = [lat for recv, lat in peer_lat if recv >= window_start_ns]

    steady = [row for row in samples if row[0] >= WARMUP_S]
    span_s = steady[-1][0] - steady[0][0]
    cpu_pct = 100.0 * (steady[-1][1] - steady[0][1]) / span_s
    peer_cpu_pct = 100.0 * (steady[-1][3] - steady[0][3]) / span_s
    t_min = np.array([row[0] for row in steady]) / 60.0
    rss = np.array([row[2] for row in steady])
    slope_mb_per_min = float(np.polyfit(t_min, rss, 1)[0])
    half = len(rss) // 2
    half_slope = float(np.polyfit(t_min[half:], rss[half:], 1)[0]) if half >= 2 else math.nan

    results = {
        "duration_s": args.duration,
        "foxglove": args.foxglove,
        "foxglove_client_frames": ws_frames,
        "estimates": len(measured),
        "seq_gaps": gaps,
        "daemon_receive_to_subscriber": percentiles_ms(from_receive),
        "daemon_stamp_to_subscriber": percentiles_ms(from_stamp),
        "peer_send_to_subscriber": percentiles_ms(peer_window),
        "daemon_cpu_pct_of_one_core": cpu_pct,
        "peer_cpu_pct_of_one_core": peer_cpu_pct,
        "daemon_rss_mb_start": float(rss[0]),
        "daemon_rss_mb_end": float(rss[-1]),
        "daemon_rss_slope_mb_per_min": slope_mb_per_min,
        "daemon_rss_slope_second_half_mb_per_min": half_slope,
        "daemon_rss_series_mb": [round(float(x), 2) for x in rss[::10]],
        "daemon_exit_code": daemon.returncode,
        "log_bytes": log_bytes,
    }
    show(results)
    if args.json_out:
        args.json_out.write_text(json.dumps(results, indent=2))
    return 0


def show(r: dict[str, Any]) -> None:
    peer = r["peer_send_to_subscriber"]

    def row(name: str, d: dict[str, float]) -> str:
        if not d.get("n"):
            return f"{name:34s}  (no data)"
        ratio = ""
        if name != "peer (bare zenoh put)" and peer.get("n"):
            ratio = f"   ×{d['p50_ms'] / peer['p50_ms']:.2f} / ×{d['p99_ms'] / peer['p99_ms']:.2f}"
        return (
            f"{name:34s}  n={d['n']:6d}  p50 {d['p50_ms']:.3f}  p99 {d['p99_ms']:.3f}"
            f"  max {d['max_ms']:.3f} ms{ratio}"
        )

    print()
    if r["foxglove"] != "off":
        frames = r["foxglove_client_frames"]
        got = ", ".join(f"{t} {n}" for t, n in sorted(frames.items())) if frames else "no client"
        print(f"foxglove live view {r['foxglove']}: frames read by the client: {got}")
    print(f"navkf run latency over {r['duration_s']:g} s at 100 Hz ({r['estimates']} estimates, "
          f"{r['seq_gaps']} seq gaps)   ratios vs peer: p50 / p99")  # fmt: skip
    print(row("daemon receive → subscriber", r["daemon_receive_to_subscriber"]))
    print(row("daemon stamp → subscriber", r["daemon_stamp_to_subscriber"]))
    print(row("peer (bare zenoh put)", peer))
    p99 = r["daemon_receive_to_subscriber"].get("p99_ms", math.nan)
    print(f"goal p99 <= 2 ms (receive → subscriber): {'met' if p99 <= 2.0 else 'NOT met'}")
    print(f"daemon CPU {r['daemon_cpu_pct_of_one_core']:.1f} % of one core "
          f"(goal <= 15 %: {'met' if r['daemon_cpu_pct_of_one_core'] <= 15 else 'NOT met'}); "
          f"peer publisher {r['peer_cpu_pct_of_one_core']:.1f} %")  # fmt: skip
    print(f"daemon RSS {r['daemon_rss_mb_start']:.1f} → {r['daemon_rss_mb_end']:.1f} MB, "
          f"slope {r['daemon_rss_slope_mb_per_min']:+.3f} MB/min "
          f"(second half {r['daemon_rss_slope_second_half_mb_per_min']:+.3f} MB/min)")  # fmt: skip
    print(f"daemon exit code {r['daemon_exit_code']}, log {r['log_bytes'] / 1e6:.1f} MB")


if __name__ == "__main__":
    sys.exit(main())
