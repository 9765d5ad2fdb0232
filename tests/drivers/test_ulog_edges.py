"""PX4 ULog importer, value by value: every option, fallback column and report line.

The public logs in ``../shared/data`` are read as they are, with one header byte changed
(a field renamed, a ``timestamp`` lost: as a flipped bit does) or rewritten through
pyulog's own writer with a few values changed (an invalid relative stamp, a velocity
flagged invalid, a text message moved). The oracle is pyulog's reading of the same file
and :mod:`navkf.drivers.axis` (the rotation every driver shares).
"""

from __future__ import annotations

import copy
import io
import math
import struct
from collections.abc import Callable
from contextlib import redirect_stdout
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from pyulog import ULog  # type: ignore[import-untyped]

from navkf.core.samples import AccelSample, PositionFix, VelocityFix
from navkf.drivers.axis import G_MPS2, dcm_from_quaternion, kinematic_accel_mps2
from navkf.drivers.importer import RawRecord
from navkf.drivers.ulog import UlogImporter, _listing, pressure_altitude_m
from navkf.errors import ConfigError, LogFormatError

EVENTS = "pyulog_sample_px4_events.ulg"  # PX4 SITL 31 s; GNSS in degrees and metres
SMALL = "pyulog_sample_log_small.ulg"  # CubeOrange, PX4 < 1.14: GNSS in 1e-7° and mm
LOWRATE = "px4_fmuv3_lowrate_accel.ulg"  # sensor_combined decimated: short integrals
ROBOTO = "px4_fmuv5_roboto.ulg"  # text messages in boot time, between the samples
READ = [
    "sensor_accel",
    "sensor_baro",
    "sensor_combined",
    "sensor_gps",
    "vehicle_air_data",
    "vehicle_attitude",
    "vehicle_gps_position",
    "vehicle_local_position",
]


def _flip(src: Path, out: Path, anchor: bytes, old: bytes, new: bytes) -> Path:
    """A copy of ``src`` with the first ``old`` after ``anchor`` replaced (same length)."""
    data = src.read_bytes()
    at = data.index(old, data.index(anchor))
    assert len(old) == len(new)
    out.write_bytes(data[:at] + new + data[at + len(old) :])
    return out


def _rewrite(src: Path, out: Path, edit: Callable[[Any], None]) -> Path:
    """``src`` read by pyulog, changed by ``edit(ulog)``, written back by pyulog."""
    ulog = ULog(str(src))
    edit(ulog)
    ulog.write_ulog(str(out))
    return out


def _data(path: Path, name: str, multi_id: int = 0) -> dict[str, Any]:
    data: dict[str, Any] = ULog(str(path)).get_dataset(name, multi_id).data
    return data


def _samples(imp: UlogImporter) -> tuple[list[tuple[int, Any]], dict[type, list[Any]]]:
    records = list(imp.records())
    by_type: dict[type, list[Any]] = {AccelSample: [], PositionFix: [], VelocityFix: []}
    for _, item in records:
        if type(item) in by_type:
            by_type[type(item)].append(item)
    return records, by_type


def _row(d: dict[str, Any], i: int) -> dict[str, Any]:
    """Row ``i`` of pyulog's columns as JSON holds it (NaN is null)."""
    out = {k: v[i].item() for k, v in d.items()}
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in out.items()}


def _raw(records: list[tuple[int, Any]], topic: str) -> list[tuple[int, dict[str, Any]]]:
    return [
        (t, orjson.loads(r.data)) for t, r in records if type(r) is RawRecord and r.topic == topic
    ]


# -- the standard atmosphere, options, small helpers ----------------------------------------


def _isa(p_pa: float) -> float:
    return 44_330.77 * (1.0 - float((p_pa / 101_325.0) ** 0.190_263))


def test_pressure_altitude_reads_pascal_and_the_old_millibar() -> None:
    assert pressure_altitude_m([]) == []
    assert pressure_altitude_m([101_325.0]) == [0.0]
    assert pressure_altitude_m([89_874.6])[0] == pytest.approx(1000.0, abs=0.05)
    assert pressure_altitude_m([89_874.6]) == pytest.approx([_isa(89_874.6)], rel=1e-12)
    # before PX4 1.13 sensor_baro.pressure was millibar: a median under 2000 is that
    assert pressure_altitude_m([898.746, 1013.25]) == pytest.approx(
        [_isa(89_874.6), 0.0], rel=1e-12, abs=1e-9
    )
    # the median decides, NaN left out of it; NaN stays NaN
    alt = pressure_altitude_m([1000.0, math.nan, 1000.0, 5000.0])
    assert alt[0] == pytest.approx(_isa(100_000.0), rel=1e-12) and math.isnan(alt[1])
    # 2000 and above is pascal (an altitude far above any flight), just below is millibar
    assert pressure_altitude_m([2000.0]) == pytest.approx([_isa(2000.0)], rel=1e-12)
    assert pressure_altitude_m([2000.5]) == pytest.approx([_isa(2000.5)], rel=1e-12)
    assert pressure_altitude_m([1999.5]) == pytest.approx([_isa(199_950.0)], rel=1e-12)


def test_a_negative_pressure_is_nan_without_a_warning() -> None:
    with np.errstate(all="raise"):  # the function's own errstate must cover it
        alt = pressure_altitude_m([-5.0, 101_325.0, 101_325.0])
    assert math.isnan(alt[0]) and alt[1:] == [0.0, 0.0]


def test_topic_listing_names_a_dozen_then_counts() -> None:
    names = [f"t{i:02d}" for i in range(14)]
    assert _listing([]) == "none"
    assert _listing(names[:1]) == "t00"
    assert _listing(names[:12]) == ", ".join(names[:12])
    assert _listing(names[:13]) == ", ".join(names[:12]) + ", … 1 more"
    assert _listing(names) == ", ".join(names[:12]) + ", … 2 more"


def _opts(name: str, value: object) -> dict[str, Any]:
    return {name: value}


@pytest.mark.parametrize("name", ["accel_instance", "gps_instance"])
def test_instances_are_0_to_255(shared_data: Path, name: str) -> None:
    for bad in (-1, 256):
        with pytest.raises(ConfigError) as info:
            UlogImporter(shared_data / SMALL, source="fc", **_opts(name, bad))
        assert info.value.problems == [f"sources.fc: {name} must be in 0 .. 255, got {bad}"]
    for good in (0, 255):
        assert getattr(
            UlogImporter(shared_data / SMALL, **_opts(name, good)).ulog_options, name
        ) == (good)


def test_an_unknown_key_alone_is_refused_under_the_source_name(shared_data: Path) -> None:
    with pytest.raises(ConfigError) as info:
        UlogImporter(shared_data / SMALL, source="fc", bogus=1)
    (problem,) = info.value.problems
    assert problem.startswith("sources.fc.bogus: unknown key (known: ")
    with pytest.raises(ConfigError, match=r"^sources\.ulog\.bogus: unknown key"):
        UlogImporter(shared_data / SMALL, bogus=1)  # no source: the driver's name


def test_source_name_and_options_are_kept(shared_data: Path) -> None:
    imp = UlogImporter(shared_data / SMALL, source="fc", axis="down")
    assert imp.source == "fc" and imp.options == {"axis": "down"}
    _, by_type = _samples(imp)
    assert {s.source for kind in by_type.values() for s in kind} == {"fc"}
    meta = imp.metadata()
    assert (meta["importer"], meta["path"], meta["source"]) == (
        "UlogImporter",
        str(shared_data / SMALL),
        "fc",
    )
    plain = UlogImporter(shared_data / SMALL)
    assert plain.source == "ulog" and plain.options == {}


# -- files that cannot be read ---------------------------------------------------------------


def test_unreadable_files_are_one_exact_error(tmp_path: Path) -> None:
    missing = tmp_path / "missing.ulg"
    with pytest.raises(LogFormatError) as info:
        UlogImporter(missing)
    assert str(info.value) == f"{missing}: cannot open: No such file or directory"
    assert info.value.path == str(missing)
    folder = tmp_path / "folder.ulg"
    folder.mkdir()
    with pytest.raises(LogFormatError) as info:
        UlogImporter(folder)
    assert str(info.value) == f"{folder}: cannot read: [Errno 21] Is a directory: '{folder}'"
    assert info.value.path == str(folder)
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(b"not a ulog at all" * 10)
    with pytest.raises(LogFormatError) as info:
        UlogImporter(junk)
    assert str(info.value) == (
        f"{junk}: not a readable PX4 ULog file (ULogException: Invalid file format "
        "(Failed to parse header))"
    )


def test_a_log_cut_in_its_file_header_defines_no_topic(tmp_path: Path, shared_data: Path) -> None:
    cut = tmp_path / "header.ulg"
    cut.write_bytes((shared_data / EVENTS).read_bytes()[:16])
    with pytest.raises(LogFormatError) as info:
        UlogImporter(cut)
    assert str(info.value) == (
        f"{cut}: no accelerometer (sensor_combined or sensor_accel) in this ULog; it defines "
        "no topic at all: cut short in its header; topics read with data: none"
    )


def test_a_log_cut_after_its_file_header_passes_pyulogs_words_on(
    tmp_path: Path, shared_data: Path
) -> None:
    cut = tmp_path / "flags.ulg"
    cut.write_bytes((shared_data / EVENTS).read_bytes()[:20])
    with pytest.raises(LogFormatError) as info:
        UlogImporter(cut)
    assert str(info.value) == (
        f"{cut}: no accelerometer (sensor_combined or sensor_accel) in this ULog; it defines "
        "no topic at all: cut short in its header (pyulog: Error: FLAGS_BITS message must be "
        "first message. Offset: 20; File corruption detected while reading file definitions!); "
        "topics read with data: none"
    )


def test_a_log_cut_in_its_definitions_before_the_accelerometer(
    tmp_path: Path, shared_data: Path
) -> None:
    cut = tmp_path / "defs.ulg"
    cut.write_bytes((shared_data / EVENTS).read_bytes()[:3000])
    with pytest.raises(LogFormatError) as info:
        UlogImporter(cut)
    # some topics defined, neither accelerometer topic among them, pyulog silent
    assert str(info.value) == (
        f"{cut}: no accelerometer (sensor_combined or sensor_accel) in this ULog; "
        "topics read with data: none"
    )


def _drop(names: tuple[str, ...], formats: bool) -> Callable[[Any], None]:
    def edit(ulog: Any) -> None:
        ulog.data_list[:] = [d for d in ulog.data_list if d.name not in names]
        if formats:
            for name in names:
                del ulog.message_formats[name]

    return edit


def test_no_accelerometer_names_what_was_asked_for(tmp_path: Path, shared_data: Path) -> None:
    accel = ("sensor_combined", "sensor_accel")
    silent = _rewrite(shared_data / SMALL, tmp_path / "silent.ulg", _drop(accel, False))
    rest = (
        "topics read with data: sensor_baro, vehicle_air_data, vehicle_attitude, "
        "vehicle_gps_position, vehicle_local_position"
    )
    defined = "sensor_combined and sensor_accel defined but never logged: truncated or damaged"
    for options, wanted in (
        ({}, "sensor_combined or sensor_accel"),
        ({"accel": "sensor_combined"}, "sensor_combined"),
        ({"accel": "sensor_accel", "accel_instance": 2}, "sensor_accel (instance 2)"),
    ):
        with pytest.raises(LogFormatError) as info:
            UlogImporter(silent, **options)
        assert str(info.value) == (
            f"{silent}: no accelerometer ({wanted}) in this ULog; {defined}; {rest}"
        )
    undefined = _rewrite(shared_data / SMALL, tmp_path / "undefined.ulg", _drop(accel, True))
    with pytest.raises(LogFormatError) as info:
        UlogImporter(undefined)
    assert str(info.value) == (
        f"{undefined}: no accelerometer (sensor_combined or sensor_accel) in this ULog; {rest}"
    )


def test_no_accelerometer_lists_every_topic_read(shared_data: Path) -> None:
    path = shared_data / EVENTS
    with pytest.raises(LogFormatError) as info:
        UlogImporter(path, accel="sensor_accel", accel_instance=3)
    assert str(info.value) == (
        f"{path}: no accelerometer (sensor_accel (instance 3)) in this ULog; "
        f"topics read with data: {', '.join(READ)}"
    )
    # raw = "all" reads every topic: the first dozen, then how many more
    every = sorted({d.name for d in ULog(str(path)).data_list if len(d.data["timestamp"])})
    with pytest.raises(LogFormatError) as info:
        UlogImporter(path, accel="sensor_accel", accel_instance=3, raw="all")
    assert str(info.value) == (
        f"{path}: no accelerometer (sensor_accel (instance 3)) in this ULog; "
        f"topics read with data: {', '.join(every[:12])}, … {len(every) - 12} more"
    )


def test_flipped_bytes_are_said_once_each_and_the_rest_read(
    tmp_path: Path, shared_data: Path
) -> None:
    import random

    data = bytearray((shared_data / SMALL).read_bytes())
    rng = random.Random(1)
    for _ in range(200):
        data[rng.randrange(len(data))] ^= 0xFF
    flipped = tmp_path / "flip.ulg"
    flipped.write_bytes(bytes(data))
    said = io.StringIO()
    with redirect_stdout(said):  # the importer reads the header, then the topics it reads
        ULog(str(flipped), None, True, True)
        ULog(str(flipped), READ, True)
    lines = [line.strip() for line in said.getvalue().splitlines() if line.strip()]
    assert len(lines) > len(set(lines)) > 3  # pyulog repeats itself
    imp = UlogImporter(flipped)
    assert imp.library_says == list(dict.fromkeys(lines))
    assert imp.events[:3] == [f"pyulog: {line}" for line in imp.library_says[:3]]
    assert not any(e.startswith("pyulog: ") for e in imp.events[3:])
    assert imp.describe()[2:] == [
        "the file is damaged: pyulog skipped the unreadable parts",
        "logger dropouts: 1 (30 ms in all)",
    ]
    assert imp.metadata()["file_corruption"] == "true"
    assert UlogImporter(shared_data / SMALL).metadata()["file_corruption"] == "false"


# -- a format definition that lost its timestamp ---------------------------------------------


def _untimed(src: Path, out: Path, topic: str) -> Path:
    return _flip(src, out, b"F" + topic.encode() + b":", b"timestamp;", b"timestAmp;")


def test_a_read_topic_without_timestamp_is_damage_the_rest_is_read(
    tmp_path: Path, shared_data: Path
) -> None:
    path = _untimed(shared_data / EVENTS, tmp_path / "gps.ulg", "vehicle_gps_position")
    imp = UlogImporter(path)
    fields = ", ".join(
        f
        for _, _, f in ULog(str(path), [], True, True)
        .message_formats["vehicle_gps_position"]
        .fields[:4]
    )
    assert fields == "timestAmp, timestamp_sample, latitude_deg, longitude_deg"
    assert imp.damage == [
        f"format definition of vehicle_gps_position damaged: no 'timestamp' field (fields: "
        f"{fields}, …); its messages are not read"
    ]
    assert imp.mapping["gps"] == "sensor_gps"  # the other GNSS topic takes over
    _, by_type = _samples(imp)
    assert len(by_type[AccelSample]) == 7763  # sensor_combined, whole
    whole = UlogImporter(shared_data / EVENTS)
    assert whole.damage == [] and not any("format definition" in e for e in whole.events)


def test_an_unused_topic_without_timestamp_is_an_event(tmp_path: Path, shared_data: Path) -> None:
    path = _untimed(shared_data / EVENTS, tmp_path / "cpu.ulg", "cpuload")
    line = (
        "format definition of cpuload damaged: no 'timestamp' field (fields: timestAmp, load, "
        "ram_usage, …); its messages are not read"
    )
    imp = UlogImporter(path, aid="gps_velocity")
    assert imp.damage == []
    assert imp.events == [f"{line} (navkf does not use cpuload)"]
    assert len(_samples(imp)[1][AccelSample]) == 7763
    # raw = "all" copies every topic: then it is damage too
    every = UlogImporter(path, raw="all")
    assert every.damage == [line]
    assert "/ulog/cpuload" not in {t.topic for t in every.raw_topics}
    assert "/ulog/cpuload" in {
        t.topic for t in UlogImporter(shared_data / EVENTS, raw="all").raw_topics
    }


def test_an_untimed_accelerometer_topic_is_damage_not_a_missing_topic(
    tmp_path: Path, shared_data: Path
) -> None:
    path = _untimed(shared_data / EVENTS, tmp_path / "acc.ulg", "sensor_combined")
    imp = UlogImporter(path)  # said in damage; sensor_accel stands in
    assert [d.split(":")[0] for d in imp.damage] == ["format definition of sensor_combined damaged"]
    assert imp.mapping["accel"] == "sensor_accel"
    assert len(_samples(imp)[1][AccelSample]) == 31
    imp = UlogImporter(path, accel="sensor_combined")  # no error: the rest is still read
    assert "accel" not in imp.mapping and imp.damage[0].startswith("format definition of sensor_c")
    _, by_type = _samples(imp)
    assert by_type[AccelSample] == [] and len(by_type[PositionFix]) > 400
    path = _untimed(shared_data / EVENTS, tmp_path / "acc2.ulg", "sensor_accel")
    imp = UlogImporter(path, accel="sensor_accel")
    assert imp.damage[0].startswith("format definition of sensor_accel damaged")
    assert "accel" not in imp.mapping


def test_a_non_utf8_info_value_is_read(tmp_path: Path, shared_data: Path) -> None:
    path = _flip(shared_data / EVENTS, tmp_path / "info.ulg", b"sys_name", b"PX4", b"P\xff4")
    imp = UlogImporter(path)
    assert imp.describe()[0].startswith("PX4 ULog: P")
    assert len(_samples(imp)[1][AccelSample]) == 7763


# -- which topic feeds which sample ----------------------------------------------------------


def test_the_mapping_and_the_report_of_each_log(shared_data: Path) -> None:
    imp = UlogImporter(shared_data / SMALL)
    mapping = {
        "attitude": "vehicle_attitude",
        "baro": "vehicle_air_data",
        "accel": "sensor_combined",
        "gps": "vehicle_gps_position",
        "gps_velocity": "vehicle_gps_position.vel_d_m_s (+s_variance_m_s)",
    }
    assert imp.mapping == mapping and list(imp.mapping) == list(mapping)
    assert imp.aids == ("gps", "baro", "gps_velocity") and imp.events == []
    ulog = ULog(str(shared_data / SMALL), READ, True)
    span = (ulog.last_timestamp - ulog.start_timestamp) * 1e-6
    assert imp.describe() == [
        f"PX4 ULog: PX4 CUBEPILOT_CUBEORANGE, software 8583f1da30b6, {span:.1f} s",
        "mapped: attitude <- vehicle_attitude, baro <- vehicle_air_data, accel <- "
        "sensor_combined, gps <- vehicle_gps_position, gps_velocity <- "
        "vehicle_gps_position.vel_d_m_s (+s_variance_m_s); axis up",
        "logger dropouts: 1 (30 ms in all)",
    ]
    assert span == pytest.approx(6.5, abs=0.05)
    meta = imp.metadata()
    assert orjson.loads(meta["mapping"]) == mapping
    info = ULog(str(shared_data / SMALL), [], True, True).msg_info_dict
    assert orjson.loads(meta["info"]) == {k: str(v) for k, v in info.items()}
    assert orjson.loads(meta["info"])["ver_hw"] == "CUBEPILOT_CUBEORANGE"
    assert orjson.loads(meta["parameters"]) == ulog.initial_parameters
    assert len(ulog.initial_parameters) > 100
    assert meta["format"] == "px4_ulog" and meta["file_corruption"] == "false"
    options = orjson.loads(meta["options"])
    assert options["accel"] == "auto" and options["gps_instance"] == 0
    assert options["baro_std_m"] == 3.5 and options["velocity_std_mps"] == 0.3
    # the 1.x report of a log without dropouts: two lines
    assert UlogImporter(shared_data / EVENTS).describe()[0] == (
        "PX4 ULog: PX4 PX4_SITL, software cb09dde60686, 31.1 s"
    )
    assert len(UlogImporter(shared_data / EVENTS).describe()) == 2


def test_a_log_without_its_system_info_says_so(tmp_path: Path, shared_data: Path) -> None:
    def edit(ulog: Any) -> None:
        for key in ("sys_name", "ver_hw", "ver_sw"):
            del ulog.msg_info_dict[key]

    path = _rewrite(shared_data / SMALL, tmp_path / "noinfo.ulg", edit)
    assert UlogImporter(path).describe()[0].startswith("PX4 ULog: ? , software ?, ")


def test_sensor_combined_asked_for_by_name(shared_data: Path) -> None:
    for name, n in ((SMALL, 1298), (EVENTS, 7763)):
        imp = UlogImporter(shared_data / name, accel="sensor_combined")
        assert imp.mapping["accel"] == "sensor_combined"
        assert len(_samples(imp)[1][AccelSample]) == n


def test_a_topic_subscribed_twice_is_copied_once(tmp_path: Path, shared_data: Path) -> None:
    def edit(ulog: Any) -> None:
        twin = copy.deepcopy(next(d for d in ulog.data_list if d.name == "cpuload"))
        twin.msg_id = max(d.msg_id for d in ulog.data_list) + 1
        ulog.data_list.append(twin)

    path = _rewrite(shared_data / SMALL, tmp_path / "twice.ulg", edit)
    assert [d.name for d in ULog(str(path)).data_list].count("cpuload") == 2
    records, _ = _samples(UlogImporter(path, raw="all"))
    rows = _raw(records, "/ulog/cpuload")
    assert len(rows) == 14 and len({orjson.dumps(r) for _, r in rows}) == 14


def test_sensor_accel_by_instance_level(shared_data: Path) -> None:
    path = shared_data / SMALL
    for instance in (0, 1):
        imp = UlogImporter(path, accel="sensor_accel", accel_instance=instance, attitude="level")
        expected = "sensor_accel" + (f"[{instance}]" if instance else "")
        assert imp.mapping["accel"] == expected and "attitude" not in imp.mapping
        assert imp.events == ["attitude = 'level': the vehicle is taken as level"]
        records, by_type = _samples(imp)
        d = _data(path, "sensor_accel", instance)
        accel = by_type[AccelSample]
        assert [s.stamp_ns for s in accel] == (d["timestamp_sample"] * 1000).tolist()
        # level: up = -(f_down + g)
        assert [s.accel_mps2 for s in accel] == pytest.approx(
            (-(d["z"].astype(np.float64)) - G_MPS2).tolist(), abs=1e-5
        )
        assert [s.span_s for s in accel] == [0.0] * len(accel)
        assert len(_raw(records, f"/ulog/{expected.replace('[', '/').rstrip(']')}")) == len(accel)
        assert imp.rejected_by_reason == {}
    # the two instances differ: the instance asked for is the one read
    a0 = UlogImporter(path, accel="sensor_accel", attitude="level")
    a1 = UlogImporter(path, accel="sensor_accel", accel_instance=1, attitude="level")
    v0 = [s.accel_mps2 for s in _samples(a0)[1][AccelSample]]
    v1 = [s.accel_mps2 for s in _samples(a1)[1][AccelSample]]
    assert v0 != v1


def test_sensor_accel_rotated_by_the_attitude(shared_data: Path) -> None:
    path = shared_data / EVENTS
    imp = UlogImporter(path, accel="sensor_accel")
    assert imp.mapping["accel"] == "sensor_accel"
    _, by_type = _samples(imp)
    d = _data(path, "sensor_accel")
    att = _data(path, "vehicle_attitude")
    want = []
    for i in range(len(d["timestamp"])):
        k = int(np.searchsorted(att["timestamp"], d["timestamp"][i], side="right")) - 1
        if k < 0:
            continue
        c = dcm_from_quaternion(*(float(att[f"q[{j}]"][k]) for j in range(4)))
        f = (float(d["x"][i]), float(d["y"][i]), float(d["z"][i]))
        want.append((int(d["timestamp_sample"][i]) * 1000, kinematic_accel_mps2(f, c, "up")))
    got = [(s.stamp_ns, s.accel_mps2) for s in by_type[AccelSample]]
    assert len(got) == len(want) > 25
    assert [t for t, _ in got] == [t for t, _ in want]
    assert [a for _, a in got] == pytest.approx([a for _, a in want], rel=1e-9, abs=1e-9)


def test_sensor_combined_rotated_by_the_latest_attitude_ties_first(shared_data: Path) -> None:
    """SMALL logs attitude and accelerometer at the same timestamps: the attitude of that
    time rotates the sample (no sample waits for its attitude: nothing is rejected)."""
    path = shared_data / SMALL
    imp = UlogImporter(path)
    _, by_type = _samples(imp)
    d = _data(path, "sensor_combined")
    att = _data(path, "vehicle_attitude")
    assert np.array_equal(att["timestamp"], d["timestamp"])
    want = []
    for i in range(len(d["timestamp"])):
        c = dcm_from_quaternion(*(float(att[f"q[{j}]"][i]) for j in range(4)))
        f = tuple(float(d[f"accelerometer_m_s2[{j}]"][i]) for j in range(3))
        want.append(kinematic_accel_mps2(f, c, "up"))  # type: ignore[arg-type]
    got = [s.accel_mps2 for s in by_type[AccelSample]]
    assert imp.rejected_by_reason == {} and len(got) == 1298
    assert got == pytest.approx(want, rel=1e-9, abs=1e-9)
    assert [s.stamp_ns for s in by_type[AccelSample]] == (d["timestamp"] * 1000).tolist()
    assert imp.counters["messages.sensor_combined"] == 1298
    assert imp.counters["messages.vehicle_attitude"] == 1298
    assert imp.counters["messages.vehicle_local_position"] == 636
    assert imp.counters["received"] == 1298 * 2 + 636 + 120 + 32


def test_east_axis_reads_the_old_longitude_units(shared_data: Path) -> None:
    path = shared_data / SMALL
    imp = UlogImporter(path, axis="east")
    fixes = _samples(imp)[1][PositionFix]
    g = _data(path, "vehicle_gps_position")
    lat, lon = g["lat"] * 1e-7, g["lon"] * 1e-7
    assert imp.events == [f"line_origin set to the first fix: [{lat[0]:.7f}, {lon[0]:.7f}]"]
    east = np.radians(lon - lon[0]) * 6.39e6 * math.cos(math.radians(float(lat[0])))
    assert [s.position_m for s in fixes] == pytest.approx(list(east), rel=5e-3, abs=0.02)
    assert np.ptp(east) > 0.5  # it moved east: a wrong scale shows


def test_gps_topic_and_instance_are_chosen(shared_data: Path) -> None:
    path = shared_data / EVENTS
    imp = UlogImporter(path, gps="sensor_gps")
    assert imp.mapping["gps"] == "sensor_gps"
    assert imp.mapping["gps_velocity"] == "sensor_gps.vel_d_m_s (+s_variance_m_s)"
    records, by_type = _samples(imp)
    d = _data(path, "sensor_gps")
    three_d = d["fix_type"] >= 3
    gps = [s for s in by_type[PositionFix] if s.kind == "gps"]
    assert [s.position_m for s in gps] == pytest.approx(d["altitude_msl_m"][three_d].tolist())
    # this SITL log leaves sensor_gps.timestamp_sample at 0: the message time stands in
    stamp = np.where(d["timestamp_sample"] > 0, d["timestamp_sample"], d["timestamp"])
    assert [s.stamp_ns for s in gps] == (stamp[three_d] * 1000).tolist()
    assert len(_raw(records, "/ulog/sensor_gps")) == len(d["timestamp"])
    assert "/ulog/vehicle_gps_position" not in {r.topic for _, r in records if type(r) is RawRecord}
    explicit = UlogImporter(path, gps="vehicle_gps_position")
    assert explicit.mapping["gps"] == "vehicle_gps_position"
    # instance 1 of neither topic: no GNSS, said once
    none = UlogImporter(path, gps_instance=1)
    assert none.aids == ("baro",) and "gps" not in none.mapping
    assert none.events == ["no GNSS fixes (vehicle_gps_position, sensor_gps) in the log"]
    asked = UlogImporter(path, gps="sensor_gps", gps_instance=1, aid=["gps", "baro"])
    assert asked.events == [
        "aid 'gps' asked for, but the log has none",
        "no GNSS fixes (vehicle_gps_position, sensor_gps) in the log",
    ]
    # baro only asked for: no word of the GNSS it does not want
    assert UlogImporter(path, gps_instance=1, aid="baro").events == []
    assert UlogImporter(shared_data / SMALL, gps="sensor_gps").events == [
        "no GNSS fixes (vehicle_gps_position, sensor_gps) in the log"
    ]


def test_an_aid_left_out_leaves_its_topic_out(shared_data: Path) -> None:
    path = shared_data / SMALL
    imp = UlogImporter(path, aid="baro")
    assert imp.aids == ("baro",) and imp.events == []
    assert imp.mapping == {
        "attitude": "vehicle_attitude",
        "baro": "vehicle_air_data",
        "accel": "sensor_combined",
    }
    topics = {t.topic for t in imp.raw_topics}
    assert topics == {
        "/ulog/vehicle_attitude",
        "/ulog/vehicle_air_data",
        "/ulog/sensor_combined",
        "/ulog/vehicle_local_position",
        "/ulog/logging",
    }
    _, by_type = _samples(imp)
    assert {s.kind for s in by_type[PositionFix]} == {"baro"} and by_type[VelocityFix] == []
    gps = UlogImporter(path, aid="gps")
    assert "baro" not in gps.mapping and "gps_velocity" not in gps.mapping
    assert gps.mapping["gps"] == "vehicle_gps_position"
    assert "/ulog/vehicle_air_data" not in {t.topic for t in gps.raw_topics}
    vel = UlogImporter(path, aid="gps_velocity")
    assert vel.mapping["gps_velocity"].startswith("vehicle_gps_position.vel_d_m_s")
    assert "gps" not in vel.mapping
    _, by_type = _samples(vel)
    assert by_type[PositionFix] == [] and len(by_type[VelocityFix]) == 32


def test_baro_from_sensor_baro_when_air_data_has_no_altitude(
    tmp_path: Path, shared_data: Path
) -> None:
    path = _flip(
        shared_data / EVENTS,
        tmp_path / "air.ulg",
        b"Fvehicle_air_data:",
        b"baro_alt_meter",
        b"baro_alt_metre",
    )
    imp = UlogImporter(path, aid="baro")
    assert imp.mapping["baro"] == "sensor_baro"
    _, by_type = _samples(imp)
    d = _data(path, "sensor_baro")
    baro = by_type[PositionFix]
    assert [s.position_m for s in baro] == pytest.approx(
        [_isa(float(p)) for p in d["pressure"]], rel=1e-9, abs=1e-6
    )
    assert [s.stamp_ns for s in baro] == (d["timestamp_sample"] * 1000).tolist()
    assert {s.std_m for s in baro} == {3.5} and len(baro) == 31


def test_no_baro_at_all_is_said_when_asked_for(tmp_path: Path, shared_data: Path) -> None:
    path = _rewrite(
        shared_data / SMALL,
        tmp_path / "nobaro.ulg",
        _drop(("vehicle_air_data", "sensor_baro"), False),
    )
    imp = UlogImporter(path, aid=["gps", "baro"])
    assert imp.aids == ("gps",) and "baro" not in imp.mapping
    assert imp.events == [
        "aid 'baro' asked for, but the log has none",
        "no barometric altitude (vehicle_air_data, sensor_baro) in the log",
    ]
    assert UlogImporter(path).events == []  # not asked for: the default takes what there is
    assert UlogImporter(path, aid="gps").events == []


def test_the_attitude_can_be_ignored(shared_data: Path) -> None:
    imp = UlogImporter(shared_data / EVENTS, attitude="level")
    assert "attitude" not in imp.mapping
    records, by_type = _samples(imp)
    assert imp.rejected_by_reason == {"no_3d_fix": 160}  # nothing waits for an attitude
    assert len(by_type[AccelSample]) == 7783
    assert "/ulog/vehicle_attitude" not in {r.topic for _, r in records if type(r) is RawRecord}


# -- raw topics ------------------------------------------------------------------------------


def test_raw_none_copies_nothing(shared_data: Path) -> None:
    imp = UlogImporter(shared_data / ROBOTO, raw="none")
    assert imp.raw_topics == ()
    records, by_type = _samples(imp)
    assert not any(type(r) is RawRecord for _, r in records)
    assert len(records) == sum(len(v) for v in by_type.values()) > 1000


def test_raw_all_copies_every_topic_and_instance(shared_data: Path) -> None:
    path = shared_data / SMALL
    imp = UlogImporter(path, raw="all")
    ulog = ULog(str(path))
    n = {
        (f"/ulog/{d.name}" + (f"/{d.multi_id}" if d.multi_id else "")): len(d.data["timestamp"])
        for d in ulog.data_list
        if len(d.data["timestamp"])
    }
    assert "/ulog/sensor_accel/2" in n and "/ulog/sensor_baro/1" in n
    records, _ = _samples(imp)
    counts: dict[str, int] = {}
    for _, r in records:
        if type(r) is RawRecord:
            counts[r.topic] = counts.get(r.topic, 0) + 1
    assert counts == {**n, "/ulog/logging": 3}
    topics = imp.raw_topics
    assert len(topics) == len(n) + 1 and {t.topic for t in topics} == set(counts)
    imu1 = next(t for t in topics if t.topic == "/ulog/sensor_accel/1")
    assert imu1.schema_name == "ulog.sensor_accel"
    props = orjson.loads(imu1.schema_data)["properties"]
    assert list(props) == list(ulog.get_dataset("sensor_accel", 1).data)
    # the instances are kept apart, every row of each as it was logged
    rows = [row for _, row in _raw(records, "/ulog/sensor_accel/1")]
    d = ulog.get_dataset("sensor_accel", 1).data
    assert rows == [_row(d, i) for i in range(len(d["timestamp"]))]
    assert imp.counters["messages.sensor_accel"] == sum(
        len(x.data["timestamp"]) for x in ulog.data_list if x.name == "sensor_accel"
    )


def test_raw_rows_are_the_logged_rows(shared_data: Path) -> None:
    path = shared_data / SMALL
    records, _ = _samples(UlogImporter(path))
    d = _data(path, "vehicle_gps_position")
    rows = _raw(records, "/ulog/vehicle_gps_position")
    assert [t for t, _ in rows] == (d["timestamp"] * 1000).tolist()
    assert [row for _, row in rows] == [_row(d, i) for i in range(len(d["timestamp"]))]
    assert any(v is None for _, row in rows for v in row.values())  # NaN: null


def test_text_messages_in_time_order_at_their_place(tmp_path: Path, shared_data: Path) -> None:
    src = shared_data / ROBOTO
    ulog = ULog(str(src))
    sc = ulog.get_dataset("sensor_combined").data["timestamp"]
    tie = int(sc[500])

    def edit(u: Any) -> None:
        u.logged_messages[3].timestamp = tie  # at the time of a sample
        # two at the same time: WARNING then INFO, kept in that order
        u.logged_messages[9].timestamp = u.logged_messages[8].timestamp

    path = _rewrite(src, tmp_path / "text.ulg", edit)
    # one more, appended out of order: before every other message in time
    body = struct.pack("<BQ", ord("4"), 1000) + b"[test] early"
    with path.open("ab") as f:
        f.write(struct.pack("<HB", len(body), ord("L")) + body)
    imp = UlogImporter(path)
    records = list(imp.records())
    assert [t for t, _ in records] == sorted(t for t, _ in records)
    logging = _raw(records, "/ulog/logging")
    assert len(logging) == 15
    written = ULog(str(path)).logged_messages  # the file's order
    assert [m.message for m in written][-1] == "[test] early"
    in_time = sorted(written, key=lambda m: m.timestamp)  # stable: file order at equal times
    assert [row["message"] for _, row in logging] == [m.message for m in in_time]
    landing = next(t for t, row in logging if row["message"] == "[commander] Landing detected")
    assert [row["level"] for t, row in logging if t == landing] == ["WARNING", "INFO"]
    assert logging[0] == (1_000_000, {"level": "WARNING", "message": "[test] early", "tag": None})
    first = ulog.logged_messages[0]
    assert logging[1] == (
        first.timestamp * 1000,
        {"level": "INFO", "message": first.message, "tag": None},
    )
    # between the samples, and before a sample of the same time
    at = [r.topic for t, r in records if type(r) is RawRecord and t == tie * 1000]
    assert at[0] == "/ulog/logging" and "/ulog/sensor_combined" in at[1:]
    first_sample = next(i for i, (_, r) in enumerate(records) if type(r) is not RawRecord)
    last_text = max(
        i for i, (_, r) in enumerate(records) if getattr(r, "topic", "") == "/ulog/logging"
    )
    assert 2 < first_sample < last_text < len(records) - 1


# -- the columns of each sample --------------------------------------------------------------


def test_relative_stamps_and_an_invalid_one(tmp_path: Path, shared_data: Path) -> None:
    def edit(ulog: Any) -> None:
        rel = ulog.get_dataset("sensor_combined").data["accelerometer_timestamp_relative"]
        rel[:] = 250
        rel[700] = 0x7FFFFFFF  # PX4's RELATIVE_TIMESTAMP_INVALID

    path = _rewrite(shared_data / SMALL, tmp_path / "rel.ulg", edit)
    imp = UlogImporter(path)
    _, by_type = _samples(imp)
    d = _data(path, "sensor_combined")
    keep = np.arange(len(d["timestamp"])) != 700
    accel = by_type[AccelSample]
    assert [s.stamp_ns for s in accel] == ((d["timestamp"][keep] + 250) * 1000).tolist()
    assert imp.rejected_by_reason == {"accel_stamp_invalid": 1}
    assert imp.counters["rejected"] == 1


def test_no_relative_stamp_column_is_the_message_time(tmp_path: Path, shared_data: Path) -> None:
    path = _flip(
        shared_data / SMALL,
        tmp_path / "norel.ulg",
        b"Fsensor_combined:",
        b"accelerometer_timestamp_relative",
        b"accelerometer_timestamp_relativX",
    )
    _, by_type = _samples(UlogImporter(path))
    d = _data(path, "sensor_combined")
    assert [s.stamp_ns for s in by_type[AccelSample]] == (d["timestamp"] * 1000).tolist()


def _spans(path: Path) -> list[float]:
    """The reference: integral where below 0.8 of the interval since the last sample."""
    d = _data(path, "sensor_combined")
    t = d["timestamp"].astype(np.float64) + d["accelerometer_timestamp_relative"]
    interval = np.diff(t, prepend=t[0] - (t[1] - t[0])) * 1e-6
    dt = d["accelerometer_integral_dt"] * 1e-6
    return [float(x) if 0 < x < 0.8 * i else 0.0 for x, i in zip(dt, interval, strict=True)]


def test_span_of_each_sample(tmp_path: Path, shared_data: Path) -> None:
    # decimated: every sample averages ~4 ms of its ~100 ms interval
    low = [s.span_s for s in _samples(UlogImporter(shared_data / LOWRATE))[1][AccelSample]]
    want = _spans(shared_data / LOWRATE)
    assert len(low) == len(want) and low == pytest.approx(want, rel=1e-12)
    assert all(0.003 < s < 0.005 for s in low[1:]) and low[0] == pytest.approx(0.003966)
    # full rate: the integral is the interval, the whole interval (0) for every sample
    full = [s.span_s for s in _samples(UlogImporter(shared_data / EVENTS))[1][AccelSample]]
    assert full == [0.0] * 7763

    def edit(ulog: Any) -> None:
        d = ulog.get_dataset("sensor_combined").data
        t0 = int(d["timestamp"][0])
        d["timestamp"][:] = t0 + 10_000 * np.arange(len(d["timestamp"]))
        d["accelerometer_timestamp_relative"][:] = 0
        d["accelerometer_integral_dt"][:] = 8000  # exactly 0.8 of the interval: not short
        d["accelerometer_integral_dt"][5] = 7999
        d["accelerometer_integral_dt"][6] = 0
        d["timestamp"][7:] += 10  # one interval of 10.01 ms: 8000 µs is short there
        d["accelerometer_timestamp_relative"][9:] = 5  # and 10.005 ms: short too

    path = _rewrite(shared_data / SMALL, tmp_path / "spans.ulg", edit)
    spans = [s.span_s for s in _samples(UlogImporter(path, attitude="level"))[1][AccelSample]]
    assert spans[:10] == [0.0] * 5 + [0.007999, 0.0, 0.008, 0.0, 0.008]
    assert spans[10:] == [0.0] * (len(spans) - 10)


def test_two_samples_have_spans_one_none(tmp_path: Path, shared_data: Path) -> None:
    def keep(n: int) -> Callable[[Any], None]:
        def edit(ulog: Any) -> None:
            d = ulog.get_dataset("sensor_combined")
            d.data = {k: v[:n].copy() for k, v in d.data.items()}
            d.data["accelerometer_integral_dt"][:] = 1000
            d.data["timestamp"][1:] = d.data["timestamp"][0] + 10_000

        return edit

    two = _rewrite(shared_data / SMALL, tmp_path / "two.ulg", keep(2))
    assert [s.span_s for s in _samples(UlogImporter(two, attitude="level"))[1][AccelSample]] == [
        0.001,
        0.001,
    ]
    one = _rewrite(shared_data / SMALL, tmp_path / "one.ulg", keep(1))
    assert [s.span_s for s in _samples(UlogImporter(one, attitude="level"))[1][AccelSample]] == [
        0.0
    ]


def test_no_integral_column_is_the_whole_interval(tmp_path: Path, shared_data: Path) -> None:
    path = _flip(
        shared_data / LOWRATE,
        tmp_path / "noint.ulg",
        b"Fsensor_combined:",
        b"accelerometer_integral_dt",
        b"accelerometer_integral_dX",
    )
    accel = _samples(UlogImporter(path))[1][AccelSample]
    assert len(accel) == 341 and {s.span_s for s in accel} == {0.0}


def test_gnss_without_sigmas_or_validity_columns(tmp_path: Path, shared_data: Path) -> None:
    path = shared_data / SMALL
    for old, new in ((b"epv;", b"epX;"), (b"s_variance_m_s;", b"s_variance_m_X;")):
        path = _flip(path, tmp_path / "nosigma.ulg", b"Fvehicle_gps_position:", old, new)
    path = _flip(
        path,
        tmp_path / "novalid.ulg",
        b"Fvehicle_gps_position:",
        b"vel_ned_valid",
        b"vel_ned_valiX",
    )
    imp = UlogImporter(path)
    _, by_type = _samples(imp)
    g = _data(path, "vehicle_gps_position")
    gps = [s for s in by_type[PositionFix] if s.kind == "gps"]
    assert [s.std_m for s in gps] == [2.5] * 32  # position_std_m
    assert [s.std_mps for s in by_type[VelocityFix]] == [0.3] * 32  # velocity_std_mps
    assert [s.velocity_mps for s in by_type[VelocityFix]] == pytest.approx(
        (-g["vel_d_m_s"]).tolist()
    )
    assert imp.counters["std_default"] == 32 and imp.counters["velocity_std_default"] == 32
    # a horizontal axis reads eph, which is still there
    north = UlogImporter(path, axis="north")
    assert [s.std_m for s in _samples(north)[1][PositionFix]] == pytest.approx(g["eph"].tolist())


def test_gnss_without_eph_on_a_horizontal_axis(tmp_path: Path, shared_data: Path) -> None:
    path = _flip(
        shared_data / SMALL, tmp_path / "noeph.ulg", b"Fvehicle_gps_position:", b"eph;", b"epX;"
    )
    imp = UlogImporter(path, axis="north")
    assert [s.std_m for s in _samples(imp)[1][PositionFix]] == [2.5] * 32


def test_gnss_without_fix_type_or_doppler(tmp_path: Path, shared_data: Path) -> None:
    path = _flip(
        shared_data / EVENTS,
        tmp_path / "nofix.ulg",
        b"Fvehicle_gps_position:",
        b"fix_type",
        b"fix_typX",
    )
    imp = UlogImporter(path, aid="gps")
    assert len([s for s in _samples(imp)[1][PositionFix]]) == 583  # every row: no fix to judge
    assert "no_3d_fix" not in imp.rejected_by_reason
    path = _flip(
        shared_data / EVENTS,
        tmp_path / "novel.ulg",
        b"Fvehicle_gps_position:",
        b"vel_d_m_s",
        b"vel_d_m_X",
    )
    imp = UlogImporter(path)
    assert imp.aids == ("gps", "baro") and "gps_velocity" not in imp.mapping
    assert _samples(imp)[1][VelocityFix] == []


def test_velocity_flagged_invalid_is_rejected(tmp_path: Path, shared_data: Path) -> None:
    def edit(ulog: Any) -> None:
        ulog.get_dataset("vehicle_gps_position").data["vel_ned_valid"][[3, 10]] = 0

    path = _rewrite(shared_data / SMALL, tmp_path / "invalid.ulg", edit)
    imp = UlogImporter(path)
    _, by_type = _samples(imp)
    g = _data(path, "vehicle_gps_position")
    keep = np.ones(32, dtype=bool)
    keep[[3, 10]] = False
    vel = by_type[VelocityFix]
    assert [s.velocity_mps for s in vel] == pytest.approx((-g["vel_d_m_s"][keep]).tolist())
    assert [s.std_mps for s in vel] == pytest.approx(g["s_variance_m_s"][keep].tolist())
    assert [s.stamp_ns for s in vel] == (g["timestamp"][keep] * 1000).tolist()
    assert imp.rejected_by_reason == {"velocity_invalid": 2}
    # the positions of those rows are kept
    assert len([s for s in by_type[PositionFix] if s.kind == "gps"]) == 32
