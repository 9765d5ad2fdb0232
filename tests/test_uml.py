"""The User-Mode Linux harness (tests/uml.py) and how its results reach the outer pytest.

Booted for real where it can be (else skipped, saying why): the kernel has
SocketCAN (the CAN modules loaded, ``vcan0`` up at MTU 16, an AF_CAN socket
opens), ``/dev/shm`` is a tmpfs, ``lo`` is up, the command's exit status and
output come back unchanged, and a command over its budget is stopped (exit
124 from ``timeout``) within the outer bound. Then the delegation of
``tests/drivers/can/socketcan/conftest.py``: an outer pytest on a copy of
that conftest with a passing, a failing and a skipping test reports one
pass and two failures — an inner skip is not a pass.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.uml import host_has_af_can, run_in_uml, uml_problem

REPO = Path(__file__).parents[1]
CONFTEST = REPO / "tests/drivers/can/socketcan/conftest.py"

PROBE = """
set -u
echo "in_uml=$NAVKF_IN_UML"
grep -oE '^(can|can_raw|can_dev|vcan|vxcan|slcan|can_gw) ' /proc/modules \\
  | sort | tr -d ' ' | tr '\\n' ,
echo
ip -o link show vcan0
ip -o link show lo
stat -f -c 'shm=%T' /dev/shm
python3 -c 'import socket as s; s.socket(s.AF_CAN, s.SOCK_RAW, s.CAN_RAW); print("af_can=ok")'
exit 3
"""


def _needs_uml() -> None:
    problem = uml_problem()
    if problem is not None:
        pytest.skip(f"User-Mode Linux cannot run here: {problem}")


@pytest.mark.slow
def test_kernel_has_socketcan_and_reports_the_command(tmp_path: Path) -> None:
    _needs_uml()
    env = {"PATH": os.environ["PATH"], "HOME": str(tmp_path)}
    run = run_in_uml(["sh", "-c", PROBE], cwd=tmp_path, env=env, timeout_s=90)
    assert run.rc == 3, run.describe()
    lines = run.output.splitlines()
    assert lines[0] == "in_uml=1"
    assert lines[1] == "can,can_dev,can_gw,can_raw,slcan,vcan,vxcan,", run.output
    assert " vcan0: " in lines[2] and "mtu 16 " in lines[2] and ",UP," in lines[2]
    assert " lo: " in lines[3] and ",UP," in lines[3]
    assert lines[4:] == ["shm=tmpfs", "af_can=ok"]


@pytest.mark.slow
def test_a_command_over_its_budget_is_stopped(tmp_path: Path) -> None:
    _needs_uml()
    env = {"PATH": os.environ["PATH"], "HOME": str(tmp_path)}
    run = run_in_uml(["sh", "-c", "echo started; sleep 600"], cwd=tmp_path, env=env, timeout_s=30)
    assert run.rc == 124, run.describe()  # timeout(1) inside, 25 s before the outer bound
    assert run.output == "started\n" and not run.timed_out
    assert run.elapsed_s < 30


INNER_TESTS = """
import os, socket
import pytest

def test_passes():
    assert os.environ["NAVKF_IN_UML"] == "1"
    socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()

def test_fails():
    assert 1 + 1 == 3

def test_skips():
    pytest.skip("something missing")
"""


@pytest.mark.slow
def test_inner_outcomes_reach_the_outer_run(tmp_path: Path) -> None:
    _needs_uml()
    if host_has_af_can():
        pytest.skip("this kernel has AF_CAN: the SocketCAN tests run natively, not delegated")
    suite = tmp_path / "suite"
    suite.mkdir()
    shutil.copy(CONFTEST, suite / "conftest.py")
    (suite / "test_inner.py").write_text(INNER_TESTS)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("NAVKF_IN_UML", None)
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "-rA", str(suite)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    out = done.stdout
    assert done.returncode == 1, out + done.stderr
    assert "1 passed" in out.splitlines()[-1] and "2 failed" in out.splitlines()[-1], out
    assert "PASSED suite/test_inner.py::test_passes" in out
    assert "FAILED suite/test_inner.py::test_fails - Failed: failed inside User-Mode" in out
    assert "assert (1 + 1) == 3" in out
    assert "FAILED suite/test_inner.py::test_skips - Failed: skipped inside User-" in out
    assert "skipped inside User-Mode Linux (not a pass): Skipped: something missing" in out
    assert "something missing" in out
