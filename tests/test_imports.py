"""The import graph runs one way: pure core → data and I/O → drivers → apps → cli.

Every module's imports are read with :mod:`ast` (at module level, inside
functions and under ``TYPE_CHECKING`` alike: an import inside a function that
dodges a cycle is still an edge). A module may import its own layer or a lower
one; in the application layers, one package may not import another of the
same layer (``replay`` does not reach into ``service``). Cycles are refused
everywhere, whatever the layers.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# (layer, module prefixes, whether its packages must not import each other); lowest first.
LAYERS: tuple[tuple[str, tuple[str, ...], bool], ...] = (
    (
        "core",  # pure: no I/O, clocks or threads
        (
            "navkf",  # the package itself (__version__, the public sample types)
            "navkf.errors",
            "navkf.core.samples",  # the shared data model (navkf.core): records, topic names,
            "navkf.core.topics",
            "navkf.core.pipeline",  # the estimator's one entry point
            "navkf.util.closing",
            "navkf.config",  # ranges, TOML tables → dataclasses, the pure sections
            "navkf.estimator",
            "navkf.sim",
            "navkf.identify.allan",  # the Allan-deviation fit: pure computation
        ),
        False,
    ),
    (
        "data",  # wire form, bus, logs, pacing, TOML files, Zenoh sessions
        (
            "navkf.core.wire",  # ... their wire form and the in-process bus
            "navkf.schemas",
            "navkf.core.bus",
            "navkf.logs",
            "navkf.util.pacing",
            "navkf.config.toml",  # TOML files in and out (reads files: navkf.util.inputs)
            "navkf.config.ros2",  # [ros2]: its names checked by navkf.ros2.graph
            "navkf.config.listen",  # which hosts navkf may listen on (resolves names, interfaces)
            "navkf.config.foxglove",  # [foxglove]: its listen address checked by config.listen
            "navkf.util.inputs",  # the one rule for files a user names (regular, capped)
            "navkf.config.zenoh",  # [zenoh]: endpoints, TLS, the session config and opening
            "navkf.ros2",  # ROS 2 messages (rosbags), rmw_zenoh's names, rosbag2 MCAP
            "navkf.sim.stream",
            "navkf.util.metrics",  # RMS and its table files, shared by demo and report
            "navkf.util.plotting",  # figure helpers (writes PNGs), shared by demo and report
            "navkf.util.batch",  # jobs on processes or a Dask cluster (tune, replay of many logs)
        ),
        False,
    ),
    # `navkf run`'s layered config builds each source's driver to check its options
    ("drivers", ("navkf.drivers", "navkf.config.service"), False),
    ("apps", ("navkf.service", "navkf.replay", "navkf.client"), True),
    # a report re-runs logs through replay; identify reads any log through replay's importers
    # tune, like identify, reads any log through replay's importers
    ("reports", ("navkf.report", "navkf.demo", "navkf.identify", "navkf.tune"), True),
    ("cli", ("navkf.cli", "navkf.__main__"), False),
)


def module_name(path: Path, src: Path) -> str:
    parts = list(path.relative_to(src).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str) -> tuple[int, str]:
    """(layer index, the prefix that placed it): the longest matching prefix wins."""
    best: tuple[int, str] | None = None
    for index, (_, prefixes, _) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and (
                best is None or len(prefix) > len(best[1])
            ):
                best = (index, prefix)
    if best is None:
        raise AssertionError(f"{module} is in no layer: add it to LAYERS")
    return best


def _imported(tree: ast.Module, module: str, is_package: bool, known: set[str]) -> Iterator[str]:
    """The navkf modules ``module`` imports (``from a import b`` → ``a.b`` if that is a module)."""
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                yield sub if sub in known else target


def import_graph(src: Path = SRC) -> dict[str, set[str]]:
    """``{module: navkf modules it imports}`` for every module under ``src/navkf``."""
    files = {module_name(p, src): p for p in sorted((src / "navkf").rglob("*.py"))}
    known = set(files)
    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        tree = ast.parse(path.read_text("utf-8"), str(path))
        targets = _imported(tree, module, path.name == "__init__.py", known)
        graph[module] = {t for t in targets if t in known and t != module}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as ``[a, b, ..., a]``, or None (iterative DFS, deterministic order)."""
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done
    for root in sorted(graph):
        if state.get(root):
            continue
        path = [root]
        stack = [iter(sorted(graph[root]))]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
                continue
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph[nxt])))
    return None


def _top_package(prefix: str) -> str:
    return ".".join(prefix.split(".")[:2])


def layer_violations(graph: dict[str, set[str]]) -> list[tuple[str, str, str]]:
    """``(importer, imported, why)`` for every upward or sideways edge."""
    out: list[tuple[str, str, str]] = []
    for module in sorted(graph):
        low, low_prefix = layer_of(module)
        for target in sorted(graph[module]):
            high, high_prefix = layer_of(target)
            name = LAYERS[high][0]
            if high > low:
                out.append((module, target, f"upward: {LAYERS[low][0]} imports {name}"))
            elif (
                high == low
                and LAYERS[low][2]
                and _top_package(low_prefix) != _top_package(high_prefix)
            ):
                out.append((module, target, f"sideways within {name}"))
    return out


def test_every_module_is_in_a_layer() -> None:
    for module in import_graph():
        layer_of(module)


def test_the_import_graph_has_no_cycle() -> None:
    cycle = find_cycle(import_graph())
    assert cycle is None, " → ".join(cycle or [])


def test_no_module_imports_upward_or_sideways() -> None:
    bad = layer_violations(import_graph())
    assert not bad, "\n".join(f"{a} → {b} ({why})" for a, b, why in bad)


def test_the_estimator_imports_nothing_with_io() -> None:
    """``navkf.estimator`` stays pure: only itself, samples, errors and config.ranges."""
    allowed = (
        "navkf.estimator",
        "navkf.core.samples",
        "navkf.errors",
        "navkf.config.ranges",
        "navkf",
    )
    graph = import_graph()
    for module in (m for m in graph if m.startswith("navkf.estimator")):
        for target in graph[module]:
            assert target in allowed or target.startswith("navkf.estimator."), (module, target)


# -- the checker itself, on small synthetic trees ------------------------------------------------
def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = tmp_path / "navkf" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    return tmp_path


def test_checker_sees_a_cycle_through_a_function_level_import(tmp_path: Path) -> None:
    src = _tree(
        tmp_path,
        {
            "__init__.py": "",
            "logs/__init__.py": "",
            "logs/reader.py": "from navkf.core.bus import Bus\n",
            "core/__init__.py": "",
            "core/bus.py": "def f():\n    from navkf.logs import reader\n",
        },
    )
    graph = import_graph(src)
    assert graph["navkf.core.bus"] == {"navkf.logs.reader"}
    assert find_cycle(graph) == ["navkf.core.bus", "navkf.logs.reader", "navkf.core.bus"]


def test_checker_flags_upward_and_sideways_but_not_downward(tmp_path: Path) -> None:
    src = _tree(
        tmp_path,
        {
            "__init__.py": "",
            "drivers/__init__.py": "from navkf.replay import pacing\n",  # upward
            "replay/__init__.py": "",
            "replay/pacing.py": "from . import settings\nfrom navkf.logs import x\n",
            "replay/settings.py": "from navkf.service.config import y\n",  # sideways
            "service/__init__.py": "",
            "service/config.py": "",
            "logs/__init__.py": "",
        },
    )
    graph = import_graph(src)
    assert graph["navkf.replay.pacing"] == {"navkf.replay.settings", "navkf.logs"}
    found = {(a, b): why for a, b, why in layer_violations(graph)}
    assert found == {
        ("navkf.drivers", "navkf.replay.pacing"): "upward: drivers imports apps",
        ("navkf.replay.settings", "navkf.service.config"): "sideways within apps",
    }
    assert find_cycle(graph) is None


@pytest.mark.parametrize(
    ("module", "layer"),
    [
        ("navkf", "core"),
        ("navkf.sim.scenario", "core"),
        ("navkf.sim.stream", "data"),
        ("navkf.core.samples", "core"),
        ("navkf.core.wire", "data"),
        ("navkf.util.closing", "core"),
        ("navkf.util.batch", "data"),
        ("navkf.logs.source", "data"),
        ("navkf.drivers.mcap_source", "drivers"),
        ("navkf.client", "apps"),
        ("navkf.report.load", "reports"),
        ("navkf.cli.echo", "cli"),
    ],
)
def test_longest_prefix_places_a_module(module: str, layer: str) -> None:
    assert LAYERS[layer_of(module)[0]][0] == layer
