"""recover / `navkf log recover`: unfinished, truncated and damaged files become valid ones."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from navkf.cli.log import log as log_command
from navkf.errors import LogError, LogFormatError
from navkf.logs import LogReader, LogWriter, recover
from navkf.logs.recover import RECOVERED_METADATA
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
