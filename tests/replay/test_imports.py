"""navkf.replay.imports: a foreign log → the sample-bus MCAP → replay, with a test importer.

The importer here reads a tiny text format made up for the test (one message
per line), so the conversion plumbing is checked on its own: what the real
importers (tlog, ULog, DataFlash, CAN logs) map is tested beside them.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import pytest

from navkf import __version__
from navkf.core import wire
from navkf.core.samples import AccelSample, PositionFix
from navkf.drivers import importer as importer_module
from navkf.drivers.importer import ImportRecord, LogImporter, RawRecord, RawTopic
from navkf.errors import ConfigError, LogError, LogFormatError
from navkf.logs import LogReader
from navkf.logs import writer as writer_module
from navkf.replay import ReplayError, replay_log
from navkf.replay.imports import (
    IMPORT_METADATA,
    ConvertSummary,
    convert_log,
    damage_line,
    file_table,
    prepared,
    require_mapped,
    source_table,
)
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples

RAW = "/textlog/lines"


class TextImporter(LogImporter):
    """``A <t_ns> <accel>`` / ``P <t_ns> <pos> <std>`` lines; log time = t + 1 ms; `x` lines bad.

    ``E <t_ns> <text>`` is a note (an event), ``D <t_ns> <text>`` a damaged definition. Options:
    ``gain`` (accel scale), ``lag_ns`` (log time after the stamp), ``label`` (any value, unused).
    """

    driver: ClassVar[str] = "textlog"

    def __init__(self, path: Any, *, source: str = "", **options: Any) -> None:
        unknown = set(options) - {"gain", "lag_ns", "label"}
        if unknown:
            raise ConfigError([f"sources.{source}: unknown key {k!r}" for k in sorted(unknown)])
        super().__init__(path, source=source, **options)
        self.gain = float(options.get("gain", 1.0))
        self.lag_ns = int(options.get("lag_ns", 1_000_000))

    @property
    def raw_topics(self) -> tuple[RawTopic, ...]:
        return (RawTopic(RAW, "textlog.line", b"", "", "text"),)

    def records(self) -> Iterator[ImportRecord]:
        for line in self.path.read_text().splitlines():
            self.counters["received"] += 1
            fields = line.split()
            stamp = int(fields[1])
            log_time = stamp + self.lag_ns
            yield log_time, RawRecord(RAW, line.encode())
            if fields[0] == "A":
                self.counters["mapped"] += 1
                yield log_time, AccelSample(stamp, self.gain * float(fields[2]), self.source)
            elif fields[0] == "P":
                self.counters["mapped"] += 1
                yield log_time, PositionFix(stamp, float(fields[2]), float(fields[3]), self.source)
            elif fields[0] == "E":
                self.events.append(" ".join(fields[2:]))
            elif fields[0] == "D":
                self.damage.append(" ".join(fields[2:]))
            else:
                self.reject("bad_line")

    def describe(self) -> list[str]:
        return [f"gain {self.gain:g}", f"log time {self.lag_ns} ns after the stamp"]


@pytest.fixture(autouse=True)
def textlog_registered(monkeypatch: pytest.MonkeyPatch) -> None:
    registry = dict(importer_module.IMPORTERS)
    registry[".txtlog"] = (__name__, "TextImporter")
    monkeypatch.setattr(importer_module, "IMPORTERS", registry)


def write_textlog(path: Path, seconds: float = 30.0) -> list[AccelSample | PositionFix]:
    """The simulator's inputs as a text log; one malformed line; returns the inputs."""
    block = simulate(seconds, SimConfig(seed=3))
    inputs = [s for s in block_samples(block) if isinstance(s, AccelSample | PositionFix)]
    lines = []
    for s in inputs:
        if isinstance(s, AccelSample):
            lines.append(f"A {s.stamp_ns} {s.accel_mps2!r}")
        else:
            lines.append(f"P {s.stamp_ns} {s.position_m!r} {s.std_m!r}")
    lines.insert(len(lines) // 2, f"x {inputs[len(inputs) // 2].stamp_ns} garbage")
    path.write_text("\n".join(lines) + "\n")
    return inputs


def test_convert_writes_inputs_raw_lines_and_metadata(tmp_path: Path) -> None:
    src = tmp_path / "flight.txtlog"
    inputs = write_textlog(src)
    out = tmp_path / "flight.mcap"
    summary = convert_log(src, out)
    n_accel = sum(isinstance(s, AccelSample) for s in inputs)
    assert summary.inputs == {"/navkf/accel": n_accel, "/navkf/position": len(inputs) - n_accel}
    assert summary.raw == {RAW: len(inputs) + 1}  # every line, the malformed one too
    assert summary.rejected_by_reason == {"bad_line": 1}
    assert summary.log_span_s == pytest.approx(30.0, abs=1e-9)
    with LogReader(out) as reader:
        got = [(t, wire.decode(topic, data)) for topic, t, data in reader.iter_raw(wire.TOPICS)]
        lines = [data.decode() for _, _, data in reader.iter_raw([RAW])]
        meta = reader.metadata[IMPORT_METADATA]
    # samples unchanged, in order, each logged 1 ms after its stamp (the importer's log time)
    assert [s for _, s in got] == [s._replace(source="textlog") for s in inputs]
    assert all(t == s.stamp_ns + 1_000_000 for t, s in got)
    assert lines[0].startswith("A 0 ") and sum(line.startswith("x ") for line in lines) == 1
    assert meta["importer"] == "TextImporter" and meta["path"] == str(src)
    assert (
        meta["config_origin"] == "defaults"
        and meta["mapping"] == "gain 1\nlog time 1000000 ns after the stamp"
    )
    assert "converted" in summary.describe() and "bad_line 1" in summary.describe()


def test_replay_of_the_converted_log_equals_replay_of_the_same_inputs(tmp_path: Path) -> None:
    src = tmp_path / "flight.txtlog"
    write_textlog(src)
    estimates = []
    for run in range(2):
        with prepared(src) as (path, conversion):
            assert conversion is not None and path.suffix == ".mcap"
            out = tmp_path / f"r{run}.mcap"
            summary = replay_log(path, out, label=src)
            assert summary.source == src  # the user's file, not the temporary one
        assert not path.exists()  # the temporary conversion is gone
        with LogReader(out) as reader:
            estimates.append([d for _, _, d in reader.iter_raw(["/navkf/estimate"])])
            assert reader.metadata["navkf.replay"]["source"] == str(src)
    assert len(estimates[0]) == 3001 and estimates[0] == estimates[1]  # deterministic


def test_config_table_maps_and_its_link_keys_are_dropped(tmp_path: Path) -> None:
    config = tmp_path / "map.toml"
    config.write_text(
        '[sources.fc]\ndriver = "textlog"\nurl = "udpin:127.0.0.1:14550"\ngain = 2.0\n'
        '[sources.other]\ndriver = "sim"\n'
    )
    assert source_table(config, "textlog") == {"driver": "textlog", "gain": 2.0, "name": "fc"}
    assert source_table(config, "can") == {}
    src = tmp_path / "flight.txtlog"
    inputs = write_textlog(src, seconds=2.0)
    out = tmp_path / "flight.mcap"
    summary = convert_log(src, out, config_path=config)
    assert summary.config_origin == f"--config {config}"
    with LogReader(out) as reader:
        accel = [s for _, s in reader.iter_samples(["/navkf/accel"])]
    first = next(s for s in inputs if isinstance(s, AccelSample))
    assert accel[0] == AccelSample(first.stamp_ns, 2.0 * first.accel_mps2, "fc")


def test_bad_mapping_and_two_tables_are_config_errors_and_leave_no_output(tmp_path: Path) -> None:
    src = tmp_path / "flight.txtlog"
    write_textlog(src, seconds=1.0)
    out = tmp_path / "flight.mcap"
    bad = tmp_path / "bad.toml"
    bad.write_text('[sources.fc]\ndriver = "textlog"\nbogus = 1\n')
    with pytest.raises(ConfigError, match="bogus"):
        convert_log(src, out, config_path=bad)
    two = tmp_path / "two.toml"
    two.write_text('[sources.a]\ndriver = "textlog"\n[sources.b]\ndriver = "textlog"\n')
    with pytest.raises(ConfigError, match=r"several tables .*sources\.a, sources\.b"):
        convert_log(src, out, config_path=two)
    assert not out.exists()


def test_a_record_with_an_impossible_time_is_counted_and_the_rest_kept(tmp_path: Path) -> None:
    src = tmp_path / "flipped.txtlog"
    inputs = write_textlog(src, seconds=1.0)
    lines = src.read_text().splitlines()
    lines.insert(10, f"A {2**64 + 5} 0.5")  # a flipped high byte: beyond any MCAP time
    src.write_text("\n".join(lines) + "\n")
    summary = convert_log(src, tmp_path / "out.mcap")
    # that line's raw record and its sample, each refused; nothing else lost
    assert summary.rejected_by_reason == {"bad_line": 1, "time_out_of_range": 2}
    assert sum(summary.inputs.values()) == len(inputs)
    assert summary.raw == {RAW: len(inputs) + 1}


def test_a_log_that_maps_nothing_is_refused_with_the_reason(tmp_path: Path) -> None:
    src = tmp_path / "empty.txtlog"
    src.write_text("x 0 a\nx 10 b\n")
    with prepared(src) as (_, conversion):
        assert conversion is not None
        with pytest.raises(ReplayError, match="none of its 2 messages mapped"):
            require_mapped(conversion)


def test_unknown_file_types_and_mcap_files(tmp_path: Path) -> None:
    odd = tmp_path / "notes.xyz"
    odd.write_text("hello")
    with (
        pytest.raises(LogFormatError, match=r"no importer for '\.xyz'.*readable: mcap"),
        prepared(odd),
    ):
        pass
    src = tmp_path / "flight.txtlog"
    write_textlog(src, seconds=1.0)
    mcap = tmp_path / "flight.mcap"
    convert_log(src, mcap)
    renamed = tmp_path / "flight.data"  # an MCAP file is read as one whatever its name
    renamed.write_bytes(mcap.read_bytes())
    with prepared(renamed) as (path, conversion):
        assert path == renamed and conversion is None


def test_the_conversion_keeps_every_time_in_range_and_records_its_mapping(tmp_path: Path) -> None:
    config = tmp_path / "map.toml"
    # keys out of order: the options are recorded sorted; a TOML date is no JSON value
    config.write_text(
        '[sources.fc]\ngain = 2.0\nlag_ns = 0\nlabel = 1979-05-27T07:32:00Z\ndriver = "textlog"\n'
    )
    top = wire.STAMP_MAX_NS
    src = tmp_path / "edges.txtlog"
    lines = ["A 0 0.5", "E 5 first note", "E 6 second note", "D 7 header one", "D 8 header two"]
    lines += ["P 10 1.0 2.0", f"A {top} 0.25", f"A {top + 1} 0.125"]
    src.write_text("\n".join(lines) + "\n")
    out = tmp_path / "edges.mcap"
    summary = convert_log(src, out, config_path=config)
    assert (summary.source, summary.out, summary.importer) == (src, out, "TextImporter")
    # log time 0 and the largest stamp are kept; one past it loses its raw line and sample
    assert summary.inputs == {"/navkf/accel": 2, "/navkf/position": 1}
    assert summary.aids == {"gps": 1}
    assert summary.raw == {RAW: 7}
    assert summary.rejected_by_reason == {"time_out_of_range": 2}
    assert summary.log_span_s == pytest.approx(top * 1e-9, rel=1e-12)
    assert summary.events == ["first note", "second note"]
    assert summary.damage == ["header one", "header two"]
    with LogReader(out) as reader:
        accel = [(t, s) for t, s in reader.iter_samples(["/navkf/accel"])]
        meta = reader.metadata[IMPORT_METADATA]
        channel = reader.topics[RAW]
        schema = reader.schema_of(channel)
    assert accel == [(0, AccelSample(0, 1.0, "fc")), (top, AccelSample(top, 0.5, "fc"))]
    assert channel.message_encoding == "text"
    assert schema is not None and (schema.name, schema.encoding) == ("textlog.line", "")
    assert meta["options"] == ('{"gain": 2.0, "label": "1979-05-27 07:32:00+00:00", "lag_ns": 0}')
    assert meta["mapping"] == "gain 2\nlog time 0 ns after the stamp"
    assert meta["events"] == "first note\nsecond note"
    assert meta["damage"] == "header one\nheader two"
    assert meta["config_origin"] == f"--config {config}"
    assert meta["navkf_version"] == __version__
    assert meta["source"] == "fc" and meta["path"] == str(src)


def test_the_converted_file_does_not_depend_on_how_long_the_conversion_took(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = tmp_path / "flight.txtlog"
    write_textlog(src, seconds=2.0)
    fast, slow = tmp_path / "fast.mcap", tmp_path / "slow.mcap"
    convert_log(src, fast)
    ticks = iter(range(0, 10**9, 10))  # a clock that moves 10 s at each look

    def clock() -> float:
        return float(next(ticks))

    with monkeypatch.context() as patch:
        patch.setattr(writer_module, "_monotonic", clock)
        patch.setattr(time, "monotonic", clock)
        convert_log(src, slow)
    with LogReader(fast) as a, LogReader(slow) as b:
        # chunks closed by size only: the same layout, however slow the machine
        assert len(a.chunks) == len(b.chunks) == 1
        assert list(a.iter_raw([RAW])) == list(b.iter_raw([RAW]))


def test_a_log_of_bad_lines_only_spans_no_time(tmp_path: Path) -> None:
    src = tmp_path / "bad.txtlog"
    src.write_text("x 100 a\nx 5000000000 b\n")
    summary = convert_log(src, tmp_path / "bad.mcap")
    assert summary.inputs == {} and summary.aids == {} and summary.raw == {RAW: 2}
    assert summary.log_span_s == 0.0


def test_a_conversion_that_cannot_write_raises_and_leaves_nothing(tmp_path: Path) -> None:
    src = tmp_path / "flight.txtlog"
    write_textlog(src, seconds=1.0)
    out = tmp_path / "no-such-folder" / "flight.mcap"
    with pytest.raises(LogError, match="cannot create log"):
        convert_log(src, out)
    assert not out.exists()


def test_a_real_ulog_counts_each_input_and_aid_it_wrote(shared_data: Path, tmp_path: Path) -> None:
    ulg = shared_data / "pyulog_sample_log_small.ulg"
    out = tmp_path / "small.mcap"
    summary = convert_log(ulg, out)
    inputs = {"/navkf/accel": 1298, "/navkf/position": 152, "/navkf/velocity": 32}
    assert summary.inputs == inputs
    assert summary.aids == {"gps": 32, "baro": 120, "gps_velocity": 32}
    assert summary.log_span_s == pytest.approx(6.496, abs=5e-4)
    with LogReader(out) as reader:
        written = {t: sum(1 for _ in reader.iter_raw([t])) for t in inputs}
    assert written == inputs
    assert "  aids: gps 32, baro 120, gps_velocity 32" in summary.describe().split("\n")
    # the accelerometer's mean rate, recorded for the replay's filter: (n - 1) / span
    with LogReader(out) as reader:
        stamps = [s.stamp_ns for _, s in reader.iter_samples(["/navkf/accel"])]
        recorded = float(reader.metadata["navkf.import"]["accel_rate_hz"])
    assert recorded == pytest.approx(
        (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9), rel=1e-5
    )
    assert 150.0 < recorded < 250.0  # sensor_combined of a PX4 log, ~200 Hz


def test_describe_says_every_part_of_a_conversion() -> None:
    summary = ConvertSummary(
        Path("f.txtlog"),
        Path("o.mcap"),
        "TextImporter",
        "defaults",
        inputs={"/navkf/position": 3, "/navkf/accel": 10},
        aids={"baro": 1, "gps": 2},
        raw={"/a": 4, "/b": 5},
        log_span_s=1.5,
        mapping=["gain 1", "lag 0"],
        rejected_by_reason={"z_reason": 1, "a_reason": 2},
        events=["a note"],
        damage=["FMT cut"],
    )
    rest = [
        "  read by TextImporter, mapping from defaults",
        "  gain 1",
        "  lag 0",
        "  aids: gps 2, baro 1",
        "  rejected: a_reason 2, z_reason 1",
        "  note: a note",
        "  damaged: FMT cut",
    ]
    head = "1.500 s of log, 10 accel, 3 position; 9 raw messages on 2 topics"
    assert summary.describe() == "\n".join([f"converted f.txtlog -> o.mcap: {head}", *rest])
    assert summary.describe(temporary=True) == "\n".join([f"converted f.txtlog: {head}", *rest])
    empty = ConvertSummary(Path("e.txtlog"), Path("o.mcap"), "TextImporter", "defaults")
    assert empty.describe(temporary=True) == (
        "converted e.txtlog: 0.000 s of log, no inputs; 0 raw messages on 0 topics\n"
        "  read by TextImporter, mapping from defaults"
    )


def _conversion(**fields: Any) -> ConvertSummary:
    return ConvertSummary(Path("f.bin"), Path("o.mcap"), "X", "defaults", **fields)


def test_a_damaged_header_is_one_line_naming_the_first_damage() -> None:
    one = _conversion(damage=["FMT 3 cut"])
    assert damage_line(one, "gone") == "f.bin: damaged header: FMT 3 cut; gone"
    two = _conversion(damage=["FMT 3 cut", "FMT 9 cut"])
    assert damage_line(two, "gone") == (
        "f.bin: damaged header: FMT 3 cut (and 1 more damaged definition); gone"
    )
    three = _conversion(damage=["FMT 3 cut", "FMT 9 cut", "FMT 12 cut"])
    assert damage_line(three, "gone") == (
        "f.bin: damaged header: FMT 3 cut (and 2 more damaged definitions); gone"
    )


def test_require_mapped_refuses_a_log_without_inputs_or_without_accel_after_damage() -> None:
    with pytest.raises(ReplayError) as caught:
        require_mapped(_conversion(damage=["FMT 3 cut"], inputs={"/navkf/position": 4}))
    assert str(caught.value) == (
        "f.bin: damaged header: FMT 3 cut; no accelerometer sample left to replay"
    )
    # damage that left the accelerometer, or no damage and some input: replayed
    require_mapped(_conversion(damage=["FMT 3 cut"], inputs={"/navkf/accel": 1}))
    require_mapped(_conversion(inputs={"/navkf/position": 1}))
    with pytest.raises(ReplayError) as nothing:
        require_mapped(_conversion())  # no counters at all: none read
    assert str(nothing.value) == (
        "f.bin: none of its 0 messages mapped to an accelerometer sample or a position fix "
        "(the mapping is printed above; --config with a [sources.<name>] table changes it)"
    )


def test_file_table_takes_the_table_of_the_files_driver_then_the_one_file_table(
    tmp_path: Path,
) -> None:
    def table_of(text: str, name: str = "hop.ulg") -> dict[str, Any]:
        config = tmp_path / "c.toml"
        config.write_text(text)
        return file_table(config, tmp_path / name)

    assert file_table(None, tmp_path / "hop.ulg") == {}
    link = '[sources.fc]\ndriver = "mavlink"\nurl = "udpin:127.0.0.1:14550"\nrate = 4\n'
    ulog = '[sources.u]\ndriver = "ulog"\naxis = "down"\n'
    # the table of the file's own driver, its link keys dropped
    assert table_of(link + ulog) == {"driver": "ulog", "axis": "down", "name": "u"}
    # a live link's table of another driver is not applied to the file
    assert table_of(link) == {}
    assert table_of('[sources.s]\ndriver = "sim"\n') == {}
    # the one table without link keys whose driver has an importer wins over the file's type
    assert table_of(link + '[sources.t]\ndriver = "mavlink"\nrate = 4\n') == {
        "driver": "mavlink",
        "rate": 4,
        "name": "t",
    }
    # a file of no known type: only such a table reads it; an empty driver is none
    assert table_of(ulog, "notes.xyz") == {"driver": "ulog", "axis": "down", "name": "u"}
    assert table_of('[sources.e]\ndriver = ""\n', "notes.xyz") == {}
    config = tmp_path / "c.toml"
    config.write_text('[sources.a]\ndriver = "mavlink"\n[sources.b]\ndriver = "dataflash"\n')
    with pytest.raises(ConfigError) as caught:
        file_table(config, tmp_path / "hop.ulg")
    assert caught.value.problems == [
        f"{config}: several [sources] tables could read hop.ulg (sources.a, sources.b): keep one"
    ]


def test_a_sources_key_that_is_no_table_names_the_file(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text("sources = 3\n")
    with pytest.raises(ConfigError) as caught:
        source_table(config, "ulog")
    assert caught.value.problems == [f"{config}: [sources] is not a table"]


# -- the real CLI on real third-party logs (../shared/data) ---------------------------------------
def estimates_of(path: Path) -> list[bytes]:
    with LogReader(path) as reader:
        return [data for _, _, data in reader.iter_raw(["/navkf/estimate"])]


def test_navkf_replay_of_a_tlog_twice_gives_identical_estimates(
    shared_data: Path, tmp_path: Path
) -> None:
    from tests.conftest import run_navkf

    tlog = shared_data / "uavlogviewer_vtol.tlog"
    # the telemetry-rate settings the importer suggests for a ~4 Hz log (docs/service.md)
    config = tmp_path / "tlog.toml"
    config.write_text(
        "[filter]\nfilter_rate_hz = 4\naccel_timeout_s = 2.0\nmax_time_jump_s = 5.0\n"
    )
    outs = []
    for run in range(2):
        out = tmp_path / f"vtol{run}.mcap"
        done = run_navkf("replay", tlog, "-o", out, "--config", config, timeout_s=120)
        assert done.returncode == 0, done.stderr
        assert f"converted {tlog}" in done.stdout and f"replayed {tlog}" in done.stdout
        assert "Traceback" not in done.stderr
        outs.append(estimates_of(out))
    assert len(outs[0]) > 500 and outs[0] == outs[1]
    verify = run_navkf("replay", tlog, "--verify")
    assert verify.returncode == 2 and "not an MCAP log" in verify.stderr


def test_navkf_log_convert_and_info_of_a_ulog(shared_data: Path, tmp_path: Path) -> None:
    from tests.conftest import run_navkf

    ulg = shared_data / "pyulog_sample_px4_events.ulg"
    out = tmp_path / "hop.mcap"
    done = run_navkf("log", "convert", ulg, "-o", out)
    assert done.returncode == 0, done.stderr
    with LogReader(out) as reader:
        accel = sum(1 for _ in reader.iter_raw(["/navkf/accel"]))
        meta = reader.metadata[IMPORT_METADATA]
        raw_topics = {t for t in reader.topics if t.startswith("/ulog/")}
    assert f"{accel} accel" in done.stdout  # what it says is what it wrote
    assert 7000 < accel < 8500  # sensor_combined at 250 Hz over 31 s, less what is refused
    assert meta["importer"] == "UlogImporter" and '"axis":"up"' in meta["options"]
    assert {"/ulog/sensor_combined", "/ulog/vehicle_local_position"} <= raw_topics
    again = run_navkf("log", "convert", ulg, "-o", out)
    assert again.returncode == 2 and "--force" in again.stderr  # never overwritten silently
    info = run_navkf("log", "info", ulg)
    assert info.returncode == 0, info.stderr
    assert "read by UlogImporter" in info.stdout and "/navkf/accel" in info.stdout
    assert str(out) not in info.stdout
    # the temporary converted file is gone when the command returns: the user's file is named
    assert f"file:        {ulg} (converted)" in info.stdout and "navkf-import" not in info.stdout


@pytest.mark.parametrize(
    ("lines", "rate"),
    [
        (["A 1000000000 0.1", "A 1250000000 0.1"], "4"),  # two samples 0.25 s apart: 4 Hz
        (["A 1000000000 0.1", "A 1100000000 0.1", "A 1600000000 0.1"], "3.33333"),
        (["A 1000000000 0.1", "P 1000000000 1.0 0.5"], None),  # one sample: no rate
        (["A 1000000000 0.1", "A 1000000000 0.2"], None),  # no time between them
        (["P 1000000000 1.0 0.5", "P 2000000000 1.0 0.5"], None),  # no accelerometer
    ],
)
def test_the_accelerometer_rate_is_recorded_when_there_is_one(
    tmp_path: Path, lines: list[str], rate: str | None
) -> None:
    src = tmp_path / "few.txtlog"
    src.write_text("\n".join(lines) + "\n")
    out = tmp_path / "few.mcap"
    convert_log(src, out)
    with LogReader(out) as reader:
        assert reader.metadata[IMPORT_METADATA].get("accel_rate_hz") == rate
