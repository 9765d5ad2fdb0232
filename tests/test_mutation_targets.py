"""tools/mutation.py: the module → tests map is true, and the table counts what mutmut says."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tomllib
from collections import Counter
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[1]


def _tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("navkf_mutation_tool", REPO / "tools/mutation.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_every_listed_module_and_test_exists_and_is_interpreted() -> None:
    tool = _tool()
    modules, equivalent = tool.load_targets()
    assert "src/navkf/drivers/mavlink/signing.py" in modules
    for module, tests in modules.items():
        assert (REPO / module).is_file(), module
        assert tests and all(
            (REPO / t.split("::")[0]).is_file() or (REPO / t).is_dir() for t in tests
        ), module
    prefixes = tuple(tool.module_name(m) + "." for m in modules)
    for name, why in equivalent.items():
        assert name.startswith(prefixes) and len(why) > 10, name


def test_a_module_marked_spawn_gets_a_fresh_process_per_mutant(tmp_path: Path) -> None:
    tool = _tool()
    modules, _ = tool.load_targets()
    assert set(tool.load_isolation()) <= set(modules)
    targets = tmp_path / "targets.toml"
    targets.write_text('[isolation]\n"src/navkf/service/zenoh_io.py" = "spawn"\n', "utf-8")
    assert tool.load_isolation(targets) == {"src/navkf/service/zenoh_io.py": "spawn"}
    targets.write_text('[isolation]\n"src/m.py" = "thread"\n', "utf-8")
    with pytest.raises(SystemExit, match="not one of fork, forkserver, spawn"):
        tool.load_isolation(targets)
    targets.write_text('[modules]\n"src/m.py" = ["t.py"]\n', "utf-8")
    assert tool.load_isolation(targets) == {}


def test_the_scratch_project_names_its_isolation(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    tool = _tool()
    monkeypatch.setattr(tool, "SCRATCH", tmp_path)
    monkeypatch.setattr(tool, "_copy_pure_src", lambda dest, source=None: dest.mkdir())
    for isolation in ("spawn", "fork"):
        where = tool.prepare("src/navkf/drivers/axis.py", ["tests/drivers/test_axis.py"], isolation)
        config = tomllib.loads((where / "pyproject.toml").read_text("utf-8"))["tool"]["mutmut"]
        assert config["process_isolation"] == isolation
        assert config["only_mutate"] == ["src/navkf/drivers/axis.py"]
        assert config["pytest_add_cli_args_test_selection"] == ["tests/drivers/test_axis.py"]
        # a test a mutant hangs fails after 2 min, well before the suite's own 5 min bound
        assert config["pytest_add_cli_args"] == [
            "-p",
            "no:cacheprovider",
            "--timeout=120",
            "--timeout-method=thread",
            "-p",
            "mutation_exit",
        ]
        assert config["also_copy"] == ["setup.py", "mutation_exit.py"]
        assert (where / "mutation_exit.py").read_bytes() == (
            REPO / "tools" / "mutation_exit.py"
        ).read_bytes()


def test_resume_goes_on_in_the_scratch_project_a_budget_cut_short(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    tool = _tool()
    monkeypatch.setattr(tool, "SCRATCH", tmp_path)
    prepared: list[str] = []

    def prepare(module: str, tests: list[str], isolation: str = "fork") -> Path:
        prepared.append(module)
        return tmp_path / tool.module_name(module)

    class Done:
        pid = 0

        def __init__(self, *args: object, **kwargs: object) -> None:
            pass

        def wait(self, timeout: float | None = None) -> int:
            return 0

    monkeypatch.setattr(tool, "prepare", prepare)
    monkeypatch.setattr(tool.subprocess, "Popen", Done)
    module = "src/navkf/drivers/axis.py"
    where = tmp_path / tool.module_name(module)
    where.mkdir()
    tool.run_module(module, ["t.py"], 1.0, 1, resume=True)  # no mutants yet: a fresh start
    assert prepared == [module]
    (where / "mutants").mkdir()
    tool.run_module(module, ["t.py"], 1.0, 1, resume=True)  # results kept
    assert prepared == [module]
    tool.run_module(module, ["t.py"], 1.0, 1)  # without --resume: from scratch
    assert prepared == [module, module]


def test_the_tally_scores_killed_over_the_non_equivalent() -> None:
    tool = _tool()
    codes = {"a": 1, "b": 0, "c": 0, "d": 33, "e": 36, "f": None, "g": 3}
    counts = tool.tally(codes, {"c": "same value", "a": "listed but killed"})
    assert counts == Counter(
        mutants=7, killed=2, survived=2, equivalent=1, timeout=1, not_checked=1
    )
    assert tool.score(counts) == 100.0 * 3 / 6
    row = tool.table([("m.py", counts)]).splitlines()[-1]
    assert row == "| m.py | 7 | 2 | 2 | 1 | 1 | 1 | 50.0 % |"
    assert tool.module_name("src/navkf/drivers/axis.py") == "navkf.drivers.axis"


def test_the_scratch_copy_has_no_compiled_library_to_shadow_a_mutant(tmp_path: Path) -> None:
    tool = _tool()
    source = tmp_path / "src" / "pkg"
    (source / "__pycache__").mkdir(parents=True)
    for name in ("wire.py", "wire.cpython-311-x86_64-linux-gnu.so", "__pycache__/wire.pyc"):
        (source / name).write_bytes(b"")
    tool._copy_pure_src(tmp_path / "copy", tmp_path / "src")
    assert sorted(p.name for p in (tmp_path / "copy").rglob("*")) == ["pkg", "wire.py"]


# -- docs/testing.md tells what the targets file holds --------------------------------------------
_DOCS = REPO / "docs" / "testing.md"
# mutation testing's scope (docs/testing.md, issue "tests with teeth"): these packages and modules
_SCOPE_DIRS = ("drivers", "logs", "replay", "service")
_SCOPE_FILES = ("src/navkf/core/wire.py", "src/navkf/core/pipeline.py")


def _scope() -> set[str]:
    found = {
        str(p.relative_to(REPO))
        for d in _SCOPE_DIRS
        for p in (REPO / "src" / "navkf" / d).rglob("*.py")
        if p.name != "__init__.py"
    }
    return found | set(_SCOPE_FILES)


def _short(module: str) -> str:
    return module.removeprefix("src/navkf/").removesuffix(".py")


def _results_rows() -> dict[str, list[str]]:
    text = _DOCS.read_text("utf-8").split("### Results", 1)[1].split("\n\n| module |", 1)[1]
    rows = {}
    for line in text.split("\n\n", 1)[0].splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[_short(cells[0].strip("`"))] = cells[1:]
    return rows


def _expand(item: str) -> set[str]:
    """``drivers/can/{codec, driver}`` → {drivers/can/codec, drivers/can/driver}."""
    if "{" not in item:
        return {item.removesuffix(".py")}
    head, _, rest = item.partition("{")
    return {head + name.strip() for name in rest.rstrip("}").split(",")}


def test_the_results_table_has_a_true_row_for_every_module_of_the_targets_file() -> None:
    modules, _ = _tool().load_targets()
    rows = _results_rows()
    assert set(rows) == {_short(m) for m in modules}
    for module, cells in rows.items():
        mutants, killed, survived, timeout, equivalent = (int(c) for c in cells[:5])
        assert mutants == killed + survived + timeout + equivalent, module
        score = 100.0 * (killed + timeout) / (mutants - equivalent)
        assert cells[5] == f"{score:.1f} %", module
        assert score >= 90.0, f"{module}: {score:.1f} % is below the goal"
        first = float(cells[6].removesuffix(" %"))
        assert 0.0 <= first <= 100.0, module


def test_the_modules_not_measured_yet_are_named_and_counted() -> None:
    modules, _ = _tool().load_targets()
    text = _DOCS.read_text("utf-8").split("Not measured yet", 1)[1].split("\n\n", 1)[0]
    counted, _, rest = text.partition(" modules in scope")
    listed = rest.partition("), these:")[2].partition(".\n")[0]
    named: set[str] = set()
    for item in listed.replace("\n", " ").split("`")[1::2]:
        named |= _expand(item)
    scope = _scope()
    unmeasured = scope - set(modules)
    assert named == {_short(m) for m in unmeasured}
    n_unmeasured, n_scope = counted.split()[-4], counted.split()[-1]
    assert (int(n_unmeasured), int(n_scope)) == (len(unmeasured), len(scope))


def test_results_of_a_run_stopped_while_mutmut_wrote_its_file(tmp_path: Path) -> None:
    tool = _tool()
    meta = tmp_path / "mutants" / "src" / "m.py.meta"
    meta.parent.mkdir(parents=True)
    whole = '{\n  "exit_code_by_key": {"m.x__mutmut_1": 1, "m.x__mutmut_2": 0},\n  "durations'
    meta.write_text(whole + '_by_key": {"m.x__mutmut_1": 0.', "utf-8")  # cut after the results
    assert tool.results(tmp_path, "src/m.py") == {"m.x__mutmut_1": 1, "m.x__mutmut_2": 0}
    meta.write_text(whole[:45], "utf-8")  # cut inside them: no partial table passes as whole
    with pytest.raises(SystemExit, match="cut short inside its results"):
        tool.results(tmp_path, "src/m.py")
    meta.write_text('{"exit_code_by_key": {"m.x__mutmut_1": 3}}', "utf-8")
    assert tool.results(tmp_path, "src/m.py") == {"m.x__mutmut_1": 3}


@pytest.mark.parametrize(("body", "code"), [("assert True", 0), ("assert False", 1)])
def test_a_mutants_test_process_exits_with_pytests_code_though_a_thread_holds_it(
    tmp_path: Path, body: str, code: int
) -> None:
    """A non-daemon thread that never ends (as an unclosed session's can) would keep the
    interpreter from exiting; under a mutant the plugin ends the process with pytest's code."""
    (tmp_path / "test_held.py").write_text(
        "import threading\n"
        "def test_held():\n"
        "    threading.Thread(target=threading.Event().wait).start()\n"
        f"    {body}\n",
        "utf-8",
    )
    env = dict(os.environ, MUTANT_UNDER_TEST="navkf.m.x_f__mutmut_1")
    env["PYTHONPATH"] = str(REPO / "tools")
    args = ["-q", "-p", "no:cacheprovider", "-p", "mutation_exit", "test_held.py"]
    done = subprocess.run(
        [sys.executable, "-m", "pytest", *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == code, done.stdout
