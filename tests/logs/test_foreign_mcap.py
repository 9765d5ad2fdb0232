"""MCAP written by another tool: the wire contract's minimum replays; refusals are explained.

Every foreign file here is written by the ``mcap`` package's own ``Writer``
(default chunking and compression), with JSON as another program would
write it: pretty-printed, keys in another order, no ``source``, no
``schema_version``, extra keys, its own schema names.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from mcap.writer import Writer

from navkf.cli import main
from navkf.core import wire
from navkf.core.samples import AccelSample, Estimate, PositionFix
from navkf.logs import LogReader, LogWriter, read_samples
from navkf.logs.source import LogSource
from navkf.replay import ReplayError, replay_log, replay_samples
from navkf.report.load import load_log
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples

T0_NS = 1000 * 10**9  # the foreign log starts at 1000 s of its own clock


def _stamp(ns: int) -> dict[str, int]:
    return {"nsec": ns % 10**9, "sec": ns // 10**9}  # other key order than navkf's


def scenario(seconds: float = 60.0) -> list[AccelSample | PositionFix]:
    block = simulate(seconds, SimConfig(seed=11))
    out: list[AccelSample | PositionFix] = []
    for s in block_samples(block, "sim"):
        if type(s) is AccelSample or type(s) is PositionFix:
            out.append(s._replace(stamp_ns=s.stamp_ns + T0_NS))
    return out


def foreign_accel(s: AccelSample) -> dict[str, Any]:
    return {"frame_id": "imu_link", "accel_mps2": s.accel_mps2, "stamp": _stamp(s.stamp_ns),
            "temperature_c": 31.5}  # fmt: skip


def foreign_position(s: PositionFix) -> dict[str, Any]:
    return {"std_m": s.std_m, "quality": "rtk_float", "stamp": _stamp(s.stamp_ns),
            "position_m": s.position_m}  # fmt: skip


def write_foreign(
    path: Path,
    samples: list[AccelSample | PositionFix],
    accel: Any = foreign_accel,
    position: Any = foreign_position,
    **writer_options: Any,
) -> None:
    with open(path, "wb") as f:
        writer = Writer(f, **writer_options)
        writer.start(profile="", library="someone-else 0.3")
        schema = writer.register_schema("ImuReading", "jsonschema", b'{"type": "object"}')
        channels = {
            AccelSample: (writer.register_channel("/navkf/accel", "json", schema), accel),
            PositionFix: (writer.register_channel("/navkf/position", "json", schema), position),
        }
        for s in samples:
            channel, to_json = channels[type(s)]
            data = json.dumps(to_json(s), indent=2).encode()
            writer.add_message(channel, log_time=s.stamp_ns, data=data, publish_time=s.stamp_ns)
        writer.finish()


def write_navkf(path: Path, samples: list[AccelSample | PositionFix]) -> None:
    with LogWriter(path) as writer:
        for s in samples:
            writer.write(s)


def _estimates(path: Path, out: Path) -> list[Estimate]:
    replay_log(path, out)
    return [s for s in read_samples(out, ["/navkf/estimate"]) if type(s) is Estimate]


@pytest.mark.parametrize("chunked", [True, False], ids=["chunked", "unchunked"])
def test_a_foreign_log_replays_like_a_navkf_one(tmp_path: Path, chunked: bool) -> None:
    samples = scenario()
    write_foreign(tmp_path / "foreign.mcap", samples, use_chunking=chunked)
    write_navkf(tmp_path / "own.mcap", samples)
    summary = replay_log(tmp_path / "foreign.mcap", tmp_path / "foreign.replay.mcap")
    assert summary.inputs == {"/navkf/accel": 6001, "/navkf/position": 61}
    assert "decode_error" not in summary.problem_counts
    foreign = _estimates(tmp_path / "foreign.mcap", tmp_path / "f.replay.mcap")
    own = _estimates(tmp_path / "own.mcap", tmp_path / "o.replay.mcap")
    assert len(foreign) == len(own) == 6001
    # the same numbers, bit for bit (compared as wire bytes: NaN = NaN): nothing lost in the JSON
    assert [wire.encode(e) for e in foreign] == [wire.encode(e) for e in own]
    # and the same as the samples fed in memory (no file at all)
    direct = [s for _, s in replay_samples((s.stamp_ns, s) for s in samples) if type(s) is Estimate]
    assert [wire.encode(e) for e in direct] == [wire.encode(e) for e in own]


def test_the_source_defaults_to_empty_and_is_copied_unchanged(tmp_path: Path) -> None:
    samples = scenario(2.0)
    write_foreign(tmp_path / "foreign.mcap", samples)
    with LogSource(tmp_path / "foreign.mcap") as log:
        decoded = [s for _, s in log.samples()]
    assert decoded == [s._replace(source="") for s in samples]  # values exact, source ""
    out = tmp_path / "out.mcap"
    replay_log(tmp_path / "foreign.mcap", out)
    with LogReader(out) as reader:
        first = next(data for _, _, data in reader.iter_raw(["/navkf/accel"]))
    assert json.loads(first)["temperature_c"] == 31.5  # input bytes copied as they came


def _missing_accel(s: AccelSample) -> dict[str, Any]:
    body = foreign_accel(s)
    body["accel"] = body.pop("accel_mps2")  # another tool's name for it
    return body


def test_all_messages_missing_a_key_is_a_reasoned_error(tmp_path: Path) -> None:
    samples = [s for s in scenario() if type(s) is AccelSample][:6000]
    path = tmp_path / "bad.mcap"
    write_foreign(path, samples, accel=_missing_accel)
    out = tmp_path / "out.mcap"
    expected = (
        "6000 of 6000 /navkf/accel messages refused: missing field 'accel_mps2' "
        "(first at log time 1000.000 s); no /navkf/position messages"
    )
    with pytest.raises(ReplayError) as exc:
        replay_log(path, out)
    assert str(exc.value) == f"{path}: no readable inputs: {expected}"
    assert not out.exists()
    with pytest.raises(ReplayError) as exc:
        load_log(path)  # navkf report's reader says the same
    assert expected in str(exc.value)


def test_the_cli_prints_the_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    samples = [s for s in scenario(10.0) if type(s) is AccelSample]
    path = tmp_path / "bad.mcap"
    write_foreign(path, samples, accel=_missing_accel)
    with pytest.raises(SystemExit) as exc:
        main(["replay", str(path), "-o", str(tmp_path / "out.mcap")])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert "1001 of 1001 /navkf/accel messages refused: missing field 'accel_mps2'" in err
    assert "Traceback" not in err


def test_several_reasons_are_counted_per_channel_with_their_first_offender(tmp_path: Path) -> None:
    samples = scenario(10.0)  # 1001 accel, 11 position

    def accel(s: AccelSample) -> dict[str, Any]:
        body = foreign_accel(s)
        if (s.stamp_ns - T0_NS) // 10_000_000 % 2:
            body["schema_version"] = 2  # a newer contract this reader does not know
        else:
            body["accel_mps2"] = "fast"
        return body

    def position(s: PositionFix) -> dict[str, Any]:
        body = foreign_position(s)
        del body["std_m"]
        return body

    path = tmp_path / "mixed.mcap"
    write_foreign(path, samples, accel=accel, position=position)
    with pytest.raises(ReplayError) as exc:
        replay_log(path, tmp_path / "out.mcap")
    # k = 0..1000: 501 even ("fast"), 500 odd (schema 2); the larger group first
    assert str(exc.value) == (
        f"{path}: no readable inputs: "
        "1001 of 1001 /navkf/accel messages refused: "
        "501 field 'accel_mps2' must be a number or null, got 'fast' "
        "(first at log time 1000.000 s); "
        "500 unsupported schema_version 2 (this reader: 1) (first at log time 1000.010 s); "
        "11 of 11 /navkf/position messages refused: missing field 'std_m' "
        "(first at log time 1000.000 s)"
    )


def test_partly_refused_channels_replay_and_the_report_says_what_was_read(tmp_path: Path) -> None:
    samples = scenario(10.0)

    def accel(s: AccelSample) -> dict[str, Any]:
        body = foreign_accel(s)
        if (s.stamp_ns - T0_NS) // 10_000_000 % 4 == 1:
            del body["stamp"]
        return body

    path = tmp_path / "part.mcap"
    write_foreign(path, samples, accel=accel)
    summary = replay_log(path, tmp_path / "out.mcap")
    assert summary.inputs == {"/navkf/accel": 751, "/navkf/position": 11}
    assert summary.problem_counts["decode_error.bad_stamp"] == 250
    with LogSource(path) as log:
        accepted = {"/navkf/accel": sum(1 for _ in log.samples(["/navkf/accel"]))}
        assert log.refusal_report(accepted) == (
            "250 of 1001 /navkf/accel messages refused: bad stamp None: need {'sec', 'nsec'} "
            "(first at log time 1000.010 s); no /navkf/position messages"
        )
