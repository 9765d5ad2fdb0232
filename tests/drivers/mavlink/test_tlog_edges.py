"""``.tlog`` at its edges: the reader's resynchronisation and time repair record by record, the
raw JSON of every kind of packet, signing, describe/metadata/rate texts, configuration errors."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import pytest

from navkf.core.samples import AccelSample
from navkf.drivers.importer import RawRecord, open_importer
from navkf.drivers.mavlink.tlog import (
    MAX_GAP_S,
    OUTLIER_S,
    RAW_SCHEMA,
    RAW_TOPIC,
    TlogImporter,
    TlogReader,
    raw_json,
)
from navkf.errors import ConfigError, LogError
from tests.drivers.mavlink.packets import G, Sender, decode

T0_US = 1_700_000_000 * 10**6
MIN_US = 946_684_800 * 10**6  # 2000-01-01: the earliest first time taken for a tlog's
MAX_US = 4_102_444_800 * 10**6  # 2100-01-01: the latest
GAP_US = round(MAX_GAP_S * 1e6)
OUT_US = round(OUTLIER_S * 1e6)


def tlog(path: Path, records: list[tuple[int, bytes]], tail: bytes = b"") -> Path:
    path.write_bytes(b"".join(struct.pack(">Q", t) + p for t, p in records) + tail)
    return path


def imu(s: Sender, k: int) -> bytes:
    return s.highres_imu(1_000_000 + k * 10_000, (0.0, 0.0, -G - 1.0))


def opened(path: Path, table: dict[str, Any] | None = None) -> TlogImporter:
    importer = open_importer(path, table)
    assert isinstance(importer, TlogImporter)
    return importer


def reader_records(path: Path) -> list[tuple[int, bytes, str]]:
    return list(TlogReader(path).records())


def test_a_clean_tlog_is_its_records_with_their_times(tmp_path: Path) -> None:
    s = Sender()
    v1 = Sender(mavlink1=True)
    packets = [imu(s, 0), v1.heartbeat(), imu(s, 1)]
    path = tlog(tmp_path / "a.tlog", [(T0_US + k * 10_000, p) for k, p in enumerate(packets)])
    got = reader_records(path)
    assert got == [((T0_US + k * 10_000) * 1000, p, "") for k, p in enumerate(packets)]
    assert reader_records(tlog(tmp_path / "empty.tlog", [])) == []


def test_the_first_time_must_be_in_this_century_both_ends_included(tmp_path: Path) -> None:
    s = Sender()
    p = imu(s, 0)
    for t_us in (MIN_US, MAX_US):
        assert reader_records(tlog(tmp_path / "in.tlog", [(t_us, p)])) == [(t_us * 1000, p, "")]
    for t_us in (MIN_US - 1, MAX_US + 1):
        path = tlog(tmp_path / "out.tlog", [(t_us, p), (T0_US, p)])
        assert reader_records(path) == [
            (0, struct.pack(">Q", t_us) + p, "garbage"),
            (T0_US * 1000, p, ""),
        ]


def test_a_time_within_three_days_goes_on_a_farther_one_is_garbage(tmp_path: Path) -> None:
    s = Sender()
    a, b, c = imu(s, 0), imu(s, 1), imu(s, 2)
    # exactly MAX_GAP_S later: a record (the clock jumped), not damage; farther: damage
    path = tlog(
        tmp_path / "gap.tlog", [(T0_US, a), (T0_US + GAP_US, b), (T0_US + 2 * GAP_US + 1, c)]
    )
    got = reader_records(path)
    assert got == [
        (T0_US * 1000, a, ""),
        ((T0_US + GAP_US) * 1000, b, ""),
        ((T0_US + GAP_US) * 1000, struct.pack(">Q", T0_US + 2 * GAP_US + 1) + c, "garbage"),
    ]
    back = tlog(tmp_path / "back.tlog", [(T0_US, a), (T0_US - GAP_US, b), (T0_US - GAP_US - 1, c)])
    got = reader_records(back)
    # a clock stepped back: the packet is kept, the log time held at the last one
    assert [(t, r) for t, _, r in got] == [
        (T0_US * 1000, ""),
        (T0_US * 1000, ""),
        (T0_US * 1000, ""),
    ]
    assert TlogReader(back).repaired_times == 0


def test_one_damaged_time_between_two_good_ones_gets_the_previous_time(tmp_path: Path) -> None:
    s = Sender()
    a, b, c, d = (imu(s, k) for k in range(4))
    jump = T0_US + 3600 * 10**6  # an hour off (a flipped byte), the next one back on the line
    reader = TlogReader(
        tlog(tmp_path / "r.tlog", [(T0_US, a), (jump, b), (T0_US + 20_000, c), (T0_US + 30_000, d)])
    )
    got = list(reader.records())
    assert got == [
        (T0_US * 1000, a, ""),
        (T0_US * 1000, b, ""),
        ((T0_US + 20_000) * 1000, c, ""),
        ((T0_US + 30_000) * 1000, d, ""),
    ]
    assert reader.repaired_times == 1


def test_the_outlier_bound_is_inclusive_on_both_records(tmp_path: Path) -> None:
    s = Sender()
    a, b, c = (imu(s, k) for k in range(3))
    # off by exactly OUTLIER_S: not damaged, its own time
    exact = TlogReader(tlog(tmp_path / "e.tlog", [(T0_US, a), (T0_US + OUT_US, b), (T0_US, c)]))
    # (the third goes back: held at the second's time)
    assert [t for t, _, _ in exact.records()] == [T0_US * 1000, *[(T0_US + OUT_US) * 1000] * 2]
    assert exact.repaired_times == 0
    # one µs more, the next record exactly OUTLIER_S from the last good one: repaired
    off = T0_US + OUT_US + 1
    edge = TlogReader(tlog(tmp_path / "f.tlog", [(T0_US, a), (off, b), (T0_US + OUT_US, c)]))
    assert [t for t, _, _ in edge.records()] == [
        T0_US * 1000,
        T0_US * 1000,
        (T0_US + OUT_US) * 1000,
    ]
    assert edge.repaired_times == 1
    # the next record also off the line (a real step of the clock): kept as it is
    step = TlogReader(tlog(tmp_path / "g.tlog", [(T0_US, a), (off, b), (off + OUT_US + 1, c)]))
    assert [t for t, _, _ in step.records()] == [
        T0_US * 1000,
        off * 1000,
        (off + OUT_US + 1) * 1000,
    ]
    assert step.repaired_times == 0
    # a jump off the line backwards is repaired the same (the distance, either way)
    back = TlogReader(
        tlog(tmp_path / "h.tlog", [(T0_US, a), (T0_US - 2 * OUT_US, b), (T0_US + 1, c)])
    )
    assert [t for t, _, _ in back.records()] == [T0_US * 1000, T0_US * 1000, (T0_US + 1) * 1000]
    assert back.repaired_times == 1


def test_a_jump_at_the_end_of_the_file_is_kept_with_its_time(tmp_path: Path) -> None:
    s = Sender()
    a, b = imu(s, 0), imu(s, 1)
    far = T0_US + 2 * OUT_US
    reader = TlogReader(tlog(tmp_path / "end.tlog", [(T0_US, a), (far, b)]))
    assert list(reader.records()) == [(T0_US * 1000, a, ""), (far * 1000, b, "")]
    assert reader.repaired_times == 0
    # the next record's start byte damaged: no rejoining record, the time stays
    c = bytearray(imu(s, 2))
    c[0] = 0x00
    reader = TlogReader(tlog(tmp_path / "bad.tlog", [(T0_US, a), (far, b), (T0_US + 10, bytes(c))]))
    got = list(reader.records())
    assert [(t, r) for t, _, r in got] == [
        (T0_US * 1000, ""),
        (far * 1000, ""),
        (far * 1000, "garbage"),
    ]
    assert reader.repaired_times == 0


def test_a_short_tail_is_truncated_a_longer_one_garbage(tmp_path: Path) -> None:
    s = Sender()
    a = imu(s, 0)
    for tail, reason in (
        (b"\x01" * 7, "truncated"),
        (b"\x01" * 8, "garbage"),
        (b"\x01" * 30, "garbage"),
    ):
        got = reader_records(tlog(tmp_path / "t.tlog", [(T0_US, a)], tail))
        assert got == [(T0_US * 1000, a, ""), (T0_US * 1000, tail, reason)], len(tail)
    # garbage before a good record: the run ends where a plausible record starts
    got = reader_records(
        tlog(tmp_path / "g.tlog", [(T0_US, a)], b"\x02" * 5 + struct.pack(">Q", T0_US + 1) + a)
    )
    assert got == [
        (T0_US * 1000, a, ""),
        (T0_US * 1000, b"\x02" * 5, "garbage"),
        ((T0_US + 1) * 1000, a, ""),
    ]


@pytest.mark.parametrize(
    ("cut", "version"),
    [(1, 2), (2, 2), (3, 2), (1, 1), (2, 1), (-1, 2), (-1, 1)],
)
def test_a_packet_cut_by_the_end_of_the_file_is_truncated(
    tmp_path: Path, cut: int, version: int
) -> None:
    s = Sender(mavlink1=version == 1)
    a, b = imu(s, 0), imu(s, 1)
    kept = b[:cut]
    got = reader_records(tlog(tmp_path / "c.tlog", [(T0_US, a), (T0_US + 1, kept)]))
    assert got == [(T0_US * 1000, a, ""), (T0_US * 1000, kept, "truncated")]


def test_a_signed_packet_is_read_whole_with_its_signature(tmp_path: Path) -> None:
    signed = Sender(key=b"k" * 32, timestamp=1000)
    a, b = imu(signed, 0), imu(signed, 1)
    assert a[2] & 1 and len(a) == 12 + a[1] + 13
    got = reader_records(tlog(tmp_path / "s.tlog", [(T0_US, a), (T0_US + 1, b)]))
    assert got == [(T0_US * 1000, a, ""), ((T0_US + 1) * 1000, b, "")]


def test_a_missing_or_special_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(LogError) as caught:
        TlogReader(tmp_path / "absent.tlog")
    assert (
        str(caught.value)
        == f"{tmp_path / 'absent.tlog'}: cannot open tlog (No such file or directory)"
    )
    with pytest.raises(LogError) as caught:
        TlogImporter(tmp_path)
    assert str(caught.value) == f"{tmp_path}: is a directory, not a regular file"


# -- the raw channel -----------------------------------------------------------------------------
def test_raw_json_of_a_good_a_refused_and_a_bad_packet() -> None:
    s = Sender(system=7, component=9)
    s.mav.seq = 201
    packet = s.highres_imu(1_000, (float("inf"), 0.5, -G))
    msg = decode(packet)
    doc = json.loads(raw_json(msg, packet))
    assert doc == {
        "name": "HIGHRES_IMU",
        "id": 105,
        "system_id": 7,
        "component_id": 9,
        "seq": 201,
        "signed": False,
        "fields": {name: doc["fields"][name] for name in msg._fieldnames},
        "packet": packet.hex(),
    }
    assert doc["fields"]["xacc"] is None and doc["fields"]["yacc"] == 0.5
    assert doc["fields"]["time_usec"] == 1_000
    assert json.loads(raw_json(msg, packet, "unsigned"))["reason"] == "unsigned"
    assert raw_json(None, b"\x01\xab", "garbage") == (
        b'{"name":"BAD_DATA","reason":"garbage","signed":false,"packet":"01ab"}'
    )
    signed = Sender(key=b"k" * 32, timestamp=1000).heartbeat()
    assert json.loads(raw_json(decode(signed), signed))["signed"] is True
    assert set(RAW_SCHEMA["required"]) <= set(doc) and set(doc) <= set(RAW_SCHEMA["properties"])


def test_array_and_text_fields_are_json_lists_and_strings(tmp_path: Path) -> None:
    from navkf.drivers.mavlink import dialect

    s = Sender()
    text = s.pack(dialect.MAVLink_statustext_message(4, b"Arming"))
    cov = [float("nan"), 1.5] + [0.0] * 19
    odo = s.odometry(5, (1.0, 2.0, 3.0), cov)
    path = tlog(tmp_path / "f.tlog", [(T0_US, text), (T0_US + 1, odo)])
    raw = [json.loads(r.data) for _, r in opened(path).records() if type(r) is RawRecord]
    assert raw[0]["name"] == "STATUSTEXT" and raw[0]["fields"]["text"] == "Arming"
    assert raw[1]["fields"]["pose_covariance"] == [None, 1.5] + [0.0] * 19
    assert raw[1]["fields"]["q"] == [1.0, 0.0, 0.0, 0.0]


# -- the importer ------------------------------------------------------------------------------
def imu_log(path: Path, n: int, step_us: int, **kw: Any) -> Path:
    s = Sender()
    recs = [
        (T0_US + k * step_us, s.highres_imu(1_000_000 + k * step_us, (0.0, 0.0, -G)))
        for k in range(n)
    ]
    return tlog(path, recs, **kw)


def test_a_repaired_time_is_counted_and_told(tmp_path: Path) -> None:
    s = Sender()
    recs = [(T0_US + k * 20_000, imu(s, k)) for k in range(5)]
    recs[2] = (T0_US + 3600 * 10**6, recs[2][1])
    importer = opened(tlog(tmp_path / "r.tlog", recs))
    times = [t for t, r in importer.records() if type(r) is AccelSample]
    assert times == [(T0_US + k * 20_000) * 1000 for k in (0, 1, 1, 3, 4)]
    assert importer.counters["repaired_times"] == 1
    assert importer.events[-1] == (
        "1 record(s) with a damaged arrival time got the previous record's "
        "(their packets passed the CRC and were kept)"
    )
    clean = opened(imu_log(tmp_path / "c.tlog", 5, 20_000))
    list(clean.records())
    assert "repaired_times" not in clean.counters
    assert not any("damaged arrival time" in e for e in clean.events)


def test_describe_metadata_and_rates_of_a_short_log(tmp_path: Path) -> None:
    s = Sender()
    v1 = Sender(mavlink1=True)
    recs = [
        (T0_US + k * 20_000, s.highres_imu(1_000_000 + k * 20_000, (0.0, 0.0, -G)))
        for k in range(11)
    ]
    recs.insert(2, (T0_US + 30_000, s.gps_raw_int(1_030_000, 47.0, 8.0, 333.0, v_acc_mm=900)))
    recs.insert(5, (T0_US + 70_000, s.gps_raw_int(1_070_000, 47.0, 8.0, 334.0, v_acc_mm=900)))
    recs.insert(1, (T0_US + 10_000, v1.heartbeat()))
    importer = opened(tlog(tmp_path / "a.tlog", recs), {"name": "fc", "axis": "up"})
    assert isinstance(importer, TlogImporter)
    items = list(importer.records())
    assert sum(type(r) is RawRecord for _, r in items) == 14
    assert importer.counters["received"] == 14 and importer.counters["mapped"] == 13
    assert importer.counters["messages.HIGHRES_IMU"] == 11
    assert importer.counters["messages.GPS_RAW_INT"] == 2
    assert importer.counters["messages.HEARTBEAT"] == 1
    assert importer.rate_hz("accel") == 50.0  # 10 intervals of 20 ms
    assert importer.rate_hz("position") == 25.0  # one of 40 ms
    assert importer.describe() == [
        "14 MAVLink messages of 3 types over 0.2 s (MAVLink 1 and MAVLink 2), system 1",
        "accelerometer: HIGHRES_IMU → 11 samples at 50.0 Hz along 'up'; "
        "attitude: level (none heard)",
        "position aid: GPS_RAW_INT → 2 fixes at 25.0 Hz",
        "messages: HIGHRES_IMU 11, GPS_RAW_INT 2, HEARTBEAT 1",
    ]
    assert importer.metadata() == {
        "importer": "TlogImporter",
        "path": str(tmp_path / "a.tlog"),
        "source": "fc",
        "accel_message": "HIGHRES_IMU",
        "position_message": "GPS_RAW_INT",
        "attitude_message": "level",
        "axis": "up",
        "raw_topic": RAW_TOPIC,
    }
    assert importer.raw_topics[0].topic == RAW_TOPIC
    assert json.loads(importer.raw_topics[0].schema_data) == RAW_SCHEMA
    assert importer.raw_topics[0].schema_name == "navkf.mavlink.Raw"
    assert importer.raw_topics[0].schema_encoding == "jsonschema"


def test_describe_of_an_empty_log_and_rates_of_too_few_samples(tmp_path: Path) -> None:
    importer = opened(tlog(tmp_path / "e.tlog", []))
    assert isinstance(importer, TlogImporter)
    assert list(importer.records()) == []
    assert importer.describe() == [
        "0 MAVLink messages of 0 types over 0.0 s (no MAVLink), system None",
        "accelerometer: none → 0 samples at 0.0 Hz along 'up'; attitude: level (none heard)",
        "position aid: none → 0 fixes at 0.0 Hz",
        "messages: ",
    ]
    meta = importer.metadata()
    assert (meta["accel_message"], meta["position_message"], meta["attitude_message"]) == (
        "",
        "",
        "level",
    )
    assert importer.rate_hz("accel") == 0.0 and importer.rate_hz("position") == 0.0
    one = opened(imu_log(tmp_path / "one.tlog", 1, 10_000))
    list(one.records())
    assert one.rate_hz("accel") == 0.0
    assert one.describe()[1].startswith("accelerometer: HIGHRES_IMU → 1 samples at 0.0 Hz")
    # two samples at the same log time: no span, no rate (not a division by zero)
    s = Sender()
    same = opened(tlog(tmp_path / "same.tlog", [(T0_US, imu(s, 0)), (T0_US, imu(s, 1))]))
    assert sum(type(r) is AccelSample for _, r in same.records()) == 2
    assert same.rate_hz("accel") == 0.0
    two = opened(imu_log(tmp_path / "two.tlog", 2, 20_000))
    list(two.records())
    assert two.rate_hz("accel") == 50.0


def test_a_slow_accelerometer_is_explained_with_the_filter_keys_below_5_hz(tmp_path: Path) -> None:
    tel = (
        "the accelerometer comes at {rate} Hz, a telemetry rate, not the sensor's: the filter "
        "integrates one reading over each gap, so the estimate is poor (stream the IMU at "
        "50-100 Hz: ArduPilot SR0_RAW_SENS, PX4 `mavlink stream -s HIGHRES_IMU -r 100`)"
    )
    slow = opened(imu_log(tmp_path / "slow.tlog", 13, 250_000))
    list(slow.records())
    assert slow.rate_hz("accel") == 4.0
    assert slow.describe()[3] == (
        tel.format(rate="4.0")
        + "; the default filter (100 Hz, 0.2 s accelerometer timeout) would mostly wait for "
        "samples: replay and report run it at this log's rate unless --config has a [filter] "
        "table (`navkf run`: [filter] filter_rate_hz = 4, accel_timeout_s = 2, "
        "max_time_jump_s = 5)"
    )
    ten = opened(imu_log(tmp_path / "ten.tlog", 11, 100_000))
    list(ten.records())
    assert ten.rate_hz("accel") == pytest.approx(10.0)
    assert ten.describe()[3] == tel.format(rate="10.0")
    assert ten.describe()[4].startswith("messages: ")


def test_the_message_list_shows_the_12_commonest_types(tmp_path: Path) -> None:
    from navkf.drivers.mavlink import dialect

    s = Sender()
    others = [  # one each, in no alphabetical order
        s.pack(dialect.MAVLink_system_time_message(0, 0)),
        s.attitude(1, 0.0, 0.0, 0.0),
        s.scaled_imu(1, (0, 0, -1000), "3"),
        s.pack(dialect.MAVLink_statustext_message(6, b"hello")),
        s.heartbeat(),
        s.local_position_ned(1, 0.0, 0.0, 0.0),
        s.raw_imu(1, (0, 0, 0)),
        s.scaled_imu(1, (0, 0, -1000), "2"),
        s.global_position_int(1, 47.0, 8.0, 400.0),
        s.attitude_quaternion(1, (1.0, 0.0, 0.0, 0.0)),
        s.scaled_imu(1, (0, 0, -1000)),
    ]
    base = [imu(s, k) for k in range(3)] + [s.gps_raw_int(1_000, 47.0, 8.0, 1.0)] * 2
    names = sorted(decode(p)._type for p in others)
    for n_types, extra in ((12, []), (13, [s.pack(dialect.MAVLink_timesync_message(1, 2))])):
        packets = base + others[: n_types - 2 - len(extra)] + extra
        importer = opened(
            tlog(tmp_path / f"m{n_types}.tlog", [(T0_US + k, p) for k, p in enumerate(packets)])
        )
        list(importer.records())
        ones = sorted(decode(p)._type for p in packets[5:])
        assert len(ones) == n_types - 2
        shown = ["HIGHRES_IMU 3", "GPS_RAW_INT 2"] + [f"{name} 1" for name in ones[:10]]
        more = ", … 1 more types" if n_types == 13 else ""
        assert importer.describe()[-1] == "messages: " + ", ".join(shown) + more, n_types
    assert len(names) == 11


def test_an_attitude_stream_is_named_in_describe_and_metadata(tmp_path: Path) -> None:
    s = Sender()
    recs = []
    for k in range(5):
        recs.append((T0_US + k * 20_000, s.attitude_quaternion(1 + k * 20, (1.0, 0.0, 0.0, 0.0))))
        recs.append((T0_US + k * 20_000 + 1, imu(s, k)))
    importer = opened(tlog(tmp_path / "att.tlog", recs), {"axis": "down"})
    list(importer.records())
    assert importer.describe()[1].endswith("along 'down'; attitude: ATTITUDE_QUATERNION")
    assert importer.metadata()["attitude_message"] == "ATTITUDE_QUATERNION"
    assert importer.metadata()["axis"] == "down"


def test_signed_logs_keep_the_signed_and_refuse_the_rest(tmp_path: Path) -> None:
    key = b"\x07" * 32
    (tmp_path / "fc.key").write_bytes(key)
    signed = Sender(key=key, timestamp=1_000)
    plain = Sender()
    recs = [(T0_US + k * 20_000, imu(signed, k)) for k in range(4)]
    recs.insert(2, (T0_US + 30_000, plain.highres_imu(1_015_000, (0.0, 0.0, -G - 1.0))))
    recs.insert(3, (T0_US + 30_001, plain.heartbeat()))
    path = tlog(tmp_path / "signed.tlog", recs)
    table = {"signing_key": str(tmp_path / "fc.key"), "allow_unsigned": ["HEARTBEAT"]}
    importer = opened(path, table)
    items = list(importer.records())
    raw = [json.loads(r.data) for _, r in items if type(r) is RawRecord]
    accel = [r for _, r in items if type(r) is AccelSample]
    assert len(accel) == 4 and len(raw) == 6
    assert [d.get("reason") for d in raw] == [None, None, "unsigned", None, None, None]
    assert [d["signed"] for d in raw] == [True, True, False, False, True, True]
    assert raw[2]["name"] == "HIGHRES_IMU" and "fields" in raw[2]
    assert importer.counters["received"] == 6
    assert importer.counters["rejected"] == 1 and importer.rejected_by_reason == {"unsigned": 1}
    assert importer.counters["messages.HIGHRES_IMU"] == 5  # the refused one too
    # without the key nothing is checked
    unchecked = opened(path)
    assert sum(type(r) is AccelSample for _, r in unchecked.records()) == 5
    assert unchecked.counters["rejected"] == 0


def test_damage_is_counted_beside_the_mappers_rejections(tmp_path: Path) -> None:
    s = Sender()
    recs = [(T0_US + k * 20_000, imu(s, k)) for k in range(6)]
    bad = bytearray(recs[3][1])
    bad[-1] ^= 0xFF
    recs[3] = (recs[3][0], bytes(bad))
    importer = opened(tlog(tmp_path / "d.tlog", recs, b"\x01" * 9))
    items = list(importer.records())
    assert sum(type(r) is AccelSample for _, r in items) == 5
    assert dict(importer.rejected_by_reason) == {"bad_crc": 1, "garbage": 1}
    assert importer.counters["rejected"] == 2 and importer.counters["received"] == 5
    raw = [json.loads(r.data) for _, r in items if type(r) is RawRecord]
    bad_raw = [d for d in raw if d["name"] == "BAD_DATA"]
    assert [(d["name"], d["reason"]) for d in bad_raw] == [
        ("BAD_DATA", "bad_crc"),
        ("BAD_DATA", "garbage"),
    ]
    assert bad_raw[-1]["packet"] == "01" * 9
    assert [t for t, r in items if type(r) is RawRecord][-1] == (T0_US + 100_000) * 1000


def test_url_and_baud_are_replaced_by_the_file_and_bad_options_refused(tmp_path: Path) -> None:
    path = imu_log(tmp_path / "u.tlog", 3, 20_000)
    importer = opened(path, {"url": "udpin:0.0.0.0:14550", "baud": 57600, "name": "fc"})
    assert sum(type(r) is AccelSample for _, r in importer.records()) == 3
    assert importer.options == {"url": "udpin:0.0.0.0:14550", "baud": 57600}
    with pytest.raises(ConfigError) as caught:
        opened(path, {"name": "fc", "axis": "sideways"})
    assert caught.value.problems and all(p.startswith("sources.fc") for p in caught.value.problems)


def test_the_next_record_is_judged_against_the_last_time_not_the_century(tmp_path: Path) -> None:
    """At the end of 2099 a record rejoining the line after one damaged time can be past 2100."""
    s = Sender()
    a, b, c = (imu(s, k) for k in range(3))
    last = MAX_US - 10 * 10**6
    reader = TlogReader(
        tlog(tmp_path / "y.tlog", [(last, a), (last + 7200 * 10**6, b), (MAX_US + 10 * 10**6, c)])
    )
    assert [t for t, _, _ in reader.records()] == [
        last * 1000,
        last * 1000,
        (MAX_US + 10 * 10**6) * 1000,
    ]
    assert reader.repaired_times == 1
    # a next record just past OUTLIER_S from the last time does not rejoin it: no repair
    far = T0_US + 2 * OUT_US
    reader = TlogReader(tlog(tmp_path / "z.tlog", [(T0_US, a), (far, b), (T0_US + OUT_US + 1, c)]))
    assert [t for t, _, _ in reader.records()] == [T0_US * 1000, far * 1000, far * 1000]
    assert reader.repaired_times == 0


def test_a_garbage_run_ends_at_the_first_plausible_record_and_starts_after_the_last(
    tmp_path: Path,
) -> None:
    s = Sender()
    a, b = imu(s, 0), imu(s, 1)
    # one stray byte before a record: the record is found right after it
    got = reader_records(
        tlog(tmp_path / "one.tlog", [(T0_US, a)], b"\x00" + struct.pack(">Q", T0_US + 5) + b)
    )
    assert got == [
        (T0_US * 1000, a, ""),
        (T0_US * 1000, b"\x00", "garbage"),
        ((T0_US + 5) * 1000, b, ""),
    ]
    # after garbage, a record four days on is not plausible either: one run to the end
    late = struct.pack(">Q", T0_US + 4 * 24 * 3600 * 10**6) + b
    got = reader_records(tlog(tmp_path / "late.tlog", [(T0_US, a)], b"\x03" * 3 + late))
    assert got == [(T0_US * 1000, a, ""), (T0_US * 1000, b"\x03" * 3 + late, "garbage")]
    # a record whose time lost its first byte: the last byte of the packet before (here 0x00)
    # is not borrowed to make a time of it
    for seq in range(256):
        s.mav.seq = seq
        ends_in_zero = imu(s, 0)
        if ends_in_zero[-1] == 0:
            break
    assert ends_in_zero[-1] == 0
    cut = struct.pack(">Q", T0_US + 10_000)[1:] + b
    got = reader_records(tlog(tmp_path / "cut.tlog", [(T0_US, ends_in_zero)], cut))
    assert got == [(T0_US * 1000, ends_in_zero, ""), (T0_US * 1000, cut, "garbage")]


def test_signed_packets_ahead_of_the_log_time_are_future_and_each_stream_has_its_own_clock(
    tmp_path: Path,
) -> None:
    from navkf.drivers.mavlink.signing import signing_timestamp

    key = b"\x09" * 32
    (tmp_path / "fc.key").write_bytes(key)
    now = signing_timestamp(T0_US * 1000)
    ahead = Sender(key=key, timestamp=now + 61 * 100_000)  # 61 s ahead of the log's time
    ok = Sender(key=key, timestamp=now - 100)
    other = Sender(system=2, key=key, timestamp=now - 50_000)  # its own, older clock
    camera = Sender(component=100, key=key, timestamp=now - 40_000)  # another component's
    recs = [(T0_US, imu(ahead, 0)), (T0_US + 1, imu(ok, 1))]
    recs += [(T0_US + 2 + k, imu(other if k % 2 else ok, 2 + k)) for k in range(4)]
    recs.append((T0_US + 10, camera.heartbeat()))
    importer = opened(tlog(tmp_path / "f.tlog", recs), {"signing_key": str(tmp_path / "fc.key")})
    items = list(importer.records())
    reasons = [json.loads(r.data).get("reason") for _, r in items if type(r) is RawRecord]
    assert reasons == ["future", None, None, None, None, None, None]
    # system 2's older clock is not a replay of system 1's: accepted, then set aside by the
    # mapper (not the vehicle followed)
    assert dict(importer.rejected_by_reason) == {"future": 1, "other_system": 2}
    assert importer.counters["received"] == 7


def test_an_allowed_unsigned_stream_does_not_choose_the_vehicle(tmp_path: Path) -> None:
    key = b"\x0a" * 32
    (tmp_path / "fc.key").write_bytes(key)
    unsigned = Sender(system=2)
    signed = Sender(system=1, key=key, timestamp=1_000)
    recs = [(T0_US + k * 20_000, imu(unsigned, k)) for k in range(3)]
    recs += [(T0_US + 60_000 + k * 20_000, imu(signed, k)) for k in range(3)]
    table = {"signing_key": str(tmp_path / "fc.key"), "allow_unsigned": ["HIGHRES_IMU"]}
    importer = opened(tlog(tmp_path / "v.tlog", recs), table)
    accel = [r for _, r in importer.records() if type(r) is AccelSample]
    assert importer.mapper.system_id == 1 and len(accel) == 3
    assert importer.events[0] == (
        "mavlink: following MAVLink system 1 (the first signed sensor stream heard)"
    )


def test_the_mappers_rejections_add_to_the_damage(tmp_path: Path) -> None:
    s = Sender()
    recs = [(T0_US + k * 20_000, imu(s, k)) for k in range(6)]
    recs[4] = (recs[4][0], imu(s, 0))  # its sensor time goes back: the mapper refuses it
    importer = opened(tlog(tmp_path / "m.tlog", recs, b"\x01" * 9))
    assert sum(type(r) is AccelSample for _, r in importer.records()) == 5
    assert dict(importer.rejected_by_reason) == {"time_backwards": 1, "garbage": 1}
    assert importer.counters["rejected"] == 2 and importer.counters["mapped"] == 5


def test_a_tlog_starting_with_damage_spans_from_its_first_good_record(tmp_path: Path) -> None:
    path = imu_log(tmp_path / "g.tlog", 11, 20_000)
    path.write_bytes(b"\x55" * 12 + path.read_bytes())  # junk before the first record
    importer = opened(path)
    items = list(importer.records())
    assert sum(type(r) is AccelSample for _, r in items) == 11
    assert importer.rejected_by_reason == {"garbage": 1}
    assert (
        importer.describe()[0] == "11 MAVLink messages of 1 types over 0.2 s (MAVLink 2), system 1"
    )
    assert items[0][0] == 0  # the junk has no time of its own: before the first record's


def test_every_repaired_time_is_counted(tmp_path: Path) -> None:
    s = Sender()
    recs = [(T0_US + k * 20_000, imu(s, k)) for k in range(8)]
    for k in (2, 5):
        recs[k] = (T0_US + 7200 * 10**6, recs[k][1])
    importer = opened(tlog(tmp_path / "r2.tlog", recs))
    list(importer.records())
    assert importer.counters["repaired_times"] == 2
    assert importer.events[-1].startswith("2 record(s) with a damaged arrival time")


def test_a_bad_packet_costs_only_itself_and_every_raw_record_is_on_the_raw_topic(
    tmp_path: Path,
) -> None:
    key = b"\x0b" * 32
    (tmp_path / "fc.key").write_bytes(key)
    s = Sender(key=key, timestamp=1_000)
    recs = [(T0_US + k * 20_000, imu(s, k)) for k in range(6)]
    bad = bytearray(recs[2][1])
    bad[-20] = 0xFD  # a start byte inside a packet that fails its CRC
    recs[2] = (recs[2][0], bytes(bad))
    recs.insert(4, (T0_US + 70_000, imu(Sender(), 9)))  # unsigned: refused
    table = {"signing_key": str(tmp_path / "fc.key")}
    importer = opened(tlog(tmp_path / "b.tlog", recs, b"\x01" * 9), table)
    items = list(importer.records())
    assert sum(type(r) is AccelSample for _, r in items) == 5
    assert dict(importer.rejected_by_reason) == {"bad_crc": 1, "unsigned": 1, "garbage": 1}
    raw = [r for _, r in items if type(r) is RawRecord]
    assert len(raw) == 8 and {r.topic for r in raw} == {RAW_TOPIC}
    # the refused packet counts in its type's breakdown, by reason
    assert importer.mapper.messages["HIGHRES_IMU"]["rejected.unsigned"] == 1


def test_a_stream_link_tail_never_joins_two_records(tmp_path: Path) -> None:
    s = Sender()
    recs = [(T0_US + k * 20_000, imu(s, k)) for k in range(6)]
    bad = bytearray(recs[2][1])
    bad[-5] = 0xFD  # a bad CRC, and a start byte claiming bytes of the next record
    recs[2] = (recs[2][0], bytes(bad))
    importer = opened(tlog(tmp_path / "t.tlog", recs))
    assert sum(type(r) is AccelSample for _, r in importer.records()) == 5
    assert dict(importer.rejected_by_reason) == {"bad_crc": 1}


def test_the_importers_own_defaults_and_refusals(tmp_path: Path) -> None:
    path = imu_log(tmp_path / "d.tlog", 3, 20_000)
    plain = TlogImporter(path)
    # before reading: nothing read, nothing over no time
    assert (
        plain.describe()[0] == "0 MAVLink messages of 0 types over 0.0 s (no MAVLink), system None"
    )
    accel = [r for _, r in plain.records() if type(r) is AccelSample]
    assert {a.source for a in accel} == {"mavlink"} and len(accel) == 3
    # a tlog has no baud rate: any value is ignored, even one a serial link refuses
    with opened(path, {"baud": 1}) as ignored:
        assert sum(type(r) is AccelSample for _, r in ignored.records()) == 3
    with pytest.raises(ConfigError) as caught:
        opened(path, {"name": "fc", "bogus": 1})
    assert len(caught.value.problems) == 1
    assert caught.value.problems[0].startswith("sources.fc.bogus: unknown key (known: ")
    with pytest.raises(ConfigError) as caught:
        opened(path, {"name": "fc", "axis": "sideways"})
    assert caught.value.problems == [
        "sources.fc.axis: expected one of ['up', 'down', 'north', 'east', 'body_x', 'body_y', "
        "'body_z'], got 'sideways'"
    ]


def test_a_length_byte_grown_over_the_next_packet_costs_only_the_first(tmp_path: Path) -> None:
    s = Sender()
    a, b, c = imu(s, 0), imu(s, 1), imu(s, 2)
    grown = bytearray(a)
    grown[1] += len(b)  # the record (from its header) now holds a and b: a fails its CRC
    importer = opened(tlog(tmp_path / "l.tlog", [(T0_US, bytes(grown) + b), (T0_US + 20_000, c)]))
    items = list(importer.records())
    accel = [r for _, r in items if type(r) is AccelSample]
    assert len(accel) == 2  # b, found inside the refused frame, and c
    assert dict(importer.rejected_by_reason) == {"bad_crc": 1}
