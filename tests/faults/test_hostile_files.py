"""Special files and hostile configs through the real CLI: refused in one line, nothing hangs.

``/dev/zero`` and ``/dev/full`` (endless reads), a FIFO with no writer (an
open or a read that never returns), ``/proc/self/mem`` (a "regular file" that
cannot be read), oversized regular files, TOML nested 5000 deep (from a file
and from a log's recorded ``config_toml``) and a 300-character vehicle name,
as ``--config``, as the files a config names (``signing_key``, the TLS files,
a DBC, a tlog URL, an ``mcap`` source) and as the input of the importers. Every
run is a subprocess (``tests.faults._measure``: 2 GiB RLIMIT_AS, a deadline,
peak RSS); the README's exit codes (2 before anything starts, 1 for a file
that fails at start), one line each, no traceback.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from navkf.logs import LogWriter
from tests.conftest import free_port
from tests.faults._measure import Measured, run_measured
from tests.logs._util import sim_samples

DEADLINE_S = 30.0  # everything here takes a few seconds; a hang is killed and fails
PEAK_MB = 400


@pytest.fixture
def specials(tmp_path: Path) -> dict[str, Path]:
    """A FIFO nobody writes to and the endless devices."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    out = {"fifo": fifo, "/dev/zero": Path("/dev/zero")}
    if Path("/dev/full").exists():
        out["/dev/full"] = Path("/dev/full")
    return out


def _link(tmp_path: Path, target: Path, name: str) -> Path:
    """``name`` (with the suffix an importer wants) pointing at a special file."""
    path = tmp_path / name
    path.symlink_to(target)
    return path


def refused(run: Measured, rc: int, prefix: str, *needles: str) -> str:
    """One line starting with ``prefix`` holding every needle; exit ``rc``; bounded."""
    print(f"\n  {run.figures()}: {run.stderr.strip().splitlines()[-1:]}")
    assert not run.timed_out, "hung: killed at the deadline"
    assert "Traceback" not in run.stderr + run.stdout, run.stderr
    assert run.rc == rc, (run.rc, run.stderr)
    lines = run.lines(prefix)
    assert len(lines) == 1, run.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert run.peak_rss_mb < PEAK_MB, run.figures()
    return lines[0]


def check(*args: str | Path) -> Measured:
    return run_measured("run", "--check", *args, timeout_s=DEADLINE_S)


# -- --config ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["fifo", "/dev/zero", "/dev/full"])
def test_special_file_as_config(specials: dict[str, Path], tmp_path: Path, name: str) -> None:
    if name not in specials:
        pytest.skip(f"{name} not available on this system")
    what = "a FIFO" if name == "fifo" else "a character device"
    run = check("--config", specials[name])
    refused(run, 2, "Error:", f"is {what}, not a regular file")
    # the same rule for replay's --config (and every other input argument)
    log = tmp_path / "x.mcap"
    log.write_bytes(b"")
    replay = run_measured("replay", "--config", specials[name], log, timeout_s=DEADLINE_S)
    refused(replay, 2, "Error:", "not a regular file")


def test_config_larger_than_its_cap(tmp_path: Path) -> None:
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * 110_000)  # 1.1 MB of comments: valid TOML, too large
    refused(check("--config", big), 2, "navkf: config error:", "larger than the 1 MiB")
    almost = tmp_path / "almost.toml"
    almost.write_text("# padding\n" * 100_000)  # 1.0 MB: under the cap, accepted
    assert check("--config", almost).rc == 0


# -- files a config names ------------------------------------------------------------------------


def _config(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "navkf.toml"
    path.write_text(body)
    return path


@pytest.mark.parametrize("name", ["fifo", "/dev/zero", "/dev/full"])
def test_special_file_as_signing_key_tls_dbc_tlog(
    specials: dict[str, Path], tmp_path: Path, name: str
) -> None:
    if name not in specials:
        pytest.skip(f"{name} not available on this system")
    special = specials[name]
    what = "a FIFO" if name == "fifo" else "a character device"
    cases = {
        "signing_key": (
            '[sources.m]\ndriver = "mavlink"\nurl = "udpin:127.0.0.1:14550"\n'
            f'signing_key = "{special}"\n',
            "sources.m.signing_key:",
        ),
        "tls": (
            f'[zenoh]\nlisten = ["tls/127.0.0.1:7447"]\n'
            f'tls = {{ root_ca = "{special}", cert = "{special}", key = "{special}" }}\n',
            "zenoh.tls.root_ca:",
        ),
        "dbc": (
            '[sources.c]\ndriver = "can"\ninterface = "virtual"\nchannel = "x"\n'
            f'dbc = "{special}"\n',
            "dbc:",
        ),
        "tlog": (
            f'[sources.m]\ndriver = "mavlink"\nurl = "{_link(tmp_path, special, "flight.tlog")}"\n',
            "sources.m.url:",
        ),
    }
    for kind, (body, where) in cases.items():
        run = check("--config", _config(tmp_path, body))
        print(f"\n  {kind}:", end="")
        lines = [line for line in run.stderr.splitlines() if "not a regular file" in line]
        assert not run.timed_out and run.rc == 2, (kind, run.figures(), run.stderr)
        assert "Traceback" not in run.stderr, run.stderr
        # one line per file: TLS names three files, the others one
        assert len(lines) == (3 if kind == "tls" else 1), (kind, run.stderr)
        assert where in lines[0] and f"is {what}" in lines[0], (kind, lines)
        assert all(line.startswith("navkf: config error:") for line in lines), lines
        assert run.peak_rss_mb < PEAK_MB, run.figures()
        print(f" {run.figures()}", end="")


def test_signing_key_larger_than_its_cap(tmp_path: Path) -> None:
    key = tmp_path / "big.key"
    key.write_bytes(b"0" * 5000)
    body = (
        f'[sources.m]\ndriver = "mavlink"\nurl = "udpin:127.0.0.1:14550"\nsigning_key = "{key}"\n'
    )
    run = check("--config", _config(tmp_path, body))
    line = refused(run, 2, "navkf: config error:", "larger than the 4096 bytes")
    assert "0000" not in line  # never the content


def test_proc_self_mem_as_mcap_source(tmp_path: Path) -> None:
    """A "regular file" of size 0 that fails on read: --check passes (it names a file),
    the start fails with one line and exit 1 (a file a valid config names)."""
    body = '[sources.sim]\ndriver = "mcap"\npath = "/proc/self/mem"\n'
    config = _config(tmp_path, body)
    assert check("--config", config).rc == 0
    port = free_port()
    run = run_measured(
        "run",
        "--config",
        config,
        "--no-log",
        "--listen",
        f"tcp/127.0.0.1:{port}",
        timeout_s=60,
    )
    refused(run, 1, "navkf: error:", "/proc/self/mem", "cannot read log")
    # as an argument: not an MCAP file (its magic cannot be read) and no importer's suffix
    info = run_measured("log", "info", "/proc/self/mem", timeout_s=DEADLINE_S)
    refused(info, 1, "navkf: error:", "/proc/self/mem: not an MCAP file")
    mem = _link(tmp_path, Path("/proc/self/mem"), "mem.mcap")  # read as MCAP by its suffix
    replay = run_measured("replay", mem, "-o", tmp_path / "out.mcap", timeout_s=DEADLINE_S)
    refused(replay, 1, "navkf: error:", "cannot read log")


# -- the importers -------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".tlog", ".ulg", ".bin", ".log", ".mcap"])
def test_fifo_and_device_as_importer_input(tmp_path: Path, suffix: str) -> None:
    fifo = tmp_path / f"fifo{suffix}"
    os.mkfifo(fifo)
    zero = _link(tmp_path, Path("/dev/zero"), f"zero{suffix}")
    for path, what in ((fifo, "a FIFO"), (zero, "a character device")):
        for args in (
            ("log", "info", path),
            ("replay", path, "-o", tmp_path / "out.mcap"),
            ("report", path, "-o", tmp_path / "report"),
        ):
            run = run_measured(*args, timeout_s=DEADLINE_S)
            refused(run, 2, "Error:", f"is {what}, not a regular file")
        assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "report").exists()


# -- TOML nested deep ----------------------------------------------------------------------------

DEEP = {
    "arrays": "x = " + "[" * 5000 + "]" * 5000 + "\n",
    "inline tables": "x = " + "{a = " * 5000 + "1" + "}" * 5000 + "\n",
    "table headers": "[" + ".".join(["a"] * 5000) + "]\nx = 1\n",
}


@pytest.mark.parametrize("form", sorted(DEEP))
def test_toml_nested_5000_deep(tmp_path: Path, form: str) -> None:
    config = _config(tmp_path, DEEP[form])
    refused(check("--config", config), 2, "navkf: config error:", "nested deeper than 32")


def test_toml_nested_deep_in_a_logs_recorded_config(tmp_path: Path) -> None:
    """A log whose navkf.service metadata holds 5000-deep TOML: replay refuses it in one line."""
    log = tmp_path / "deep.mcap"
    deep = "[filter]\nnis_gate = 25.0\n" + DEEP["arrays"]
    metadata = {"navkf.service": {"config_toml": deep}}
    with LogWriter(log, metadata=metadata, flush_interval_s=None) as writer:
        for sample in sim_samples(2.0, seed=3):
            writer.write(sample)
    out = tmp_path / "out.mcap"
    run = run_measured("replay", log, "-o", out, "--max", timeout_s=60)
    refused(run, 2, "navkf: config error:", "log metadata navkf.service", "nested deeper")
    assert not out.exists()
    info = run_measured("log", "info", log, timeout_s=60)
    assert info.rc == 0 and "Traceback" not in info.stderr, info.stderr


# -- names ---------------------------------------------------------------------------------------


def test_vehicle_name_is_bounded(tmp_path: Path) -> None:
    refused(check("--vehicle", "v" * 300), 2, "navkf: config error:", "300 characters")
    config = _config(tmp_path, f'[vehicle]\nname = "{"v" * 65}"\n')
    refused(check("--config", config), 2, "navkf: config error:", "vehicle.name", "at most 64")
    ok = check("--vehicle", "v" * 64)
    assert ok.rc == 0 and f'name = "{"v" * 64}"' in ok.stdout, ok.stderr
