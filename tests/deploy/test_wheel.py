"""Install where it runs: the wheel of ``python -m build`` into a fresh venv outside the tree.

What is built is what a user installs (docs/install.md): ``python -m build`` makes the
sdist, then the wheel *from the sdist* (so a file missing from the sdist fails here),
with the mypyc-compiled hot path where a C compiler exists (setup.py). A new venv in
a temporary folder, away from the source tree, gets the wheel; ``navkf`` is run there
from its own ``bin/``, from a folder outside the tree: ``navkf demo`` and ``navkf run
--check`` (the systemd unit's ``ExecStartPre``).

Offline, the way the tests must run (network to loopback only): the wheel is installed
with ``--no-index --no-deps``, and the fresh venv borrows its *third-party* packages
from the repo's venv (one ``.pth`` line, after its own site-packages; ``.pth`` files
there are not run, so the repo's editable navkf is not reachable). What a real
``pip install navkf-*.whl`` resolves is then checked against the wheel's own metadata:
every ``Requires-Dist`` must be satisfied by what it runs with. The online install
(``pip install -c requirements.lock navkf-*.whl`` from the index) was run by hand:
docs/install.md gives the command and its time.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "NAVKF_"))}
    env.pop("VIRTUAL_ENV", None)
    env.pop("NOTIFY_SOCKET", None)
    env["PIP_NO_INDEX"] = "1"  # never the network
    return env


def _has_compiler() -> bool:
    """A C compiler as setup.py's build finds one (``CC`` of this Python's build)."""
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return shutil.which(os.environ.get("CC", cc)) is not None


def _built_wheel(out: Path) -> Path:
    """``python -m build --no-isolation`` with the repo venv's build tools: sdist, then wheel."""
    done = subprocess.run(
        [sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(REPO)],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=out,
        env=_env(),
        check=False,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    (sdist,) = out.glob("navkf-*.tar.gz")
    (wheel,) = out.glob("navkf-*.whl")
    assert sdist.stat().st_size > 0
    return wheel


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv (outside the tree) with navkf from its wheel; its ``bin/`` folder."""
    tmp = tmp_path_factory.mktemp("wheel")
    assert REPO not in tmp.parents, "the venv must be outside the source tree"
    wheel = _built_wheel(tmp)
    names = zipfile.ZipFile(wheel).namelist()
    # package data a user needs at run time (schemas, default config, Zenoh config, DBC)
    for needed in (
        "navkf/schemas/status.json",
        "navkf/config/default.toml",
        "navkf/config/zenoh-default.json5",
        "navkf/drivers/can/navkf.dbc",
        "navkf/py.typed",
    ):
        assert needed in names, needed
    compiled = [n for n in names if n.endswith(".so")]
    if _has_compiler():
        # a C compiler here: the hot path is in the wheel, compiled (setup.py's HOT_PATH)
        assert wheel.name.endswith(f"-{sysconfig.get_platform().replace('-', '_')}.whl")
        assert any(n.startswith("navkf/estimator/navigator.") for n in compiled), compiled
    target = tmp / "venv"
    venv.EnvBuilder(with_pip=True, clear=True).create(target)
    bin_dir = target / "bin"
    done = subprocess.run(
        [bin_dir / "python", "-m", "pip", "install", "--quiet", "--no-index", "--no-deps", wheel],
        capture_output=True,
        text=True,
        timeout=300,
        env=_env(),
        check=False,
    )
    assert done.returncode == 0, done.stderr
    site = subprocess.run(
        [bin_dir / "python", "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        capture_output=True,
        text=True,
        check=True,
        env=_env(),
    ).stdout.strip()
    # the third-party packages of the repo's venv, after the fresh venv's own
    (Path(site) / "zz-navkf-test-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return bin_dir


def _run(bin_dir: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(bin_dir / "navkf"), *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env=_env(),
        check=False,
    )


def test_the_installed_navkf_is_the_wheels_and_its_requirements_are_met(installed: Path) -> None:
    probe = subprocess.run(
        [
            installed / "python",
            "-c",
            "import importlib.metadata as md, navkf, navkf.estimator.navigator as nav\n"
            "from packaging.requirements import Requirement\n"
            "print(navkf.__file__); print(nav.__file__)\n"
            "for line in md.requires('navkf'):\n"
            "    r = Requirement(line)\n"
            "    if r.marker is None or r.marker.evaluate({'extra': ''}):\n"
            "        v = md.version(r.name)\n"
            "        print(r.name, v, v in r.specifier)\n",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=installed.parent,
        env=_env(),
        check=False,
    )
    assert probe.returncode == 0, probe.stderr
    lines = probe.stdout.splitlines()
    site = installed.parent / "lib"
    assert Path(lines[0]).is_relative_to(site), lines[0]  # not the source tree's navkf
    assert Path(lines[1]).is_relative_to(site), lines[1]
    if _has_compiler():
        assert lines[1].endswith(".so"), lines[1]  # the compiled hot path, from the wheel
    requirements = [line.split() for line in lines[2:]]
    assert len(requirements) >= 15  # pyproject.toml's [project] dependencies
    unmet = [r for r in requirements if r[2] != "True"]
    assert unmet == [], unmet


def test_a_fresh_venv_from_the_wheel_runs_navkf_demo(installed: Path, tmp_path: Path) -> None:
    done = _run(installed, "demo", "--duration", "40", "--settle", "10", "-o", "out", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    out = tmp_path / "out"
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) == 9 and all(p.stat().st_size > 10_000 for p in pngs), pngs
    rows = [line.split(",") for line in (out / "rms.csv").read_text().splitlines()[1:]]
    position_rms_m = {row[0]: float(row[1]) for row in rows}
    # the filter beats the raw aid (σ 2.5 m) it fuses, and integration alone far worse
    assert 0.1 < position_rms_m["closed_loop"] < position_rms_m["raw_aid"], position_rms_m
    assert position_rms_m["direct"] > 2 * position_rms_m["raw_aid"], position_rms_m


def test_a_fresh_venv_from_the_wheel_checks_a_config(installed: Path, tmp_path: Path) -> None:
    config = tmp_path / "navkf.toml"
    config.write_text('[vehicle]\nname = "car1"\n[log]\ndir = "logs"\n', encoding="utf-8")
    done = _run(installed, "run", "--config", str(config), "--check", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip().endswith("navkf run: configuration OK"), done.stderr
    assert 'name = "car1"' in done.stdout
    # and a broken one is refused with the documented exit code
    config.write_text("[vehicle]\nname = 3\n", encoding="utf-8")
    bad = _run(installed, "run", "--config", str(config), "--check", cwd=tmp_path)
    assert bad.returncode == 2 and "config error" in bad.stderr, bad.stderr
