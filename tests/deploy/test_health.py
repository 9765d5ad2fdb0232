"""`navkf health`: where it asks when given the service's own config, and its failures.

The healthy path (exit 0, through a router, with the service's certificate) runs in
tests/deploy/test_security.py, test_multihost.py and test_container.py (the image's
HEALTHCHECK line itself).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from tests.conftest import free_port
from tests.deploy.conftest import child_env, navkf_cmd


def health(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        navkf_cmd("health", *args), capture_output=True, text=True, timeout=60, env=child_env()
    )


def test_with_the_service_config_it_asks_at_the_services_listen_endpoint(tmp_path: Path) -> None:
    port = free_port()
    config = tmp_path / "navkf.toml"
    config.write_text(
        f'[vehicle]\nname = "v9"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n', "utf-8"
    )
    done = health("--config", config, "--timeout", "0.5")
    assert done.returncode == 1
    # nobody runs v9 there: one line naming the vehicle from the file and where it asked
    assert done.stderr.strip().splitlines() == [
        f"navkf: error: cannot connect to tcp/127.0.0.1:{port} within 0.5 s: no session "
        "established (is the router or `navkf run` up and listening there?)"
    ]


def test_a_live_endpoint_without_the_vehicle_is_not_alive(tmp_path: Path) -> None:
    # a bare zenoh peer listening: the connection works, the vehicle's token is missing
    import zenoh

    from navkf.config.zenoh import ZenohSettings, open_session

    port = free_port()
    session: zenoh.Session = open_session(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        done = health("--connect", f"tcp/127.0.0.1:{port}", "--vehicle", "v9", "--timeout", "0.5")
    finally:
        session.close()  # type: ignore[no-untyped-call]
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        f"navkf: error: health: vehicle 'v9' is not alive at tcp/127.0.0.1:{port} "
        "(no liveliness token navkf/v9/alive within 0.5 s)"
    ]


def test_a_config_without_endpoints_asks_for_connect(tmp_path: Path) -> None:
    zenoh_file = tmp_path / "z.json5"
    zenoh_file.write_text('{ mode: "peer", scouting: { multicast: { enabled: false } } }', "utf-8")
    config = tmp_path / "navkf.toml"
    config.write_text(f'[zenoh]\nconfig_file = "{zenoh_file}"\n', "utf-8")
    done = health("--config", config)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"navkf: config error: {config}: its [zenoh] names no listen or connect endpoint "
        "to ask at: give --connect"
    ]


def test_partial_tls_flags_are_a_usage_error(tmp_path: Path) -> None:
    pem = tmp_path / "ca.pem"
    pem.write_text("-----BEGIN CERTIFICATE-----\n")
    done = health("--tls-root-ca", pem)
    assert done.returncode == 2
    assert "give --tls-root-ca, --tls-cert and --tls-key together" in done.stderr
