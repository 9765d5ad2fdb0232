"""`navkf run` as a real subprocess, watched over real Zenoh sessions on TCP loopback.

One daemon run (module fixture) is observed from this process (navkf.client)
and from a `navkf echo` subprocess: estimates, status, liveliness, get, then
SIGTERM; the tests check what was recorded. The MCAP it leaves is read back and
replayed through the pipeline. Every wait is bounded; processes are killed in
``finally``.
"""

from __future__ import annotations

import itertools
import signal
import socket
import subprocess
import threading
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from navkf.client import Client, Message
from navkf.config.service import load_config
from navkf.core import wire
from navkf.core.pipeline import Pipeline
from navkf.core.samples import AccelSample, Estimate, PositionFix, Status, Truth
from navkf.logs import LogReader
from navkf.replay.verify import first_mismatch
from navkf.service.clock import SensorClock
from tests.conftest import daemon_env as _env
from tests.conftest import free_port
from tests.conftest import kill_process as stop
from tests.conftest import navkf_argv as navkf

VEHICLE = "t1"
COLLECT_S = 3.0


@dataclass
class LiveRun:
    config_path: Path
    log_dir: Path
    appeared: bool = False
    disappeared: bool = False
    estimates: list[Message] = field(default_factory=list)
    statuses: list[Message] = field(default_factory=list)
    window_s: float = 0.0
    seq_before_get: int = -1
    got: Estimate | Status | None = None
    got_status: Estimate | Status | None = None
    echo_rc: int | None = None
    echo_out: bytes = b""
    piped_line: bytes = b""
    piped_rc: int | None = None
    piped_err: bytes = b""
    rc: int | None = None
    stderr: str = ""
    notify: list[str] = field(default_factory=list)


@pytest.fixture(scope="module")
def live_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveRun]:
    tmp = tmp_path_factory.mktemp("live")
    port = free_port()
    log_dir = tmp / "logs"
    config_path = tmp / "navkf.toml"
    config_path.write_text(
        f"""
        [vehicle]
        name = "{VEHICLE}"
        [sources.sim]
        driver = "sim"
        seed = 7
        aid_rate_hz = 2.0
        aid_latency_s = 0.15
        [filter]
        nis_gate = 12.0
        [zenoh]
        listen = ["tcp/127.0.0.1:{port}"]
        [log]
        dir = "{log_dir}"
        """,
        encoding="utf-8",
    )
    run = LiveRun(config_path, log_dir)
    err_path = tmp / "stderr.txt"
    endpoint = f"tcp/127.0.0.1:{port}"
    # systemd's notify protocol, played by this process: a datagram socket
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp / "notify.sock"))
    notify.settimeout(0.1)
    # read as systemd does, all along: the kernel queues only max_dgram_qlen datagrams
    listening = threading.Event()
    listening.set()

    def listen() -> None:
        while listening.is_set():
            try:
                run.notify.append(notify.recv(4096).decode())
            except TimeoutError:
                continue

    listener = threading.Thread(target=listen, daemon=True)
    env = {**_env(), "NOTIFY_SOCKET": str(tmp / "notify.sock"), "WATCHDOG_USEC": "1000000"}
    listener.start()
    with open(err_path, "wb") as err:
        daemon = subprocess.Popen(
            navkf("run", "--config", str(config_path)),
            stdout=subprocess.DEVNULL,
            stderr=err,
            env=env,
        )
    echo: subprocess.Popen[bytes] | None = None
    try:
        with Client(endpoint) as nk:
            watch = nk.watch(VEHICLE)
            run.appeared = watch.wait(VEHICLE, True, timeout_s=30)
            assert run.appeared, "daemon never became alive"
            est_sub = nk.subscribe(VEHICLE)
            status_sub = nk.subscribe(VEHICLE, kind="status")
            echo = subprocess.Popen(
                navkf("echo", "--connect", endpoint, "--vehicle", VEHICLE, "--count", "5"),
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                env=_env(),
            )
            t0 = time.monotonic()
            while time.monotonic() - t0 < COLLECT_S:
                message = est_sub.get(0.1)
                if message is not None:
                    run.estimates.append(message)
            run.window_s = time.monotonic() - t0
            run.seq_before_get = run.estimates[-1].sample.seq if run.estimates else -1
            run.got = nk.latest(VEHICLE, timeout_s=5)
            run.got_status = nk.latest(VEHICLE, "status", timeout_s=5)
            run.echo_out, _ = echo.communicate(timeout=30)
            run.echo_rc = echo.returncode
            # `navkf echo --json | head -n 1`: the reader goes away after one line
            piped = subprocess.Popen(
                navkf("echo", "--connect", endpoint, "--vehicle", VEHICLE, "--json"),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                env=_env(),
            )
            assert piped.stdout is not None and piped.stderr is not None
            run.piped_line = piped.stdout.readline()
            piped.stdout.close()
            try:
                run.piped_rc = piped.wait(timeout=20)
            finally:
                if piped.poll() is None:
                    piped.kill()
                    piped.wait()
            run.piped_err = piped.stderr.read()
            daemon.send_signal(signal.SIGTERM)
            run.rc = daemon.wait(timeout=30)
            run.disappeared = watch.wait(VEHICLE, False, timeout_s=10)
            while (message := est_sub.get(0.2)) is not None:  # published before shutdown
                run.estimates.append(message)
            while (message := status_sub.get(0.05)) is not None:
                run.statuses.append(message)
    finally:
        if echo is not None:
            stop(echo)
        stop(daemon)
        listening.clear()
        listener.join(timeout=5)
        notify.setblocking(False)
        while True:  # what came after the listener's last read
            try:
                run.notify.append(notify.recv(4096).decode())
            except BlockingIOError:
                break
        notify.close()
    run.stderr = err_path.read_text("utf-8", errors="replace")
    yield run


slow = pytest.mark.slow  # the live-run tests; the clock tests below are fast


@slow
def test_exits_zero_on_sigterm_without_traceback(live_run: LiveRun) -> None:
    assert live_run.rc == 0, live_run.stderr
    assert "Traceback" not in live_run.stderr


@slow
def test_systemd_notify_ready_watchdog_stopping(live_run: LiveRun) -> None:
    assert live_run.notify[0] == "READY=1"
    assert live_run.notify.count("WATCHDOG=1") >= 3  # every 0.5 s over a ~4 s run
    assert live_run.notify[-1] == "STOPPING=1"
    assert set(live_run.notify) == {"READY=1", "WATCHDOG=1", "STOPPING=1"}


@slow
def test_estimates_arrive_at_100hz_with_consecutive_seq(live_run: LiveRun) -> None:
    samples = [m.sample for m in live_run.estimates]
    assert all(isinstance(s, Estimate) for s in samples)
    seqs = [s.seq for s in samples]
    assert len(seqs) > 100
    assert all(b - a == 1 for a, b in itertools.pairwise(seqs)), "a seq was skipped"
    stamps = [s.stamp_ns for s in samples]
    assert {b - a for a, b in itertools.pairwise(stamps)} == {10_000_000}
    assert all(m.key == f"navkf/{VEHICLE}/estimate" for m in live_run.estimates)
    # a real-time source: roughly 100 per second of wall time (loose, a loaded CI box)
    in_window = sum(1 for m in live_run.estimates if m.sample.seq <= live_run.seq_before_get)
    assert in_window >= 0.6 * 100 * live_run.window_s


@slow
def test_status_at_1hz_with_counters_and_source_rates(live_run: LiveRun) -> None:
    statuses = [m.sample for m in live_run.statuses]
    assert len(statuses) >= 3, "expected a status per second over ~4 s"
    assert all(isinstance(s, Status) for s in statuses)
    gaps_s = [(b.stamp_ns - a.stamp_ns) * 1e-9 for a, b in itertools.pairwise(statuses)]
    # the last status is the shutdown one, at any time after the previous tick
    assert all(0.5 < g < 1.5 for g in gaps_s[:-1]), gaps_s
    last = statuses[-1]
    assert isinstance(last, Status)
    for key in ("inputs", "bus_dropped", "log_dropped", "zenoh_estimates_put"):
        assert key in last.counters
    assert last.counters["bus_dropped"] == 0 and last.counters["log_dropped"] == 0
    # the shutdown status comes after the final bus drain: every sample the source put on
    # the bus was processed (inputs) or counted as truth, none left behind
    decoded = last.sources["sim"]["decoded"]
    assert last.counters["inputs"] + last.counters["truth"] == decoded > 300
    assert last.counters["bus_put"] == decoded
    sim = last.sources["sim"]
    assert sim["driver"] == "sim" and "age_s" in sim and "rate_hz" in sim
    steady = statuses[1]
    assert isinstance(steady, Status)
    assert 60.0 < steady.sources["sim"]["accel_rate_hz"] < 140.0
    assert last.nis_mean is not None


@slow
def test_liveliness_appears_and_disappears_with_the_process(live_run: LiveRun) -> None:
    assert live_run.appeared
    assert live_run.disappeared


@slow
def test_get_answers_the_latest_estimate(live_run: LiveRun) -> None:
    got = live_run.got
    assert isinstance(got, Estimate)
    assert got.seq >= live_run.seq_before_get
    published = {m.sample.seq: m.sample for m in live_run.estimates}
    assert published[got.seq] == got
    assert isinstance(live_run.got_status, Status)


@slow
def test_echo_subprocess_prints_json_lines(live_run: LiveRun) -> None:
    assert live_run.echo_rc == 0
    lines = live_run.echo_out.decode().splitlines()
    assert len(lines) == 5
    samples = [wire.decode("/navkf/estimate", line.encode()) for line in lines]
    seqs = [s.seq for s in samples if isinstance(s, Estimate)]
    assert seqs == list(range(seqs[0], seqs[0] + 5))


@slow
def test_echo_into_a_closed_pipe_is_a_normal_end(live_run: LiveRun) -> None:
    assert live_run.piped_line.startswith(b'{"schema_version":1')
    assert live_run.piped_rc == 0  # like `| head -n 1`: not a failure
    assert b"Traceback" not in live_run.piped_err and b"Error" not in live_run.piped_err


@slow
def test_sigterm_leaves_a_finished_mcap_that_replays_bit_for_bit(live_run: LiveRun) -> None:
    paths = sorted(live_run.log_dir.glob("*.mcap"))
    assert len(paths) == 1
    with LogReader(paths[0]) as reader:
        assert reader.finished
        assert not reader.problems
        assert "navkf.service" in reader.metadata
        records = [sample for _, sample in reader.iter_samples()]
    kinds = {type(s) for s in records}
    assert kinds == {AccelSample, PositionFix, Truth, Estimate, Status}
    logged = [s for s in records if isinstance(s, Estimate)]
    pipeline = Pipeline(load_config(live_run.config_path).pipeline)
    replayed = [
        e
        for s in records
        if isinstance(s, AccelSample | PositionFix)
        if (e := pipeline.feed(s)) is not None
    ]
    mismatch = first_mismatch(logged, replayed)
    assert mismatch is None, mismatch.describe()
    # what subscribers saw over Zenoh is exactly what was logged
    by_seq = {e.seq: e for e in logged}
    # (in wire form: an initializing estimate's NaN position is never == itself; the
    # sources start before the log, so a subscriber may well see those first estimates)
    assert all(
        wire.encode(by_seq[m.sample.seq]) == wire.encode(m.sample) for m in live_run.estimates
    )
    # the config the log was made with travels in it
    config_toml = tomllib.loads(_meta(paths[0])["config_toml"])
    assert config_toml["vehicle"]["name"] == VEHICLE


@slow
def test_navkf_replay_verify_reproduces_the_live_log(live_run: LiveRun) -> None:
    """The replay CLI takes the [filter] from the log's metadata (nis_gate 12 here)."""
    (path,) = sorted(live_run.log_dir.glob("*.mcap"))
    done = subprocess.run(
        navkf("replay", "--verify", str(path)), capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "identical" in done.stdout
    assert "navkf.service" in done.stdout


def _meta(path: Path) -> dict[str, str]:
    with LogReader(path) as reader:
        return dict(reader.metadata["navkf.service"])


# -- the status clock ---------------------------------------------------------------------------


def test_sensor_clock_extrapolates_from_the_latest_stamp_by_monotonic_time() -> None:
    clock = SensorClock()
    clock.observe(stamp_ns=5_000_000_000, mono_ns=1_000_000_000)
    # exactly the stamp plus the monotonic time elapsed since it arrived, on either side
    assert clock.now_ns(1_000_000_000) == 5_000_000_000
    assert clock.now_ns(1_250_000_000) == 5_250_000_000
    assert clock.now_ns(900_000_000) == 4_900_000_000  # asked about an earlier instant
    # a newer stamp re-anchors; the epoch of the source does not matter
    clock.observe(stamp_ns=5_010_000_000, mono_ns=1_300_000_000)
    assert clock.now_ns(1_300_000_000) == 5_010_000_000
    assert clock.now_ns(1_800_000_000) == 5_510_000_000
    # an older (late) stamp does not move "now" back
    clock.observe(stamp_ns=4_000_000_000, mono_ns=1_900_000_000)
    assert clock.now_ns(1_900_000_000) == 5_610_000_000


def test_sensor_clock_is_wall_time_before_the_first_sample_and_runs_with_monotonic() -> None:
    clock = SensorClock()
    before = time.time_ns()
    now = clock.now_ns()
    assert before <= now <= time.time_ns()
    clock.observe(stamp_ns=42, mono_ns=time.monotonic_ns())
    time.sleep(0.02)
    elapsed = clock.now_ns() - 42
    assert 20_000_000 <= elapsed < 2_000_000_000
