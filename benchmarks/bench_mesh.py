"""Estimate latency through a Zenoh router: vehicle → router → ground, against a bare publisher.

What runs, in the same run and through the same router process (mutual TLS with
docker/zenohd.json5's access control, as deployed; ``--plain`` for TCP without either):

* vehicle: ``navkf run`` (sim at 100 Hz, MCAP log on, client of the router), and a bare
  zenoh-python publisher (same session settings as navkf's, service identity) putting a
  payload of an estimate's size at 100 Hz on ``navkf/peer/estimate``, each with its send time;
* router: tests/deploy/router_main.py (a zenoh-python session in router mode);
* ground: one subscriber session (viewer identity) recording ``time.time_ns()`` on arrival.

Where: network namespaces joined by veth links (tests/deploy/netns.py) when run as root with
``ip netns``; else, or with ``--loopback``, everything on 127.0.0.1. The report says which.

Latency, on the one system clock (all namespaces share it):

* navkf **receive → ground**: arrival minus the daemon's receive time of the accelerometer
  sample behind the estimate (its MCAP log time, matched by stamp after the run);
* navkf **stamp → ground**: arrival minus the sample's stamp (adds the sim's wake-up lateness);
* peer **send → ground**: arrival minus the bare publisher's send time — the floor.

    .venv/bin/python benchmarks/bench_mesh.py --duration 60
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench_latency import percentiles_ms  # the same figures as the loopback benchmark

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.deploy.netns import (  # noqa: E402
    ROUTER_GROUND_IP,
    ROUTER_VEHICLE_IP,
    Topology,
    netns_unavailable,
)
from tests.deploy.pki import make_pki  # noqa: E402

from navkf.config.zenoh import TlsFiles, ZenohSettings, open_session  # noqa: E402

PEER_KEY = "navkf/peer/estimate"
WARMUP_S = 5.0
PORT = 7447


def _settings(endpoint: str, tls: TlsFiles | None) -> ZenohSettings:
    return ZenohSettings(
        mode="client",
        listen=(),
        connect=(endpoint,),
        explicit=frozenset(("mode", "listen", "connect")),
        tls=tls,
        connect_timeout_s=10.0,
    )


def _tls(args: argparse.Namespace) -> TlsFiles | None:
    return TlsFiles(*map(Path, args.tls)) if args.tls else None


def run_peer(args: argparse.Namespace) -> None:
    session = open_session(_settings(args.connect, _tls(args)))
    import zenoh

    publisher = session.declare_publisher(
        PEER_KEY, encoding=zenoh.Encoding.APPLICATION_JSON, express=True
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    period_ns = round(1e9 / 100.0)
    pad = "x" * max(0, args.payload_size - 40)
    t0 = time.monotonic_ns()
    k = 0
    while not stop.is_set():
        wait = t0 + k * period_ns - time.monotonic_ns()
        if wait > 0:
            time.sleep(wait * 1e-9)
        publisher.put(json.dumps({"k": k, "sent_ns": time.time_ns(), "pad": pad}))
        k += 1
    session.close()


def run_ground(args: argparse.Namespace) -> None:
    """Record ``key arrival_ns payload`` lines on stdout until stdin closes."""
    session = open_session(_settings(args.connect, _tls(args)))
    lock = threading.Lock()
    out = sys.stdout

    def on_sample(sample: Any) -> None:
        now = time.time_ns()
        line = f"{sample.key_expr}\t{now}\t{sample.payload.to_bytes().decode()}\n"
        with lock:
            out.write(line)

    subscriber = session.declare_subscriber("navkf/*/estimate", on_sample)
    print("ready", flush=True)
    sys.stdin.read()
    subscriber.undeclare()
    with lock:
        out.flush()
    session.close()


def receive_times(log_dir: Path) -> dict[int, int]:
    """accel stamp_ns → the daemon's receive wall time (MCAP log time)."""
    from navkf.core.samples import AccelSample
    from navkf.logs import LogReader

    out: dict[int, int] = {}
    for path in sorted(log_dir.glob("*.mcap")):
        with LogReader(path) as reader:
            for log_time, sample in reader.iter_samples():
                if isinstance(sample, AccelSample):
                    out[sample.stamp_ns] = log_time
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="measured seconds")
    parser.add_argument("--loopback", action="store_true", help="no namespaces: 127.0.0.1")
    parser.add_argument("--plain", action="store_true", help="TCP, no TLS and no ACL")
    parser.add_argument("--role", choices=["peer", "ground"], help=argparse.SUPPRESS)
    parser.add_argument("--connect", help=argparse.SUPPRESS)
    parser.add_argument("--tls", nargs=3, help=argparse.SUPPRESS)
    parser.add_argument("--payload-size", type=int, default=300, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "peer":
        run_peer(args)
        return 0
    if args.role == "ground":
        run_ground(args)
        return 0

    why = None if args.loopback else netns_unavailable()
    where = "loopback 127.0.0.1" if args.loopback or why else "network namespaces (veth)"
    scheme = "tcp" if args.plain else "tls"
    tmp = Path(tempfile.mkdtemp(prefix="navkf-bench-mesh-"))
    hosts = (
        ("127.0.0.1",) if where.startswith("loopback") else (ROUTER_VEHICLE_IP, ROUTER_GROUND_IP)
    )
    pki = make_pki(tmp / "pki", router_hosts=hosts)
    topo = Topology(f"b{os.getpid() % 10000}") if not where.startswith("loopback") else None
    if topo is None:
        import socket

        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        vehicle_ep = ground_ep = f"{scheme}/127.0.0.1:{port}"
    else:
        vehicle_ep = f"{scheme}/{ROUTER_VEHICLE_IP}:{PORT}"
        ground_ep = f"{scheme}/{ROUTER_GROUND_IP}:{PORT}"

    def on(role: str) -> list[str]:
        return list(topo.prefix(role)) if topo is not None else []

    def tls_args(files: TlsFiles) -> list[str]:
        if args.plain:
            return []
        return ["--tls", str(files.root_ca), str(files.cert), str(files.key)]

    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("NOTIFY_SOCKET", None)
    procs: list[subprocess.Popen[Any]] = []
    log_dir = tmp / "logs"
    config = tmp / "vehicle.toml"
    tls_toml = (
        ""
        if args.plain
        else f'tls = {{ root_ca = "{pki.service.root_ca}", cert = "{pki.service.cert}", '
        f'key = "{pki.service.key}" }}'
    )
    config.write_text(
        f'[vehicle]\nname = "bench"\n[zenoh]\nmode = "client"\nlisten = []\n'
        f'connect = ["{vehicle_ep}"]\nconnect_timeout_s = 10.0\n{tls_toml}\n'
        f'[log]\ndir = "{log_dir}"\n',
        encoding="utf-8",
    )
    lines: list[str] = []
    try:
        if topo is not None:
            topo.create()
        listen = [vehicle_ep] if vehicle_ep == ground_ep else [vehicle_ep, ground_ep]
        router_cmd = [*on("router"), sys.executable, "-m", "tests.deploy.router_main"]
        for endpoint in listen:
            router_cmd += ["--listen", endpoint]
        router_cmd += tls_args(pki.router)
        router = subprocess.Popen(router_cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  env=env, cwd=REPO, text=True)  # fmt: skip
        procs.append(router)
        assert router.stdout is not None and router.stdout.readline().startswith("ready")
        me = [sys.executable, str(Path(__file__).resolve())]
        ground = subprocess.Popen(
            [*on("ground"), *me, "--role", "ground", "--connect", ground_ep, *tls_args(pki.viewer)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, text=True,
        )  # fmt: skip
        procs.append(ground)
        assert ground.stdout is not None and ground.stdout.readline().startswith("ready")
        reader = threading.Thread(target=lambda: lines.extend(ground.stdout or []), daemon=True)
        reader.start()
        total_s = WARMUP_S + args.duration
        daemon = subprocess.Popen(
            [*on("vehicle"), sys.executable, "-m", "navkf", "run", "--config", str(config),
             "-q", "--duration", f"{total_s + 1:g}"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        procs.append(daemon)
        peer = subprocess.Popen(
            [*on("vehicle"), *me, "--role", "peer", "--connect", vehicle_ep,
             *tls_args(pki.service)],
            env=env,
        )  # fmt: skip
        procs.append(peer)
        started_ns = time.time_ns()
        rc = daemon.wait(timeout=total_s + 60)
        peer.send_signal(signal.SIGTERM)
        peer.wait(timeout=10)
        assert ground.stdin is not None
        ground.stdin.close()
        ground.wait(timeout=20)
        reader.join(10)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
        if topo is not None:
            topo.close()
    if rc != 0:
        print(f"navkf run exited {rc}: {daemon.stderr.read() if daemon.stderr else ''}")
        return 1

    warm_ns = started_ns + round(WARMUP_S * 1e9)
    received = receive_times(log_dir)
    nav_recv: list[int] = []
    nav_stamp: list[int] = []
    peer_lat: list[int] = []
    seqs: list[int] = []
    peer_ks: list[int] = []
    for line in lines:
        key, arrival, payload = line.rstrip("\n").split("\t", 2)
        t = int(arrival)
        if t < warm_ns:
            continue
        obj = json.loads(payload)
        if key == PEER_KEY:
            peer_lat.append(t - obj["sent_ns"])
            peer_ks.append(obj["k"])
            continue
        stamp_ns = obj["stamp"]["sec"] * 1_000_000_000 + obj["stamp"]["nsec"]
        seqs.append(obj["seq"])
        nav_stamp.append(t - stamp_ns)
        if stamp_ns in received:
            nav_recv.append(t - received[stamp_ns])
    gaps = sum(1 for a, b in itertools.pairwise(seqs) if b != a + 1)
    peer_gaps = sum(1 for a, b in itertools.pairwise(peer_ks) if b != a + 1)
    report = {
        "where": where + ("" if not why or args.loopback else f" ({why})"),
        "link": "TCP, no ACL" if args.plain else "mutual TLS + access control (zenohd.json5)",
        "duration_s": args.duration,
        "navkf_receive_to_ground": percentiles_ms(nav_recv),
        "navkf_stamp_to_ground": percentiles_ms(nav_stamp),
        "peer_send_to_ground": percentiles_ms(peer_lat),
        "navkf_seq_gaps": gaps,
        "peer_gaps": peer_gaps,
    }
    a, b = report["navkf_receive_to_ground"], report["peer_send_to_ground"]
    if a.get("n") and b.get("n"):
        report["ratio_p50"] = a["p50_ms"] / b["p50_ms"]
        report["ratio_p99"] = a["p99_ms"] / b["p99_ms"]
    print(f"where: {report['where']}; link: {report['link']}; {args.duration:g} s measured")
    for name in ("navkf_receive_to_ground", "navkf_stamp_to_ground", "peer_send_to_ground"):
        r = report[name]
        if r.get("n"):
            print(f"  {name:26s} n={r['n']:6d}  p50 {r['p50_ms']:.3f} ms  "
                  f"p99 {r['p99_ms']:.3f} ms  max {r['max_ms']:.1f} ms")  # fmt: skip
    if "ratio_p50" in report:
        print(f"  ratio navkf/peer: p50 ×{report['ratio_p50']:.2f}, p99 ×{report['ratio_p99']:.2f}")
    print(f"  seq gaps: navkf {gaps}, peer {peer_gaps}")
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
