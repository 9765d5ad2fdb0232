"""Frames per second the daemon sustains on vcan0 inside User-Mode Linux, and what limits it.

Boots the User-Mode Linux CAN kernel of the tests (:mod:`tests.uml`: one
virtual CPU, every system call traced by the host) and, inside it, for each
offered rate R: ``navkf run`` on ``vcan0`` (navkf.dbc, ``stamp_signal =
"TIMESTAMP"``, MCAP log on, no subscriber) while can-utils' ``canplayer``
plays a candump file of ``NAVKF_ACCEL`` frames spaced ``1/R`` (valid
counters, checksums and stamps) for ``--seconds``. From the daemon's last
status in its log: frames received and decoded; lost = sent − received (the
kernel drops what the socket's receive buffer cannot hold). Also measured
inside the kernel: the cost of one ``time.time_ns()`` (a traced system call
there) and, on the same frames, what python-can's own ``recv`` loop alone (no
navkf) loses. (CPU times inside UML are tick-sampled and not reported.)

Sustained rate: the highest R with < 0.5 % lost. Run from the repository:

    .venv/bin/python benchmarks/bench_socketcan_uml.py [--rates 500,1000,2000,4000] [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

LOSS_LIMIT = 0.005


def _frames_log(path: Path, rate_hz: float, seconds: float) -> int:
    import can

    from navkf.core.samples import AccelSample
    from navkf.drivers.can.codec import make_codec
    from navkf.drivers.can.options import CanOptions

    codec = make_codec(CanOptions(), "bench")
    n = round(rate_hz * seconds)
    period_ns = round(1e9 / rate_hz)
    writer = can.CanutilsLogWriter(path, channel="vcan0")
    for k in range(n):
        stamp_ns = 1_000_000_000 + k * period_ns
        (frame,) = codec.encode(AccelSample(stamp_ns, 0.01 * (k % 50), "bench"))
        frame.timestamp = stamp_ns / 1e9
        writer.on_message_received(frame)
    writer.stop()
    return n


def _one_rate(tmp: Path, rate_hz: float, seconds: float) -> dict[str, float]:
    from tests.conftest import free_port

    from navkf.core.samples import Status
    from navkf.core.topics import STATUS_TOPIC
    from navkf.logs import LogReader

    log = tmp / f"frames-{rate_hz:g}.log"
    sent = _frames_log(log, rate_hz, seconds)
    logs = tmp / f"logs-{rate_hz:g}"
    config = tmp / f"bench-{rate_hz:g}.toml"
    config.write_text(
        '[vehicle]\nname = "bench"\n[sources.can]\ndriver = "can"\n'
        'interface = "socketcan"\nchannel = "vcan0"\nstamp_signal = "TIMESTAMP"\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n[log]\ndir = "{logs}"\n'
    )
    daemon = subprocess.Popen(
        [sys.executable, "-m", "navkf", "run", "--config", str(config), "-q"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not list(logs.glob("*.mcap")) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)  # the bus is open once the log exists and the loop runs
        subprocess.run(["canplayer", "-I", str(log), "vcan0=vcan0"], check=True, timeout=600)
        time.sleep(2.0)  # the daemon drains its socket
        daemon.send_signal(signal.SIGTERM)
        daemon.communicate(timeout=60)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait(timeout=10)
    (mcap,) = logs.glob("*.mcap")
    with LogReader(mcap) as reader:
        statuses = [s for _, s in reader.iter_samples([STATUS_TOPIC]) if isinstance(s, Status)]
    can_stats = statuses[-1].sources["can"]
    received = int(can_stats.get("received", 0))
    return {
        "rate_hz": rate_hz,
        "sent": sent,
        "received": received,
        "decoded": int(can_stats.get("decoded", 0)),
        "lost_fraction": (sent - received) / sent,
    }


def _bare_recv(tmp: Path, rate_hz: float, seconds: float) -> dict[str, float]:
    """python-can's socketcan ``recv`` alone (no navkf) on the same frames: lost fraction."""
    import can

    log = tmp / f"bare-{rate_hz:g}.log"
    n = _frames_log(log, rate_hz, seconds)
    with can.Bus(interface="socketcan", channel="vcan0") as bus:
        player = subprocess.Popen(["canplayer", "-I", str(log), "vcan0=vcan0"])
        got = 0
        while got < n:
            if bus.recv(0.5) is not None:
                got += 1
            elif player.poll() is not None:
                break  # the player is done and nothing more came
        player.wait(timeout=60)
    return {"sent": n, "received": got, "lost_fraction": (n - got) / n}


def inner(rates: list[float], seconds: float, out: Path) -> None:
    t0 = time.perf_counter()
    for _ in range(2000):
        time.time_ns()
    time_ns_us = (time.perf_counter() - t0) / 2000 * 1e6
    results: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory(prefix="navkf-bench-") as tmp:
        for rate in rates:
            results.append(_one_rate(Path(tmp), rate, seconds))
            results[-1]["bare_lost_fraction"] = _bare_recv(Path(tmp), rate, seconds)[
                "lost_fraction"
            ]
            print(json.dumps(results[-1]), flush=True)
    out.write_text(json.dumps({"time_ns_us": time_ns_us, "runs": results}))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="500,1000,2000,4000")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--inner", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    rates = [float(r) for r in args.rates.split(",")]
    if args.inner is not None:
        inner(rates, args.seconds, args.inner)
        return 0
    from tests.uml import run_in_uml, uml_problem

    problem = uml_problem()
    if problem is not None:
        print(f"bench_socketcan_uml: cannot boot User-Mode Linux: {problem}")
        return 2
    with tempfile.TemporaryDirectory(prefix="navkf-bench-") as tmp:
        result_path = Path(tmp) / "result.json"
        argv = [sys.executable, str(Path(__file__).resolve()), "--rates", args.rates]
        argv += ["--seconds", str(args.seconds), "--inner", str(result_path)]
        env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": tmp}
        budget = 60 + len(rates) * (args.seconds * 3 + 40)
        run = run_in_uml(argv, cwd=REPO, env=env, timeout_s=budget)
        if run.rc != 0 or not result_path.exists():
            print(run.describe())
            return 1
        result = json.loads(result_path.read_text())
    print(f"inside User-Mode Linux: time.time_ns() = {result['time_ns_us']:.1f} µs")
    print(
        f"{'offered fps':>12} {'daemon received':>16} {'lost %':>7} {'python-can alone lost %':>24}"
    )
    sustained = 0.0
    for r in result["runs"]:
        print(
            f"{r['rate_hz']:12.0f} {r['received']:16d} {100 * r['lost_fraction']:7.2f} "
            f"{100 * r['bare_lost_fraction']:24.2f}"
        )
        if r["lost_fraction"] < LOSS_LIMIT:
            sustained = max(sustained, r["rate_hz"])
    print(f"sustained (< {100 * LOSS_LIMIT:g} % lost): {sustained:.0f} frames/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
