"""Mutation testing (mutmut 3) of each module in tools/mutation_targets.toml against its own tests.

Each module runs in its own scratch project ``build/mutation/<module>/``: a copy of ``src/``
without the compiled (mypyc) libraries, so that the tests import the mutated ``.py`` and no
``.so`` can shadow it, ``tests/`` and a ``pyproject.toml`` whose ``[tool.mutmut]`` names the
module and its tests. A module's run is bounded by ``--budget-s``; what it has not reached by
then is "not checked". The table: mutants, killed (a test failed, or the mutant timed out),
survived (including mutants that no selected test reaches), timeout, equivalent (listed with a
reason in the targets file), score = killed / (mutants - equivalent).

mutmut forks each mutant's test run from a process that has run the tests once. A module
whose tests hold a Zenoh session cannot be measured that way (a session does not survive a
fork: ``close()`` hangs in the child, every mutant would time out and count as killed): its
line in the targets file's ``[isolation]`` table says ``"spawn"``, a fresh Python process
per mutant (mutmut's ``process_isolation``), slower but honest.

    python tools/mutation.py [--modules src/navkf/drivers/axis.py,...] [--show] [--resume]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGETS = REPO / "tools" / "mutation_targets.toml"
SCRATCH = REPO / "build" / "mutation"

# mutmut's exit codes of a mutant's test run (mutmut.stats.status_by_exit_code), by our kinds
_KILLED = {1, 3}
_SURVIVED = {0, 5, 33}  # 5, 33: no selected test reaches the mutant: nothing would catch it
_TIMEOUT = {36, -24, 24, 152, 255}
_NOT_CHECKED = {None, 2, 34}


_ISOLATIONS = ("fork", "forkserver", "spawn")
TEST_TIMEOUT_S = 120
"""A test a mutant hangs fails after this (pytest-timeout): killed, as by mutmut's own timeout,
without waiting that one out (15 times the clean run, minutes for a suite holding Zenoh
sessions). The clean run goes first: a test slower than this on the real code stops the module.
The ``thread`` method ends the whole test process (exit 1), so a call stuck in native code (a
Zenoh close) is ended too, where the ``signal`` one waits for Python to run again."""


def load_targets(path: Path = TARGETS) -> tuple[dict[str, list[str]], dict[str, str]]:
    data = tomllib.loads(path.read_text("utf-8"))
    modules = {str(k): [str(t) for t in v] for k, v in data.get("modules", {}).items()}
    equivalent = {str(k): str(v) for k, v in data.get("equivalent", {}).items()}
    return modules, equivalent


def load_isolation(path: Path = TARGETS) -> dict[str, str]:
    """Per module, how mutmut starts each mutant's test run (default ``fork``)."""
    data = tomllib.loads(path.read_text("utf-8"))
    out = {str(k): str(v) for k, v in data.get("isolation", {}).items()}
    bad = {k: v for k, v in out.items() if v not in _ISOLATIONS}
    if bad:
        raise SystemExit(f"{path.name} [isolation]: not one of {', '.join(_ISOLATIONS)}: {bad}")
    return out


def module_name(path: str) -> str:
    """``src/navkf/drivers/axis.py`` → ``navkf.drivers.axis`` (mutmut's mutant name prefix)."""
    return path.removeprefix("src/").removesuffix(".py").replace("/", ".")


def _copy_pure_src(dest: Path, source: Path = REPO / "src") -> None:
    """``src/`` without compiled libraries or caches: every module is its ``.py``."""
    shutil.copytree(
        source,
        dest,
        ignore=shutil.ignore_patterns("*.so", "*.pyd", "__pycache__", "*.egg-info"),
    )


def prepare(module: str, tests: list[str], isolation: str = "fork") -> Path:
    """A fresh scratch project for ``module``; returns its folder."""
    where = SCRATCH / module_name(module)
    shutil.rmtree(where, ignore_errors=True)
    where.mkdir(parents=True)
    _copy_pure_src(where / "src")
    (where / "tests").symlink_to(REPO / "tests")
    shutil.copy2(REPO / "setup.py", where / "setup.py")  # tests/conftest.py reads HOT_PATH
    # a mutant's test process exits as its session ends: an unclosed Zenoh session left by a
    # failed test can hang the interpreter's exit, which mutmut would wait out as a timeout
    shutil.copy2(REPO / "tools" / "mutation_exit.py", where / "mutation_exit.py")
    config = [
        "",
        "[tool.mutmut]",
        'source_paths = ["src"]',
        f"only_mutate = [{json.dumps(module)}]",
        f"pytest_add_cli_args_test_selection = {json.dumps(tests)}",
        f'pytest_add_cli_args = ["-p", "no:cacheprovider", "--timeout={TEST_TIMEOUT_S}", '
        '"--timeout-method=thread", "-p", "mutation_exit"]',
        'also_copy = ["setup.py", "mutation_exit.py"]',
        f"process_isolation = {json.dumps(isolation)}",
        "",
    ]
    text = (REPO / "pyproject.toml").read_text("utf-8")
    (where / "pyproject.toml").write_text(text + "\n".join(config), "utf-8")
    return where


def run_module(
    module: str,
    tests: list[str],
    budget_s: float,
    children: int,
    isolation: str = "fork",
    resume: bool = False,
) -> Path:
    where = SCRATCH / module_name(module)
    if not (resume and (where / "mutants").is_dir()):
        where = prepare(module, tests, isolation)
    env = dict(os.environ)
    # tests/conftest.py finds shared/ beside the repo: the scratch copy is elsewhere
    env.setdefault("NAVKF_SHARED_DATA", str(REPO.parent / "shared" / "data"))
    env["MAVLINK20"] = "1"
    log = where / "mutmut.log"
    cmd = [sys.executable, "-m", "mutmut", "run", "--max-children", str(children)]
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            cmd, cwd=where, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            proc.wait(timeout=budget_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            print(f"{module}: stopped after the {budget_s:g} s budget", file=sys.stderr)
    return where


def results(where: Path, module: str) -> dict[str, int | None]:
    meta = where / "mutants" / (module + ".meta")
    if not meta.exists():
        tail = (where / "mutmut.log").read_text("utf-8", "replace")[-2000:]
        raise SystemExit(f"{module}: mutmut produced no results; its log ends:\n{tail}")
    text = meta.read_text("utf-8")
    try:
        codes: dict[str, int | None] = json.loads(text)["exit_code_by_key"]
    except json.JSONDecodeError:
        # a run stopped by its budget while mutmut rewrote the file: the results come first
        # and are often whole; the rest (durations, spans) is not needed
        start = text.find("{", text.find('"exit_code_by_key"') + 1)
        try:
            codes = json.JSONDecoder().raw_decode(text, start)[0] if start > 0 else {}
        except json.JSONDecodeError:
            codes = {}
        if not codes:
            raise SystemExit(f"{module}: {meta} is cut short inside its results") from None
        print(f"{module}: {meta.name} was cut short after its results; read them", file=sys.stderr)
    return codes


def tally(codes: dict[str, int | None], equivalent: dict[str, str]) -> Counter[str]:
    counts: Counter[str] = Counter()
    for name, code in codes.items():
        counts["mutants"] += 1
        if code in _SURVIVED and name in equivalent:
            counts["equivalent"] += 1
        elif code in _KILLED:
            counts["killed"] += 1
        elif code in _TIMEOUT:
            counts["timeout"] += 1
        elif code in _SURVIVED:
            counts["survived"] += 1
        elif code in _NOT_CHECKED:
            counts["not_checked"] += 1
        else:
            counts["other"] += 1  # suspicious, segfault, caught by the type check
    return counts


def score(counts: Counter[str]) -> float:
    scored = counts["mutants"] - counts["equivalent"]
    return 100.0 * (counts["killed"] + counts["timeout"]) / scored if scored else 100.0


def table(rows: list[tuple[str, Counter[str]]]) -> str:
    head = ("module", "mutants", "killed", "survived", "timeout", "equivalent", "other", "score")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for module, c in rows:
        other = c["other"] + c["not_checked"]
        cells = (module, c["mutants"], c["killed"], c["survived"], c["timeout"], c["equivalent"])
        lines.append("| " + " | ".join(map(str, cells)) + f" | {other} | {score(c):.1f} % |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modules", default="", help="comma-separated paths (default: all)")
    parser.add_argument("--budget-s", type=float, default=1800.0, help="per module, seconds")
    parser.add_argument("--children", type=int, default=2, help="mutants tested at once")
    parser.add_argument("--show", action="store_true", help="print each survivor's diff")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="go on in the module's scratch project (a run its budget cut short): keep the "
        "results it has, test the mutants it has not",
    )
    parser.add_argument("--min-score", type=float, default=0.0, help="exit 1 below this %%")
    parser.add_argument(
        "--targets", type=Path, default=TARGETS, help="the targets file (a draft of one)"
    )
    args = parser.parse_args(argv)
    modules, equivalent = load_targets(args.targets)
    isolation = load_isolation(args.targets)
    chosen = [m.strip() for m in args.modules.replace(" ", ",").split(",") if m.strip()]
    unknown = [m for m in chosen if m not in modules]
    if unknown:
        known = "\n  ".join(modules)
        raise SystemExit(f"not in {args.targets.name}: {', '.join(unknown)}; known:\n  {known}")
    rows: list[tuple[str, Counter[str]]] = []
    for module in chosen or list(modules):
        started = time.monotonic()
        where = run_module(
            module,
            modules[module],
            args.budget_s,
            args.children,
            isolation.get(module, "fork"),
            args.resume,
        )
        codes = results(where, module)
        counts = tally(codes, equivalent)
        rows.append((module, counts))
        survivors = sorted(n for n, c in codes.items() if c in _SURVIVED and n not in equivalent)
        print(f"{module}: {time.monotonic() - started:.0f} s, {len(survivors)} survivors")
        for name in survivors:
            print(f"  {name}")
            if args.show:
                shown = subprocess.run(
                    [sys.executable, "-m", "mutmut", "show", name],
                    cwd=where,
                    capture_output=True,
                    text=True,
                    check=False,
                )
                print("    " + shown.stdout.strip().replace("\n", "\n    "))
        stale = [
            n
            for n in equivalent
            if n.startswith(module_name(module) + ".") and codes.get(n, 1) not in _SURVIVED
        ]
        for name in stale:
            print(f"  listed as equivalent but killed or gone (update {args.targets.name}): {name}")
    print()
    print(table(rows))
    return 1 if any(score(c) < args.min_score for _, c in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
