"""Mutual TLS and access control, for real: a router process opened from docker/zenohd.json5.

Topology (TCP loopback, TLS on every link, no multicast)::

    navkf run (CN navkf-service-car1) ──tls──▶ router (zenoh-python, router mode) ◀──tls── viewers
                                          docker/zenohd.json5: mTLS + ACL     (CN navkf-viewer)

The certificates are made for this module (tests/deploy/pki.py). Refused
parties connect with a 1 s connect timeout so a refusal is a prompt, one-line
error. Access control is proven from a *second* session: a session hears its
own puts locally, whatever the router allows.
"""

from __future__ import annotations

import itertools
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from navkf.client import Client
from navkf.config.service import load_config
from navkf.config.zenoh import TlsFiles, ZenohSettings, check_settings
from navkf.core import wire
from navkf.core.samples import Estimate, Status
from navkf.errors import ConfigError, TransportError
from tests.conftest import free_port
from tests.deploy.conftest import Router, child_env, navkf_cmd, stop_process
from tests.deploy.pki import Pki

VEHICLE = "car1"
pytestmark = pytest.mark.slow


def tls_table(files: TlsFiles) -> str:
    return f'tls = {{ root_ca = "{files.root_ca}", cert = "{files.cert}", key = "{files.key}" }}'


def tls_flags(files: TlsFiles) -> list[str]:
    return ["--tls-root-ca", str(files.root_ca), "--tls-cert", str(files.cert),
            "--tls-key", str(files.key)]  # fmt: skip


def service_toml(tmp: Path, vehicle: str, endpoint: str, tls: TlsFiles | None, seed: int) -> Path:
    """A `navkf run` config: sim source, client of the router, no listener of its own."""
    path = tmp / f"{vehicle}.toml"
    path.write_text(
        f"""
        [vehicle]
        name = "{vehicle}"
        [sources.sim]
        driver = "sim"
        seed = {seed}
        [zenoh]
        mode = "client"
        listen = []
        connect = ["{endpoint}"]
        connect_timeout_s = 10.0
        {tls_table(tls) if tls else ""}
        [log]
        dir = "{tmp / "logs"}"
        """,
        encoding="utf-8",
    )
    return path


@dataclass
class Mesh:
    endpoint: str
    pki: Pki
    router: Router
    service: subprocess.Popen[bytes]
    config: Path


@pytest.fixture(scope="module")
def mesh(pki: Pki, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Mesh]:
    tmp = tmp_path_factory.mktemp("secure")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router = Router(endpoint, pki.router)
    router.start()
    config = service_toml(tmp, VEHICLE, endpoint, pki.service, seed=11)
    service = subprocess.Popen(
        navkf_cmd("run", "--config", config, "-q"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=child_env(),
    )
    try:
        yield Mesh(endpoint, pki, router, service, config)
    finally:
        rc = stop_process(service)
        router.stop()
    assert rc == 0, service.stderr.read() if service.stderr else rc


def viewer(mesh: Mesh, files: TlsFiles | None = None) -> Client:
    return Client(mesh.endpoint, tls=files or mesh.pki.viewer, connect_timeout_s=5)


# -- mutual TLS: the right certificates get through ---------------------------------------------
def test_estimates_reach_a_viewer_over_mutual_tls(mesh: Mesh) -> None:
    with viewer(mesh) as nk:
        assert nk.wait_alive(VEHICLE, timeout_s=20), "the service never became alive"
        assert nk.vehicles() == [VEHICLE]
        with nk.subscribe(VEHICLE) as sub:
            got = [m for _ in range(400) if (m := sub.get(5)) is not None][:150]
        status = nk.latest(VEHICLE, "status", timeout_s=5)
    assert len(got) == 150
    seqs = [m.sample.seq for m in got]
    assert all(b - a == 1 for a, b in itertools.pairwise(seqs)), "estimates lost on the way"
    assert {m.vehicle for m in got} == {VEHICLE}
    assert isinstance(status, Status) and status.counters["inputs"] > 0
    # the link is TLS: the router's only listener is tls/, a tcp/ client is refused below


def test_echo_and_health_with_viewer_certificates(mesh: Mesh) -> None:
    base = ["--connect", mesh.endpoint, *tls_flags(mesh.pki.viewer), "--connect-timeout", "5"]
    echo = subprocess.run(
        navkf_cmd("echo", *base, "--count", "3", "--json", "--timeout", "20"),
        capture_output=True, text=True, timeout=60, env=child_env(),
    )  # fmt: skip
    assert echo.returncode == 0, echo.stderr
    lines = echo.stdout.splitlines()
    assert len(lines) == 3
    decoded = [wire.decode("/navkf/estimate", line.encode()) for line in lines]
    assert all(isinstance(e, Estimate) for e in decoded)
    assert all(line.endswith(f',"vehicle":"{VEHICLE}"}}') for line in lines)
    health = subprocess.run(
        navkf_cmd("health", *base, "--vehicle", VEHICLE, "--timeout", "10"),
        capture_output=True, text=True, timeout=60, env=child_env(),
    )  # fmt: skip
    assert health.returncode == 0, health.stderr
    assert health.stdout.startswith(f"navkf health: {VEHICLE} status ")
    # a vehicle nobody runs is unhealthy: exit 1, one line
    absent = subprocess.run(
        navkf_cmd("health", *base, "--vehicle", "nobody", "--timeout", "1"),
        capture_output=True, text=True, timeout=60, env=child_env(),
    )  # fmt: skip
    assert absent.returncode == 1
    assert absent.stderr.strip().splitlines() == [
        f"navkf: error: health: vehicle 'nobody' is not alive at {mesh.endpoint} "
        "(no liveliness token navkf/nobody/alive within 1 s)"
    ]


# -- mutual TLS: anything else is refused, in one line ------------------------------------------
REFUSED = ["intruder", "intruder_trusting_ours", "expired_viewer", "plain_tcp"]


@pytest.mark.parametrize("who", REFUSED)
def test_a_client_without_a_valid_certificate_cannot_connect(mesh: Mesh, who: str) -> None:
    if who == "plain_tcp":
        endpoint, flags = mesh.endpoint.replace("tls/", "tcp/"), []
    else:
        endpoint, flags = mesh.endpoint, tls_flags(getattr(mesh.pki, who))
    started = time.monotonic()
    done = subprocess.run(
        navkf_cmd("echo", "--connect", endpoint, *flags, "--connect-timeout", "1",
                  "--count", "1", "--timeout", "5"),
        capture_output=True, text=True, timeout=60, env=child_env(),
    )  # fmt: skip
    took_s = time.monotonic() - started
    assert done.returncode == 1, (done.returncode, done.stdout, done.stderr)
    assert done.stdout == ""  # not one estimate
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"navkf: error: cannot connect to {endpoint} within 1 s: ")
    assert ".rs:" not in lines[0] and "Traceback" not in done.stderr
    assert took_s < 30  # refused at the connect timeout, not after echo's --timeout of waiting


def test_refusal_in_python_is_a_transport_error(mesh: Mesh) -> None:
    with pytest.raises(TransportError, match=r"within 1 s: no session established \(the router"):
        Client(mesh.endpoint, tls=mesh.pki.intruder_trusting_ours, connect_timeout_s=1)
    with viewer(mesh) as nk:  # while the same router accepts a valid viewer at once
        assert nk.wait_alive(VEHICLE, timeout_s=20)


# -- access control: a viewer reads, it never writes ---------------------------------------------
def test_a_viewer_may_read_but_cannot_put_into_navkf(mesh: Mesh) -> None:
    heard: list[tuple[str, bytes]] = []

    def hear(sample: zenoh.Sample) -> None:
        heard.append((str(sample.key_expr), sample.payload.to_bytes()))

    with (
        # client mode: two peers behind one router do not reach each other (zenoh 1.10);
        # car1's identity hears all of navkf/car1/**, a viewer every vehicle's estimate/status
        Client(mesh.endpoint, tls=mesh.pki.service, connect_timeout_s=5, mode="client") as own,
        Client(
            mesh.endpoint, tls=mesh.pki.service, connect_timeout_s=5, mode="client"
        ) as other_service,
        viewer(mesh) as listener,
        viewer(mesh) as intruder,
    ):
        assert listener.wait_alive(VEHICLE, timeout_s=20)
        subs = [
            own.session.declare_subscriber("navkf/car1/**", hear),
            listener.session.declare_subscriber("navkf/*/estimate", hear),
            listener.session.declare_subscriber("navkf/*/status", hear),
        ]
        # the viewer tries what a service does: puts, a liveliness token, a queryable
        token = intruder.session.liveliness().declare_token("navkf/ghost/alive")
        queryable = intruder.session.declare_queryable(
            "navkf/ghost/status", lambda q: q.reply("navkf/ghost/status", b"forged")
        )
        forged = wire.encode(Estimate(1, 1, 999.0, 0.0, 0.0, 1.0, 1.0, 1.0, "ok"))
        targets = [
            "navkf/car1/estimate",
            "navkf/car1/status",
            "navkf/car1/cmd",
            "navkf/car2/status",
        ]
        deadline = time.monotonic() + 2.0
        n = 0
        while time.monotonic() < deadline:
            for key in targets:
                intruder.session.put(key, b"viewer-put " + forged)
            # positive control: a put by car1's identity on one of its keys is routed
            other_service.session.put("navkf/car1/cmd", b"service-put %d" % n)
            n += 1
            time.sleep(0.05)
        time.sleep(0.5)
        ghost_status = list(listener.session.get("navkf/ghost/status", timeout=1.0))
        alive = listener.vehicles()
        for sub in subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
        token.undeclare()  # type: ignore[no-untyped-call]
        queryable.undeclare()  # type: ignore[no-untyped-call]
    from_viewer = [k for k, p in heard if p.startswith(b"viewer-put")]
    from_service = [k for k, p in heard if p.startswith(b"service-put")]
    real = [k for k, _ in heard if k == "navkf/car1/estimate"]
    assert from_viewer == [], f"the router let a viewer put into {sorted(set(from_viewer))}"
    assert len(from_service) >= n // 2, (len(from_service), n)  # the listener hears routed puts
    assert len(real) > 100  # ... and the real service's estimates (2.5 s at 100 Hz, twice)
    assert [r for r in ghost_status if r.ok is not None] == []  # its queryable was refused
    assert alive == [VEHICLE]  # its liveliness token was refused: no "ghost"


def test_the_viewers_own_puts_are_heard_only_locally(mesh: Mesh) -> None:
    """Why the test above listens from a second session: zenoh delivers locally first."""
    local: list[bytes] = []
    with viewer(mesh) as nk:
        sub = nk.session.declare_subscriber(
            "navkf/car1/cmd", lambda s: local.append(s.payload.to_bytes())
        )
        for _ in range(20):
            nk.session.put("navkf/car1/cmd", b"mine")
            time.sleep(0.01)
        time.sleep(0.3)
        sub.undeclare()  # type: ignore[no-untyped-call]
    assert local.count(b"mine") == 20


# -- access control: one vehicle's certificate, its own keys only ------------------------------
def test_one_vehicles_certificate_cannot_put_on_another_vehicles_keys_or_token(
    mesh: Mesh, tmp_path: Path
) -> None:
    """car1's certificate (a compromised vehicle) against car2: forged puts, token, queryable."""
    heard: list[tuple[str, bytes]] = []
    car2_config = service_toml(tmp_path, "car2", mesh.endpoint, mesh.pki.car2, seed=12)
    with (
        Client(mesh.endpoint, tls=mesh.pki.service, connect_timeout_s=5, mode="client") as car1,
        viewer(mesh) as watch,
    ):
        assert watch.wait_alive(VEHICLE, timeout_s=20)
        subs = [
            watch.session.declare_subscriber(
                key, lambda s: heard.append((str(s.key_expr), s.payload.to_bytes()))
            )
            for key in ("navkf/*/estimate", "navkf/*/status")
        ]
        token = car1.session.liveliness().declare_token("navkf/car2/alive")
        queryable = car1.session.declare_queryable(
            "navkf/car2/status", lambda q: q.reply("navkf/car2/status", b"forged")
        )
        forged = wire.encode(Estimate(1, 1, 999.0, 0.0, 0.0, 1.0, 1.0, 1.0, "ok"))
        n = 0
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            car1.session.put("navkf/car2/estimate", b"car1-put " + forged)
            car1.session.put("navkf/car2/status", b"car1-put " + forged)
            car1.session.put("navkf/car1/estimate", b"car1-own %d" % n)  # positive control
            n += 1
            time.sleep(0.05)
        time.sleep(0.5)
        alive_before = watch.vehicles()
        ghost = list(watch.session.get("navkf/car2/status", timeout=1.0))
        # car2's own daemon starts although car1 "holds" its token, and publishes
        started = time.monotonic()
        car2 = subprocess.Popen(
            navkf_cmd("run", "--config", car2_config, "-q"),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=child_env(),
        )
        try:
            came_up = watch.wait_alive("car2", timeout_s=30)
            up_s = time.monotonic() - started
            time.sleep(1.5)
            early_exit = car2.poll()
        finally:
            rc = stop_process(car2)
        for sub in subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
        token.undeclare()  # type: ignore[no-untyped-call]
        queryable.undeclare()  # type: ignore[no-untyped-call]
    stderr = car2.stderr.read().decode() if car2.stderr else ""
    forged_heard = [k for k, p in heard if p.startswith(b"car1-put")]
    own_heard = [k for k, p in heard if p.startswith(b"car1-own")]
    car2_real = [k for k, p in heard if k == "navkf/car2/estimate" and p.startswith(b"{")]
    print(
        f"car1's certificate: {3 * n} puts ({n} on car2's estimate, {n} on its status) → "
        f"{len(forged_heard)} reached a viewer, own-key control {len(own_heard)}/{n}; "
        f"car2 alive before its daemon: {'car2' in alive_before}; car2 up in {up_s:.1f} s, "
        f"{len(car2_real)} real car2 estimates, exit {rc}"
    )
    assert forged_heard == [], f"car1's certificate put on {sorted(set(forged_heard))}"
    assert len(own_heard) >= n // 2, (len(own_heard), n)  # its own keys are routed
    assert alive_before == [VEHICLE]  # the forged navkf/car2/alive token was refused
    assert [r for r in ghost if r.ok is not None] == []  # so was its car2 queryable
    assert came_up and early_exit is None, stderr  # not "car2 already runs" (exit 2)
    assert len(car2_real) > 50 and rc == 0, stderr


# -- the [zenoh] keys: checked before anything opens ---------------------------------------------
def test_tls_keys_are_validated_one_line_per_problem(tmp_path: Path, pki: Pki) -> None:
    missing = tmp_path / "nope.pem"
    not_pem = tmp_path / "plain.txt"
    not_pem.write_text("hello")
    path = tmp_path / "navkf.toml"
    path.write_text(
        f"""
        [zenoh]
        listen = ["tcp/127.0.0.1:7447"]
        connect = ["tls/127.0.0.1:7448"]
        connect_timeout_s = 0.0
        tls = {{ root_ca = "{missing}", cert = "{not_pem}", key = "{pki.service.key}" }}
        """,
        encoding="utf-8",
    )
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.problems == [
        f"{path}: zenoh.connect_timeout_s: 0.0 must be > 0 and <= 3600 s",
        f"{path}: zenoh.tls.root_ca: '{missing}' cannot be read (No such file or directory)",
        f"{path}: zenoh.tls.cert: '{not_pem}' is not a PEM file",
        f"{path}: zenoh.listen[0]: 'tcp/127.0.0.1:7447' is not encrypted; "
        "with zenoh.tls use tls/<host>:<port>",
    ]


def test_a_tls_endpoint_without_certificates_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "navkf.toml"
    path.write_text('[zenoh]\nconnect = ["tls/127.0.0.1:7448"]\n', encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.problems == [
        f"{path}: zenoh.connect[0]: 'tls/127.0.0.1:7448' needs zenoh.tls (root_ca, cert, key): "
        "mutual TLS only"
    ]
    tls = tmp_path / "t.toml"
    tls.write_text('[zenoh]\ntls = { root_ca = "a" }\n', encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(tls)
    assert info.value.problems == [
        f"{tls}: zenoh.tls.cert: required",
        f"{tls}: zenoh.tls.key: required",
    ]


def test_tls_config_round_trips_through_check_and_sets_zenoh_mtls(tmp_path: Path, pki: Pki) -> None:
    config_path = service_toml(tmp_path, "r1", "tls/127.0.0.1:7448", pki.service, seed=1)
    done = subprocess.run(
        navkf_cmd("run", "--config", config_path, "--check"),
        capture_output=True, text=True, timeout=60, env=child_env(),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    again = tmp_path / "again.toml"
    again.write_text(done.stdout, encoding="utf-8")
    first, second = load_config(config_path), load_config(again)
    assert first.table == second.table
    assert first.zenoh.tls == pki.service and first.zenoh.connect_timeout_s == 10.0
    from navkf.config.zenoh import session_config

    config = session_config(first.zenoh)
    assert config.get_json("transport/link/tls/enable_mtls") == "true"
    assert config.get_json("transport/link/tls/connect_certificate") == f'"{pki.service.cert}"'
    assert config.get_json("transport/link/tls/root_ca_certificate") == f'"{pki.ca.pem}"'
    assert config.get_json("connect/timeout_ms") == "10000"
    assert config.get_json("scouting/multicast/enabled") == "false"
    # the client takes the same files and the same checks
    with pytest.raises(ConfigError, match="is not encrypted"):
        check_settings(ZenohSettings(listen=(), connect=("tcp/127.0.0.1:1",), tls=pki.viewer))


def test_shipped_router_config_is_tls_only_with_access_control_and_no_multicast() -> None:
    from tests.deploy.router_main import ROUTER_CONFIG

    config = zenoh.Config.from_file(str(ROUTER_CONFIG))
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("access_control/enabled") == "true"
    assert config.get_json("access_control/default_permission") == '"deny"'
    assert config.get_json("transport/link/tls/enable_mtls") == "true"
    listen = config.get_json("listen/endpoints")
    assert listen == '["tls/0.0.0.0:7447"]'  # inside the router container's namespace only
