"""navkf.replay.smooth in process: what StepRecorder keeps per step, and smooth_log's output.

The recorder's oracle is the filter itself (its emitted estimates and its state at the end,
bit for bit; ``mismatches`` counts any step whose re-computed prediction differs), the
discrete model (Φ of each step) and :func:`~navkf.estimator.smoother.rts_smooth` (tested
against FilterPy in tests/estimator). The inputs exercise every path of a step: baro aids
(the offset state), a velocity aid, an accelerometer dropout, decimated samples
(``span_s``), a time jump (a re-initialisation). smooth_log's oracle is the log as it was
and a recorder fed the same inputs.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from navkf.core import wire
from navkf.core.pipeline import Pipeline, PipelineConfig
from navkf.core.samples import AccelSample, Estimate, InputSample, PositionFix, Truth, VelocityFix
from navkf.core.topics import ESTIMATE_TOPIC, INPUT_TOPICS, SMOOTHED_TOPIC
from navkf.estimator.approaches import DiscreteModelCache
from navkf.estimator.config import NavigatorConfig, ZeroVelocityConfig
from navkf.estimator.smoother import rts_smooth
from navkf.logs import LogReader, LogWriter, read_samples
from navkf.replay import ReplayError, replay_log, resolve_filter
from navkf.replay.smooth import SMOOTH_METADATA, SmoothSummary, StepRecorder, smooth_log
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples, write_sim_log

# -- StepRecorder ---------------------------------------------------------------------------


def _rich(seed: int = 7) -> tuple[list[InputSample], list[Truth]]:
    """40 s of the start/stop profile with baro (offset 3 m) at 10 Hz from 5 s, velocity
    aids at 1 Hz over 20..25 s, a 0.5 s accelerometer dropout at 12 s, decimated samples
    (span 4 ms) after 30 s and a 3 s jump of the clock at 35 s."""
    block = simulate(40.0, SimConfig(seed=seed, profile="start_stop"))
    items = list(block_samples(block))
    truth = [s for s in items if isinstance(s, Truth)]
    rng = np.random.default_rng(seed)
    out: list[InputSample] = []
    for s in items:
        if isinstance(s, AccelSample):
            t = s.stamp_ns / 1e9
            if 12.0 < t < 12.5:
                continue
            out.append(s._replace(span_s=0.004) if t > 30.0 else s)
        elif isinstance(s, PositionFix):
            out.append(s)
    for tr in truth:
        k = round(tr.stamp_ns / 1e7)  # 10 ms steps
        if k >= 500 and k % 10 == 5:
            z = tr.position_m + 3.0 + float(rng.normal(0.0, 0.3))
            out.append(PositionFix(tr.stamp_ns, z, 0.5, "baro", "baro"))
        if 2000 <= k <= 2500 and k % 100 == 50:
            v = tr.velocity_mps + float(rng.normal(0.0, 0.1))
            out.append(VelocityFix(tr.stamp_ns, v, 0.1, "gps"))
    out.sort(key=lambda s: (s.stamp_ns, type(s) is not AccelSample))
    jumped = [
        s._replace(stamp_ns=s.stamp_ns + 3_000_000_000) if s.stamp_ns > 35e9 else s for s in out
    ]
    return jumped, truth


@pytest.fixture  # per test: mutation testing runs only the tests that call the recorder
def rich() -> tuple[StepRecorder, list[Estimate], list[Truth]]:
    inputs, truth = _rich()
    recorder = StepRecorder()
    estimates = [e for s in inputs if (e := recorder.feed(s)) is not None]
    return recorder, estimates, truth


def test_only_the_closed_loop_filter_is_recorded() -> None:
    with pytest.raises(ValueError) as info:
        StepRecorder(PipelineConfig(approach="open_loop"))
    assert str(info.value) == "the smoother runs over the closed-loop filter, not open_loop"
    pipeline = Pipeline(PipelineConfig())
    assert StepRecorder(pipeline=pipeline).pipeline is pipeline
    assert len(StepRecorder()) == 0


def test_every_step_is_the_filters_estimate_bit_for_bit(
    rich: tuple[StepRecorder, list[Estimate], list[Truth]],
) -> None:
    recorder, estimates, _ = rich
    counters = recorder.pipeline.counters
    # every path was taken
    assert counters["aid_baro_accepted"] > 300 and counters["aid_gps_velocity_accepted"] == 5
    assert counters["accel_dropouts"] == 1 and counters["reinitialisations"] == 1
    assert recorder.mismatches == 0
    assert len(recorder) == len(estimates) == 3933
    x_pred, P_pred, x_filt, P_filt, phi = recorder.arrays()
    n = len(recorder)
    assert x_pred.shape == x_filt.shape == (n, 4) and P_pred.shape == phi.shape == (n, 4, 4)
    assert list(recorder.seq) == [e.seq for e in estimates]
    assert list(recorder.stamp_ns) == [e.stamp_ns for e in estimates]
    # the estimate of a step is its prediction x⁻; where the sample released aids held
    # ahead of the filter (the first one after the dropout), they are in it: x⁺
    # (a segment's start holds the state it started from, after its aid: x⁻ = x⁺)
    released = []
    starts = set(np.flatnonzero(np.frombuffer(recorder.start, dtype=np.int8)).tolist())
    for k, est in enumerate(estimates):
        if k in starts:
            continue
        x, P = x_pred, P_pred
        if x_pred[k, 1] != est.velocity_mps:
            released.append(k)
            x, P = x_filt, P_filt
        if math.isnan(est.position_m):
            assert math.isnan(recorder.emitted_position_m[k])
        else:
            assert recorder.emitted_position_m[k] == est.position_m
            assert x[k, 0] == est.position_m
            assert math.sqrt(P[k, 0, 0]) == est.position_std_m
        assert (x[k, 1], x[k, 2]) == (est.velocity_mps, est.accel_bias_mps2)
        assert math.sqrt(P[k, 1, 1]) == est.velocity_std_mps
        assert math.sqrt(P[k, 2, 2]) == est.accel_bias_std_mps2
    assert [estimates[k].stamp_ns for k in released] == [12_500_000_000]
    # symmetric, positive variances
    assert np.array_equal(P_pred, np.swapaxes(P_pred, 1, 2))
    assert np.array_equal(P_filt, np.swapaxes(P_filt, 1, 2))
    assert np.all(np.diagonal(P_filt, axis1=1, axis2=2) >= 0)


def test_the_last_state_is_the_filters(
    rich: tuple[StepRecorder, list[Estimate], list[Truth]],
) -> None:
    recorder, _, _ = rich
    kf = recorder.pipeline.navigator.kf  # type: ignore[union-attr]
    assert kf.baro
    _, _, x_filt, P_filt, _ = recorder.arrays()
    assert x_filt[-1].tolist() == [
        kf.position_m,
        kf.velocity_mps,
        kf.accel_bias_mps2,
        kf.baro_offset_m,
    ]
    p00, p01, p02, p11, p12, p22 = kf.P
    p03, p13, p23, p33 = kf.C
    assert P_filt[-1].tolist() == [
        [p00, p01, p02, p03],
        [p01, p11, p12, p13],
        [p02, p12, p22, p23],
        [p03, p13, p23, p33],
    ]
    assert abs(kf.baro_offset_m - 3.0) < 1.0  # the baro's offset, learnt


def test_before_the_first_baro_fix_the_offset_is_uncoupled(
    rich: tuple[StepRecorder, list[Estimate], list[Truth]],
) -> None:
    recorder, _, _ = rich
    x_pred, P_pred, x_filt, P_filt, phi = recorder.arrays()
    stamps = np.frombuffer(recorder.stamp_ns, dtype=np.int64)
    before = stamps < 5_050_000_000
    assert before.sum() > 400
    for x, P in ((x_pred, P_pred), (x_filt, P_filt)):
        assert np.all(x[before, 3] == 0.0) and np.all(P[before, 3, 3] == 1.0)
        assert np.all(P[before, :3, 3] == 0.0) and np.all(P[before, 3, :3] == 0.0)
    assert np.all(phi[before, 3, 3] == 1.0)
    after = ~before & (stamps < 35_000_000_000)  # the re-initialisation drops the offset
    assert np.all(P_filt[after, 3, 3] != 1.0) and np.all(P_filt[after, 0, 3] != 0.0)
    assert np.all(P_filt[after, 3, 3] < 4.0 + 1e-9)  # offset_std_m 2 at most


def test_phi_of_each_step_is_the_models(
    rich: tuple[StepRecorder, list[Estimate], list[Truth]],
) -> None:
    recorder, _, _ = rich
    _, _, _, P_filt, phi = recorder.arrays()
    cache = DiscreteModelCache(recorder.pipeline.config.navigator.model)
    kf = recorder.pipeline.navigator.kf  # type: ignore[union-attr]
    stamps = np.frombuffer(recorder.stamp_ns, dtype=np.int64)
    start = np.frombuffer(recorder.start, dtype=np.int8)
    dts = set()
    baros = 0
    for k in range(len(recorder)):
        if start[k]:
            if k == 0 or stamps[k] - stamps[k - 1] > 1_000_000_000:
                assert phi[k].tolist() == np.eye(4).tolist()  # a fresh filter: no step
            continue
        dt = (int(stamps[k]) - int(stamps[k - 1])) / 1e9
        dts.add(dt)
        f = cache.get(dt)[0]
        # the offset state exists from the step after the first baro fix (NO_OFFSET: σ 1)
        baro = not (P_filt[k - 1, 3, 3] == 1.0 and P_filt[k - 1, 0, 3] == 0.0)
        phi_c = kf.offset_discrete(dt)[0] if baro else 1.0
        baros += baro
        assert phi[k].tolist() == [
            [f[0], f[1], f[2], 0.0],
            [0.0, f[3], f[4], 0.0],
            [0.0, 0.0, f[5], 0.0],
            [0.0, 0.0, 0.0, phi_c],
        ]
    assert 0.01 in dts and len(dts) > 1  # the dropout's longer step too
    assert 3000 < baros < len(recorder) - 500
    assert f[1] != 0.0 and f[2] != 0.0 and f[5] != 1.0  # Φ is not the identity


def test_segments_start_where_no_kalman_update_led(
    rich: tuple[StepRecorder, list[Estimate], list[Truth]],
) -> None:
    recorder, estimates, truth = rich
    starts = np.flatnonzero(np.frombuffer(recorder.start, dtype=np.int8)).tolist()
    # the first sample; the first aid (it sets the position); the re-initialisation after
    # the jump, and the aids that set the filter again after it
    assert starts == [0, 505, 3452, 3457, 3532]
    assert set(recorder.start) == {0, 1}  # 1 where a segment starts, else 0
    x_pred, P_pred, x_filt, P_filt, phi = recorder.arrays()
    for k in starts:  # a segment's first state is no prediction: x⁻ = x⁺
        assert x_pred[k].tolist() == x_filt[k].tolist()
        assert P_pred[k].tolist() == P_filt[k].tolist()
    # x⁺ differs from x⁻ where an aid was fused, nowhere else
    updated = np.flatnonzero(np.any(x_filt != x_pred, axis=1))
    assert 300 < len(updated) < 420
    smoothed = recorder.smooth()
    assert smoothed.segments == 5
    bounds = [*starts, len(recorder)]
    for lo, hi in itertools.pairwise(bounds):
        xs, Ps = rts_smooth(x_pred[lo:hi], P_pred[lo:hi], x_filt[lo:hi], P_filt[lo:hi], phi[lo:hi])
        assert smoothed.x[lo:hi].tolist() == xs[:, :3].tolist()
        want = np.sqrt(np.diagonal(Ps, axis1=1, axis2=2))[:, :3]
        assert smoothed.std[lo:hi].tolist() == want.tolist()
    assert smoothed.seq.tolist() == [e.seq for e in estimates]
    assert smoothed.stamp_ns.tolist() == [e.stamp_ns for e in estimates]
    assert smoothed.x.shape == smoothed.std.shape == (len(recorder), 3)
    # and it smooths: closer to the truth than the filter over the first long segment
    t = {s.stamp_ns: s.position_m for s in truth}
    window = [k for k in range(1000, 3400)]
    err_s = [smoothed.x[k, 0] - t[estimates[k].stamp_ns] for k in window]
    err_f = [estimates[k].position_m - t[estimates[k].stamp_ns] for k in window]
    assert float(np.std(err_s)) < 0.8 * float(np.std(err_f))


def test_zero_velocity_updates_are_updates_of_their_step() -> None:
    """At rest (a noise floor that lets the simulated accelerometer pass) the filter fuses
    zero velocity after its step: recorded as that step's update, no mismatch."""
    zero = ZeroVelocityConfig(max_accel_std_mps2=0.3)
    config = PipelineConfig(navigator=NavigatorConfig(zero_velocity=zero))
    block = simulate(20.0, SimConfig(seed=2, profile="static"))
    recorder = StepRecorder(config)
    estimates = [
        e for s in block_samples(block) if not isinstance(s, Truth) and (e := recorder.feed(s))
    ]
    zupts = recorder.pipeline.counters["zero_velocity_updates"]
    aids = recorder.pipeline.counters["aid_accepted"]
    assert zupts > 20 and recorder.mismatches == 0 and len(recorder) == len(estimates) == 2001
    x_pred, _, x_filt, _, _ = recorder.arrays()
    updated = np.flatnonzero(np.any(x_filt != x_pred, axis=1))
    assert len(updated) == zupts + aids
    # the estimate of a zero-velocity step has the update in it (x⁺); every other is x⁻
    at_rest = [k for k, e in enumerate(estimates) if x_pred[k, 1] != e.velocity_mps]
    assert len(at_rest) == zupts
    for k, est in enumerate(estimates):
        x = x_filt if k in at_rest else x_pred
        assert (x[k, 1], x[k, 2]) == (est.velocity_mps, est.accel_bias_mps2)


def test_one_segment_without_aids_after_the_first() -> None:
    block = simulate(3.0, SimConfig(seed=1))
    inputs = [s for s in block_samples(block) if isinstance(s, AccelSample | PositionFix)]
    recorder = StepRecorder()
    for s in inputs:
        recorder.feed(s)
    smoothed = recorder.smooth()
    starts = np.flatnonzero(np.frombuffer(recorder.start, dtype=np.int8)).tolist()
    assert starts == [0] and smoothed.segments == 1 and len(recorder) == 301


def _sim_inputs(duration_s: float, seed: int, shift_ns: int = 0) -> list[InputSample]:
    block = simulate(duration_s, SimConfig(seed=seed))
    return [
        s._replace(stamp_ns=s.stamp_ns + shift_ns)
        for s in block_samples(block)
        if isinstance(s, AccelSample | PositionFix)
    ]


def test_a_prediction_that_differs_is_counted_and_the_filters_kept() -> None:
    """A drift of the re-computed prediction, in the state alone or in the covariance
    alone, is one mismatch each; the step then holds the filter's own state."""
    recorder = StepRecorder()
    drifted = {}
    estimates = []
    for s in _sim_inputs(4.0, seed=1):
        e = recorder.feed(s)
        if e is None:
            continue
        estimates.append(e)
        if len(recorder) == 151:  # (aids at every 100th step: none next)
            recorder.x_filt[-4] += 1.0  # the position, not its variance
            drifted[151] = recorder.x_filt[-4]
        elif len(recorder) == 251:
            recorder.P_filt[-10] += 1.0  # the position's variance, not the state
    assert recorder.mismatches == 2
    x_pred, P_pred, _, _, _ = recorder.arrays()
    for k in (151, 251):  # the step after each drift: the filter's prediction, as emitted
        assert x_pred[k, 0] == estimates[k].position_m != drifted.get(151)
        assert math.sqrt(P_pred[k, 0, 0]) == estimates[k].position_std_m


def test_a_clock_before_zero_is_recorded() -> None:
    recorder = StepRecorder()
    for s in _sim_inputs(3.0, seed=1, shift_ns=-10_000_000_000):
        recorder.feed(s)
    smoothed = recorder.smooth()
    assert recorder.mismatches == 0 and len(recorder) == 301
    assert smoothed.stamp_ns[:2].tolist() == [-10_000_000_000, -9_990_000_000]
    assert smoothed.stamp_ns.tolist() == list(recorder.stamp_ns)
    assert smoothed.seq.tolist() == list(range(1, 302))


def test_an_empty_recorder_smooths_to_nothing() -> None:
    smoothed = StepRecorder().smooth()
    assert smoothed.x.shape == smoothed.std.shape == (0, 3)
    assert smoothed.stamp_ns.tolist() == smoothed.seq.tolist() == []
    assert smoothed.segments == 1  # one (empty) stretch


# -- smooth_log -----------------------------------------------------------------------------


@pytest.fixture
def replayed(tmp_path: Path) -> Path:
    src, out = tmp_path / "sim.mcap", tmp_path / "out.mcap"
    write_sim_log(src, 5.0, SimConfig(seed=3))
    replay_log(src, out)
    return out


def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    with LogReader(path) as reader:
        return [
            (m.topic, m.log_time_ns, m.publish_time_ns, bytes(m.data))
            for m in reader.iter_messages()
        ]


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    with LogReader(path) as reader:
        return {k: dict(v) for k, v in reader.metadata.items()}


def test_smooth_log_adds_each_smoothed_estimate_after_its_estimate(replayed: Path) -> None:
    before = _messages(replayed)
    meta_before = _metadata(replayed)
    summary = smooth_log(replayed)
    assert (summary.path, summary.steps, summary.segments, summary.mismatches) == (
        replayed,
        501,
        1,
        0,
    )
    assert 0.0 < summary.wall_s < 30.0
    assert summary.describe() == (
        f"  smoothed 501 estimates (fixed-interval RTS, 1 segment) to /navkf/smoothed in "
        f"{summary.wall_s:.3f} s"
    )
    after = _messages(replayed)
    assert [m for m in after if m[0] != SMOOTHED_TOPIC] == before
    # the oracle: a recorder fed the log's inputs
    recorder = StepRecorder(resolve_filter(metadata=meta_before).pipeline)
    estimates = [e for s in read_samples(replayed, INPUT_TOPICS) if (e := recorder.feed(s))]  # type: ignore[arg-type]
    smoothed = recorder.smooth()
    k = 0
    for i, (topic, log_ns, _, data) in enumerate(after):
        if topic != ESTIMATE_TOPIC:
            continue
        est = wire.decode(ESTIMATE_TOPIC, data)
        assert isinstance(est, Estimate) and wire.encode(est) == wire.encode(estimates[k])
        s_topic, s_log, s_pub, s_data = after[i + 1]
        assert (s_topic, s_log, s_pub) == (SMOOTHED_TOPIC, log_ns, est.stamp_ns)
        got = wire.decode(SMOOTHED_TOPIC, s_data)
        p, v, b = smoothed.x[k].tolist()
        sp, sv, sb = smoothed.std[k].tolist()
        if math.isnan(est.position_m):
            p = sp = math.nan
        want = Estimate(est.stamp_ns, est.seq, p, v, b, sp, sv, sb, est.status, est.approach)
        assert wire.encode(got) == wire.encode(want)
        k += 1
    assert k == 501
    assert sum(1 for m in after if m[0] == SMOOTHED_TOPIC) == 501
    assert any(math.isnan(e.position_m) for e in estimates)  # while initializing
    meta = _metadata(replayed)
    assert meta[SMOOTH_METADATA] == {
        "method": "fixed-interval Rauch-Tung-Striebel over the closed-loop filter",
        "steps": "501",
        "segments": "1",
        "filter_origin": "defaults",
    }
    assert set(meta) == set(meta_before) | {SMOOTH_METADATA}
    for key in set(meta_before) - {"navkf"}:
        assert meta[key] == meta_before[key]
    # the record of the file is the new file's own
    assert meta["navkf"]["created_unix_ns"] != meta_before["navkf"]["created_unix_ns"]
    assert list(replayed.parent.glob(".*")) == []  # no temporary file left
    # smoothed again: the new smoothed estimates replace the old ones
    again = smooth_log(replayed, resolve_filter(metadata=meta_before))
    assert again.steps == 501
    assert _messages(replayed) == after


def test_summary_says_segments_in_the_plural() -> None:
    summary = SmoothSummary(Path("x.mcap"), 10, 2, 0, 1.25)
    assert summary.describe() == (
        "  smoothed 10 estimates (fixed-interval RTS, 2 segments) to /navkf/smoothed in 1.250 s"
    )


def test_the_filter_origin_is_the_setups_without_a_replay_record(replayed: Path) -> None:
    _copy(replayed, replayed.with_name("norec.mcap"), drop_meta="navkf.replay")
    path = replayed.with_name("norec.mcap")
    setup = resolve_filter(metadata=_metadata(replayed))
    smooth_log(path, setup)
    assert _metadata(path)[SMOOTH_METADATA]["filter_origin"] == setup.origin


def test_the_filter_origin_the_replay_recorded_is_kept(replayed: Path) -> None:
    config = replayed.with_name("same.toml")
    config.write_text("[filter]\nbias_tau_s = 6.0\n")  # the default: the same filter
    setup = resolve_filter(config)
    assert setup.origin == f"--config {config}"
    smooth_log(replayed, setup)
    assert _metadata(replayed)[SMOOTH_METADATA]["filter_origin"] == "defaults"


def test_the_filter_the_log_records_is_the_one_re_run(tmp_path: Path) -> None:
    config = tmp_path / "other.toml"
    config.write_text("[filter]\nbias_tau_s = 3.0\n")
    src, out = tmp_path / "sim.mcap", tmp_path / "other.mcap"
    write_sim_log(src, 5.0, SimConfig(seed=3))
    replay_log(src, out, setup=resolve_filter(config))
    summary = smooth_log(out)  # no setup: the log's own [filter], not the defaults
    assert (summary.steps, summary.mismatches) == (501, 0)
    assert _metadata(out)[SMOOTH_METADATA]["filter_origin"] == f"--config {config}"


def _copy(
    src: Path,
    out: Path,
    *,
    keep: Any = None,
    edit: Any = None,
    extra: bool = False,
    drop_meta: str = "",
    shift_ns: int = 0,
) -> None:
    """``src`` rewritten: messages kept by ``keep(i, topic)``, estimates changed by
    ``edit``, two foreign topics added (``extra``)."""
    with LogReader(src) as reader:
        meta = {k: dict(v) for k, v in reader.metadata.items() if k not in ("navkf", drop_meta)}
        messages = list(reader.iter_messages())
    with LogWriter(out, metadata=meta, flush_interval_s=None) as writer:
        if extra:
            writer.add_topic(
                "/ext/note",
                "ext.Note",
                b'{"type": "object"}',
                schema_encoding="jsonschema",
                message_encoding="json",
            )
            writer.add_topic("/ext/blob", "", b"", schema_encoding="", message_encoding="x-raw")
        for i, m in enumerate(messages):
            if keep is not None and not keep(i, m.topic):
                continue
            data = bytes(m.data)
            if edit is not None and m.topic == ESTIMATE_TOPIC:
                data = edit(data)
            writer.write_raw(m.topic, data, m.log_time_ns + shift_ns, m.publish_time_ns)
            if extra and i % 50 == 0:
                writer.write_raw("/ext/note", b'{"i": %d}' % i, m.log_time_ns, m.log_time_ns + 1)
                writer.write_raw("/ext/blob", bytes([i % 256]) * 3, m.log_time_ns, 7)


def test_foreign_topics_are_copied_with_their_schemas(replayed: Path) -> None:
    path = replayed.with_name("foreign.mcap")
    _copy(replayed, path, extra=True)
    before = _messages(path)
    smooth_log(path)
    after = _messages(path)
    assert [m for m in after if m[0] != SMOOTHED_TOPIC] == before
    assert sum(1 for m in before if m[0] == "/ext/blob") > 10
    with LogReader(path) as reader:
        note = reader.topics["/ext/note"]
        schema = reader.schema_of(note)
        assert schema is not None and note.message_encoding == "json"
        assert (schema.name, schema.encoding, bytes(schema.data)) == (
            "ext.Note",
            "jsonschema",
            b'{"type": "object"}',
        )
        blob = reader.topics["/ext/blob"]
        empty = reader.schema_of(blob)
        assert empty is not None and blob.message_encoding == "x-raw"
        assert (empty.name, empty.encoding, bytes(empty.data)) == ("", "", b"")


def test_a_channel_without_schema_is_copied_without_one(replayed: Path) -> None:
    """A foreign MCAP may leave a channel's schema out (schema id 0)."""
    from mcap.writer import Writer

    with LogReader(replayed) as reader:
        meta = {k: dict(v) for k, v in reader.metadata.items() if k != "navkf"}
        messages = list(reader.iter_messages())
        schemas = {
            ch.topic: (ch.message_encoding, reader.schema_of(ch)) for ch in reader.channels.values()
        }
    path = replayed.with_name("loose.mcap")
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="someone-else 0.3")
        ids = {}
        for topic, (encoding, schema) in schemas.items():
            assert schema is not None
            sid = writer.register_schema(schema.name, schema.encoding, bytes(schema.data))
            ids[topic] = writer.register_channel(topic, encoding, sid)
        loose = writer.register_channel("/ext/loose", "cbor", 0)
        for i, m in enumerate(messages):
            writer.add_message(
                ids[m.topic],
                log_time=m.log_time_ns,
                data=bytes(m.data),
                publish_time=m.publish_time_ns,
            )
            if i % 100 == 0:
                writer.add_message(loose, log_time=m.log_time_ns, data=b"\xa0", publish_time=3)
        for name, values in meta.items():
            writer.add_metadata(name, values)
        writer.finish()  # type: ignore[no-untyped-call]
    with LogReader(path) as reader:
        assert reader.schema_of(reader.topics["/ext/loose"]) is None
    before = _messages(path)
    assert smooth_log(path).steps == 501
    assert [m for m in _messages(path) if m[0] != SMOOTHED_TOPIC] == before
    with LogReader(path) as reader:
        channel = reader.topics["/ext/loose"]
        schema = reader.schema_of(channel)
        assert channel.message_encoding == "cbor"
        assert schema is None or (schema.name, schema.encoding, bytes(schema.data)) == ("", "", b"")


SWAP = {"ok": "degraded", "degraded": "ok"}


def test_smoothed_estimates_take_the_estimates_log_time_and_fields(replayed: Path) -> None:
    """Log time: the estimate's message's (here 1 s after its stamp); publish time: the
    stamp; status and approach: the estimate's own."""
    path = replayed.with_name("late.mcap")

    def relabel(data: bytes) -> bytes:
        est = wire.decode(ESTIMATE_TOPIC, data)
        assert isinstance(est, Estimate)
        return wire.encode(
            est._replace(approach="closed_loop_v2", status=SWAP.get(est.status, est.status))
        )

    _copy(replayed, path, edit=relabel, shift_ns=1_000_000_000)
    smooth_log(path)
    after = _messages(path)
    pairs = [(a, b) for a, b in itertools.pairwise(after) if a[0] == ESTIMATE_TOPIC]
    assert len(pairs) == 501
    statuses = set()
    for (_, log_ns, _, data), (topic, s_log, s_pub, s_data) in pairs:
        est, got = wire.decode(ESTIMATE_TOPIC, data), wire.decode(SMOOTHED_TOPIC, s_data)
        assert isinstance(est, Estimate) and isinstance(got, Estimate)
        assert topic == SMOOTHED_TOPIC and s_log == log_ns == est.stamp_ns + 1_000_000_000
        assert s_pub == est.stamp_ns
        assert (got.seq, got.status, got.approach) == (est.seq, est.status, "closed_loop_v2")
        statuses.add(got.status)
    assert {"degraded", "initializing"} <= statuses


def _refused(path: Path, match: str, setup: Any = None) -> None:
    before = path.read_bytes()
    with pytest.raises(ReplayError) as info:
        smooth_log(path, setup)
    assert str(info.value) == match
    assert path.read_bytes() == before
    assert list(path.parent.glob(".*")) == []


def test_another_approach_is_refused(replayed: Path) -> None:
    _refused(
        replayed,
        f"{replayed}: --smooth smooths the closed-loop filter, not open_loop",
        resolve_filter(approach="open_loop"),
    )


def test_a_log_missing_its_last_estimate_is_refused(replayed: Path) -> None:
    with LogReader(replayed) as reader:
        last = max(i for i, m in enumerate(reader.iter_messages()) if m.topic == ESTIMATE_TOPIC)
    path = replayed.with_name("short.mcap")
    _copy(replayed, path, keep=lambda i, topic: i != last)
    _refused(path, f"{path}: 501 filter steps re-run but 500 estimates in the log")


def test_a_log_with_one_estimate_too_many_is_refused(replayed: Path) -> None:
    messages = _messages(replayed)
    path = replayed.with_name("long.mcap")
    _copy(replayed, path)
    last = [m for m in messages if m[0] == ESTIMATE_TOPIC][-1]
    est = wire.decode(ESTIMATE_TOPIC, last[3])
    assert isinstance(est, Estimate)
    extra = est._replace(seq=est.seq + 1, stamp_ns=est.stamp_ns + 10_000_000)
    with LogReader(path) as reader:
        meta = {k: dict(v) for k, v in reader.metadata.items() if k != "navkf"}
        kept = list(reader.iter_messages())
    with LogWriter(path, metadata=meta, flush_interval_s=None) as writer:
        for m in kept:
            writer.write_raw(m.topic, bytes(m.data), m.log_time_ns, m.publish_time_ns)
        writer.write_raw(ESTIMATE_TOPIC, wire.encode(extra), last[1] + 10_000_000)
    _refused(
        path,
        f"{path}: estimate seq {extra.seq} is not the re-run closed-loop filter's: the log was "
        "not written by this filter configuration",
    )


@pytest.mark.parametrize("change", ["position", "nan_position", "seq"])
def test_an_edited_estimate_is_refused(replayed: Path, change: str) -> None:
    seqs = [
        e.seq
        for e in read_samples(replayed, [ESTIMATE_TOPIC])
        if isinstance(e, Estimate) and not math.isnan(e.position_m)
    ]
    target = seqs[100]

    def edit(data: bytes) -> bytes:
        est = wire.decode(ESTIMATE_TOPIC, data)
        assert isinstance(est, Estimate)
        if est.seq != target:
            return data
        if change == "position":
            est = est._replace(position_m=est.position_m + 1e-9)
        elif change == "nan_position":
            est = est._replace(position_m=math.nan)
        else:
            est = est._replace(seq=est.seq + 1000)
        return wire.encode(est)

    path = replayed.with_name(f"{change}.mcap")
    _copy(replayed, path, edit=edit)
    seq = target + 1000 if change == "seq" else target
    _refused(
        path,
        f"{path}: estimate seq {seq} is not the re-run closed-loop filter's: the log was "
        "not written by this filter configuration",
    )
