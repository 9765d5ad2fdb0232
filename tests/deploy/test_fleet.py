"""Many vehicles on one router: two `navkf run`, one `navkf echo` and navkf.client see both.

A plain TCP router process on loopback (the TLS one is tests/deploy/test_security.py);
the services are clients of it and listen on nothing, as in docker/compose.yaml.
"""

from __future__ import annotations

import itertools
import json
import re
import subprocess
import time
from collections.abc import Iterator

import pytest

from navkf.cli.echo import json_line
from navkf.client import Client
from navkf.core import wire
from navkf.core.samples import Estimate
from tests.conftest import free_port, on_a_terminal
from tests.deploy.conftest import Router, child_env, navkf_cmd, stop_process
from tests.deploy.test_security import service_toml

VEHICLES = ("alpha", "bravo")
Fleet = tuple[str, dict[str, subprocess.Popen[bytes]]]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    tmp = tmp_path_factory.mktemp("fleet")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = Router(endpoint, None)
    router.start()
    services: dict[str, subprocess.Popen[bytes]] = {}
    try:
        for seed, vehicle in enumerate(VEHICLES):
            config = service_toml(tmp, vehicle, endpoint, None, seed=seed)
            services[vehicle] = subprocess.Popen(
                navkf_cmd("run", "--config", config, "-q"),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                env=child_env(),
            )
        with Client(endpoint, mode="client") as nk:
            for vehicle in VEHICLES:
                assert nk.wait_alive(vehicle, timeout_s=30), f"{vehicle} never became alive"
        yield endpoint, services
    finally:
        for proc in services.values():
            stop_process(proc)
        router.stop()


@pytest.mark.slow
def test_echo_json_lines_carry_the_vehicle_of_each_estimate(fleet: Fleet) -> None:
    endpoint, _ = fleet
    done = subprocess.run(
        navkf_cmd("echo", "--connect", endpoint, "--key", "navkf/*/estimate", "--json",
                  "--count", "300", "--timeout", "20"),
        capture_output=True, text=True, timeout=90, env=child_env(),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert len(lines) == 300
    by_vehicle: dict[str, list[int]] = {}
    for line in lines:
        obj = json.loads(line)
        sample = wire.decode("/navkf/estimate", line.encode())
        assert isinstance(sample, Estimate) and obj["seq"] == sample.seq
        by_vehicle.setdefault(obj["vehicle"], []).append(sample.seq)
    assert set(by_vehicle) == set(VEHICLES)
    for vehicle, seqs in by_vehicle.items():
        # both at 100 Hz: neither drowns the other; each one's stream stays whole
        assert 100 <= len(seqs) <= 200, (vehicle, len(seqs))
        assert all(b - a == 1 for a, b in itertools.pairwise(seqs)), vehicle


@pytest.mark.slow
def test_echo_terminal_line_names_the_vehicle(fleet: Fleet) -> None:
    endpoint, _ = fleet
    rc, out = on_a_terminal(
        ["echo", "--connect", endpoint, "--count", "200", "--timeout", "20"], timeout_s=90
    )
    assert rc == 0, out
    shown = re.findall(r"\x1b\[K(\w+)  #(\d+)  ", out)
    assert len(shown) == 200
    assert {vehicle for vehicle, _ in shown} == set(VEHICLES)


@pytest.mark.slow
def test_client_lists_live_vehicles_from_liveliness(fleet: Fleet) -> None:
    endpoint, services = fleet
    with Client(endpoint, mode="client") as nk:
        assert nk.vehicles() == sorted(VEHICLES)
        watch = nk.watch()
        # the tokens already alive arrive one by one: wait for each, not just the last
        assert all(watch.wait(v, True, timeout_s=5) for v in VEHICLES)
        assert watch.alive == set(VEHICLES)
        for vehicle in VEHICLES:
            latest = nk.latest(vehicle, timeout_s=5)
            assert isinstance(latest, Estimate) and latest.seq > 0
        assert stop_process(services["bravo"]) == 0
        assert watch.wait("bravo", False, timeout_s=10)
        assert watch.alive == {"alpha"}
        deadline = time.monotonic() + 10
        while nk.vehicles() != ["alpha"] and time.monotonic() < deadline:
            time.sleep(0.1)
        assert nk.vehicles() == ["alpha"]


def test_json_line_appends_the_vehicle_and_keeps_the_payload() -> None:
    payload = wire.encode(Estimate(10_000_000, 1, 0.5, 1.0, 0.01, 2.0, 0.1, 0.05, "ok"))
    line = json_line(payload, "car-2")
    assert line.startswith(payload.decode()[:-1])
    assert line.endswith(',"vehicle":"car-2"}')
    assert json.loads(line) == {**json.loads(payload), "vehicle": "car-2"}
    assert json_line(b'{"vehicle":"x","seq":1}', "y") == '{"vehicle":"x","seq":1}'
    assert json_line(b"{}", "v") == '{"vehicle":"v"}'


def test_vehicle_names_with_json_special_characters_stay_valid() -> None:
    # vehicle names are letters, digits, _ - . (config); a key from elsewhere may hold more
    assert json.loads(json_line(b'{"a":1}', 'we"ird'))["vehicle"] == 'we"ird'
