"""The simulator as a stream of bus samples, and as an MCAP log.

:func:`block_samples` turns a :class:`~navkf.sim.scenario.SimBlock` into
samples in processing order: at each stamp the accelerometer sample, then the
position aid (if one falls on that stamp), then the truth. The real-time sim
driver and :func:`write_sim_log` both use it, so a live run and a simulated
log see the same sequence.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navkf import __version__
from navkf.core.samples import AccelSample, PositionFix, Truth
from navkf.logs.info import plural
from navkf.logs.writer import LogWriter
from navkf.sim.scenario import SimBlock, SimConfig, Simulator

__all__ = [
    "CHUNK_S",
    "SCENARIO_METADATA",
    "WRITTEN_METADATA",
    "SimLogSummary",
    "block_samples",
    "scenario_metadata",
    "write_sim_log",
]

SCENARIO_METADATA = "navkf.scenario"
"""Name of the MCAP metadata record holding the scenario of a simulated log."""

WRITTEN_METADATA = "navkf.sim.written"
"""Name of the metadata record, written last, with what a simulated log actually holds."""

CHUNK_S = 1.0
"""Simulated seconds per chunk: the daemon's 1 s flush, so a cut file loses ≈ 1 s."""


def block_samples(
    block: SimBlock, source: str = "sim"
) -> Iterator[AccelSample | PositionFix | Truth]:
    """The samples of one single-trial block in processing order (accel, aid, truth per stamp)."""
    if block.accel_meas_mps2.ndim != 1:
        raise ValueError(
            f"block_samples needs a single-trial block, got shape {block.accel_meas_mps2.shape}"
        )
    # tolist(): Python ints/floats, so samples hold plain numbers (and encode fast)
    stamps = block.stamp_ns.tolist()
    meas = block.accel_meas_mps2.tolist()
    aid = block.aid_position_m.tolist()
    has_aid = np.isfinite(block.aid_position_m).tolist()
    position = block.position_m.tolist()
    velocity = block.velocity_mps.tolist()
    accel = block.accel_mps2.tolist()
    bias = block.accel_bias_mps2.tolist()
    std_m = float(block.position_std_m)
    for i, stamp in enumerate(stamps):
        yield AccelSample(stamp, meas[i], source)
        if has_aid[i]:
            yield PositionFix(stamp, aid[i], std_m, source)
        yield Truth(stamp, position[i], velocity[i], accel[i], bias[i])


def scenario_metadata(config: SimConfig, duration_s: float) -> dict[str, str]:
    """The scenario as MCAP metadata (string values; ``accel`` is JSON).

    Written first, before any message: ``requested_duration_s`` is what was
    asked for; what was actually written is the :data:`WRITTEN_METADATA` record.
    """
    fields = dataclasses.asdict(config)
    out = {k: json.dumps(v) if isinstance(v, dict) else str(v) for k, v in fields.items()}
    out["requested_duration_s"] = repr(float(duration_s))
    out["navkf_version"] = __version__
    return out


@dataclass(frozen=True, slots=True)
class SimLogSummary:
    """What :func:`write_sim_log` wrote."""

    paths: list[Path]
    duration_s: float
    """Simulated seconds actually written (last stamp; t = 0 included)."""
    topic_counts: dict[str, int]
    bytes_written: int
    elapsed_s: float
    requested_s: float
    stopped: bool = False
    """Stopped early by ``stop()`` (the file is still finished and valid)."""

    @property
    def messages(self) -> int:
        return sum(self.topic_counts.values())

    def describe(self) -> str:
        counts = ", ".join(f"{n} {t.rsplit('/', 1)[-1]}" for t, n in self.topic_counts.items())
        where = str(self.paths[0]) if len(self.paths) == 1 else f"{len(self.paths)} files"
        simulated = f"{self.duration_s:g} s simulated"
        if self.stopped:
            simulated = f"stopped after {self.duration_s:g} of {self.requested_s:g} s simulated"
        return (
            f"wrote {where}: {simulated}, {counts or 'nothing'} "
            f"({plural(self.messages, 'message')}, {self.bytes_written / 1e6:.2f} MB) "
            f"in {self.elapsed_s:.2f} s"
        )


def write_sim_log(
    path: str | os.PathLike[str],
    duration_s: float,
    config: SimConfig | None = None,
    *,
    source: str = "sim",
    block_s: float = CHUNK_S,
    stop: Callable[[], bool] | None = None,
    progress: Callable[[float], None] | None = None,
    **writer_options: Any,
) -> SimLogSummary:
    """Simulate ``duration_s`` seconds (t = 0 included) to an MCAP log.

    Writes the accel, position and truth channels with log time = stamp, the
    scenario as the ``navkf.scenario`` metadata record first and, last, the
    :data:`WRITTEN_METADATA` record (``duration_s`` actually written,
    ``accel_samples``, ``complete``). The simulation is drawn ``block_s``
    simulated seconds at a time and each block is closed as its own chunk
    (default 1 s, like the daemon's 1 s flush), so memory stays bounded and a
    truncated file loses about one second. ``stop()`` is asked before each
    block: when true the file is finished there (``stopped``).
    ``progress(simulated_s)`` is called after each block. Extra keyword
    arguments go to :class:`~navkf.logs.LogWriter`.
    """
    if not (duration_s >= 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
    if not (block_s > 0 and math.isfinite(block_s)):
        raise ValueError(f"block_s must be finite and > 0, got {block_s!r}")
    config = config or SimConfig()
    if config.trials != 1:
        raise ValueError("a log holds one trial: config.trials must be 1")
    sim = Simulator(config)
    total = round(duration_s * config.rate_hz) + 1
    per_block = max(1, round(block_s * config.rate_hz))
    metadata = {SCENARIO_METADATA: scenario_metadata(config, duration_s)}
    started = time.perf_counter()
    writer = LogWriter(path, metadata=metadata, **writer_options)
    done = 0
    stopped = False
    with writer:
        while done < total:
            if stop is not None and stop():
                stopped = True
                break
            n = min(per_block, total - done)
            for sample in block_samples(sim.generate(n), source):
                writer.write(sample)
            writer.flush()  # one chunk per block: log-time chunking, not wall time
            done += n
            if progress is not None:
                progress((done - 1) / config.rate_hz)
        written_s = max(done - 1, 0) / config.rate_hz
        writer.add_metadata(
            WRITTEN_METADATA,
            {
                "duration_s": repr(written_s),
                "accel_samples": str(done),
                "complete": "true" if done == total else "false",
            },
        )
    return SimLogSummary(
        list(writer.paths),
        written_s,
        dict(writer.topic_counts),
        writer.counters["bytes"],
        time.perf_counter() - started,
        float(duration_s),
        stopped,
    )
