"""log_info / `navkf log info`: what a person needs to know about a log."""

from __future__ import annotations

import dataclasses
import json
import struct
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from navkf.cli.log import log as log_command
from navkf.core import wire
from navkf.core.samples import AccelSample, PositionFix, Truth, VelocityFix
from navkf.logs import LogReader, LogWriter, log_info
from navkf.logs.info import WALL_CLOCK_NS, iso_utc
from navkf.sim import SimConfig
from navkf.sim.stream import write_sim_log
from tests.logs._mcap import FINISH, HEADER, MAGIC, channel, chunk, message, rec, text


@pytest.fixture
def sim_log(tmp_path: Path) -> Path:
    path = tmp_path / "sim.mcap"
    write_sim_log(path, 20.0, SimConfig(seed=9, aid_rate_hz=2.0), chunk_size=16 * 1024)
    return path


def test_info_of_a_sim_log(sim_log: Path) -> None:
    info = log_info(sim_log)
    assert info.finished and not info.problems and not info.problem_counts
    assert info.messages == 2001 + 41 + 2001
    assert (info.start_ns, info.end_ns, info.duration_s) == (0, 20_000_000_000, 20.0)
    assert info.compression == ["zstd"] and info.chunks > 1
    topics = {t.topic: t for t in info.topics}
    assert set(topics) == {"/navkf/accel", "/navkf/position", "/navkf/truth"}
    accel, position = topics["/navkf/accel"], topics["/navkf/position"]
    assert accel.messages == 2001 and accel.rate_hz == pytest.approx(100.0, rel=1e-12)
    assert position.messages == 41 and position.rate_hz == pytest.approx(2.0, rel=1e-12)
    assert (accel.schema_name, accel.schema_encoding, accel.message_encoding) == (
        "navkf.AccelSample",
        "jsonschema",
        "json",
    )
    assert info.metadata["navkf.scenario"]["aid_rate_hz"] == "2.0"
    assert info.size_bytes == sim_log.stat().st_size
    text = info.describe()
    assert "state:       finished" in text
    assert "problems:    none, every message decodes" in text
    assert "100.000 Hz" in text and "navkf.PositionFix" in text
    assert info.decoded and info.decode_failures == []
    assert "messages:    4043 in " in text and " chunks (zstd)" in text


def test_info_of_an_unfinished_log_counts_what_is_there(sim_log: Path, tmp_path: Path) -> None:
    with LogReader(sim_log) as reader:
        cut_at = reader.chunks[-1].offset  # drop the last chunk and the summary
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(sim_log.read_bytes()[:cut_at])
    info = log_info(cut)
    assert not info.finished
    assert 0 < info.messages < 4043
    assert info.problem_counts == {"unfinished": 1}
    assert "NOT finished" in info.describe()
    assert sum(t.messages for t in info.topics) == info.messages


def test_cli_info_text_and_json(sim_log: Path) -> None:
    runner = CliRunner()
    text = runner.invoke(log_command, ["info", str(sim_log)])
    assert text.exit_code == 0, text.output
    assert "/navkf/truth" in text.output and "duration:    20.000 s" in text.output
    result = runner.invoke(log_command, ["info", "--json", str(sim_log)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["finished"] is True and data["messages"] == 4043
    assert data["duration_s"] == 20.0
    assert [t["topic"] for t in data["topics"]] == [
        "/navkf/accel",
        "/navkf/position",
        "/navkf/truth",
    ]


def test_cli_info_of_a_broken_shared_file(shared_data: Path) -> None:
    path = shared_data / "mcap-bad" / "chunk_not_closed.mcap"
    result = CliRunner().invoke(log_command, ["info", str(path)])
    assert result.exit_code == 0, result.output
    assert "NOT finished" in result.output
    assert "truncated 1" in result.output and "at byte 39" in result.output
    result = CliRunner().invoke(log_command, ["info", "--json", str(path)])
    assert json.loads(result.output)["problem_counts"] == {"truncated": 1}


def _log_with_bad_messages(path: Path) -> None:
    """100 good accel messages, 3 that are not JSON, 2 without a stamp, 1 good estimate."""
    good = b'{"schema_version":1,"stamp":{"sec":%d,"nsec":%d},"accel_mps2":0.1,"source":"t"}'
    with LogWriter(path) as writer:
        for k in range(106):
            stamp = k * 10_000_000
            if k in (7, 8, 50):
                data = b"{not json"
            elif k in (60, 61):
                data = b'{"schema_version":1,"accel_mps2":0.1,"source":"t"}'
            else:
                data = good % divmod(stamp, 1_000_000_000)
            writer.write_raw("/navkf/accel", data, stamp)


def test_info_decodes_every_message_and_counts_failures_by_reason(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    _log_with_bad_messages(path)
    info = log_info(path)
    assert info.finished and info.messages == 106
    assert info.problem_counts == {"decode_error": 5}
    by_reason = {(f.topic, f.reason): f for f in info.decode_failures}
    assert set(by_reason) == {("/navkf/accel", "not_json"), ("/navkf/accel", "bad_stamp")}
    not_json, no_stamp = (
        by_reason["/navkf/accel", "not_json"],
        by_reason["/navkf/accel", "bad_stamp"],
    )
    assert (not_json.messages, not_json.first_log_time_ns) == (3, 70_000_000)
    assert (no_stamp.messages, no_stamp.first_log_time_ns) == (2, 600_000_000)
    text = info.describe()
    assert "problems:    decode_error 5" in text
    assert "/navkf/accel: 3 messages do not decode (not_json), first at 0.070 s" in text
    assert "/navkf/accel: 2 messages do not decode (bad_stamp), first at 0.600 s" in text
    # replay's reader counts the same messages as undecodable
    with LogReader(path) as reader:
        assert len(list(reader.iter_samples())) == 101
        assert reader.counters["decode_error"] == 5
    quick = log_info(path, decode=False)
    assert quick.problem_counts == {} and not quick.decoded
    assert "not checked (--no-check)" in quick.describe()


def test_cli_info_check_is_the_default(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    _log_with_bad_messages(path)
    runner = CliRunner()
    checked = runner.invoke(log_command, ["info", str(path)])
    assert checked.exit_code == 0 and "decode_error 5" in checked.output, checked.output
    skipped = runner.invoke(log_command, ["info", "--no-check", str(path)])
    assert skipped.exit_code == 0 and "decode_error" not in skipped.output
    data = json.loads(runner.invoke(log_command, ["info", "--json", str(path)]).output)
    assert data["problem_counts"] == {"decode_error": 5}
    assert {(f["reason"], f["messages"]) for f in data["decode_failures"]} == {
        ("not_json", 3),
        ("bad_stamp", 2),
    }


def test_one_of_a_kind_is_singular(tmp_path: Path) -> None:
    path = tmp_path / "one.mcap"
    with LogWriter(path) as writer:
        writer.write(Truth(5_000_000_000, 0.0, 0.0, 0.0, 0.0))
    text = log_info(path).describe()
    assert "messages:    1 in 1 chunk (zstd)" in text
    assert "/navkf/truth          1 msg " in text


def test_wall_clock_log_times_are_relative_with_one_absolute_start(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    start_ns = 1_797_428_642_174_000_000  # 2026-12-16T13:44:02.174Z
    config = '[vehicle]\nname = "demo"\n' + "\n".join(f"k{i} = {i}" for i in range(40))
    with LogWriter(
        path, metadata={"navkf.service": {"vehicle": "car", "config_toml": config}}
    ) as w:
        for k in range(301):
            w.write(Truth(start_ns + k * 10_000_000, 0.0, 0.0, 0.0, 0.0))
    info = log_info(path)
    text = info.describe()
    assert "start:       2026-12-16T13:44:02.174Z (log time 1797428642174000000 ns)" in text
    assert "duration:    3.000 s" in text
    assert "0.000 .. 3.000 s" in text  # the topic's span, from the start
    assert "1797428645" not in text  # the end is never printed as an absolute time
    assert text.count("2026-12-16T13:44:02.174Z") == 1
    # the config is summarised; --verbose prints it whole
    assert "config_toml=<42 lines, " in text and "k39 = 39" not in text
    assert "vehicle=car" in text
    verbose = CliRunner().invoke(log_command, ["info", "--verbose", str(path)])
    assert (
        verbose.exit_code == 0
        and "k39 = 39" in verbose.output
        and "<42 lines" not in verbose.output
    )


def test_cli_info_missing_file_is_a_usage_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(log_command, ["info", str(tmp_path / "nope.mcap")])
    assert result.exit_code == 2 and "does not exist" in result.output


T0_NS = 1_800_000_000_000_000_000  # a wall-clock log time: 2027-01-15T08:00:00Z


def _metadata(name: str, pairs: list[tuple[str, str]]) -> bytes:
    body = b"".join(text(k) + text(v) for k, v in pairs)
    return rec(0x0C, text(name) + struct.pack("<I", len(body)) + body)


def test_the_text_of_a_hand_built_log_with_every_section(tmp_path: Path) -> None:
    """Every line of ``describe`` checked: rates, spans, aids, metadata forms, problems."""
    accel_schema = text("navkf.AccelSample") + text("jsonschema") + text("{}")
    channels = (
        rec(0x03, struct.pack("<H", 1) + accel_schema)
        + channel(1, "/navkf/accel", sid=1)
        + channel(2, "/navkf/position")
        + channel(3, "/navkf/velocity")
        + channel(4, "/other")
    )
    ms = 1_000_000

    def at(k_ms: int, cid: int, sample: object) -> bytes:
        return message(cid, T0_NS + k_ms * ms, wire.encode(sample))  # type: ignore[arg-type]

    records = b"".join(at(10 * k, 1, AccelSample(T0_NS + 10 * k * ms, 0.1)) for k in range(3))
    records += at(5, 2, PositionFix(T0_NS, 1.0, 2.0, "g", "gps"))
    records += at(6, 2, PositionFix(T0_NS, 1.0, 2.0, "b", "baro"))
    records += at(7, 2, PositionFix(T0_NS, 1.0, 2.0, "b", "baro"))
    records += at(8, 3, VelocityFix(T0_NS, 0.5, 0.1, "v"))
    records += at(9, 3, VelocityFix(T0_NS, 0.5, 0.1, "v"))
    records += message(1, T0_NS + 30 * ms, b"not json") + message(1, T0_NS + 31 * ms, b"nope")
    records += message(9, T0_NS + 32 * ms, b"{}")
    pairs = [("started_unix_ns", str(T0_NS)), ("long", "x" * 121), ("multi", "a\nb"), ("n", "12")]
    at_120 = [("edge", "y" * 120)]
    path = tmp_path / "every.mcap"
    body = channels + chunk(records, T0_NS, T0_NS + 32 * ms)
    body += _metadata("run", pairs) + _metadata("edge", at_120)
    path.write_bytes(MAGIC + HEADER + body + FINISH)
    info = log_info(path)
    size = path.stat().st_size
    assert info.describe().split("\n") == [
        f"file:        {path}",
        f"size:        0.00 MB ({size} bytes)",
        "state:       finished",
        "library:     hand-built   profile: -",
        "messages:    10 in 1 chunk (none)",
        "start:       2027-01-15T08:00:00.000Z (log time 1800000000000000000 ns)",
        "duration:    0.031 s (times below are from the start)",
        "topics:",
        "  /navkf/accel             5 msgs    129.032 Hz  navkf.AccelSample [jsonschema/json]"
        "  0.000 .. 0.031 s",
        "  /navkf/position          3 msgs   1000.000 Hz  (no schema) [-/json]  0.005 .. 0.007 s",
        "  /navkf/velocity          2 msgs   1000.000 Hz  (no schema) [-/json]  0.008 .. 0.009 s",
        "  /other                   0 msgs          - Hz  (no schema) [-/json]",
        "aids:        gps 1, baro 2, gps_velocity 2",
        "metadata run: started_unix_ns=2027-01-15T08:00:00.000Z, "
        "long=<1 line, 121 chars; --verbose shows it>, "
        "multi=<2 lines, 3 chars; --verbose shows it>, n=12",
        f"metadata edge: edge={'y' * 120}",
        "problems:    decode_error 2, log_time_backwards 1, missing_channel 1",
        f"  {path} at byte {len(MAGIC + HEADER + channels)}: message on channel id 9, which has"
        f" no channel record (uncompressed offset {len(records) - 33} in the chunk)",
        f"  {path} at byte {len(MAGIC + HEADER + channels)}: log time goes backwards inside a"
        " chunk (messages not written in log-time order); reordered",
        "  /navkf/accel: 2 messages do not decode (not_json), first at 0.030 s: /navkf/accel: "
        "not valid JSON (invalid literal, expected 'null': line 1 column 1 (char 0))",
    ]
    # --verbose: every value in full (the multi-line one too)
    full = f"metadata run: started_unix_ns={T0_NS}, long={'x' * 121}, multi=a\nb, n=12\n"
    assert full in info.describe(verbose=True)
    data = info.to_dict()
    assert data["problem_counts"] == {
        "missing_channel": 1,
        "log_time_backwards": 1,
        "decode_error": 2,
    }
    assert data["aids"] == {"gps": 1, "baro": 2, "gps_velocity": 2}
    assert data["topics"][0]["rate_hz"] == pytest.approx(4 / 0.031, rel=1e-12)
    assert data["duration_s"] == pytest.approx(0.031, rel=1e-12)
    assert data["decode_failures"] == [
        {
            "topic": "/navkf/accel",
            "reason": "not_json",
            "messages": 2,
            "first_log_time_ns": T0_NS + 30 * ms,
            "example": "/navkf/accel: not valid JSON (invalid literal, expected 'null': line 1 "
            "column 1 (char 0))",
        }
    ]


def test_the_text_of_an_unfinished_foreign_log_not_decoded(tmp_path: Path) -> None:
    second = 1_000_000_000
    path = tmp_path / "foreign.mcap"
    path.write_bytes(
        MAGIC
        + rec(0x01, text("ros2") + text(""))
        + channel(1, "/x")
        + chunk(message(1, 2 * second, b"a"), 2 * second, 2 * second, compression="zstd")
        + chunk(message(1, 3 * second + second // 2, b"b"), 3 * second, 4 * second)
    )
    info = log_info(path, decode=False)
    size = path.stat().st_size
    assert info.describe().split("\n") == [
        f"file:        {path}",
        f"size:        0.00 MB ({size} bytes)",
        "state:       NOT finished (no summary; see `navkf log recover`)",
        "library:     -   profile: ros2",
        "messages:    2 in 2 chunks (none, zstd)",
        "start:       log time 2.000 s",
        "duration:    1.500 s (times below are from the start)",
        "topics:",
        "  /x          2 msgs      0.667 Hz  (no schema) [-/json]  0.000 .. 1.500 s",
        "decoded:     not checked (--no-check)",
        "problems:    unfinished 1",
        f"  {path} at byte {size}: file ends after {size} bytes without a footer: never "
        "finished (crashed writer?); `navkf log recover` rewrites it",
    ]
    # the size in decimal megabytes, rounded: 1 005 001 bytes is 1.01 MB; no chunks: "none"
    rest = len(MAGIC + HEADER + channel(1, "/x") + FINISH) + 9
    big = tmp_path / "big.mcap"
    big.write_bytes(MAGIC + HEADER + channel(1, "/x") + rec(0x7F, bytes(1_005_001 - rest)) + FINISH)
    lines = log_info(big).describe().split("\n")
    assert lines[1] == "size:        1.01 MB (1005001 bytes)"
    assert lines[4] == "messages:    0 in 0 chunks (none)"


def test_a_clean_log_says_none_and_whether_it_was_decoded(tmp_path: Path) -> None:
    data = wire.encode(AccelSample(5, 0.5))
    path = tmp_path / "clean.mcap"
    path.write_bytes(MAGIC + HEADER + channel(1, "/navkf/accel") + message(1, 5, data) + FINISH)
    assert log_info(path).describe().split("\n")[-1] == "problems:    none, every message decodes"
    assert log_info(path, decode=False).describe().split("\n")[-2:] == [
        "decoded:     not checked (--no-check)",
        "problems:    none",
    ]
    # no header record: no profile or library (shown as "-")
    path.write_bytes(MAGIC + channel(1, "/navkf/accel") + message(1, 5, data) + FINISH)
    info = log_info(path)
    assert (info.profile, info.library) == ("", "")
    assert info.describe().split("\n")[3] == "library:     -   profile: -"


def test_wall_clock_times_are_shown_in_utc_from_2001_09_09(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TZ", "America/New_York")
    time.tzset()
    try:
        assert iso_utc(T0_NS) == "2027-01-15T08:00:00.000Z"
        assert iso_utc(T0_NS + 999_999) == "2027-01-15T08:00:00.000Z"  # truncated, not rounded
        assert iso_utc(T0_NS + 1_000_000) == "2027-01-15T08:00:00.001Z"
    finally:
        monkeypatch.delenv("TZ")
        time.tzset()
    path = tmp_path / "w.mcap"
    path.write_bytes(MAGIC + HEADER + channel(1, "/x") + message(1, 5, b"a") + FINISH)
    info = log_info(path)
    at_edge = dataclasses.replace(info, start_ns=WALL_CLOCK_NS, end_ns=WALL_CLOCK_NS)
    assert at_edge.describe().split("\n")[5] == (
        "start:       2001-09-09T01:46:40.000Z (log time 1000000000000000000 ns)"
    )
    before = dataclasses.replace(info, start_ns=WALL_CLOCK_NS - 1, end_ns=WALL_CLOCK_NS)
    assert before.describe().split("\n")[5] == "start:       log time 1000000000.000 s"


def _statistics(messages: int, chunks: int) -> bytes:
    return rec(0x0B, struct.pack("<QHIIIIQQI", messages, 0, 1, 0, 0, chunks, 0, 0, 0))


def test_a_summary_the_mcap_package_cannot_read_is_a_problem(tmp_path: Path) -> None:
    body = MAGIC + HEADER + channel(1, "/x") + chunk(message(1, 5, b"a"), 5, 5)
    body += rec(0x0F, struct.pack("<I", 0)) + _statistics(1, 1)
    # the footer points its summary at byte 3: inside the magic
    path = tmp_path / "s.mcap"
    path.write_bytes(body + rec(0x02, struct.pack("<QQI", 3, 0, 0)) + MAGIC)
    info = log_info(path)
    assert info.finished and info.problem_counts == {"summary_unreadable": 1}
    (problem,) = info.problems
    assert problem.startswith(f"{path}: the mcap package cannot read the summary (")
    # the same statistics in a file that was never finished: no summary to ask about
    path.write_bytes(body)
    assert log_info(path).problem_counts == {"unfinished": 1}
