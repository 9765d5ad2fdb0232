"""navkf.replay.verify: identical logs pass, a tampered estimate is found at its seq."""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from navkf.core import wire
from navkf.core.samples import Estimate
from navkf.errors import LogError
from navkf.logs import LogReader, LogWriter, recover
from navkf.replay import ReplayError, first_mismatch, replay_log, verify_log
from navkf.replay.verify import same_value
from tests.replay.conftest import SimLog


def tamper(source: Path, target: Path, seq: int, field: str, delta: float) -> float:
    """Copy ``source`` with one estimate field changed; returns the original value."""
    original = math.nan
    with LogReader(source) as reader, LogWriter(target, metadata=reader.metadata) as writer:
        for topic, log_time, data in reader.iter_raw():
            if topic == "/navkf/estimate":
                estimate = wire.decode(topic, data)
                assert isinstance(estimate, Estimate)
                if estimate.seq == seq:
                    original = getattr(estimate, field)
                    changed = estimate._replace(**{field: original + delta})
                    data = wire.encode(changed)
            writer.write_raw(topic, data, log_time)
    assert not math.isnan(original)
    return original


def test_same_value_is_bitwise_for_floats() -> None:
    assert same_value(math.nan, math.nan)
    assert not same_value(0.0, -0.0)
    assert not same_value(1.0, 1.0 + 2**-52)
    assert same_value(3, 3) and not same_value(3, 3.0)
    assert same_value("ok", "ok") and not same_value("ok", "degraded")


def test_first_mismatch_reports_count_differences() -> None:
    base = Estimate(1, 1, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, "ok")
    more = [base, base._replace(seq=2, stamp_ns=2)]
    mismatch = first_mismatch(more, [base])
    assert mismatch is not None
    assert (mismatch.field, mismatch.index, mismatch.seq) == ("count", 1, 2)
    assert (mismatch.expected, mismatch.got) == (2, 1)
    assert first_mismatch([base], more) is not None
    assert first_mismatch(more, list(more)) is None


def test_verify_reproduced_log_is_identical(sim_log: SimLog, tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    replay_log(sim_log(15.0, seed=4), out)
    result = verify_log(out)
    assert result.identical, result.describe()
    assert result.recorded == result.replayed == 1501
    assert "identical" in result.describe()


@pytest.mark.parametrize(
    ("seq", "field"), [(1, "velocity_mps"), (777, "position_m"), (1501, "accel_bias_std_mps2")]
)
def test_tampered_estimate_is_found_at_its_seq(
    sim_log: SimLog, tmp_path: Path, seq: int, field: str
) -> None:
    out = tmp_path / "out.mcap"
    replay_log(sim_log(15.0, seed=4), out)
    bad = tmp_path / "tampered.mcap"
    original = tamper(out, bad, seq, field, 1e-9)

    result = verify_log(bad)
    mismatch = result.mismatch
    assert mismatch is not None
    assert (mismatch.seq, mismatch.field, mismatch.index) == (seq, field, seq - 1)
    assert mismatch.got == original  # the replay reproduces what was there before tampering
    assert mismatch.expected == original + 1e-9
    assert mismatch.stamp_ns == (seq - 1) * 10_000_000
    assert f"seq {seq}" in result.describe() and field in result.describe()


def test_verify_uses_the_recorded_approach(sim_log: SimLog, tmp_path: Path) -> None:
    from navkf.replay import resolve_filter

    out = tmp_path / "direct.mcap"
    replay_log(sim_log(5.0), out, setup=resolve_filter(approach="direct"))
    assert verify_log(out).approach == "direct"
    forced = verify_log(out, approach="closed_loop")  # a different estimator cannot match
    assert forced.mismatch is not None and forced.mismatch.index == 0


def test_verify_needs_estimates(sim_log: SimLog) -> None:
    with pytest.raises(ReplayError, match="no /navkf/estimate in the log: nothing to verify"):
        verify_log(sim_log(2.0))


def _copy_topics(source: Path, target: Path, topics: set[str], *, metadata: bool) -> Path:
    with LogReader(source) as reader:
        meta = reader.metadata if metadata else None
        with LogWriter(target, metadata=meta) as writer:
            for topic, log_time, data in reader.iter_raw(topics):
                writer.write_raw(topic, data, log_time)
    return target


def test_verify_needs_inputs(sim_log: SimLog, tmp_path: Path) -> None:
    """Estimates alone cannot be verified: a clear error, not a count mismatch."""
    out = tmp_path / "out.mcap"
    replay_log(sim_log(2.0), out)
    only = _copy_topics(out, tmp_path / "only.mcap", {"/navkf/estimate"}, metadata=True)
    with pytest.raises(LogError, match="no estimator inputs"):
        verify_log(only)


def test_verify_without_filter_metadata_uses_the_defaults(sim_log: SimLog, tmp_path: Path) -> None:
    """The recorded approach is the default one: the origin is the defaults, unqualified."""
    out = tmp_path / "out.mcap"
    replay_log(sim_log(2.0), out)
    bare = _copy_topics(
        out,
        tmp_path / "bare.mcap",
        {"/navkf/accel", "/navkf/position", "/navkf/estimate"},
        metadata=False,
    )
    result = verify_log(bare)
    assert result.identical and result.approach == "closed_loop"
    assert result.config_origin == "defaults"


def _copy_messages(source: Path, target: Path, keep: Callable[[int, str], bool]) -> Path:
    """Copy ``source``'s messages for which ``keep(index, topic)`` holds; then snapshot the
    file while the writer is still open (what a SIGKILL leaves: unfinished), and finish
    the writer's own file at ``target``. Returns the snapshot's path."""
    snapshot = target.with_name(target.stem + "-killed.mcap")
    with LogReader(source) as reader, LogWriter(target, metadata=reader.metadata) as writer:
        for index, (topic, log_time, data) in enumerate(reader.iter_raw()):
            if keep(index, topic):
                writer.write_raw(topic, data, log_time)
        writer.flush()
        shutil.copyfile(target, snapshot)
    return snapshot


def _cut_after_an_input(source: Path) -> tuple[int, int]:
    """Index of an input (accel) message followed by its estimate, and the estimates before."""
    with LogReader(source) as reader:
        topics = [topic for topic, _, _ in reader.iter_raw()]
    index = next(
        i
        for i in range(len(topics) * 2 // 3, len(topics) - 1)
        if topics[i] == "/navkf/accel" and topics[i + 1] == "/navkf/estimate"
    )
    return index, topics[:index].count("/navkf/estimate")


def test_killed_log_whose_last_input_has_no_estimate_is_identical(
    sim_log: SimLog, tmp_path: Path
) -> None:
    out = tmp_path / "out.mcap"
    replay_log(sim_log(6.0, seed=4), out)
    cut, estimates_before = _cut_after_an_input(out)
    killed = _copy_messages(out, tmp_path / "cut.mcap", lambda i, _: i <= cut)
    with LogReader(killed) as reader:
        assert not reader.finished
    result = verify_log(killed)
    assert result.identical, result.describe()
    assert result.cut and result.unrecorded == 1
    assert result.recorded == estimates_before and result.replayed == estimates_before + 1
    text = result.describe()
    assert f"all {estimates_before} recorded estimates reproduced" in text
    assert "1 estimate replayed from inputs logged after the last recorded one" in text
    # `navkf log recover` of that file: finished now, but it says it was cut
    recovered = tmp_path / "recovered.mcap"
    recover(killed, recovered)
    again = verify_log(recovered)
    assert again.identical and again.cut and again.unrecorded == 1


def test_finished_log_missing_its_last_estimate_is_a_mismatch(
    sim_log: SimLog, tmp_path: Path
) -> None:
    """A cleanly finished log has every estimate: one missing at the end was lost."""
    out = tmp_path / "out.mcap"
    replay_log(sim_log(6.0, seed=4), out)
    cut, estimates_before = _cut_after_an_input(out)
    finished = tmp_path / "cut.mcap"
    _copy_messages(out, finished, lambda i, _: i <= cut)
    result = verify_log(finished)
    assert not result.cut and result.unrecorded == 0
    mismatch = result.mismatch
    assert mismatch is not None and mismatch.field == "count"
    assert (mismatch.expected, mismatch.got) == (estimates_before, estimates_before + 1)
    # where: the replayed estimate that has no recorded one (seq from 1, 10 ms apart)
    assert (mismatch.index, mismatch.seq) == (estimates_before, estimates_before + 1)
    assert mismatch.stamp_ns == estimates_before * 10_000_000


def test_recorded_estimates_past_the_last_input_are_a_mismatch(
    sim_log: SimLog, tmp_path: Path
) -> None:
    """Inputs lost at the end, estimates kept: the recorded estimates nothing reproduces."""
    out = tmp_path / "out.mcap"
    replay_log(sim_log(6.0, seed=4), out)
    cut, estimates_before = _cut_after_an_input(out)
    with LogReader(out) as reader:
        total = sum(1 for topic, _, _ in reader.iter_raw() if topic == "/navkf/estimate")
    no_tail = tmp_path / "no-tail.mcap"
    _copy_messages(out, no_tail, lambda i, topic: i < cut or topic == "/navkf/estimate")
    result = verify_log(no_tail)
    mismatch = result.mismatch
    assert mismatch is not None and mismatch.field == "count", result.describe()
    assert (mismatch.expected, mismatch.got) == (total, estimates_before)
    assert (mismatch.index, mismatch.seq) == (estimates_before, estimates_before + 1)
    assert mismatch.stamp_ns == estimates_before * 10_000_000
    assert result.recorded == total and result.replayed == estimates_before


def test_killed_log_missing_an_estimate_in_the_middle_is_a_mismatch(
    sim_log: SimLog, tmp_path: Path
) -> None:
    out = tmp_path / "out.mcap"
    replay_log(sim_log(6.0, seed=4), out)
    with LogReader(out) as reader:
        topics = [topic for topic, _, _ in reader.iter_raw()]
    estimate_indexes = [i for i, t in enumerate(topics) if t == "/navkf/estimate"]
    missing = estimate_indexes[200]  # the 201st estimate (seq 201)
    killed = _copy_messages(out, tmp_path / "hole.mcap", lambda i, _: i != missing)
    result = verify_log(killed)
    assert result.cut
    mismatch = result.mismatch
    assert mismatch is not None, result.describe()
    assert mismatch.index == 200 and mismatch.field == "stamp_ns"
    assert mismatch.seq == 202  # the recorded estimate that now stands where 201 was


def test_same_value_compares_both_sides() -> None:
    """Every rule holds whichever side is the recorded one."""
    pairs_differ = [
        (1.0, 1),  # a float is not the int of the same value
        (math.nan, 1.0),  # NaN equals only NaN
        (math.nan, 0.0),
        (-0.0, 0.0),
        (math.inf, -math.inf),
        (2.0, 3.0),
        ("3", 3),
        (True, 1),  # a flag is not a count
    ]
    for a, b in pairs_differ:
        assert not same_value(a, b), (a, b)
        assert not same_value(b, a), (b, a)
    for a in (0.0, -0.0, 1.5, -2.5e-300, math.inf, -math.inf, 7, "ok", None):
        assert same_value(a, a), a
    assert same_value(float("nan"), -math.nan)  # any NaN is NaN


def test_first_mismatch_counts_both_sides_and_finds_the_field() -> None:
    base = Estimate(1_000, 1, 0.5, 0.25, 0.0, 1.0, 1.0, 1.0, "ok")
    stream = [base._replace(seq=i + 1, stamp_ns=(i + 1) * 1_000) for i in range(5)]
    lost = first_mismatch(stream, stream[:2])  # three recorded estimates not replayed
    assert lost is not None
    assert (lost.index, lost.field, lost.seq, lost.stamp_ns) == (2, "count", 3, 3_000)
    assert (lost.expected, lost.got) == (5, 2)
    extra = first_mismatch(stream[:2], stream)  # three replayed estimates not recorded
    assert extra is not None
    assert (extra.index, extra.field, extra.seq, extra.stamp_ns) == (2, "count", 3, 3_000)
    assert (extra.expected, extra.got) == (2, 5)
    assert first_mismatch([], []) is None
    none_replayed = first_mismatch(stream[:1], [])
    assert none_replayed is not None and (none_replayed.expected, none_replayed.got) == (1, 0)
    changed = [*stream[:3], stream[3]._replace(status="degraded"), stream[4]]
    mismatch = first_mismatch(stream, changed)
    assert mismatch is not None
    assert (mismatch.index, mismatch.field, mismatch.seq, mismatch.stamp_ns) == (
        3,
        "status",
        4,
        4_000,
    )
    assert (mismatch.expected, mismatch.got) == ("ok", "degraded")
    # the first differing field in declaration order, not a later one
    two = stream[0]._replace(position_m=9.0, status="degraded")
    first = first_mismatch(stream[:1], [two])
    assert first is not None and (first.field, first.expected, first.got) == (
        "position_m",
        0.5,
        9.0,
    )


def test_mismatch_describe_says_where_and_what() -> None:
    from navkf.replay.verify import Mismatch

    field = Mismatch(4, "velocity_mps", 5, 1_500_000_000, 0.25, 0.5)
    assert field.describe() == (
        "estimate #4 (seq 5, stamp 1.500000000 s): velocity_mps expected 0.25, got 0.5"
    )
    count = Mismatch(7, "count", 8, 2_000_000_000, 10, 7)
    assert count.describe() == (
        "estimate #7 (seq 8, stamp 2.000000000 s): 10 estimates recorded, 7 replayed"
    )
    assert Mismatch(0, "count", None, None, 0, 3).describe() == (
        "estimate #0: 0 estimates recorded, 3 replayed"
    )
    assert Mismatch(2, "status", 3, None, "ok", "x").describe() == (
        "estimate #2 (seq 3): status expected 'ok', got 'x'"
    )


def test_verify_result_describe_counts_the_unrecorded_estimates(tmp_path: Path) -> None:
    from navkf.replay.verify import Mismatch, VerifyResult

    fresh = VerifyResult(tmp_path / "a.mcap", "closed_loop", "defaults")
    assert (fresh.recorded, fresh.replayed, fresh.inputs, fresh.unrecorded) == (0, 0, 0, 0)
    assert (fresh.cut, fresh.wall_s, fresh.mismatch) == (False, 0.0, None)
    assert (fresh.problem_counts, fresh.problems) == ({}, [])
    result = VerifyResult(tmp_path / "a.mcap", "closed_loop", "defaults", recorded=9, inputs=20)
    assert result.identical
    text = result.describe()
    assert "20 inputs replayed with approach closed_loop (filter config from defaults)" in text
    assert "identical: all 9 recorded estimates reproduced" in text
    assert "replayed from inputs logged after" not in text and "MISMATCH" not in text
    result.unrecorded = 1
    assert "and 1 estimate replayed from inputs logged after" in result.describe()
    result.unrecorded = 3
    assert "and 3 estimates replayed from inputs logged after" in result.describe()
    result.mismatch = Mismatch(1, "seq", 2, 10, 2, 3)
    assert not result.identical
    assert result.describe().endswith(
        "\n  MISMATCH at estimate #1 (seq 2, stamp 0.000000010 s): seq expected 2, got 3"
    )


def test_verify_log_counts_and_times_what_it_replayed(sim_log: SimLog, tmp_path: Path) -> None:
    import time

    out = tmp_path / "out.mcap"
    replay_log(sim_log(3.0, seed=2), out)
    with LogReader(out) as reader:
        topics = [topic for topic, _, _ in reader.iter_raw()]
    started = time.perf_counter()
    result = verify_log(out)
    elapsed_s = time.perf_counter() - started
    assert result.identical, result.describe()
    assert result.inputs == sum(1 for t in topics if t in ("/navkf/accel", "/navkf/position"))
    assert result.recorded == result.replayed == topics.count("/navkf/estimate") == 301
    assert not result.cut and result.unrecorded == 0
    assert 0.0 < result.wall_s <= elapsed_s
    assert result.problem_counts == {} and result.problems == []
    assert result.source == out and result.config_origin != ""


def test_verify_log_takes_the_approach_named_else_the_recorded_one(
    sim_log: SimLog, tmp_path: Path
) -> None:
    """A log whose metadata configures one approach but whose estimates name another is
    verified with the recorded one, and the origin says so; a named approach wins over both."""
    from navkf.replay import resolve_filter

    source = sim_log(3.0)
    direct, closed = tmp_path / "direct.mcap", tmp_path / "closed.mcap"
    replay_log(source, direct, setup=resolve_filter(approach="direct"))
    replay_log(source, closed)
    mixed = tmp_path / "mixed.mcap"  # closed_loop metadata, direct estimates
    with LogReader(closed) as meta:
        metadata = meta.metadata
    with LogReader(direct) as reader, LogWriter(mixed, metadata=metadata) as writer:
        for topic, log_time, data in reader.iter_raw():
            writer.write_raw(topic, data, log_time)
    recorded = verify_log(mixed)
    assert recorded.identical and recorded.approach == "direct"
    assert recorded.config_origin == (
        "log metadata navkf.replay, approach direct from the recorded estimates"
    )
    plain = verify_log(closed)
    assert plain.approach == "closed_loop" and plain.config_origin == "log metadata navkf.replay"
    named = verify_log(mixed, approach="closed_loop")
    assert named.approach == "closed_loop" and not named.identical
    assert named.config_origin == "log metadata navkf.replay"
    given = verify_log(mixed, setup=resolve_filter(approach="direct"))
    assert given.identical and given.config_origin == "defaults, approach direct from --approach"


def test_verify_log_refuses_a_log_whose_estimates_do_not_decode(
    sim_log: SimLog, tmp_path: Path
) -> None:
    """The estimate channel is there but none of its messages is readable: nothing to verify,
    not "identical" (and not a count mismatch blamed on the replay)."""
    out = tmp_path / "out.mcap"
    replay_log(sim_log(2.0), out)
    bad = tmp_path / "bad.mcap"
    with LogReader(out) as reader, LogWriter(bad, metadata=reader.metadata) as writer:
        for topic, log_time, data in reader.iter_raw():
            writer.write_raw(topic, b"{not json" if topic == "/navkf/estimate" else data, log_time)
    with pytest.raises(ReplayError, match="has no readable estimates: nothing to verify"):
        verify_log(bad)


def test_verify_log_takes_the_filter_from_the_config_named(sim_log: SimLog, tmp_path: Path) -> None:
    """`--config` wins over the log's metadata on every path: an approach named, the recorded
    approach equal to the config's, and the recorded one differing from it."""
    from navkf.replay import resolve_filter

    source = sim_log(3.0, seed=5)
    closed, direct = tmp_path / "closed.mcap", tmp_path / "direct.mcap"
    replay_log(source, closed)
    replay_log(source, direct, setup=resolve_filter(approach="direct"))
    config = tmp_path / "filter.toml"
    config.write_text("[filter]\nvrw_mg_per_rthz = 2.0\n", "utf-8")
    named = verify_log(closed, config_path=config, approach="closed_loop")
    assert named.config_origin == f"--config {config}, approach closed_loop from --approach"
    assert not named.identical  # another VRW: another filter than the one recorded
    same = verify_log(closed, config_path=config)
    assert same.config_origin == f"--config {config}" and not same.identical
    other = verify_log(direct, config_path=config)
    assert other.config_origin == f"--config {config}, approach direct from the recorded estimates"
    assert other.identical  # direct integration has no filter noise to differ in
    assert verify_log(closed).identical


def test_verify_result_describe_says_a_cut_log_is_expected_after_a_kill(tmp_path: Path) -> None:
    from navkf.replay.verify import VerifyResult

    result = VerifyResult(tmp_path / "a.mcap", "closed_loop", "defaults", recorded=4, inputs=9)
    result.unrecorded = 2
    assert result.describe().endswith(
        "\n  and 2 estimates replayed from inputs logged after the last recorded one: the log "
        "was cut before they were written (expected after a kill)"
    )


def test_an_estimate_that_does_not_decode_is_counted_once(sim_log: SimLog, tmp_path: Path) -> None:
    """Finding the recorded approach reads ahead; the one bad estimate it skips is counted by
    the comparison only (it was counted twice)."""
    out = tmp_path / "out.mcap"
    replay_log(sim_log(2.0), out)
    bad = tmp_path / "bad.mcap"
    seen = 0
    with LogReader(out) as reader, LogWriter(bad, metadata=reader.metadata) as writer:
        for topic, log_time, data in reader.iter_raw():
            if topic == "/navkf/estimate":
                seen += 1
                data = b"{not json" if seen == 1 else data
            writer.write_raw(topic, data, log_time)
    result = verify_log(bad)
    assert result.problem_counts.get("decode_error") == 1, result.problem_counts
    assert result.approach == "closed_loop" and seen == 201
    assert not result.identical  # the lost first estimate is a mismatch, not hidden
