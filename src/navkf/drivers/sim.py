"""The built-in simulator as a real-time source (driver ``"sim"``).

Draws the seed's scenario from :class:`navkf.sim.Simulator` one block (1 s) at
a time and pushes each sample onto the bus when its time has come on the
monotonic clock: accelerometer and truth at their stamp, each position fix
``aid_latency_s`` later (a delayed aid arrives after newer accelerometer
samples, as from a real GNSS receiver). Same options and seed, same samples:
the stream equals :func:`navkf.sim.stream.block_samples` of
:func:`navkf.sim.simulate`, stamps shifted by the epoch.

The next block is drawn (≈ 1 ms of Python holding the GIL) half a period
before a sample is due, when the estimation loop is idle: drawn right after
a push it delayed that sample's estimate once a second, i.e. the p99.

``epoch = "wall"`` (default) stamps sample *k* with the wall-clock time
(``time.time_ns``) at which sample 0 was due plus *k* periods, so live
estimates carry real time; ``"zero"`` keeps the simulator's t = 0.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

from navkf.config.ranges import check_fields
from navkf.config.tables import build
from navkf.core.samples import PositionFix, Sample, Truth
from navkf.drivers.base import Driver
from navkf.errors import ConfigError
from navkf.estimator.model import AccelErrorModel
from navkf.sim import SimConfig, Simulator
from navkf.sim.stream import block_samples

__all__ = ["SimDriver", "SimOptions"]

_MAX_WAIT_NS = 50_000_000  # poll() blocks at most this long so stop() is prompt


@dataclass(frozen=True, slots=True)
class SimOptions:
    """Options of the ``sim`` driver (the ``[sources.<name>]`` table)."""

    profile: str = "sinusoid"
    seed: int = 0
    rate_hz: float = 100.0
    aid_rate_hz: float = 1.0
    position_std_m: float = 2.5
    vrw_mg_per_rthz: float = 1.0
    bias_instability_mg: float = 7.0
    bias_tau_s: float = 6.0
    duration_s: float | None = None  # None (or inf): run until stopped
    aid_latency_s: float = 0.0
    epoch: Literal["wall", "zero"] = "wall"
    truth: bool = True

    def __post_init__(self) -> None:
        check_fields(self)  # ranges: navkf.config.ranges.RANGES (duration_s inf = forever)

    def sim_config(self) -> SimConfig:
        return SimConfig(
            profile=self.profile,
            rate_hz=self.rate_hz,
            aid_rate_hz=self.aid_rate_hz,
            accel=AccelErrorModel.from_datasheet(
                self.vrw_mg_per_rthz, self.bias_instability_mg, self.bias_tau_s
            ),
            position_std_m=self.position_std_m,
            seed=self.seed,
        )


class SimDriver(Driver):
    """Real-time simulator source; options are the fields of :class:`SimOptions`."""

    name: ClassVar[str] = "sim"
    idle_sleep_s: ClassVar[float] = 0.0  # poll() sleeps until the next sample is due

    def __init__(self, *, source: str | None = None, **options: Any) -> None:
        super().__init__(source=source)
        problems: list[str] = []
        opts = build(SimOptions, options, f"sources.{self.source}", problems)
        sim_config = None
        if opts is not None:
            try:
                sim_config = opts.sim_config()
            except ValueError as exc:
                problems.append(f"sources.{self.source}: {exc}")
        if problems or opts is None or sim_config is None:
            raise ConfigError(problems)
        self.sim_options = opts
        self.sim_config = sim_config
        self._simulator = Simulator(sim_config)
        duration_s = opts.duration_s
        forever = duration_s is None or math.isinf(duration_s)
        self._total = None if duration_s is None or forever else round(duration_s * opts.rate_hz)
        self._block_n = max(1, round(opts.rate_hz))
        self._next_k = 0
        self._period_ns = sim_config.period_ns
        self._latency_ns = round(opts.aid_latency_s * 1e9)
        self._heap: list[tuple[int, int, Sample]] = []
        self._order = 0
        self._t0_mono_ns = 0
        self._epoch_ns = 0

    def effective_options(self) -> dict[str, Any]:
        """Every option with its value (defaults included; unset ``duration_s`` left out)."""
        values = {f.name: getattr(self.sim_options, f.name) for f in dataclasses.fields(SimOptions)}
        return {k: v for k, v in values.items() if v is not None}

    def open(self) -> None:
        self._t0_mono_ns = time.monotonic_ns()
        self._epoch_ns = time.time_ns() if self.sim_options.epoch == "wall" else 0

    @property
    def _exhausted(self) -> bool:
        return self._total is not None and self._next_k >= self._total

    def _refill(self) -> None:
        """Draw the next block; its samples get due times relative to sample 0."""
        n = self._block_n if self._total is None else min(self._block_n, self._total - self._next_k)
        block = self._simulator.generate(n)
        self._next_k += n
        for sample in block_samples(block, self.source):
            if not self.sim_options.truth and isinstance(sample, Truth):
                continue
            due = sample.stamp_ns + (self._latency_ns if isinstance(sample, PositionFix) else 0)
            if self._epoch_ns:
                sample = sample._replace(stamp_ns=sample.stamp_ns + self._epoch_ns)
            heapq.heappush(self._heap, (due, self._order, sample))
            self._order += 1

    def _sleep_until(self, due_ns: int) -> int:
        """Sleep (at most ``_MAX_WAIT_NS``) until ``due_ns`` after start; elapsed ns."""
        wait = due_ns - (time.monotonic_ns() - self._t0_mono_ns)
        if wait > 0:
            time.sleep(min(wait, _MAX_WAIT_NS) * 1e-9)
        return time.monotonic_ns() - self._t0_mono_ns

    def poll(self) -> Iterable[Sample] | None:
        heap = self._heap
        # Must refill: a later block may hold samples due before the next one queued
        # (a delayed aid). Prefetch: draw the next block (≈ 1 ms holding the GIL) half
        # a period before a sample is due, when the estimation loop is idle, rather
        # than right after a push when it is busy with that sample.
        while not self._exhausted and (not heap or heap[0][0] >= self._next_k * self._period_ns):
            self._refill()
        if not heap:
            return None
        if not self._exhausted and len(heap) < self._block_n // 2:
            self._sleep_until(heap[0][0] - self._period_ns // 2)
            self._refill()
        elapsed = self._sleep_until(heap[0][0])
        out: list[Sample] = []
        while heap and heap[0][0] <= elapsed:
            out.append(heapq.heappop(heap)[2])
        self.counters["received"] += len(out)
        return out
