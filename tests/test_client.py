"""navkf.client against a real Zenoh session publishing like the daemon (TCP loopback).

The "service" side here is navkf.service.zenoh_io.ServiceTransport on its own
session listening on a free port; the client is a second session connecting
to it. (The daemon process itself is exercised in tests/service/test_daemon.py.)
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from navkf.client import Client, Message, key_for
from navkf.config.zenoh import (
    ZenohSettings,
    endpoint_problems,
    key_expr_problem,
    open_session,
    session_config,
)
from navkf.core import wire
from navkf.core.samples import Estimate, Status
from navkf.errors import ConfigError, DecodeError, TransportError
from navkf.service.zenoh_io import ServiceTransport
from tests.conftest import free_port, until


def estimate(seq: int) -> Estimate:
    return Estimate(seq * 10_000_000, seq, 0.5 * seq, 1.0, 0.01, 2.0, 0.1, 0.05, "ok")


@pytest.fixture
def service() -> Iterator[tuple[ServiceTransport, str]]:
    port = free_port()
    settings = ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",))
    transport = ServiceTransport(open_session(settings), "car")
    try:
        yield transport, f"tcp/127.0.0.1:{port}"
    finally:
        transport.close()


def publish_until_received(transport: ServiceTransport, received: object, n: int) -> None:
    """Publish seq 1.. until the subscriber has n (a new subscription takes a moment)."""
    seq = 0
    deadline = time.monotonic() + 10
    while len(received) < n and time.monotonic() < deadline:  # type: ignore[arg-type]
        seq += 1
        transport.publish_estimate(wire.encode(estimate(seq)))
        time.sleep(0.01)


def test_keys() -> None:
    assert key_for("car") == "navkf/car/estimate"
    assert key_for("car", "status") == "navkf/car/status"
    assert key_for(None) == "navkf/*/estimate"
    with pytest.raises(ValueError):
        key_for("car", "pose")  # type: ignore[arg-type]


def test_wait_alive_follows_the_liveliness_token(service: tuple[ServiceTransport, str]) -> None:
    transport, endpoint = service
    with Client(endpoint) as nk:
        assert nk.wait_alive("car", timeout_s=5)
        assert not nk.wait_alive("bike", timeout_s=0.3)
        watch = nk.watch()
        assert watch.wait("car", True, timeout_s=5)
        transport.close()
        assert watch.wait("car", False, timeout_s=5)
        assert watch.alive == set()


def test_iterator_subscription_decodes_estimates(service: tuple[ServiceTransport, str]) -> None:
    transport, endpoint = service
    with Client(endpoint) as nk, nk.subscribe("car") as sub:
        got: list[Message] = []
        collector = threading.Thread(
            target=lambda: got.extend(m for _, m in zip(range(20), sub, strict=False))
        )
        collector.start()
        publish_until_received(transport, got, 20)
        collector.join(5)
        assert len(got) == 20
        seqs = [m.sample.seq for m in got if isinstance(m.sample, Estimate)]
        assert seqs == list(range(seqs[0], seqs[0] + 20))
        first = got[0]
        assert first.key == "navkf/car/estimate" and first.vehicle == "car"
        assert first.sample == estimate(seqs[0])
        assert wire.decode("/navkf/estimate", first.payload) == first.sample


def test_callback_subscription_by_key_expression(service: tuple[ServiceTransport, str]) -> None:
    transport, endpoint = service
    seen: list[Message] = []
    with Client(endpoint) as nk:
        nk.subscribe(key="navkf/*/status", callback=seen.append)
        deadline = time.monotonic() + 10
        n = 0
        while not seen and time.monotonic() < deadline:
            n += 1
            transport.publish_status(wire.encode(Status(n, "ok", {"inputs": n})))
            time.sleep(0.02)
        assert seen and isinstance(seen[0].sample, Status)
        assert seen[0].sample.counters["inputs"] >= 1


def test_bad_payloads_are_counted_not_raised(service: tuple[ServiceTransport, str]) -> None:
    transport, endpoint = service
    with Client(endpoint) as nk, nk.subscribe("car") as sub:
        garbage = transport.session.declare_publisher("navkf/car/estimate")
        deadline = time.monotonic() + 10
        while sub.decode_errors == 0 and time.monotonic() < deadline:
            garbage.put(b"{not json")
            time.sleep(0.02)
        assert sub.decode_errors >= 1
        assert "not valid JSON" in sub.last_error
        assert sub.get(0.1) is None  # nothing decodable was queued
        transport.publish_estimate(wire.encode(estimate(7)))
        message = sub.get(5)
        assert message is not None and message.sample == estimate(7)


def test_gaps_in_seq_are_counted_as_missed(service: tuple[ServiceTransport, str]) -> None:
    transport, endpoint = service
    with Client(endpoint) as nk, nk.subscribe("car") as sub:
        assert until(lambda: publish_once(transport) or sub.received > 0, poll_s=0.02)
        time.sleep(0.2)
        while sub.get(0.05) is not None:
            pass
        missed_before = sub.missed
        for seq in (10, 11, 14, 15, 20):
            transport.publish_estimate(wire.encode(estimate(seq)))
        seqs = []
        for _ in range(5):
            message = sub.get(5)
            assert message is not None
            seqs.append(message.sample.seq)
        assert seqs == [10, 11, 14, 15, 20]
        # the warm-up published seq 1: then 2..9, 12-13 and 16..19 never came
        assert sub.missed - missed_before == 8 + 2 + 4


def test_slow_reader_keeps_the_newest(service: tuple[ServiceTransport, str]) -> None:
    transport, endpoint = service
    with Client(endpoint) as nk, nk.subscribe("car", maxsize=5) as sub:
        assert until(lambda: publish_once(transport) or sub.received > 0, poll_s=0.02)
        time.sleep(0.2)  # let in-flight warm-up messages land
        before = sub.received
        for seq in range(100, 150):
            transport.publish_estimate(wire.encode(estimate(seq)))
            time.sleep(0.002)  # paced: a burst of express puts may be dropped by zenoh
        assert until(lambda: sub.received >= before + 50, poll_s=0.02)
        kept = []
        while (m := sub.get(0.2)) is not None:
            kept.append(m.sample.seq)
        assert kept == list(range(145, 150))
        assert sub.dropped >= 45


def test_close_wakes_a_reader_blocked_on_a_full_queue(
    service: tuple[ServiceTransport, str],
) -> None:
    transport, endpoint = service
    with Client(endpoint) as nk, nk.subscribe("car", maxsize=2) as sub:
        assert until(lambda: publish_once(transport) or sub.received >= 3, poll_s=0.02)
        got: list[Message | None] = []
        reader = threading.Thread(target=lambda: got.extend([sub.get(), sub.get(), sub.get()]))
        sub.close()  # the queue is full: close must still leave the end marker
        reader.start()
        reader.join(5)
        assert not reader.is_alive(), "get() blocked after close"
        assert got[-1] is None


def publish_once(transport: ServiceTransport) -> bool:
    transport.publish_estimate(wire.encode(estimate(1)))
    time.sleep(0.02)
    return False


def test_latest_via_get(service: tuple[ServiceTransport, str]) -> None:
    transport, endpoint = service
    with Client(endpoint) as nk:
        assert nk.latest("car", timeout_s=0.5) is None  # nothing published yet (reply_err)
        for seq in (1, 2, 3):
            transport.publish_estimate(wire.encode(estimate(seq)))
        assert nk.latest("car", timeout_s=5) == estimate(3)
        assert nk.latest("bike", timeout_s=0.3) is None
        transport.publish_status(wire.encode(Status(5, "degraded", {"resets": 1})))
        status = nk.latest("car", "status", timeout_s=5)
        assert isinstance(status, Status) and status.status == "degraded"


def test_immediate_get_after_connecting_still_answers(
    service: tuple[ServiceTransport, str],
) -> None:
    """Right after open the queryable may be unknown to the new session; latest() retries."""
    transport, endpoint = service
    transport.publish_estimate(wire.encode(estimate(42)))
    for _ in range(3):
        with Client(endpoint) as nk:
            assert nk.latest("car", timeout_s=5) == estimate(42)


def test_unreachable_router_in_client_mode_is_a_transport_error() -> None:
    with pytest.raises(TransportError, match="cannot open zenoh session"):
        Client(f"tcp/127.0.0.1:{free_port()}", mode="client")


def test_client_config_never_listens_nor_scouts(service: tuple[ServiceTransport, str]) -> None:
    _, endpoint = service
    with Client(endpoint) as nk:
        assert until(lambda: bool(nk.session.info.peers_zid()), poll_s=0.02)
    config = session_config(ZenohSettings(listen=(), connect=(endpoint,)))
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("listen/endpoints") == "[]"


# -- one endpoint validation for run and echo/client ----------------------------------------------
@pytest.mark.parametrize(
    ("endpoint", "why"),
    [
        ("bogus", "'bogus' is not an endpoint like 'tcp/127.0.0.1:7447'"),
        ("tcp/127.0.0.1", "is not an endpoint like"),
        ("tcp/127.0.0.1:0", "port must be in 1..65535"),
        ("tcp/127.0.0.1:65536", "port must be in 1..65535"),
    ],
)
def test_bad_endpoint_is_one_config_problem_before_any_session(endpoint: str, why: str) -> None:
    with pytest.raises(ConfigError) as info:
        Client(endpoint)
    assert len(info.value.problems) == 1, info.value.problems
    assert info.value.problems[0].startswith(f"connect[0]: {endpoint!r}")
    assert why in info.value.problems[0]
    # the daemon's [zenoh] check is the same function: the same sentence
    problems = endpoint_problems([endpoint], "zenoh.connect", listen=False)
    assert problems == ["zenoh." + info.value.problems[0]]


def test_good_endpoints_pass_the_shared_check() -> None:
    assert endpoint_problems(["tcp/127.0.0.1:1", "tcp/localhost:65535"], "c", listen=False) == []
    assert endpoint_problems(["tcp/[::1]:7447#iface=lo"], "c", listen=True) == []
    assert len(endpoint_problems(["tcp/0.0.0.0:7447"], "l", listen=True)) == 1
    assert endpoint_problems(["tcp/0.0.0.0:7447"], "c", listen=False) == []  # connect: fine


def test_echo_connect_bogus_prints_one_clean_line_and_exits_2() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "navkf", "echo", "--connect", "bogus", "--timeout", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert lines == [
        "navkf: config error: connect[0]: 'bogus' is not an endpoint like 'tcp/127.0.0.1:7447'"
    ], proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize(
    ("args", "hint"),
    [(["--key", "a//b"], "--key"), (["--vehicle", "a/b*"], "--vehicle")],
)
def test_echo_refuses_a_bad_key_expression_with_exit_2(args: list[str], hint: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "navkf", "echo", *args, "--timeout", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert f"Invalid value for {hint}: Invalid Key Expr" in proc.stderr
    assert ".rs:" not in proc.stderr and "Traceback" not in proc.stderr
    assert key_expr_problem("navkf/*/estimate") is None


def test_latest_whose_reply_does_not_decode_is_a_transport_error() -> None:
    """The docs promise TransportError for every failure of a get, a garbled reply included."""
    port = free_port()
    session = open_session(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))

    def answer(query: zenoh.Query) -> None:
        with query:
            query.reply("navkf/car/estimate", b'{"not": "an estimate"}')

    queryable = session.declare_queryable("navkf/car/estimate", answer, complete=True)
    try:
        with Client(f"tcp/127.0.0.1:{port}") as nk, pytest.raises(TransportError) as info:
            nk.latest("car", timeout_s=5.0)
        assert "get navkf/car/estimate: reply does not decode" in str(info.value)
        assert isinstance(info.value.__cause__, DecodeError)
    finally:
        queryable.undeclare()  # type: ignore[no-untyped-call]
        session.close()  # type: ignore[no-untyped-call]
