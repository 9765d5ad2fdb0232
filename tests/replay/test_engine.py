"""navkf.replay.engine on real MCAP logs written by the simulator and by LogWriter."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

import navkf
from navkf.core import wire
from navkf.core.pipeline import Pipeline, PipelineConfig
from navkf.core.samples import AccelSample, Estimate, PositionFix, Status, Truth
from navkf.errors import LogError
from navkf.logs import LogReader, LogWriter
from navkf.replay import (
    Replayer,
    ReplayError,
    default_out_path,
    replay_log,
    replay_samples,
    resolve_filter,
)
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples
from tests.replay.conftest import SimLog

INPUTS = ["/navkf/accel", "/navkf/position"]


def raw(path: Path, topics: list[str]) -> list[tuple[str, int, bytes]]:
    with LogReader(path) as reader:
        return list(reader.iter_raw(topics))


def samples(path: Path, topic: str) -> list[object]:
    with LogReader(path) as reader:
        return [s for _, s in reader.iter_samples([topic])]


def encoded(items: list[object]) -> list[bytes]:
    """Wire bytes: exact float comparison where NaN (position before the first aid) is null."""
    return [wire.encode(s) for s in items]  # type: ignore[arg-type]


def test_replay_writes_inputs_truth_estimates_and_statuses(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(20.0)
    out = tmp_path / "out.mcap"
    summary = replay_log(source, out)

    assert summary.inputs == {"/navkf/accel": 2001, "/navkf/position": 21}
    assert summary.truth == 2001
    assert summary.log_span_s == pytest.approx(20.0)
    # the inputs and truth are copied byte for byte, in the same order and with the same log times
    assert raw(out, [*INPUTS, "/navkf/truth"]) == raw(source, [*INPUTS, "/navkf/truth"])
    estimates = samples(out, "/navkf/estimate")
    assert len(estimates) == summary.estimates == 2001  # one per accelerometer sample
    assert [e.seq for e in estimates] == list(range(1, 2002))  # type: ignore[attr-defined]
    statuses = samples(out, "/navkf/status")
    assert len(statuses) == summary.statuses
    stamps = [s.stamp_ns for s in statuses]  # type: ignore[attr-defined]
    # one per second of sensor time (0 .. 20 s), then the closing one after the last aid at 20 s
    assert stamps == [k * 1_000_000_000 for k in range(21)] + [20_000_000_000]
    final = statuses[-1]
    assert isinstance(final, Status)
    assert final.counters["aid_in"] == 21  # the closing status counts the very last aid


def test_estimates_equal_pipeline_fed_directly(sim_log: SimLog, tmp_path: Path) -> None:
    """Oracle: the simulator's own sample stream fed straight into a Pipeline."""
    config = SimConfig(seed=7)
    source = sim_log(15.0, seed=7)
    out = tmp_path / "out.mcap"
    replay_log(source, out)

    pipeline = Pipeline(PipelineConfig())
    expected = []
    for sample in block_samples(simulate(15.0, config)):
        if isinstance(sample, AccelSample | PositionFix):
            estimate = pipeline.feed(sample)
            if estimate is not None:
                expected.append(estimate)
    assert len(expected) == 1501
    assert encoded(samples(out, "/navkf/estimate")) == encoded(expected)


def test_two_replays_give_identical_estimate_bytes(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(30.0, seed=3)
    first, second = tmp_path / "a.mcap", tmp_path / "b.mcap"
    replay_log(source, first)
    replay_log(source, second)
    a = raw(first, ["/navkf/estimate", "/navkf/status"])
    b = raw(second, ["/navkf/estimate", "/navkf/status"])
    assert len(a) > 3000
    assert a == b


def test_output_replays_to_the_same_estimates(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(10.0, seed=5)
    out1, out2 = tmp_path / "one.mcap", tmp_path / "two.mcap"
    first = replay_log(source, out1, setup=resolve_filter(approach="open_loop"))
    second = replay_log(out1, out2)  # config and approach come from out1's metadata
    assert first.approach == second.approach == "open_loop"
    assert "navkf.replay" in second.config_origin
    assert raw(out1, ["/navkf/estimate"]) == raw(out2, ["/navkf/estimate"])
    assert {e.approach for e in samples(out2, "/navkf/estimate")} == {"open_loop"}  # type: ignore[attr-defined]


def test_processing_order_is_log_time_not_stamp(tmp_path: Path) -> None:
    """A live log: aids logged 0.25 s after their stamp. Replay must keep that order."""
    block = simulate(12.0, SimConfig(seed=11))
    delayed: list[tuple[int, AccelSample | PositionFix]] = []
    for sample in block_samples(block):
        if isinstance(sample, AccelSample):
            delayed.append((sample.stamp_ns + 1_000, sample))
        elif isinstance(sample, PositionFix):
            delayed.append((sample.stamp_ns + 250_000_000, sample))
    delayed.sort(key=lambda item: item[0])  # the order a live service would have logged them
    source = tmp_path / "live.mcap"
    with LogWriter(source) as writer:
        for log_time, sample in delayed:
            writer.write(sample, log_time)

    out = tmp_path / "out.mcap"
    replay_log(source, out)
    pipeline = Pipeline()
    expected = [e for _, s in delayed if (e := pipeline.feed(s)) is not None]
    got = encoded(samples(out, "/navkf/estimate"))
    assert got == encoded(expected)

    by_stamp = Pipeline()
    in_stamp_order = sorted(
        (s for _, s in delayed), key=lambda s: (s.stamp_ns, type(s) is PositionFix)
    )
    other = [e for s in in_stamp_order if (e := by_stamp.feed(s)) is not None]
    assert encoded(other) != got  # the order matters, so the test above can fail


def test_replay_samples_matches_replay_log(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(8.0, seed=2)
    out = tmp_path / "out.mcap"
    replay_log(source, out)
    with LogReader(source) as reader:
        records = list(reader.iter_samples(wire.TOPICS))
    stream = list(replay_samples(records))
    assert encoded([s for _, s in stream if isinstance(s, Estimate)]) == encoded(
        samples(out, "/navkf/estimate")
    )
    assert encoded([s for _, s in stream if isinstance(s, Status)]) == encoded(
        samples(out, "/navkf/status")
    )
    assert sum(isinstance(s, Truth) for _, s in stream) == 801  # passed through


def test_replayer_status_once_per_sensor_second() -> None:
    replayer = Replayer()
    emitted = []
    for k in range(0, 350):  # 3.49 s at 100 Hz, starting at 0.5 s
        stamp = 500_000_000 + k * 10_000_000
        _, status = replayer.feed(AccelSample(stamp, 0.0, "t"))
        if status is not None:
            emitted.append(status.stamp_ns)
    closing = replayer.finish()
    assert emitted == [500_000_000, 1_000_000_000, 2_000_000_000, 3_000_000_000]
    assert closing is not None and closing.stamp_ns == 3_990_000_000
    assert replayer.finish() is None  # nothing fed since


def test_replayer_status_schedule_survives_late_aids_and_restarts() -> None:
    replayer = Replayer()
    stamps: list[int] = []

    def feed(sample: AccelSample | PositionFix) -> None:
        _, status = replayer.feed(sample)
        if status is not None:
            stamps.append(status.stamp_ns)

    for k in range(250):  # 0 .. 2.49 s
        feed(AccelSample(k * 10_000_000, 0.0, "t"))
        if k == 210:  # an aid stamped 1.8 s arrives after the 2 s status: no extra status
            feed(PositionFix(1_800_000_000, 0.0, 2.5, "t"))
    assert stamps == [0, 1_000_000_000, 2_000_000_000]
    for k in range(150):  # sensor time restarts at 0.005 s
        feed(AccelSample(5_000_000 + k * 10_000_000, 0.0, "t"))
    assert stamps[3:] == [5_000_000, 1_005_000_000]


def test_decode_errors_are_counted_and_skipped(tmp_path: Path) -> None:
    source = tmp_path / "bad.mcap"
    with LogWriter(source) as writer:
        for k in range(200):
            stamp = k * 10_000_000
            if k == 50:
                writer.write_raw("/navkf/accel", b"{not json", stamp, stamp)
            elif k == 60:
                writer.write_raw("/navkf/accel", b'{"schema_version": 1}', stamp, stamp)
            else:
                writer.write(AccelSample(stamp, 0.01, "t"))
    out = tmp_path / "out.mcap"
    summary = replay_log(source, out)
    assert summary.inputs == {"/navkf/accel": 198}
    assert summary.problem_counts == {
        "decode_error": 2,
        "decode_error.not_json": 1,
        "decode_error.bad_stamp": 1,  # the schema_version is right, the stamp is missing
    }
    assert any("log time 500000000" in p for p in summary.problems)
    assert len(samples(out, "/navkf/estimate")) == summary.estimates > 0


def test_log_without_inputs_is_an_error_and_writes_nothing(tmp_path: Path) -> None:
    source = tmp_path / "truth_only.mcap"
    with LogWriter(source) as writer:
        writer.write(Truth(0, 0.0, 0.0, 0.0, 0.0))
    out = tmp_path / "out.mcap"
    with pytest.raises(LogError, match="no estimator inputs"):
        replay_log(source, out)
    assert not out.exists()


def test_input_channels_without_messages_is_an_error(tmp_path: Path) -> None:
    source = tmp_path / "empty.mcap"
    with LogWriter(source) as writer:
        writer.write_raw("/navkf/accel", b"{}", 0, 0)  # a channel, but nothing decodes
    out = tmp_path / "out.mcap"
    with pytest.raises(ReplayError, match="no readable inputs"):
        replay_log(source, out)
    assert not out.exists()


def test_missing_file_and_not_mcap(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="cannot open"):
        replay_log(tmp_path / "nope.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("hello, not an mcap file\n")
    with pytest.raises(LogError, match="not an MCAP"):
        replay_log(text)


def test_refuses_to_overwrite_its_source(sim_log: SimLog) -> None:
    source = sim_log(2.0)
    with pytest.raises(ReplayError, match="overwrite"):
        replay_log(source, source)
    assert raw(source, INPUTS)  # still intact


def test_default_out_path() -> None:
    assert default_out_path("/x/run.mcap") == Path("/x/run.replay.mcap")
    assert default_out_path("/x/run") == Path("/x/run.replay.mcap")
    assert default_out_path("/x/run.tlog") == Path("/x/run.tlog.replay.mcap")  # foreign: whole name
    assert default_out_path("a.mcap", "open_loop") == Path("a.replay-open_loop.mcap")


def test_setup_records_filter_in_output_metadata(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(3.0)
    setup = resolve_filter(approach="filtered")
    out = tmp_path / "o.mcap"
    replay_log(source, out, setup=setup)
    with LogReader(out) as reader:
        meta = reader.metadata
    assert meta["navkf.replay"]["approach"] == "filtered"
    assert 'approach = "filtered"' in meta["navkf.replay"]["filter_toml"]
    assert "navkf.scenario" in meta  # the simulator's scenario is carried over
    again = resolve_filter(metadata=meta)
    assert again.pipeline == setup.pipeline


def test_unfinished_log_replays_and_reports_it(tmp_path: Path) -> None:
    """A writer killed mid-run leaves no summary: what was flushed replays; the problem is told."""
    whole = tmp_path / "running.mcap"
    writer = LogWriter(whole)
    for sample in block_samples(simulate(5.0, SimConfig(seed=1))):
        writer.write(sample)
    writer.flush()  # chunks on disk, as the crash-safe writer does every second
    crashed = tmp_path / "crashed.mcap"
    crashed.write_bytes(whole.read_bytes())  # the file as a SIGKILL would leave it
    writer.close()

    summary = replay_log(crashed, tmp_path / "out.mcap")
    assert summary.inputs == {"/navkf/accel": 501, "/navkf/position": 6}
    assert summary.problem_counts.get("unfinished") == 1
    assert any("never finished" in p for p in summary.problems)


def test_the_summary_and_the_replay_metadata_say_exactly_what_ran(
    sim_log: SimLog, tmp_path: Path
) -> None:
    source = sim_log(3.0)
    out = tmp_path / "o.mcap"
    setup = resolve_filter()
    summary = replay_log(source, out, setup=setup, label="flight.bin")
    assert (summary.source, summary.out, summary.speed) == (Path("flight.bin"), out, None)
    assert 0.0 < summary.wall_s < 600.0  # seconds of this run, not a clock reading
    assert summary.paced_s == 0.0 and summary.max_late_s == 0.0  # never paced at max speed
    speedup = 3.0 / summary.wall_s
    assert summary.describe().split("\n") == [
        f"replayed flight.bin: 3.000 s of log (301 accel, 4 position) in {summary.wall_s:.3f} s "
        f"(max speed; {speedup:.1f}x real time)",
        f"  approach closed_loop, filter config from {setup.origin}",
        f"  301 estimates, {summary.statuses} statuses, 301 truth copied",
        f"  wrote {out}",
        "  final status: ok",
    ]
    with LogReader(out) as reader:
        meta = reader.metadata["navkf.replay"]
    assert meta == {
        "source": "flight.bin",
        "approach": "closed_loop",
        "filter_origin": setup.origin,
        "filter_toml": setup.toml(),
        "speed": "max",
        "navkf_version": navkf.__version__,
    }
    # without a label the summary names the log itself; without truth copying none is said
    plain = replay_log(source, tmp_path / "p.mcap", copy_truth=False)
    assert plain.source == source and plain.truth == 0
    assert plain.describe().split("\n")[2] == f"  301 estimates, {plain.statuses} statuses"
    assert not samples(tmp_path / "p.mcap", "/navkf/truth")


def test_a_paced_replay_says_its_speed_and_closes_a_chunk_every_second(
    sim_log: SimLog, tmp_path: Path
) -> None:
    # 3.5 s of log at 1x takes at least 3.5 s of wall time: the writer closes a chunk each
    # second of it (crash safety of a paced replay), where a max-speed one closes by size
    source = sim_log(3.5)
    out = tmp_path / "paced.mcap"
    summary = replay_log(source, out, speed=1.0)
    assert summary.speed == 1.0 and 3.0 < summary.paced_s <= summary.wall_s < 600.0
    assert 0.0 <= summary.max_late_s < summary.wall_s
    assert "(speed 1x; " in summary.describe().split("\n")[0]
    with LogReader(out) as reader:
        assert reader.metadata["navkf.replay"]["speed"] == "1.0"
        assert 3 <= len(reader.chunks) <= 6
    fast = tmp_path / "fast.mcap"
    replay_log(source, fast)
    with LogReader(fast) as reader:
        assert len(reader.chunks) == 1


def test_the_default_output_beside_the_log_and_an_existing_output_replaced(
    sim_log: SimLog, tmp_path: Path
) -> None:
    source = sim_log(2.0)
    summary = replay_log(source)
    assert summary.out == tmp_path / "sim.replay.mcap" and summary.out.is_file()
    other = tmp_path / "old.mcap"
    other.write_bytes(b"an older output")
    replay_log(source, other)
    assert len(samples(other, "/navkf/estimate")) == 201


def test_an_output_that_cannot_be_created_is_a_log_error(sim_log: SimLog, tmp_path: Path) -> None:
    source = sim_log(1.0)
    with pytest.raises(LogError):
        replay_log(source, tmp_path / "no" / "such" / "dir" / "o.mcap")


def test_progress_is_asked_for_the_log_span_and_told_the_time_reached(
    sim_log: SimLog, tmp_path: Path
) -> None:
    source = sim_log(3.0)
    spans: list[tuple[int, int]] = []
    reached: list[int] = []

    def progress(start_ns: int, end_ns: int) -> Callable[[int], None]:
        spans.append((start_ns, end_ns))
        return reached.append

    replay_log(source, tmp_path / "o.mcap", progress=progress)
    assert spans == [(0, 3_000_000_000)]
    assert reached and reached == sorted(reached) and reached[-1] <= 3_000_000_000


def test_replay_samples_runs_the_config_it_is_given(sim_log: SimLog) -> None:
    source = sim_log(2.0)
    with LogReader(source) as reader:
        records = list(reader.iter_samples(["/navkf/accel", "/navkf/position"]))
    out = list(replay_samples(records, PipelineConfig(approach="open_loop")))
    approaches = {s.approach for _, s in out if isinstance(s, Estimate)}
    assert approaches == {"open_loop"}
