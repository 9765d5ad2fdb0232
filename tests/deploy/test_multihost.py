"""Multi-host for real: a router host, a vehicle host, a ground host (network namespaces).

Needs root and ``ip netns`` (skips with the reason otherwise). Topology in
tests/deploy/netns.py; every link is mutual TLS through the router process
opened from docker/zenohd.json5 (access control on):

* vehicle ns: ``navkf run`` (client of the router, CN navkf-service-car1, sim source, MCAP log);
* router ns: the Zenoh router (zenoh-python, router mode), the only path between the others;
* ground ns: navkf.client (tests/deploy/ground_main.py) recording every estimate and status
  with its arrival time, and ``navkf echo`` / ``navkf health`` (CN navkf-viewer).

One scenario, recorded by the module fixture, then checked test by test: estimates reach the
ground; the vehicle's link is cut for 5 s and restored; the router is stopped for 3 s and
restarted; the service is stopped with SIGTERM. The namespaces are deleted in a ``finally``
before any test looks at the recording. Every wait is bounded.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from navkf.core.samples import Estimate, Status
from navkf.logs import LogReader
from tests.deploy.conftest import REPO, Router, child_env, navkf_cmd, stop_process
from tests.deploy.netns import (
    ROUTER_GROUND_IP,
    ROUTER_VEHICLE_IP,
    Topology,
    netns_unavailable,
)
from tests.deploy.pki import make_pki
from tests.deploy.test_security import service_toml, tls_flags

pytestmark = pytest.mark.slow

VEHICLE = "car1"  # the identity pki.service holds (docker/zenohd.json5: one per vehicle)
CUT_S = 5.0
ROUTER_DOWN_S = 3.0
RESUME_WITHIN_S = 2.0
SETTLE_S = 4.0
PORT = 7447


@dataclass
class Recording:
    lines: list[dict[str, Any]] = field(default_factory=list)
    t_cut_ns: int = 0
    t_link_up_ns: int = 0
    t_router_down_ns: int = 0
    t_router_launch_ns: int = 0
    """when the new router process was started (it listens a moment before it says ready)"""
    t_router_up_ns: int = 0
    echo_before: subprocess.CompletedProcess[str] | None = None
    echo_after: subprocess.CompletedProcess[str] | None = None
    health: subprocess.CompletedProcess[str] | None = None
    service_rc: int | None = None
    service_err: str = ""
    log_dir: Path = Path()
    leftovers: list[str] = field(default_factory=list)
    router_starts: int = 0

    @property
    def estimates(self) -> list[dict[str, Any]]:
        return [line for line in self.lines if "seq" in line]

    @property
    def statuses(self) -> list[dict[str, Any]]:
        return [line for line in self.lines if "status" in line]


def _wait(predicate: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return bool(predicate())


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Recording]:
    why = netns_unavailable()
    if why is not None:
        pytest.skip(why)
    tmp = tmp_path_factory.mktemp("multihost")
    pki = make_pki(tmp / "pki", router_hosts=(ROUTER_VEHICLE_IP, ROUTER_GROUND_IP))
    rec = Recording(log_dir=tmp / "logs")
    topo = Topology(f"{os.getpid() % 100000}")
    router = Router(f"tls/{ROUTER_VEHICLE_IP}:{PORT}", pki.router, prefix=topo.prefix("router"))
    router.extra_listen = [f"tls/{ROUTER_GROUND_IP}:{PORT}"]
    procs: list[subprocess.Popen[bytes]] = []
    ground_endpoint = f"tls/{ROUTER_GROUND_IP}:{PORT}"
    viewer = [*tls_flags(pki.viewer), "--connect", ground_endpoint, "--connect-timeout", "5"]

    def on_ground(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*topo.prefix("ground"), *navkf_cmd(*args)],
            capture_output=True, text=True, timeout=60, env=child_env(),
        )  # fmt: skip

    try:
        topo.create()
        router.start()
        config = service_toml(tmp, VEHICLE, f"tls/{ROUTER_VEHICLE_IP}:{PORT}", pki.service, 5)
        err = (tmp / "service.err").open("wb")
        service = subprocess.Popen(
            [*topo.prefix("vehicle"), *navkf_cmd("run", "--config", config)],
            stdout=subprocess.DEVNULL, stderr=err, env=child_env(),
        )  # fmt: skip
        procs.append(service)
        ground = subprocess.Popen(
            [*topo.prefix("ground"), sys.executable, "-m", "tests.deploy.ground_main",
             "--connect", ground_endpoint, "--tls", *map(str, (pki.viewer.root_ca,
             pki.viewer.cert, pki.viewer.key))],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=child_env(), cwd=REPO,
        )  # fmt: skip
        procs.append(ground)

        def read() -> None:
            assert ground.stdout is not None
            for raw in ground.stdout:
                rec.lines.append(json.loads(raw))

        threading.Thread(target=read, daemon=True).start()
        assert _wait(lambda: len(rec.estimates) >= 200, 40), "no estimates at the ground"
        rec.echo_before = on_ground("echo", *viewer, "--count", "5", "--json", "--timeout", "10")
        rec.health = on_ground("health", *viewer, "--vehicle", VEHICLE, "--timeout", "5")

        rec.t_cut_ns = time.time_ns()
        topo.set_vehicle_link(False)
        time.sleep(CUT_S)
        rec.t_link_up_ns = time.time_ns()
        topo.set_vehicle_link(True)
        time.sleep(SETTLE_S)

        rec.t_router_down_ns = time.time_ns()
        router.stop()
        time.sleep(ROUTER_DOWN_S)
        rec.t_router_launch_ns = time.time_ns()
        router.start()
        rec.t_router_up_ns = time.time_ns()
        time.sleep(SETTLE_S)
        rec.echo_after = on_ground("echo", *viewer, "--count", "5", "--json", "--timeout", "10")
        rec.service_rc = stop_process(service)
        time.sleep(0.5)
    finally:
        for proc in procs:
            if proc.stdin is not None:
                proc.stdin.close()
            stop_process(proc)
        router.stop()
        topo.close()
        rec.leftovers = topo.leftovers()
        rec.router_starts = router.starts
    rec.service_err = (tmp / "service.err").read_text("utf-8", errors="replace")
    yield rec


def _first_after(rec: Recording, t_ns: int) -> dict[str, Any]:
    after = [e for e in rec.estimates if e["t_ns"] > t_ns]
    assert after, "nothing arrived at the ground afterwards"
    return after[0]


def _logged(rec: Recording) -> tuple[list[tuple[int, Estimate]], list[tuple[int, Status]], bool]:
    (path,) = sorted(rec.log_dir.glob("*.mcap"))
    with LogReader(path) as reader:
        finished = reader.finished and not reader.problems
        samples = list(reader.iter_samples())
    estimates = [(t, s) for t, s in samples if isinstance(s, Estimate)]
    statuses = [(t, s) for t, s in samples if isinstance(s, Status)]
    return estimates, statuses, finished


def test_namespaces_are_gone_and_the_service_stopped_cleanly(recording: Recording) -> None:
    assert recording.leftovers == []
    assert recording.service_rc == 0, recording.service_err
    assert "Traceback" not in recording.service_err
    assert recording.router_starts == 2


def test_estimates_reach_the_ground_host(recording: Recording) -> None:
    (listed,) = [line["vehicles"] for line in recording.lines if "vehicles" in line]
    assert listed == [VEHICLE]  # navkf.client on the ground lists the vehicle from liveliness
    assert recording.echo_before is not None and recording.echo_before.returncode == 0
    lines = recording.echo_before.stdout.splitlines()
    assert len(lines) == 5 and all(json.loads(x)["vehicle"] == VEHICLE for x in lines)
    assert recording.health is not None and recording.health.returncode == 0
    assert recording.health.stdout.startswith(f"navkf health: {VEHICLE} status ")
    before = [e["seq"] for e in recording.estimates if e["t_ns"] < recording.t_cut_ns]
    assert len(before) >= 200
    assert all(b - a == 1 for a, b in itertools.pairwise(before))


def test_the_ground_resumes_within_2_s_of_the_link_coming_back(recording: Recording) -> None:
    rec = recording
    first = _first_after(rec, rec.t_link_up_ns)
    resumed_s = (first["t_ns"] - rec.t_link_up_ns) * 1e-9
    print(f"link restored: first estimate at the ground after {resumed_s:.3f} s")  # -rP
    assert 0 < resumed_s < RESUME_WITHIN_S, resumed_s
    # nothing arrived for most of the cut (the lease declares the link dead in ~2 s), and
    # what arrives after it is fresh, not a backlog queued during the cut
    during = [e for e in rec.estimates if rec.t_cut_ns + 1e9 < e["t_ns"] < rec.t_link_up_ns]
    assert during == []
    last_before = max(e["seq"] for e in rec.estimates if e["t_ns"] < rec.t_cut_ns)
    assert first["seq"] - last_before >= 0.6 * 100 * CUT_S


def test_the_ground_resumes_within_2_s_of_the_router_restart(recording: Recording) -> None:
    rec = recording
    gone = [
        e
        for e in rec.estimates
        if rec.t_router_down_ns + 0.5e9 < e["t_ns"] < rec.t_router_launch_ns
    ]
    assert gone == []  # no router process, no delivery
    first = _first_after(rec, rec.t_router_launch_ns)
    # from the new router saying ready (it may deliver a moment before it says so)
    resumed_s = (first["t_ns"] - rec.t_router_up_ns) * 1e-9
    print(f"router restarted: first estimate at the ground {resumed_s:+.3f} s from ready")
    assert resumed_s < RESUME_WITHIN_S, resumed_s
    assert rec.echo_after is not None and rec.echo_after.returncode == 0, rec.echo_after.stderr
    assert len(rec.echo_after.stdout.splitlines()) == 5


def test_the_service_kept_estimating_and_logging_through_both_outages(recording: Recording) -> None:
    rec = recording
    estimates, _, finished = _logged(rec)
    assert finished  # SIGTERM after the outages: a finished, indexed MCAP
    seqs = [e.seq for _, e in estimates]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "a seq is missing from the log"
    for start, end in (
        (rec.t_cut_ns, rec.t_link_up_ns),
        (rec.t_router_down_ns, rec.t_router_up_ns),
    ):
        inside = [e for t, e in estimates if start <= t <= end]
        expected = 100 * (end - start) * 1e-9
        assert 0.8 * expected <= len(inside) <= 1.2 * expected, (len(inside), expected)
    # what reached the ground is exactly what was logged (by seq), before and after
    logged = {e.seq for _, e in estimates}
    received = [e["seq"] for e in rec.estimates]
    assert set(received) <= logged
    assert len(received) == len(set(received))  # nothing delivered twice after a reconnect


def _timeline(rec: Recording, statuses: list[tuple[int, Status]]) -> str:
    """Status ticks relative to the cut, for a failure message."""

    def rel(t_ns: int) -> str:
        return f"{(t_ns - rec.t_cut_ns) * 1e-9:+.1f}"

    marks = (
        f"cut 0, link up {rel(rec.t_link_up_ns)}, router down {rel(rec.t_router_down_ns)}, "
        f"launched {rel(rec.t_router_launch_ns)}, up {rel(rec.t_router_up_ns)}"
    )
    ticks = [f"{rel(t)} routers={s.counters.get('zenoh_routers')} {s.events}" for t, s in statuses]
    return marks + "\n" + "\n".join(ticks)


def test_status_reports_each_outage(recording: Recording) -> None:
    rec = recording
    _, statuses, _ = _logged(rec)
    timeline = _timeline(rec, statuses)
    # in the log: the statuses while the link was cut (after the lease ran out) said no router
    cut = [s for t, s in statuses if rec.t_cut_ns + 3.5e9 < t < rec.t_link_up_ns]
    assert cut and all(s.counters["zenoh_routers"] == 0 for s in cut), timeline
    events = [ev for _, s in statuses for ev in s.events]
    lost = "zenoh: no router linked: estimates are logged, not delivered"
    assert events.count(lost) == 2, timeline
    assert events.count("zenoh: linked to 1 router(s) again") == 2, timeline
    final = statuses[-1][1]
    assert final.counters["zenoh_router_losses"] == 2
    # time without a router, seen at the 1 Hz status ticks: up to the cut (5 s) less the
    # lease (2 s), plus up to the router's downtime (3 s) plus its start
    assert 2_000 <= final.counters["zenoh_router_outage_ms"] <= 11_000, timeline
    # on the ground: the first status after the link came back says it too
    after = [s for s in rec.statuses if s["t_ns"] > rec.t_link_up_ns]
    assert after and after[0]["counters"]["zenoh_router_losses"] >= 1
