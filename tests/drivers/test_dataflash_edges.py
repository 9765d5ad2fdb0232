"""The DataFlash importer on small hand-built ``.bin`` files: every record's fate is known.

Files are packed with :class:`tests.drivers.test_dataflash.DataflashWriter` (the binary
format from its description, ArduPilot 4.x record definitions); each test writes a few
records and checks the importer's whole output — samples, raw copies, log times, counters,
events — against values worked out here.
"""

from __future__ import annotations

import contextlib
import os
import struct
from pathlib import Path
from typing import Any

import orjson
import pytest

os.environ.setdefault("MAVLINK20", "1")

from navkf.core.samples import AccelSample, PositionFix, VelocityFix
from navkf.drivers.axis import G_MPS2
from navkf.drivers.dataflash import DataflashImporter, DataflashOptions, _time_column
from navkf.drivers.importer import RawRecord
from navkf.errors import ConfigError, LogFormatError
from tests.drivers.test_dataflash import FORMATS, HEADER, DataflashWriter

US = 1_000  # ns per µs
EXTRA = {  # other record types of an ArduPilot 4.x log
    "PARM": (64, "QNf", "TimeUS,Name,Value"),
    "MSG": (91, "QZ", "TimeUS,Message"),
    "XKF1": (170, "QBff", "TimeUS,C,PN,PD"),
    "RCIN": (65, "QHH", "TimeUS,C1,C2"),
    "FMTU": (177, "QBNN", "TimeUS,FmtType,UnitIds,MultIds"),
}


def writer(*names: str) -> DataflashWriter:
    w = DataflashWriter()
    for name in names:
        w.declare(name, *(FORMATS.get(name) or EXTRA[name]))
    return w


def imu(w: DataflashWriter, t_us: int, i: int, f: tuple[float, float, float]) -> None:
    w.write("IMU", t_us, i, 0.0, 0.0, 0.0, *f, 0, 0, 25.0, 1, 1, 1000, 1000)


def att(w: DataflashWriter, t_us: int, roll: float, pitch: float, yaw: float) -> None:
    cd = (round(roll * 100), round(pitch * 100), round(yaw * 100) % 36000)
    w.write("ATT", t_us, cd[0], cd[0], cd[1], cd[1], cd[2], cd[2], 0, 0, 1)


def gps(
    w: DataflashWriter, t_us: int, i: int, status: int, alt_m: float, vz: float = 0.0,
    lat: float = -35.0, lng: float = 149.0,
) -> None:  # fmt: skip
    w.write("GPS", t_us, i, status, 0, 2300, 14, 80, round(lat * 1e7), round(lng * 1e7),
            round(alt_m * 100), 0.0, 0.0, vz, 0.0, 1)  # fmt: skip


def gpa(w: DataflashWriter, t_us: int, i: int, vacc: float, hacc: float, sacc: float) -> None:
    w.write("GPA", t_us, i, 90, round(hacc * 100), round(vacc * 100), round(sacc * 100), 0.0, 1,
            t_us // 1000, 0, 0)  # fmt: skip


def baro(w: DataflashWriter, t_us: int, i: int, alt_m: float) -> None:
    w.write("BARO", t_us, i, alt_m, 95000.0, 2500, 0.0, t_us // 1000, 0.0, 25.0, 1)


def save(w: DataflashWriter, path: Path) -> Path:
    path.write_bytes(bytes(w.data))
    return path


def read(path: Path, **options: Any) -> tuple[DataflashImporter, list[tuple[int, Any]]]:
    imp = DataflashImporter(path, **options)
    return imp, list(imp.records())


def samples(records: list[tuple[int, Any]]) -> list[tuple[int, Any]]:
    return [(t, s) for t, s in records if type(s) is not RawRecord]


def raw(records: list[tuple[int, Any]]) -> list[tuple[int, str, dict[str, Any]]]:
    return [(t, s.topic, orjson.loads(s.data)) for t, s in records if type(s) is RawRecord]


REST = (0.0, 0.0, -G_MPS2)  # a level accelerometer at rest
NO_ATTITUDE = (
    "no attitude in the log: the vehicle is taken as level "
    "(the vertical then reads G·(1 - cos tilt) too little when tilted)"
)


def scenario(path: Path) -> Path:
    """Every path of ``records``: instances, GPS/GPA pairing, a time going back, PARM, MSG."""
    w = writer("IMU", "ATT", "GPS", "GPA", "BARO", "PARM", "MSG", "XKF1", "RCIN")
    w.write("PARM", 500, b"RATE_RLL_P", 0.25)
    w.write("PARM", 600, b"EK3_ALT_M_NSE", 3.0)
    att(w, 1000, 0.0, 0.0, 0.0)
    imu(w, 1000, 0, (0.0, 0.0, -G_MPS2 - 1.0))  # 1 m/s² up
    imu(w, 1000, 1, (0.0, 0.0, -G_MPS2 + 5.0))  # another instance: not mapped
    gpa(w, 1500, 1, 9.0, 9.0, 9.0)  # another instance's GPA: not this receiver's accuracy
    gps(w, 2000, 0, 3, 100.0, vz=0.5)
    gpa(w, 2000, 0, 1.5, 1.2, 0.3)
    gps(w, 3000, 0, 2, 100.5)  # a 2-D fix: rejected
    gps(w, 4000, 0, 3, 101.0, vz=-1.0)  # no GPA follows: the last accuracy
    baro(w, 3500, 0, 50.0)  # written late: its time is before the last record's
    baro(w, 5000, 1, 60.0)  # another instance
    w.write("XKF1", 5000, 0, 1.0, -2.0)
    w.write("RCIN", 5000, 1500, 1500)
    w.write("MSG", 5500, b"Frame: QUAD")
    gps(w, 6000, 1, 3, 200.0)  # the other receiver
    gps(w, 7000, 0, 3, 102.0, vz=0.25)  # the file ends: flushed with the last accuracy
    return save(w, path)


def test_every_record_of_a_small_log_goes_where_it_should(tmp_path: Path) -> None:
    imp, records = read(scenario(tmp_path / "s.bin"))
    assert imp.aids == ("gps", "baro", "gps_velocity")
    assert samples(records) == [
        (1000 * US, AccelSample(1000 * US, pytest.approx(1.0, abs=1e-5), "dataflash")),  # type: ignore[arg-type]
        (2000 * US, PositionFix(2000 * US, 100.0, 1.5, "dataflash")),
        (2000 * US, VelocityFix(2000 * US, -0.5, 0.3, "dataflash")),
        (4000 * US, PositionFix(4000 * US, 101.0, 1.5, "dataflash")),
        (4000 * US, VelocityFix(4000 * US, 1.0, 0.3, "dataflash")),
        (4000 * US, PositionFix(3500 * US, 50.0, 2.0, "dataflash", "baro")),
        (7000 * US, PositionFix(7000 * US, 102.0, 1.5, "dataflash")),
        (7000 * US, VelocityFix(7000 * US, -0.25, 0.3, "dataflash")),
    ]
    assert imp.rejected_by_reason == {"no_3d_fix": 1} and imp.counters["rejected"] == 1
    got_raw = raw(records)
    assert [(t, topic) for t, topic, _ in got_raw] == [
        (1000 * US, "/dataflash/ATT"),
        (1000 * US, "/dataflash/IMU"),
        (1000 * US, "/dataflash/IMU"),
        (1500 * US, "/dataflash/GPA"),
        (2000 * US, "/dataflash/GPS"),
        (2000 * US, "/dataflash/GPA"),
        (3000 * US, "/dataflash/GPS"),
        (4000 * US, "/dataflash/GPS"),
        (4000 * US, "/dataflash/BARO"),
        (5000 * US, "/dataflash/BARO"),
        (5000 * US, "/dataflash/XKF1"),  # the autopilot's estimate, copied
        (5500 * US, "/dataflash/MSG"),  # RCIN is not read: not copied
        (6000 * US, "/dataflash/GPS"),
        (7000 * US, "/dataflash/GPS"),
    ]
    assert got_raw[3][2] == {
        "TimeUS": 1500, "I": 1, "VDop": 0.9, "HAcc": 9.0, "VAcc": 9.0, "SAcc": 9.0,
        "YAcc": 0.0, "VV": 1, "SMS": 1, "Delta": 0, "Und": 0,
    }  # fmt: skip
    assert got_raw[11][2] == {"TimeUS": 5500, "Message": "Frame: QUAD"}
    assert [t for t, _ in records] == sorted(t for t, _ in records)
    assert imp.parameters == {"RATE_RLL_P": 0.25, "EK3_ALT_M_NSE": 3.0}
    assert {t.topic for t in imp.raw_topics} == {
        f"/dataflash/{n}" for n in ("ATT", "IMU", "GPS", "GPA", "BARO", "XKF1", "MSG")
    }
    assert imp.counters["received"] == 27 and imp.counters["messages.FMT"] == 10
    assert imp.counters["messages.GPS"] == 5 and imp.counters["messages.PARM"] == 2
    assert imp.counters["mapped"] == 8
    assert imp.counters["corrupt_bytes"] == imp.counters["truncated_bytes"] == 0
    assert imp.events == [] and imp.damage == []


def test_instances_chosen_by_option(tmp_path: Path) -> None:
    path = scenario(tmp_path / "s.bin")
    imp, records = read(path, imu_instance=1, gps_instance=1, baro_instance=1)
    assert samples(records) == [
        (1000 * US, AccelSample(1000 * US, pytest.approx(-5.0, abs=1e-5), "dataflash")),  # type: ignore[arg-type]
        (5000 * US, PositionFix(5000 * US, 60.0, 2.0, "dataflash", "baro")),
        # GPA instance 1 (9 m) is followed by GPA 0: this fix goes with the last one seen
        (6000 * US, PositionFix(6000 * US, 200.0, 9.0, "dataflash")),
        (6000 * US, VelocityFix(6000 * US, -0.0, 9.0, "dataflash")),
    ]
    assert imp.mapping == {
        "accel": "IMU[1]",
        "attitude": "ATT",
        "gps": "GPS[1].Alt (+GPA.VAcc)",
        "baro": "BARO[1].Alt",
        "gps_velocity": "GPS[1].VZ (+GPA.SAcc)",
    }
    for name in ("imu_instance", "gps_instance", "baro_instance"):
        DataflashOptions(**{name: 2})  # type: ignore[arg-type]
        for bad in (-1, 3):
            with pytest.raises(ValueError) as info:
                DataflashOptions(**{name: bad})  # type: ignore[arg-type]
            assert str(info.value) == f"{name} must be 0, 1 or 2, got {bad}"
    with pytest.raises(ConfigError, match="gps_instance must be 0, 1 or 2, got 3"):
        DataflashImporter(path, gps_instance=3)


def test_the_aid_option_limits_what_is_mapped_and_copied(tmp_path: Path) -> None:
    path = scenario(tmp_path / "s.bin")
    imp, records = read(path, aid="baro")
    assert [s for _, s in samples(records) if type(s) is not AccelSample] == [
        PositionFix(3500 * US, 50.0, 2.0, "dataflash", "baro")
    ]
    assert {t.topic for t in imp.raw_topics} == {
        f"/dataflash/{n}" for n in ("ATT", "IMU", "BARO", "XKF1", "MSG")
    }  # GPS/GPA neither used nor copied
    assert imp.mapping == {"accel": "IMU[0]", "attitude": "ATT", "baro": "BARO[0].Alt"}
    imp, records = read(path, aid="gps_velocity")
    assert [s for _, s in samples(records) if type(s) is not AccelSample] == [
        VelocityFix(2000 * US, -0.5, 0.3, "dataflash"),
        VelocityFix(4000 * US, 1.0, 0.3, "dataflash"),
        VelocityFix(7000 * US, -0.25, 0.3, "dataflash"),
    ]
    assert "/dataflash/BARO" not in {t.topic for t in imp.raw_topics}
    imp, records = read(path, aid="gps", axis="down")
    assert [s.position_m for _, s in samples(records) if type(s) is PositionFix] == [
        -100.0, -101.0, -102.0
    ]  # fmt: skip
    assert imp.mapping["gps"] == "GPS[0].Alt (+GPA.VAcc)"
    imp, records = read(path, axis="north")
    north = [s for _, s in samples(records) if type(s) is PositionFix]
    assert [(s.position_m, s.std_m) for s in north] == [(0.0, 1.2), (0.0, 1.2), (0.0, 1.2)]
    assert imp.events == ["line_origin set to the first fix: [-35.0000000, 149.0000000]"]
    assert imp.mapping["gps"] == "GPS[0].Lat/Lng (+GPA.HAcc)" and imp.aids == ("gps",)


def test_raw_none_and_all(tmp_path: Path) -> None:
    path = scenario(tmp_path / "s.bin")
    imp, records = read(path, raw="none")
    assert imp.raw_topics == () and raw(records) == []
    assert len(samples(records)) == 8
    imp, records = read(path, raw="all")
    names = {"ATT", "IMU", "GPS", "GPA", "BARO", "XKF1", "MSG", "RCIN"}  # not FMT, not PARM
    assert {t.topic for t in imp.raw_topics} == {f"/dataflash/{n}" for n in names}
    assert {topic for _, topic, _ in raw(records)} == {f"/dataflash/{n}" for n in names}
    assert len(raw(records)) == 15


def test_describe_and_metadata(tmp_path: Path) -> None:
    imp, _ = read(scenario(tmp_path / "s.bin"), position_std_m=3.0)
    assert imp.describe() == [
        "ArduPilot DataFlash: ATT 1, BARO 2, FMT 10, GPA 2, GPS 5, IMU 2, MSG 1, PARM 2, RCIN 1, "
        "XKF1 1",
        "mapped: accel <- IMU[0], attitude <- ATT, gps <- GPS[0].Alt (+GPA.VAcc), "
        "baro <- BARO[0].Alt, gps_velocity <- GPS[0].VZ (+GPA.SAcc); axis up",
    ]
    meta = imp.metadata()
    assert meta["importer"] == "DataflashImporter" and meta["source"] == "dataflash"
    assert meta["format"] == "ardupilot_dataflash"
    options = orjson.loads(meta["options"])
    assert options["position_std_m"] == 3.0 and options["imu_instance"] == 0
    assert options["attitude_message"] == "auto" and options["velocity_std_mps"] == 0.7
    assert orjson.loads(meta["mapping"]) == imp.mapping
    assert orjson.loads(meta["parameters"]) == {"RATE_RLL_P": 0.25, "EK3_ALT_M_NSE": 3.0}
    assert (meta["corrupt_bytes"], meta["truncated_bytes"]) == ("0", "0")
    imp.close()
    imp.close()  # twice: harmless


def test_attitude_message_choice(tmp_path: Path) -> None:
    w = writer("IMU", "ATT")
    w.declare("AHR2", 212, "QccCfLLffff", "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q4")
    att(w, 1000, 0.0, 0.0, 0.0)  # ATT: level
    w.write("AHR2", 1000, 0, 9000, 0, 0.0, 0, 0, 1.0, 0.0, 0.0, 0.0)  # AHR2: pitched 90° up
    imu(w, 2000, 0, (G_MPS2, 0.0, 0.0))  # nose up at rest: 1 g along body x
    path = save(w, tmp_path / "a.bin")

    def accel(**options: Any) -> list[float]:
        return [s.accel_mps2 for _, s in read(path, **options)[1] if type(s) is AccelSample]

    assert read(path)[0].mapping["attitude"] == "ATT"
    # taken as level (ATT), 1 g along body x is no support: free fall, -G on the vertical
    assert accel(attitude_message="ATT") == [pytest.approx(-G_MPS2, abs=1e-4)]
    assert accel(attitude_message="AHR2") == [pytest.approx(0.0, abs=1e-4)]  # nose up: at rest
    assert accel() == [pytest.approx(-G_MPS2, abs=1e-4)]  # auto: ATT first
    assert read(path, attitude_message="AHR2")[0].mapping["attitude"] == "AHR2"
    imp, _ = read(path, attitude="level")
    assert imp.mapping["attitude"] == "level" and imp.attitude_name == ""
    assert imp.events == [
        "attitude = 'level': the vehicle is taken as level",
        "no GPS records in the log",
    ]
    # asked for a message the log does not have: level, said
    w = writer("IMU", "ATT")
    att(w, 1000, 0.0, 0.0, 0.0)
    imu(w, 1000, 0, REST)
    no_ahr2 = save(w, tmp_path / "b.bin")
    imp = DataflashImporter(no_ahr2, attitude_message="AHR2")
    assert imp.mapping["attitude"] == "AHR2" and imp.mapper.level
    assert any(e.startswith("no attitude in the log") for e in imp.events)


def test_a_damaged_format_makes_only_its_type_unreadable(tmp_path: Path) -> None:
    w = writer("IMU", "ATT", "GPA", "BARO")
    t, f, _ = FORMATS["GPS"]
    w.declare("GPS", t, f, "TimeUS,I,Stauus,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U")
    att(w, 1000, 0.0, 0.0, 0.0)
    imu(w, 1000, 0, REST)
    gps(w, 2000, 0, 3, 100.0)
    gps(w, 3000, 0, 3, 101.0)
    gpa(w, 3000, 0, 2.5, 1.2, 0.3)
    baro(w, 3000, 0, 40.0)
    imp, records = read(save(w, tmp_path / "d.bin"))
    assert imp.damage == [
        "FMT of GPS damaged: no column Status (columns: TimeUS,I,Stauus,GMS,GWk,NSats,HDop,Lat,"
        "Lng,Alt,Spd,GCrs,VZ,Yaw,U); its 2 records are not used"
    ]
    assert imp.rejected_by_reason == {"damaged_format": 2}
    assert imp.aids == ("baro",)  # GPS cannot be read: neither its fixes nor its velocity
    assert [type(s).__name__ for _, s in samples(records)] == ["AccelSample", "PositionFix"]
    assert "/dataflash/GPS" in {t.topic for t in imp.raw_topics}  # declared, copied nothing
    assert "/dataflash/GPS" not in {topic for _, topic, _ in raw(records)}
    assert imp.events == []  # the GPS records are there: no "no GPS records"


def test_a_format_whose_columns_do_not_match_its_fields(tmp_path: Path) -> None:
    w = writer("IMU", "GPS", "GPA")
    w.declare("ATT", 201, "QccccCCCCB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")
    w.declare("AHR2", 212, "QccCfLLffff", "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q3")
    att(w, 1000, 30.0, 0.0, 0.0)
    w.write("AHR2", 1000, 3000, 0, 0, 0.0, 0, 0, 1.0, 0.0, 0.0, 0.0)
    imu(w, 1000, 0, REST)
    imp, records = read(save(w, tmp_path / "d.bin"))
    assert imp.damage == [
        "FMT of AHR2 damaged: its FMT lists 11 columns for 11 fields "
        "(TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q3); its 1 records are not used",
        "FMT of ATT damaged: its FMT lists 7 columns for 10 fields "
        "(TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw); its 1 records are not used",
    ]
    # no usable attitude: level, and said so
    assert imp.attitude_name == "" and imp.mapping["attitude"] == "level"
    assert imp.events[0].startswith("no attitude in the log")
    assert [s.accel_mps2 for _, s in samples(records)] == [pytest.approx(0.0, abs=1e-5)]
    assert imp.rejected_by_reason == {"damaged_format": 2}


def test_gps_velocity_and_its_sigma_need_their_columns(tmp_path: Path) -> None:
    w = writer("IMU", "ATT")
    w.declare("GPS", 202, "QBBIHBcLLe", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt")
    w.declare("GPA", 203, "QBCCC", "TimeUS,I,VDop,HAcc,VAcc")
    att(w, 1000, 0.0, 0.0, 0.0)
    imu(w, 1000, 0, REST)
    w.write("GPS", 2000, 0, 3, 0, 2300, 14, 80, 0, 0, 12345)
    w.write("GPA", 2000, 0, 90, 120, 250)
    imp, records = read(save(w, tmp_path / "v.bin"))
    assert imp.aids == ("gps",)  # no VZ column: no velocity aid
    assert [s for _, s in samples(records)][1:] == [
        PositionFix(2000 * US, 123.45, 2.5, "dataflash")
    ]
    imp, records = read(save(w, tmp_path / "v.bin"), aid=["gps", "gps_velocity"])
    assert imp.aids == ("gps",)
    assert imp.events == ["aid 'gps_velocity' asked for, but the log has none"]
    w2 = writer("IMU", "ATT", "GPS")
    w2.declare("GPA", 203, "QBCCC", "TimeUS,I,VDop,HAcc,VAcc")  # no SAcc: velocity_std_mps
    w2.declare("IMU", *FORMATS["IMU"])
    att(w2, 1000, 0.0, 0.0, 0.0)
    imu(w2, 1000, 0, REST)
    gps(w2, 2000, 0, 3, 10.0, vz=2.0)
    w2.write("GPA", 2000, 0, 90, 120, 250)
    imp, records = read(save(w2, tmp_path / "w.bin"), aid="gps_velocity", velocity_std_mps=0.9)
    assert imp.aids == ("gps_velocity",) and imp.events == []
    assert samples(records)[1:] == [(2000 * US, VelocityFix(2000 * US, -2.0, 0.9, "dataflash"))]
    assert imp.counters["velocity_std_default"] == 1


def test_no_gps_is_said_only_when_gps_is_wanted(tmp_path: Path) -> None:
    w = writer("IMU", "ATT", "BARO")
    att(w, 1000, 0.0, 0.0, 0.0)
    imu(w, 1000, 0, REST)
    baro(w, 1000, 0, 5.0)
    path = save(w, tmp_path / "n.bin")
    assert DataflashImporter(path).events == ["no GPS records in the log"]
    assert DataflashImporter(path, aid="baro").events == []
    assert DataflashImporter(path, aid=["baro", "gps"]).events == [
        "aid 'gps' asked for, but the log has none",
        "no GPS records in the log",
    ]
    # a GPS format but no GPS record: absent too
    w = writer("IMU", "ATT", "GPS")
    imu(w, 1000, 0, REST)
    imp = DataflashImporter(save(w, tmp_path / "m.bin"))
    assert imp.aids == () and imp.present == {"FMT", "IMU"}
    assert imp.events == [NO_ATTITUDE, "no GPS records in the log"]


def test_records_without_a_time_field(tmp_path: Path) -> None:
    w = writer("IMU", "ATT", "RCIN")
    w.declare("BARO", 204, "BffcfIffB", "I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp,Health")
    w.declare("UNTM", 90, "Bf", "C,V")
    att(w, 1000, 0.0, 0.0, 0.0)
    imu(w, 1000, 0, REST)
    for k in range(3):
        w.write("BARO", 0, 10.0 + k, 95000.0, 2500, 0.0, 0, 0.0, 25.0, 1)
        w.write("UNTM", 1, 2.0)
    imu(w, 2000, 0, REST)
    imp, records = read(save(w, tmp_path / "u.bin"), raw="all")
    assert imp.rejected_by_reason == {"no_time_field": 3}  # BARO is mapped: counted
    assert imp.events == [
        "BARO records carry no time field (TimeUS, TimeMS): not used (counted as no_time_field)",
        "no GPS records in the log",
    ]
    assert [(t, type(s).__name__) for t, s in samples(records)] == [
        (1000 * US, "AccelSample"),
        (2000 * US, "AccelSample"),
    ]
    # copied raw at the log time reached so far
    assert [t for t, topic, _ in raw(records) if topic == "/dataflash/BARO"] == [1000 * US] * 3
    assert [t for t, topic, _ in raw(records) if topic == "/dataflash/UNTM"] == [1000 * US] * 3


def test_time_columns() -> None:
    assert _time_column({"TimeUS": 0, "TimeMS": 1}) == ("TimeUS", 1_000)
    assert _time_column({"TimeMS": 0, "Alt": 1}) == ("TimeMS", 1_000_000)
    assert _time_column({"Status": 0, "TimeMS": 1, "Week": 2, "T": 3}) == ("T", 1_000_000)
    assert _time_column({"Status": 0, "TimeMS": 1, "Week": 2}) is None
    assert _time_column({"T": 0, "Week": 1}) is None
    assert _time_column({}) is None


def test_old_numbered_instances(tmp_path: Path) -> None:
    w = DataflashWriter()
    old_imu = ("QffffffIIf", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp")
    for k, name in enumerate(("IMU", "IMU2", "IMU3")):
        w.declare(name, 210 + k, *old_imu)
    old_baro = ("QffcfI", "TimeUS,Alt,Press,Temp,CRt,SMS")
    for k, name in enumerate(("BARO", "BAR2", "BAR3")):
        w.declare(name, 220 + k, *old_baro)
    for k, name in enumerate(("IMU", "IMU2", "IMU3")):
        w.write(name, 1000, 0.0, 0.0, 0.0, 0.0, 0.0, -G_MPS2 - k, 0, 0, 25.0)
    for k, name in enumerate(("BARO", "BAR2", "BAR3")):
        w.write(name, 2000, 10.0 * (k + 1), 95000.0, 2500, 0.0, 2)
    path = save(w, tmp_path / "old.bin")
    for k in range(3):
        imp, records = read(path, imu_instance=k, baro_instance=k, aid="baro")
        got = [s for _, s in samples(records)]
        assert got == [
            AccelSample(1000 * US, pytest.approx(float(k), abs=1e-5), "dataflash"),  # type: ignore[arg-type]
            PositionFix(2000 * US, 10.0 * (k + 1), 2.0, "dataflash", "baro"),
        ], k
        assert imp.events == [NO_ATTITUDE, "aid 'gps' asked for, but the log has none"] or (
            imp.events == [NO_ATTITUDE]
        )


def test_corrupt_spans_are_said_five_times_then_only_counted(tmp_path: Path) -> None:
    w = writer("IMU", "ATT")
    att(w, 1000, 0.0, 0.0, 0.0)
    offsets = []
    for k in range(8):
        imu(w, 2000 + k, 0, REST)
        offsets.append(len(w.data))
        w.data += b"\x00" * (k + 1)  # k+1 bad bytes after each record
    imu(w, 3000, 0, REST)
    imp, records = read(save(w, tmp_path / "c.bin"))
    assert len(samples(records)) == 9
    assert imp.counters["corrupt_spans"] == 8 and imp.counters["corrupt_bytes"] == 36
    assert imp.counters["truncated_bytes"] == 0
    path = tmp_path / "c.bin"
    assert imp.events == ["no GPS records in the log"] + [
        f"{path}: {k + 1} unreadable bytes at offset {offsets[k]} skipped (corrupt: no record "
        "header there); reading resumed at the next record"
        for k in range(5)
    ]
    assert imp.metadata()["corrupt_bytes"] == "36"


def test_a_log_cut_inside_a_record(tmp_path: Path) -> None:
    w = writer("IMU", "ATT")
    att(w, 1000, 0.0, 0.0, 0.0)
    imu(w, 1000, 0, REST)
    start = len(w.data)
    imu(w, 2000, 0, REST)
    path = tmp_path / "t.bin"
    path.write_bytes(bytes(w.data[: start + 10]))
    imp, records = read(path)
    assert len(samples(records)) == 1
    assert imp.counters["truncated_bytes"] == 10
    assert imp.events == [
        "no GPS records in the log",
        f"{path}: the log ends inside a record (10 bytes at offset {start} cut off): "
        "truncated; everything before it is used",
    ]
    assert imp.metadata()["truncated_bytes"] == "10"
    # a whole last record: nothing cut
    path.write_bytes(bytes(w.data))
    imp, records = read(path)
    assert imp.counters["truncated_bytes"] == 0
    assert imp.events == ["no GPS records in the log"]


def test_a_file_too_short_for_its_first_format_record(tmp_path: Path) -> None:
    data = bytes(DataflashWriter().data)  # one FMT record: 89 bytes
    short = tmp_path / "short.bin"
    short.write_bytes(data[:88])
    with pytest.raises(LogFormatError, match=r"not an ArduPilot DataFlash log.*got a3 95 80"):
        DataflashImporter(short)
    only_fmt = tmp_path / "fmt.bin"
    only_fmt.write_bytes(data)
    with pytest.raises(LogFormatError) as info:
        DataflashImporter(only_fmt)
    assert str(info.value) == (
        f"{only_fmt}: no accelerometer (IMU records) in this DataFlash log (records: FMT)"
    )
    assert HEADER == b"\xa3\x95"


def as_text_log(binary: Path, text: Path, rename: dict[str, str] | None = None) -> Path:
    """The records of ``binary`` as Mission Planner writes them: ``FMT, ...`` lines, then data.

    ``rename``: column lists to write instead (a damaged FMT line), by record name.
    """
    from pymavlink import DFReader

    reader = DFReader.DFReader_binary(str(binary))
    lines = ["FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns"]
    body = []
    declared = set()
    while (m := reader.recv_msg()) is not None:
        name = m.get_type()
        if name == "FMT":
            continue
        fmt = m.fmt
        if name not in declared:
            declared.add(name)
            columns = (rename or {}).get(name, ",".join(fmt.columns))
            lines.append(f"FMT, {fmt.type}, {fmt.len}, {name}, {fmt.format}, {columns}")
        values = [getattr(m, c) for c in fmt.columns]
        body.append(
            ", ".join([name, *(repr(v) if isinstance(v, float) else str(v) for v in values)])
        )
    text.write_text("\r\n".join(lines + body) + "\r\n")
    return text


def test_a_text_log_reads_as_its_binary_form(tmp_path: Path) -> None:
    binary = scenario(tmp_path / "s.bin")
    text = as_text_log(binary, tmp_path / "s.log")
    imp_bin, from_bin = read(binary)
    imp_txt, from_txt = read(text)
    assert imp_txt.text and not imp_bin.text
    assert samples(from_txt) == samples(from_bin)
    assert [(t, topic) for t, topic, _ in raw(from_txt)] == [
        (t, topic) for t, topic, _ in raw(from_bin)
    ]
    assert imp_txt.parameters == imp_bin.parameters
    assert imp_txt.rejected_by_reason == imp_bin.rejected_by_reason == {"no_3d_fix": 1}
    assert imp_txt.present == imp_bin.present
    assert imp_txt.mapping == imp_bin.mapping and imp_txt.aids == imp_bin.aids
    assert {t.topic for t in imp_txt.raw_topics} == {t.topic for t in imp_bin.raw_topics}
    assert imp_txt.events == [] and imp_txt.counters["truncated_bytes"] == 0
    assert imp_txt.counters["corrupt_bytes"] == 0


def test_a_damaged_format_line_of_a_text_log(tmp_path: Path) -> None:
    binary = scenario(tmp_path / "s.bin")
    bad = "TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta"  # one column short
    text = as_text_log(binary, tmp_path / "s.log", {"GPA": bad})
    imp, records = read(text)
    assert imp.damage == [
        f"FMT of GPA damaged: its FMT lists 10 columns for 11 fields ({bad}); "
        "its 2 records are not used"
    ]
    assert imp.rejected_by_reason == {"no_3d_fix": 1, "damaged_format": 2}
    fixes = [s for _, s in samples(records) if type(s) is PositionFix and s.kind == "gps"]
    assert [f.std_m for f in fixes] == [2.5, 2.5, 2.5]  # no GPA: position_std_m


def test_raw_all_leaves_out_only_the_log_s_own_definitions(tmp_path: Path) -> None:
    w = writer("IMU", "ATT", "PARM", "FMTU")
    w.declare("UNIT", 178, "QbZ", "TimeUS,Id,Label")
    w.declare("MULT", 179, "Qbd", "TimeUS,Id,Mult")
    w.declare("ESC", 180, "QBf", "TimeUS,Instance,RPM")
    w.write("FMTU", 100, 200, b"s", b"F")
    w.write("UNIT", 100, ord("s"), b"s")
    w.write("MULT", 100, ord("F"), 1e-6)
    w.write("PARM", 100, b"INS_ACCEL_FILTER", 20.0)
    att(w, 1000, 0.0, 0.0, 0.0)
    imu(w, 1000, 0, REST)
    w.write("ESC", 1000, 0, 1200.0)
    imp, records = read(save(w, tmp_path / "a.bin"), raw="all")
    assert {t.topic for t in imp.raw_topics} == {
        "/dataflash/ATT",
        "/dataflash/IMU",
        "/dataflash/ESC",
    }
    assert [topic for _, topic, _ in raw(records)] == [
        "/dataflash/ATT",
        "/dataflash/IMU",
        "/dataflash/ESC",
    ]
    assert imp.parameters == {"INS_ACCEL_FILTER": 20.0}
    esc = next(t for t in imp.raw_topics if t.topic == "/dataflash/ESC")
    assert esc.schema_name == "dataflash.ESC" and esc.message_encoding == "json"
    assert list(orjson.loads(esc.schema_data)["properties"]) == ["TimeUS", "Instance", "RPM"]
    imp, records = read(tmp_path / "a.bin")  # "read": ESC is neither read nor a reference
    assert [topic for _, topic, _ in raw(records)] == ["/dataflash/ATT", "/dataflash/IMU"]


def test_a_damage_line_quotes_at_most_120_characters_of_columns(tmp_path: Path) -> None:
    # a binary FMT holds at most 64 characters of columns; a text FMT line any number
    columns = ",".join(f"Column{k:02d}" for k in range(20))  # 179 characters, no Alt
    imu_type, imu_fmt, imu_columns = FORMATS["IMU"]
    lines = [
        "FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns",
        f"FMT, {imu_type}, 67, IMU, {imu_fmt}, {imu_columns}",
        f"FMT, 204, 83, BARO, Q{'f' * 19}, {columns}",
        f"FMT, 203, 131, GPA, Q{'f' * 30}, {columns}",
        "IMU, 1000, 0, 0.0, 0.0, 0.0, 0.0, 0.0, -9.80665, 0, 0, 25.0, 1, 1, 1000, 1000",
        "BARO, 1000, " + ", ".join(["1.0"] * 19),
        "GPA, 1000, " + ", ".join(["1.0"] * 30),
        "GPA, 2000, " + ", ".join(["1.0"] * 30),
    ]
    text = tmp_path / "l.log"
    text.write_text("\r\n".join(lines) + "\r\n")
    imp, _ = read(text)
    assert len(columns) > 120
    head = columns[:120]
    assert imp.damage == [
        f"FMT of BARO damaged: no column Alt (columns: {head}); its 1 records are not used",
        f"FMT of GPA damaged: its FMT lists 20 columns for 31 fields ({head}); "
        "its 2 records are not used",
    ]


def test_a_format_pymavlink_cannot_read_is_one_clear_error(tmp_path: Path) -> None:
    w = DataflashWriter()
    w.declare("FMTX", 199, "B", "V")  # a well-formed type first
    w.data += (
        HEADER
        + bytes([0x80])
        + struct.pack("<BB4s16s64s", 200, 3 + 8, b"IMU", b"QX", b"TimeUS,AccX")
    )  # an unknown format character
    path = save(w, tmp_path / "x.bin")
    with pytest.raises(LogFormatError) as info:
        DataflashImporter(path)
    said = str(info.value)
    assert said.startswith(f"{path}: not a readable DataFlash log (Exception: ")
    assert "'X'" in said and said.endswith(")")


def open_descriptors(path: Path) -> int:
    fds = Path("/proc/self/fd")
    count = 0
    for fd in fds.iterdir():
        with contextlib.suppress(OSError):
            if os.readlink(fd) == str(path):
                count += 1
    return count


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd (Linux)")
def test_close_releases_the_file(tmp_path: Path) -> None:
    path = scenario(tmp_path / "s.bin")
    assert open_descriptors(path) == 0
    imp = DataflashImporter(path)
    list(imp.records())
    assert open_descriptors(path) >= 1
    imp.close()
    assert open_descriptors(path) == 0
    imp.close()
    with DataflashImporter(path) as again:
        assert open_descriptors(path) >= 1
        assert len(samples(list(again.records()))) == 8
    assert open_descriptors(path) == 0


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd (Linux)")
def test_a_log_refused_after_opening_leaves_no_descriptor_open(tmp_path: Path) -> None:
    w = writer("GPS", "ATT")
    gps(w, 1000, 0, 3, 10.0)
    att(w, 1000, 0.0, 0.0, 0.0)
    path = save(w, tmp_path / "no_imu.bin")
    with pytest.raises(LogFormatError) as info:
        DataflashImporter(path)
    # the message names every record type the log has; the file is released at once (not by
    # the garbage collector, while the error and its traceback are still alive)
    assert str(info.value) == (
        f"{path}: no accelerometer (IMU records) in this DataFlash log (records: ATT, FMT, GPS)"
    )
    assert open_descriptors(path) == 0


def test_messages_of_files_that_are_no_dataflash_log(tmp_path: Path) -> None:
    missing = tmp_path / "missing.bin"
    with pytest.raises(LogFormatError) as info:
        DataflashImporter(missing)
    assert str(info.value) == f"{missing}: cannot open: No such file or directory"
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError) as info:
        DataflashImporter(empty)
    assert str(info.value) == (
        f"{empty} at byte 0: not an ArduPilot DataFlash log (it must start with a FMT record: "
        "bytes A3 95 80, or a text line 'FMT, ...'; got an empty file)"
    )
    short = tmp_path / "short.bin"
    short.write_bytes(bytes(DataflashWriter().data)[:88])  # a FMT record cut by one byte
    with pytest.raises(LogFormatError) as info:
        DataflashImporter(short)
    assert str(info.value).endswith("; got a3 95 80)")


def test_the_source_name_and_options_are_kept(tmp_path: Path) -> None:
    imp, records = read(scenario(tmp_path / "s.bin"), source="fc", position_std_m=4.0)
    assert imp.source == "fc" and imp.options == {"position_std_m": 4.0}
    assert {s.source for _, s in samples(records)} == {"fc"}
    assert imp.metadata()["source"] == "fc"


def test_boot_time_zero_untimed_first_and_a_one_byte_tail(tmp_path: Path) -> None:
    w = writer("IMU", "ATT")
    w.declare("UNTM", 90, "Bf", "C,V")
    w.write("UNTM", 1, 2.0)  # before any timed record: log time 0
    att(w, 0, 0.0, 0.0, 0.0)
    imu(w, 0, 0, REST)  # stamped at boot: a valid time
    w.data += b"\xa3"  # one byte after the last record
    imp, records = read(save(w, tmp_path / "z.bin"), raw="all")
    assert samples(records) == [(0, AccelSample(0, pytest.approx(0.0, abs=1e-5), "dataflash"))]  # type: ignore[arg-type]
    assert [(t, topic) for t, topic, _ in raw(records)] == [
        (0, "/dataflash/UNTM"),
        (0, "/dataflash/ATT"),
        (0, "/dataflash/IMU"),
    ]
    assert imp.rejected_by_reason == {}
    assert imp.counters["truncated_bytes"] == 1


def test_gps_records_are_not_judged_when_no_gps_aid_is_mapped(tmp_path: Path) -> None:
    imp, _ = read(scenario(tmp_path / "s.bin"), aid="baro")
    assert imp.rejected_by_reason == {}  # the 2-D fix is no concern of a baro-only mapping
    assert imp.counters["aid.gps"] == imp.counters["aid.gps_velocity"] == 0


def test_a_text_log_after_blank_lines_is_read_as_the_registry_sniffs_it(tmp_path: Path) -> None:
    from navkf.drivers.importer import importer_class

    binary = scenario(tmp_path / "s.bin")
    body = as_text_log(binary, tmp_path / "plain.log").read_bytes()
    padded = tmp_path / "padded.log"  # Mission Planner's file after 100 blank lines
    padded.write_bytes(b"\xef\xbb\xbf" + b"\r\n" * 100 + body)
    assert importer_class(padded) is DataflashImporter
    _, from_bin = read(binary)
    imp, from_txt = read(padded)
    assert imp.text and samples(from_txt) == samples(from_bin)
    # only the first 4 KiB are looked at, by both: beyond, it is no DataFlash text log
    far = tmp_path / "far.log"
    far.write_bytes(b"\r\n" * 2100 + body)
    assert importer_class(far).__name__ == "CanLogImporter"
    with pytest.raises(LogFormatError, match=r"not an ArduPilot DataFlash log .*got 0d 0a 0d\)"):
        DataflashImporter(far)


def test_option_problems_name_the_table(tmp_path: Path) -> None:
    path = scenario(tmp_path / "s.bin")
    with pytest.raises(ConfigError) as info:
        DataflashImporter(path, nope=1)  # an unknown key alone is refused too
    assert len(info.value.problems) == 1
    assert info.value.problems[0].startswith("sources.dataflash.nope: unknown key (known: ")
    with pytest.raises(ConfigError) as info:
        DataflashImporter(path, source="fc", gps_instance=3)
    assert info.value.problems == ["sources.fc: gps_instance must be 0, 1 or 2, got 3"]


def test_gps_records_are_copied_when_only_the_gps_velocity_is_mapped(tmp_path: Path) -> None:
    _, records = read(scenario(tmp_path / "s.bin"), aid="gps_velocity")
    copied = {topic for _, topic, _ in raw(records)}
    assert {"/dataflash/GPS", "/dataflash/GPA"} <= copied
    assert "/dataflash/BARO" not in copied


def test_a_format_missing_several_columns_names_each(tmp_path: Path) -> None:
    w = writer("IMU", "ATT")
    w.declare("GPS", 202, "QBBIHBcLe", "TimeUS,I,Stat,GMS,GWk,NSats,HDop,Lng,Alt")
    imu(w, 1000, 0, REST)
    w.write("GPS", 1000, 0, 3, 0, 0, 0, 0, 0, 0)
    imp, _ = read(save(w, tmp_path / "g.bin"))
    assert imp.damage == [
        "FMT of GPS damaged: no column Status, Lat (columns: TimeUS,I,Stat,GMS,GWk,NSats,HDop,"
        "Lng,Alt); its 1 records are not used"
    ]


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd (Linux)")
def test_a_text_log_cut_inside_its_last_line(tmp_path: Path) -> None:
    body = as_text_log(scenario(tmp_path / "s.bin"), tmp_path / "s.log").read_bytes()
    cut = tmp_path / "cut.log"
    cut.write_bytes(body[: body.rindex(b"GPS, 7000") + 9])  # "GPS, 7000" and nothing after
    imp, records = read(cut)
    # the whole lines are used; a text line has no fixed length: no bytes counted as cut
    assert [s.stamp_ns for _, s in samples(records)][:6] == [
        1000 * US, 2000 * US, 2000 * US, 4000 * US, 4000 * US, 3500 * US,
    ]  # fmt: skip
    assert imp.counters["truncated_bytes"] == 0
    assert not any("truncated" in e for e in imp.events)
    imp.close()
    imp.close()
    assert open_descriptors(cut) == 0
