"""navkf.replay.many: one job per log for ``navkf replay A B ... -o DIR``, run in process.

:func:`replay_to` returns what ``navkf replay`` would print (or its one error line) and
never raises a NavkfError; :func:`out_paths` names each output and refuses collisions.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from navkf.errors import ConfigError
from navkf.logs import LogReader, LogWriter
from navkf.replay import ReplayError, many
from navkf.replay.many import ReplayJob, out_paths, replay_to
from tests.replay.conftest import SimLog


def lines_of(job: ReplayJob) -> list[str]:
    return job.text.split("\n")


def topics_of(path: Path) -> dict[str, int]:
    with LogReader(path) as reader:
        return {t: sum(1 for _ in reader.iter_raw([t])) for t in reader.topics}


# -- out_paths ------------------------------------------------------------------------------------
def test_out_paths_name_each_output_in_the_folder_in_order(tmp_path: Path) -> None:
    sources = [tmp_path / "a" / "run.mcap", tmp_path / "b" / "flight.tlog", tmp_path / "hop.ulg"]
    out = tmp_path / "out"
    assert out_paths(sources, out) == [
        out / "run.replay.mcap",
        out / "flight.tlog.replay.mcap",
        out / "hop.ulg.replay.mcap",
    ]
    assert out_paths([], out) == []


def test_two_sources_that_would_write_one_file_are_a_config_error(tmp_path: Path) -> None:
    first, other, second = tmp_path / "a/run.mcap", tmp_path / "c/x.mcap", tmp_path / "b/run.mcap"
    out = tmp_path / "out"
    with pytest.raises(ConfigError) as caught:
        out_paths([first, other, second], out)
    # the first source that took the name, then the one that collides with it
    assert caught.value.problems == [
        f"{first} and {second} would both write {out / 'run.replay.mcap'}: rename one"
    ]


# -- replay_to: what it prints -------------------------------------------------------------------
def test_a_replay_job_returns_the_lines_navkf_replay_prints(
    sim_log: SimLog, tmp_path: Path
) -> None:
    src = sim_log(10.0)
    target = tmp_path / "out.mcap"
    job = replay_to(str(src), str(target), None, None, False, True)
    assert (job.source, job.target, job.ok) == (str(src), str(target), True)
    lines = lines_of(job)
    assert len(lines) == 5
    assert lines[0].startswith(f"replayed {src}: 10.000 s of log (1001 accel, 11 position) in ")
    assert lines[1] == "  approach closed_loop, filter config from defaults"
    assert lines[2] == "  1001 estimates, 12 statuses, 1001 truth copied"
    assert lines[3] == f"  wrote {target}"
    assert lines[4] == "  final status: ok"
    counts = topics_of(target)
    assert counts["/navkf/estimate"] == 1001 and counts["/navkf/truth"] == 1001
    assert "/navkf/smoothed" not in counts


def test_without_truth_none_is_copied(sim_log: SimLog, tmp_path: Path) -> None:
    src = sim_log(5.0)
    target = tmp_path / "out.mcap"
    job = replay_to(str(src), str(target), None, None, False, False)
    assert job.ok, job.text
    assert lines_of(job)[2] == "  501 estimates, 7 statuses"
    assert "/navkf/truth" not in topics_of(target)


def test_the_approach_and_the_config_reach_the_filter(sim_log: SimLog, tmp_path: Path) -> None:
    src = sim_log(5.0)
    config = tmp_path / "filter.toml"
    config.write_text("[filter]\nfilter_rate_hz = 50\n")
    target = tmp_path / "open.mcap"
    job = replay_to(str(src), str(target), str(config), "open_loop", False, True)
    assert job.ok, job.text
    lines = lines_of(job)
    assert lines[1].startswith(f"  approach open_loop, filter config from --config {config}")
    assert lines[2].startswith("  251 estimates, ")  # 50 Hz over 5 s, not the default 100 Hz
    with LogReader(target) as reader:
        assert reader.metadata["navkf.replay"]["approach"] == "open_loop"


def test_smooth_adds_the_smoothed_estimates(sim_log: SimLog, tmp_path: Path) -> None:
    src = sim_log(5.0)
    target = tmp_path / "out.mcap"
    job = replay_to(str(src), str(target), None, None, True, False)
    assert job.ok, job.text
    lines = lines_of(job)
    assert len(lines) == 6 and lines[4] == "  final status: ok"
    assert lines[5].startswith("  smoothed 501 estimates (fixed-interval RTS, 1 segment) to ")
    assert topics_of(target)["/navkf/smoothed"] == 501


def test_smooth_of_another_approach_is_one_error_line_and_no_output(
    sim_log: SimLog, tmp_path: Path
) -> None:
    src = sim_log(2.0)
    target = tmp_path / "out.mcap"
    job = replay_to(str(src), str(target), None, "open_loop", True, True)
    assert job == ReplayJob(
        str(src),
        str(target),
        False,
        f"{src}: error: --smooth smooths the closed-loop filter; the approach is open_loop",
    )
    assert not target.exists()


def test_a_smoother_that_fails_leaves_no_output_and_is_one_error_line(
    sim_log: SimLog, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = sim_log(2.0)
    target = tmp_path / "out.mcap"
    seen: list[bool] = []

    def failing(path: str, setup: object) -> None:
        seen.append(Path(path).is_file())  # the replay wrote it
        Path(path).unlink()  # gone already: removing it again must not fail
        raise ReplayError("the smoother gave up")

    monkeypatch.setattr(many, "smooth_log", failing)
    job = replay_to(str(src), str(target), None, None, True, True)
    assert seen == [True]
    assert (job.ok, job.text) == (False, f"{src}: error: the smoother gave up")
    assert not target.exists()

    def interrupted(path: str, setup: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(many, "smooth_log", interrupted)
    with pytest.raises(KeyboardInterrupt):
        replay_to(str(src), str(target), None, None, True, True)
    assert not target.exists()  # not left half-done either


def test_problems_in_the_log_are_one_warning_line_at_the_end(tmp_path: Path) -> None:
    src = tmp_path / "damaged.mcap"
    with LogWriter(src) as writer:
        for k in range(300):
            stamp = k * 10_000_000
            data = (
                b'{"oops": true}'
                if k % 100 == 7
                else b'{"schema_version":1,"stamp":{"sec":%d,"nsec":%d},"accel_mps2":0.1,'
                b'"source":"t"}' % divmod(stamp, 1_000_000_000)
            )
            writer.write_raw("/navkf/accel", data, stamp)
    job = replay_to(str(src), str(tmp_path / "out.mcap"), None, None, False, True)
    assert job.ok, job.text
    lines = lines_of(job)
    assert lines[0].startswith(f"replayed {src}: 2.990 s of log (297 accel) in ")
    assert lines[-2].startswith("  final status: ")  # the warning comes after the summary
    warning = lines[-1]
    assert warning.startswith("  warning: problems in the log: decode_error 3, decode_error.")
    assert warning.endswith(" 3") and warning.count(", ") == 1


def test_a_bad_config_is_one_config_error_line_with_every_problem(
    sim_log: SimLog, tmp_path: Path
) -> None:
    src = sim_log(2.0)
    config = tmp_path / "bad.toml"
    config.write_text("[filter]\nbogus = 1\nfilter_rate_hz = -3\n")
    target = tmp_path / "out.mcap"
    job = replay_to(str(src), str(target), str(config), None, False, True)
    assert (job.source, job.target, job.ok) == (str(src), str(target), False)
    assert job.text.startswith(f"{src}: config error: --config {config}: filter.bogus: unknown")
    assert "\n" not in job.text
    # the problems joined by "; " on the one line
    assert job.text.endswith(
        f"; --config {config}: filter.filter_rate_hz: must be >= 1 and <= 10000 Hz, got -3"
    )
    assert not target.exists()


def test_a_missing_log_is_one_error_line(tmp_path: Path) -> None:
    src = tmp_path / "missing.mcap"
    job = replay_to(str(src), str(tmp_path / "out.mcap"), None, None, False, True)
    assert job == ReplayJob(
        str(src),
        str(tmp_path / "out.mcap"),
        False,
        f"{src}: error: {src}: cannot open log (No such file or directory)",
    )


def test_a_log_without_inputs_is_one_error_line(tmp_path: Path) -> None:
    src = tmp_path / "empty.mcap"
    with LogWriter(src) as writer:
        writer.add_topic("/other", "other", b"")
        writer.write_raw("/other", b"{}", 5)
    job = replay_to(str(src), str(tmp_path / "out.mcap"), None, None, False, True)
    assert not job.ok and job.text.startswith(f"{src}: error: {src}: no estimator inputs")


# -- a foreign log: converted to a temporary MCAP, then replayed -----------------------------------
def test_a_ulog_is_converted_then_replayed_under_its_own_name(
    shared_data: Path, tmp_path: Path
) -> None:
    ulg = shared_data / "pyulog_sample_log_small.ulg"
    target = tmp_path / "small.replay.mcap"
    job = replay_to(str(ulg), str(target), None, None, False, True)
    assert job.ok, job.text
    lines = lines_of(job)
    # the conversion first, its temporary file not named
    assert lines[0].startswith(f"converted {ulg}: 6.496 s of log, 1298 accel, 152 position")
    assert " -> " not in lines[0] and "navkf-import" not in job.text
    assert "  read by UlogImporter, mapping from defaults" in lines
    replayed = [n for n, line in enumerate(lines) if line.startswith("replayed ")]
    assert len(replayed) == 1 and replayed[0] > 1
    assert lines[replayed[0]].startswith(f"replayed {ulg}: 6.496 s of log (1298 accel, ")
    with LogReader(target) as reader:
        assert reader.metadata["navkf.replay"]["source"] == str(ulg)
        assert 600 < sum(1 for _ in reader.iter_raw(["/navkf/estimate"])) < 700


def test_a_replay_output_replays_with_the_filter_it_records(
    sim_log: SimLog, tmp_path: Path
) -> None:
    src = sim_log(5.0)
    config = tmp_path / "filter.toml"
    config.write_text("[filter]\nfilter_rate_hz = 50\n")
    first = tmp_path / "first.mcap"
    assert replay_to(str(src), str(first), str(config), None, False, True).ok
    again = replay_to(str(first), str(tmp_path / "again.mcap"), None, None, False, True)
    assert again.ok, again.text
    lines = lines_of(again)
    assert lines[1] == "  approach closed_loop, filter config from log metadata navkf.replay"
    assert lines[2].startswith("  251 estimates, ")  # the recorded 50 Hz, not the default


def test_the_config_maps_a_foreign_log(shared_data: Path, tmp_path: Path) -> None:
    ulg = shared_data / "pyulog_sample_log_small.ulg"
    config = tmp_path / "map.toml"
    config.write_text('[sources.fc]\ndriver = "ulog"\naxis = "down"\n')
    job = replay_to(str(ulg), str(tmp_path / "out.mcap"), str(config), None, False, True)
    assert job.ok, job.text
    lines = lines_of(job)
    assert f"  read by UlogImporter, mapping from --config {config}" in lines
    assert any(line.startswith("  mapped: ") and line.endswith("; axis down") for line in lines)
    assert f"  approach closed_loop, filter config from --config {config}" in lines
