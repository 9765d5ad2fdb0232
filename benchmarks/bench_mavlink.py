"""MAVLink packets decoded and mapped per second, against pymavlink's bare parse loop.

The bytes: a realistic autopilot link of ``--seconds`` (HIGHRES_IMU 100 Hz,
ATTITUDE_QUATERNION 50 Hz, GPS_RAW_INT 5 Hz, SYS_STATUS and HEARTBEAT 1 Hz),
one packet per UDP datagram as ArduPilot/PX4 send them, MAVLink 2.

Ours: what the driver's reader thread runs per datagram once it is read from the
socket (``MavlinkDriver._consume``): framing with resynchronisation, pymavlink's
generated decode, counters, the timeline and the mapping to
``AccelSample``/``PositionFix`` (attitude rotation included); once unsigned and
once with MAVLink 2 signing checked (SHA-256 per packet). Peer: pymavlink's own
loop on the same datagrams, ``MAVLink.parse_buffer`` (``parse_char`` until no
more message), decoding only. Repetitions interleaved, medians reported, one core.

Run: ``.venv/bin/python benchmarks/bench_mavlink.py [--seconds 60] [--repeats 7]``.
Not a test: nothing is asserted; the goal (>= 20 000 messages/s decoded and
mapped) and the ratio to the peer are printed.
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from navkf.drivers.mavlink import dialect
from navkf.drivers.mavlink.driver import MavlinkDriver
from navkf.drivers.mavlink.signing import SignatureCheck, load_key, signing_timestamp

GOAL_MSG_PER_S = 20_000
G = 9.80665
KEY = bytes(range(32))


def link_bytes(seconds: float, key: bytes | None = None) -> list[tuple[bytes, int]]:
    """The datagrams of ``seconds`` of a typical autopilot stream, with arrival offsets (ns)."""
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = signing_timestamp(time.time_ns())
    out: list[tuple[bytes, int]] = []
    boot_us = 120_000_000
    for k in range(round(seconds * 100)):
        t_us = boot_us + k * 10_000
        t_ms = t_us // 1000
        tilt = 0.1 * math.sin(k / 100)
        msgs: list[Any] = [
            dialect.MAVLink_highres_imu_message(
                t_us,
                0.01,
                G * math.sin(tilt),
                -G * math.cos(tilt) - 0.2 * math.sin(k / 50),
                0,
                0,
                0,
                0,
                0,
                0,
                1013.0,
                0,
                0,
                25.0,
                0b111111,
                0,
            )
        ]
        if k % 2 == 0:
            q = (math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0)
            msgs.append(dialect.MAVLink_attitude_quaternion_message(t_ms, *q, 0, 0, 0, [0] * 4))
        if k % 20 == 0:
            msgs.append(
                dialect.MAVLink_gps_raw_int_message(
                    t_us,
                    3,
                    473977418,
                    85455939,
                    488000 + k,
                    80,
                    120,
                    0,
                    0,
                    12,
                    0,
                    600,
                    900,
                    0,
                    0,
                    0,
                )
            )
        if k % 100 == 0:
            msgs.append(dialect.MAVLink_heartbeat_message(2, 3, 81, 0, 4, 3))
            msgs.append(
                dialect.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 1000, 90, 0, 0, 0, 0, 0, 0)
            )
        arrival_ns = k * 10_000_000 + 1_000_000  # 1 ms after the sample
        out += [(bytes(m.pack(mav)), arrival_ns) for m in msgs]
    return out


def ours(datagrams: list[tuple[bytes, int]], key_file: str = "") -> tuple[float, int, int]:
    """Seconds, messages decoded, samples mapped: the driver's per-datagram path."""
    options: dict[str, Any] = {"url": "udpin:127.0.0.1:14550"}
    if key_file:
        options["signing_key"] = key_file
    driver = MavlinkDriver(source="fc", **options)
    if key_file:  # what open() sets up, without binding a socket
        driver._signing = SignatureCheck.live(load_key(key_file))
    consume = driver._consume
    out: list[Any] = []
    now = time.time_ns()
    t0 = time.perf_counter()
    for datagram, arrival_ns in datagrams:
        consume(datagram, now + arrival_ns, out)
    elapsed = time.perf_counter() - t0
    return elapsed, driver.counters["received"], len(out)


def peer(datagrams: list[tuple[bytes, int]]) -> tuple[float, int]:
    """Seconds and messages: pymavlink's bare ``parse_buffer`` loop (decode only)."""
    mav = dialect.MAVLink(None)
    n = 0
    t0 = time.perf_counter()
    for datagram, _arrival_ns in datagrams:
        msgs = mav.parse_buffer(datagram)
        if msgs:
            n += len(msgs)
    return time.perf_counter() - t0, n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="link time to decode")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    plain = link_bytes(args.seconds)
    signed = link_bytes(args.seconds, KEY)
    key_file = Path(__file__).with_name(".bench_mavlink.key")
    key_file.write_bytes(KEY)
    try:
        runs: dict[str, list[float]] = {"ours": [], "ours_signed": [], "peer": []}
        counts: dict[str, tuple[int, int]] = {}
        for _ in range(args.repeats):
            s, n, mapped = ours(plain)
            runs["ours"].append(s)
            counts["ours"] = (n, mapped)
            s, n, mapped = ours(signed, str(key_file))
            runs["ours_signed"].append(s)
            counts["ours_signed"] = (n, mapped)
            s, n = peer(plain)
            runs["peer"].append(s)
            counts["peer"] = (n, 0)
    finally:
        key_file.unlink(missing_ok=True)
    n = len(plain)
    assert counts["ours"][0] == counts["peer"][0] == n == counts["ours_signed"][0], counts
    expected = round(args.seconds * 100) + round(args.seconds * 5)  # IMU + GPS samples
    assert counts["ours"][1] == counts["ours_signed"][1] == expected, (counts, expected)
    med = {k: statistics.median(v) for k, v in runs.items()}
    rate = {k: n / v for k, v in med.items()}
    print(f"python {platform.python_version()} on {platform.machine()}, {sys.platform}")
    print(f"{n} packets ({args.seconds:g} s of link), {counts['ours'][1]} samples mapped; "
          f"medians of {args.repeats}")  # fmt: skip
    for name, label in (
        ("ours", "decoded + mapped (driver path)"),
        ("ours_signed", "decoded + signature + mapped"),
        ("peer", "pymavlink parse_buffer, decode only"),
    ):
        print(f"  {label:<38} {rate[name]:>10,.0f} msg/s  ({med[name] * 1e6 / n:.2f} µs/msg)")
    verdict = "met" if rate["ours"] >= GOAL_MSG_PER_S else "NOT met"
    print(f"ratio ours / pymavlink time: {med['ours'] / med['peer']:.2f} "
          f"(signed {med['ours_signed'] / med['peer']:.2f}); goal >= {GOAL_MSG_PER_S:,} msg/s: "
          f"{verdict} ({rate['ours'] / GOAL_MSG_PER_S:.1f}x the goal)")  # fmt: skip


if __name__ == "__main__":
    main()
