"""The ground station's observer, run on the ground "host": ``python -m tests.deploy.ground_main``.

navkf.client subscribed to every vehicle's estimates and status through the
router; one JSON line per message on stdout (arrival wall time, key, seq or
status), flushed at once, until stdin closes. Prints ``vehicles [...]`` first
(what the client lists from liveliness once the first estimate came).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

from navkf.client import Client, Message
from navkf.config.zenoh import TlsFiles
from navkf.core.samples import Estimate


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--tls", nargs=3, type=Path, metavar=("CA", "CERT", "KEY"))
    args = parser.parse_args()
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    lock = threading.Lock()

    def emit(record: dict[str, object]) -> None:
        with lock:
            sys.stdout.write(json.dumps(record) + "\n")
            sys.stdout.flush()

    def on_message(message: Message) -> None:
        sample = message.sample
        record: dict[str, object] = {"t_ns": message.received_ns, "key": message.key}
        if isinstance(sample, Estimate):
            record["seq"] = sample.seq
        else:
            record["status"] = sample.status
            record["counters"] = sample.counters
            record["events"] = sample.events
        emit(record)

    tls = TlsFiles(*args.tls) if args.tls else None
    with Client(args.connect, tls=tls, mode="client", connect_timeout_s=10) as nk:
        first = threading.Event()
        nk.subscribe(key="navkf/*/estimate", callback=lambda m: (first.set(), on_message(m)))
        nk.subscribe(key="navkf/*/status", callback=on_message)
        first.wait(20)
        emit({"vehicles": nk.vehicles(), "t_ns": time.time_ns()})
        stop.wait()


if __name__ == "__main__":
    main()
