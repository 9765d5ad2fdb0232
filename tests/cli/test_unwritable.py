"""An output that cannot be written: one line, exit code 1, no traceback, for every command.

The tests run as root, and root writes through ``chmod 555``. What root cannot write,
and what these tests use instead:

* ``/sys``: sysfs refuses to create files and folders, to root too (EACCES/EPERM);
* a folder with the immutable attribute (``chattr +i``, ext4 and most other Linux file
  systems): nothing can be created in it, by root either. That is the systemd unit's
  case of a log in a folder the report cannot write beside (``/var/lib/navkf/logs`` read
  only to the user): skipped, with the reason, where the file system has no such flag.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from navkf.sim.stream import write_sim_log
from tests.conftest import run_navkf

SYS = Path("/sys")


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("unwritable") / "run.mcap"
    write_sim_log(path, 30.0)
    return path


def _one_error_line(result: subprocess.CompletedProcess[str]) -> str:
    assert "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("navkf: error: "), lines[0]
    return lines[0]


@pytest.mark.skipif(not SYS.is_dir(), reason="no /sys on this system")
@pytest.mark.parametrize(
    "args",
    [
        ["report", "{log}", "-o", "/sys/navkf-report"],
        ["demo", "--duration", "30", "--settle", "5", "-o", "/sys/navkf-demo"],
        ["sim", "--duration", "1", "-o", "/sys/navkf-sim.mcap"],
        ["replay", "{log}", "-o", "/sys/navkf-replay.mcap"],
        ["log", "recover", "{log}", "-o", "/sys/navkf-recovered.mcap"],
        ["identify", "{log}", "-o", "/sys/navkf-filter.toml"],
        ["identify", "{log}", "--plot", "/sys/navkf-plots"],
    ],
    ids=lambda args: " ".join(args[:2]),
)
def test_an_output_root_cannot_write_is_one_line_exit_1(sim_log: Path, args: list[str]) -> None:
    argv = [a.replace("{log}", str(sim_log)) for a in args]
    out = next(Path(a) for a in argv if a.startswith("/sys/"))
    result = run_navkf(*argv, timeout_s=120)
    assert result.returncode == 1, result.stderr
    line = _one_error_line(result)
    # names what could not be written, and why (the OS's words)
    assert f"cannot write {out}" in line, line
    assert line.endswith(
        (
            "Permission denied (-o/--out names somewhere else)",
            "Operation not permitted (-o/--out names somewhere else)",
        )
    ), line
    assert result.stdout == ""  # refused before any work: nothing was computed or printed
    assert not out.exists()


@pytest.fixture
def immutable_dir(tmp_path: Path) -> Iterator[Path]:
    """A folder nothing can be created in, by root either (``chattr +i``); always undone."""
    folder = tmp_path / "logs"
    folder.mkdir()
    yield folder
    subprocess.run(["chattr", "-i", str(folder)], check=False, capture_output=True)


def _make_immutable(folder: Path) -> None:
    chattr = shutil.which("chattr")
    if chattr is None:
        pytest.skip("no chattr: cannot make a folder root cannot write")
    done = subprocess.run([chattr, "+i", str(folder)], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"chattr +i not supported here: {done.stderr.strip()}")
    try:
        (folder / "probe").touch()
    except OSError:
        return
    (folder / "probe").unlink()
    pytest.skip("an immutable folder is still writable here")


def test_report_beside_a_log_in_a_read_only_folder_is_one_line(
    sim_log: Path, immutable_dir: Path
) -> None:
    log = immutable_dir / "navkf-demo.mcap"
    shutil.copy(sim_log, log)
    _make_immutable(immutable_dir)
    result = run_navkf("report", log, timeout_s=120)
    assert result.returncode == 1, result.stderr
    line = _one_error_line(result)
    assert f"cannot write {immutable_dir / 'navkf-demo_report'}" in line, line
    assert line.endswith("Operation not permitted (-o/--out names somewhere else)"), line
    # replay's default output is beside its input too: the same refusal
    replayed = run_navkf("replay", log, timeout_s=120)
    assert replayed.returncode == 1, replayed.stderr
    line = _one_error_line(replayed)
    assert f"cannot write {immutable_dir / 'navkf-demo.replay.mcap'}" in line, line
    # and with somewhere writable given, the same log reports
    done = run_navkf("report", log, "-o", immutable_dir.parent / "out", timeout_s=120)
    assert done.returncode == 0, done.stderr
    assert (immutable_dir.parent / "out" / "states.png").stat().st_size > 10_000


def test_a_write_that_fails_midway_is_one_line_exit_1(sim_log: Path, tmp_path: Path) -> None:
    """The backstop: the folder is writable, one figure's path is taken by a folder."""
    out = tmp_path / "report"
    (out / "states.png").mkdir(parents=True)
    result = run_navkf("report", sim_log, "-o", out, "--force", timeout_s=120)
    assert result.returncode == 1, result.stderr
    line = _one_error_line(result)
    assert str(out / "states.png") in line and line.endswith("Is a directory"), line
