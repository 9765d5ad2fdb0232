"""The ``mcap`` driver and its LogSource generator, on real MCAP files."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from navkf.core import wire
from navkf.core.bus import SampleBus
from navkf.core.samples import AccelSample, PositionFix, Sample, Truth
from navkf.core.topics import INPUT_TOPICS
from navkf.drivers import DRIVERS, driver_class, make_driver
from navkf.drivers.mcap_source import McapDriver
from navkf.errors import ConfigError, LogError
from navkf.logs import LogWriter
from navkf.logs.source import LogSource
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples, write_sim_log


def sim_log(path: Path, duration_s: float, seed: int = 0) -> list[Sample]:
    """Write a sim log; return the simulator's own stream (the oracle)."""
    write_sim_log(path, duration_s, SimConfig(seed=seed))
    return list(block_samples(simulate(duration_s, SimConfig(seed=seed))))


def encoded(items: list[Sample]) -> list[bytes]:
    return [wire.encode(s) for s in items]


def test_registered_as_mcap() -> None:
    assert DRIVERS["mcap"] == ("navkf.drivers.mcap_source", "McapDriver")
    assert driver_class("mcap") is McapDriver


def test_log_source_yields_inputs_in_log_time_order(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    oracle = sim_log(path, 5.0, seed=9)
    with LogSource(path) as log:
        got = list(log.samples())
        assert log.problem_counts() == {}
    inputs = [s for s in oracle if isinstance(s, AccelSample | PositionFix)]
    assert encoded([s for _, s in got]) == encoded(inputs)
    times = [t for t, _ in got]
    assert times == sorted(times) and times == [s.stamp_ns for s in inputs]


def test_log_source_copies_undecoded_topics(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    oracle = sim_log(path, 1.0)
    with LogSource(path) as log:
        records = list(log.records({*INPUT_TOPICS, "/navkf/truth"}, decode=INPUT_TOPICS))
    truth = [r for r in records if r[1] == "/navkf/truth"]
    assert all(r[3] is None for r in truth)  # not decoded...
    # ...and their bytes are what the simulator's truth encodes to
    assert [r[2] for r in truth] == encoded([s for s in oracle if isinstance(s, Truth)])
    assert len(truth) == 101


def test_log_without_inputs(tmp_path: Path) -> None:
    path = tmp_path / "truth.mcap"
    with LogWriter(path) as writer:
        writer.write(Truth(0, 0.0, 0.0, 0.0, 0.0))
    with LogSource(path) as log, pytest.raises(LogError, match=r"found: /navkf/truth"):
        log.require_inputs()


def test_driver_options_are_checked(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not a readable file"):
        make_driver("mcap", path=str(tmp_path / "missing.mcap"))
    path = tmp_path / "sim.mcap"
    sim_log(path, 1.0)
    with pytest.raises(ConfigError, match="speed"):
        make_driver("mcap", path=str(path), speed=-1.0)
    # the range of navkf.config.ranges: 0 (unpaced) .. 1e6; inf is no "never" here
    for bad in (1e6 * (1 + 1e-9), math.inf, math.nan):
        with pytest.raises(ConfigError) as info:
            make_driver("mcap", source="m", path=str(path), speed=bad)
        assert info.value.problems == [
            f"sources.m.speed: must be >= 0 and <= 1e+06 × recorded, got {bad:g}"
        ]
    assert make_driver("mcap", path=str(path), speed=1e6).effective_options()["speed"] == 1e6
    with pytest.raises(ConfigError, match=r"sped: unknown key \(known: path, speed, truth\)"):
        make_driver("mcap", path=str(path), sped=2.0)
    with pytest.raises(ConfigError, match=r"path: required"):
        make_driver("mcap")
    assert make_driver("mcap", path=str(path)).effective_options() == {
        "path": str(path),
        "speed": 1.0,
        "truth": True,
    }


def run_driver(driver: McapDriver, limit_s: float = 30.0) -> tuple[list[Sample], float]:
    bus = SampleBus(maxsize=100_000)
    started = time.monotonic()
    driver.start(bus)
    assert driver.finished.wait(limit_s), "driver did not finish"
    elapsed = time.monotonic() - started
    driver.stop()
    bus.close()
    return list(bus.drain(timeout_s=0.01)), elapsed


def test_driver_unpaced_plays_every_sample_in_order(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    oracle = sim_log(path, 10.0, seed=1)
    driver = make_driver("mcap", source="log", path=str(path), speed=0.0)
    assert isinstance(driver, McapDriver)
    got, _ = run_driver(driver)
    assert encoded(got) == encoded(oracle)  # inputs and truth, in processing order
    assert driver.counters["decoded"] == driver.counters["received"] == len(oracle)
    assert driver.counters["dropped"] == 0


def test_driver_paced_never_runs_ahead_of_the_log(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    oracle = sim_log(path, 2.0, seed=1)
    driver = make_driver("mcap", path=str(path), speed=10.0, truth=False)
    assert isinstance(driver, McapDriver)
    got, elapsed = run_driver(driver)
    assert encoded(got) == encoded([s for s in oracle if not isinstance(s, Truth)])
    # absolute deadlines: the last sample (2 s of log at 10x) cannot be released before 0.2 s
    assert elapsed >= 0.2


def test_driver_counts_undecodable_messages(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    with LogWriter(path) as writer:
        for k in range(10):
            if k == 3:
                writer.write_raw("/navkf/accel", b"[1, 2]", k, k)
            else:
                writer.write(AccelSample(k, 0.5, "t"), k)
    driver = make_driver("mcap", path=str(path), speed=0.0)
    got, _ = run_driver(driver)
    assert len(got) == 9
    assert driver.stats()["rejected_by_reason"] == {"decode_error": 1}


def test_driver_open_fails_cleanly_on_a_non_mcap(tmp_path: Path) -> None:
    from navkf.errors import DriverError

    path = tmp_path / "text.mcap"
    path.write_text("plain text\n")
    driver = make_driver("mcap", path=str(path))
    with pytest.raises(DriverError, match="not an MCAP"):
        driver.start(SampleBus())
