"""Bad input through the real CLI: damaged logs and configs, the exit code and one line each.

Every case runs ``python -m navkf ...`` as a subprocess (``tests.conftest.run_navkf``)
and checks the README's exit code, a single ``navkf: error:`` / ``navkf: config
error:`` / ``navkf: warning:`` line per problem and no traceback; for logs,
that nothing readable was lost (a replay of a cut file replays every input of
its complete chunks, ``log recover`` keeps them) and the input file is left
untouched. Neighbours (not repeated): fuzzed MAVLink bytes and random CAN frames
at a running daemon (``tests/drivers/mavlink/test_fuzz_daemon.py``,
``tests/drivers/can/test_fuzz_daemon.py``), 3000 mutated MAVLink packets
(``test_framing.py``), MCAP truncation at seeded offsets and byte flips in the
reader (``tests/logs/test_reader.py``), damaged tlogs (``test_tlog.py``),
config errors of ``navkf run`` (``tests/service/test_cli.py``).
"""

from __future__ import annotations

import hashlib
import random
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from navkf.core.samples import AccelSample, PositionFix
from navkf.logs import LogReader, LogWriter
from tests.conftest import run_navkf
from tests.logs._util import sim_samples

CHUNK_BYTES = 24 * 1024


@dataclass
class Outcome:
    rc: int
    stdout: str
    stderr: str

    def lines(self, prefix: str) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.startswith(prefix)]


def navkf(*args: str | Path) -> Outcome:
    done = run_navkf(*args, timeout_s=120)
    out = Outcome(done.returncode, done.stdout, done.stderr)
    assert "Traceback" not in out.stderr + out.stdout, out.stderr
    return out


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def good_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[int], list[int]]:
    """A 6 s simulator log in small chunks; each chunk's offset and its input count."""
    path = tmp_path_factory.mktemp("corpus") / "good.mcap"
    inputs: list[int] = []
    with LogWriter(path, chunk_size=CHUNK_BYTES, flush_interval_s=None) as writer:
        for sample in sim_samples(6.0, seed=4):
            chunk = writer.counters["chunks"]  # the open chunk takes this sample
            inputs += [0] * (chunk + 1 - len(inputs))
            inputs[chunk] += isinstance(sample, AccelSample | PositionFix)
            writer.write(sample)
    with LogReader(path) as reader:
        offsets = [c.offset for c in reader.chunks]
    assert len(offsets) == len(inputs) >= 8
    return path, offsets, inputs


def _replayed_inputs(path: Path) -> int:
    with LogReader(path) as reader:
        assert reader.finished and not reader.problems
        return sum(isinstance(s, AccelSample | PositionFix) for _, s in reader.iter_samples())


# -- MCAP cut at every chunk boundary, a corrupt chunk CRC ------------------------------------


def test_mcap_cut_at_every_chunk_boundary(
    good_log: tuple[Path, list[int], list[int]], tmp_path: Path
) -> None:
    path, offsets, inputs = good_log
    data = path.read_bytes()
    for i, offset in enumerate([*offsets[1:], len(data) - 30]):  # after chunk i (last: no footer)
        cut = tmp_path / f"cut{i}.mcap"
        cut.write_bytes(data[:offset])
        before = _digest(cut)
        info = navkf("log", "info", cut)
        assert info.rc == 0 and "NOT finished" in info.stdout, (i, info)
        out = tmp_path / f"cut{i}.replay.mcap"
        replay = navkf("replay", cut, "-o", out, "--max")
        assert replay.rc == 0, (i, replay.stderr)
        (warning,) = replay.lines("navkf: warning:")
        # a cut between chunks is an unfinished file; one inside the summary a truncated record
        assert ("unfinished" if i < len(offsets) - 1 else "truncated") in warning, warning
        # every input of the complete chunks replayed, nothing more
        assert _replayed_inputs(out) == sum(inputs[: i + 1]), i
        assert _digest(cut) == before
    # cut before the first chunk: nothing to replay is an error, and nothing is written
    head = tmp_path / "head.mcap"
    head.write_bytes(data[: offsets[0]])
    replay = navkf("replay", head, "-o", tmp_path / "head.replay.mcap", "--max")
    assert replay.rc == 1 and len(replay.lines("navkf: error:")) == 1, replay.stderr
    assert not (tmp_path / "head.replay.mcap").exists()


def test_mcap_cut_inside_a_chunk_keeps_the_chunks_before_it(
    good_log: tuple[Path, list[int], list[int]], tmp_path: Path
) -> None:
    path, offsets, inputs = good_log
    cut = tmp_path / "mid.mcap"
    cut.write_bytes(path.read_bytes()[: offsets[3] + 700])
    out = tmp_path / "mid.recovered.mcap"
    recover = navkf("log", "recover", cut, "-o", out)
    assert recover.rc == 0 and "truncated" in recover.stdout, recover
    assert _replayed_inputs(out) == sum(inputs[:3])
    report = navkf("report", cut, "-o", tmp_path / "report")
    assert report.rc == 0, report.stderr
    assert len(report.lines("navkf: warning:")) == 1, report.stderr
    assert (tmp_path / "report" / "rms.md").exists()


def test_mcap_corrupt_chunk_crc_loses_that_chunk_only(
    good_log: tuple[Path, list[int], list[int]], tmp_path: Path
) -> None:
    path, _offsets, inputs = good_log
    with LogReader(path) as reader:
        target = reader.chunks[2]
    data = bytearray(path.read_bytes())
    data[target.data_offset + 100] ^= 0x5A
    bad = tmp_path / "crc.mcap"
    bad.write_bytes(bytes(data))
    info = navkf("log", "info", bad)
    assert info.rc == 0 and "problems:" in info.stdout, info.stdout
    out = tmp_path / "crc.replay.mcap"
    replay = navkf("replay", bad, "-o", out, "--max")
    assert replay.rc == 0, replay.stderr
    (warning,) = replay.lines("navkf: warning:")
    assert "corrupt_chunk" in warning or "crc" in warning, warning
    assert _replayed_inputs(out) == sum(inputs) - inputs[2]


def test_shared_bad_mcap_files(shared_data: Path, tmp_path: Path) -> None:
    for name in ("chunk_not_closed.mcap", "zstd_chunk_with_padding.mcap"):
        path = shared_data / "mcap-bad" / name
        info = navkf("log", "info", path)
        assert info.rc == 0 and "problems:" in info.stdout, (name, info.stdout)
        for command in (("replay", path, "-o", tmp_path / f"{name}.out", "--max"),):
            out = navkf(*command)
            (error,) = out.lines("navkf: error:")
            assert out.rc == 1 and "no estimator inputs" in error, (name, out.stderr)
        assert not (tmp_path / f"{name}.out").exists()
        report = navkf("report", path, "-o", tmp_path / f"{name}.report")
        assert report.rc == 1 and len(report.lines("navkf: error:")) == 1, report.stderr


def test_not_a_log_and_a_missing_one(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(3).bytes(5000))
    for command in (("log", "info", junk), ("replay", junk, "-o", tmp_path / "o.mcap")):
        out = navkf(*command)
        (error,) = out.lines("navkf: error:")
        assert out.rc == 1 and "not an MCAP file" in error, out.stderr
    out = navkf("replay", tmp_path / "absent.mcap", "-o", tmp_path / "o.mcap")
    assert out.rc == 2 and "does not exist" in out.stderr, out.stderr


# -- foreign logs: ULog and tlog, cut and with flipped bytes -------------------------------------


def _flipped(src: Path, dst: Path, n: int, seed: int, skip: int = 0) -> Path:
    data = bytearray(src.read_bytes())
    rng = np.random.default_rng(seed)
    for i in rng.integers(skip, len(data), n):
        data[int(i)] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def test_tlog_cut_and_flipped_replay_what_is_readable(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / "uavlogviewer_vtol.tlog"
    data = src.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: len(data) // 2 + 3])  # mid-record
    flipped = _flipped(src, tmp_path / "flip.tlog", 5, seed=5)
    counts = []
    for path in (src, cut, flipped):
        info = navkf("log", "info", path)
        assert info.rc == 0, info.stderr
        out = tmp_path / f"{path.stem}.replay.mcap"
        replay = navkf("replay", path, "-o", out, "--max")
        assert replay.rc == 0 and not replay.lines("navkf: error:"), replay.stderr
        counts.append(_replayed_inputs(out))
    full, half, flip = counts
    assert 0.4 * full < half < 0.6 * full, counts  # the first half, all of it
    assert full - 5 <= flip <= full, counts  # 5 flipped bytes cost at most 5 inputs


# One byte of one record's 8-byte arrival time (big-endian µs) flipped: that record now
# claims to arrive 1.1 h later; the records after it "go back" and are held at that time.
TLOG_TIME_BYTE = 273606


def test_tlog_one_corrupt_arrival_time_costs_one_record(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / "uavlogviewer_vtol.tlog"
    data = bytearray(src.read_bytes())
    assert data[TLOG_TIME_BYTE - 4 : TLOG_TIME_BYTE + 1].hex() == "000572ed05"
    data[TLOG_TIME_BYTE] ^= 0xFF
    bad = tmp_path / "onebyte.tlog"
    bad.write_bytes(bytes(data))
    outs = []
    for path in (src, bad):
        out = tmp_path / f"{path.stem}.mcap"
        assert navkf("replay", path, "-o", out, "--max").rc == 0
        outs.append(_replayed_inputs(out))
    assert outs[1] >= outs[0] - 2, outs


def test_ulog_cut_is_one_clear_error(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / "pyulog_sample_log_small.ulg"
    why = {100: "defines no topic at all: cut short", 20_000: "defined but never logged: trunc"}
    for n in (100, 20_000):  # inside the header / inside the format definitions
        cut = tmp_path / f"cut{n}.ulg"
        cut.write_bytes(src.read_bytes()[:n])
        for command in (("log", "info", cut), ("replay", cut, "-o", tmp_path / f"{n}.mcap")):
            out = navkf(*command)
            (error,) = out.lines("navkf: error:")
            assert out.rc == 1 and "no accelerometer" in error and why[n] in error, out.stderr
            assert out.stdout == ""  # pyulog's own prints kept from the user
        assert not (tmp_path / f"{n}.mcap").exists()


def test_ulog_with_flipped_bytes_replays_what_is_readable(
    shared_data: Path, tmp_path: Path
) -> None:
    src = shared_data / "pyulog_sample_log_small.ulg"
    data = bytearray(src.read_bytes())
    rng = random.Random(1)
    for _ in range(200):
        data[rng.randrange(len(data))] ^= 0xFF
    flipped = tmp_path / "flip.ulg"
    flipped.write_bytes(bytes(data))
    out = navkf("replay", flipped, "-o", tmp_path / "flip.mcap", "--max")
    # (today: exit 1, one line, no traceback — `navkf()` checks the last)
    assert out.rc == 0, out.stderr
    assert _replayed_inputs(tmp_path / "flip.mcap") > 0


# -- configuration: invalid TOML, out-of-range values --------------------------------------------

CONFIGS = {
    "syntax": ("[log\nenabled = true\n", 1, "config error"),
    "type": ('[log]\nqueue_size = "big"\n', 1, "log.queue_size"),
    "range_queue": ("[log]\nqueue_size = 0\n", 1, "log.queue_size"),
    "fsync_word": ('[log]\nfsync = "always"\n', 1, "log.fsync"),
    "range_gate": ("[filter]\nnis_gate = 0.5\n", 1, "filter.nis_gate"),
    "nan_rate": ("[filter]\nfilter_rate_hz = nan\n", 1, "filter.filter_rate_hz"),
    "sim_rate": ('[sources.s]\ndriver = "sim"\nrate_hz = -5.0\n', 1, "rate_hz"),
    "unknown_key": ("[log]\nfsink = true\n", 1, "fsink"),
    "unknown_driver": ('[sources.s]\ndriver = "warp"\n', 1, "warp"),
    "mavlink_url": ('[sources.fc]\ndriver = "mavlink"\nurl = "udpin:nohost"\n', 1, "url"),
    "can_bitrate": (
        '[sources.c]\ndriver = "can"\ninterface = "virtual"\nbitrate = -1\n',
        1,
        "bitrate",
    ),
    "three_at_once": (
        "[log]\nqueue_size = 0\n[bus]\nsize = -1\n[filter]\nnis_gate = 0.5\n",
        3,
        "bus.size",
    ),
}


@pytest.mark.parametrize("case", sorted(CONFIGS))
def test_invalid_config_is_exit_2_one_line_per_problem(case: str, tmp_path: Path) -> None:
    text, n_problems, needle = CONFIGS[case]
    config = tmp_path / "bad.toml"
    config.write_text(
        text + f'[log]\ndir = "{tmp_path / "logs"}"\n' if "[log]" not in text else text
    )
    before = sorted(p.name for p in tmp_path.iterdir())
    check = navkf("run", "--check", "--config", config)
    errors = check.lines("navkf: config error:")
    assert check.rc == 2 and len(errors) == n_problems, (case, check.stderr)
    assert any(needle in e for e in errors), (case, errors)
    assert check.stdout == "", "nothing printed as the effective config"
    # the same file at the commands that take one: the same exit code, nothing written
    run = navkf("run", "--config", config, "--duration", "1", "--no-log")
    assert run.rc == 2 and run.lines("navkf: config error:") == errors, run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == before
