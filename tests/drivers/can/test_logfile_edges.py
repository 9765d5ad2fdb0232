"""CanLogImporter at its edges: hand-written candump lines, log-time bounds and order, damage
events, the raw frames' every field, describe/metadata texts, files that are not logs."""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from navkf.core.samples import AccelSample, PositionFix
from navkf.drivers.can.logfile import CAN_FRAMES_TOPIC, CanLogImporter, frame_record
from navkf.drivers.importer import RawRecord, open_importer
from navkf.errors import ConfigError, LogError, LogFormatError
from tests.drivers.can.test_logfile import encode, read, scenario, table, write

T0_S = 1_700_000_000
T0_NS = T0_S * 10**9


# -- the tests ---------------------------------------------------------------------------------


def candump(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(line + "\n" for line in lines))
    return path


def accel_line(t: str, frame: can.Message) -> str:
    """A candump line of ``frame`` (standard id) at the time text ``t``."""
    return f"({t}) can0 {frame.arbitration_id:03X}#{bytes(frame.data).hex().upper()}"


def accel_frames(n: int) -> list[can.Message]:
    return [f for f in encode("dbc", scenario(1.0)) if f.arbitration_id == 0x120][:n]


def open_fds_to(path: Path) -> list[str]:
    """This process's descriptors open on ``path``."""
    out = []
    for fd in os.listdir("/proc/self/fd"):
        with_link = Path("/proc/self/fd") / fd
        try:
            if os.readlink(with_link) == str(path):
                out.append(fd)
        except OSError:
            continue  # closed meanwhile (the listing's own descriptor)
    return out


def test_every_flag_id_and_channel_of_a_frame_is_on_the_raw_channel(tmp_path: Path) -> None:
    path = candump(
        tmp_path / "flags.log",
        [
            "(1700000000.000001) 1 7FF#R",  # remote, numbered channel
            "(1700000000.000002) can0 12345678##1AABB T",  # FD, bit-rate switch, sent (tx)
            "(1700000000.000003) can1 12345678##2AABBCC",  # FD, error state indicator
            "(1700000000.000004) can0 20000080#0000000000000000",  # an error frame
        ],
    )
    importer, mapped, raw = read(path, table("dbc"))
    assert mapped == []
    base = {"schema_version": 1, "extended": True, "remote": False, "error": False}
    base |= {"fd": True, "brs": False, "esi": False, "rx": True}
    sec = T0_S
    assert [doc for _, doc in raw] == [
        {**base, "stamp": {"sec": sec, "nsec": 1000}, "id": 0x7FF, "extended": False,
         "dlc": 0, "data": "", "remote": True, "fd": False, "channel": 1},
        {**base, "stamp": {"sec": sec, "nsec": 2000}, "id": 0x12345678, "dlc": 2,
         "data": "aabb", "brs": True, "rx": False, "channel": "can0"},
        {**base, "stamp": {"sec": sec, "nsec": 3000}, "id": 0x12345678, "dlc": 3,
         "data": "aabbcc", "esi": True, "channel": "can1"},
        {**base, "stamp": {"sec": sec, "nsec": 4000}, "id": 0, "dlc": 0, "data": "",
         "error": True, "fd": False, "channel": None},
    ]  # fmt: skip
    assert [t for t, _ in raw] == [T0_NS + k * 1000 for k in range(1, 5)]
    assert importer.rejected_by_reason == {"error_frame": 1}
    assert importer.counters["ignored.remote"] == 1 and importer.counters["received"] == 4
    assert importer.describe()[1:] == ["ignored: remote 1, unknown_id 2"]  # by kind, sorted


def test_a_raw_record_is_compact_json_and_a_channel_object_is_named_by_its_text() -> None:
    class Port:
        def __str__(self) -> str:
            return "PCAN_USBBUS1"

    msg = can.Message(arbitration_id=0x121, data=b"\x01\x02", is_extended_id=False)
    msg.channel = Port()  # type: ignore[assignment]  # what a bus may put there
    data = frame_record(msg, 5 * 10**9 + 7)
    assert data == (
        b'{"schema_version":1,"stamp":{"sec":5,"nsec":7},"id":289,"extended":false,"dlc":2,'
        b'"data":"0102","remote":false,"error":false,"fd":false,"brs":false,"esi":false,'
        b'"rx":true,"channel":"PCAN_USBBUS1"}'
    )
    msg.channel = 3
    assert json.loads(frame_record(msg, 0))["channel"] == 3
    msg.channel = None
    assert json.loads(frame_record(msg, 0))["channel"] is None


def test_log_times_from_0_to_the_last_stamp_second_are_kept_others_refused(
    tmp_path: Path,
) -> None:
    """0 s and 2**32 - 1 s + 0.999999 are the ends of a stamp; outside, and NaN/inf, a frame
    has no log time: counted ``bad_timestamp``, not kept, and the next frames go on."""
    f = accel_frames(1)[0]
    top = 2**32 - 1
    path = candump(
        tmp_path / "times.log",
        [
            accel_line("0.000000", f),
            accel_line("-0.000001", f),
            accel_line("nan", f),
            accel_line("inf", f),
            accel_line(f"{top + 1}.000000", f),
            accel_line("0.000001", f),
            accel_line(f"{top}.999999", f),
        ],
    )
    importer, _mapped, raw = read(path, table("dbc"))
    assert importer.rejected_by_reason["bad_timestamp"] == 4
    assert importer.counters["received"] == 7
    assert [t for t, _ in raw] == [0, 1000, (top + 1) * 10**9 - 1000]
    assert [doc["stamp"] for _, doc in raw] == [
        {"sec": 0, "nsec": 0},
        {"sec": 0, "nsec": 1000},
        {"sec": top, "nsec": 999_999_000},
    ]
    assert importer.counters["reordered"] == 0


def test_equal_times_are_in_order_and_every_frame_back_in_time_is_counted(
    tmp_path: Path,
) -> None:
    frames = accel_frames(5)
    times = ["10.000000", "10.000000", "9.000000", "8.500000", "10.000000"]
    lines = [accel_line(t, f) for t, f in zip(times, frames, strict=True)]
    path = candump(tmp_path / "order.log", lines)
    importer, mapped, raw = read(path, table("dbc"))
    assert importer.counters["reordered"] == 2
    assert [t for t, _ in raw] == [10 * 10**9] * 5
    assert [doc["stamp"]["sec"] for _, doc in raw] == [10, 10, 9, 8, 10]
    assert len(mapped) == 5
    assert importer.describe()[-1] == "2 frames earlier than the one before (kept in file order)"


def test_the_first_unreadable_candump_line_is_described_once(tmp_path: Path) -> None:
    frames = accel_frames(6)
    lines = [accel_line(f"{T0_S}.{k:06d}", f) for k, f in enumerate(frames)]
    lines.insert(2, "hello")
    lines.insert(5, "(1.0) can0 120#zz")
    path = candump(tmp_path / "bad.log", lines)
    importer, mapped, raw = read(path, table("dbc"))
    assert importer.rejected_by_reason == {"unreadable_line": 2}
    assert len(raw) == len(mapped) == 6
    assert importer.events == [
        "bad.log: unreadable line after 2 frames skipped (ValueError: not enough values to "
        "unpack (expected 3, got 1); further ones counted)"
    ]


def test_a_damaged_blf_keeps_the_frames_before_and_says_where(tmp_path: Path) -> None:
    frames = encode("dbc", scenario(1.0))
    path = write(tmp_path / "cut.blf", frames)
    with open(path, "ab") as f:
        f.write(b"NOT AN OBJECT HEADER, JUST JUNK")
    importer, mapped, raw = read(path, table("dbc"))
    assert len(raw) == len(frames) and len(mapped) == 103
    assert importer.rejected_by_reason == {"unreadable": 1}
    assert importer.events == [
        f"cut.blf: unreadable after {len(frames)} frames (BLFParseError: ); "
        "the frames before are kept"
    ]
    # what the codec counted is the importer's too, and the file is released
    assert importer.counters["messages.NAVKF_ACCEL"] == 101
    assert importer.counters["messages.NAVKF_POSITION"] == 2
    assert open_fds_to(path) == []


def test_the_codecs_counters_and_events_are_the_importers_after_the_file(
    tmp_path: Path,
) -> None:
    frames = encode("dronecan", scenario(1.0))
    path = write(tmp_path / "other.log", frames)
    importer, mapped, raw = read(path, {**table("dronecan"), "node_id": 7})
    assert mapped == [] and len(raw) == len(frames)
    n = importer.counters["ignored.node_42"]
    assert n == len(frames) and importer.counters["ignored"] == n
    assert open_fds_to(path) == []
    assert importer.describe() == [
        f"{n} frames read, 0 samples mapped: DroneCAN RawIMU/Fix2 from node 7 on axis up "
        "(attitude auto); stamps from the log's frame times",
        f"ignored: node_42 {n}",
    ]


def test_describe_and_metadata_say_the_mapping_and_the_stamps(tmp_path: Path) -> None:
    frames = encode("dronecan", scenario(1.0))
    path = write(tmp_path / "bus.asc", frames).rename(tmp_path / "BUS.ASC")
    importer, mapped, _ = read(path, {**table("dronecan", "timestamp"), "axis": "down"})
    n_frames = importer.counters["received"]
    assert n_frames == len(frames) and len(mapped) == importer.counters["mapped"] == 101 + 2
    assert importer.describe() == [
        f"{n_frames} frames read, 103 samples mapped: DroneCAN RawIMU/Fix2 from any node on "
        "axis down (attitude auto); stamps from the sensor's timestamps",
    ]
    assert importer.metadata() == {
        "importer": "CanLogImporter",
        "path": str(path),
        "source": "can",
        "format": "asc",
        "protocol": "dronecan",
        "stamps": "sensor",
        "raw_topic": CAN_FRAMES_TOPIC,
    }
    dbc = write(tmp_path / "bus.trc", encode("dbc", scenario(1.0)))
    importer, _, _ = read(dbc, table("dbc"))
    assert importer.describe() == [
        "103 frames read, 103 samples mapped: DBC navkf.dbc (shipped): NAVKF_ACCEL.ACCEL_X, "
        "NAVKF_POSITION.POSITION; stamps from the log's frame times"
    ]
    assert importer.metadata()["format"] == "trc" and importer.metadata()["stamps"] == "log"
    assert importer.metadata()["protocol"] == "dbc"
    user = Path(__file__).with_name("vehicle.dbc")
    mapping = {
        "dbc": str(user),
        "accel": {"message": "VCU_Motion", "signal": "LongAccel"},
        "position": {"message": "GNSS_Track", "signal": "TrackPos", "std_signal": "TrackPosSigma"},
        "stamp_signal": "SensorTime_us",
    }
    with open_importer(dbc, {"driver": "can", **mapping}) as other:
        list(other.records())
        first = other.describe()[0]
    assert first.endswith(
        f"samples mapped: DBC {user}: VCU_Motion.LongAccel, GNSS_Track.TrackPos; "
        "stamps from the sensor's timestamps"
    )


def test_the_source_name_names_the_samples_and_the_errors(tmp_path: Path) -> None:
    path = write(tmp_path / "f.log", encode("dbc", scenario(0.2)))
    plain = CanLogImporter(path)
    samples = [s for _, s in plain.records() if isinstance(s, AccelSample | PositionFix)]
    assert {s.source for s in samples} == {"can"} and len(samples) == 21 + 1
    named = open_importer(path, {"driver": "can", "name": "imu", "bitrate": 250000})
    samples = [s for _, s in named.records() if isinstance(s, AccelSample | PositionFix)]
    assert {s.source for s in samples} == {"imu"} and len(samples) == 21 + 1
    assert named.metadata()["source"] == "imu"
    assert named.options == {"bitrate": 250000}  # as given: recorded in a converted log
    with pytest.raises(ConfigError) as caught:
        open_importer(path, {"driver": "can", "name": "imu", "node_id": 300})
    assert caught.value.problems[0].startswith("sources.imu")


def test_a_fifo_or_a_socket_is_refused_as_a_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fifo = tmp_path / "pipe.log"
    os.mkfifo(fifo)
    with pytest.raises(LogError) as caught:
        CanLogImporter(fifo)
    assert str(caught.value) == f"{fifo}: is a FIFO, not a regular file"
    monkeypatch.chdir(tmp_path)  # a short name: a socket's path is limited to 108 bytes
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.bind("bus.log")
        with pytest.raises(LogError) as caught:
            CanLogImporter("bus.log")
    assert str(caught.value) == "bus.log: cannot open log (No such device or address)"


def test_a_file_python_can_cannot_open_is_named_with_the_readers_complaint(
    tmp_path: Path,
) -> None:
    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"this is not a BLF file at all" * 10)
    with pytest.raises(LogFormatError) as caught:
        list(open_importer(junk, {}).records())
    assert str(caught.value) == (
        f"{junk}: not a readable .blf CAN log (BLFParseError: Unexpected file format)"
    )


def test_closing_part_way_releases_the_file_even_if_the_reader_fails_to_stop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write(tmp_path / "f.log", encode("dbc", scenario(1.0)))
    importer = CanLogImporter(path)
    records = importer.records()
    next(records)
    assert len(open_fds_to(path)) == 1
    importer.close()
    assert open_fds_to(path) == []

    class Failing:
        stopped = 0

        def __iter__(self) -> Iterator[can.Message]:
            yield accel_frames(1)[0]

        def stop(self) -> None:
            Failing.stopped += 1
            raise OSError("the device went away")

    def reader(*_a: Any, **_k: Any) -> Failing:
        return Failing()

    monkeypatch.setattr(can, "LogReader", reader)
    importer = CanLogImporter(path)
    records = importer.records()
    assert isinstance(next(records)[1], RawRecord)
    importer.close()  # does not raise
    assert Failing.stopped == 1
    importer.close()  # once only
    assert Failing.stopped == 1
