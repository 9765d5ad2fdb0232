"""recover / `navkf log recover`: unfinished, truncated and damaged files become valid ones."""

from __future__ import annotations

import gc
import os
import signal
import stat
import subprocess
import sys
import threading
import time
import warnings
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from navkf.cli.log import log as log_command
from navkf.errors import LogError, LogFormatError
from navkf.logs import LogReader, LogWriter, recover
from navkf.logs.reader import LogProblem
from navkf.logs.recover import RECOVERED_METADATA, RecoverReport
from tests.logs._util import expected_raw, mcap_messages, sim_samples

NAVKF = [sys.executable, "-c", "import sys; from navkf.cli import main; sys.exit(main())"]

FLUSH_INTERVAL_S = 1.0

# A writer at real-time pace: prints each stamp once write() returned, until killed.
WRITER = f"""
import sys, time
from navkf.logs import LogWriter
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples
samples = list(block_samples(simulate(20.0, SimConfig(seed=5))))
with LogWriter(sys.argv[1], flush_interval_s={FLUSH_INTERVAL_S}) as writer:
    t0 = time.monotonic()
    for sample in samples:
        delay = t0 + sample.stamp_ns * 1e-9 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        writer.write(sample)
        sys.stdout.write(f"{{sample.stamp_ns}}\\n")
        sys.stdout.flush()
"""


def _sim_log(
    path: Path, duration_s: float = 6.0, **options: object
) -> list[tuple[str, int, bytes]]:
    samples = sim_samples(duration_s)
    with LogWriter(path, **options) as writer:  # type: ignore[arg-type]
        for sample in samples:
            writer.write(sample)
    return expected_raw(samples)


def _assert_valid_indexed(path: Path) -> None:
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.chunk_indexes
    with LogReader(path) as reader:
        assert reader.finished


@pytest.mark.slow
def test_sigkilled_writer_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    log = tmp_path / "live.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(log)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    written: list[int] = []
    reader = threading.Thread(target=lambda: written.extend(int(x) for x in proc.stdout or []))
    reader.start()
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and proc.poll() is None:
            if written and written[-1] >= 2_950_000_000:
                break
            time.sleep(0.01)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        reader.join(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    assert written[-1] >= 2_950_000_000

    out = tmp_path / "recovered.mcap"
    result = subprocess.run(
        [*NAVKF, "log", "recover", str(log), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert "not finished" in result.stdout
    _assert_valid_indexed(out)
    recovered = [(t, lt, d) for t, lt, _, d in mcap_messages(out)]
    assert recovered, "nothing recovered"
    # byte for byte what the writer wrote, in order: the deterministic stream's prefix
    expected = expected_raw(sim_samples(20.0, seed=5))
    assert recovered == expected[: len(recovered)]
    lost_s = (written[-1] - recovered[-1][1]) * 1e-9
    print(f"SIGKILL: wrote up to {written[-1] * 1e-9:.2f} s, lost {lost_s:.3f} s")
    # a chunk reaches the file once its oldest message is flush_interval old: the loss is
    # that interval plus the writer's pacing and the kill's latency (50 ms allowed)
    assert 0.0 <= lost_s <= FLUSH_INTERVAL_S + 0.050, f"lost {lost_s:.3f} s"
    assert f"kept {len(recovered)} messages" in result.stdout


def test_truncated_file_keeps_every_complete_chunk(tmp_path: Path) -> None:
    src = tmp_path / "src.mcap"
    expected = _sim_log(src, chunk_size=8 * 1024)
    with LogReader(src) as reader:
        chunks = reader.chunks
        list(reader.iter_raw())
        per_chunk = [c.messages for c in reader.chunks]
    cut = chunks[4].offset + 9 + 20  # inside the 5th chunk's header
    damaged = tmp_path / "cut.mcap"
    damaged.write_bytes(src.read_bytes()[:cut])
    out = tmp_path / "out.mcap"
    report = recover(damaged, out)
    _assert_valid_indexed(out)
    kept = sum(per_chunk[:4])
    assert [(t, lt, d) for t, lt, _, d in mcap_messages(out)] == expected[:kept]
    assert report.kept_messages == kept and not report.source_finished
    assert (
        report.valid_bytes == chunks[4].offset and report.discarded_bytes == cut - chunks[4].offset
    )
    assert report.lost_spans == [(chunks[4].message_start_ns, chunks[4].message_end_ns)]
    assert not report.lossless
    text = report.describe()
    assert "lost: a chunk covering" in text and "truncated CHUNK record" in text
    assert f"kept {kept} messages" in text


def test_recovered_file_keeps_profile_metadata_and_says_it_was_recovered(tmp_path: Path) -> None:
    src = tmp_path / "src.mcap"
    with LogWriter(src, metadata={"run": {"vehicle": "v7"}}, profile="navkf") as writer:
        for sample in sim_samples(1.0):
            writer.write(sample)
    out = tmp_path / "out.mcap"
    report = recover(src, out)
    assert report.lossless and report.source_finished
    with open(out, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "navkf"
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert metadata["run"] == {"vehicle": "v7"}
    assert metadata[RECOVERED_METADATA]["source"] == str(src)
    assert metadata[RECOVERED_METADATA]["messages"] == str(report.kept_messages)
    assert mcap_messages(out) == mcap_messages(src)


def test_corrupt_chunk_is_reported_and_the_rest_recovered(tmp_path: Path) -> None:
    src = tmp_path / "src.mcap"
    expected = _sim_log(src, chunk_size=8 * 1024)
    with LogReader(src) as reader:
        target = reader.chunks[1]
    data = bytearray(src.read_bytes())
    data[target.data_offset + 40] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    out = tmp_path / "out.mcap"
    report = recover(bad, out)
    got = [(t, lt, d) for t, lt, _, d in mcap_messages(out)]
    assert set(got) < set(expected) and len(got) < len(expected)
    assert report.lost_spans == [(target.message_start_ns, target.message_end_ns)]
    assert {"corrupt_chunk", "crc_mismatch"} & set(report.problem_counts)


def test_shared_bad_files_recover_to_valid_empty_logs(shared_data: Path, tmp_path: Path) -> None:
    report = recover(shared_data / "mcap-bad" / "chunk_not_closed.mcap", tmp_path / "a.mcap")
    assert report.kept_messages == 0 and report.problem_counts == {"truncated": 1}
    assert "at byte 39" in str(report.problems[0])
    _ = mcap_messages(tmp_path / "a.mcap")  # opens with the mcap package
    report = recover(shared_data / "mcap-bad" / "zstd_chunk_with_padding.mcap", tmp_path / "b.mcap")
    assert report.kept_messages == 0 and report.problem_counts["missing_channel"] == 12
    assert mcap_messages(tmp_path / "b.mcap") == []


def test_recover_refuses_to_clobber_and_leaves_nothing_on_failure(tmp_path: Path) -> None:
    src = tmp_path / "src.mcap"
    _sim_log(src, 1.0)
    out = tmp_path / "out.mcap"
    out.write_bytes(b"precious")
    with pytest.raises(LogError, match="already exists"):
        recover(src, out)
    assert out.read_bytes() == b"precious"
    with pytest.raises(LogError, match="must not be the file being recovered"):
        recover(src, src, overwrite=True)
    recover(src, out, overwrite=True)
    assert len(mcap_messages(out)) == len(mcap_messages(src))
    not_mcap = tmp_path / "x.txt"
    not_mcap.write_text("nope")
    with pytest.raises(LogFormatError, match="not an MCAP file"):
        recover(not_mcap, tmp_path / "y.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.mcap", "src.mcap", "x.txt"]


def test_cli_recover_prints_what_was_kept_and_maps_errors(tmp_path: Path) -> None:
    src = tmp_path / "src.mcap"
    _sim_log(src, 1.0)
    runner = CliRunner()
    result = runner.invoke(log_command, ["recover", str(src), "-o", str(tmp_path / "o.mcap")])
    assert result.exit_code == 0, result.output
    assert "kept 204 messages" in result.output and "/navkf/accel: 101" in result.output
    result = runner.invoke(log_command, ["recover", str(src)])
    assert result.exit_code == 2 and "Missing option '-o'" in result.output
    result = runner.invoke(log_command, ["recover", str(tmp_path / "nope.mcap"), "-o", "x"])
    assert result.exit_code == 2 and "does not exist" in result.output
    # through main(): an existing output is a usage error as in every command: exit 2
    proc = subprocess.run(
        [*NAVKF, "log", "recover", str(src), "-o", str(tmp_path / "o.mcap")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert "already exists (use --force to overwrite)" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_recover_fsyncs_the_output_before_renaming_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A power loss right after the rename must not leave an empty or torn output."""
    src = tmp_path / "src.mcap"
    _sim_log(src, 1.0)
    out = tmp_path / "out.mcap"
    events: list[tuple[str, int]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append(("fsync", os.fstat(fd).st_size))
        real_fsync(fd)

    def replace(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> None:
        events.append(("replace", Path(a).stat().st_size))
        real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    recover(src, out)
    size = out.stat().st_size
    assert size > 0
    names = [name for name, _ in events]
    assert "replace" in names and "fsync" in names[: names.index("replace")]
    # the file fsynced before the rename was the complete output
    assert ("fsync", size) in events[: names.index("replace")]


# -- every record field survives recovery ----------------------------------------------------

Record = tuple[str, str, str, str, bytes, dict[str, str], int, int, int, bytes]


def _records(path: Path) -> tuple[list[Record], list[int]]:
    """Every message with every field a reader can see, in log-time order, and its channel id:
    (topic, message encoding, schema name, schema encoding, schema data, channel metadata,
    sequence, log time, publish time, data)."""
    records: list[Record] = []
    channel_ids: list[int] = []
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages(log_time_order=True):
            records.append(
                (
                    channel.topic,
                    channel.message_encoding,
                    schema.name if schema else "",
                    schema.encoding if schema else "",
                    bytes(schema.data) if schema else b"",
                    dict(channel.metadata),
                    message.sequence,
                    message.log_time,
                    message.publish_time,
                    bytes(message.data),
                )
            )
            channel_ids.append(message.channel_id)
    return records, channel_ids


def _assert_same_channels(source_ids: list[int], recovered_ids: list[int]) -> None:
    """Channel ids may be renumbered, but one source channel is one recovered channel."""
    mapping: dict[int, int] = {}
    for a, b in zip(source_ids, recovered_ids, strict=True):
        assert mapping.setdefault(a, b) == b, f"source channel {a} split over {mapping[a]}, {b}"
    assert len(set(mapping.values())) == len(mapping), "two source channels merged"


def _summary_counts(path: Path) -> tuple[int, int]:
    """(schemas, channels) in the file's summary."""
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    return len(summary.schemas), len(summary.channels)


def _daemon_log(path: Path, killed: Path) -> None:
    """A log written as the daemon writes it: log time = receive time (here 5 s after the
    sensor stamp, with jitter), publish time = the sensor stamp, per-channel sequences and
    the service metadata. ``killed`` is the file as a SIGKILL half way through leaves it:
    a snapshot of the unfinished file, cut inside its last chunk."""
    samples = sim_samples(6.0, seed=3)
    metadata = {"navkf.service": {"vehicle": "v3", "config_toml": "[filter]\n"}}
    with LogWriter(path, metadata=metadata, chunk_size=4 * 1024, flush_interval_s=None) as w:
        for i, sample in enumerate(samples):
            w.write(sample, log_time_ns=sample.stamp_ns + 5_000_000_000 + (i * 7919) % 3_000_000)
            if i == len(samples) // 2:
                w.flush()
                killed.write_bytes(path.read_bytes())
    with LogReader(killed) as reader:
        last = reader.chunks[-1]
    with open(killed, "r+b") as stream:
        stream.truncate(last.offset + 30)


def test_recovered_daemon_log_equals_the_original_in_every_record_field(tmp_path: Path) -> None:
    """A daemon log's publish time is the sensor stamp, not the log time: recovery must keep
    it, the sequences and the channels, or replay of the recovered file is silently wrong."""
    original, killed = tmp_path / "daemon.mcap", tmp_path / "killed.mcap"
    _daemon_log(original, killed)
    out = tmp_path / "out.mcap"
    before_ns = time.time_ns()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = recover(killed, out)
        gc.collect()
    assert not [w for w in caught if issubclass(w.category, ResourceWarning)], "a file left open"
    assert (report.source, report.output) == (killed, out)
    _assert_valid_indexed(out)
    want, want_ids = _records(original)
    got, got_ids = _records(out)
    assert 0.3 * len(want) < len(got) < 0.6 * len(want)  # about half: the kill's snapshot
    assert got == want[: len(got)]
    _assert_same_channels(want_ids[: len(got)], got_ids)
    # the fields that distinguish a daemon log really were there to be kept
    assert all(r[8] < r[7] for r in got), "publish time is the stamp, before the log time"
    assert {r[6] for r in got if r[0] == "/navkf/accel"} == set(range(report.kept["/navkf/accel"]))
    assert report.first_ns == got[0][7] and report.last_ns == got[-1][7]
    assert report.kept_messages == len(got) and not report.source_finished
    assert report.kept == {t: sum(1 for r in got if r[0] == t) for t in {r[0] for r in got}}
    assert _summary_counts(out) == _summary_counts(original)
    with open(out, "rb") as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.library.endswith(" (recovered by navkf)") and len(header.library) > 21
    assert metadata["navkf.service"] == {"vehicle": "v3", "config_toml": "[filter]\n"}
    assert metadata[RECOVERED_METADATA]["source_finished"] == "false"
    assert metadata[RECOVERED_METADATA]["source"] == str(killed)
    assert before_ns <= int(metadata[RECOVERED_METADATA]["recovered_unix_ns"]) <= time.time_ns()
    assert metadata[RECOVERED_METADATA]["messages"] == str(len(got))
    assert metadata[RECOVERED_METADATA]["problems"] == str(sum(report.problem_counts.values()))
    assert sum(report.problem_counts.values()) >= 2  # unfinished, and the cut chunk


def _foreign_log(path: Path) -> None:
    """An MCAP file as another tool writes it: channels with metadata, two channels sharing
    a schema, one with none, sequences that do not start at 0, publish ≠ log time, and the
    schemas and channels inside the chunks."""
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=2048, compression=CompressionType.NONE)
        writer.start(profile="ros2", library="othertool 1.2")
        imu = writer.register_schema("sensor_msgs/Imu", "ros2msg", b"float64 x\n")
        gps = writer.register_schema("sensor_msgs/NavSatFix", "ros2msg", b"float64 lat\n")
        channels = [
            writer.register_channel("/imu/front", "cdr", imu, {"frame_id": "imu_front"}),
            writer.register_channel("/imu/rear", "cdr", imu, {"frame_id": "imu_rear", "q": "1"}),
            writer.register_channel("/gps", "cdr", gps, {}),
            writer.register_channel("/raw", "application/octet-stream", 0, {"note": "no schema"}),
        ]
        for i in range(400):
            cid = channels[i % len(channels)]
            writer.add_message(
                cid,
                log_time=1_000_000_000 + i * 1_000_000,
                data=bytes([i % 251]) * (1 + i % 13),
                publish_time=900_000_000 + i * 999_000,
                sequence=1000 + 3 * i,
            )
        writer.finish()  # type: ignore[no-untyped-call]


def test_recovered_foreign_log_keeps_channel_metadata_schemas_and_sequences(
    tmp_path: Path,
) -> None:
    original = tmp_path / "foreign.mcap"
    _foreign_log(original)
    with LogReader(original) as reader:
        chunks = reader.chunks
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(original.read_bytes()[: chunks[-2].offset + 30])
    out = tmp_path / "out.mcap"
    report = recover(cut, out)
    want, want_ids = _records(original)
    got, got_ids = _records(out)
    assert len(want) // 2 < len(got) < len(want)
    assert got == want[: len(got)]
    _assert_same_channels(want_ids[: len(got)], got_ids)
    # two channels on one schema stay two channels on one schema; no schema is invented
    assert _summary_counts(out) == (2, 4)
    assert {r[5]["frame_id"] for r in got if "frame_id" in r[5]} == {"imu_front", "imu_rear"}
    with open(out, "rb") as stream:
        header = make_reader(stream).get_header()
    assert (header.profile, header.library) == ("ros2", "othertool 1.2 (recovered by navkf)")
    assert report.kept == {"/imu/front": len(got) // 4 + (len(got) % 4 > 0)} | {
        t: sum(1 for r in got if r[0] == t) for t in ("/imu/rear", "/gps", "/raw")
    }


def test_recover_writes_the_compression_asked_for(tmp_path: Path) -> None:
    src = tmp_path / "src.mcap"
    _sim_log(src, 1.0, compression="none")
    for compression, stored in (("zstd", "zstd"), ("lz4", "lz4"), ("none", "")):
        out = tmp_path / f"{compression}.mcap"
        recover(src, out, compression=compression)
        with open(out, "rb") as stream:
            summary = make_reader(stream).get_summary()
        assert summary is not None and summary.chunk_indexes
        assert {c.compression for c in summary.chunk_indexes} == {stored}
        assert mcap_messages(out) == mcap_messages(src)
    with pytest.raises(LogError, match="compression must be one of zstd, lz4, none: 'gzip'"):
        recover(src, tmp_path / "gzip.mcap", compression="gzip")
    assert not (tmp_path / "gzip.mcap").exists()


def test_a_report_made_by_hand_has_no_problems_by_default(tmp_path: Path) -> None:
    report = RecoverReport(tmp_path / "a", tmp_path / "b", True, 10, 10, {"/x": 2}, 1, 2, [])
    assert (report.problems, report.problem_counts) == ([], {})
    assert report.lossless and report.kept_messages == 2 and report.discarded_bytes == 0


def test_an_intact_unfinished_log_is_lossless(tmp_path: Path) -> None:
    """A file whose writer was killed between chunks lost nothing that reached the disk."""
    src = tmp_path / "src.mcap"
    snapshot = tmp_path / "snapshot.mcap"
    samples = sim_samples(2.0)
    with LogWriter(src, flush_interval_s=None) as writer:
        for sample in samples:
            writer.write(sample)
        writer.flush()
        snapshot.write_bytes(src.read_bytes())
    report = recover(snapshot, tmp_path / "out.mcap")
    assert report.problem_counts == {"unfinished": 1}
    assert report.lossless and not report.source_finished
    assert report.kept_messages == len(samples) and report.discarded_bytes == 0
    assert report.valid_bytes == report.source_bytes == snapshot.stat().st_size
    # a lost chunk alone, or any other problem alone, is a loss
    assert not replace(report, lost_spans=[(1, 2)]).lossless
    assert not replace(report, problem_counts={"unfinished": 1, "crc_mismatch": 1}).lossless
    assert replace(report, problem_counts={}).lossless


def test_describe_says_how_many_problems_it_does_not_list(tmp_path: Path) -> None:
    src = tmp_path / "src.mcap"
    _sim_log(src, 1.0)
    report = recover(src, tmp_path / "out.mcap")
    assert "more problems" not in report.describe() and "no messages" not in report.describe()
    assert "log time 0.000 .. 1.000 s" in report.describe()
    problem = LogProblem("crc_mismatch", "bad crc", str(src), 10)
    shown = replace(report, problems=[problem], problem_counts={"crc_mismatch": 3})
    text = shown.describe()
    assert "problem [crc_mismatch]: bad crc" in text
    assert "... and 2 more problems ({'crc_mismatch': 3})" in text
    exact = replace(report, problems=[problem], problem_counts={"crc_mismatch": 1})
    assert "more problems" not in exact.describe()
    one = replace(report, problems=[problem], problem_counts={"crc_mismatch": 2})
    assert "... and 1 more problems ({'crc_mismatch': 2})" in one.describe()
    size = src.stat().st_size
    assert f"  source: finished, {size} bytes, {size} in complete records, 0 discarded" in text
    cut = replace(
        report,
        source_finished=False,
        valid_bytes=size - 1000,
        first_ns=250_000_000,
        last_ns=4_750_000_000,
        lost_spans=[(1_500_000_000, 2_250_000_000), (3_000_000_000, 3_125_000_000)],
    )
    lines = cut.describe().splitlines()
    assert "(log time 0.250 .. 4.750 s)" in lines[1]
    assert lines[-3:] == [
        f"  source: not finished (no summary), {size} bytes, {size - 1000} in complete records,"
        " 1000 discarded",
        "  lost: a chunk covering log time 1.500 .. 2.250 s",
        "  lost: a chunk covering log time 3.000 .. 3.125 s",
    ]
    empty = replace(report, kept={}, first_ns=None, last_ns=None)
    assert "kept 0 messages (no messages)" in empty.describe()
    assert "messages (no messages)" in replace(report, last_ns=None).describe()
    assert "messages (no messages)" in replace(report, first_ns=None).describe()


def test_recover_fsyncs_the_folder_after_the_rename(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The rename itself must be durable: a power loss after recover() returned must not
    bring back a folder without the output."""
    src = tmp_path / "src.mcap"
    _sim_log(src, 1.0)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    events: list[tuple[str, int, bool]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        info = os.fstat(fd)
        events.append(("fsync", info.st_ino, stat.S_ISDIR(info.st_mode)))
        real_fsync(fd)

    def replace_(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> None:
        events.append(("replace", 0, False))
        real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace_)
    fds_before = len(os.listdir("/proc/self/fd"))
    recover(src, out_dir / "out.mcap")
    assert len(os.listdir("/proc/self/fd")) == fds_before, "a descriptor was left open"
    renamed = [e[0] for e in events].index("replace")
    folder = ("fsync", out_dir.stat().st_ino, True)
    assert folder in events[renamed:], events
    assert ("fsync", tmp_path.stat().st_ino, True) not in events  # that folder did not change


def test_a_folder_that_cannot_be_fsynced_does_not_fail_the_recovery(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Some file systems refuse to open or fsync a folder: the output is there all the same."""
    src = tmp_path / "src.mcap"
    _sim_log(src, 1.0)
    real_fsync, real_open = os.fsync, os.open

    def fsync(fd: int) -> None:
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            raise OSError(22, "Invalid argument")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    fds_before = len(os.listdir("/proc/self/fd"))
    recover(src, tmp_path / "a.mcap")
    assert len(os.listdir("/proc/self/fd")) == fds_before
    assert mcap_messages(tmp_path / "a.mcap") == mcap_messages(src)

    def refuse_folders(path: str | os.PathLike[str], flags: int, *args: int) -> int:
        if Path(path).is_dir():
            raise OSError(13, "Permission denied")
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", refuse_folders)
    recover(src, tmp_path / "b.mcap")
    assert mcap_messages(tmp_path / "b.mcap") == mcap_messages(src)


def _open_files_named(name: str) -> list[str]:
    """This process's open files whose path contains ``name`` (deleted ones included)."""
    found = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue  # the descriptor listdir itself used
        if name in target:
            found.append(target)
    return found


def test_a_failed_write_leaves_neither_output_nor_partial_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = tmp_path / "src.mcap"
    _sim_log(src, 1.0)
    with pytest.raises(LogError, match=r"missing/out.mcap.partial: cannot create: No such file"):
        recover(src, tmp_path / "missing" / "out.mcap")

    def full_disk(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(LogError, match=r"out.mcap: cannot write: No space left on device") as e:
        recover(src, tmp_path / "out.mcap")
    # closed before raising, not whenever the traceback (which holds it) is collected
    assert not _open_files_named("out.mcap.partial"), e.traceback
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src.mcap"]
    monkeypatch.undo()

    def failing_disk(fd: int) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", failing_disk)
    with pytest.raises(LogError, match=r"out.mcap: cannot write: Input/output error") as e:
        recover(src, tmp_path / "out.mcap")
    assert not _open_files_named("out.mcap.partial"), e.traceback
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src.mcap"]
    monkeypatch.undo()

    # an interruption (Ctrl-C) mid-copy: re-raised as is, nothing left behind
    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(Writer, "add_message", interrupted)
    with pytest.raises(KeyboardInterrupt) as e:
        recover(src, tmp_path / "out.mcap")
    assert not _open_files_named("out.mcap.partial"), e.traceback
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src.mcap"]


def test_messages_of_a_channel_whose_schema_is_missing_are_kept_without_one(
    tmp_path: Path,
) -> None:
    """Hostile or buggy input: a channel names a schema the file lacks. Its messages are data
    all the same: kept (schemaless, as nothing can be said of their schema), and reported."""
    src = tmp_path / "orphan.mcap"
    with open(src, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start()
        schema = writer.register_schema("a", "ros2msg", b"x")
        ok = writer.register_channel("/ok", "cdr", schema, {})
        orphan = writer.register_channel("/orphan", "cdr", 99, {"k": "v"})
        for i in range(10):
            writer.add_message(ok if i % 2 else orphan, i, b"d%d" % i, 100 + i, 7 * i)
        writer.finish()  # type: ignore[no-untyped-call]
    out = tmp_path / "out.mcap"
    report = recover(src, out)
    assert report.kept == {"/ok": 5, "/orphan": 5}
    assert report.problem_counts == {"unknown_schema": 1} and not report.lossless
    assert "refers to schema id 99" in report.describe()
    got, _ = _records(out)
    kept = [(r[0], r[2], r[5]) for r in got]
    assert kept == [("/ok", "a", {}) if i % 2 else ("/orphan", "", {"k": "v"}) for i in range(10)]
    assert [r[6:] for r in got] == [(7 * i, i, 100 + i, b"d%d" % i) for i in range(10)]


def test_a_schema_record_with_the_reserved_id_0_is_not_given_to_schemaless_channels(
    tmp_path: Path,
) -> None:
    """Schema id 0 means "no schema" (MCAP spec): a hostile file that also holds a Schema
    record numbered 0 must not make its schemaless channels gain that schema."""
    src = tmp_path / "zero.mcap"
    with open(src, "wb") as stream:
        # no CRCs: the patch below must not make the chunk unreadable
        writer = Writer(stream, compression=CompressionType.NONE, enable_crcs=False)
        writer.start()
        writer.register_schema("bogus", "ros2msg", b"evil")
        raw = writer.register_channel("/raw", "application/octet-stream", 0, {})
        for i in range(5):
            writer.add_message(raw, i, b"r%d" % i, i, i)
        writer.finish()  # type: ignore[no-untyped-call]
    data = src.read_bytes()
    numbered_1 = b"\x01\x00" + len(b"bogus").to_bytes(4, "little") + b"bogus"
    assert data.count(numbered_1) >= 1
    src.write_bytes(data.replace(numbered_1, b"\x00\x00" + numbered_1[2:]))
    with LogReader(src) as reader:
        assert 0 in reader.schemas  # the premise: the reader did see a schema numbered 0
    out = tmp_path / "out.mcap"
    report = recover(src, out)
    assert report.kept == {"/raw": 5}
    got, _ = _records(out)
    assert [(r[0], r[2], r[3], r[4], r[9]) for r in got] == [
        ("/raw", "", "", b"", b"r%d" % i) for i in range(5)
    ]
    assert _summary_counts(out) == (0, 1)


def test_a_file_of_the_magic_alone_recovers_to_an_empty_valid_log(tmp_path: Path) -> None:
    """No header record, no message: a valid log all the same, with navkf's library string,
    no times, and the two problems counted by kind."""
    source, output = tmp_path / "magic.mcap", tmp_path / "out.mcap"
    source.write_bytes(b"\x89MCAP0\r\n")
    report = recover(source, output)
    assert (report.kept, report.first_ns, report.last_ns) == ({}, None, None)
    assert report.problem_counts == {"unfinished": 1, "bad_record": 1}
    assert not report.source_finished and report.valid_bytes == report.source_bytes == 8
    with open(output, "rb") as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        assert (header.profile, header.library) == ("", "(recovered by navkf)")
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert list(reader.iter_messages()) == []
    recovered = meta["navkf.recovered"]
    assert (recovered["messages"], recovered["problems"]) == ("0", "2")
    assert recovered["source_finished"] == "false"
