"""Process faults through the real daemon: SIGKILL, SIGTERM, restart, a full disk.

Each test runs `navkf run` (the built-in simulator at 100 Hz, real time) as a
subprocess with Zenoh on a free loopback port and its MCAP log in a temporary
folder, and subscribes from this process. What was lost is measured against
what the subscriber saw (the same bytes the log holds). Existing neighbours
not repeated here: ``tests/service/test_stress.py`` (RLIMIT_FSIZE log cap →
exit 1 with a valid prefix, SIGKILL → ``replay --verify`` identical, a second
daemon refused), ``tests/logs/test_recover.py`` (a bare SIGKILLed writer loses
≤ 1 s), ``tests/service/test_daemon.py`` (SIGTERM → finished log, replayed).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from navkf.client import Client, Message
from navkf.core.samples import Estimate, Status
from navkf.logs import LogReader
from tests.conftest import free_port, run_navkf
from tests.faults._daemon import (
    Daemon,
    encoded,
    estimates_of,
    log_records,
    seq_gaps,
    statuses_of,
    write_config,
)

VEHICLE = "faults"
FLUSH_INTERVAL_S = 1.0  # LogWriter's default: the bound on what a crash may lose
SIM = {"driver": "sim", "seed": 11}


def _config(tmp: Path, port: int, log_dir: Path, **log: object) -> Path:
    return write_config(
        tmp / "navkf.toml",
        vehicle=VEHICLE,
        source=SIM,
        log_dir=log_dir,
        zenoh={"listen": [f"tcp/127.0.0.1:{port}"]},
        log=log,
    )


class Received:
    """Estimates and statuses a callback subscription collected (thread-safe append)."""

    def __init__(self, client: Client) -> None:
        self.estimates: list[Estimate] = []
        self.statuses: list[Status] = []
        self._lock = threading.Lock()
        self.sub = client.subscribe(VEHICLE, callback=self._on)
        client.subscribe(VEHICLE, kind="status", callback=self._on)

    def _on(self, message: Message) -> None:
        with self._lock:
            if isinstance(message.sample, Estimate):
                self.estimates.append(message.sample)
            elif isinstance(message.sample, Status):
                self.statuses.append(message.sample)

    def wait(self, predicate: object, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():  # type: ignore[operator]
                return True
            time.sleep(0.02)
        return False


def _wait_estimates(rx: Received, n: int, daemon: Daemon, timeout_s: float = 40.0) -> None:
    assert rx.wait(lambda: len(rx.estimates) >= n, timeout_s), daemon.stderr


# -- SIGKILL → navkf log recover ----------------------------------------------------------------


def test_sigkill_then_recover_loses_at_most_the_flush_interval(tmp_path: Path) -> None:
    port = free_port()
    log_dir = tmp_path / "logs"
    with (
        Daemon(_config(tmp_path, port, log_dir)) as daemon,
        Client(f"tcp/127.0.0.1:{port}") as client,
    ):
        rx = Received(client)
        _wait_estimates(rx, 450, daemon)  # > 4 flush intervals of data
        daemon.proc.send_signal(signal.SIGKILL)
        assert daemon.proc.wait(timeout=10) == -signal.SIGKILL
        time.sleep(0.2)  # what was in flight on the socket
        seen = list(rx.estimates)
    (path,) = sorted(log_dir.glob("*.mcap"))
    with LogReader(path) as reader:
        assert not reader.finished
    out = tmp_path / "recovered.mcap"
    done = run_navkf("log", "recover", path, "-o", out)
    assert done.returncode == 0, done.stderr
    assert "not finished" in done.stdout and "Traceback" not in done.stderr
    logged = estimates_of(log_records(out))
    assert logged and logged[0].seq == 1 and seq_gaps(e.seq for e in logged) == []
    by_seq = {e.seq: e for e in seen}
    # what was recovered is what was published, value for value
    assert all(encoded([by_seq[e.seq]]) == encoded([e]) for e in logged if e.seq in by_seq)
    lost_s = (seen[-1].stamp_ns - logged[-1].stamp_ns) * 1e-9
    print(
        f"SIGKILL after {seen[-1].seq} estimates: recovered {len(logged)}, "
        f"lost {seen[-1].seq - logged[-1].seq} estimates = {lost_s:.3f} s"
    )
    # a chunk reaches the file once its oldest message is 1 s old, plus the sink's 50 ms drain
    assert 0.0 <= lost_s <= FLUSH_INTERVAL_S + 0.25, f"lost {lost_s:.3f} s"


# -- SIGTERM, then a restart: a new log, seq from 1 again ---------------------------------------


def test_sigterm_finishes_the_log_and_a_restart_publishes_a_new_run(tmp_path: Path) -> None:
    port = free_port()
    log_dir = tmp_path / "logs"
    config = _config(tmp_path, port, log_dir)
    with Client(f"tcp/127.0.0.1:{port}") as client:
        rx = Received(client)
        runs: list[tuple[int, float]] = []
        for name in ("first", "second"):
            before = len(rx.estimates)
            with Daemon(config, name=name) as daemon:
                assert client.wait_alive(VEHICLE, 30.0), daemon.stderr
                # the subscriber reconnects to the restarted daemon on its own
                _wait_estimates(rx, before + 150, daemon)
                rc = daemon.signal(signal.SIGTERM)
                assert rc == 0, daemon.stderr
                assert daemon.stop_s is not None
                assert "Traceback" not in daemon.stderr
                runs.append((before, daemon.stop_s))
            assert client.wait_alive(VEHICLE, 5.0, alive=False)
        time.sleep(0.2)
        received = list(rx.estimates)
    paths = sorted(log_dir.glob("*.mcap"))
    assert len(paths) == 2 and paths[0] != paths[1], paths
    first_seqs: list[int] = []
    for (start, stop_s), path, end in zip(runs, paths, [runs[1][0], len(received)], strict=True):
        logged = estimates_of(log_records(path))  # finished, no problem
        assert logged[0].seq == 1 and seq_gaps(e.seq for e in logged) == []
        got = received[start:end]
        if start:  # a new run starts again at seq 1: the subscriber sees it as the restart
            assert got[0].seq < received[start - 1].seq
        # the first ones may precede the session's (re)connection, none after it is lost
        assert seq_gaps(e.seq for e in got) == []
        first_seqs.append(got[0].seq)
        # every published estimate is in the log, and the log's last was published
        assert encoded(got) == encoded(logged[got[0].seq - 1 : got[-1].seq])
        assert logged[-1].seq - got[-1].seq <= 1
        assert stop_s < 5.0, f"SIGTERM → exit took {stop_s:.2f} s"
    print(
        "SIGTERM → exit 0 in "
        + ", ".join(f"{s:.2f} s" for _, s in runs)
        + f"; first seq received per run {first_seqs} (the subscriber's reconnection)"
    )


# -- a full disk --------------------------------------------------------------------------------

DISK_BYTES = 512 * 1024
FREE_BYTES = 48 * 1024  # ≈ 2 s of log: the header, then a chunk or two


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A 512 kB tmpfs mounted for this test (root only), unmounted afterwards."""
    mount_point = tmp_path / "disk"
    mount_point.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={DISK_BYTES}", "tmpfs", str(mount_point)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs (needs root): {done.stderr.strip()}")
    try:
        yield mount_point
    finally:
        for _ in range(20):
            if subprocess.run(["umount", str(mount_point)], check=False).returncode == 0:
                break
            time.sleep(0.25)  # a process still closing a file there


def _fill(mount_point: Path, leave_bytes: int) -> Path:
    stat = os.statvfs(mount_point)
    filler = mount_point / "filler"
    with contextlib.suppress(OSError), open(filler, "wb") as f:
        f.write(b"\0" * (stat.f_bavail * stat.f_frsize - leave_bytes))
    return filler


def test_full_disk_estimation_goes_on_and_logging_resumes_when_space_returns(
    tmp_path: Path, tiny_disk: Path
) -> None:
    port = free_port()
    log_dir = tiny_disk / "logs"
    log_dir.mkdir()
    filler = _fill(tiny_disk, FREE_BYTES)
    with (
        Daemon(_config(tmp_path, port, log_dir)) as daemon,
        Client(f"tcp/127.0.0.1:{port}") as client,
    ):
        rx = Received(client)

        def failing() -> Status | None:
            return next((s for s in rx.statuses if s.counters.get("log_errors", 0)), None)

        assert rx.wait(lambda: failing() is not None, 40.0), daemon.stderr
        failed = failing()
        assert failed is not None and failed.counters["log_lost"] > 0
        assert failed.status == "ok", "a logging failure is not a navigation failure"
        n_failed = len(rx.estimates)
        _wait_estimates(rx, n_failed + 200, daemon)  # 2 s more on a full disk
        filler.unlink()  # space returns
        n_back = len(rx.statuses)

        def resumed() -> bool:
            later = rx.statuses[n_back:]
            if len(later) < 4:
                return False
            # no new error over the last 2 status periods, more messages written
            a, b = later[-3], later[-1]
            return (
                a.counters["log_errors"] == b.counters["log_errors"]
                and b.counters["log_messages"] > a.counters["log_messages"]
            )

        assert rx.wait(resumed, 20.0), [s.counters.get("log_errors") for s in rx.statuses]
        assert daemon.proc.poll() is None
        rc = daemon.signal(signal.SIGTERM)
        time.sleep(0.2)
        received = list(rx.estimates)
        missed = rx.sub.missed
    assert rc == 0, daemon.stderr  # space came back: the log was finished
    assert "Traceback" not in daemon.stderr
    errors = [line for line in daemon.stderr.splitlines() if "log_errors" in line]
    assert len(errors) == 1 and "No space left on device" in errors[0], daemon.stderr
    # publishing never stopped: every estimate reached the subscriber
    assert missed == 0 and seq_gaps(e.seq for e in received) == []
    (path,) = sorted(log_dir.glob("*.mcap"))
    records = log_records(path)  # finished, valid
    final = statuses_of(records)[-1]
    c = final.counters
    assert c["log_dropped"] == 0 and c["log_errors"] > 0
    # exact accounting: every message queued is in the file or counted lost
    # (+1: the final status itself, queued after its counters were taken)
    assert len(records) == c["log_queued"] + 1 - c["log_lost"], c
    logged = estimates_of(records)
    gaps = seq_gaps(e.seq for e in logged)
    lost_estimates = sum(b - a - 1 for a, b in gaps)
    assert gaps and 0 < lost_estimates < c["log_lost"]
    # logged estimates after the gap: logging resumed, and what was logged was published
    assert logged[-1].seq > gaps[-1][1] + 100
    by_seq = {e.seq: e for e in received}
    assert all(encoded([by_seq[e.seq]]) == encoded([e]) for e in logged if e.seq in by_seq)
    print(
        f"full disk: {c['log_errors']} write errors, {c['log_lost']} messages lost "
        f"({lost_estimates} estimates = {lost_estimates / 100:.2f} s) in {len(gaps)} gap(s); "
        f"{len(received)} estimates published without a gap"
    )
