"""Messages with implausible stamps in a real MCAP file: rejected at decode, the rest processed.

The files are written with the ``mcap`` package's own ``Writer`` (a foreign
writer, schemas and channels inside chunks), as another tool would write
them. Each bad message is a well-formed JSON message whose only fault is its
stamp (``sec = 10**12``, negative, or one past :data:`navkf.core.wire.STAMP_MAX_SEC`).
Before the fix one such accel sample aborted ``navkf replay`` with an error
about the *output* file, crashed ``navkf report`` with an OverflowError and
left ``navkf run`` (mcap source) without a single ``/navkf/status``.
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import Writer

from navkf.core import wire
from navkf.core.samples import AccelSample, Estimate, PositionFix, Sample, Status, Truth
from navkf.logs import LogReader
from navkf.replay import replay_log
from navkf.report.load import load_log
from tests.conftest import free_port, run_navkf

ACCEL_N = 1000  # 10 s at 100 Hz
AID_EVERY = 100  # 1 Hz
BAD_ACCEL = (500, 777)  # indices of accel samples whose stamp is replaced
BAD_AID = 300  # the aid at this accel index gets a bad stamp
BAD_STAMPS = ({"sec": 10**12, "nsec": 0}, {"sec": -1, "nsec": 0})
ONE_PAST_MAX = {"sec": wire.STAMP_MAX_SEC + 1, "nsec": 0}


@dataclass(frozen=True)
class Crafted:
    path: Path
    accel: int  # good messages per topic
    position: int
    bad: dict[str, int]  # bad messages per topic


def _write(path: Path, messages: list[tuple[str, int, bytes]]) -> None:
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="test_bad_input")
        channels: dict[str, int] = {}
        for topic in wire.TOPICS:
            spec = wire.TOPICS[topic]
            schema = writer.register_schema(
                spec.schema_name, wire.SCHEMA_ENCODING, wire.schema_bytes(topic)
            )
            channels[topic] = writer.register_channel(topic, wire.MESSAGE_ENCODING, schema)
        for topic, log_time, data in messages:
            writer.add_message(channels[topic], log_time=log_time, data=data, publish_time=0)
        writer.finish()


def _bad(sample: Sample, stamp: dict[str, int]) -> bytes:
    message = wire.to_dict(sample)
    message["stamp"] = stamp
    return json.dumps(message).encode()


def craft(path: Path, *, bad_outputs: bool = False, bad: bool = True) -> Crafted:
    """100 Hz accel, 1 Hz aids and truth; bad stamps on two accels and one aid.

    ``bad_outputs`` adds one estimate, status and truth message each with a bad
    stamp (a report reads those topics too). ``bad=False`` writes the same log
    without any bad message (the reference).
    """
    messages: list[tuple[str, int, bytes]] = []
    counts = {"accel": 0, "position": 0}
    bad_counts: dict[str, int] = {}

    def add(topic: str, log_time: int, sample: Sample, stamp: dict[str, int] | None) -> None:
        if stamp is None:
            messages.append((topic, log_time, wire.encode(sample)))
        elif bad:
            messages.append((topic, log_time, _bad(sample, stamp)))
            bad_counts[topic] = bad_counts.get(topic, 0) + 1

    for k in range(ACCEL_N):
        t = 1_000_000_000 + k * 10_000_000
        accel_stamp = BAD_STAMPS[BAD_ACCEL.index(k)] if k in BAD_ACCEL else None
        add("/navkf/accel", t, AccelSample(t, 0.02, "imu"), accel_stamp)
        counts["accel"] += accel_stamp is None
        if k % AID_EVERY == 0:
            aid_stamp = ONE_PAST_MAX if k == BAD_AID else None
            add("/navkf/position", t, PositionFix(t, 0.001 * k, 2.5, "gps"), aid_stamp)
            counts["position"] += aid_stamp is None
            add("/navkf/truth", t, Truth(t, 0.0, 0.0, 0.02, 0.0), None)
        if bad_outputs and k == 650:
            add("/navkf/truth", t, Truth(t, 0.0, 0.0, 0.0, 0.0), BAD_STAMPS[0])
            add("/navkf/estimate", t, Estimate(t, 1, 0, 0, 0, 1, 1, 1, "ok"), BAD_STAMPS[0])
            add("/navkf/status", t, Status(t, "ok"), BAD_STAMPS[1])
    _write(path, messages)
    return Crafted(path, counts["accel"], counts["position"], bad_counts)


def raw(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with LogReader(path) as reader:
        assert reader.finished
        return [(log_time, data) for _, log_time, data in reader.iter_raw([topic])]


def navkf(*args: str | Path, timeout_s: float = 90.0) -> subprocess.CompletedProcess[str]:
    return run_navkf(*args, timeout_s=timeout_s)


def test_replay_rejects_bad_stamps_counts_them_and_replays_the_rest(tmp_path: Path) -> None:
    crafted = craft(tmp_path / "bad.mcap")
    assert crafted.bad == {"/navkf/accel": 2, "/navkf/position": 1}
    summary = replay_log(crafted.path, tmp_path / "out.mcap")
    assert summary.inputs == {"/navkf/accel": ACCEL_N - 2, "/navkf/position": 10 - 1}
    assert summary.problem_counts == {"decode_error": 3, "decode_error.stamp_out_of_range": 3}
    assert sum("out of range" in p for p in summary.problems) == 3
    assert summary.truth == 10  # truth is copied as recorded

    # everything else went through, exactly as if the bad messages had never been there
    reference = craft(tmp_path / "good.mcap", bad=False)
    replay_log(reference.path, tmp_path / "ref.mcap")
    for topic in ("/navkf/accel", "/navkf/position", "/navkf/estimate", "/navkf/truth"):
        got, want = raw(tmp_path / "out.mcap", topic), raw(tmp_path / "ref.mcap", topic)
        assert got == want, topic
    estimates = raw(tmp_path / "out.mcap", "/navkf/estimate")
    assert len(estimates) == ACCEL_N - 2 == summary.estimates
    last = wire.decode("/navkf/estimate", estimates[-1][1])
    assert last.stamp_ns == 1_000_000_000 + (ACCEL_N - 1) * 10_000_000
    statuses = [
        wire.decode("/navkf/status", d) for _, d in raw(tmp_path / "out.mcap", "/navkf/status")
    ]
    assert 10 <= len(statuses) <= 11 and statuses[-1].stamp_ns == last.stamp_ns
    assert isinstance(statuses[-1], Status)
    assert statuses[-1].counters["accel_in"] == ACCEL_N - 2
    assert statuses[-1].counters["aid_in"] == 9


def test_replay_and_report_cli_warn_in_one_line_and_exit_0(tmp_path: Path) -> None:
    crafted = craft(tmp_path / "bad.mcap", bad_outputs=True)
    out = tmp_path / "out.mcap"
    done = navkf("replay", crafted.path, "--max", "--out", out)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert f"{ACCEL_N - 2} accel, 9 position" in done.stdout
    warnings = [line for line in done.stderr.splitlines() if line.startswith("navkf: warning")]
    # replay decodes inputs only: the bad estimate/status are dropped unread, the truth copied
    assert warnings == [
        f"navkf: warning: {crafted.path}: problems in the log: decode_error 3, "
        "decode_error.stamp_out_of_range 3"
    ]
    assert str(out) not in done.stderr  # the old error blamed the output file
    verified = navkf("replay", "--verify", out)
    assert verified.returncode == 0, verified.stdout + verified.stderr
    assert f"identical: all {ACCEL_N - 2} recorded estimates reproduced" in verified.stdout

    figures = tmp_path / "figures"
    report = navkf("report", crafted.path, "-o", figures)
    assert report.returncode == 0, report.stderr
    assert "Traceback" not in report.stderr and "OverflowError" not in report.stderr
    # the report reads every topic: 2 accel + 1 aid + truth + estimate + status
    assert "problems in the log: decode_error 6, decode_error.stamp_out_of_range 6" in (
        report.stderr
    )
    drawn = sorted(p.name for p in figures.glob("*.png"))
    assert {"states.png", "innovations.png", "status.png"} <= set(drawn), drawn
    assert all((figures / name).stat().st_size > 10_000 for name in drawn)


def test_report_loads_every_good_sample_of_every_topic(tmp_path: Path) -> None:
    crafted = craft(tmp_path / "bad.mcap", bad_outputs=True)
    assert crafted.bad == {
        "/navkf/accel": 2,
        "/navkf/position": 1,
        "/navkf/truth": 1,
        "/navkf/estimate": 1,
        "/navkf/status": 1,
    }
    loaded = load_log(crafted.path)
    assert loaded.problem_counts == {"decode_error": 6, "decode_error.stamp_out_of_range": 6}
    series = loaded.series
    assert series.accel_stamp_ns.size == ACCEL_N - 2
    assert series.aid_stamp_ns.size == 9
    assert series.truth is not None and series.truth.stamp_ns.size == 10
    assert int(series.accel_stamp_ns.max()) == 1_000_000_000 + (ACCEL_N - 1) * 10_000_000
    assert int(series.accel_stamp_ns.min()) == 1_000_000_000
    # the log holds no good estimate, so the report replayed the inputs: one per accel
    assert loaded.replayed and series.estimates.stamp_ns.size == ACCEL_N - 2


def test_daemon_mcap_source_rejects_bad_stamps_and_keeps_logging_status(tmp_path: Path) -> None:
    crafted = craft(tmp_path / "bad.mcap")
    config = tmp_path / "mcap.toml"
    config.write_text(
        f'[sources.log]\ndriver = "mcap"\npath = "{crafted.path}"\nspeed = 0\ntruth = false\n'
    )
    logs = tmp_path / "logs"
    port = free_port()
    done = navkf(
        "run",
        "--config",
        config,
        "--duration",
        "30",  # a bound: it stops by itself once the source has ended
        "--log-dir",
        logs,
        "--listen",
        f"tcp/127.0.0.1:{port}",
        timeout_s=60.0,
    )
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "log write failed" not in done.stderr
    assert "every source has ended" in done.stderr
    (log,) = logs.glob("*.mcap")
    assert len(raw(log, "/navkf/accel")) == ACCEL_N - 2
    assert len(raw(log, "/navkf/position")) == 9
    assert len(raw(log, "/navkf/estimate")) == ACCEL_N - 2
    statuses = [wire.decode("/navkf/status", d) for _, d in raw(log, "/navkf/status")]
    assert statuses, "the daemon must keep writing /navkf/status"
    final = statuses[-1]
    assert isinstance(final, Status)
    assert final.counters["inputs"] == ACCEL_N - 2 + 9
    assert final.counters["accel_in"] == ACCEL_N - 2
    source = final.sources["log"]
    assert source["rejected"] == 3 and source["decoded"] == ACCEL_N - 2 + 9
