"""One flipped bit in a flight log's header, through the real CLI (issue 25 item 7).

Copies of the real logs in ``../shared/data`` are mutated in ``tmp_path`` as an
attacker's fuzzer did: a DataFlash ``FMT`` column renamed (``Status`` →
``Stauus``, ``AccX`` → ``Acc.``), a ``,`` turned into ``.`` in a column list, a
ULog format definition's ``timestamp`` → ``timestAmp``. Each used to end in a
traceback (``AttributeError``, ``KeyError: 'timestamp'``). Now ``log info``
lists the damage and exits 0, ``replay`` replays the rest and exits 1 with one
line, and every record of the other types is kept: the oracle is the same
command on the undamaged copy.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.conftest import run_navkf

DF = "arducopter344_flight.bin"
HOP = "pyulog_sample_px4_events.ulg"


def _flip(data: bytes, anchor: bytes, old: bytes, new: bytes) -> bytes:
    """``data`` with the first ``old`` after ``anchor`` replaced by ``new`` (same length)."""
    at = data.index(old, data.index(anchor))
    assert len(old) == len(new)
    return data[:at] + new + data[at + len(old) :]


# (file, anchor, old, new, what log info must say, the type lost, types kept)
CASES = {
    "df_status": (DF, b"GPS\0", b"Status", b"Stauus", "FMT of GPS damaged: no column Status"),
    "df_comma": (
        DF,
        b"ATT\0",
        b"TimeUS,DesRoll",
        b"TimeUS.DesRoll",
        "FMT of ATT damaged: its FMT lists 8 columns for 9 fields",
    ),
    "df_accx": (DF, b"IMU\0", b"AccX", b"Acc.", "FMT of IMU damaged: no column AccX"),
    "ulog_gps": (
        HOP,
        b"Fvehicle_gps_position:",
        b"timestamp;",
        b"timestAmp;",
        "format definition of vehicle_gps_position damaged: no 'timestamp' field",
    ),
    "ulog_accel": (
        HOP,
        b"Fsensor_combined:",
        b"timestamp;",
        b"timestAmp;",
        "format definition of sensor_combined damaged: no 'timestamp' field",
    ),
}


def _topics(stdout: str) -> dict[str, int]:
    """``/navkf/...`` and raw topic message counts from ``log info``'s listing."""
    return {m[1]: int(m[2]) for m in re.finditer(r"^\s+(/\S+)\s+(\d+) msgs", stdout, re.M)}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_flipped_bit_in_a_header_is_reported_and_the_rest_kept(
    case: str, shared_data: Path, tmp_path: Path
) -> None:
    name, anchor, old, new, said = CASES[case]
    clean = tmp_path / f"clean{Path(name).suffix}"
    clean.write_bytes((shared_data / name).read_bytes())
    bad = tmp_path / f"bad{Path(name).suffix}"
    bad.write_bytes(_flip(clean.read_bytes(), anchor, old, new))

    info = run_navkf("log", "info", bad, timeout_s=180)
    assert info.returncode == 0, info.stderr
    assert "Traceback" not in info.stdout + info.stderr
    assert f"  damaged: {said}" in info.stdout
    before = _topics(run_navkf("log", "info", clean, timeout_s=180).stdout)
    after = _topics(info.stdout)
    lost = {t for t in before if after.get(t) != before[t]}
    # only what the damaged type feeds changes; every other raw topic is kept whole
    expected_lost = {
        "df_status": {"/navkf/position", "/navkf/velocity", "/dataflash/GPS"},
        "df_comma": {"/dataflash/ATT"},  # the attitude then comes from AHR2
        "df_accx": {"/navkf/accel", "/dataflash/IMU"},
        "ulog_gps": {"/navkf/position", "/navkf/velocity", "/ulog/vehicle_gps_position"},
        "ulog_accel": {"/navkf/accel", "/ulog/sensor_combined"},
    }[case]
    assert lost == expected_lost, (before, after)
    assert sum(before.values()) > 5000

    out = tmp_path / "out.mcap"
    replay = run_navkf("replay", bad, "-o", out, timeout_s=180)
    assert replay.returncode == 1
    lines = replay.stderr.splitlines()
    errors = [line for line in lines if line.startswith("navkf: error:")]
    assert len(errors) == 1 and "damaged header" in errors[0] and said in errors[0], lines
    assert "Traceback" not in replay.stderr
    if case == "df_accx":  # no accelerometer left: nothing to replay, nothing written
        assert "no accelerometer sample left to replay" in errors[0] and not out.exists()
    else:  # the rest was replayed
        assert f"the rest is replayed into {out}" in errors[0]
        replayed = _topics(run_navkf("log", "info", out, timeout_s=120).stdout)
        # at most one estimate per accelerometer sample kept (ulog_accel: PX4's 1 Hz
        # sensor_accel; ulog_gps: none before the first of sensor_gps's 1 Hz fixes)
        assert 30 < replayed["/navkf/estimate"] <= after["/navkf/accel"]
