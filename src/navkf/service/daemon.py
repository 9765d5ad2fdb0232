"""The real-time estimator service behind ``navkf run``.

Threads and queues::

    driver threads ──put──▶ SampleBus ──get──▶ estimation loop (caller's thread)
      (one per source,      (bounded,          │ Pipeline.feed → Estimate
       never block)          drops counted)    ├─▶ Zenoh put  navkf/V/estimate (every step)
                                               ├─▶ Zenoh put  navkf/V/status   (1 Hz)
                                               └─▶ LogSink queue ──▶ MCAP writer thread
                                                   (bounded, drops counted)

Every input is queued for the log *before* it is fed, with log time = the
wall-clock time the loop received it (made strictly increasing), so a replay
that feeds the log's inputs in log-time order reproduces every estimate bit for
bit — rejected inputs included. Estimates are encoded once; the same bytes go
to Zenoh and to the log.

Shutdown (:meth:`Service.request_stop`, e.g. from SIGTERM): stop the sources,
process what is left on the bus, publish a last status, finish the MCAP log,
close Zenoh (the liveliness token disappears).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from navkf import wire
from navkf.bus import SampleBus
from navkf.drivers import Driver, make_driver
from navkf.errors import NavkfError
from navkf.logs import LogWriter
from navkf.pipeline import Pipeline
from navkf.samples import AccelSample, Estimate, PositionFix, Sample, Status, Truth
from navkf.service import systemd
from navkf.service.clock import SensorClock, SourceMeter
from navkf.service.config import ServiceConfig, dump_toml
from navkf.service.log_sink import LogSink
from navkf.service.zenoh_io import ServiceTransport, open_session

__all__ = ["STATUS_PERIOD_S", "Service", "log_path"]

log = logging.getLogger("navkf.service")

STATUS_PERIOD_S = 1.0
_TOPIC_ESTIMATE = "/navkf/estimate"
_TOPIC_STATUS = "/navkf/status"

StatusHook = Callable[[Status, Estimate | None], None]


def log_path(directory: Path, vehicle: str, now_ns: int | None = None) -> Path:
    """``<dir>/navkf-<vehicle>-<UTC yyyymmddThhmmssZ>.mcap`` (a suffix if it exists)."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime((now_ns or time.time_ns()) / 1e9))
    path = directory / f"navkf-{vehicle}-{stamp}.mcap"
    n = 1
    while path.exists() or path.with_name(f"{path.stem}_0001.mcap").exists():
        n += 1
        path = directory / f"navkf-{vehicle}-{stamp}-{n}.mcap"
    return path


class Service:
    """Sources → bus → pipeline → Zenoh + MCAP, for one vehicle.

    ``start()`` opens everything (raising :class:`NavkfError` before any
    source runs if Zenoh or the log cannot be opened); ``run()`` is the
    estimation loop and returns after ``request_stop()``, ``duration_s``, or
    when every source has ended; it always shuts down cleanly.
    """

    def __init__(self, config: ServiceConfig, *, on_status: StatusHook | None = None) -> None:
        self.config = config
        self.on_status = on_status
        self.bus = SampleBus(config.bus_size)
        self.drivers: list[Driver] = [
            make_driver(spec.driver, source=spec.name, **spec.options) for spec in config.sources
        ]
        self._driver_kinds = {spec.name: spec.driver for spec in config.sources}
        self.pipeline = Pipeline(config.pipeline)
        self.transport: ServiceTransport | None = None
        self.sink: LogSink | None = None
        self.latest: Estimate | None = None
        self.counters: dict[str, int] = {
            "inputs": 0,
            "truth": 0,
            "feed_errors": 0,
            "unexpected_samples": 0,
        }
        self.clock = SensorClock()
        self.meters: dict[str, SourceMeter] = {}
        self._events: list[str] = []
        self._stop = threading.Event()
        self._last_log_ns = 0
        self._started = False
        self._finished_reported: set[str] = set()
        self._log_paths: list[Path] = []

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Open Zenoh and the log, then start the sources."""
        try:
            session = open_session(self.config.zenoh)
            self.transport = ServiceTransport(session, self.config.vehicle)
            # a signal during the (slow) Zenoh open: create no log, start no source
            if not self._stop.is_set():
                if self.config.log.enabled:
                    self.sink = self._open_log()
                for driver in self.drivers:
                    driver.start(self.bus)
        except BaseException:
            self._shutdown()
            raise
        self._started = True
        systemd.notify("READY=1")
        where = ", ".join(str(p) for p in self.sink.paths) if self.sink else "off"
        zenoh = self.config.zenoh
        if zenoh.config_file is not None and "listen" not in zenoh.explicit:
            listen = f"(listen from {zenoh.config_file})"
        else:
            listen = ", ".join(zenoh.listen) or "(listening on nothing)"
        log.info(
            "navkf run: vehicle %r, sources %s, zenoh %s, log %s",
            self.config.vehicle,
            ", ".join(f"{d.source} ({self._driver_kinds[d.source]})" for d in self.drivers),
            listen,
            where,
        )

    def _open_log(self) -> LogSink:
        settings = self.config.log
        try:
            settings.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise NavkfError(f"cannot create log folder {settings.dir}: {exc.strerror}") from exc
        metadata = {
            "navkf.service": {
                "vehicle": self.config.vehicle,
                "config_toml": dump_toml(self.config.table),
            }
        }
        writer = LogWriter(
            log_path(settings.dir, self.config.vehicle),
            rotate_bytes=round(settings.rotate_mb * 1e6) or None,
            rotate_s=settings.rotate_s or None,
            metadata=metadata,
        )
        return LogSink(writer, settings.queue_size)

    def request_stop(self) -> None:
        """Ask ``run`` to shut down (safe from a signal handler or another thread)."""
        self._stop.set()

    @property
    def log_paths(self) -> list[Path]:
        """The MCAP file(s) written (final once ``run`` has returned)."""
        return self.sink.paths if self.sink else list(self._log_paths)

    def run(self) -> None:
        """The estimation loop; shuts everything down before returning."""
        if not self._started:
            self.start()
        try:
            self._loop()
        finally:
            self._shutdown()

    def _loop(self) -> None:
        period_ns = round(STATUS_PERIOD_S * 1e9)
        start = time.monotonic_ns()
        next_status = start + period_ns
        deadline = (
            None if self.config.duration_s is None else start + round(self.config.duration_s * 1e9)
        )
        watchdog = systemd.watchdog_interval_s()
        watchdog_ns = None if watchdog is None else max(round(watchdog * 1e9), 1)
        next_watchdog = start
        bus, stop, drivers = self.bus, self._stop, self.drivers
        while not stop.is_set():
            now = time.monotonic_ns()
            wait_ns = min(next_status - now, 100_000_000)
            sample = bus.get(max(wait_ns, 0) * 1e-9)
            if sample is not None:
                self._handle(sample)
            now = time.monotonic_ns()
            if now >= next_status:
                self._publish_status(now)
                next_status += period_ns
                if next_status <= now:  # after a stall: one status, then back to 1 Hz
                    next_status = now + period_ns
            if watchdog_ns is not None and now >= next_watchdog:
                systemd.notify("WATCHDOG=1")  # from this loop: a stalled loop misses it
                next_watchdog = now + watchdog_ns
            if deadline is not None and now >= deadline:
                log.info("navkf run: --duration reached, stopping")
                break
            if sample is None and all(d.finished.is_set() for d in drivers) and not bus.qsize():
                log.info("navkf run: every source has ended, stopping")
                break
        else:
            log.info("navkf run: stop requested, shutting down")

    def _shutdown(self) -> None:
        systemd.notify("STOPPING=1")
        for driver in self.drivers:
            try:
                driver.stop()
            except NavkfError as exc:
                log.warning("stopping source %s: %s", driver.source, exc)
        if self._started:
            # what the sources pushed before they stopped is accepted input: process it
            # (bounded: the bus holds at most bus_size samples)
            for _ in range(self.config.bus_size):
                sample = self.bus.get(0)
                if sample is None:
                    break
                self._handle(sample)
            self._publish_status(time.monotonic_ns())
            self._started = False
        self.bus.close()
        if self.sink is not None:
            sink, self.sink = self.sink, None
            try:
                sink.close()
            finally:
                self._log_paths = sink.paths
            log.info("navkf run: log finished: %s", ", ".join(str(p) for p in sink.paths))
        if self.transport is not None:
            transport, self.transport = self.transport, None
            transport.close()

    # -- the hot path -------------------------------------------------------------------------
    def _log_time(self) -> int:
        """Wall-clock ns, strictly increasing (a clock step back must not reorder the log)."""
        t = time.time_ns()
        if t <= self._last_log_ns:
            t = self._last_log_ns + 1
        self._last_log_ns = t
        return t

    def _handle(self, sample: Sample) -> None:
        sink = self.sink
        if isinstance(sample, AccelSample | PositionFix):
            mono = time.monotonic_ns()
            recv_ns = self._log_time()
            meter = self.meters.get(sample.source)
            if meter is None:
                meter = self.meters[sample.source] = SourceMeter()
            meter.add(isinstance(sample, AccelSample), mono)
            self.clock.observe(sample.stamp_ns, mono)
            self.counters["inputs"] += 1
            if sink is not None:
                sink.offer((sample, recv_ns))
            try:
                estimate = self.pipeline.feed(sample)
            except NavkfError as exc:
                self.counters["feed_errors"] += 1
                if self.counters["feed_errors"] == 1:
                    log.warning("pipeline rejected a sample with an error: %s", exc)
                return
            if estimate is None:
                return
            payload = wire.encode(estimate)
            if self.transport is not None:
                self.transport.publish_estimate(payload)
            self.latest = estimate
            if sink is not None:
                sink.offer((_TOPIC_ESTIMATE, payload, self._log_time(), estimate.stamp_ns))
        elif isinstance(sample, Truth):
            self.counters["truth"] += 1
            if sink is not None and self.config.log.truth:
                sink.offer((sample, self._log_time()))
        else:
            self.counters["unexpected_samples"] += 1

    # -- status -------------------------------------------------------------------------------
    def status(self, mono_ns: int | None = None) -> Status:
        """The pipeline's status, plus the service's counters and per-source rates and ages."""
        mono = time.monotonic_ns() if mono_ns is None else mono_ns
        base = self.pipeline.status(self.clock.now_ns(mono))
        counters = dict(base.counters)
        counters.update(self.counters)
        counters["bus_put"] = self.bus.put_count
        counters["bus_dropped"] = self.bus.dropped
        if self.transport is not None:
            counters.update(self.transport.counters)
        if self.sink is not None:
            counters.update(self.sink.counters())
        sources: dict[str, dict[str, Any]] = dict(base.sources)
        for name, meter in self.meters.items():
            sources[name] = meter.snapshot(mono)
        for driver in self.drivers:
            entry = sources.setdefault(driver.source, {"samples": 0})
            entry["driver"] = self._driver_kinds.get(driver.source, driver.name)
            entry["finished"] = driver.finished.is_set()
            entry.update(driver.stats())
            if entry["finished"] and driver.source not in self._finished_reported:
                self._finished_reported.add(driver.source)
                self._events.append(f"source {driver.source} ended")
        events, self._events = [*base.events, *self._events], []
        return Status(
            base.stamp_ns,
            base.status,
            counters,
            base.aid_age_s,
            base.accel_age_s,
            base.nis_mean,
            sources,
            events,
        )

    def _publish_status(self, mono_ns: int) -> None:
        status = self.status(mono_ns)
        payload = wire.encode(status)
        if self.transport is not None:
            self.transport.publish_status(payload)
        if self.sink is not None:
            self.sink.offer((_TOPIC_STATUS, payload, self._log_time(), status.stamp_ns))
        if self.on_status is not None:
            self.on_status(status, self.latest)
