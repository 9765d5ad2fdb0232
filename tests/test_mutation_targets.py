"""tools/mutation.py: the module → tests map is true, and the table counts what mutmut says."""

from __future__ import annotations

import importlib.util
import sys
from collections import Counter
from pathlib import Path
from types import ModuleType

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
    setup = (REPO / "setup.py").read_text("utf-8")
    for module, tests in modules.items():
        assert (REPO / module).is_file(), module
        assert f'"{module}"' not in setup, f"{module} is compiled (setup.py HOT_PATH)"
        assert tests and all(
            (REPO / t.split("::")[0]).is_file() or (REPO / t).is_dir() for t in tests
        ), module
    prefixes = tuple(tool.module_name(m) + "." for m in modules)
    for name, why in equivalent.items():
        assert name.startswith(prefixes) and len(why) > 10, name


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
