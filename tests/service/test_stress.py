"""The daemon under stress: failures in the loop, a full disk, a stuck or failing log writer,
a second daemon for the same vehicle, SIGKILL, concurrent Zenoh queries.

In-process tests drive a real :class:`~navkf.service.daemon.Service` (real Zenoh session
on TCP loopback, real MCAP files) with a driver that pushes a known burst of simulator
samples; subprocess tests run `navkf run` itself. Every wait is bounded and every process
is killed in ``finally``.
"""

from __future__ import annotations

import logging
import resource
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, ClassVar

import pytest

from navkf.client import Client
from navkf.config.service import ServiceConfig, load_config
from navkf.config.zenoh import ZenohSettings, open_session
from navkf.core.pipeline import Pipeline
from navkf.core.samples import AccelSample, Estimate, PositionFix, Sample, Status, Truth
from navkf.drivers.base import Driver
from navkf.errors import NavkfError, TransportError
from navkf.logs import LogReader, LogWriter
from navkf.replay import verify_log
from navkf.service import daemon as daemon_module
from navkf.service.daemon import Service
from navkf.service.log_sink import LogSink
from navkf.service.zenoh_io import ServiceTransport
from navkf.sim import SimConfig, simulate
from navkf.sim.stream import block_samples
from tests.conftest import daemon_env as _env
from tests.conftest import free_port
from tests.service._sessions import recorded_sessions

VEHICLE = "stress"


def _config(tmp_path: Path, port: int) -> ServiceConfig:
    path = tmp_path / "navkf.toml"
    path.write_text(
        f"""
        [vehicle]
        name = "{VEHICLE}"
        [sources.sim]
        driver = "sim"
        [zenoh]
        listen = ["tcp/127.0.0.1:{port}"]
        [log]
        dir = "{tmp_path / "logs"}"
        """,
        encoding="utf-8",
    )
    return load_config(path)


def _burst(duration_s: float = 3.0) -> list[Sample]:
    return list(block_samples(simulate(duration_s, SimConfig(seed=3))))


class BurstDriver(Driver):
    """Pushes a fixed list of samples at once, then ends: a known count on the bus."""

    name: ClassVar[str] = "burst"

    def __init__(self, samples: list[Sample]) -> None:
        super().__init__(source="sim")
        self._samples: list[Sample] | None = samples

    def poll(self) -> Iterable[Sample] | None:
        samples, self._samples = self._samples, None
        return samples


class FailingPipeline(Pipeline):
    """The real pipeline, except that its ``fail_at``-th feed raises a non-navkf error."""

    def __init__(self, config: Any, fail_at: int) -> None:
        super().__init__(config)
        self.fail_at = fail_at
        self.calls = 0

    def feed(self, sample: Any) -> Estimate | None:
        self.calls += 1
        if self.calls >= self.fail_at:
            raise OverflowError(34, "Numerical result out of range")
        return super().feed(sample)


def _service(config: ServiceConfig, samples: list[Sample]) -> tuple[Service, list[Status]]:
    statuses: list[Status] = []
    service = Service(config, on_status=lambda status, _: statuses.append(status))
    service.drivers = [BurstDriver(samples)]
    return service, statuses


def _log_messages(path: Path) -> list[Any]:
    with LogReader(path) as reader:
        assert reader.finished, f"{path} not finished"
        assert not reader.problems
        return [sample for _, sample in reader.iter_samples()]


def _inputs(samples: Iterable[Any]) -> list[Any]:
    return [s for s in samples if isinstance(s, AccelSample | PositionFix)]


# -- the final bus drain ----------------------------------------------------------------------


def test_shutdown_processes_every_sample_the_drivers_decoded(tmp_path: Path) -> None:
    """Stop requested while the whole burst still waits on the bus: the final drain must
    process all of it (inputs = the driver's decoded count minus truth)."""
    samples = _burst()
    n_inputs = len(_inputs(samples))
    n_truth = sum(isinstance(s, Truth) for s in samples)
    service, statuses = _service(_config(tmp_path, free_port()), samples)
    service.start()
    (driver,) = service.drivers
    assert driver.finished.wait(10.0)
    assert service.bus.qsize() == len(samples)  # nothing processed yet: it is all left to the drain
    service.request_stop()
    service.run()
    final = statuses[-1]
    assert driver.counters["decoded"] == len(samples)
    assert final.counters["inputs"] == n_inputs == driver.counters["decoded"] - n_truth
    assert final.counters["truth"] == n_truth
    assert final.counters["bus_dropped"] == 0
    logged = _log_messages(service.log_paths[0])
    assert _inputs(logged) == _inputs(samples)  # every input logged, in order
    estimates = [s for s in logged if isinstance(s, Estimate)]
    assert (
        final.counters["estimates"]
        == len(estimates)
        > 0.9 * sum(isinstance(s, AccelSample) for s in samples)
    )


# -- a failure inside the loop ----------------------------------------------------------------


@pytest.mark.parametrize("where", ["loop", "final drain"])
def test_a_failure_in_the_filter_finishes_the_log_and_stops_with_one_error(
    tmp_path: Path, where: str
) -> None:
    samples = _burst()
    n_inputs = len(_inputs(samples))
    config = _config(tmp_path, free_port())
    service, statuses = _service(config, samples)
    pipeline = FailingPipeline(config.pipeline, fail_at=50)
    service.pipeline = pipeline
    service.start()
    assert service.drivers[0].finished.wait(10.0)
    if where == "final drain":
        service.request_stop()
    t0 = time.monotonic()
    with pytest.raises(NavkfError) as info:
        service.run()
    assert time.monotonic() - t0 < 10.0
    message = str(info.value)
    assert message.startswith("estimation stopped by an internal error: OverflowError: ")
    assert "log finished: " in message and "\n" not in message
    assert isinstance(info.value.__cause__, OverflowError)
    # the failed filter is never fed again: not in the loop, not by the shutdown
    assert pipeline.calls == 50
    final = statuses[-1]
    assert final.status == "invalid"
    assert any(e.startswith("estimation stopped: OverflowError") for e in final.events)
    assert final.counters["inputs"] == n_inputs  # the backlog was logged, not dropped
    logged = _log_messages(service.log_paths[0])
    assert _inputs(logged) == _inputs(samples)
    logged_statuses = [s for s in logged if isinstance(s, Status)]
    assert logged_statuses[-1].status == "invalid"
    estimates = [s for s in logged if isinstance(s, Estimate)]
    assert 0 < len(estimates) < 50


_INJECTED = """
import sys
from navkf.core.pipeline import Pipeline
from navkf.cli import main
real, calls = Pipeline.feed, [0]
def feed(self, sample):
    calls[0] += 1
    if calls[0] >= 150:
        raise OverflowError(34, "Numerical result out of range")
    return real(self, sample)
Pipeline.feed = feed
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_navkf_run_with_a_failing_filter_exits_1_promptly_with_a_finished_log(
    tmp_path: Path,
) -> None:
    log_dir = tmp_path / "L"
    port = free_port()
    args = ["run", "--duration", "30", "--log-dir", str(log_dir)]
    args += ["--listen", f"tcp/127.0.0.1:{port}", "--vehicle", VEHICLE]
    t0 = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-c", _INJECTED, *args],
        capture_output=True,
        text=True,
        timeout=60,
        env=_env(),
    )
    elapsed = time.monotonic() - t0
    assert done.returncode == 1, done.stderr
    assert elapsed < 20.0, "the daemon must stop at the failure, not at --duration"
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("navkf: error:")]
    assert len(errors) == 1, done.stderr
    assert "OverflowError" in errors[0] and "log finished" in errors[0]
    (path,) = sorted(log_dir.glob("*.mcap"))
    logged = _log_messages(path)
    assert [s for s in logged if isinstance(s, Status)][-1].status == "invalid"


# -- the log sink -----------------------------------------------------------------------------


def test_log_thread_survives_an_unexpected_exception_and_reports_it(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "sink.mcap"
    sink = LogSink(LogWriter(path), drain_interval_s=0.01)
    with caplog.at_level(logging.ERROR, logger="navkf.service"):
        sink.offer(("not a sample", 5))  # type: ignore[arg-type]  # TypeError in the thread
        sink.offer(("not a sample", 6))  # type: ignore[arg-type]
        sink.offer((AccelSample(7, 0.25), 7))
        assert sink.close(5.0)
    assert sink.counters()["log_errors"] == 2
    assert sink.last_error.startswith("TypeError: not a sample")
    # on stderr once per kind, not once per message
    reports = [r.getMessage() for r in caplog.records if "TypeError" in r.getMessage()]
    assert len(reports) == 1 and "log_errors" in reports[0]
    logged = _log_messages(path)
    assert logged == [AccelSample(7, 0.25)], "the thread must go on after the failure"


class _StuckWriter(LogWriter):
    """A writer whose first write blocks until released; records any close during a write."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.entered = threading.Event()
        self.release = threading.Event()
        self.writing = False
        self.closed_while_writing = False

    def write_raw(self, *args: Any, **kwargs: Any) -> None:
        self.writing = True
        self.entered.set()
        self.release.wait(10.0)
        try:
            super().write_raw(*args, **kwargs)
        finally:
            self.writing = False

    def close(self) -> None:
        self.closed_while_writing |= self.writing
        super().close()


def test_close_never_closes_the_writer_under_a_stuck_thread(tmp_path: Path) -> None:
    writer = _StuckWriter(tmp_path / "stuck.mcap")
    sink = LogSink(writer, drain_interval_s=0.01)
    sink.offer(("/navkf/accel", b'{"x": 1}', 5, 5))
    assert writer.entered.wait(5.0)
    t0 = time.monotonic()
    assert sink.close(0.2) is False
    assert time.monotonic() - t0 < 2.0
    assert sink.stuck and "still busy" in sink.last_error
    assert not writer.closed_while_writing and not writer.closed
    writer.release.set()  # the disk comes back: the thread finishes the file itself
    deadline = time.monotonic() + 5.0
    while not sink.finished and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sink.finished and writer.closed and not writer.closed_while_writing


# -- starting -------------------------------------------------------------------------------


def test_a_failed_start_closes_the_zenoh_session(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sessions = recorded_sessions(monkeypatch)

    def failing_transport(*args: Any) -> ServiceTransport:
        raise TransportError("cannot declare zenoh publishers: injected")

    monkeypatch.setattr(daemon_module, "ServiceTransport", failing_transport)
    service = Service(_config(tmp_path, free_port()))
    with pytest.raises(TransportError, match="injected"):
        service.start()
    assert len(sessions) == 1 and sessions[0].is_closed()
    assert not (tmp_path / "logs").exists(), "nothing may start after a failed start"


def test_a_log_name_taken_meanwhile_is_never_overwritten(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two daemons picking the same name: the second must open another file, not clobber."""
    logs = tmp_path / "logs"
    logs.mkdir()
    taken = logs / f"navkf-{VEHICLE}-20260101T000000Z.mcap"
    real = daemon_module.log_path
    calls: list[Path] = []

    def racing(directory: Path, vehicle: str, now_ns: int | None = None) -> Path:
        path = real(directory, vehicle, now_ns)
        if not calls:  # the other daemon creates the file right after we looked
            path = taken
            taken.write_bytes(b"the other daemon's log")
        calls.append(path)
        return path

    monkeypatch.setattr(daemon_module, "log_path", racing)
    service, _ = _service(_config(tmp_path, free_port()), _burst(0.5))
    service.start()
    service.request_stop()
    service.run()
    assert taken.read_bytes() == b"the other daemon's log"
    (path,) = service.log_paths
    assert path != taken and path.parent == logs and len(calls) == 2
    assert _inputs(_log_messages(path))


# -- Zenoh queries from many threads ----------------------------------------------------------


class _FakeQuery:
    key_expr = f"navkf/{VEHICLE}/estimate"

    def __enter__(self) -> _FakeQuery:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def reply(self, *args: Any, **kwargs: Any) -> None:
        pass

    def reply_err(self, *args: Any, **kwargs: Any) -> None:
        pass


def test_query_counter_is_exact_under_concurrent_callbacks() -> None:
    """zenoh runs query callbacks on its own threads, several at once."""
    settings = ZenohSettings(
        config_file=None,
        mode="peer",
        listen=(f"tcp/127.0.0.1:{free_port()}",),
        connect=(),
        explicit=frozenset(("mode", "listen", "connect")),
    )
    transport = ServiceTransport(open_session(settings), VEHICLE)
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        transport.publish_estimate(b"{}")

        def hammer() -> None:
            for _ in range(2000):
                transport._on_query(_FakeQuery())  # type: ignore[arg-type]

        threads = [threading.Thread(target=hammer) for _ in range(8)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(30.0)
        assert transport.counters["zenoh_queries"] == 8 * 2000
    finally:
        sys.setswitchinterval(old_interval)
        transport.close()


# -- subprocess daemons -----------------------------------------------------------------------


def _navkf(*args: str) -> list[str]:
    return [sys.executable, "-m", "navkf", *args]


def _kill(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


def _start_daemon(
    tmp_path: Path,
    name: str,
    vehicle: str,
    *args: str,
    preexec_fn: Callable[[], None] | None = None,
) -> tuple[subprocess.Popen[bytes], Path]:
    err_path = tmp_path / f"{name}.stderr"
    with open(err_path, "wb") as err:
        proc = subprocess.Popen(
            _navkf("run", "--vehicle", vehicle, *args),
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=_env(),
            preexec_fn=preexec_fn,
        )
    return proc, err_path


@pytest.fixture
def procs() -> Iterator[list[subprocess.Popen[bytes]]]:
    started: list[subprocess.Popen[bytes]] = []
    try:
        yield started
    finally:
        for proc in started:
            _kill(proc)


LOG_CAP_BYTES = 40_000


def _cap_log_size() -> None:
    # a stand-in for a full disk (`ulimit -f`); SIGXFSZ ignored: writes fail with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (LOG_CAP_BYTES, LOG_CAP_BYTES))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


@pytest.mark.slow
def test_disk_full_keeps_estimating_and_sigterm_exits_promptly(
    tmp_path: Path, procs: list[subprocess.Popen[bytes]]
) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_dir = tmp_path / "logs"
    proc, err_path = _start_daemon(
        tmp_path,
        "full",
        VEHICLE,
        "--listen",
        endpoint,
        "--log-dir",
        str(log_dir),
        preexec_fn=_cap_log_size,
    )
    procs.append(proc)
    with Client(endpoint) as client:
        assert client.wait_alive(VEHICLE, 30.0), err_path.read_text()
        statuses = client.subscribe(VEHICLE, kind="status")
        estimates = client.subscribe(VEHICLE)
        # wait (bounded) for the log to hit the cap: the status counts the write errors
        errors_seen: Status | None = None
        deadline = time.monotonic() + 40.0
        while errors_seen is None and time.monotonic() < deadline:
            message = statuses.get(0.5)
            status = None if message is None else message.sample
            if isinstance(status, Status) and status.counters.get("log_errors", 0) > 0:
                errors_seen = status
        assert errors_seen is not None, "the capped log never failed: " + err_path.read_text()
        assert errors_seen.counters["log_lost"] > 0
        # and estimation goes on: fresh estimates keep coming after the log failed
        while estimates.get(0) is not None:
            pass
        fresh = [m for _ in range(50) if (m := estimates.get(1.0)) is not None]
        assert len(fresh) >= 40
        before = errors_seen.counters["estimates"]
        assert all(isinstance(m.sample, Estimate) and m.sample.seq > before for m in fresh)
    proc.send_signal(signal.SIGTERM)
    t0 = time.monotonic()
    rc = proc.wait(timeout=30)
    elapsed = time.monotonic() - t0
    stderr = err_path.read_text()
    assert rc == 1, stderr
    assert elapsed < 12.0, f"shutdown took {elapsed:.1f} s"
    assert "Traceback" not in stderr
    errors = [line for line in stderr.splitlines() if line.startswith("navkf: error:")]
    assert len(errors) == 1 and "log not finished" in errors[0] and "File too large" in errors[0]
    assert "navkf log recover" in errors[0]
    (path,) = sorted(log_dir.glob("*.mcap"))
    assert path.stat().st_size <= LOG_CAP_BYTES
    with LogReader(path) as reader:
        kinds = {p.kind for p in reader.problems}
        readable = sum(1 for _ in reader.iter_raw())
    assert kinds == {"unfinished"}, kinds  # a clean prefix: nothing torn, nothing corrupt
    assert readable > 0


@pytest.mark.slow
def test_a_second_daemon_for_the_same_vehicle_refuses_to_start(
    tmp_path: Path, procs: list[subprocess.Popen[bytes]]
) -> None:
    first_port, second_port = free_port(), free_port()
    first = f"tcp/127.0.0.1:{first_port}"
    proc, err_path = _start_daemon(tmp_path, "first", VEHICLE, "--listen", first, "--no-log")
    procs.append(proc)
    with Client(first) as client:
        assert client.wait_alive(VEHICLE, 30.0), err_path.read_text()
        second = [f"tcp/127.0.0.1:{second_port}", first]
        t0 = time.monotonic()
        done = subprocess.run(
            _navkf(
                "run",
                "--vehicle",
                VEHICLE,
                "--listen",
                second[0],
                "--connect",
                second[1],
                "--log-dir",
                str(tmp_path / "second-logs"),
                "--duration",
                "20",
            ),
            capture_output=True,
            text=True,
            timeout=60,
            env=_env(),
        )
        assert done.returncode == 2, done.stderr
        assert time.monotonic() - t0 < 15.0
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1, done.stderr
        assert lines[0].startswith("navkf: config error: ") and "already running" in lines[0]
        assert f"navkf/{VEHICLE}/alive" in lines[0]
        assert not (tmp_path / "second-logs").exists(), "the refused daemon must log nothing"
        # the first one is untouched and still publishing
        assert proc.poll() is None
        sub = client.subscribe(VEHICLE)
        assert sub.get(5.0) is not None
        # another vehicle on the same network starts fine (the check is per vehicle)
        other = subprocess.run(
            _navkf(
                "run",
                "--vehicle",
                "other",
                "--listen",
                second[0],
                "--connect",
                first,
                "--no-log",
                "--duration",
                "1",
            ),
            capture_output=True,
            text=True,
            timeout=60,
            env=_env(),
        )
        assert other.returncode == 0, other.stderr
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0


@pytest.mark.slow
def test_verify_of_a_sigkilled_daemons_log_is_identical(
    tmp_path: Path, procs: list[subprocess.Popen[bytes]]
) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_dir = tmp_path / "logs"
    proc, err_path = _start_daemon(
        tmp_path, "killed", VEHICLE, "--listen", endpoint, "--log-dir", str(log_dir)
    )
    procs.append(proc)
    with Client(endpoint) as client:
        assert client.wait_alive(VEHICLE, 30.0), err_path.read_text()
        sub = client.subscribe(VEHICLE)
        seen = 0
        deadline = time.monotonic() + 20.0
        while seen < 250 and time.monotonic() < deadline:  # > 1 flush interval of data
            if sub.get(0.5) is not None:
                seen += 1
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=10) == -signal.SIGKILL
    (path,) = sorted(log_dir.glob("*.mcap"))
    with LogReader(path) as reader:
        assert not reader.finished
    result = verify_log(path)
    assert result.identical, result.describe()
    assert result.cut and result.recorded > 100
    assert 0 <= result.unrecorded <= 1  # at most the last input's estimate was cut off
    done = subprocess.run(
        _navkf("replay", "--verify", str(path)), capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "identical" in done.stdout
