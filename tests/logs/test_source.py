"""LogSource: what a log without inputs says, the refusal report, bounded decode reports."""

from __future__ import annotations

from pathlib import Path

import pytest

from navkf.core import wire
from navkf.core.samples import AccelSample
from navkf.errors import DecodeError, LogError
from navkf.logs.source import LogSource
from tests.logs._mcap import FINISH, HEADER, MAGIC, channel, chunk, message


def _file(path: Path, body: bytes) -> Path:
    path.write_bytes(MAGIC + HEADER + body + FINISH)
    return path


def test_a_log_without_inputs_says_what_it_has_and_what_is_wrong(tmp_path: Path) -> None:
    empty = _file(tmp_path / "empty.mcap", b"")
    with LogSource(empty) as log, pytest.raises(LogError) as info:
        log.require_inputs()
    assert str(info.value) == (
        f"{empty}: no estimator inputs (/navkf/accel or /navkf/position) in the log "
        "(found: no channels)"
    )
    # two other topics, and a message on a channel that does not exist
    body = channel(1, "/foo") + channel(2, "/bar") + message(3, 10, b"{}")
    other = _file(tmp_path / "other.mcap", body)
    with LogSource(other) as log:
        list(log.records(["/foo"]))
        with pytest.raises(LogError) as info:
            log.require_inputs()
    assert str(info.value) == (
        f"{other}: no estimator inputs (/navkf/accel or /navkf/position) in the log "
        "(found: /bar, /foo; problems: missing_channel 1)"
    )


def test_the_refusal_report_names_the_file_problems(tmp_path: Path) -> None:
    good = wire.encode(AccelSample(1_000_000_000, 0.5))
    body = channel(1, "/navkf/accel") + message(1, 1, good) + message(1, 2, b"not json")
    body += message(7, 3, b"{}") + message(8, 4, b"{}")
    path = _file(tmp_path / "r.mcap", body)
    with LogSource(path) as log:
        assert len(list(log.samples())) == 1
        report = log.refusal_report({"/navkf/accel": 1})
    assert report.startswith("1 of 2 /navkf/accel messages refused: ")
    assert report.endswith("; no /navkf/position channel; file problems: missing_channel 2")


def test_decode_reports_are_kept_for_the_first_twenty_and_all_counted(tmp_path: Path) -> None:
    path = _file(tmp_path / "d.mcap", channel(1, "/navkf/accel"))
    with LogSource(path) as log:
        for k in range(25):
            log.decode_failed("/navkf/accel", k, DecodeError("/navkf/accel: bad", reason="x"))
        assert log.decode_errors == [
            f"/navkf/accel at log time {k} ns: /navkf/accel: bad" for k in range(20)
        ]
        assert log.counters["decode_error"] == 25 and log.counters["decode_error.x"] == 25
        assert log.problems() == log.decode_errors
        refusal = log.refused["/navkf/accel"]["x"]
        assert (refusal.count, refusal.first_log_time_ns, refusal.first_why) == (25, 0, "bad")


def test_the_time_range_is_that_of_the_chunks(tmp_path: Path) -> None:
    records = message(1, 150, b"a") + message(1, 170, b"b")
    chunks = chunk(records, 150, 170) + chunk(message(1, 90, b"c"), 90, 120)
    with LogSource(_file(tmp_path / "t.mcap", channel(1, "/a") + chunks)) as log:
        assert log.time_range_ns() == (90, 170)
    with LogSource(_file(tmp_path / "loose.mcap", channel(1, "/a") + records)) as log:
        assert log.time_range_ns() is None


def test_the_report_of_a_channel_with_nothing_on_it_and_of_several_problems(
    tmp_path: Path,
) -> None:
    # a position channel with no message; a message on a missing channel, and a chunk that
    # does not decompress: two kinds of file problem, each named
    bad = chunk(message(1, 5, b"x"), 5, 5, compression="zstd", stored=b"\0" * 16)
    body = channel(2, "/navkf/position") + message(7, 3, b"{}") + bad
    path = _file(tmp_path / "n.mcap", body)
    with LogSource(path) as log:
        assert list(log.samples()) == []
        assert log.refusal_report({}) == (
            "no /navkf/accel channel; no /navkf/position messages; file problems: "
            "corrupt_chunk 1, missing_channel 1"
        )
    body = channel(2, "/other") + message(7, 3, b"{}") + bad
    path = _file(tmp_path / "m.mcap", body)
    with LogSource(path) as log:
        list(log.records(["/other"]))
        with pytest.raises(LogError, match=r"problems: corrupt_chunk 1, missing_channel 1\)$"):
            log.require_inputs()


def test_the_report_counts_a_topic_read_whole(tmp_path: Path) -> None:
    good = wire.encode(AccelSample(1_000_000_000, 0.5))
    body = channel(1, "/navkf/accel") + channel(2, "/navkf/position")
    body += message(1, 1, good) + message(2, 2_500_000_000, b"not json")
    with LogSource(_file(tmp_path / "w.mcap", body)) as log:
        assert len(list(log.samples())) == 1
        report = log.refusal_report({"/navkf/accel": 1})
    head = "1 /navkf/accel messages read; 1 of 1 /navkf/position messages refused: "
    assert report.startswith(head) and report.endswith(" (first at log time 2.500 s)")
