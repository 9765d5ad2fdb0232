"""Does the Foxglove live view slow the estimator? `bench_latency.py` with and without it.

Runs ``benchmarks/bench_latency.py`` (the daemon at 100 Hz, Zenoh over TCP
loopback, the bare-put peer in the same run) in alternating rounds: the live
view off, then on with a WebSocket client subscribed to every channel and
reading every frame (``--foxglove client``; ``--modes`` adds ``idle``: on,
nobody connected). Alternating spreads this shared machine's drift over both
arms. Reported per mode: the median over rounds of each round's p50 / p99 of
the latency measures, the daemon's CPU, and the ratio to the ``off`` arm; and,
since the machine's load moves every p99 together, each round's daemon
latency over the bare-put peer's of the same round.

    .venv/bin/python benchmarks/bench_foxglove.py --rounds 3 --duration 60
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
MEASURES = (
    ("daemon_receive_to_subscriber", "receive → subscriber"),
    ("daemon_stamp_to_subscriber", "stamp → subscriber"),
    ("peer_send_to_subscriber", "peer (bare zenoh put)"),
)


def one_round(mode: str, duration_s: float, out: Path) -> dict[str, Any]:
    subprocess.run(
        [sys.executable, str(HERE / "bench_latency.py"), "--duration", f"{duration_s:g}",
         "--foxglove", mode, "--json-out", str(out)],
        check=True, stdout=subprocess.DEVNULL, timeout=duration_s + 180,
    )  # fmt: skip
    result: dict[str, Any] = json.loads(out.read_text())
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3, help="rounds per mode")
    parser.add_argument("--duration", type=float, default=60.0, help="measured seconds per round")
    parser.add_argument("--modes", default="off,client", help="comma-separated: off, idle, client")
    parser.add_argument("--json-out", type=Path, help="also write every round's results as JSON")
    args = parser.parse_args()
    modes = args.modes.split(",")
    if "off" not in modes or not set(modes) <= {"off", "idle", "client"}:
        parser.error("--modes: off plus any of idle, client")
    runs: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory(prefix="navkf-bench-fox-") as tmp:
        for k in range(args.rounds):
            for mode in modes:
                print(f"round {k + 1}/{args.rounds}: foxglove {mode} ...", flush=True)
                result = one_round(mode, args.duration, Path(tmp) / f"{mode}-{k}.json")
                runs[mode].append(result)
                rx = result["daemon_receive_to_subscriber"]
                frames = sum(result["foxglove_client_frames"].values())
                print(f"  receive → subscriber p50 {rx['p50_ms']:.3f} p99 {rx['p99_ms']:.3f} ms, "
                      f"{result['seq_gaps']} gaps, client frames {frames}", flush=True)  # fmt: skip
    if args.json_out:
        args.json_out.write_text(json.dumps(runs, indent=2))
    show(runs, args.duration)
    return 0


def _median(rounds: list[dict[str, Any]], measure: str, stat: str) -> float:
    return statistics.median(r[measure][stat] for r in rounds)


def show(runs: dict[str, list[dict[str, Any]]], duration_s: float) -> None:
    base = runs["off"]
    n = len(base)
    print(f"\nmedian over {n} rounds of {duration_s:g} s at 100 Hz; ratio to 'off' in brackets")
    for measure, name in MEASURES:
        for mode, rounds in runs.items():
            p50, p99 = (_median(rounds, measure, s) for s in ("p50_ms", "p99_ms"))
            b50, b99 = (_median(base, measure, s) for s in ("p50_ms", "p99_ms"))
            print(f"{name:24s} {mode:6s}  p50 {p50:.3f} ms (×{p50 / b50:.2f})  "
                  f"p99 {p99:.3f} ms (×{p99 / b99:.2f})   per round p99: "
                  + " ".join(f"{r[measure]['p99_ms']:.3f}" for r in rounds))  # fmt: skip
    # this shared machine's load moves every p99 together: the daemon's over the peer's of the
    # same round cancels most of it
    print("\nreceive → subscriber over the same round's peer (median over rounds, per round):")
    for mode, rounds in runs.items():
        for stat in ("p50_ms", "p99_ms"):
            ratios = [
                r["daemon_receive_to_subscriber"][stat] / r["peer_send_to_subscriber"][stat]
                for r in rounds
            ]
            print(f"  {mode:6s} {stat[:3]}  ×{statistics.median(ratios):.2f}   "
                  + " ".join(f"{x:.2f}" for x in ratios))  # fmt: skip
    for mode, rounds in runs.items():
        cpu = statistics.median(r["daemon_cpu_pct_of_one_core"] for r in rounds)
        gaps = sum(r["seq_gaps"] for r in rounds)
        frames = [sum(r["foxglove_client_frames"].values()) for r in rounds]
        per_s = statistics.median(frames) / (duration_s + 5.0)  # the client reads the warm-up too
        codes = sorted({r["daemon_exit_code"] for r in rounds})
        print(f"{mode:6s}  daemon CPU {cpu:.1f} % of one core, {gaps} seq gaps, "
              f"client read {per_s:.0f} frames/s, daemon exit codes {codes}")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
