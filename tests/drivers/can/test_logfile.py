"""CanLogImporter: candump/ASC/BLF/TRC logs written by python-can's writers, read back.

The frames are the emulator's (the DBC and the DroneCAN codecs' ``encode`` of
the seed scenario); each is written with python-can's own writer of the
format and read by the importer. The samples must be the ones the same
codec gives the frames straight from memory, identical in all four formats.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import dronecan
import pytest
from dronecan.transport import Transfer

from navkf.core.samples import AccelSample, PositionFix
from navkf.core.topics import ESTIMATE_TOPIC
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.logfile import CAN_FRAMES_TOPIC, CanLogImporter
from navkf.drivers.can.options import parse_can_options
from navkf.drivers.importer import RawRecord, open_importer
from navkf.errors import ConfigError, LogError, LogFormatError
from navkf.logs import LogReader
from navkf.sim.scenario import SimConfig, Simulator
from navkf.sim.stream import block_samples
from tests.conftest import run_navkf

# the ASC header keeps the start to the ms: a log starting on a whole second keeps its µs
T0_NS = 1_700_000_000 * 10**9

WRITERS: dict[str, Callable[[Path], Any]] = {
    ".log": can.CanutilsLogWriter,
    ".asc": can.ASCWriter,
    ".blf": can.BLFWriter,
    ".trc": can.TRCWriter,
}


def scenario(seconds: float, seed: int = 5) -> list[AccelSample | PositionFix]:
    block = Simulator(SimConfig(seed=seed)).generate(int(seconds * 100) + 1)
    return [
        s._replace(stamp_ns=s.stamp_ns + T0_NS)
        for s in block_samples(block)
        if isinstance(s, AccelSample | PositionFix)
    ]


def table(protocol: str, stamp_signal: str = "") -> dict[str, Any]:
    return {"driver": "can", "protocol": protocol, "stamp_signal": stamp_signal}


def encode(protocol: str, samples: list[AccelSample | PositionFix]) -> list[can.Message]:
    options = parse_can_options({"protocol": protocol}, "emu")
    codec = make_codec(options, "emu")
    frames = [f for s in samples for f in codec.encode(s)]
    # the frames of one stamp share its time; a bus spaces them (≈ 0.1 ms each at 1 Mbit/s)
    previous, j = -1.0, 0
    for f in frames:
        j = j + 1 if f.timestamp == previous else 0
        previous = f.timestamp
        f.timestamp = round(f.timestamp, 6) + j * 1e-4
    return frames


def write(path: Path, frames: list[can.Message]) -> Path:
    writer = WRITERS[path.suffix](path)
    for f in frames:
        writer.on_message_received(f)
    writer.stop()
    return path


def expected(protocol: str, stamp_signal: str, frames: list[can.Message]) -> list[tuple[int, Any]]:
    """What the codec makes of the frames in memory, with their µs times as arrival times."""
    options = parse_can_options({"protocol": protocol, "stamp_signal": stamp_signal}, "can")
    codec = make_codec(options, "can")
    out = []
    for f in frames:
        ns = round(f.timestamp * 1e6) * 1000
        out += [(ns, s) for s in codec.decode(f, ns)]
    return out


def read(
    path: Path, tbl: dict[str, Any]
) -> tuple[CanLogImporter, list[tuple[int, Any]], list[tuple[int, dict[str, Any]]]]:
    importer = open_importer(path, tbl)
    assert isinstance(importer, CanLogImporter)
    samples, raw = [], []
    with importer:
        for log_ns, item in importer.records():
            if isinstance(item, RawRecord):
                assert item.topic == CAN_FRAMES_TOPIC
                raw.append((log_ns, json.loads(item.data)))
            else:
                samples.append((log_ns, item))
    return importer, samples, raw


@pytest.mark.parametrize(
    ("protocol", "stamp_signal"),
    [("dronecan", ""), ("dronecan", "timestamp"), ("dbc", ""), ("dbc", "TIMESTAMP")],
)
def test_four_formats_give_identical_samples(
    protocol: str, stamp_signal: str, tmp_path: Path
) -> None:
    samples = scenario(6.0)
    frames = encode(protocol, samples)
    want = expected(protocol, stamp_signal, frames)
    n_accel = sum(isinstance(s, AccelSample) for _, s in want)
    n_aid = sum(isinstance(s, PositionFix) for _, s in want)
    # every simulated sample comes back (dronecan's t = 0 has no timestamp: 0 = "not available")
    assert n_accel == 601 - (protocol == "dronecan" and stamp_signal != "" and T0_NS == 0)
    assert n_aid == 7
    got = {}
    for suffix in WRITERS:
        path = write(tmp_path / f"frames{suffix}", frames)
        importer, mapped, raw = read(path, table(protocol, stamp_signal))
        assert mapped == want, suffix
        assert importer.counters["received"] == len(frames)
        assert importer.counters["mapped"] == len(want)
        assert importer.counters["rejected"] == 0, importer.rejected_by_reason
        # the raw channel: every frame, in order, with its id, payload and time
        assert len(raw) == len(frames)
        for (log_ns, rec), f in zip(raw, frames, strict=True):
            assert rec["id"] == f.arbitration_id and rec["extended"] == f.is_extended_id
            assert rec["data"] == bytes(f.data).hex() and rec["dlc"] == f.dlc
            assert log_ns == round(f.timestamp * 1e6) * 1000
            assert rec["stamp"] == {"sec": log_ns // 10**9, "nsec": log_ns % 10**9}
        got[suffix] = mapped

    # stamps: the log's times (the frame's arrival), or the sensor's own (the simulated ones)
    def stamps(items: list[Any], kind: type) -> list[int]:
        return [s.stamp_ns for s in items if isinstance(s, kind)]

    blf = [s for _, s in got[".blf"]]
    # the DBC's TIMESTAMP is a 32-bit µs sensor clock: its own epoch, the same ticks
    offset = stamps(blf, AccelSample)[0] - T0_NS if protocol == "dbc" and stamp_signal else 0
    accel_ns = [a - offset for a in stamps(blf, AccelSample)]
    aid_ns = [a - offset for a in stamps(blf, PositionFix)]
    assert accel_ns == stamps(samples, AccelSample)  # sent first at each stamp
    aid_delay_ns = [a - b for a, b in zip(aid_ns, stamps(samples, PositionFix), strict=True)]
    if stamp_signal and protocol == "dbc":
        # one sensor clock: the aid's 16-bit ms stamp lands on the accelerometer's 32-bit µs
        # clock (see test_dbc_aid_stamp_on_the_accel_clock_past_the_32_bit_wrap)
        assert len(set(aid_delay_ns)) == 1
    elif stamp_signal:
        assert set(aid_delay_ns) == {0}
    else:  # after the accelerometer's frames: 1 (DBC) or 7 (DroneCAN) frames of 0.1 ms
        assert set(aid_delay_ns) == {100_000 if protocol == "dbc" else 700_000}


def test_dbc_aid_stamp_on_the_accel_clock_past_the_32_bit_wrap() -> None:
    """navkf.dbc's sensor clock after 71.6 min (2³² µs): the aid's stamp is still the accel's.

    The epoch-scale stamps of a CAN log (T0 = 1.7e9 s) are far past the wrap.
    """
    frames = encode("dbc", scenario(2.0))
    got = [s for _, s in expected("dbc", "TIMESTAMP", frames)]
    accel = {s.stamp_ns for s in got if isinstance(s, AccelSample)}
    aids = [s.stamp_ns for s in got if isinstance(s, PositionFix)]
    assert len(aids) == 3
    assert all(a in accel for a in aids), "aid stamps off the accelerometer's clock"


def test_replayed_logs_of_four_formats_give_identical_estimates(tmp_path: Path) -> None:
    frames = encode("dronecan", scenario(20.0))
    config = tmp_path / "can.toml"
    config.write_text(
        '[sources.imu]\ndriver = "can"\ninterface = "slcan"\nchannel = "/dev/null"\n'
        'protocol = "dronecan"\nstamp_signal = "timestamp"\n'
    )
    estimates = {}
    for suffix in WRITERS:
        path = write(tmp_path / f"flight{suffix}", frames)
        out = tmp_path / f"flight{suffix}.replay.mcap"
        done = run_navkf("replay", path, "--config", config, "-o", out, timeout_s=120)
        assert done.returncode == 0, done.stderr
        with LogReader(out) as reader:
            # repr: exact floats, and NaN (the first steps' position) equal to itself
            estimates[suffix] = [repr(s) for _, s in reader.iter_samples([ESTIMATE_TOPIC])]
    first = estimates[".log"]
    assert len(first) >= 1900  # 20 s at 100 Hz
    # the filter converged on the aid: not a trivial run of zeros
    assert "status='ok'" in first[-1]
    for suffix, est in estimates.items():
        assert est == first, suffix


def test_log_convert_keeps_the_raw_frames(tmp_path: Path) -> None:
    frames = encode("dbc", scenario(3.0))
    path = write(tmp_path / "bus.asc", frames)
    out = tmp_path / "bus.mcap"
    done = run_navkf("log", "convert", path, "-o", out)
    assert done.returncode == 0, done.stderr
    with LogReader(out) as reader:
        raw = list(reader.iter_raw([CAN_FRAMES_TOPIC]))
        assert reader.topics[CAN_FRAMES_TOPIC].message_encoding == "json"
    assert len(raw) == len(frames)
    assert [json.loads(data)["data"] for _, _, data in raw] == [bytes(f.data).hex() for f in frames]


def test_bad_candump_lines_are_skipped_and_counted(tmp_path: Path) -> None:
    frames = encode("dronecan", scenario(1.0))
    clean = write(tmp_path / "clean.log", frames)
    lines = clean.read_text().splitlines(keepends=True)
    # two garbled lines replace frames 100 and 350 (each costs its transfer), one extra line
    damaged_lines = list(lines)
    damaged_lines[100] = "(garbage) can0 not-a-frame\n"
    damaged_lines[350] = "(1700000000.5) can0 1003EB2A#zz\n"
    damaged_lines.insert(500, "hello\n")
    damaged = tmp_path / "damaged.log"
    damaged.write_text("".join(damaged_lines))
    _, good, _ = read(clean, table("dronecan"))
    importer, kept, raw = read(damaged, table("dronecan"))
    assert importer.rejected_by_reason["unreadable_line"] == 3
    assert len(raw) == len(frames) - 2
    assert sum("unreadable line" in e for e in importer.events) == 1
    # two transfers lost (one toggle/transfer error each), every other sample identical
    assert len(kept) == len(good) - 2
    assert set(kept) < set(good)
    assert kept[-1] == good[-1]


def test_out_of_order_frames_keep_log_time_monotonic(tmp_path: Path) -> None:
    frames = encode("dbc", scenario(1.0))
    path = write(tmp_path / "merged.log", frames)
    # python-can's writers never write time backwards: a merged log does (edit line 50)
    lines = path.read_text().splitlines(keepends=True)
    assert lines[50].startswith("(1700000000.490000) ")
    lines[50] = lines[50].replace("(1700000000.490000)", "(1699999999.990000)")
    path.write_text("".join(lines))
    importer, mapped, raw = read(path, table("dbc"))
    times = [t for t, _ in raw]
    assert times == sorted(times)
    assert importer.counters["reordered"] == 1
    assert times[50] == times[49] == T0_NS + 480_000_000  # its predecessor's log time
    assert raw[50][1]["stamp"] == {"sec": 1_699_999_999, "nsec": 990_000_000}  # its own
    assert len(mapped) == 101 + 2
    # with receive-time stamps the sample of that frame is stamped at its log time
    assert [s.stamp_ns for t, s in mapped if t == times[50]] == [times[50]] * 2


def test_bus_keys_ignored_and_bad_options_refused(tmp_path: Path) -> None:
    path = write(tmp_path / "f.trc", encode("dbc", scenario(1.0)))
    keys = {"interface": "pcan", "channel": "PCAN_USBBUS1", "bitrate": 500000, "options": {"x": 1}}
    _, mapped, _ = read(path, {**table("dbc"), **keys})
    assert len(mapped) == 103
    with pytest.raises(ConfigError, match="protocol"):
        open_importer(path, {"driver": "can", "protocol": "j1939"})
    with pytest.raises(ConfigError, match="driver 'sim' reads no log file"):
        open_importer(path, {"driver": "sim"})
    with open_importer(path, {"driver": "mavlink"}) as other:  # the table's driver wins
        assert type(other).__name__ == "TlogImporter"
    with pytest.raises(LogError, match="no such file"):
        open_importer(tmp_path / "absent.blf", {})
    (tmp_path / "junk.blf").write_bytes(b"this is not a BLF file at all" * 10)
    with pytest.raises(LogFormatError, match=r"junk\.blf"):
        list(open_importer(tmp_path / "junk.blf", {}).records())


def test_a_rejection_beside_samples_is_counted_by_the_importer(tmp_path: Path) -> None:
    # CAN FD in a candump log: a two-frame Fix2 cut after its first frame, then a one-frame
    # Fix2: its fix is imported and the truncation counted (the codec's rejection beside it)
    def fd(payload: Any, transfer_id: int) -> list[can.Message]:
        transfer = Transfer(
            transfer_id=transfer_id,
            source_node_id=9,
            payload=payload,
            transfer_priority=16,
            canfd=True,
        )
        return [
            can.Message(
                timestamp=1_700_000_000.0 + transfer_id,
                arbitration_id=f.message_id,
                is_extended_id=True,
                is_fd=True,
                data=bytes(f.bytes),
            )
            for f in transfer.to_frames()
        ]

    big = dronecan.uavcan.equipment.gnss.Fix2()
    big.status, big.covariance = 3, [1.0] * 36
    small = dronecan.uavcan.equipment.gnss.Fix2()
    small.status, small.height_msl_mm = 3, 2000
    path = write(tmp_path / "fd.log", [fd(big, 3)[0], *fd(small, 4)])
    importer, kept, _ = read(path, table("dronecan"))
    assert importer.rejected_by_reason["truncated_transfer"] == 1
    assert [round(s.position_m, 3) for _, s in kept if isinstance(s, PositionFix)] == [2.0]
