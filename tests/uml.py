"""A real Linux CAN stack for the tests: Debian's User-Mode Linux kernel, booted on this root.

This machine's kernel has no AF_CAN. Debian's ``user-mode-linux`` package is a
Linux 6.1 kernel that runs as an ordinary process (``linux.uml``) and ships
the CAN modules; booted with the host's ``/`` as its root filesystem
(``hostfs``) it sees this checkout, its venv and ``/tmp``, and has a real
SocketCAN stack: :func:`run_in_uml` boots it with an init script that

1. mounts ``/proc``, ``/sys``, ``/dev/pts``, a tmpfs on ``/dev/shm`` (Zenoh's
   shared memory wants it) and one on ``/run`` (``ip netns`` writes there: the
   host's stays untouched), brings ``lo`` up;
2. loads :data:`CAN_MODULES` from the package's module directory (``modprobe
   -d``: the UML kernel's modules are not under ``/lib/modules``);
3. creates ``vcan0`` (classic CAN, MTU 16) and sets it up;
4. runs the command in ``cwd`` with ``env``, bounded by ``timeout``, output to a
   file, its exit status to another; then powers the kernel off.

The outer side bounds the whole boot in time (the kernel's host processes
are one process group, killed on timeout) and returns the command's exit
status and output: ``rc is None`` means it never reported one (no boot, a
hang), never a pass. Processes inside UML are traced system calls: expect a
slow machine (one CPU, every syscall a few µs more).

Requirements: ``linux.uml`` (package ``user-mode-linux``), ``modprobe``
(``kmod``), ``ip`` (``iproute2``), the tests' peer :data:`CAN_UTILS`
(``can-utils``); :func:`uml_problem` says which is missing.
``make can-kernel`` installs the Debian packages where ``apt-get`` exists.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "CAN_MODULES",
    "CAN_UTILS",
    "DEBIAN_PACKAGES",
    "UmlResult",
    "host_has_af_can",
    "in_uml",
    "run_in_uml",
    "uml_problem",
]

KERNEL = "linux.uml"
MODULE_ROOT = Path("/usr/lib/uml/modules")
CAN_MODULES = ("can", "can-raw", "can-dev", "vcan", "vxcan", "slcan", "can-gw")
DEBIAN_PACKAGES = ("user-mode-linux", "kmod", "can-utils")
CAN_UTILS = ("candump", "canplayer", "cangen", "slcand")
"""The can-utils programs the SocketCAN tests use as the independent peer."""
IN_UML_ENV = "NAVKF_IN_UML"
"""Set to ``1`` in the command's environment inside the kernel."""


def host_has_af_can() -> bool:
    """Whether this kernel opens a raw CAN socket (SocketCAN)."""
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None:
        return False
    try:
        with socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW):
            return True
    except OSError:
        return False


def in_uml() -> bool:
    """Whether this process runs inside :func:`run_in_uml`'s kernel."""
    return os.environ.get(IN_UML_ENV) == "1"


def _module_dir() -> Path | None:
    if not MODULE_ROOT.is_dir():
        return None
    versions = sorted(p for p in MODULE_ROOT.iterdir() if (p / "modules.dep").exists())
    return versions[-1] if versions else None


def uml_problem() -> str | None:
    """Why a User-Mode Linux CAN kernel cannot be booted here (None: it can)."""
    missing = [t for t in (KERNEL, "modprobe", "ip", *CAN_UTILS) if shutil.which(t) is None]
    if missing:
        return (
            f"no {', '.join(missing)} on PATH (Debian: apt-get install "
            f"{' '.join(DEBIAN_PACKAGES)}, or `make can-kernel`)"
        )
    mod = _module_dir()
    if mod is None:
        return f"no User-Mode Linux modules under {MODULE_ROOT}"
    absent = [m for m in CAN_MODULES if not any(mod.rglob(f"{m.replace('-', '[-_]')}.ko*"))]
    if absent:
        return f"the User-Mode Linux modules lack {', '.join(absent)}"
    return None


@dataclass(frozen=True)
class UmlResult:
    """What a boot left: the command's exit status (None: it never reported one)."""

    rc: int | None
    output: str
    """The command's stdout and stderr."""
    console: str
    """The kernel's console (boot messages, the init script's own lines)."""
    elapsed_s: float
    timed_out: bool

    def describe(self, tail: int = 60) -> str:
        """Exit status and the last lines of the output (and the console when no status)."""
        lines = self.output.splitlines()[-tail:]
        head = (
            f"UML run: exit {self.rc} in {self.elapsed_s:.1f} s"
            if self.rc is not None
            else f"UML run: no exit status after {self.elapsed_s:.1f} s"
            + (" (timed out)" if self.timed_out else "")
        )
        text = [head, *lines]
        if self.rc is None:
            text += ["--- console ---", *self.console.splitlines()[-tail:]]
        return "\n".join(text)


_INIT = """#!/bin/sh
# init of the User-Mode Linux CAN kernel (written by tests/uml.py)
PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
export PATH
step() {{ echo "uml-init: $*"; }}
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mkdir -p /dev/shm /dev/pts
mount -t tmpfs -o mode=1777 tmpfs /dev/shm
mount -t devpts -o ptmxmode=666,mode=620 devpts /dev/pts
mount -t tmpfs -o mode=755 tmpfs /run  # ip netns and friends: never the host's /run
ip link set lo up
for m in {modules}; do
  modprobe -d {modroot} "$m" || step "cannot load module $m"
done
ip link add dev vcan0 type vcan && ip link set vcan0 mtu 16 && ip link set up vcan0 \\
  || step "cannot create vcan0"
step "ready"
cd {cwd} || step "no directory {cwd}"
env -i {env} timeout -k 5 {timeout} {argv} > {out} 2>&1 < /dev/null
echo $? > {status}.part && mv {status}.part {status}
sync
poweroff -f
"""


def run_in_uml(
    argv: Sequence[str],
    *,
    cwd: Path,
    env: Mapping[str, str],
    timeout_s: float,
    mem_mb: int = 1024,
) -> UmlResult:
    """Boot the kernel, run ``argv`` inside it (see the module doc), bounded by ``timeout_s``."""
    problem = uml_problem()
    if problem is not None:
        raise RuntimeError(f"cannot boot User-Mode Linux: {problem}")
    mod = _module_dir()
    assert mod is not None
    start = time.monotonic()
    with (
        tempfile.TemporaryDirectory(prefix="navkf-uml-") as tmp,
        contextlib.ExitStack() as cleanups,
    ):
        work = Path(tmp)
        # modprobe -d ROOT looks in ROOT/lib/modules/<uname -r>
        (work / "root/lib/modules").mkdir(parents=True)
        (work / "root/lib/modules" / mod.name).symlink_to(mod)
        out, status = work / "output", work / "status"
        inner_env = {**env, IN_UML_ENV: "1"}
        # the command's own budget ends before the outer one: its status is still written
        inner_timeout = max(1, int(timeout_s) - 25)
        init = work / "init"
        init.write_text(
            _INIT.format(
                modules=" ".join(CAN_MODULES),
                modroot=shlex.quote(str(work / "root")),
                cwd=shlex.quote(str(cwd)),
                env=" ".join(shlex.quote(f"{k}={v}") for k, v in inner_env.items()),
                timeout=inner_timeout,
                argv=" ".join(shlex.quote(a) for a in argv),
                out=shlex.quote(str(out)),
                status=shlex.quote(str(status)),
            ),
            encoding="utf-8",
        )
        init.chmod(0o755)
        console = work / "console"
        # the kernel's memory is a file in TMPDIR: on tmpfs when there is one to use
        shm = Path("/dev/shm")
        mem_dir = tmp
        if shm.is_dir() and os.access(shm, os.W_OK | os.X_OK):
            mem_dir = tempfile.mkdtemp(prefix="navkf-uml-", dir=shm)
            cleanups.callback(shutil.rmtree, mem_dir, True)
        with open(console, "wb") as con:
            kernel = subprocess.Popen(
                [
                    KERNEL,
                    "root=/dev/root",
                    "rootfstype=hostfs",
                    "rootflags=/",
                    "rw",
                    f"mem={mem_mb}M",
                    f"init={init}",
                    "con=null",
                    "con0=null,fd:1",
                    "quiet",
                ],
                stdin=subprocess.DEVNULL,
                stdout=con,
                stderr=subprocess.STDOUT,
                cwd=tmp,
                env={
                    "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
                    "TMPDIR": mem_dir,
                    "HOME": tmp,
                },
                start_new_session=True,  # its helper processes: one group to kill
            )
            timed_out = False
            try:
                kernel.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                timed_out = True
            finally:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(kernel.pid, signal.SIGKILL)
                kernel.wait(timeout=10)
        rc: int | None = None
        with contextlib.suppress(OSError, ValueError):
            rc = int(status.read_text().strip())
        return UmlResult(rc, _text(out), _text(console), time.monotonic() - start, timed_out)


def _text(path: Path) -> str:
    return path.read_text("utf-8", errors="replace") if path.exists() else ""
