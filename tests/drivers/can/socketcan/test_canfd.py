"""CAN FD on an FD-capable vcan (MTU 72): DroneCAN transfers in single FD frames.

A python-can sender (``fd=True``) sends the seed scenario's RawIMU (100 Hz)
and Fix2 (5 Hz) as DroneCAN-over-CAN-FD transfers (the ``dronecan``
package's framing with ``canfd=True``: one frame of up to 64 bytes each,
bit-rate switch set) onto ``vcanfd0``; ``navkf run`` with ``options = { fd =
true }`` decodes every one and estimates each sample; ``candump -L``
records FD frames (``##``) longer than 8 bytes; a classic (non-FD) raw socket
on the same interface receives none of them (the kernel's rule), so without
``fd = true`` the daemon would see nothing.
"""

from __future__ import annotations

import time
from pathlib import Path

import can
import pytest
from dronecan.transport import Transfer

from navkf.core.samples import AccelSample, PositionFix
from navkf.drivers.can.dronecan_codec import DronecanCodec
from navkf.drivers.can.options import CanOptions
from tests.drivers.can.bursty import sensor_samples
from tests.drivers.can.live import run_can_daemon
from tests.drivers.can.socketcan.kernel import candump, read_candump, vcan

IFACE = "vcanfd0"
DURATION_S = 4.0
NODE = 42


def fd_frames(samples: list[AccelSample | PositionFix]) -> list[tuple[int, can.Message]]:
    payloads = DronecanCodec(CanOptions(protocol="dronecan"), "emu")
    out: list[tuple[int, can.Message]] = []
    transfer_ids = {1003: 0, 1063: 0}
    for sample in samples:
        if isinstance(sample, AccelSample):
            dtid, payload = 1003, payloads._raw_imu(sample)
        else:
            dtid, payload = 1063, payloads._fix2(sample)
        transfer = Transfer(
            transfer_id=transfer_ids[dtid],
            source_node_id=NODE,
            payload=payload,
            transfer_priority=16,
            canfd=True,
        )
        transfer_ids[dtid] = (transfer_ids[dtid] + 1) % 32
        for frame in transfer.to_frames():
            msg = can.Message(
                arbitration_id=frame.message_id,
                is_extended_id=True,
                data=bytes(frame.bytes),
                is_fd=True,
                bitrate_switch=True,
            )
            out.append((sample.stamp_ns, msg))
    return out


@pytest.mark.slow
def test_dronecan_over_can_fd_with_fd_option(tmp_path: Path) -> None:
    samples = sensor_samples(DURATION_S)
    frames = fd_frames(samples)
    n_accel = sum(isinstance(s, AccelSample) for s in samples)
    n_aid = len(samples) - n_accel
    assert len(frames) == len(samples)  # one FD frame per transfer
    classic_got: list[can.Message] = []

    def feed() -> None:
        t0 = samples[0].stamp_ns
        with (
            can.Bus(interface="socketcan", channel=IFACE, fd=True) as bus,
            can.Bus(interface="socketcan", channel=IFACE) as classic,
        ):
            start = time.monotonic()
            for stamp_ns, msg in frames:
                delay = start + (stamp_ns - t0) / 1e9 - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                bus.send(msg)
            while (m := classic.recv(0.5)) is not None and len(classic_got) < 10_000:
                classic_got.append(m)

    with vcan(IFACE, mtu=72), candump(IFACE, tmp_path / "fd.log") as dump:
        run = run_can_daemon(
            tmp_path,
            None,
            source={"protocol": "dronecan", "stamp_signal": "timestamp", "options": {"fd": True}},
            sim_args=[],
            duration_s=DURATION_S,
            interface="socketcan",
            channel=IFACE,
            feed=feed,
        )
    assert run.daemon_rc == 0, run.daemon_stderr
    stats = run.statuses[-1].sources["can"]
    assert stats["messages.RawIMU"] == n_accel and stats["messages.Fix2"] == n_aid, stats
    assert stats["decoded"] == n_accel + n_aid and stats.get("rejected", 0) == 0
    # the daemon's own count (the subscriber here may miss some on a busy UML)
    assert 0.95 * n_accel <= run.statuses[-1].counters["estimates"] <= n_accel
    assert len(run.estimates) >= 0.5 * n_accel
    assert run.estimates[-1].status == "ok"
    recorded = read_candump(dump)
    assert len(recorded) == len(frames)
    assert all(m.is_fd and m.bitrate_switch for m in recorded)
    assert max(len(m.data) for m in recorded) > 8
    assert classic_got == []
