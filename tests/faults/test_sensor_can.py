"""Sensor faults on CAN: navkf.dbc frames over the pty-linked slcan pair into `navkf run`.

The seed scenario (seed 5, aid 1 Hz) is encoded by this process with the
emulator's own codec (cantools, CRC-8, rolling counter: ``CanEmulator``) and
written to ``relay.a`` in real time; the daemon reads ``relay.b``
(``tests/drivers/can/ptyrelay.py``, harness ``tests/drivers/can/live.py``).
Injected: duplicated frames (a frozen counter), swapped frame pairs, an IMU
dropout, one frame whose sensor time jumped 100 s forward and one 2 s back,
a 100 m aid jump. The daemon's last logged status must count exactly that,
and the estimate must be back within 3σ of the truth afterwards. Neighbour:
``tests/drivers/can/test_fuzz_daemon.py`` (100 000 random bad frames).
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from navkf.client import Client
from navkf.core.samples import AccelSample, Estimate, PositionFix, Truth
from navkf.drivers.emulator import open_emulator
from tests.conftest import free_port
from tests.drivers.can.live import VEHICLE, scenario, write_config
from tests.drivers.can.ptyrelay import PtyRelay
from tests.faults._daemon import Daemon, log_records, statuses_of

pytestmark = pytest.mark.slow  # ≈ 14 s

SEED = 5
DURATION_S = 11.0
DUPLICATES = [3.01 + 0.02 * i for i in range(5)]  # each accel frame sent twice
SWAPS = [4.1, 4.3, 4.5]  # accel frames (k, k+1) sent as (k+1, k)
DROPOUT = (5.0, 5.5)  # the accelerometer sends nothing
FORWARD_T, BACK_T = 6.5, 6.7  # one extra frame stamped +100 s / -2 s
JUMP_T = 8.0  # the aid 100 m off
RECOVERED = [(2.0, 3.0), (7.0, 8.0), (9.0, 11.0)]
COUNTER_RANGE = 16  # navkf.dbc's 4-bit rolling counter


def _ns(t: float) -> int:
    return round(t * 1e9)


def test_can_sensor_faults_are_counted_and_the_filter_recovers(tmp_path: Path) -> None:
    with PtyRelay() as relay:
        _run(tmp_path, relay)


def _run(tmp_path: Path, relay: PtyRelay) -> None:
    port = free_port()
    log_dir = tmp_path / "logs"
    config = write_config(
        tmp_path / "can.toml",
        channel=relay.b,
        port=port,
        log_dir=log_dir,
        source={"stamp_signal": "TIMESTAMP"},
    )
    samples = scenario(SEED, DURATION_S)
    emulator = open_emulator(f"can:slcan:{relay.a}", protocol="dbc")
    codec, bus = emulator.codec, emulator.bus  # type: ignore[attr-defined]
    sent = {"accel": 0, "position": 0}
    try:
        with Daemon(config) as daemon, Client(f"tcp/127.0.0.1:{port}") as client:
            statuses = client.subscribe(VEHICLE, kind="status")
            assert client.wait_alive(VEHICLE, 30.0), daemon.stderr
            assert statuses.get(30.0) is not None, daemon.stderr  # the bus is open by then
            t0 = time.monotonic_ns()
            held = None
            for sample in samples:
                t = sample.stamp_ns
                if isinstance(sample, Truth) or (
                    isinstance(sample, AccelSample) and _ns(DROPOUT[0]) <= t < _ns(DROPOUT[1])
                ):
                    continue
                delay = t0 + t - time.monotonic_ns()
                if delay > 0:
                    time.sleep(delay * 1e-9)
                if isinstance(sample, PositionFix) and t == _ns(JUMP_T):
                    sample = sample._replace(position_m=sample.position_m + 100.0)
                (frame,) = codec.encode(sample)
                kind = "accel" if isinstance(sample, AccelSample) else "position"
                frames = [frame]
                if not isinstance(sample, AccelSample):
                    pass  # the aid: only its value is faulted (JUMP_T)
                elif held is not None:
                    frames, held = [frame, held], None
                elif any(t == _ns(s) for s in SWAPS):
                    held, frames = frame, []
                elif any(t == _ns(d) for d in DUPLICATES):
                    frames = [frame, frame]
                elif t in (_ns(FORWARD_T), _ns(BACK_T)):
                    shift = 100.0 if t == _ns(FORWARD_T) else -2.0
                    frames += codec.encode(sample._replace(stamp_ns=t + _ns(shift)))
                for f in frames:
                    bus.send(f, timeout=1.0)
                sent[kind] += len(frames)
            time.sleep(1.5)
            rc = daemon.signal(signal.SIGTERM)
    finally:
        emulator.close()
    assert rc == 0, daemon.stderr
    assert "Traceback" not in daemon.stderr
    records = log_records(sorted(log_dir.glob("*.mcap"))[0])
    final = statuses_of(records)[-1]
    src, c = final.sources["can"], final.counters
    assert relay.counters.get("dropped", 0) == 0, relay.counters
    assert src["rejected_by_reason"] == {"counter_repeated": len(DUPLICATES)}, src
    # a swap: k+1 skips one counter value, k then looks 15 ahead (14 "lost"), k+2 one more
    assert src["lost_frames"] == len(SWAPS) * (1 + (COUNTER_RANGE - 2) + 1), src
    assert c["accel_in"] == sent["accel"] - len(DUPLICATES)
    assert c["aid_in"] == sent["position"]
    # the earlier frame of each swap and the frame 2 s back arrive behind the filter
    assert c["accel_rejected_backwards"] == len(SWAPS) + 1, c
    assert c["accel_rejected_jump"] == 1 and c["accel_dropouts"] == 1, c
    assert c["aid_rejected_gate"] == 1 and c["resets"] == 0 and c["reinitialisations"] == 0, c
    # against the truth: stamps are the sensor's own (TIMESTAMP, µs), i.e. the sim's
    truth = {x.stamp_ns: x for x in samples if isinstance(x, Truth)}
    estimates = [x for _, x in records if isinstance(x, Estimate) and x.stamp_ns in truth]
    t_a = np.array([e.stamp_ns for e in estimates])
    z = np.array(
        [(e.position_m - truth[e.stamp_ns].position_m) / e.position_std_m for e in estimates]
    )
    s_a = np.array([e.position_std_m for e in estimates])
    steady = float(np.median(s_a[(t_a >= _ns(2.0)) & (t_a < _ns(3.0))]))
    report = []
    for lo, hi in RECOVERED:
        m = (t_a >= _ns(lo)) & (t_a < _ns(hi))
        assert m.sum() >= 0.9 * 100 * (hi - lo)
        inside = float(np.mean(np.abs(z[m]) <= 3.0))
        sigma = float(np.median(s_a[m]))
        report.append(f"({lo}, {hi}): {inside:.3f} within 3σ, σ {sigma:.3f} m")
        assert inside >= 0.98 and sigma < 1.3 * steady, report
    print("\n".join([f"CAN faults, steady σ_p {steady:.3f} m", *report]))
