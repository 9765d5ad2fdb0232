"""The real-time estimator service behind ``navkf run``.

Threads and queues::

    driver threads ──put──▶ SampleBus ──get──▶ estimation loop (caller's thread)
      (one per source,      (bounded,          │ Pipeline.feed → Estimate
       never block)          drops counted)    ├─▶ Zenoh put  navkf/V/estimate (every step)
                                               ├─▶ Zenoh put  navkf/V/status   (1 Hz)
                                               ├─▶ ROS 2 (rmw_zenoh) ~/odometry, ~/accel_bias,
                                               │   ~/status ([ros2] enabled: service/ros2.py)
                                               ├─▶ LogSink queue ──▶ MCAP writer thread
                                               │   (bounded, drops counted)
                                               └─▶ LiveView queue ──▶ Foxglove WebSocket
                                                   ([foxglove], bounded, drops counted)

Every input is queued for the log *before* it is fed, with log time = the
wall-clock time the loop received it (made strictly increasing), so a replay
that feeds the log's inputs in log-time order reproduces every estimate bit for
bit — rejected inputs included. Estimates are encoded once; the same bytes go
to Zenoh and to the log.

Shutdown (:meth:`Service.request_stop`, ``duration_s``, every source ended, or
a failure): stop the sources, close the bus, process what is left on it,
publish a last status, finish the MCAP log, close Zenoh (the liveliness token
disappears). Every step is bounded in time and runs whatever the previous one
did, so the process always exits:

* an exception inside the loop (a bug: anything but the :class:`NavkfError`
  a rejected sample raises, which is counted) stops estimation. The samples
  still on the bus are logged as inputs but not fed to the failed filter; the
  last status says ``invalid`` with the error in its events; :meth:`run` then
  raises one :class:`NavkfError` naming the exception and the log;
* a log that cannot be finished (disk full...) is left valid up to its last
  chunk (``navkf log recover``); :meth:`run` raises :class:`NavkfError` after
  Zenoh is closed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from navkf.config.service import ServiceConfig
from navkf.config.toml import dump_toml
from navkf.config.zenoh import open_session
from navkf.core import wire
from navkf.core.bus import SampleBus
from navkf.core.pipeline import Pipeline
from navkf.core.samples import (
    AccelSample,
    Estimate,
    PositionFix,
    Sample,
    Status,
    Truth,
    VelocityFix,
)
from navkf.core.topics import ESTIMATE_TOPIC, INPUT_TOPICS, STATUS_TOPIC, TRUTH_TOPIC
from navkf.drivers import Driver, make_driver
from navkf.errors import ConfigError, LogError, NavkfError, TransportError
from navkf.logs import LogWriter
from navkf.service import systemd
from navkf.service.cause import StatusCause
from navkf.service.clock import SensorClock, SourceMeter
from navkf.service.foxglove import LiveView
from navkf.service.log_sink import Item, LogSink
from navkf.service.ros2 import Ros2Face, Ros2Names
from navkf.service.zenoh_io import ServiceTransport, alive_behind, alive_elsewhere

__all__ = ["STATUS_PERIOD_S", "Service", "log_path"]

log = logging.getLogger("navkf.service")

STATUS_PERIOD_S = 1.0
DUPLICATE_CHECK_S = 1.0
"""How long ``start`` waits for another daemon's liveliness token of the same vehicle."""
LOG_CLOSE_TIMEOUT_S = 10.0
"""How long shutdown waits for the log writer thread to finish the file."""
_LOG_NAME_ATTEMPTS = 100

StatusHook = Callable[[Status, Estimate | None], None]


def log_path(directory: Path, vehicle: str, now_ns: int | None = None) -> Path:
    """``<dir>/navkf-<vehicle>-<UTC yyyymmddThhmmssZ>.mcap`` (a suffix if it exists).

    Only a first guess: the file is then created exclusively and, if another
    process took the name meanwhile, the next one is tried (``Service``).
    """
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime((now_ns or time.time_ns()) / 1e9))
    path = directory / f"navkf-{vehicle}-{stamp}.mcap"
    n = 1
    while path.exists() or path.with_name(f"{path.stem}_0001.mcap").exists():
        n += 1
        path = directory / f"navkf-{vehicle}-{stamp}-{n}.mcap"
    return path


class Service:
    """Sources → bus → pipeline → Zenoh + MCAP, for one vehicle.

    ``start()`` opens everything: Zenoh, the sources, then the log (raising
    :class:`NavkfError`, with every source stopped and no log file left, if one
    of them cannot be opened); ``run()`` is the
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
        self.ros2: Ros2Face | None = None
        """The ROS 2 node on the same session (``[ros2] enabled``)."""
        self.sink: LogSink | None = None
        self.live: LiveView | None = None
        """The Foxglove live view (``[foxglove] enabled``): what the log logs, as it happens."""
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
        self.cause = StatusCause(config.pipeline.navigator)
        """Why the status word is what it is: an event on each change, the standing cause."""
        self._stop = threading.Event()
        self._last_log_ns = 0
        self._started = False
        self._finished_reported: set[str] = set()
        self._log_paths: list[Path] = []
        self.failure: BaseException | None = None
        """What stopped the estimation loop, if anything did (see :meth:`run`)."""
        self.log_problem: str | None = None
        """Why the log could not be finished, if it could not."""

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        """Open Zenoh, then the sources, then the log (a step that fails leaves no file)."""
        try:
            try:
                session = open_session(self.config.zenoh)
            except TransportError as exc:
                self._refuse_duplicate_on_port(exc)
                raise
            try:
                self._refuse_duplicate(session)
                self.transport = ServiceTransport(session, self.config.vehicle)
                if self.config.ros2.enabled:
                    self.ros2 = self._open_ros2(session)
            except BaseException:
                with contextlib.suppress(Exception):  # the error that brought us here wins
                    session.close()  # type: ignore[no-untyped-call]
                raise
            # a signal during the (slow) Zenoh open: create no log, start no source
            if not self._stop.is_set():
                if self.config.foxglove.enabled:  # before the log: a port in use leaves no file
                    self.live = self._open_live_view()
                # the sources before the log: one that cannot open (a port in use, no such
                # CAN interface) leaves no empty log. What they read meanwhile waits on the
                # bus and is logged when the loop takes it, as every input is.
                for driver in self.drivers:
                    driver.start(self.bus)
                if self.config.log.enabled:
                    self.sink = self._open_log()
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
            "navkf run: vehicle %r, sources %s, zenoh %s, log %s%s",
            self.config.vehicle,
            ", ".join(f"{d.source} ({self._driver_kinds[d.source]})" for d in self.drivers),
            listen,
            where,
            f", foxglove {self.live.url}" if self.live else "",
        )

    def _open_ros2(self, session: Any) -> Ros2Face:
        settings = self.config.ros2
        names = Ros2Names(
            settings.domain_id,
            settings.namespace,
            settings.node_name,
            settings.frame_id,
            settings.child_frame_id,
        )
        face = Ros2Face(session, names, hardware_id=self.config.vehicle)
        log.info(
            "navkf run: ROS 2 node %s on domain %d (rmw_zenoh keys): %s",
            names.node_fqn,
            names.domain_id,
            ", ".join(e.topic for e in face.endpoints),
        )
        return face

    def _refuse_duplicate(self, session: Any) -> None:
        """Another daemon publishing this vehicle's keys would interleave with ours: refuse."""
        vehicle = self.config.vehicle
        found = alive_elsewhere(session, vehicle, DUPLICATE_CHECK_S)
        if found is not None:
            raise ConfigError(
                f"vehicle {vehicle!r} is already running: another daemon holds the liveliness "
                f"token {found}; stop it or give this one another [vehicle] name"
            )

    def _refuse_duplicate_on_port(self, exc: TransportError) -> None:
        """A listen port in use: if this vehicle's daemon holds it, the duplicate's exit 2.

        Two daemons of one vehicle with the same ``listen`` collide on the port before
        they can see each other's token; asking whoever holds the port makes that the
        same refusal as :meth:`_refuse_duplicate` (else: the port error, exit 1).
        """
        zenoh = self.config.zenoh
        if "Address already in use" not in str(exc) or (
            zenoh.config_file is not None and "listen" not in zenoh.explicit
        ):
            return
        found = alive_behind(zenoh.listen, self.config.vehicle, zenoh.tls, DUPLICATE_CHECK_S)
        if found is not None:
            endpoint, token = found
            raise ConfigError(
                f"vehicle {self.config.vehicle!r} is already running: another daemon holds "
                f"the liveliness token {token} and listens on {endpoint}, this one's listen "
                "endpoint; stop it or give this one another [vehicle] name"
            ) from exc

    def _open_live_view(self) -> LiveView:
        """The log's topics (truth if ``log.truth``), served whether or not a log is written."""
        topics = [*sorted(INPUT_TOPICS), ESTIMATE_TOPIC, STATUS_TOPIC]
        if self.config.log.truth:
            topics.append(TRUTH_TOPIC)
        settings = self.config.foxglove
        return LiveView(
            settings.host, settings.port, name=f"navkf {self.config.vehicle}", topics=topics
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
        for _ in range(_LOG_NAME_ATTEMPTS):
            path = log_path(settings.dir, self.config.vehicle)
            try:
                writer = LogWriter(
                    path,
                    rotate_bytes=settings.rotate_bytes,
                    rotate_s=settings.rotate_after_s,
                    metadata=metadata,
                    exclusive=True,  # never share a file with another daemon
                    fsync=settings.fsync == "chunk",
                )
            except LogError as exc:
                if isinstance(exc.__cause__, FileExistsError):
                    continue  # taken since log_path looked: the next name
                raise
            return LogSink(writer, settings.queue_size)
        raise NavkfError(f"{settings.dir}: no free log file name for {path.name}")

    def request_stop(self) -> None:
        """Ask ``run`` to shut down (safe from a signal handler or another thread)."""
        self._stop.set()

    @property
    def log_paths(self) -> list[Path]:
        """The MCAP file(s) written (final once ``run`` has returned)."""
        return self.sink.paths if self.sink else list(self._log_paths)

    def run(self) -> None:
        """The estimation loop; shuts everything down before returning.

        Raises :class:`NavkfError` (one line for a person) after the shutdown
        if the loop failed (``failure``) or the log could not be finished
        (``log_problem``).
        """
        if not self._started:
            self.start()
        try:
            self._loop()
        except Exception as exc:
            self._note_failure(exc)
        finally:
            self._shutdown()
        problems = []
        failure = self.failure
        if failure is not None:
            problems.append(
                str(failure)
                if isinstance(failure, NavkfError)
                else f"estimation stopped by an internal error: {_describe(failure)}"
            )
        if self.log_problem is not None:
            problems.append(f"log not finished: {self.log_problem}")
        elif failure is not None and self._log_paths:
            problems.append(f"log finished: {', '.join(str(p) for p in self._log_paths)}")
        if problems:
            raise NavkfError("; ".join(problems)) from failure

    def _note_failure(self, exc: BaseException) -> None:
        """Remember what stopped estimation (the first failure only) and say it once."""
        if self.failure is None:
            self.failure = exc
            self._events.append(f"estimation stopped: {_describe(exc)}")
            # the one-line error comes from run(); the traceback is for whoever debugs it
            log.debug("estimation loop failed", exc_info=exc)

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
        """Every step bounded, every step run whatever the previous ones did."""
        systemd.notify("STOPPING=1")
        for driver in self.drivers:
            try:
                driver.stop()  # joins its thread for at most 2 s
            except Exception as exc:
                log.warning("stopping source %s: %s", driver.source, _describe(exc))
        self.bus.close()  # a straggling reader's samples are now refused and counted
        if self._started:
            self._started = False
            self._drain_bus()
            try:
                self._publish_status(time.monotonic_ns())
            except Exception as exc:
                self._note_failure(exc)
        if self.sink is not None:
            sink, self.sink = self.sink, None
            finished = sink.close(LOG_CLOSE_TIMEOUT_S)
            self._log_paths = sink.paths
            paths = ", ".join(str(p) for p in sink.paths)
            if finished:
                if self.failure is None:  # after a failure run() says it, once
                    log.info("navkf run: log finished: %s", paths)
            else:
                reason = sink.last_error or "unknown error"
                if not any(str(p) in reason for p in sink.paths):
                    reason = f"{paths}: {reason}"
                self.log_problem = (
                    f"{reason} (the file is valid up to its last chunk: `navkf log recover` "
                    "makes it a finished one)"
                )
        if self.live is not None:  # after the last status: the viewer sees it too
            live, self.live = self.live, None
            live.close()
        if self.ros2 is not None:  # its tokens go before the session closes
            ros2, self.ros2 = self.ros2, None
            try:
                ros2.close()
            except Exception as exc:
                log.warning("closing the ROS 2 node: %s", _describe(exc))
        if self.transport is not None:
            transport, self.transport = self.transport, None
            try:
                transport.close()
            except Exception as exc:
                log.warning("closing zenoh: %s", _describe(exc))

    def _drain_bus(self) -> None:
        """What the sources pushed before they stopped is accepted input: process it.

        Bounded: the bus is closed, so its backlog only shrinks. After a failure
        the backlog is logged but not fed: the failed filter would only fail again.
        """
        for _ in range(self.bus.maxsize):
            sample = self.bus.get(0)
            if sample is None:
                break
            if self.failure is None:
                try:
                    self._handle(sample)
                    continue
                except Exception as exc:  # the input was logged before it was fed
                    self._note_failure(exc)
                    continue
            self._log_input(sample)

    # -- the hot path -------------------------------------------------------------------------
    def _log_time(self) -> int:
        """Wall-clock ns, strictly increasing (a clock step back must not reorder the log)."""
        t = time.time_ns()
        if t <= self._last_log_ns:
            t = self._last_log_ns + 1
        self._last_log_ns = t
        return t

    def _log_input(self, sample: Sample) -> bool:
        """Count, meter and log one input (``False`` for a sample that is not an input)."""
        if not isinstance(sample, AccelSample | PositionFix | VelocityFix):
            if isinstance(sample, Truth):
                self.counters["truth"] += 1
                if self.config.log.truth and (self.sink is not None or self.live is not None):
                    self._record((sample, self._log_time()))
            else:
                self.counters["unexpected_samples"] += 1
            return False
        mono = time.monotonic_ns()
        recv_ns = self._log_time()
        meter = self.meters.get(sample.source)
        if meter is None:
            meter = self.meters[sample.source] = SourceMeter()
        meter.add(isinstance(sample, AccelSample), mono)
        self.clock.observe(sample.stamp_ns, mono)
        self.counters["inputs"] += 1
        self._record((sample, recv_ns))
        return True

    def _record(self, item: Item) -> None:
        """Queue one message for the log and the live view (never blocks: both drop, counted)."""
        if self.sink is not None:
            self.sink.offer(item)
        if self.live is not None:
            self.live.offer(item)

    def _handle(self, sample: Sample) -> None:
        # logged before it is fed: a replay of the log meets every input, rejected ones too
        if not self._log_input(sample):
            return
        try:
            estimate = self.pipeline.feed(sample)  # type: ignore[arg-type]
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
        if self.ros2 is not None:
            self.ros2.publish_estimate(estimate)
        self.latest = estimate
        if self.sink is not None or self.live is not None:
            self._record((ESTIMATE_TOPIC, payload, self._log_time(), estimate.stamp_ns))

    # -- status -------------------------------------------------------------------------------
    def status(self, mono_ns: int | None = None) -> Status:
        """The pipeline's status, plus the service's counters and per-source rates and ages.

        After a failure (``failure``) the status is ``invalid``, whatever the filter says.
        """
        mono = time.monotonic_ns() if mono_ns is None else mono_ns
        now_ns = self.clock.now_ns(mono)
        try:
            base = self.pipeline.status(now_ns)
        except Exception:
            if self.failure is None:
                raise
            base = Status(now_ns, "invalid", {}, None, None, None, {}, [])  # a broken filter
        counters = dict(base.counters)
        counters.update(self.counters)
        counters["bus_put"] = self.bus.put_count
        counters["bus_dropped"] = self.bus.dropped
        if self.transport is not None:
            self._events.extend(self.transport.check_routers())  # outages show in the status
            counters.update(self.transport.counters)
        if self.ros2 is not None:
            counters.update(self.ros2.counters)
        if self.sink is not None:
            counters.update(self.sink.counters())
        if self.live is not None:
            counters.update(self.live.counters())
        sources: dict[str, dict[str, Any]] = dict(base.sources)
        for name, meter in self.meters.items():
            sources[name] = meter.snapshot(mono)
        for driver in self.drivers:
            entry = sources.setdefault(driver.source, {"samples": 0})
            entry["driver"] = self._driver_kinds.get(driver.source, driver.name)
            entry["finished"] = driver.finished.is_set()
            entry.update(driver.stats())
            self._events.extend(driver.take_events())
            if entry["finished"] and driver.source not in self._finished_reported:
                self._finished_reported.add(driver.source)
                self._events.append(f"source {driver.source} ended")
        events, self._events = [*base.events, *self._events], []
        status = Status(
            base.stamp_ns,
            "invalid" if self.failure is not None else base.status,
            counters,
            base.aid_age_s,
            base.accel_age_s,
            base.nis_mean,
            sources,
            events,
        )
        # the word's cause, from the pipeline's ages and the sources' states just composed
        self.cause.filter_events(base.events, mono)
        failure = None if self.failure is None else f"estimation stopped: {_describe(self.failure)}"
        changes = self.cause.update(status, mono, failure=failure)
        return dataclasses.replace(status, events=[*events, *changes]) if changes else status

    def _publish_status(self, mono_ns: int) -> None:
        status = self.status(mono_ns)
        payload = wire.encode(status)
        if self.transport is not None:
            # a get (`navkf health`, `navkf echo` when estimates stop) also hears why, however
            # long ago the word changed: the standing cause as the answer's last event
            standing = self.cause.standing
            answer = (
                None
                if standing is None
                else wire.encode(dataclasses.replace(status, events=[*status.events, standing]))
            )
            self.transport.publish_status(payload, answer)
        if self.ros2 is not None:
            self.ros2.publish_status(status)
        if self.sink is not None or self.live is not None:
            self._record((STATUS_TOPIC, payload, self._log_time(), status.stamp_ns))
        if self.on_status is not None:
            self.on_status(status, self.latest)


def _describe(exc: BaseException) -> str:
    """``Type: message`` on one line (``str`` alone for navkf's own errors)."""
    if isinstance(exc, NavkfError):
        return str(exc)
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
