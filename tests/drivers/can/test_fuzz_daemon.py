"""≥ 100 000 random and damaged frames into a running `navkf run` (a subprocess, over slcan).

This process plays the bus: over the pty-linked slcan pair it sends the seed
scenario's navkf.dbc frames (40 s of it, as fast as the link takes them: the
filter runs on the sensor TIMESTAMP, not on arrival) with 100 000 bad frames
mixed into the middle 30 s: random standard and extended IDs, random payloads
on navkf's own IDs (a CRC-8 lets 1 in 256 through: their stamps land far from
the sensor clock and the pipeline drops them), wrong lengths, single-bit
corruptions of real frames (every one caught), exact repeats (counter), remote
frames. The same frames through an in-process codec say what the daemon
must count, exactly; the same samples through an in-process pipeline say
what it must estimate (its log), exactly; a Zenoh subscriber gets those
estimates (not all: bursts faster than real time overflow the publisher's
queue, which drops by design). The last 5 s are clean: the estimate must be
back at the DARE level, close to a run that never saw the fuzz.
"""

from __future__ import annotations

import signal
import subprocess
import time
from collections import Counter
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from navkf.client import Client, Message
from navkf.config.service import load_config
from navkf.core.pipeline import Pipeline
from navkf.core.samples import Estimate, Status, Truth
from navkf.drivers.can.codec import make_codec
from navkf.drivers.can.options import CanOptions, parse_can_options
from navkf.errors import DecodeError
from navkf.logs import LogReader
from navkf.replay.verify import first_mismatch
from tests.conftest import free_port
from tests.drivers.can.live import (
    VEHICLE,
    dare_position_std_m,
    navkf_cmd,
    scenario,
    stop_process,
    write_config,
)
from tests.drivers.can.ptyrelay import PtyRelay

SEED = 11
DURATION_S = 40.0
FUZZ_FRAMES = 100_000
FUZZ_FROM_S, FUZZ_TO_S = 5.0, 35.0

pytestmark = pytest.mark.slow


def build_frames(rng: np.random.Generator) -> tuple[list[can.Message], list[can.Message], int]:
    """(all frames in send order, the good frames alone, how many are fuzz)."""
    encoder = make_codec(CanOptions(), "emulator")
    good = [
        f for s in scenario(SEED, DURATION_S) if not isinstance(s, Truth) for f in encoder.encode(s)
    ]
    in_window = [i for i, f in enumerate(good) if FUZZ_FROM_S <= f.timestamp < FUZZ_TO_S]
    per_slot = np.bincount(rng.integers(0, len(in_window), FUZZ_FRAMES), minlength=len(in_window))
    out: list[can.Message] = []
    fuzz = 0
    slot = dict(zip(in_window, per_slot, strict=True))
    for i, f in enumerate(good):
        out.append(f)
        for _ in range(int(slot.get(i, 0))):
            out.append(_fuzz_frame(rng, f))
            fuzz += 1
    return out, good, fuzz


def _fuzz_frame(rng: np.random.Generator, last_good: can.Message) -> can.Message:
    kind = rng.random()
    data = bytes(rng.integers(0, 256, 8, dtype=np.uint8))
    if kind < 0.35:  # anything with a standard ID
        dlc = int(rng.integers(0, 9))
        return can.Message(
            arbitration_id=int(rng.integers(0, 0x800)), data=data[:dlc], is_extended_id=False
        )
    if kind < 0.50:  # an extended ID
        dlc = int(rng.integers(0, 9))
        return can.Message(
            arbitration_id=int(rng.integers(0, 1 << 29)), data=data[:dlc], is_extended_id=True
        )
    if kind < 0.80:  # random payload on our own IDs
        return can.Message(
            arbitration_id=int(rng.choice([0x120, 0x121])), data=data, is_extended_id=False
        )
    if kind < 0.85:  # our IDs, wrong length
        dlc = int(rng.integers(0, 8))
        return can.Message(
            arbitration_id=int(rng.choice([0x120, 0x121])), data=data[:dlc], is_extended_id=False
        )
    if kind < 0.93:  # a real frame with one bit flipped
        payload = bytearray(last_good.data)
        bit = int(rng.integers(0, 64))
        payload[bit // 8] ^= 1 << (bit % 8)
        return can.Message(
            arbitration_id=last_good.arbitration_id, data=bytes(payload), is_extended_id=False
        )
    if kind < 0.98:  # the same frame again (a stuck or replaying node)
        return can.Message(
            arbitration_id=last_good.arbitration_id,
            data=bytes(last_good.data),
            is_extended_id=False,
        )
    return can.Message(
        arbitration_id=int(rng.choice([0x120, 0x121])),
        is_remote_frame=True,
        dlc=8,
        is_extended_id=False,
    )


def expected(
    table: dict[str, Any], config_pipeline: Any, frames: list[can.Message], good: list[can.Message]
) -> dict[str, Any]:
    """What the daemon must count and estimate: the same frames through codec and pipeline."""
    codec = make_codec(parse_can_options(table, "can"), "can")
    rejected: Counter[str] = Counter()
    pipeline = Pipeline(config_pipeline)
    estimates: list[Estimate] = []
    decoded = garbage = 0
    is_good = {id(f) for f in good}
    for f in frames:
        try:
            samples = codec.decode(f, 0)
        except DecodeError as exc:
            rejected[exc.reason] += 1
            continue
        decoded += len(samples)
        if id(f) not in is_good:
            garbage += len(samples)  # passed the CRC by chance, or an exact repeat after one
        for s in samples:
            e = pipeline.feed(s)
            if e is not None:
                estimates.append(e)
    return {
        "rejected": rejected,
        "decoded": decoded,
        "garbage": garbage,
        "counters": codec.counters,
        "estimates": estimates,
    }


@pytest.fixture(scope="module")
def fuzz_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp: Path = tmp_path_factory.mktemp("can_fuzz")
    frames, good, n_fuzz = build_frames(np.random.default_rng(20261216))
    port = free_port()
    table = {"stamp_signal": "TIMESTAMP"}
    estimates: list[Message] = []
    statuses: list[Message] = []
    with PtyRelay() as relay:
        config_path = write_config(
            tmp / "can.toml", channel=relay.b, port=port, log_dir=tmp / "logs", source=table
        )
        err_path = tmp / "daemon.err"
        with open(err_path, "wb") as err:
            daemon = subprocess.Popen(
                navkf_cmd("run", "--config", str(config_path)),
                stdout=subprocess.DEVNULL,
                stderr=err,
            )
        sender: can.BusABC | None = None
        try:
            with Client(f"tcp/127.0.0.1:{port}") as nk:
                watch = nk.watch(VEHICLE)
                nk.subscribe(VEHICLE, callback=estimates.append, maxsize=1 << 20)
                nk.subscribe(VEHICLE, kind="status", callback=statuses.append)
                assert watch.wait(VEHICLE, True, timeout_s=30)
                deadline = time.monotonic() + 30
                while not statuses and time.monotonic() < deadline:
                    time.sleep(0.05)
                sender = can.Bus(interface="slcan", channel=relay.a, sleep_after_open=0)
                t0 = time.monotonic()
                for f in frames:
                    sender.send(f)
                sent_s = time.monotonic() - t0

                def received() -> int:
                    last = statuses[-1].sample if statuses else None
                    return (
                        int(last.sources["can"].get("received", 0))
                        if isinstance(last, Status)
                        else 0
                    )

                deadline = time.monotonic() + 90
                while (
                    received() < len(frames)
                    and time.monotonic() < deadline
                    and daemon.poll() is None
                ):
                    time.sleep(0.2)
                done_s = time.monotonic() - t0
                alive_during = daemon.poll() is None
                daemon.send_signal(signal.SIGTERM)
                rc = daemon.wait(timeout=30)
                time.sleep(0.3)
        finally:
            if sender is not None:
                sender.shutdown()
            stop_process(daemon)
        relay_counters = dict(relay.counters)
    config = load_config(config_path)
    return {
        "frames": frames,
        "good": good,
        "n_fuzz": n_fuzz,
        "rc": rc,
        "alive_during": alive_during,
        "stderr": err_path.read_text("utf-8", errors="replace"),
        "estimates": [m.sample for m in estimates if isinstance(m.sample, Estimate)],
        "logged": _logged_estimates(tmp / "logs"),
        "status": statuses[-1].sample,
        "relay": relay_counters,
        "want": expected(table, config.pipeline, frames, good),
        "clean": expected(table, config.pipeline, good, good),
        "times": (sent_s, done_s),
    }


def test_the_daemon_took_all_of_it_and_exits_cleanly(fuzz_run: dict[str, Any]) -> None:
    assert fuzz_run["n_fuzz"] == FUZZ_FRAMES
    assert fuzz_run["alive_during"] and fuzz_run["rc"] == 0, fuzz_run["stderr"]
    assert "Traceback" not in fuzz_run["stderr"]
    assert fuzz_run["relay"].get("dropped", 0) == 0
    sent_s, done_s = fuzz_run["times"]
    print(f"sent in {sent_s:.1f} s, processed in {done_s:.1f} s")


def test_every_bad_frame_is_counted_by_reason_exactly(fuzz_run: dict[str, Any]) -> None:
    can_stats = fuzz_run["status"].sources["can"]
    want = fuzz_run["want"]
    assert can_stats["received"] == len(fuzz_run["frames"])
    assert can_stats["rejected_by_reason"] == dict(want["rejected"])
    assert can_stats["decoded"] == want["decoded"]
    for key in ("ignored", "ignored.unknown_id", "ignored.remote", "lost_frames"):
        assert can_stats.get(key, 0) == want["counters"][key], key
    reasons = want["rejected"]
    # the fuzz hit every check it can reach over slcan, in the proportions it was drawn with
    assert 20_000 < reasons["bad_checksum"] < 45_000
    assert 2_000 < reasons["wrong_dlc"] < 10_000
    assert reasons["counter_repeated"] > 3_000  # the exact repeats
    assert want["counters"]["ignored.unknown_id"] > 45_000
    assert can_stats.get("dropped", 0) == 0 and fuzz_run["status"].counters["bus_dropped"] == 0


def _logged_estimates(log_dir: Path) -> list[Estimate]:
    (path,) = sorted(log_dir.glob("*.mcap"))
    with LogReader(path) as reader:
        return [s for _, s in reader.iter_samples() if isinstance(s, Estimate)]


def test_it_kept_estimating_from_the_good_frames(fuzz_run: dict[str, Any]) -> None:
    got, want = fuzz_run["logged"], fuzz_run["want"]["estimates"]
    mismatch = first_mismatch(want, got)  # the daemon's log: every estimate it made
    assert mismatch is None, mismatch.describe()
    # what the subscriber received is the log's, seq for seq, up to the last one. Not all
    # of it: the frames come faster than real time, in bursts the daemon decodes at several
    # thousand per second, and its Zenoh publisher drops rather than blocks (by design)
    by_seq = {e.seq: e for e in got}
    received = fuzz_run["estimates"]
    mismatch = first_mismatch([by_seq[e.seq] for e in received], received)
    assert mismatch is None, mismatch.describe()
    assert received[-1].seq == got[-1].seq
    print(f"subscriber: {len(received)} of {len(got)} estimates")
    # a frame that passed the CRC by chance can cost a good one (its counter value makes the
    # next good frame a repeat; its stamp or value is then rejected by the pipeline), no more
    n_good = round(DURATION_S * 100) + 1
    garbage = fuzz_run["want"]["garbage"]
    assert 0 < garbage < 3 * FUZZ_FRAMES / 256  # ≈ 35 000 random payloads on our IDs / 256
    assert n_good - garbage <= len(got) <= n_good
    assert got[-1].stamp_ns == round(DURATION_S * 1e9) and got[-1].status == "ok"


def test_after_the_fuzz_the_estimate_is_the_clean_runs_at_the_dare_level(
    fuzz_run: dict[str, Any],
) -> None:
    clean = {e.stamp_ns: e for e in fuzz_run["clean"]["estimates"]}
    truth = {s.stamp_ns: s for s in scenario(SEED, DURATION_S) if isinstance(s, Truth)}
    tail = [e for e in fuzz_run["logged"] if e.stamp_ns >= (DURATION_S - 5) * 1e9]
    assert len(tail) == 501
    dare = dare_position_std_m()
    for e in tail:
        c = clean[e.stamp_ns]
        assert abs(e.position_m - c.position_m) < 0.05 * c.position_std_m  # same solution
        assert e.position_std_m == pytest.approx(dare[(e.stamp_ns // 10_000_000) % 100], rel=0.03)
    err = np.array([e.position_m - truth[e.stamp_ns].position_m for e in tail])
    sd = np.array([e.position_std_m for e in tail])
    assert np.sqrt(np.mean(err**2)) < 3.0 * np.sqrt(np.mean(sd**2))
