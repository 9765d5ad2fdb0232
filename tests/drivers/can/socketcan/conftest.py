"""The SocketCAN tests run in a real Linux CAN stack: this kernel's, or User-Mode Linux's.

Every test in this directory needs AF_CAN, ``vcan`` and root (it creates
interfaces, namespaces, line disciplines). Where it runs:

* **natively** when this kernel has AF_CAN, this is root and ``vcan0`` exists
  or can be created (``ip link add dev vcan0 type vcan``), or inside the UML
  kernel (where the tests are root, whoever booted it);
* **inside User-Mode Linux** (:mod:`tests.uml`) otherwise (no AF_CAN, not root):
  the first such test boots the kernel once and runs every selected test of
  this directory there (``python -m pytest NODEIDS`` on the same checkout and
  venv); each test here then reports its own inner outcome: an inner pass
  passes, an inner failure fails with the inner report, **an inner skip
  fails** (inside that kernel nothing may be missing), a test the inner run
  never reported fails, and so does a kernel that gives no exit status;
* **skipped**, with both reasons, when neither is possible.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tests.uml import CAN_UTILS, host_has_af_can, in_uml, run_in_uml, uml_problem

HERE = Path(__file__).parent
REPORT_ENV = "NAVKF_UML_REPORT"
UML_TIMEOUT_S = 420.0  # the whole inner run, boot to power-off (the tests' timeout: + 60 s)


def _vcan0_problem() -> str | None:
    """Why this kernel cannot give the tests ``vcan0`` (None: it can)."""
    if not host_has_af_can():
        return "this kernel has no AF_CAN (SocketCAN)"
    if os.geteuid() != 0:  # the tests create interfaces, namespaces, line disciplines
        return "not root here"
    missing = [tool for tool in CAN_UTILS if shutil.which(tool) is None]
    if missing:
        return f"no {', '.join(missing)} (Debian: apt-get install can-utils, or `make can-kernel`)"
    if not Path("/sys/class/net/vcan0").exists():
        ip = shutil.which("ip")
        if ip is None:
            return "no vcan0 and no `ip` to create it"
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            subprocess.run(
                [ip, "link", "add", "dev", "vcan0", "type", "vcan"],
                timeout=10,
                check=True,
                capture_output=True,
            )
            subprocess.run(
                [ip, "link", "set", "vcan0", "mtu", "16"], timeout=10, capture_output=True
            )
        if not Path("/sys/class/net/vcan0").exists():
            return "no vcan0 and it cannot be created (root and the vcan module are needed)"
    subprocess.run(["ip", "link", "set", "up", "vcan0"], timeout=10, capture_output=True)
    state = Path("/sys/class/net/vcan0/operstate").read_text().strip()
    return None if state in ("up", "unknown") else f"vcan0 is {state} and cannot be set up"


@dataclass
class _Mode:
    where: str  # "native", "uml" (delegate to it) or "skip"
    reason: str = ""
    nodeids: list[str] = field(default_factory=list)
    results: dict[str, dict[str, Any]] | None = None
    run_text: str = ""
    run_failed: str = ""


_MODE_KEY = pytest.StashKey[_Mode]()


def _mode(config: pytest.Config) -> _Mode:
    if _MODE_KEY not in config.stash:
        native = _vcan0_problem()
        if native is None or in_uml():
            config.stash[_MODE_KEY] = _Mode("native")
        else:
            uml = uml_problem()
            config.stash[_MODE_KEY] = (
                _Mode("uml", f"{native}: run inside User-Mode Linux")
                if uml is None
                else _Mode("skip", f"{native}, and User-Mode Linux cannot run: {uml}")
            )
    return config.stash[_MODE_KEY]


def _ours(item: pytest.Item) -> bool:
    return Path(str(item.path)).is_relative_to(HERE)


@pytest.hookimpl(trylast=True)  # after -k / -m deselection: only what will run goes inside
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    mode = _mode(config)
    mine = [item for item in items if _ours(item)]
    mode.nodeids = [item.nodeid for item in mine]
    for item in mine:  # the first test waits for the whole kernel run
        item.add_marker(pytest.mark.timeout(UML_TIMEOUT_S + 60))
    if mode.where == "skip":
        for item in mine:
            item.add_marker(pytest.mark.skip(reason=f"no SocketCAN: {mode.reason}"))


def _run_in_uml(mode: _Mode, rootdir: Path) -> None:
    with tempfile.TemporaryDirectory(prefix="navkf-uml-report-") as tmp:
        report = Path(tmp) / "report.json"
        env = {
            k: v
            for k, v in os.environ.items()
            if k in ("PATH", "PYTHONPATH", "LANG", "LC_ALL", "TZ", "PYTHONHASHSEED", "MAVLINK20")
        }
        env.update({"HOME": tmp, REPORT_ENV: str(report), "PYTHONDONTWRITEBYTECODE": "1"})
        argv = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q"]
        argv += ["--rootdir", str(rootdir), *mode.nodeids]  # node ids are relative to it
        run = run_in_uml(argv, cwd=rootdir, env=env, timeout_s=UML_TIMEOUT_S)
        mode.run_text = run.describe()
        if run.rc is None:
            mode.run_failed = mode.run_text
            mode.results = {}
            return
        try:
            mode.results = json.loads(report.read_text())
        except (OSError, ValueError) as exc:
            mode.run_failed = f"no report from the inner pytest ({exc})\n{mode.run_text}"
            mode.results = {}


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem: pytest.Function) -> bool | None:
    """In ``uml`` mode: the test's outcome is the one it had inside the kernel."""
    mode = _mode(pyfuncitem.config)
    if mode.where != "uml":
        return None
    if mode.results is None:
        _run_in_uml(mode, pyfuncitem.config.rootpath)
    assert mode.results is not None
    if mode.run_failed:
        pytest.fail(f"the User-Mode Linux run failed:\n{mode.run_failed}", pytrace=False)
    got = mode.results.get(pyfuncitem.nodeid)
    if got is None:
        pytest.fail(f"not reported by the run inside User-Mode Linux\n{mode.run_text}", False)
    if got["outcome"] == "skipped":
        pytest.fail(f"skipped inside User-Mode Linux (not a pass): {got['text']}", False)
    if got["outcome"] != "passed":
        pytest.fail(f"failed inside User-Mode Linux:\n{got['text']}", pytrace=False)
    return True


# -- the inner side: each test's outcome, for the outer run --------------------------------
def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    path = os.environ.get(REPORT_ENV)
    if not path or not in_uml():
        return
    results_path = Path(path)
    results: dict[str, dict[str, Any]] = (
        json.loads(results_path.read_text()) if results_path.exists() else {}
    )
    # "incomplete" until the call passed: a run cut short never reads as a pass
    entry = results.setdefault(report.nodeid, {"outcome": "incomplete", "text": ""})
    if report.failed:
        entry["outcome"] = "failed"
        entry["text"] += f"[{report.when}] {report.longreprtext}\n"
    elif report.skipped and entry["outcome"] != "failed":
        entry["outcome"] = "skipped"
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longreprtext
        entry["text"] += str(reason)
    elif report.when == "call" and report.passed and entry["outcome"] == "incomplete":
        entry["outcome"] = "passed"
        entry["text"] += f"passed in {report.duration:.1f} s"
    results_path.write_text(json.dumps(results))
