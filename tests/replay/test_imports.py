"""navkf.replay.imports: a foreign log → the sample-bus MCAP → replay, with a test importer.

The importer here reads a tiny text format made up for the test (one message
per line), so the conversion plumbing is checked on its own: what the real
importers (tlog, ULog, DataFlash, CAN logs) map is tested beside them.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import pytest

from navkf import wire
from navkf.drivers import importer as importer_module
from navkf.drivers.importer import ImportRecord, LogImporter, RawRecord, RawTopic
from navkf.errors import ConfigError, LogFormatError
from navkf.logs import LogReader
from navkf.replay import ReplayError, replay_log
from navkf.replay.imports import (
    IMPORT_METADATA,
    convert_log,
    prepared,
    require_mapped,
    source_table,
)
from navkf.samples import AccelSample, PositionFix
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples

RAW = "/textlog/lines"


class TextImporter(LogImporter):
    """``A <t_ns> <accel>`` / ``P <t_ns> <pos> <std>`` lines; log time = t + 1 ms; `x` lines bad."""

    driver: ClassVar[str] = "textlog"

    def __init__(self, path: Any, *, source: str = "", **options: Any) -> None:
        unknown = set(options) - {"gain"}
        if unknown:
            raise ConfigError([f"sources.{source}: unknown key {k!r}" for k in sorted(unknown)])
        super().__init__(path, source=source, **options)
        self.gain = float(options.get("gain", 1.0))

    @property
    def raw_topics(self) -> tuple[RawTopic, ...]:
        return (RawTopic(RAW, "textlog.line", b"", "", "text"),)

    def records(self) -> Iterator[ImportRecord]:
        for line in self.path.read_text().splitlines():
            self.counters["received"] += 1
            fields = line.split()
            stamp = int(fields[1])
            log_time = stamp + 1_000_000
            yield log_time, RawRecord(RAW, line.encode())
            if fields[0] == "A":
                self.counters["mapped"] += 1
                yield log_time, AccelSample(stamp, self.gain * float(fields[2]), self.source)
            elif fields[0] == "P":
                self.counters["mapped"] += 1
                yield log_time, PositionFix(stamp, float(fields[2]), float(fields[3]), self.source)
            else:
                self.reject("bad_line")

    def describe(self) -> list[str]:
        return [f"gain {self.gain:g}"]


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
    assert meta["config_origin"] == "defaults" and meta["mapping"] == "gain 1"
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
