"""The cost of ``[ros2]``: latency of ``~/odometry`` against the native estimate key, and CPU.

Everything on this machine, Zenoh over TCP loopback, no multicast, the built-in
simulator at 100 Hz, the daemon logging to MCAP in a temporary folder.

**Latency** (one daemon run with ``--ros2``): two subscriber processes, as a
navkf client and a ROS 2 node would be — one on ``navkf/bench/estimate``
(navkf's JSON), one on ``0/bench/navkf/odometry/*/*`` (rmw_zenoh's key, CDR
decoded with rosbags) — record ``time.time_ns()`` on arrival. Each odometry
message is matched to its estimate by stamp; latency is measured two ways on
the one system clock, as in ``bench_latency.py``: *receive → subscriber* (from
the log time at which the daemon received the accelerometer sample of that
stamp) and *stamp → subscriber*. The figures are the odometry's percentiles over
the native key's, and the count of gaps in the odometry's attachment sequence
numbers over the run.

**The floor** (``--pair-duration``): a bare zenoh-python publisher putting two
express messages back to back at 100 Hz (330 and 716 bytes: the two payloads'
sizes), each to its own subscriber process: the second put's latency over the
first's is what any second publication per step costs on this machine.

**CPU** (``--rounds`` pairs of runs, alternating): the daemon without and with
``--ros2``, each for ``--cpu-duration`` seconds after a warm-up, with this process
subscribed to both keys in both runs; CPU time (user + system, psutil) of the
daemon over the measured window as % of one core. The cost of ``[ros2]`` is the
difference of the pair means (and its range over the pairs).

    .venv/bin/python benchmarks/bench_ros2.py --duration 60 --pair-duration 30 --rounds 3 \
        --cpu-duration 30
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil
import zenoh
from rosbags.typesys import Stores, get_typestore

from bench_latency import free_port, percentiles_ms, read_receive_times, zenoh_config

VEHICLE = "bench"
WARMUP_S = 5.0
ODOMETRY_KEY = f"0/{VEHICLE}/navkf/odometry/*/*"
ESTIMATE_KEY = f"navkf/{VEHICLE}/estimate"
TS = get_typestore(Stores.ROS2_KILTED)


def start_daemon(port: int, log_dir: Path, ros2: bool) -> subprocess.Popen[bytes]:
    env = {k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"}
    return subprocess.Popen(
        [sys.executable, "-m", "navkf", "run", "--quiet", "--vehicle", VEHICLE,
         "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", str(log_dir),
         *(["--ros2"] if ros2 else [])],
        env=env,
    )  # fmt: skip


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


class Listener:
    """Both keys on one session; arrival times recorded in the callbacks."""

    def __init__(self, port: int) -> None:
        self.session = zenoh.open(zenoh_config([], [f"tcp/127.0.0.1:{port}"]))
        self.native: list[tuple[int, int]] = []  # (stamp_ns, recv_ns)
        self.odometry: list[tuple[int, int, int]] = []  # (stamp_ns, recv_ns, sequence number)
        self.subs = [
            self.session.declare_subscriber(ESTIMATE_KEY, self._on_native),
            self.session.declare_subscriber(ODOMETRY_KEY, self._on_odometry),
        ]

    def _on_native(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        stamp = json.loads(sample.payload.to_bytes())["stamp"]
        self.native.append((stamp["sec"] * 1_000_000_000 + stamp["nsec"], now))

    def _on_odometry(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        msg = TS.deserialize_cdr(sample.payload.to_bytes(), "nav_msgs/msg/Odometry")
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        att = sample.attachment
        seq = struct.unpack("<q", att.to_bytes()[:8])[0] if att is not None else -1
        self.odometry.append((stamp, now, seq))

    def wait_first(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.native:
                return True
            time.sleep(0.1)
        return False

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()  # type: ignore[no-untyped-call]


def child_subscribe(port: int, key: str, duration_s: float) -> None:
    """Subprocess: subscribe to ``key`` for ``duration_s``, print ``[[stamp_ns, recv_ns, seq]]``."""
    session = zenoh.open(zenoh_config([], [f"tcp/127.0.0.1:{port}"]))
    got: list[tuple[bytes, bytes | None, int]] = []

    def on_sample(sample: zenoh.Sample) -> None:
        now = time.time_ns()  # first: decoding is not the daemon's latency
        att = sample.attachment
        got.append((sample.payload.to_bytes(), None if att is None else att.to_bytes(), now))

    sub = session.declare_subscriber(key, on_sample)
    time.sleep(duration_s)
    sub.undeclare()
    session.close()  # type: ignore[no-untyped-call]
    rows = []
    for payload, att, now in got:
        if key == ESTIMATE_KEY:
            stamp = json.loads(payload)["stamp"]
            rows.append((stamp["sec"] * 1_000_000_000 + stamp["nsec"], now, -1))
        elif key == ODOMETRY_KEY:
            msg = TS.deserialize_cdr(payload, "nav_msgs/msg/Odometry")
            stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            rows.append((stamp_ns, now, struct.unpack("<q", att[:8])[0] if att else -1))
        else:  # the bare pair: the send time is the first 8 bytes
            rows.append((struct.unpack("<q", payload[:8])[0], now, -1))
    print(json.dumps(rows))


def spawn_subscribers(port: int, keys: tuple[str, ...], duration_s: float) -> list[Any]:
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, "--child", str(port), key, str(duration_s)],
            stdout=subprocess.PIPE,
            text=True,
        )
        for key in keys
    ]
    outs = []
    for proc in procs:
        out, _ = proc.communicate(timeout=duration_s + 60)
        outs.append(json.loads(out))
    return outs


def latency_run(duration_s: float) -> dict[str, Any]:
    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="navkf-bench-ros2-"))
    daemon = start_daemon(port, tmp / "logs", ros2=True)
    try:
        listener = Listener(port)  # only to see the daemon up
        ok = listener.wait_first(30)
        listener.close()
        if not ok:
            raise SystemExit("daemon did not come up")
        print(f"latency: measuring for {duration_s:g} s (+{WARMUP_S:g} s warm-up) ...", flush=True)
        native_rows, odometry_rows = spawn_subscribers(
            port, (ESTIMATE_KEY, ODOMETRY_KEY), WARMUP_S + duration_s
        )
    finally:
        stop(daemon)
    received = read_receive_times(tmp / "logs")
    shutil.rmtree(tmp, ignore_errors=True)
    skip = round(WARMUP_S * 100)
    native = {st: r for st, r, _ in native_rows[skip:]}
    odometry = [(st, r, s) for st, r, s in odometry_rows[skip:]]
    both = [st for st, _, _ in odometry if st in native and st in received]
    odo_recv = {st: r for st, r, _ in odometry}
    seqs = [s for _, _, s in odometry]
    out = {
        "duration_s": duration_s,
        "estimates": len(native),
        "odometry": len(odometry),
        "matched": len(both),
        "odometry_seq_gaps": sum(1 for a, b in itertools.pairwise(seqs) if b != a + 1),
        "native_receive_to_subscriber": percentiles_ms([native[s] - received[s] for s in both]),
        "odometry_receive_to_subscriber": percentiles_ms([odo_recv[s] - received[s] for s in both]),
        "native_stamp_to_subscriber": percentiles_ms([native[s] - s for s in both]),
        "odometry_stamp_to_subscriber": percentiles_ms([odo_recv[s] - s for s in both]),
        "odometry_after_native": percentiles_ms([odo_recv[s] - native[s] for s in both]),
    }
    for way in ("receive", "stamp"):
        n, o = out[f"native_{way}_to_subscriber"], out[f"odometry_{way}_to_subscriber"]
        out[f"ratio_{way}_p50"] = o["p50_ms"] / n["p50_ms"]
        out[f"ratio_{way}_p99"] = o["p99_ms"] / n["p99_ms"]
    return out


def run_pair_publisher(port: int, duration_s: float) -> None:
    """Subprocess: two express puts back to back at 100 Hz, each carrying its send time."""
    session = zenoh.open(zenoh_config([f"tcp/127.0.0.1:{port}"], []))
    first = session.declare_publisher("bench/pair/first", express=True)
    second = session.declare_publisher("bench/pair/second", express=True)
    pad = bytes(716)
    deadline = next_t = time.monotonic()
    deadline += duration_s
    while next_t < deadline:
        next_t += 0.01
        time.sleep(max(0.0, next_t - time.monotonic()))
        sent = struct.pack("<q", time.time_ns())
        first.put(sent + pad[: 330 - 8])
        second.put(sent + pad[: 716 - 8])
    session.close()  # type: ignore[no-untyped-call]


def pair_run(duration_s: float) -> dict[str, Any]:
    port = free_port()
    total = WARMUP_S + duration_s
    publisher = subprocess.Popen([sys.executable, __file__, "--pair", str(port), str(total + 3)])
    try:
        time.sleep(1.5)
        print(f"floor: two back-to-back puts for {duration_s:g} s ...", flush=True)
        first_rows, second_rows = spawn_subscribers(
            port, ("bench/pair/first", "bench/pair/second"), total
        )
    finally:
        publisher.wait(timeout=total + 30)
    skip = round(WARMUP_S * 100)
    first = {sent: r for sent, r, _ in first_rows[skip:]}
    second = {sent: r for sent, r, _ in second_rows[skip:]}
    both = [t for t in first if t in second]
    a, b = (
        percentiles_ms([first[t] - t for t in both]),
        percentiles_ms([second[t] - t for t in both]),
    )
    return {
        "first_send_to_subscriber": a,
        "second_send_to_subscriber": b,
        "ratio_p50": b["p50_ms"] / a["p50_ms"],
        "ratio_p99": b["p99_ms"] / a["p99_ms"],
    }


def cpu_run(ros2: bool, duration_s: float) -> float:
    """% of one core the daemon used over ``duration_s`` after the warm-up."""
    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="navkf-bench-ros2-"))
    daemon = start_daemon(port, tmp / "logs", ros2=ros2)
    listener = Listener(port)
    try:
        if not listener.wait_first(30):
            raise SystemExit("daemon did not come up")
        proc = psutil.Process(daemon.pid)
        time.sleep(WARMUP_S)
        t0, c0 = time.monotonic(), proc.cpu_times()
        time.sleep(duration_s)
        t1, c1 = time.monotonic(), proc.cpu_times()
        if ros2 and not listener.odometry:
            raise SystemExit("no odometry received with --ros2")
    finally:
        stop(daemon)
        listener.close()
        shutil.rmtree(tmp, ignore_errors=True)
    return 100.0 * ((c1.user + c1.system) - (c0.user + c0.system)) / (t1 - t0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="latency run, seconds")
    parser.add_argument("--rounds", type=int, default=3, help="CPU: pairs of runs (off, on)")
    parser.add_argument("--cpu-duration", type=float, default=30.0, help="CPU: seconds per run")
    parser.add_argument(
        "--pair-duration", type=float, default=30.0, help="the bare-Zenoh floor, seconds"
    )
    parser.add_argument("--json-out", type=Path, help="also write the results as JSON")
    parser.add_argument("--child", nargs=3, help=argparse.SUPPRESS)  # internal: a subscriber
    parser.add_argument("--pair", nargs=2, help=argparse.SUPPRESS)  # internal: the publisher
    args = parser.parse_args()
    if args.child:
        child_subscribe(int(args.child[0]), args.child[1], float(args.child[2]))
        return 0
    if args.pair:
        run_pair_publisher(int(args.pair[0]), float(args.pair[1]))
        return 0

    results: dict[str, Any] = {"latency": latency_run(args.duration)}
    results["floor"] = pair_run(args.pair_duration)
    off, on = [], []
    for round_ in range(args.rounds):
        for ros2 in (False, True):
            print(f"cpu: round {round_ + 1}/{args.rounds}, ros2 {'on' if ros2 else 'off'} ...",
                  flush=True)  # fmt: skip
            (on if ros2 else off).append(cpu_run(ros2, args.cpu_duration))
    diffs = [b - a for a, b in zip(off, on, strict=True)]
    results["cpu"] = {
        "duration_s_per_run": args.cpu_duration,
        "off_pct_of_one_core": off,
        "on_pct_of_one_core": on,
        "ros2_cost_pct_of_one_core_mean": sum(diffs) / len(diffs),
        "ros2_cost_pct_min": min(diffs),
        "ros2_cost_pct_max": max(diffs),
    }
    show(results)
    if args.json_out:
        args.json_out.write_text(json.dumps(results, indent=2))
    return 0


def show(r: dict[str, Any]) -> None:
    lat, cpu = r["latency"], r["cpu"]
    print(
        f"latency over {lat['duration_s']:g} s: {lat['odometry']} odometry, {lat['estimates']} "
        f"estimates, {lat['matched']} matched, {lat['odometry_seq_gaps']} sequence gaps"
    )
    for way in ("receive", "stamp"):
        n, o = lat[f"native_{way}_to_subscriber"], lat[f"odometry_{way}_to_subscriber"]
        print(
            f"  {way} → subscriber: native p50 {n['p50_ms']:.3f} p99 {n['p99_ms']:.3f} ms; "
            f"odometry p50 {o['p50_ms']:.3f} p99 {o['p99_ms']:.3f} ms; ratio p50 "
            f"{lat[f'ratio_{way}_p50']:.3f} p99 {lat[f'ratio_{way}_p99']:.3f}"
        )
    gap = lat["odometry_after_native"]
    print(
        f"  odometry after the native estimate: p50 {gap['p50_ms']:.3f} p99 {gap['p99_ms']:.3f} ms"
    )
    floor = r["floor"]
    a, b = floor["first_send_to_subscriber"], floor["second_send_to_subscriber"]
    print(
        f"floor (bare zenoh, two back-to-back puts): first p50 {a['p50_ms']:.3f} p99 "
        f"{a['p99_ms']:.3f} ms; second p50 {b['p50_ms']:.3f} p99 {b['p99_ms']:.3f} ms; ratio p50 "
        f"{floor['ratio_p50']:.3f} p99 {floor['ratio_p99']:.3f}"
    )
    offs = ", ".join(f"{x:.2f}" for x in cpu["off_pct_of_one_core"])
    ons = ", ".join(f"{x:.2f}" for x in cpu["on_pct_of_one_core"])
    print(f"cpu (% of one core, {cpu['duration_s_per_run']:g} s runs): off {offs}; on {ons}")
    print(
        f"  [ros2] costs {cpu['ros2_cost_pct_of_one_core_mean']:.2f} % of one core "
        f"(pairs {cpu['ros2_cost_pct_min']:.2f} .. {cpu['ros2_cost_pct_max']:.2f})"
    )


if __name__ == "__main__":
    sys.exit(main())
