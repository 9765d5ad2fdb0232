"""Sensor faults through the real MAVLink driver into `navkf run`, truth from navkf.sim.

The seed scenario (sinusoid, seed 21, aid at 5 Hz) is sent by this process as
an autopilot would (pymavlink HIGHRES_IMU and GPS_RAW_INT over UDP loopback,
in real time, ``tests.drivers.mavlink.packets.Sender``), with faults injected
on a schedule: an IMU dropout, an aid outage, a 100 m aid jump, a stuck
accelerometer, a single packet whose clock jumped forward and one backward,
duplicated and reordered IMU packets, an autopilot reboot (boot time back to
1 s). The daemon's own log is the evidence: the counters of its last status
must equal what was injected, and after each fault the estimate must be back
within 3σ of the simulator's truth with σ back near its steady state.

Neighbours: ``tests/drivers/mavlink/test_timeline.py`` (the time mapper alone),
``tests/drivers/mavlink/test_fuzz_daemon.py`` (garbage at a daemon),
``tests/estimator/test_faults.py`` (the same kinds of fault fed to the
pipeline in-process, without driver or daemon).
"""

from __future__ import annotations

import math
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from navkf.client import Client
from navkf.core.samples import AccelSample, Estimate, PositionFix, Truth
from tests.conftest import free_port, free_udp_port
from tests.drivers.can.live import scenario
from tests.drivers.mavlink.packets import G, Sender
from tests.faults._daemon import Daemon, log_records, statuses_of, write_config

pytestmark = pytest.mark.slow  # ≈ 22 s: 18 s of real-time stream

VEHICLE = "mavfaults"
SEED = 21
DURATION_S = 18.0
BOOT_US = 300_000_000  # the autopilot booted 300 s before the scenario's t = 0
REBOOT_BOOT_US = 1_000_000  # after the reboot its boot time restarts at 1 s
# the fault schedule, sim seconds
DROPOUT = (3.0, 3.5)  # no IMU packet: 50 samples, one dropout (> accel_timeout 0.2 s)
OUTAGE = (4.5, 8.0)  # no GPS for 3.5 s: dead reckoning after aid_timeout 3 s
JUMP_T = 9.6  # one fix 100 m off
STUCK = (10.0, 11.0)  # the accelerometer repeats its 10.0 s value
CLOCK_FORWARD_T, CLOCK_BACK_T = 12.5, 12.7  # one extra packet each, time ±100 s
DUPLICATE_TS = [13.0 + 0.02 * i for i in range(5)]  # sent twice each
SWAP_TS = [13.3 + 0.04 * i for i in range(5)]  # (k, k+1) sent as (k+1, k)
REBOOT_T = 14.0
# after each fault: back within 3σ (windows end before the next fault)
RECOVERED = [(1.5, 3.0), (4.0, 4.5), (9.0, 9.6), (12.0, 12.5), (15.5, 18.0)]


def _ns(t: float) -> int:
    return round(t * 1e9)


def _in(t_ns: int, span: tuple[float, float]) -> bool:
    return _ns(span[0]) <= t_ns < _ns(span[1])


def _schedule(s: Sender) -> tuple[list[tuple[int, bytes]], dict[int, float], dict[str, int]]:
    """(send time ns, packet) in order; the accelerometer value sent per sim stamp; counts."""
    samples = scenario(SEED, DURATION_S, aid_rate_hz=5.0)
    out: list[tuple[int, bytes]] = []
    sent_accel: dict[int, float] = {}
    counts = {"imu": 0, "gps": 0}
    stuck_value: float | None = None
    swap_ns = {_ns(t) for t in SWAP_TS}
    held: bytes | None = None

    def boot_us(t_ns: int) -> int:
        if t_ns >= _ns(REBOOT_T):
            return REBOOT_BOOT_US + (t_ns - _ns(REBOOT_T)) // 1000
        return BOOT_US + t_ns // 1000

    for sample in samples:
        t = sample.stamp_ns
        if isinstance(sample, AccelSample):
            if _in(t, DROPOUT):
                continue
            a = sample.accel_mps2
            if _in(t, STUCK):
                stuck_value = a if stuck_value is None else stuck_value
                a = stuck_value
            packet = s.highres_imu(boot_us(t), (0.0, 0.0, -(a + G)))
            sent_accel[t] = a
            counts["imu"] += 1
            if held is not None:  # the swapped pair: the later one first
                out += [(t, packet), (t, held)]
                held = None
                continue
            if t in swap_ns:
                held = packet
                continue
            out.append((t, packet))
            if any(t == _ns(d) for d in DUPLICATE_TS):
                out.append((t, packet))
                counts["imu"] += 1
            if t in (_ns(CLOCK_FORWARD_T), _ns(CLOCK_BACK_T)):
                jump_us = 100_000_000 if t == _ns(CLOCK_FORWARD_T) else -100_000_000
                out.append((t, s.highres_imu(boot_us(t) + jump_us, (0.0, 0.0, -(a + G)))))
                counts["imu"] += 1
        elif isinstance(sample, PositionFix):
            if _in(t, OUTAGE):
                continue
            alt = sample.position_m + (100.0 if t == _ns(JUMP_T) else 0.0)
            out.append(
                (t, s.gps_raw_int(boot_us(t), 0.0, 0.0, alt, v_acc_mm=round(sample.std_m * 1e3)))
            )
            counts["gps"] += 1
    return out, sent_accel, counts


def test_injected_sensor_faults_are_counted_and_the_filter_recovers(tmp_path: Path) -> None:
    s = Sender(system=1)
    packets, sent_accel, counts = _schedule(s)
    udp_port = free_udp_port()
    port = free_port()
    log_dir = tmp_path / "logs"
    config = write_config(
        tmp_path / "navkf.toml",
        vehicle=VEHICLE,
        source={"driver": "mavlink", "url": f"udpin:127.0.0.1:{udp_port}"},
        log_dir=log_dir,
        zenoh={"listen": [f"tcp/127.0.0.1:{port}"]},
    )
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with Daemon(config) as daemon:
        with Client(f"tcp/127.0.0.1:{port}") as client:
            assert client.wait_alive(VEHICLE, 30.0), daemon.stderr
            time.sleep(0.3)  # the UDP socket is bound once the status flows
            t0 = time.monotonic_ns()
            for t_ns, packet in packets:  # real time: the driver judges sensor vs arrival time
                delay = t0 + t_ns - time.monotonic_ns()
                if delay > 0:
                    time.sleep(delay * 1e-9)
                tx.sendto(packet, ("127.0.0.1", udp_port))
            time.sleep(0.5)
        rc = daemon.signal(signal.SIGTERM)
    tx.close()
    assert rc == 0, daemon.stderr
    assert "Traceback" not in daemon.stderr
    records = log_records(sorted(log_dir.glob("*.mcap"))[0])
    final = statuses_of(records)[-1]
    src, c = final.sources["src"], final.counters
    reasons = src.get("rejected_by_reason", {})
    imu = src["messages"]["HIGHRES_IMU"]
    gps = src["messages"]["GPS_RAW_INT"]
    # -- counters = what was injected ---------------------------------------------------------
    assert imu["received"] == counts["imu"] and gps["received"] == counts["gps"], src["messages"]
    # a duplicated packet repeats its stamp; a swapped pair's second one goes back
    assert reasons.get("time_repeated") == len(DUPLICATE_TS), reasons
    assert reasons.get("time_backwards") == len(SWAP_TS), reasons
    # two single jumps, and a reboot costs RESYNC_AFTER - 1 = 9 messages of the stream
    assert reasons.get("time_jump") == 2 + 9, reasons
    assert src["time_drift"] == 2 + 10 and src["reboots"] == 1 and src.get("time_resyncs", 0) == 0
    assert imu["mapped"] + gps["mapped"] == counts["imu"] + counts["gps"] - 10 - 11
    assert c["accel_in"] == imu["mapped"] and c["aid_in"] == gps["mapped"]
    assert c["accel_dropouts"] == 1, c
    assert c["aid_rejected_gate"] == 1 and c["resets"] == 0, c
    assert c["accel_rejected_backwards"] + c["accel_rejected_duplicate"] == 0  # the driver's job
    assert c["reinitialisations"] == 0 and c["filter_failures"] == 0 and c["feed_errors"] == 0
    events = [e for st in statuses_of(records) for e in st.events]
    assert sum("autopilot reboot" in e for e in events) == 1, events

    # -- the estimate against the truth ---------------------------------------------------------
    truth = {x.stamp_ns: x for x in scenario(SEED, DURATION_S, 5.0) if isinstance(x, Truth)}
    logged_accel = [x for _, x in records if isinstance(x, AccelSample)]
    # sim time of each logged stamp: one offset per timeline segment, checked on the values
    offsets: list[tuple[int, int]] = []  # (first stamp of the segment, stamp - sim time)
    sim_of: dict[int, int] = {}
    for x in logged_accel:
        k = None
        if offsets:
            guess = x.stamp_ns - offsets[-1][1]
            if abs(sent_accel.get(guess, math.inf) - x.accel_mps2) < 1e-5:
                k = guess
        if k is None:  # a new segment (the first, the reboot): find the value sent
            k = min(
                (t for t in sent_accel if not offsets or t >= _ns(REBOOT_T)),
                key=lambda t: abs(sent_accel[t] - x.accel_mps2),
            )
            assert abs(sent_accel[k] - x.accel_mps2) < 1e-5
            offsets.append((x.stamp_ns, x.stamp_ns - k))
        sim_of[x.stamp_ns] = k
    assert len(offsets) == 2, offsets  # the start and the reboot, nothing else
    estimates = [x for _, x in records if isinstance(x, Estimate)]
    z, sigma, where = [], [], []
    for e in estimates:
        k = sim_of.get(e.stamp_ns)
        if k is None or k not in truth:
            continue
        err = e.position_m - truth[k].position_m
        z.append(err / e.position_std_m)
        sigma.append(e.position_std_m)
        where.append(k)
    z_a, s_a, t_a = np.array(z), np.array(sigma), np.array(where)
    steady = float(np.median(s_a[(t_a >= _ns(1.5)) & (t_a < _ns(3.0))]))
    report = []
    for span in RECOVERED:
        m = (t_a >= _ns(span[0])) & (t_a < _ns(span[1]))
        assert m.sum() >= 0.9 * 100 * (span[1] - span[0]), span
        inside = float(np.mean(np.abs(z_a[m]) <= 3.0))
        report.append(f"{span}: {inside:.3f} within 3σ, σ {float(np.median(s_a[m])):.3f} m")
        assert inside >= 0.98, report
        # σ back near its steady state: "within 3σ" with an inflated σ would prove nothing
        # (1 s after the 3.5 s outage the bias σ is still settling: 1.5×; at the end 1.15×)
        assert float(np.median(s_a[m])) < (1.15 if span == RECOVERED[-1] else 1.5) * steady, report
    # and the faults did bite: σ grew in the outage (dead reckoning) and no estimate was ok there
    out = (t_a >= _ns(OUTAGE[0] + 3.1)) & (t_a < _ns(OUTAGE[1]))
    assert float(s_a[out].max()) > 2.0 * steady
    dead = [e.status for e in estimates if _in(sim_of.get(e.stamp_ns, -1), (7.6, 8.0))]
    assert dead and set(dead) == {"dead_reckoning"}, set(dead)
    print("\n".join([f"mavlink faults, steady σ_p {steady:.3f} m", *report]))
