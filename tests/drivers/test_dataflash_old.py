"""ArduCopter ≤ 3.2 DataFlash logs (``TimeMS``, no ``TimeUS``), and the text ``.log`` form.

There is no ArduCopter ≤ 3.2 log in ``../shared/data``, so the test builds one:
every ``IMU``, ``GPS``, ``BARO`` and ``ATT`` record of the real ArduCopter 3.4
flight (``arducopter344_flight.bin``) is rewritten with the ArduCopter 3.2
record definitions (``TimeMS`` in ms since boot; the ``GPS`` record's
``TimeMS`` is the GNSS time of week beside ``Week``, its boot time is ``T`` in
ms; no ``GPA``) by :class:`DataflashWriter` (``struct``, from the format
characters pymavlink documents), plus an ``IMU2`` type whose FMT has no time
column at all. The same records are also written as a Mission Planner text
log (``FMT, 128, 89, ...`` lines in a ``.log``). The oracle is the importer's
reading of the original 3.4 file.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import DFReader

from navkf.core.samples import AccelSample, PositionFix
from navkf.drivers.dataflash import DataflashImporter
from navkf.drivers.importer import importer_class
from tests.conftest import run_navkf
from tests.drivers.test_dataflash import DataflashWriter

FLIGHT = "arducopter344_flight.bin"
OLD = {  # ArduCopter 3.2 definitions: type id, format, columns
    "IMU": (131, "Iffffff", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "GPS": (130, "BIHBcLLeeEefI", "Status,TimeMS,Week,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs,VZ,T"),
    "BARO": (133, "Iffcf", "TimeMS,Alt,Press,Temp,CRt"),
    "ATT": (135, "IccccCCCC", "TimeMS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw"),
    "IMU2": (140, "ffffff", "GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),  # no time column
}


def _old_rows(flight: Path) -> list[tuple[str, tuple[object, ...], tuple[object, ...]]]:
    """``(name, binary values, text values)`` of each record of the 3.4 flight, as 3.2 wrote it."""
    reader = DFReader.DFReader_binary(str(flight))
    rows: list[tuple[str, tuple[object, ...], tuple[object, ...]]] = []
    n_imu = 0
    while (m := reader.recv_match(type=["IMU", "GPS", "BARO", "ATT"])) is not None:
        name = m.get_type()
        ms = m.TimeUS // 1000
        if name == "IMU":
            values: tuple[object, ...] = (m.GyrX, m.GyrY, m.GyrZ, m.AccX, m.AccY, m.AccZ)
            rows.append((name, (ms, *values), (ms, *values)))
            n_imu += 1
            if n_imu % 10 == 0:
                rows.append(("IMU2", values, values))
        elif name == "GPS":
            lat, lng, alt = round(m.Lat * 1e7), round(m.Lng * 1e7), round(m.Alt * 100)
            spd, crs, hdop = round(m.Spd * 100), round(m.GCrs * 100), round(m.HDop * 100)
            binary = (m.Status, m.GMS, m.GWk, m.NSats, hdop, lat, lng, 0, alt, spd, crs, m.VZ, ms)
            text = (m.Status, m.GMS, m.GWk, m.NSats, hdop / 100, lat / 1e7, lng / 1e7, 0.0,
                    alt / 100, spd / 100, crs / 100, m.VZ, ms)  # fmt: skip
            rows.append((name, binary, text))
        elif name == "BARO":
            temp = round(m.Temp * 100)
            rows.append(
                (name, (ms, m.Alt, m.Press, temp, m.CRt), (ms, m.Alt, m.Press, temp / 100, m.CRt))
            )
        else:
            signed = [round(getattr(m, k) * 100) for k in ("DesRoll", "Roll", "DesPitch", "Pitch")]
            yaws = [round(getattr(m, k) * 100) % 36000 for k in ("DesYaw", "Yaw")]
            cd = [*signed, *yaws, round(m.ErrRP * 100), round(m.ErrYaw * 100)]
            rows.append((name, (ms, *cd), (ms, *(c / 100 for c in cd))))
    return rows


def write_old_logs(flight: Path, folder: Path) -> tuple[Path, Path, int]:
    """``(old.bin, old.log, IMU2 records)``: the 3.4 flight as ArduCopter 3.2 would log it."""
    rows = _old_rows(flight)
    w = DataflashWriter()
    lines = ["FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns"]
    for name, (type_id, fmt, columns) in OLD.items():
        w.declare(name, type_id, fmt, columns)
        lines.append(f"FMT, {type_id}, {w.types[name][1].size + 3}, {name}, {fmt}, {columns}")
    lines.append("PARM, RATE_RLL_P, 0.15")  # no time field: not a mapped type, not counted
    for name, binary, text in rows:
        w.write(name, *binary)
        lines.append(
            ", ".join([name, *(repr(v) if isinstance(v, float) else str(v) for v in text)])
        )
    old_bin, old_log = folder / "ac32.bin", folder / "ac32.log"
    old_bin.write_bytes(bytes(w.data))
    old_log.write_text("\r\n".join(lines) + "\r\n")  # Mission Planner writes CRLF
    return old_bin, old_log, sum(1 for name, _, _ in rows if name == "IMU2")


def _samples(path: Path) -> tuple[DataflashImporter, list[AccelSample], list[PositionFix]]:
    imp = DataflashImporter(path)
    items = [item for _, item in imp.records()]
    accel = [s for s in items if type(s) is AccelSample]
    fixes = [s for s in items if type(s) is PositionFix and s.kind == "gps"]
    return imp, accel, fixes


@pytest.fixture(scope="module")
def old_logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path, int]:
    from tests.conftest import SHARED_DATA

    flight = SHARED_DATA / FLIGHT
    if not flight.is_file():
        pytest.skip(f"public test data not found at {flight}")
    return (flight, *write_old_logs(flight, tmp_path_factory.mktemp("ac32")))


def test_a_timems_log_reads_as_the_same_flight(old_logs: tuple[Path, Path, Path, int]) -> None:
    flight, old_bin, _, n_untimed = old_logs
    _, accel34, fixes34 = _samples(flight)
    imp, accel, fixes = _samples(old_bin)
    assert len(accel34) > 3000 and len(accel) == len(accel34)
    # TimeMS is the 3.4 TimeUS cut to the millisecond: each stamp within 1 ms, never later
    for old, new in zip(accel34, accel, strict=True):
        assert 0 <= old.stamp_ns - new.stamp_ns < 1_000_000
        assert new.accel_mps2 == pytest.approx(old.accel_mps2, abs=2e-3)  # attitude to 0.01°
    assert len(fixes) == len(fixes34) > 700
    for old, new in zip(fixes34, fixes, strict=True):
        assert 0 <= old.stamp_ns - new.stamp_ns < 1_000_000  # the T column, not GNSS week time
        assert new.position_m == pytest.approx(old.position_m, abs=1e-6)
        assert new.std_m == 2.5  # no GPA before 3.3: position_std_m
    assert 140.0 < (accel[-1].stamp_ns - accel[0].stamp_ns) * 1e-9 < 160.0
    assert imp.rejected_by_reason["no_time_field"] == n_untimed > 300
    assert any(e.startswith("IMU2 records carry no time field") for e in imp.events)


def test_log_info_of_a_timems_log_says_its_span_and_the_untimed(
    old_logs: tuple[Path, Path, Path, int],
) -> None:
    _, old_bin, _, n_untimed = old_logs
    done = run_navkf("log", "info", old_bin, timeout_s=120)
    assert done.returncode == 0, done.stderr
    head = done.stdout.splitlines()[0]
    span = float(head.split(": ", 1)[1].split(" s of log")[0])
    assert 140.0 < span < 160.0, head  # it said 0.000 s before
    assert f"no_time_field {n_untimed}" in done.stdout
    assert "note: IMU2 records carry no time field" in done.stdout


def test_a_text_dataflash_log_is_read_by_its_content_not_its_suffix(
    old_logs: tuple[Path, Path, Path, int], tmp_path: Path
) -> None:
    _, old_bin, old_log, n_untimed = old_logs
    assert importer_class(old_log) is DataflashImporter  # .log: content says DataFlash text
    candump = tmp_path / "bus.log"
    candump.write_text("(1436509052.249713) vcan0 044#2A366C2BBA\n")
    assert importer_class(candump).__name__ == "CanLogImporter"
    imp, accel, fixes = _samples(old_log)
    _, accel_bin, fixes_bin = _samples(old_bin)
    assert imp.text and accel == accel_bin and fixes == fixes_bin
    assert imp.rejected_by_reason["no_time_field"] == n_untimed


def test_a_config_tables_driver_wins_over_the_suffix(
    old_logs: tuple[Path, Path, Path, int], tmp_path: Path
) -> None:
    _, _, old_log, _ = old_logs
    config = tmp_path / "map.toml"
    config.write_text('[sources.fc]\ndriver = "dataflash"\nposition_std_m = 4.0\n')
    out = tmp_path / "out.mcap"
    done = run_navkf("log", "convert", old_log, "-o", out, "--config", config, timeout_s=120)
    assert done.returncode == 0, done.stderr
    assert f"read by DataflashImporter, mapping from --config {config}" in done.stdout
    candump = tmp_path / "bus.log"  # a CAN log, but the table says dataflash: the table wins
    candump.write_text("(1436509052.249713) vcan0 044#2A366C2BBA\n")
    done = run_navkf("log", "convert", candump, "-o", tmp_path / "c.mcap", "--config", config)
    assert done.returncode == 1
    assert done.stderr.startswith("navkf: error:") and len(done.stderr.splitlines()) == 1
    assert "not an ArduPilot DataFlash log" in done.stderr and "Traceback" not in done.stderr
