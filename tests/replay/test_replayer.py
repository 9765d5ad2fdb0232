"""navkf.replay.replayer: the status schedule, the record loop, merged streams, run_log's counts.

Fast and in memory: small sample streams, fakes for the log, the writer and the pacer.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Iterator
from typing import Any

import pytest

from navkf.core import wire
from navkf.core.pipeline import PipelineConfig
from navkf.core.samples import (
    AccelSample,
    Estimate,
    InputSample,
    PositionFix,
    Sample,
    Status,
    Truth,
    VelocityFix,
)
from navkf.errors import DecodeError
from navkf.replay import replayer as rp
from navkf.replay.replayer import (
    END,
    STATUS_PERIOD_NS,
    Item,
    LoopResult,
    Replayer,
    merged_samples,
    replay_records,
    run_log,
    sample_items,
)

MS = 1_000_000
S = 1_000_000_000
ACCEL = "/navkf/accel"
POSITION = "/navkf/position"
VELOCITY = "/navkf/velocity"
TRUTH = "/navkf/truth"
ESTIMATE = "/navkf/estimate"
STATUS = "/navkf/status"


def _accels(start_ns: int, n: int, step_ns: int = 10 * MS) -> list[AccelSample]:
    return [AccelSample(start_ns + k * step_ns, 0.1 * (k % 7), "imu") for k in range(n)]


def _stream(seconds: float = 2.5) -> list[InputSample]:
    """Accelerometer at 100 Hz from t = 0, a position fix each 0.5 s, a velocity fix each 1 s."""
    out: list[InputSample] = []
    for k in range(round(seconds * 100) + 1):
        t = k * 10 * MS
        out.append(AccelSample(t, 0.05 * (k % 5) - 0.1, "imu"))
        if k % 50 == 25:
            out.append(PositionFix(t, 0.01 * k, 2.0, "gps"))
        if k % 100 == 75:
            out.append(VelocityFix(t, 0.02, 0.3, "gps"))
    return out


def _status_stamps(replayer: Replayer, stamps: Iterable[int]) -> list[int | None]:
    """Feed accelerometer samples at ``stamps``; per sample, the stamp of its status or None."""
    out: list[int | None] = []
    for t in stamps:
        _, status = replayer.feed(AccelSample(t, 0.0, "imu"))
        out.append(None if status is None else status.stamp_ns)
    return out


# -- Replayer --------------------------------------------------------------------------------


def test_a_fresh_replayer_has_counted_nothing_and_has_no_closing_status() -> None:
    r = Replayer()
    assert r.status_period_ns == STATUS_PERIOD_NS == S
    assert (r.inputs, r.estimates, r.statuses, r.last_stamp_ns) == (0, 0, 0, None)
    assert r.finish() is None
    assert r.statuses == 0
    assert r.pipeline.config == PipelineConfig()


def test_the_config_reaches_the_pipeline() -> None:
    config = PipelineConfig(approach="direct")
    r = Replayer(config)
    assert r.pipeline.config is config
    estimate, _ = r.feed(AccelSample(0, 0.0))
    assert estimate is not None and estimate.approach == "direct"


def test_statuses_come_at_the_first_input_and_at_each_whole_second() -> None:
    r = Replayer()
    stamps = [k * 10 * MS for k in range(251)]  # 0 .. 2.5 s
    got = _status_stamps(r, stamps)
    assert [t for t in got if t is not None] == [0, S, 2 * S]
    assert got[0] == 0 and got[100] == S and got[200] == 2 * S
    assert (r.inputs, r.statuses, r.last_stamp_ns) == (251, 3, 2_500 * MS)
    # the closing status: the last stamp, since inputs came after the last status
    final = r.finish()
    assert final is not None and final.stamp_ns == 2_500 * MS
    assert r.statuses == 4
    assert final.counters["accel_in"] == 251
    # nothing came since: no second closing status
    assert r.finish() is None
    assert r.statuses == 4


def test_the_schedule_is_anchored_on_whole_periods_not_on_the_first_stamp() -> None:
    r = Replayer(status_period_ns=100)
    got = _status_stamps(r, [250, 260, 299, 300, 301, 399, 400, 1000, 1001, 1099, 1100])
    assert got == [250, None, None, 300, None, None, 400, 1000, None, None, 1100]
    assert r.statuses == 5


def test_a_stamp_more_than_one_period_back_reanchors_the_schedule() -> None:
    r = Replayer(status_period_ns=100)
    # a status at 550: none wanted until 600; down to 450 (one period back) is a late aid
    got = _status_stamps(r, [550, 450, 599, 451, 449, 460, 499, 500])
    # 449 is more than a period before 550: sensor time restarted, a status at once, due 500
    assert got == [550, None, None, None, 449, None, None, 500]
    # then a status at 500: quiet from 400 (one period back) up to 600
    got = _status_stamps(r, [400, 401, 399])
    assert got == [None, None, 399]
    # re-anchored at 399: quiet from 299 up to 400
    got = _status_stamps(r, [300, 299, 400])
    assert got == [None, None, 400]


def test_the_closing_status_is_none_when_the_last_input_made_a_status() -> None:
    r = Replayer()
    _status_stamps(r, [0, 10 * MS, S])
    assert r.finish() is None
    assert r.statuses == 2
    _status_stamps(r, [S + 10 * MS])
    final = r.finish()
    assert final is not None and final.stamp_ns == S + 10 * MS
    assert r.statuses == 3


def test_estimates_are_counted_only_when_the_pipeline_made_one() -> None:
    r = Replayer()
    made = 0
    for sample in _stream(1.0):
        estimate, _ = r.feed(sample)
        made += estimate is not None
    assert r.inputs == 101 + 2 + 1
    assert made == r.estimates == 101  # one per accelerometer sample, none for an aid
    assert r.last_stamp_ns == S


# -- replay_records --------------------------------------------------------------------------


def _direct(samples: Iterable[InputSample]) -> list[tuple[Estimate | None, Status | None]]:
    r = Replayer()
    out = [r.feed(s) for s in samples]
    out.append((None, r.finish()))
    return out


def _raw(samples: Iterable[Sample], offset_ns: int = 7) -> list[Item]:
    """Encoded records, each logged ``offset_ns`` after its stamp."""
    return [(wire.topic_of(s), s.stamp_ns + offset_ns, wire.encode(s)) for s in samples]


def test_raw_inputs_are_decoded_fed_and_yielded_with_their_outputs() -> None:
    inputs = _stream(2.2)
    records = _raw(inputs)
    fed = list(replay_records(Replayer(), records))
    expected = _direct(inputs)
    assert len(fed) == len(records) + 1
    for (topic, log_time, data), sample, got, want in zip(
        records, inputs, fed, expected, strict=False
    ):
        assert repr(got) == repr((log_time, topic, data, sample, *want))  # NaN == NaN
    assert sum(e is not None for _, _, _, _, e, _ in fed) == 221
    assert [s.stamp_ns for *_, s in fed if s is not None] == [0, S, 2 * S, 2_200 * MS]
    # the end: the last record's log time, END, and the closing status
    last = fed[-1]
    assert last[:5] == (records[-1][1], END, b"", None, None)
    assert last[5] == expected[-1][1] and last[5] is not None
    assert END == ""


def test_samples_given_decoded_are_fed_with_empty_data() -> None:
    inputs = _stream(1.3)
    truth = Truth(5 * MS, 1.0, 2.0, 3.0, 4.0)
    records: list[Item] = [("", 100 + s.stamp_ns, s) for s in inputs]
    records.insert(3, ("", 42, truth))
    fed = list(replay_records(Replayer(), records))
    assert fed[3] == (42, "", b"", truth, None, None)
    del fed[3]
    expected = _direct(inputs)
    for s, got, want in zip(inputs, fed, expected, strict=False):
        assert repr(got) == repr((100 + s.stamp_ns, "", b"", s, *want))  # NaN == NaN
    assert fed[-1] == (100 + 1_300 * MS, END, b"", None, None, expected[-1][1])


def test_other_topics_are_passed_raw_unless_asked_decoded() -> None:
    truth = Truth(3, 1.0, 2.0, 3.0, 4.0)
    estimate = Estimate(4, 1, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3, "ok")
    records = _raw([AccelSample(0, 0.5), truth, estimate, AccelSample(10 * MS, 0.5)])
    plain = list(replay_records(Replayer(), records))
    assert plain[1] == (10, TRUTH, records[1][2], None, None, None)
    assert plain[2] == (11, ESTIMATE, records[2][2], None, None, None)
    decoded = list(replay_records(Replayer(), records, decode={TRUTH}))
    assert decoded[1] == (10, TRUTH, records[1][2], truth, None, None)
    assert decoded[2] == (11, ESTIMATE, records[2][2], None, None, None)
    both = list(replay_records(Replayer(), records, decode=(TRUTH, ESTIMATE)))
    assert both[2] == (11, ESTIMATE, records[2][2], estimate, None, None)
    # the inputs are the same each time (decoded and fed whatever ``decode`` holds)
    for run in (plain, decoded, both):
        assert [r[3] for r in run if r[1] == ACCEL] == [
            AccelSample(0, 0.5),
            AccelSample(10 * MS, 0.5),
        ]
        assert run[0][4] is not None and run[3][4] is not None and run[0][5] is not None
        assert run[-1][:5] == (10 * MS + 7, END, b"", None, None)


def test_an_input_that_does_not_decode_is_told_and_skipped() -> None:
    told: list[tuple[str, int, str]] = []

    def failed(topic: str, log_time: int, exc: DecodeError) -> None:
        told.append((topic, log_time, exc.reason))

    good = _raw([AccelSample(0, 0.5), AccelSample(10 * MS, 0.5)])
    records: list[Item] = [
        good[0],
        (ACCEL, 20, b"not json"),
        (POSITION, 21, b'{"stamp": 5}'),
        (VELOCITY, 22, b"[]"),
        (TRUTH, 23, b"{"),  # asked decoded below: told, skipped
        (ESTIMATE, 24, b"{"),  # not asked: passed raw, never looked at
        good[1],
    ]
    fed = list(replay_records(Replayer(), records, failed, decode={TRUTH}))
    assert told == [
        (ACCEL, 20, "not_json"),
        (POSITION, 21, "bad_stamp"),
        (VELOCITY, 22, "not_object"),
        (TRUTH, 23, "not_json"),
    ]
    assert [(r[0], r[1]) for r in fed] == [
        (7, ACCEL),
        (24, ESTIMATE),
        (10 * MS + 7, ACCEL),
        (10 * MS + 7, END),
    ]
    assert fed[1] == (24, ESTIMATE, b"{", None, None, None)
    # without a callback the bad ones are skipped the same, silently
    quiet = list(replay_records(Replayer(), records, decode={TRUTH}))
    assert [(r[0], r[1]) for r in quiet] == [(r[0], r[1]) for r in fed]
    # a skipped input is never fed
    r = Replayer()
    list(replay_records(r, records, failed))
    assert r.inputs == 2


def test_wait_is_called_with_the_log_time_of_each_input_before_it_is_fed() -> None:
    r = Replayer()
    waited: list[tuple[int, int]] = []

    def wait(log_time: int) -> None:
        waited.append((log_time, r.inputs))

    truth = Truth(3, 1.0, 2.0, 3.0, 4.0)
    records = _raw(
        [AccelSample(0, 0.5), truth, PositionFix(5 * MS, 1.0, 2.0), AccelSample(10 * MS, 0.5)]
    )
    records.append(("", 99 * MS, truth))
    records.append(("", 98 * MS, VelocityFix(20 * MS, 0.0, 0.5)))
    list(replay_records(r, records, wait=wait))
    assert waited == [(7, 0), (5 * MS + 7, 1), (10 * MS + 7, 2), (98 * MS, 3)]


def test_an_empty_log_ends_at_log_time_zero_without_a_status() -> None:
    assert list(replay_records(Replayer(), [])) == [(0, END, b"", None, None, None)]
    only_truth = _raw([Truth(3, 1.0, 2.0, 3.0, 4.0)])
    fed = list(replay_records(Replayer(), only_truth))
    assert fed[-1] == (10, END, b"", None, None, None)


# -- sample_items and merged_samples ---------------------------------------------------------


def test_sample_items_are_records_with_no_topic() -> None:
    a, t = AccelSample(1, 0.5), Truth(2, 1.0, 2.0, 3.0, 4.0)
    assert list(sample_items([(10, a), (20, t)])) == [("", 10, a), ("", 20, t)]
    assert list(sample_items([])) == []


def test_merged_samples_interleave_inputs_outputs_and_the_rest() -> None:
    inputs = _stream(1.2)
    truth = Truth(15 * MS, 1.0, 2.0, 3.0, 4.0)
    old_estimate = Estimate(15 * MS, 9, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3, "ok")
    old_status = Status(15 * MS, "ok")
    records: list[tuple[int, Sample]] = [(s.stamp_ns, s) for s in inputs]
    records[2:2] = [(15 * MS, truth), (15 * MS, old_estimate), (15 * MS, old_status)]
    got = list(merged_samples(records))

    expected: list[tuple[int, Sample]] = []
    r = Replayer()
    for log_time, s in records:
        if isinstance(s, AccelSample | PositionFix | VelocityFix):
            estimate, status = r.feed(s)
            expected.append((log_time, s))
            if estimate is not None:
                expected.append((log_time, estimate))
            if status is not None:
                expected.append((log_time, status))
        elif isinstance(s, Truth):
            expected.append((log_time, s))  # kept; the recorded estimate and status dropped
    final = r.finish()
    assert final is not None
    expected.append((1_200 * MS, final))
    assert repr(got) == repr(expected)  # NaN == NaN
    assert (15 * MS, truth) in got
    assert (15 * MS, old_estimate) not in got and (15 * MS, old_status) not in got
    # an aid is yielded though it makes no estimate
    assert (inputs[26].stamp_ns, inputs[26]) in got and isinstance(inputs[26], PositionFix)
    kinds = [type(s).__name__ for _, s in got[:4]]
    assert kinds == ["AccelSample", "Estimate", "Status", "AccelSample"]


def test_merged_samples_pass_the_config_and_end_without_a_status_when_none_is_due() -> None:
    records: list[tuple[int, Sample]] = [(0, AccelSample(0, 0.5)), (S, AccelSample(S, 0.5))]
    got = list(merged_samples(records, PipelineConfig(approach="direct")))
    assert [type(s).__name__ for _, s in got] == [
        "AccelSample",
        "Estimate",
        "Status",
        "AccelSample",
        "Estimate",
        "Status",
    ]
    estimates = [s for _, s in got if isinstance(s, Estimate)]
    assert {e.approach for e in estimates} == {"direct"}
    # only truth: no input, no status at all
    truth = Truth(1, 1.0, 2.0, 3.0, 4.0)
    assert list(merged_samples([(1, truth)])) == [(1, truth)]
    assert list(merged_samples([])) == []


# -- run_log ---------------------------------------------------------------------------------


class _Reader:
    def __init__(self, records: list[Item]) -> None:
        self.records = records
        self.asked: set[str] | None = None

    def iter_raw(self, topics: Collection[str]) -> Iterator[Item]:
        self.asked = set(topics)
        return iter([r for r in self.records if r[0] in topics])


class _Log:
    def __init__(self, records: list[Item]) -> None:
        self.reader = _Reader(records)
        self.told: list[tuple[str, int, str]] = []

    def decode_failed(self, topic: str, log_time_ns: int, exc: DecodeError) -> None:
        self.told.append((topic, log_time_ns, exc.reason))


class _Writer:
    def __init__(self) -> None:
        self.written: list[tuple[Any, ...]] = []

    def write_raw(
        self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        self.written.append((topic, data, log_time_ns, publish_time_ns))


class _Pacer:
    def __init__(self, paced: bool) -> None:
        self.paced = paced
        self.waited: list[int] = []

    def wait(self, log_time_ns: int) -> None:
        self.waited.append(log_time_ns)


def _run(
    records: list[Item], *, copy_truth: bool = True, paced: bool = False
) -> tuple[LoopResult, _Log, _Writer, _Pacer, list[int]]:
    log, writer, pacer = _Log(records), _Writer(), _Pacer(paced)
    ticks: list[int] = []
    result = run_log(log, writer, Replayer(), pacer, ticks.append, copy_truth)  # type: ignore[arg-type]
    return result, log, writer, pacer, ticks


def _log_records() -> tuple[list[Item], list[InputSample]]:
    inputs = _stream(2.05)
    records = _raw(inputs, offset_ns=3)
    truths = [Truth(k * 500 * MS, 1.0, 2.0, 3.0, 4.0) for k in range(5)]
    for k, t in enumerate(truths):
        records.insert(40 * k + 1, (TRUTH, t.stamp_ns + 3, wire.encode(t)))
    records.insert(5, (ESTIMATE, 4, b"{}"))  # a recorded estimate: never asked for
    return records, inputs


def test_run_log_writes_each_input_then_its_estimate_and_status() -> None:
    records, _ = _log_records()
    result, log, writer, _, ticks = _run(records)
    assert log.reader.asked == {ACCEL, POSITION, VELOCITY, TRUTH}
    expected: list[tuple[Any, ...]] = []
    r = Replayer()
    statuses: list[Status] = []
    for topic, log_time, data in records:
        if topic == TRUTH:
            expected.append((TRUTH, data, log_time, None))
        elif topic in (ACCEL, POSITION, VELOCITY):
            assert type(data) is bytes
            sample = wire.decode(topic, data)
            assert isinstance(sample, AccelSample | PositionFix | VelocityFix)
            estimate, status = r.feed(sample)
            expected.append((topic, data, log_time, sample.stamp_ns))
            if estimate is not None:
                expected.append((ESTIMATE, wire.encode(estimate), log_time, estimate.stamp_ns))
            if status is not None:
                expected.append((STATUS, wire.encode(status), log_time, status.stamp_ns))
                statuses.append(status)
    final = r.finish()
    assert final is not None
    end = records[-1][1]
    expected.append((STATUS, wire.encode(final), end, final.stamp_ns))
    assert writer.written == expected
    assert result == LoopResult(
        {ACCEL: 206, POSITION: 4, VELOCITY: 2},
        5,
        pytest.approx((end - 3) * 1e-9),  # type: ignore[arg-type]
        final,
    )
    assert result.log_span_s == pytest.approx(2.05, abs=1e-12)
    assert result.final_status == final and result.final_status.stamp_ns == 2_050 * MS
    # a tick at every status, the closing one too
    assert ticks == [3, S + 3, 2 * S + 3, end]
    assert [s.stamp_ns for s in statuses] == [0, S, 2 * S]
    assert log.told == []


def test_run_log_without_truth_neither_asks_for_it_nor_counts_it() -> None:
    records, _ = _log_records()
    result, log, writer, _, _ = _run(records, copy_truth=False)
    assert log.reader.asked == {ACCEL, POSITION, VELOCITY}
    assert result.truth == 0
    assert all(w[0] != TRUTH for w in writer.written)
    assert result.inputs == {ACCEL: 206, POSITION: 4, VELOCITY: 2}


def test_run_log_counts_only_the_input_kinds_present_and_reports_bad_ones() -> None:
    first = AccelSample(400 * MS, 0.5)
    records: list[Item] = [
        (ACCEL, 400 * MS, wire.encode(first)),
        (POSITION, 401 * MS, b"nope"),
        (ACCEL, 1_300 * MS, wire.encode(AccelSample(900 * MS, 0.5))),
    ]
    result, log, writer, pacer, ticks = _run(records, paced=False)
    assert result.inputs == {ACCEL: 2}
    assert result.truth == 0
    assert result.log_span_s == pytest.approx(0.9, abs=1e-12)
    assert log.told == [(POSITION, 401 * MS, "not_json")]
    assert [w[0] for w in writer.written] == [ACCEL, ESTIMATE, STATUS, ACCEL, ESTIMATE, STATUS]
    assert writer.written[3][2:] == (1_300 * MS, 900 * MS)
    assert pacer.waited == []  # unpaced: wait is never called
    assert ticks == [400 * MS, 1_300 * MS]
    final = result.final_status
    assert final is not None and final.stamp_ns == 900 * MS


def test_run_log_paced_waits_for_each_input() -> None:
    records, _ = _log_records()
    _, _, _, pacer, _ = _run(records, paced=True)
    assert pacer.waited == [t for topic, t, _ in records if topic in (ACCEL, POSITION, VELOCITY)]


def test_run_log_with_the_last_status_at_the_last_input_and_an_empty_log() -> None:
    records = _raw([AccelSample(0, 0.5), VelocityFix(S, 0.0, 0.5)], offset_ns=0)
    result, _, writer, _, ticks = _run(records)
    # the status of the last input is the final one; no closing status is written after it
    assert [w[0] for w in writer.written] == [ACCEL, ESTIMATE, STATUS, VELOCITY, STATUS]
    assert result.inputs == {ACCEL: 1, VELOCITY: 1}
    assert result.final_status is not None and result.final_status.stamp_ns == S
    assert ticks == [0, S, S]  # and a tick at the end all the same
    assert result.log_span_s == pytest.approx(1.0)

    result, _, writer, _, ticks = _run([])
    assert result == LoopResult({}, 0, 0.0, None)
    assert writer.written == [] and ticks == [0]

    truth_only = _raw([Truth(3, 1.0, 2.0, 3.0, 4.0)])
    result, _, writer, _, ticks = _run(truth_only)
    assert result == LoopResult({}, 1, 0.0, None)
    assert writer.written == [(TRUTH, truth_only[0][2], 10, None)] and ticks == [10]


def test_run_log_without_a_tick_callback() -> None:
    records, _ = _log_records()
    log, writer = _Log(records), _Writer()
    result = run_log(log, writer, Replayer(), _Pacer(False), None, True)  # type: ignore[arg-type]
    _, _, writer2, _, _ = _run(records)
    assert writer.written == writer2.written
    assert result.truth == 5


def test_module_constants() -> None:
    assert rp.STATUS_PERIOD_NS == 1_000_000_000
    assert rp.END == ""
