"""The daemon's :class:`~navkf.service.daemon.Service` in-process, checked by value.

Real Zenoh sessions on TCP loopback (127.0.0.1, a free port, no multicast scouting: navkf's
default session config), real MCAP files read back with navkf's reader; where a test needs
to see exactly what the service hands on, a recording stand-in takes the place of the
transport, the log sink, the live view or the ROS 2 node. Every wait is bounded, every
service is shut down and every thread joined by the ``make`` fixture (function-scoped: the
mutation run's mutant switch must reach each test). Timing is never asserted.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import re
import threading
import time
import types
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, ClassVar, cast

import pytest

from navkf.config.service import Overrides, ServiceConfig, load_config
from navkf.config.toml import dump_toml
from navkf.config.zenoh import TlsFiles, ZenohSettings, open_session
from navkf.core import wire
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
from navkf.core.topics import (
    ACCEL_TOPIC,
    ESTIMATE_TOPIC,
    POSITION_TOPIC,
    STATUS_TOPIC,
    TRUTH_TOPIC,
    VELOCITY_TOPIC,
)
from navkf.drivers.base import Driver
from navkf.errors import ConfigError, DriverError, LogError, NavkfError, SampleError, TransportError
from navkf.logs import LogReader
from navkf.service import daemon as daemon_module
from navkf.service import systemd
from navkf.service.daemon import Service, _describe, log_path
from navkf.service.foxglove import LiveView
from navkf.service.log_sink import Item, LogSink
from navkf.service.ros2 import Ros2Face, Ros2Names
from navkf.service.zenoh_io import ServiceTransport, alive_elsewhere
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples
from tests.conftest import free_port
from tests.service._sessions import recorded_sessions

VEHICLE = "svc"
LOGGER = "navkf.service"
JOIN_S = 10.0
"""The most any test waits for a service thread (a bound, never an expectation)."""


# -- building blocks ----------------------------------------------------------------------------


def _burst(duration_s: float = 0.5) -> list[Sample]:
    """A seeded simulator run: accelerometer samples, position fixes and truth."""
    return list(block_samples(simulate(duration_s, SimConfig(seed=7))))


def _inputs(samples: Iterable[Any]) -> list[Any]:
    return [s for s in samples if isinstance(s, AccelSample | PositionFix | VelocityFix)]


class BurstDriver(Driver):
    """Pushes a fixed list of samples at once, then ends."""

    name: ClassVar[str] = "burst"

    def __init__(self, samples: list[Sample], source: str = "sim") -> None:
        super().__init__(source=source)
        self._samples: list[Sample] | None = samples

    def poll(self) -> Iterable[Sample] | None:
        samples, self._samples = self._samples, None
        return samples


class IdleDriver(Driver):
    """Never produces anything and never ends (until stopped)."""

    name: ClassVar[str] = "idle"
    idle_sleep_s: ClassVar[float] = 0.005

    def __init__(self, source: str = "sim") -> None:
        super().__init__(source=source)
        self.opened_with: dict[str, Any] = {}
        self.on_open: Callable[[], None] | None = None

    def open(self) -> None:
        if self.on_open is not None:
            self.on_open()

    def poll(self) -> Iterable[Sample] | None:
        return []


class EventDriver(IdleDriver):
    """Has one status event to give, once."""

    name: ClassVar[str] = "eventful"

    def __init__(self, source: str) -> None:
        super().__init__(source=source)
        self._pending = ["the eventful source says hello"]
        self.counters["decoded"] = 4
        self.last_error = "a last error"

    def take_events(self) -> list[str]:
        events, self._pending = self._pending, []
        return events


class FailingPipeline(Pipeline):
    """The real pipeline, except that its ``fail_at``-th feed (and every later one) raises."""

    def __init__(self, config: Any, fail_at: int, error: Callable[[], Exception]) -> None:
        super().__init__(config)
        self.fail_at = fail_at
        self.error = error
        self.calls = 0

    def feed(self, sample: Any) -> Estimate | None:
        self.calls += 1
        if self.calls >= self.fail_at:
            raise self.error()
        return super().feed(sample)


class BrokenStatusPipeline(Pipeline):
    def status(self, now_ns: int) -> Status:
        raise ZeroDivisionError("the filter cannot say")


class FakeTransport:
    """Records what the service publishes."""

    def __init__(self, events: list[str] | None = None) -> None:
        self.estimates: list[bytes] = []
        self.statuses: list[tuple[bytes, bytes | None]] = []
        self.counters = {"zenoh_fake_counter": 11}
        self._events = list(events or [])
        self.closed = 0

    def publish_estimate(self, payload: bytes) -> None:
        self.estimates.append(payload)

    def publish_status(self, payload: bytes, answer: bytes | None = None) -> None:
        self.statuses.append((payload, answer))

    def check_routers(self) -> list[str]:
        events, self._events = self._events, []
        return events

    def close(self) -> None:
        self.closed += 1


class Recorder:
    """A log sink or live view that keeps what it is offered."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.items: list[Item] = []
        self.closes: list[float | None] = []
        self.paths: list[Path] = []
        self.last_error = ""
        self.url = "ws://127.0.0.1:1"

    def offer(self, item: Item) -> bool:
        self.items.append(item)
        return True

    def counters(self) -> dict[str, int]:
        return {f"{self.prefix}_offered": len(self.items)}

    def close(self, timeout_s: float | None = None) -> bool:
        self.closes.append(timeout_s)
        return True


class FakeRos2:
    """Records what the service gives its ROS 2 face."""

    def __init__(self) -> None:
        self.estimates: list[Estimate] = []
        self.statuses: list[Status] = []
        self.counters = {"ros2_fake_counter": 5}
        self.closed = 0

    def publish_estimate(self, estimate: Estimate) -> None:
        self.estimates.append(estimate)

    def publish_status(self, status: Status) -> None:
        self.statuses.append(status)

    def close(self) -> None:
        self.closed += 1


def _write_config(
    tmp_path: Path,
    *,
    port: int | None = None,
    log: str = "",
    sections: str = "",
    connect: tuple[str, ...] = (),
    vehicle: str = VEHICLE,
    sources: tuple[str, ...] = ("sim",),
    log_dir: Path | None = None,
    overrides: Overrides | None = None,
) -> ServiceConfig:
    port = free_port() if port is None else port
    folder = tmp_path / "logs" if log_dir is None else log_dir
    connects = ", ".join(f'"{c}"' for c in connect)
    tables = "\n".join(f'[sources.{name}]\ndriver = "sim"' for name in sources)
    text = f"""
[vehicle]
name = "{vehicle}"
{tables}
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
connect = [{connects}]
[log]
dir = "{folder}"
{log}
{sections}
"""
    path = tmp_path / f"navkf-{len(list(tmp_path.glob('navkf-*.toml')))}.toml"
    path.write_text(text, encoding="utf-8")
    return load_config(path, overrides)


class Runner:
    """``service.run()`` in a thread; ``finish`` joins it (bounded) and re-raises."""

    def __init__(self, service: Service) -> None:
        self.service = service
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="test-service", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.service.run()
        except BaseException as exc:
            self.error = exc

    def finish(self, stop: bool = True) -> BaseException | None:
        if stop:
            self.service.request_stop()
        self.thread.join(JOIN_S)
        assert not self.thread.is_alive(), "the service did not shut down"
        return self.error


Make = Callable[..., Service]


@pytest.fixture
def make(tmp_path: Path) -> Iterator[Make]:
    """Services built from a config; each one stopped and shut down afterwards."""
    made: list[Service] = []
    runners: list[Runner] = []

    def factory(
        *,
        drivers: list[Driver] | None = None,
        on_status: Callable[[Status, Estimate | None], None] | None = None,
        **options: Any,
    ) -> Service:
        service = Service(_write_config(tmp_path, **options), on_status=on_status)
        if drivers is not None:
            service.drivers = drivers
        made.append(service)
        return service

    factory.runners = runners  # type: ignore[attr-defined]
    try:
        yield factory
    finally:
        for service in made:
            service.request_stop()
        for runner in runners:
            if runner.thread.is_alive():  # stuck (in a bus.get without a bound): wake it
                runner.thread.join(1.0)
                runner.service.bus.close()
            runner.thread.join(JOIN_S)
        for service in made:
            with contextlib.suppress(Exception):
                service._shutdown()


def _runner(make: Make, service: Service) -> Runner:
    runner = Runner(service)
    make.runners.append(runner)  # type: ignore[attr-defined]
    return runner


def _attach(
    service: Service,
    *,
    transport: FakeTransport | None = None,
    sink: Recorder | None = None,
    live: Recorder | None = None,
    ros2: FakeRos2 | None = None,
) -> None:
    service.transport = cast(ServiceTransport | None, transport)
    service.sink = cast(LogSink | None, sink)
    service.live = cast(LiveView | None, live)
    service.ros2 = cast(Ros2Face | None, ros2)


def _read_log(path: Path) -> tuple[list[Any], list[Any]]:
    """``(samples, raw messages)`` of a finished log."""
    with LogReader(path) as reader:
        assert reader.finished, f"{path} not finished"
        assert not reader.problems, reader.problems
        samples = [sample for _, sample in reader.iter_samples()]
        raw = list(reader.iter_messages())
    return samples, raw


def _client(port: int) -> Any:
    """A Zenoh session that connects to the service's loopback port and listens on nothing."""
    return open_session(
        ZenohSettings(listen=(), connect=(f"tcp/127.0.0.1:{port}",), connect_timeout_s=5.0)
    )


def _closed(service: Service) -> bool:
    """Zenoh closed (a function: mypy would narrow ``service.transport`` for good)."""
    return service.transport is None


def _messages(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == LOGGER]


def _recording(notified: list[str]) -> Callable[[str], bool]:
    def notify(state: str) -> bool:
        notified.append(state)
        return True

    return notify


# -- log_path -----------------------------------------------------------------------------------


def test_log_path_names_the_vehicle_and_the_utc_second(tmp_path: Path) -> None:
    second = 1_767_225_600  # 2026-01-01T00:00:00Z
    assert log_path(tmp_path, "car", second * 10**9) == tmp_path / "navkf-car-20260101T000000Z.mcap"
    # the second it is in, not the nearest one
    just_before = second * 10**9 - 1_000_000
    assert log_path(tmp_path, "b", just_before).name == "navkf-b-20251231T235959Z.mcap"
    assert log_path(tmp_path, "b", 86_400 * 10**9 + 3_723 * 10**9).name == (
        "navkf-b-19700102T010203Z.mcap"
    )


def test_log_path_without_a_time_is_now(tmp_path: Path) -> None:
    before = int(time.time())
    name = log_path(tmp_path, VEHICLE).name
    after = int(time.time())
    match = re.fullmatch(rf"navkf-{VEHICLE}-(\d{{8}}T\d{{6}}Z)\.mcap", name)
    assert match is not None, name
    stamp = time.mktime(time.strptime(match[1], "%Y%m%dT%H%M%SZ")) - time.mktime(time.gmtime(0))
    assert before <= stamp <= after


def test_log_path_skips_names_in_use_and_rotated_ones(tmp_path: Path) -> None:
    now = 1_767_225_600 * 10**9
    stem = f"navkf-{VEHICLE}-20260101T000000Z"
    (tmp_path / f"{stem}.mcap").write_bytes(b"")
    assert log_path(tmp_path, VEHICLE, now).name == f"{stem}-2.mcap"
    (tmp_path / f"{stem}-2_0001.mcap").write_bytes(b"")  # a rotated log's second file
    assert log_path(tmp_path, VEHICLE, now).name == f"{stem}-3.mcap"
    (tmp_path / f"{stem}-3.mcap").write_bytes(b"")
    assert log_path(tmp_path, VEHICLE, now).name == f"{stem}-4.mcap"
    other = tmp_path / "other"
    other.mkdir()
    (other / f"{stem}_0001.mcap").write_bytes(b"")  # only the rotated file of the first name
    assert log_path(other, VEHICLE, now) == other / f"{stem}-2.mcap"


# -- _describe and _note_failure ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("exc", "expected"),
    [
        (NavkfError("said  as\nit is"), "said  as\nit is"),
        (ConfigError("a config problem"), "a config problem"),
        (ValueError("two\n   lines  here "), "ValueError: two lines here"),
        (KeyError("k"), "KeyError: 'k'"),
        (RuntimeError(), "RuntimeError"),
        (ValueError(" \n "), "ValueError"),
    ],
)
def test_describe_is_one_line(exc: BaseException, expected: str) -> None:
    assert _describe(exc) == expected


def test_only_the_first_failure_is_kept_and_said_once(
    make: Make, caplog: pytest.LogCaptureFixture
) -> None:
    service = make()
    first, second = ValueError("first\nfailure"), NavkfError("second failure")
    with caplog.at_level(logging.DEBUG, logger=LOGGER):
        service._note_failure(first)
        service._note_failure(second)
    assert service.failure is first
    failed = [r for r in caplog.records if r.getMessage() == "estimation loop failed"]
    assert len(failed) == 1 and failed[0].levelno == logging.DEBUG
    assert failed[0].exc_info is not None and failed[0].exc_info[1] is first
    status = service.status()
    assert status.status == "invalid"
    stopped = [e for e in status.events if e.startswith("estimation stopped")]
    assert stopped == ["estimation stopped: ValueError: first failure"]
    changes = [e for e in status.events if e.startswith("status ")]
    assert len(changes) == 1
    assert changes[0].startswith("status invalid: estimation stopped: ValueError: first failure")
    # said once: the next status does not repeat it
    assert not [e for e in service.status().events if e.startswith("estimation stopped")]


# -- the log time -------------------------------------------------------------------------------


def test_log_time_is_the_wall_clock_made_strictly_increasing(
    make: Make, monkeypatch: pytest.MonkeyPatch
) -> None:
    service = make()
    clock = iter([0, 100, 100, 99, 500, 500])
    monkeypatch.setattr(daemon_module, "time", types.SimpleNamespace(time_ns=lambda: next(clock)))
    assert [service._log_time() for _ in range(6)] == [1, 100, 101, 102, 500, 501]
    monkeypatch.undo()
    before = time.time_ns()
    now = service._log_time()
    assert before <= now <= time.time_ns()


# -- one input: _handle, _log_input, _record ----------------------------------------------------


@pytest.mark.parametrize("outputs", ["sink", "live", "both"])
def test_an_input_is_recorded_before_it_is_fed_and_its_estimate_after(
    make: Make, outputs: str
) -> None:
    published: list[tuple[Status, Estimate | None]] = []
    service = make(on_status=lambda s, e: published.append((s, e)))
    transport, ros2 = FakeTransport(), FakeRos2()
    sink = Recorder("sink") if outputs != "live" else None
    live = Recorder("live") if outputs != "sink" else None
    _attach(service, transport=transport, sink=sink, live=live, ros2=ros2)
    accel = AccelSample(10**9, 0.5, "imu")
    fix = PositionFix(10**9 + 5_000_000, 1.0, 2.0, "gps")
    velocity = VelocityFix(10**9 + 6_000_000, 0.25, 0.5, "gps")
    accel2 = AccelSample(10**9 + 10_000_000, 0.5, "imu")
    wall_before = time.time_ns()
    for sample in (accel, fix, velocity, accel2):
        service._handle(sample)
    wall_after = time.time_ns()

    assert service.counters == {"inputs": 4, "truth": 0, "feed_errors": 0, "unexpected_samples": 0}
    latest = service.latest
    assert latest is not None and latest.stamp_ns == accel2.stamp_ns and latest.seq == 2
    payloads = [wire.encode(latest)]
    assert len(transport.estimates) == 2 and transport.estimates[1] == payloads[0]
    assert [e.stamp_ns for e in ros2.estimates] == [accel.stamp_ns, accel2.stamp_ns]
    assert ros2.estimates[1] == latest
    first_estimate = ros2.estimates[0]
    expected: list[Any] = [
        accel,
        (ESTIMATE_TOPIC, wire.encode(first_estimate), accel.stamp_ns),
        fix,
        velocity,
        accel2,
        (ESTIMATE_TOPIC, payloads[0], accel2.stamp_ns),
    ]
    for recorder in (r for r in (sink, live) if r is not None):
        items = recorder.items
        assert len(items) == len(expected)
        times = [item[1] if len(item) == 2 else item[2] for item in items]
        assert times == sorted(set(times)) and wall_before <= times[0]
        assert times[-1] <= wall_after + len(times)
        for item, want in zip(items, expected, strict=True):
            if isinstance(want, tuple) and len(want) == 3:
                assert len(item) == 4 and (item[0], item[1], item[3]) == want
            else:
                assert len(item) == 2 and item[0] == want
    if sink is not None and live is not None:
        assert sink.items == live.items

    assert set(service.meters) == {"imu", "gps"}
    mono = time.monotonic_ns()
    status = service.status(mono)
    assert status.sources["imu"]["samples"] == 2 and status.sources["gps"]["samples"] == 2
    assert status.sources["imu"]["accel_rate_hz"] > 0 == status.sources["imu"]["position_rate_hz"]
    assert status.sources["gps"]["position_rate_hz"] > 0 == status.sources["gps"]["accel_rate_hz"]
    assert accel2.stamp_ns < status.stamp_ns  # the newest stamp, moved on since it came
    assert published == []


def test_the_sensor_clock_follows_the_newest_input(make: Make) -> None:
    service = make()
    sample = AccelSample(5 * 10**9, 0.5, "imu")
    mono_before = time.monotonic_ns()
    service._log_input(sample)
    mono_after = time.monotonic_ns()
    query = mono_after + 250_000_000
    now = service.clock.now_ns(query)
    assert sample.stamp_ns + (query - mono_after) <= now <= sample.stamp_ns + (query - mono_before)
    meter = service.meters["imu"]
    assert meter.count == 1 and mono_before <= (meter.last_mono_ns or 0) <= mono_after
    last = meter.last_mono_ns
    assert last is not None
    status = service.status(query)  # at that monotonic time, not now
    assert sample.stamp_ns + (query - mono_after) <= status.stamp_ns
    assert status.stamp_ns <= sample.stamp_ns + (query - mono_before)
    entry = status.sources["imu"]
    assert entry["age_s"] == round((query - last) * 1e-9, 6) and entry["samples"] == 1
    assert entry["accel_rate_hz"] > 0 and entry["position_rate_hz"] == 0


@pytest.mark.parametrize(
    ("truth", "sink", "live", "recorded"),
    [
        (True, True, False, True),
        (True, False, True, True),
        (True, False, False, False),
        (False, True, True, False),
    ],
)
def test_truth_is_counted_and_logged_only_with_log_truth(
    make: Make, truth: bool, sink: bool, live: bool, recorded: bool
) -> None:
    service = make(log="" if truth else "truth = false")
    fed: list[Any] = []
    service.pipeline.feed = fed.append  # type: ignore[method-assign,assignment]
    sinks = [Recorder("sink") if sink else None, Recorder("live") if live else None]
    _attach(service, sink=sinks[0], live=sinks[1])
    sample = Truth(10**9, 1.0, 2.0, 3.0, 0.1)
    before = time.time_ns()
    service._handle(sample)
    service._handle(Truth(2 * 10**9, 1.0, 2.0, 3.0, 0.1))
    assert service.counters["truth"] == 2 and service.counters["inputs"] == 0
    assert fed == [] and service.meters == {}
    for recorder in (r for r in sinks if r is not None):
        if recorded:
            assert len(recorder.items) == 2 and recorder.items[0][0] == sample
            assert before <= recorder.items[0][1] < recorder.items[1][1]  # type: ignore[operator]
        else:
            assert recorder.items == []


def test_a_sample_that_is_no_input_is_counted_not_fed(make: Make) -> None:
    service = make()
    sink = Recorder("sink")
    _attach(service, sink=sink)
    fed: list[Any] = []
    service.pipeline.feed = fed.append  # type: ignore[method-assign,assignment]
    odd = cast(Sample, Status(1, "ok"))
    assert service._log_input(odd) is False
    service._handle(odd)
    assert service.counters == {"inputs": 0, "truth": 0, "feed_errors": 0, "unexpected_samples": 2}
    assert fed == [] and sink.items == []
    assert service._log_input(AccelSample(1, 0.0, "imu")) is True
    assert service._log_input(Truth(1, 0.0, 0.0, 0.0, 0.0)) is False


def test_a_rejected_sample_is_counted_logged_and_warned_once(
    make: Make, caplog: pytest.LogCaptureFixture
) -> None:
    service = make()
    rejections = iter(range(1, 10))
    service.pipeline = FailingPipeline(
        service.config.pipeline, 2, lambda: SampleError(f"rejection {next(rejections)}")
    )
    transport, sink, ros2 = FakeTransport(), Recorder("sink"), FakeRos2()
    _attach(service, transport=transport, sink=sink, ros2=ros2)
    samples = [AccelSample(10**9 + i * 10_000_000, 0.5, "imu") for i in range(4)]
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        for sample in samples:
            service._handle(sample)
    assert service.counters["feed_errors"] == 3 and service.counters["inputs"] == 4
    warnings = [m for m in _messages(caplog) if m.startswith("pipeline rejected")]
    assert warnings == ["pipeline rejected a sample with an error: rejection 1"]
    # every input logged, only the first one's estimate published
    logged = [item[0] for item in sink.items]
    assert logged == [samples[0], ESTIMATE_TOPIC, *samples[1:]]
    assert len(transport.estimates) == 1 and len(ros2.estimates) == 1
    assert service.latest == ros2.estimates[0] and service.latest.stamp_ns == 10**9


def test_no_estimate_no_publication(make: Make) -> None:
    service = make()
    transport, sink, ros2 = FakeTransport(), Recorder("sink"), FakeRos2()
    _attach(service, transport=transport, sink=sink, ros2=ros2)
    fix = PositionFix(10**9, 1.0, 2.0, "gps")
    service._handle(fix)
    assert [item[0] for item in sink.items] == [fix]
    assert transport.estimates == [] and ros2.estimates == [] and service.latest is None


def test_without_outputs_estimates_still_go_to_zenoh(make: Make) -> None:
    service = make()
    transport = FakeTransport()
    _attach(service, transport=transport)
    service._handle(AccelSample(10**9, 0.5, "imu"))
    assert service.latest is not None
    assert transport.estimates == [wire.encode(service.latest)]
    assert service.counters["inputs"] == 1


# -- status -------------------------------------------------------------------------------------


def test_status_before_anything_arrived(make: Make) -> None:
    service = make()
    before = time.time_ns()
    status = service.status()
    after = time.time_ns()
    assert before <= status.stamp_ns <= after  # wall time before the first sample
    assert status.sources == {"sim": {"samples": 0, "driver": "sim", "finished": False}}
    counters = status.counters
    for name, value in (
        ("inputs", 0),
        ("truth", 0),
        ("feed_errors", 0),
        ("unexpected_samples", 0),
        ("bus_put", 0),
        ("bus_dropped", 0),
        ("estimates", 0),
    ):
        assert counters[name] == value, name
    assert status.status == service.pipeline.status(status.stamp_ns).status
    assert status.status == "invalid"
    assert status.events == ["status invalid: no accelerometer yet; no position aid yet"]
    # explicit monotonic time: the same
    assert service.status(time.monotonic_ns()).sources["sim"]["finished"] is False


def test_status_gathers_every_part(make: Make) -> None:
    eventful, ended = EventDriver("eventful"), BurstDriver([], source="sim")
    service = make(drivers=[ended, eventful])
    transport = FakeTransport(events=["zenoh: an outage event"])
    sink, live, ros2 = Recorder("sink"), Recorder("live"), FakeRos2()
    _attach(service, transport=transport, sink=sink, live=live, ros2=ros2)
    service.counters["feed_errors"] = 3
    assert service.bus.put(AccelSample(1, 0.0, "x")) and service.bus.put(AccelSample(2, 0.0, "x"))
    service.bus.close()
    assert not service.bus.put(AccelSample(3, 0.0, "x"))
    ended.finished.set()
    service._log_input(AccelSample(10**9, 0.5, "imu"))
    sink.items.append(sink.items[0])  # two offered

    status = service.status()
    counters = status.counters
    assert counters["feed_errors"] == 3 and counters["inputs"] == 1
    assert counters["bus_put"] == 2 and counters["bus_dropped"] == 1
    assert counters["zenoh_fake_counter"] == 11 and counters["ros2_fake_counter"] == 5
    assert counters["sink_offered"] == 2 and counters["live_offered"] == 1
    assert counters["estimates"] == 0  # the pipeline's own, kept
    assert status.sources["sim"] == {"samples": 0, "driver": "sim", "finished": True}
    assert status.sources["eventful"] == {
        "samples": 0,
        "driver": "eventful",  # not in the config: the driver's own name
        "finished": False,
        "decoded": 4,
        "last_error": "a last error",
    }
    assert status.sources["imu"]["samples"] == 1
    events = status.events
    for event in (
        "zenoh: an outage event",
        "the eventful source says hello",
        "source sim ended",
    ):
        assert events.count(event) == 1, (event, events)
    assert events.index("zenoh: an outage event") < events.index("source sim ended")
    assert "source eventful ended" not in events
    # each event once: the next status has none of them
    again = service.status()
    assert not {
        "zenoh: an outage event",
        "the eventful source says hello",
        "source sim ended",
    } & set(again.events)
    assert again.sources["sim"]["finished"] is True


def test_the_service_counters_win_over_the_transports(make: Make) -> None:
    service = make()
    transport = FakeTransport()
    transport.counters["inputs"] = -1
    _attach(service, transport=transport)
    service.counters["inputs"] = 9
    assert service.status().counters["inputs"] == -1  # the transport's update comes last
    _attach(service)
    assert service.status().counters["inputs"] == 9


def test_a_broken_filter_status_is_invalid_only_after_a_failure(make: Make) -> None:
    service = make()
    service.pipeline = BrokenStatusPipeline(service.config.pipeline)
    with pytest.raises(ZeroDivisionError):
        service.status()
    service._note_failure(OverflowError("too big"))
    mono = time.monotonic_ns()
    before = time.time_ns()
    status = service.status(mono)
    assert status.status == "invalid"
    assert before <= status.stamp_ns <= time.time_ns()
    assert status.aid_age_s is None and status.accel_age_s is None and status.nis_mean is None
    assert status.counters["inputs"] == 0 and status.counters["bus_put"] == 0
    assert status.sources == {"sim": {"samples": 0, "driver": "sim", "finished": False}}
    assert "estimation stopped: OverflowError: too big" in status.events
    assert status.events[-1].startswith("status invalid: ")


def test_a_status_goes_to_zenoh_ros2_log_live_view_and_hook(make: Make) -> None:
    heard: list[tuple[Status, Estimate | None]] = []
    service = make(on_status=lambda s, e: heard.append((s, e)))
    transport, sink, live, ros2 = FakeTransport(), Recorder("s"), Recorder("l"), FakeRos2()
    _attach(service, transport=transport, sink=sink, live=live, ros2=ros2)
    service._publish_status(time.monotonic_ns())
    assert len(heard) == 1 and heard[0][1] is None  # no estimate yet
    heard.clear()
    transport.statuses.clear()
    ros2.statuses.clear()
    sink.items.clear()
    live.items.clear()
    service._handle(AccelSample(10**9, 0.5, "imu"))
    estimate = service.latest
    assert estimate is not None
    before = time.time_ns()
    service._publish_status(time.monotonic_ns())
    ((status, latest),) = heard
    assert latest is estimate
    payload = wire.encode(status)
    ((put, answer),) = transport.statuses
    assert put == payload
    standing = service.cause.standing
    assert standing is not None and standing.startswith(f"status {status.status} since ")
    assert answer is not None
    assert wire.decode(STATUS_TOPIC, answer) == dataclasses.replace(
        status, events=[*status.events, standing]
    )
    assert ros2.statuses == [status]
    for recorder in (sink, live):
        last = recorder.items[-1]
        assert len(last) == 4
        assert (last[0], last[1], last[3]) == (STATUS_TOPIC, payload, status.stamp_ns)
        assert before <= last[2] <= time.time_ns() + 10
    # without outputs: only the hook hears it
    _attach(service)
    service._publish_status(time.monotonic_ns())
    assert len(heard) == 2 and len(transport.statuses) == 1 and len(sink.items) == 3


# -- the log ------------------------------------------------------------------------------------


def test_the_log_is_opened_as_configured(make: Make, tmp_path: Path) -> None:
    folder = tmp_path / "deep" / "er" / "logs"
    service = make(
        log_dir=folder,
        log='rotate_mb = 2.5\nrotate_s = 90\nqueue_size = 17\nfsync = "chunk"',
    )
    sink = service._open_log()
    second = service._open_log()  # the folder exists now: fine, and another name
    try:
        writer = sink.writer
        assert writer.rotate_bytes == 2_500_000 and writer.rotate_s == 90.0
        assert writer.exclusive is True and writer.fsync is True
        assert sink.buffer.maxsize == 17
        (path,) = sink.paths
        assert path.parent == folder
        assert re.fullmatch(rf"navkf-{VEHICLE}-\d{{8}}T\d{{6}}Z(-\d+)?_0001\.mcap", path.name)
        assert second.paths[0] != path
    finally:
        assert sink.close(5.0) and second.close(5.0)
    with LogReader(path) as reader:
        assert reader.finished
        assert reader.metadata["navkf.service"] == {
            "vehicle": VEHICLE,
            "config_toml": dump_toml(service.config.table),
        }


def test_the_log_defaults_never_rotate_and_never_fsync(make: Make) -> None:
    service = make()
    sink = service._open_log()
    try:
        assert sink.writer.rotate_bytes is None and sink.writer.rotate_s is None
        assert sink.writer.fsync is False and sink.buffer.maxsize == 8192
    finally:
        assert sink.close(5.0)


def test_a_log_folder_that_cannot_be_made(make: Make, tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    folder = blocker / "logs"
    service = make(log_dir=folder)
    with pytest.raises(NavkfError) as info:
        service._open_log()
    assert str(info.value) == f"cannot create log folder {folder}: Not a directory"
    assert isinstance(info.value.__cause__, OSError)


def test_no_free_log_name_after_a_hundred_tries(
    make: Make, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    service = make()
    taken = tmp_path / "logs" / "navkf-taken.mcap"
    taken.parent.mkdir()
    taken.write_bytes(b"someone else's")
    calls: list[tuple[Path, str]] = []

    def always_taken(directory: Path, vehicle: str, now_ns: int | None = None) -> Path:
        calls.append((directory, vehicle))
        return taken

    monkeypatch.setattr(daemon_module, "log_path", always_taken)
    with pytest.raises(NavkfError) as info:
        service._open_log()
    assert str(info.value) == f"{taken.parent}: no free log file name for navkf-taken.mcap"
    assert calls == [(taken.parent, VEHICLE)] * 100
    assert taken.read_bytes() == b"someone else's"


def test_another_log_error_is_raised_at_once(make: Make, monkeypatch: pytest.MonkeyPatch) -> None:
    service = make()
    calls: list[Path] = []

    def refusing(path: Path, **kwargs: Any) -> Any:
        calls.append(path)
        raise LogError(f"{path}: no permission") from PermissionError(13, "Permission denied")

    monkeypatch.setattr(daemon_module, "LogWriter", refusing)
    with pytest.raises(LogError, match="no permission"):
        service._open_log()
    assert len(calls) == 1


# -- start --------------------------------------------------------------------------------------


def test_start_opens_zenoh_then_the_sources_then_the_log(
    make: Make, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    notified: list[str] = []
    monkeypatch.setattr(systemd, "notify", _recording(notified))
    port = free_port()
    driver = IdleDriver()
    service = make(port=port, drivers=[driver])
    seen: list[tuple[bool, bool, list[str]]] = []
    driver.on_open = lambda: seen.append(
        (service.transport is not None, service.sink is None, list(notified))
    )
    assert service.log_paths == []
    with caplog.at_level(logging.INFO, logger=LOGGER):
        service.start()
    assert seen == [(True, True, [])]
    assert notified == ["READY=1"]
    assert service.sink is not None
    (path,) = service.log_paths
    assert path.exists() and path.parent == service.config.log.dir
    assert service.log_paths == service.sink.paths
    assert _messages(caplog) == [
        f"navkf run: vehicle {VEHICLE!r}, sources sim (sim), zenoh tcp/127.0.0.1:{port}, log {path}"
    ]
    runner = _runner(make, service)  # run() after start() does not start again
    assert runner.finish() is None
    assert notified == ["READY=1", "STOPPING=1"]
    assert service.log_paths == [path]
    _read_log(path)


def test_start_without_a_log(make: Make, caplog: pytest.LogCaptureFixture) -> None:
    port = free_port()
    service = make(port=port, log="enabled = false", drivers=[IdleDriver()])
    with caplog.at_level(logging.INFO, logger=LOGGER):
        service.start()
    assert service.sink is None and service.log_paths == []
    assert not service.config.log.dir.exists()
    assert _messages(caplog) == [
        f"navkf run: vehicle {VEHICLE!r}, sources sim (sim), zenoh tcp/127.0.0.1:{port}, log off"
    ]
    assert _runner(make, service).finish() is None
    assert service.log_paths == []


@pytest.mark.parametrize(
    ("config_file", "explicit", "listen", "said"),
    [
        ("z.json5", frozenset(), ("tcp/127.0.0.1:1",), "(listen from {file})"),
        ("z.json5", frozenset({"listen"}), ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2"), "{listen}"),
        (None, frozenset(), (), "(listening on nothing)"),
    ],
)
def test_start_says_where_zenoh_listens(
    make: Make,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    config_file: str | None,
    explicit: frozenset[str],
    listen: tuple[str, ...],
    said: str,
) -> None:
    safe = ZenohSettings(listen=(f"tcp/127.0.0.1:{free_port()}",))
    monkeypatch.setattr(daemon_module, "open_session", lambda settings: open_session(safe))
    service = make(
        log="enabled = false",
        sources=("sim", "second"),
        drivers=[IdleDriver("sim"), IdleDriver("second")],
    )
    file = None if config_file is None else tmp_path / config_file
    zenoh = dataclasses.replace(
        service.config.zenoh, config_file=file, explicit=explicit, listen=listen
    )
    service.config = dataclasses.replace(service.config, zenoh=zenoh)
    with caplog.at_level(logging.INFO, logger=LOGGER):
        service.start()
    where = said.format(file=file, listen=", ".join(listen))
    assert _messages(caplog) == [
        f"navkf run: vehicle {VEHICLE!r}, sources sim (sim), second (sim), zenoh {where}, log off"
    ]


def test_a_stop_during_the_zenoh_open_starts_nothing(make: Make) -> None:
    driver = IdleDriver()
    service = make(
        drivers=[driver],
        sections=f'[foxglove]\nenabled = true\nlisten = "127.0.0.1:{free_port()}"',
    )
    service.request_stop()
    service.start()
    assert service.transport is not None  # Zenoh is open: the shutdown closes it
    assert service.sink is None and service.live is None
    assert driver._thread is None and not service.config.log.dir.exists()
    assert _runner(make, service).finish() is None
    assert _closed(service) and service.log_paths == []


def test_a_source_that_cannot_open_stops_the_others_and_leaves_no_log(
    make: Make, monkeypatch: pytest.MonkeyPatch
) -> None:
    sessions = recorded_sessions(monkeypatch)
    good, bad = IdleDriver("good"), IdleDriver("bad")

    def refuse() -> None:
        raise DriverError("source 'bad': cannot open /dev/nothing")

    bad.on_open = refuse
    service = make(drivers=[good, bad], sources=("good", "bad"))
    with pytest.raises(DriverError, match="cannot open /dev/nothing"):
        service.start()
    assert good.stopping and good.finished.wait(5.0)
    assert not service.config.log.dir.exists()
    assert service.transport is None and len(sessions) == 1 and sessions[0].is_closed()
    assert service._started is False


def test_a_failure_opening_ros2_closes_the_session(
    make: Make, monkeypatch: pytest.MonkeyPatch
) -> None:
    sessions = recorded_sessions(monkeypatch)

    def failing(*args: Any, **kwargs: Any) -> Any:
        raise TransportError("cannot declare the ROS 2 node: injected")

    monkeypatch.setattr(daemon_module, "Ros2Face", failing)
    driver = IdleDriver()
    service = make(drivers=[driver], sections="[ros2]\nenabled = true")
    with pytest.raises(TransportError, match="injected"):
        service.start()
    assert len(sessions) == 1 and sessions[0].is_closed()
    assert driver._thread is None and not service.config.log.dir.exists()


class _FakeFace(FakeRos2):
    """Built by the service in place of :class:`Ros2Face`."""

    made: ClassVar[list[_FakeFace]] = []

    def __init__(self, session: Any, names: Ros2Names, hardware_id: str) -> None:
        super().__init__()
        self.session, self.names, self.hardware_id = session, names, hardware_id
        self.endpoints = [types.SimpleNamespace(topic=t) for t in ("/ns/odometry", "/ns/status")]
        self.counters = {"ros2_fake": 1}
        self.closed_with_session_open: list[bool] = []
        self.fail_close = False
        _FakeFace.made.append(self)

    def close(self) -> None:
        self.closed_with_session_open.append(not self.session.is_closed())
        if self.fail_close:
            raise RuntimeError("the node\nwould not go")


@pytest.mark.parametrize("fail_close", [False, True])
def test_the_ros2_node_shares_the_session_and_closes_before_it(
    make: Make,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    fail_close: bool,
) -> None:
    _FakeFace.made = []
    monkeypatch.setattr(daemon_module, "Ros2Face", _FakeFace)
    samples = _burst(0.2)
    service = make(
        drivers=[BurstDriver(samples)],
        log="enabled = false",
        sections=(
            '[ros2]\nenabled = true\ndomain_id = 7\nnamespace = "/ns"\nnode_name = "nav"\n'
            'frame_id = "odom"\nchild_frame_id = "imu_link"'
        ),
    )
    with caplog.at_level(logging.INFO, logger=LOGGER):
        service.start()
        (face,) = _FakeFace.made
        face.fail_close = fail_close
        assert face.names == Ros2Names(7, "/ns", "nav", "odom", "imu_link")
        assert face.hardware_id == VEHICLE
        assert service.transport is not None and face.session is service.transport.session
        assert cast(Any, service.ros2) is face
        error = _runner(make, service).finish(stop=False)
    assert error is None
    assert (
        "navkf run: ROS 2 node /ns/nav on domain 7 (rmw_zenoh keys): /ns/odometry, /ns/status"
        in (_messages(caplog))
    )
    n_accel = sum(isinstance(s, AccelSample) for s in samples)
    assert len(face.estimates) == n_accel == service.status().counters["estimates"]
    assert face.statuses and face.statuses[-1].counters["ros2_fake"] == 1
    assert face.statuses[-1].counters["estimates"] == n_accel
    assert face.closed_with_session_open == [True]
    assert service.ros2 is None and _closed(service)
    warned = [m for m in _messages(caplog) if m.startswith("closing the ROS 2 node")]
    assert warned == (["closing the ROS 2 node: RuntimeError: the node would not go"] * fail_close)


class _FakeLive(Recorder):
    made: ClassVar[list[_FakeLive]] = []

    def __init__(self, host: str, port: int, *, name: str, topics: list[str]) -> None:
        super().__init__("live")
        self.host, self.port, self.name, self.topics = host, port, name, topics
        self.url = f"ws://{host}:{port}"
        self.logged_when_closed: list[int] = []
        _FakeLive.made.append(self)


@pytest.mark.parametrize("truth", [True, False])
def test_the_live_view_gets_the_logs_topics_and_its_last_status(
    make: Make,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    truth: bool,
) -> None:
    _FakeLive.made = []
    monkeypatch.setattr(daemon_module, "LiveView", _FakeLive)
    port, live_port = free_port(), free_port()
    statuses: list[Status] = []
    samples = _burst(0.2)
    service = make(
        port=port,
        drivers=[BurstDriver(samples)],
        on_status=lambda s, e: statuses.append(s),
        log="" if truth else "truth = false",
        sections=f'[foxglove]\nenabled = true\nlisten = "127.0.0.1:{live_port}"',
    )
    with caplog.at_level(logging.INFO, logger=LOGGER):
        service.start()
    (live,) = _FakeLive.made
    assert (live.host, live.port, live.name) == ("127.0.0.1", live_port, f"navkf {VEHICLE}")
    topics = [ACCEL_TOPIC, POSITION_TOPIC, VELOCITY_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC]
    assert live.topics == ([*topics, TRUTH_TOPIC] if truth else topics)
    assert cast(Any, service.live) is live
    assert service.sink is not None
    (path,) = service.log_paths
    assert _messages(caplog)[-1] == (
        f"navkf run: vehicle {VEHICLE!r}, sources sim (sim), zenoh tcp/127.0.0.1:{port}, "
        f"log {path}, foxglove ws://127.0.0.1:{live_port}"
    )
    assert _runner(make, service).finish(stop=False) is None
    assert service.live is None and live.closes == [None]
    # what the log logs, as it happens: the same messages, the last status last
    logged, _ = _read_log(path)
    assert len(live.items) == len(logged)
    last = live.items[-1]
    assert len(last) == 4 and last[0] == STATUS_TOPIC
    assert wire.decode(STATUS_TOPIC, cast(bytes, last[1])) == statuses[-1] == logged[-1]
    n_truth = sum(isinstance(s, Truth) for s in samples)
    assert sum(isinstance(item[0], Truth) for item in live.items) == (n_truth if truth else 0)


# -- another daemon of the same vehicle ---------------------------------------------------------


def test_a_second_service_of_the_vehicle_is_refused_by_its_token(
    make: Make, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    first_port = free_port()
    first = make(port=first_port, log="enabled = false", drivers=[IdleDriver()])
    first.start()
    sessions = recorded_sessions(monkeypatch)
    driver = IdleDriver()
    second = make(
        connect=(f"tcp/127.0.0.1:{first_port}",),
        log_dir=tmp_path / "second",
        drivers=[driver],
    )
    with pytest.raises(ConfigError) as info:
        second.start()
    assert str(info.value) == (
        f"vehicle {VEHICLE!r} is already running: another daemon holds the liveliness token "
        f"navkf/{VEHICLE}/alive; stop it or give this one another [vehicle] name"
    )
    assert len(sessions) == 1 and sessions[0].is_closed()
    assert second.transport is None and driver._thread is None
    assert not (tmp_path / "second").exists()
    # another vehicle on the same network starts
    other = make(connect=(f"tcp/127.0.0.1:{first_port}",), vehicle="other", log="enabled = false")
    other.drivers = [IdleDriver()]
    other.start()
    assert other.transport is not None


def test_the_duplicate_check_asks_for_the_vehicle_for_a_second(
    make: Make, monkeypatch: pytest.MonkeyPatch
) -> None:
    asked: list[tuple[Any, str, float]] = []

    def nobody(session: Any, vehicle: str, timeout_s: float) -> None:
        asked.append((session, vehicle, timeout_s))

    monkeypatch.setattr(daemon_module, "alive_elsewhere", nobody)
    service = make(log="enabled = false", drivers=[IdleDriver()])
    service.start()
    assert service.transport is not None
    assert asked == [(service.transport.session, VEHICLE, 1.0)]


_IN_USE = "cannot open zenoh session: Address already in use (os error 98)"


@pytest.mark.parametrize(
    ("message", "config_file", "explicit", "asks"),
    [
        (_IN_USE, False, frozenset(), True),
        ("cannot open zenoh session: Permission denied", False, frozenset(), False),
        (_IN_USE, True, frozenset(), False),  # the file's listen: not the one we would ask
        (_IN_USE, True, frozenset({"listen"}), True),
    ],
)
@pytest.mark.parametrize("holder", [True, False])
def test_a_port_in_use_by_the_vehicles_daemon_is_the_duplicate(
    make: Make,
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
    message: str,
    config_file: bool,
    explicit: frozenset[str],
    asks: bool,
    holder: bool,
) -> None:
    error = TransportError(message)

    def refusing(settings: ZenohSettings) -> Any:
        raise error

    asked: list[tuple[Any, ...]] = []
    endpoint = "tcp/127.0.0.1:7447"

    def behind(*args: Any) -> tuple[str, str] | None:
        asked.append(args)
        return (endpoint, f"navkf/{VEHICLE}/alive") if holder else None

    monkeypatch.setattr(daemon_module, "open_session", refusing)
    monkeypatch.setattr(daemon_module, "alive_behind", behind)
    service = make(drivers=[IdleDriver()])
    zenoh = dataclasses.replace(
        service.config.zenoh,
        config_file=tmp_path / "z.json5" if config_file else None,
        explicit=explicit,
        tls=TlsFiles(tmp_path / "ca.pem", tmp_path / "cert.pem", tmp_path / "key.pem"),
    )
    service.config = dataclasses.replace(service.config, zenoh=zenoh)
    with pytest.raises(NavkfError) as info:
        service.start()
    if asks:
        assert asked == [(zenoh.listen, VEHICLE, zenoh.tls, 1.0)]
    else:
        assert asked == []
    if asks and holder:
        assert isinstance(info.value, ConfigError) and info.value.__cause__ is error
        assert str(info.value) == (
            f"vehicle {VEHICLE!r} is already running: another daemon holds the liveliness "
            f"token navkf/{VEHICLE}/alive and listens on {endpoint}, this one's listen "
            "endpoint; stop it or give this one another [vehicle] name"
        )
    else:
        assert info.value is error
    assert not service.config.log.dir.exists()


def test_a_second_service_on_the_first_ones_port_is_the_duplicate(make: Make) -> None:
    port = free_port()
    first = make(port=port, log="enabled = false", drivers=[IdleDriver()])
    first.start()
    second = make(port=port, drivers=[IdleDriver()])
    with pytest.raises(ConfigError, match=rf"listens on tcp/127\.0\.0\.1:{port}, this one's"):
        second.start()
    assert not second.config.log.dir.exists()


# -- run and the shutdown -----------------------------------------------------------------------


def test_run_starts_processes_everything_and_stops_when_the_sources_end(
    make: Make, caplog: pytest.LogCaptureFixture
) -> None:
    samples = _burst(0.5)
    statuses: list[tuple[Status, Estimate | None]] = []
    service = make(drivers=[BurstDriver(samples)], on_status=lambda s, e: statuses.append((s, e)))
    with caplog.at_level(logging.INFO, logger=LOGGER):
        runner = _runner(make, service)  # run() starts the service itself
        assert runner.finish(stop=False) is None
    messages = _messages(caplog)
    assert "navkf run: every source has ended, stopping" in messages
    assert "navkf run: stop requested, shutting down" not in messages
    (path,) = service.log_paths
    assert messages[-1] == f"navkf run: log finished: {path}"
    final, latest = statuses[-1]
    n_inputs = len(_inputs(samples))
    n_truth = sum(isinstance(s, Truth) for s in samples)
    n_accel = sum(isinstance(s, AccelSample) for s in samples)
    assert final.counters["inputs"] == n_inputs and final.counters["truth"] == n_truth
    assert final.counters["bus_put"] == len(samples) and final.counters["bus_dropped"] == 0
    assert final.counters["estimates"] == n_accel
    assert final.sources["sim"]["finished"] is True
    assert final.sources["sim"]["samples"] == n_inputs
    logged, raw = _read_log(path)
    assert _inputs(logged) == _inputs(samples)
    assert [s for s in logged if isinstance(s, Truth)] == [
        s for s in samples if isinstance(s, Truth)
    ]
    estimates = [s for s in logged if isinstance(s, Estimate)]
    assert len(estimates) == n_accel and estimates[-1] == latest == service.latest
    assert logged[-1] == final and isinstance(logged[-1], Status)
    times = [m.log_time_ns for m in raw]
    assert times == sorted(set(times))
    for message in raw:
        if message.topic in (ESTIMATE_TOPIC, STATUS_TOPIC):
            sample = wire.decode(message.topic, message.data)
            assert message.publish_time_ns == sample.stamp_ns
    # every estimate follows the input that made it
    kinds = [type(s).__name__ for s in logged if not isinstance(s, Truth | Status)]
    for i, kind in enumerate(kinds):
        if kind == "Estimate":
            assert kinds[i - 1] == "AccelSample"
    assert service.transport is None and service.sink is None


def test_run_stops_at_the_duration(make: Make, caplog: pytest.LogCaptureFixture) -> None:
    statuses: list[Status] = []
    service = make(
        drivers=[IdleDriver()],
        overrides=Overrides(duration_s=0.2),
        on_status=lambda s, e: statuses.append(s),
    )
    with caplog.at_level(logging.INFO, logger=LOGGER):
        assert _runner(make, service).finish(stop=False) is None
    assert "navkf run: --duration reached, stopping" in _messages(caplog)
    assert statuses and statuses[-1].counters["inputs"] == 0


def test_a_stop_request_shuts_down_log_first_then_the_token(
    make: Make, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    port = free_port()
    notified: list[str] = []
    monkeypatch.setattr(systemd, "notify", _recording(notified))
    monkeypatch.setattr(systemd, "watchdog_interval_s", lambda: 0.001)
    monkeypatch.setattr(daemon_module, "STATUS_PERIOD_S", 0.01)
    statuses: list[Status] = []
    driver = IdleDriver()
    service = make(port=port, drivers=[driver], on_status=lambda s, e: statuses.append(s))
    service.start()
    assert service.transport is not None
    (path,) = service.log_paths
    at_close: list[tuple[bool, bool]] = []
    transport = service.transport
    real_close = transport.close

    def close() -> None:
        with LogReader(path) as reader:
            at_close.append((reader.finished, driver.finished.is_set()))
        real_close()

    monkeypatch.setattr(transport, "close", close)
    client = _client(port)
    try:
        found = None
        for _ in range(50):
            found = alive_elsewhere(client, VEHICLE, 0.5)
            if found is not None:
                break
        assert found == f"navkf/{VEHICLE}/alive"
        with caplog.at_level(logging.INFO, logger=LOGGER):
            runner = _runner(make, service)
            for _ in range(2000):  # a few periodic statuses and watchdog pings
                if len(statuses) >= 3 and notified.count("WATCHDOG=1") >= 2:
                    break
                time.sleep(0.005)
            assert runner.finish() is None
        assert "navkf run: stop requested, shutting down" in _messages(caplog)
        assert at_close == [(True, True)]
        for _ in range(50):
            if alive_elsewhere(client, VEHICLE, 0.2) is None:
                break
        assert alive_elsewhere(client, VEHICLE, 0.2) is None
    finally:
        client.close()
    assert len(statuses) >= 3 and notified.count("WATCHDOG=1") >= 2
    assert notified[0] == "READY=1" and notified[-1] == "STOPPING=1"
    assert notified.count("READY=1") == notified.count("STOPPING=1") == 1
    stamps = [s.stamp_ns for s in statuses]
    assert stamps == sorted(stamps)
    logged, _ = _read_log(path)
    logged_statuses = [s for s in logged if isinstance(s, Status)]
    assert logged_statuses == statuses
    assert _closed(service) and transport.session.is_closed()


def test_without_a_watchdog_no_pings(make: Make, monkeypatch: pytest.MonkeyPatch) -> None:
    notified: list[str] = []
    monkeypatch.setattr(systemd, "notify", _recording(notified))
    monkeypatch.setattr(systemd, "watchdog_interval_s", lambda: None)
    service = make(drivers=[BurstDriver(_burst(0.1))], log="enabled = false")
    assert _runner(make, service).finish(stop=False) is None
    assert notified == ["READY=1", "STOPPING=1"]


def _overflow() -> Exception:
    return OverflowError("Numerical result out of range")


@pytest.mark.parametrize("where", ["loop", "final drain"])
def test_a_filter_failure_stops_estimation_and_says_it_once(
    make: Make, caplog: pytest.LogCaptureFixture, where: str
) -> None:
    samples = _burst(0.5)
    statuses: list[Status] = []
    service = make(drivers=[BurstDriver(samples)], on_status=lambda s, e: statuses.append(s))
    pipeline = FailingPipeline(service.config.pipeline, 20, _overflow)
    service.pipeline = pipeline
    with caplog.at_level(logging.DEBUG, logger=LOGGER):
        service.start()
        (path,) = service.log_paths
        if where == "final drain":
            assert service.drivers[0].finished.wait(10.0)
            service.request_stop()
        error = _runner(make, service).finish(stop=False)
    assert isinstance(error, NavkfError) and isinstance(error.__cause__, OverflowError)
    assert str(error) == (
        "estimation stopped by an internal error: OverflowError: Numerical result out of range"
        f"; log finished: {path}"
    )
    assert pipeline.calls == 20  # never fed again, not by the loop, not by the drain
    messages = _messages(caplog)
    assert messages.count("estimation loop failed") == 1
    assert not [m for m in messages if m.startswith("navkf run: log finished")]
    final = statuses[-1]
    assert final.status == "invalid"
    stopped = [e for s in statuses for e in s.events if e.startswith("estimation stopped")]
    assert stopped == ["estimation stopped: OverflowError: Numerical result out of range"]
    assert final.counters["inputs"] == len(_inputs(samples))  # the backlog logged, not fed
    logged, _ = _read_log(path)
    assert _inputs(logged) == _inputs(samples)
    estimates = [s for s in logged if isinstance(s, Estimate)]
    assert 0 < len(estimates) < 20 and logged[-1] == final


@pytest.mark.parametrize("log", [True, False])
def test_a_navkf_error_in_the_loop_is_said_as_it_is(
    make: Make, monkeypatch: pytest.MonkeyPatch, log: bool
) -> None:
    monkeypatch.setattr(daemon_module, "STATUS_PERIOD_S", 0.01)
    calls: list[Status] = []

    def hook(status: Status, estimate: Estimate | None) -> None:
        calls.append(status)
        raise DriverError("the status hook\nrefused")

    service = make(drivers=[IdleDriver()], on_status=hook, log="" if log else "enabled = false")
    error = _runner(make, service).finish(stop=False)  # stops by itself, at the failure
    assert isinstance(error, DriverError) is False and isinstance(error, NavkfError)
    assert isinstance(error.__cause__, DriverError)
    expected = "the status hook\nrefused"
    if log:
        (path,) = service.log_paths
        expected += f"; log finished: {path}"
    assert str(error) == expected
    assert len(calls) == 2  # the failing one, then the last status of the shutdown
    assert calls[-1].status == "invalid"
    assert "estimation stopped: the status hook\nrefused" in calls[-1].events


def test_a_failure_of_the_last_status_is_the_failure(make: Make) -> None:
    calls: list[Status] = []

    def hook(status: Status, estimate: Estimate | None) -> None:
        calls.append(status)
        raise ValueError("cannot hear it")

    service = make(drivers=[BurstDriver(_burst(0.1))], on_status=hook)
    service.start()
    (path,) = service.log_paths
    service.request_stop()
    runner = _runner(make, service)
    error = runner.finish()
    assert isinstance(error, NavkfError)
    assert str(error) == (
        f"estimation stopped by an internal error: ValueError: cannot hear it; log finished: {path}"
    )
    assert len(calls) == 1
    logged, _ = _read_log(path)
    assert isinstance(logged[-1], Status)


class _UnfinishedSink(LogSink):
    reason = ""

    def close(self, timeout_s: float = 10.0) -> bool:
        super().close(timeout_s)
        self.last_error = self.reason.format(path=self.paths[0])
        return False


@pytest.mark.parametrize(
    ("reason", "said"),
    [
        ("", "{path}: unknown error"),
        ("No space left on device", "{path}: No space left on device"),
        ("{path}: File too large", "{path}: File too large"),
    ],
)
@pytest.mark.parametrize("failure", [False, True])
def test_a_log_that_cannot_be_finished_is_said_after_zenoh_closed(
    make: Make,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    reason: str,
    said: str,
    failure: bool,
) -> None:
    monkeypatch.setattr(_UnfinishedSink, "reason", reason)
    monkeypatch.setattr(daemon_module, "LogSink", _UnfinishedSink)
    service = make(drivers=[BurstDriver(_burst(0.1))])
    if failure:
        service.pipeline = FailingPipeline(service.config.pipeline, 3, _overflow)
    service.start()
    assert service.transport is not None
    session = service.transport.session
    (path,) = service.log_paths
    with caplog.at_level(logging.INFO, logger=LOGGER):
        error = _runner(make, service).finish(stop=False)
    assert isinstance(error, NavkfError)
    problem = said.format(path=path) + (
        " (the file is valid up to its last chunk: `navkf log recover` makes it a finished one)"
    )
    assert service.log_problem == problem
    head = "estimation stopped by an internal error: OverflowError: " if failure else ""
    if failure:
        assert str(error).startswith(head) and str(error).endswith(f"; log not finished: {problem}")
        assert str(error).count(";") == 1 and isinstance(error.__cause__, OverflowError)
    else:
        assert str(error) == f"log not finished: {problem}" and error.__cause__ is None
    assert "log finished" not in str(error).replace("log not finished", "")
    assert not [m for m in _messages(caplog) if m.startswith("navkf run: log finished")]
    assert _closed(service) and session.is_closed()
    assert service.log_paths == [path]


def test_a_source_that_will_not_stop_and_a_zenoh_that_will_not_close_are_only_warned(
    make: Make, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    stuck, other = IdleDriver("stuck"), IdleDriver("other")

    def stuck_stop(timeout_s: float = 2.0) -> None:
        Driver.stop(stuck, timeout_s)
        raise DriverError("source 'stuck': reader thread did not end in 2 s")

    monkeypatch.setattr(stuck, "stop", stuck_stop)
    service = make(drivers=[stuck, other], sources=("stuck", "other"))
    service.start()
    assert service.transport is not None
    transport = service.transport
    real_close = transport.close

    def close() -> None:
        real_close()
        raise TransportError("closing zenoh session: injected")

    monkeypatch.setattr(transport, "close", close)
    (path,) = service.log_paths
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        assert _runner(make, service).finish() is None
    assert other.stopping and other.finished.is_set()
    assert _messages(caplog) == [
        "stopping source stuck: source 'stuck': reader thread did not end in 2 s",
        "closing zenoh: closing zenoh session: injected",
    ]
    assert _closed(service) and transport.session.is_closed()
    _read_log(path)


def test_the_shutdown_hands_everything_over_once(make: Make) -> None:
    statuses: list[Status] = []
    service = make(on_status=lambda s, e: statuses.append(s), drivers=[IdleDriver()])
    transport, sink, live, ros2 = FakeTransport(), Recorder("s"), Recorder("l"), FakeRos2()
    _attach(service, transport=transport, sink=sink, live=live, ros2=ros2)
    service._started = True
    sample = AccelSample(10**9, 0.5, "imu")
    assert service.bus.put(sample)
    service._shutdown()
    assert service.bus.closed and service.counters["inputs"] == 1
    assert len(statuses) == 1 and len(transport.statuses) == 1 and len(ros2.statuses) == 1
    assert sink.closes == [10.0] and live.closes == [None]
    assert transport.closed == ros2.closed == 1
    assert service.transport is None and service.sink is None
    assert service.live is None and service.ros2 is None
    assert service.log_paths == [] and service.log_problem is None
    service._shutdown()  # again: nothing more
    assert len(statuses) == 1 and transport.closed == 1 and sink.closes == [10.0]


def test_the_final_drain_feeds_until_a_failure_then_only_logs(make: Make) -> None:
    service = make()
    pipeline = FailingPipeline(service.config.pipeline, 3, _overflow)
    service.pipeline = pipeline
    sink = Recorder("sink")
    _attach(service, sink=sink)
    samples = [AccelSample(10**9 + i * 10_000_000, 0.5, "imu") for i in range(6)]
    for sample in samples:
        assert service.bus.put(sample)
    service.bus.close()
    service._drain_bus()
    assert pipeline.calls == 3 and service.bus.qsize() == 0
    assert isinstance(service.failure, OverflowError)
    assert service.counters["inputs"] == 6
    assert [item[0] for item in sink.items] == [
        samples[0],
        ESTIMATE_TOPIC,
        samples[1],
        ESTIMATE_TOPIC,
        *samples[2:],
    ]


# -- the loop on a scripted clock ---------------------------------------------------------------


class ScriptedClock:
    """The daemon module's ``time``: ``monotonic_ns`` from a script (then ``step_ns`` on),
    every other function the real one."""

    def __init__(self, script_s: list[float], step_s: float) -> None:
        base = 1_000 * 10**9
        self.values = [base + round(v * 1e9) for v in script_s]
        self.step_ns = round(step_s * 1e9)
        self.base = base
        self.time_ns = time.time_ns
        self.strftime = time.strftime
        self.gmtime = time.gmtime

    def monotonic_ns(self) -> int:
        if len(self.values) > 1:
            return self.values.pop(0)
        value = self.values[0]
        self.values[0] = value + self.step_ns
        return value

    def seconds(self, mono_ns: int) -> float:
        return round((mono_ns - self.base) * 1e-9, 6)


def _scripted_run(
    make: Make,
    monkeypatch: pytest.MonkeyPatch,
    clock: ScriptedClock,
    *,
    duration_s: float,
    watchdog_s: float | None,
    caplog: pytest.LogCaptureFixture,
    waits: list[float | None] | None = None,
) -> tuple[list[float], list[str], list[str]]:
    """(monotonic seconds of each status, systemd notifications, log messages) of a run;
    ``waits`` gets the timeout of each wait for a sample."""
    notified: list[str] = []
    monkeypatch.setattr(systemd, "notify", _recording(notified))
    monkeypatch.setattr(systemd, "watchdog_interval_s", lambda: watchdog_s)
    ended, idle = BurstDriver([]), IdleDriver("second")
    service = make(
        drivers=[ended, idle],
        sources=("sim", "second"),
        log="enabled = false",
        overrides=Overrides(duration_s=duration_s),
    )
    service.start()
    assert ended.finished.wait(10.0)
    monos: list[int] = []
    real_status = service.status

    def status(mono_ns: int | None = None) -> Status:
        assert mono_ns is not None
        monos.append(mono_ns)
        return real_status(mono_ns)

    monkeypatch.setattr(service, "status", status)
    if waits is not None:
        real_get = service.bus.get

        def get(timeout_s: float | None = None) -> Sample | None:
            waits.append(timeout_s)
            return real_get(timeout_s)

        monkeypatch.setattr(service.bus, "get", get)
    monkeypatch.setattr(daemon_module, "time", clock)
    with caplog.at_level(logging.INFO, logger=LOGGER):
        assert _runner(make, service).finish(stop=False) is None
    return [clock.seconds(m) for m in monos], notified, _messages(caplog)


def test_the_loop_keeps_its_periods_and_its_deadline(
    make: Make, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """Every read of the clock 0.3 s later: a status once a period, a watchdog ping
    once 1.2 s have passed since the last one, and the end exactly at the duration."""
    clock = ScriptedClock([0.0], 0.3)
    waits: list[float | None] = []
    statuses, notified, messages = _scripted_run(
        make, monkeypatch, clock, duration_s=3.0, watchdog_s=1.2, caplog=caplog, waits=waits
    )
    assert statuses == [1.2, 2.4, 3.0, 3.3]  # the last one: the shutdown's
    # until the next status, at most 0.1 s, never < 0; the shutdown's drain does not wait
    loop_ns = [100_000_000, 100_000_000, 100_000_000, 0, 100_000_000]
    assert waits[: len(loop_ns)] == [ns * 1e-9 for ns in loop_ns]
    assert set(waits[len(loop_ns) :]) <= {0}
    assert notified == ["READY=1", *["WATCHDOG=1"] * 3, "STOPPING=1"]  # at 0.6, 1.8, 3.0 s
    assert "navkf run: --duration reached, stopping" in messages
    assert "navkf run: every source has ended, stopping" not in messages  # one still runs


def test_after_a_stall_one_status_then_back_to_the_period(
    make: Make, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    clock = ScriptedClock([0.0, 0.5, 2.0, 2.1, 2.2, 2.3, 3.0, 3.1], 0.1)
    statuses, notified, messages = _scripted_run(
        make, monkeypatch, clock, duration_s=3.0, watchdog_s=None, caplog=caplog
    )
    assert statuses == [2.0, 3.0, 3.1]
    assert notified == ["READY=1", "STOPPING=1"]
    assert "navkf run: --duration reached, stopping" in messages


def test_a_source_that_ends_with_nothing_ends_the_run(
    make: Make, caplog: pytest.LogCaptureFixture
) -> None:
    service = make(drivers=[BurstDriver([])], log="enabled = false")
    with caplog.at_level(logging.INFO, logger=LOGGER):
        assert _runner(make, service).finish(stop=False) is None
    assert "navkf run: every source has ended, stopping" in _messages(caplog)


# -- more values --------------------------------------------------------------------------------


def test_each_source_is_built_by_its_name_with_its_options(make: Make) -> None:
    service = make(sources=("primary",))
    (driver,) = service.drivers
    assert driver.source == "primary" and driver.name == "sim"
    service2 = make(sections='[sources.seeded]\ndriver = "sim"\nseed = 11\nrate_hz = 50.0')
    seeded = [d for d in service2.drivers if d.source == "seeded"]
    assert len(seeded) == 1
    options = getattr(seeded[0], "sim_options", None)
    assert options is not None and options.seed == 11 and options.rate_hz == 50.0
    status = service.status()
    assert status.sources == {"primary": {"samples": 0, "driver": "sim", "finished": False}}


def test_the_filter_is_the_configured_one(make: Make) -> None:
    service = make(sections="[filter]\nposition_std_m = 4.5\nfilter_rate_hz = 50.0")
    assert service.pipeline.config == service.config.pipeline
    assert service.pipeline.config.filter_rate_hz == 50.0


def test_the_status_carries_the_filters_ages(make: Make) -> None:
    service = make()
    for sample in (
        AccelSample(10**9, 0.5, "imu"),
        PositionFix(10**9 + 5_000_000, 1.0, 2.0, "gps"),
        VelocityFix(10**9 + 6_000_000, 1.0, 2.0, "gps"),
        AccelSample(10**9 + 10_000_000, 0.5, "imu"),
        AccelSample(10**9 + 20_000_000, 0.5, "imu"),
    ):
        service._handle(sample)
    status = service.status(time.monotonic_ns() + 10**9)
    base = service.pipeline.status(status.stamp_ns)
    assert status.accel_age_s is not None and status.aid_age_s is not None
    assert status.nis_mean is not None
    assert (status.aid_age_s, status.accel_age_s, status.nis_mean) == (
        base.aid_age_s,
        base.accel_age_s,
        base.nis_mean,
    )
    assert status.status == base.status


def test_the_failure_is_the_first_cause_of_invalid(make: Make) -> None:
    service = make()
    service._handle(AccelSample(10**9, 0.5, "imu"))
    service._handle(PositionFix(10**9 + 5_000_000, 1.0, 2.0, "gps"))
    service._handle(AccelSample(10**9 + 10_000_000, 0.5, "imu"))
    first = service.status(service.meters["imu"].last_mono_ns)
    assert first.status == "ok"
    assert first.events[-1] == "status ok: accelerometer and position aid fresh"
    service._note_failure(ValueError("boom"))
    status = service.status()
    changes = [e for e in status.events if e.startswith("status invalid")]
    assert len(changes) == 1
    assert changes[0].startswith("status invalid (was ok): estimation stopped: ValueError: boom")


@pytest.mark.parametrize("outputs", ["sink", "live"])
def test_a_status_goes_to_the_one_output_there_is(make: Make, outputs: str) -> None:
    service = make()
    recorder = Recorder(outputs)
    if outputs == "sink":
        _attach(service, sink=recorder)
    else:
        _attach(service, live=recorder)
    service._publish_status(time.monotonic_ns())
    ((topic, payload, _, stamp),) = cast(list[tuple[str, bytes, int, int]], recorder.items)
    status = wire.decode(STATUS_TOPIC, payload)
    assert topic == STATUS_TOPIC and stamp == status.stamp_ns


class _TwoFileSink(LogSink):
    """A log that rotated: the real file and a second one named after it."""

    reason: ClassVar[str | None] = None

    @property
    def paths(self) -> list[Path]:
        first = next(iter(self._paths))
        return [first, first.with_name(first.stem + "_0002.mcap")]

    def close(self, timeout_s: float = 10.0) -> bool:
        done = super().close(timeout_s)
        if self.reason is None:
            return done
        self.last_error = self.reason.format(second=self.paths[1])
        return False


@pytest.mark.parametrize("failure", [False, True])
def test_a_rotated_log_names_every_file(
    make: Make,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
    failure: bool,
) -> None:
    monkeypatch.setattr(daemon_module, "LogSink", _TwoFileSink)
    service = make(drivers=[BurstDriver(_burst(0.1))])
    if failure:
        service.pipeline = FailingPipeline(service.config.pipeline, 3, _overflow)
    with caplog.at_level(logging.INFO, logger=LOGGER):
        service.start()
        first, second = service.log_paths
        assert _messages(caplog)[-1].endswith(f", log {first}, {second}")
        error = _runner(make, service).finish(stop=False)
    assert service.log_paths == [first, second]
    if failure:
        assert str(error).endswith(f"; log finished: {first}, {second}")
    else:
        assert error is None
        assert _messages(caplog)[-1] == f"navkf run: log finished: {first}, {second}"


@pytest.mark.parametrize(
    ("reason", "said"),
    [
        ("a write failed", "{first}, {second}: a write failed"),
        ("{second}: File too large", "{second}: File too large"),
    ],
)
def test_an_unfinished_rotated_log_names_its_files_once(
    make: Make, monkeypatch: pytest.MonkeyPatch, reason: str, said: str
) -> None:
    monkeypatch.setattr(_TwoFileSink, "reason", reason)
    monkeypatch.setattr(daemon_module, "LogSink", _TwoFileSink)
    service = make(drivers=[BurstDriver(_burst(0.1))])
    service.start()
    first, second = service.log_paths
    error = _runner(make, service).finish(stop=False)
    assert isinstance(error, NavkfError)
    assert service.log_problem is not None
    assert service.log_problem.startswith(said.format(first=first, second=second) + " (the file")


class _StubbornSession:
    """A real session whose ``close`` closes it, then raises."""

    def __init__(self, session: Any) -> None:
        self.session = session

    def __getattr__(self, name: str) -> Any:
        return getattr(self.session, name)

    def close(self) -> None:
        self.session.close()
        raise RuntimeError("close failed too")


def test_a_failed_start_raises_its_own_error_even_if_closing_fails(
    make: Make, monkeypatch: pytest.MonkeyPatch
) -> None:
    sessions = recorded_sessions(monkeypatch, wrap=_StubbornSession)

    def failing(*args: Any) -> ServiceTransport:
        raise TransportError("cannot declare zenoh publishers: injected")

    monkeypatch.setattr(daemon_module, "ServiceTransport", failing)
    service = make(drivers=[IdleDriver()])
    with pytest.raises(TransportError, match="injected"):
        service.start()
    assert len(sessions) == 1 and sessions[0].is_closed()
