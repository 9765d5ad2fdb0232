"""A Zenoh router in its own process: ``python -m tests.deploy.router_main``.

With ``--tls CA CERT KEY`` it is ``docker/zenohd.json5`` itself (mutual TLS,
access control), its certificate paths pointed at those files and its listen
endpoints replaced; without, a plain TCP router (no multicast either way).
Prints ``ready <zid>`` once the session is open, then runs until SIGTERM/SIGINT
or until its stdin closes (a test that dies takes its router with it).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from types import FrameType

import zenoh

REPO = Path(__file__).resolve().parents[2]
ROUTER_CONFIG = REPO / "docker" / "zenohd.json5"


def router_config(listen: list[str], tls: tuple[Path, Path, Path] | None) -> zenoh.Config:
    if tls is None:
        config = zenoh.Config.from_json5(
            json.dumps({"mode": "router", "scouting": {"multicast": {"enabled": False}}})
        )
    else:
        config = zenoh.Config.from_file(str(ROUTER_CONFIG))
        ca, cert, key = tls
        files = {
            "root_ca_certificate": ca,
            "listen_certificate": cert,
            "listen_private_key": key,
            "connect_certificate": cert,
            "connect_private_key": key,
        }
        for name, path in files.items():
            config.insert_json5(f"transport/link/tls/{name}", json.dumps(str(path)))
    config.insert_json5("listen/endpoints", json.dumps(listen))
    return config


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--listen", action="append", required=True)
    parser.add_argument("--tls", nargs=3, type=Path, metavar=("CA", "CERT", "KEY"))
    args = parser.parse_args()
    zenoh.init_log_from_env_or("error")
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    session = zenoh.open(router_config(args.listen, args.tls))
    print(f"ready {session.info.zid()}", flush=True)
    stop.wait()
    session.close()  # type: ignore[no-untyped-call]


if __name__ == "__main__":
    main()
