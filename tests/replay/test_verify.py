"""navkf.replay.verify: identical logs pass, a tampered estimate is found at its seq."""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from navkf import wire
from navkf.logs import LogReader, LogWriter, recover
from navkf.replay import ReplayError, first_mismatch, replay_log, verify_log
from navkf.replay.verify import same_value
from navkf.samples import Estimate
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
    with pytest.raises(ReplayError, match="nothing to verify"):
        verify_log(sim_log(2.0))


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
