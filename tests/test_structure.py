"""The structure drawn from the imports: only the tasks and the entry points import a task or a
datamodule; no import circles; the layer never reaches training code; ``from phrit import
HandModel`` is the layer's one import line and pulls in no Lightning."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "phrit"
#: Modules that may import tasks and datamodules: the tasks and the entry points.
ENTRY_POINTS = {
    "phrit.train",
    "phrit.evaluate",
    "phrit.cli",
    "phrit.image_bench",
    "phrit.image_cli",
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(tree: ast.AST):
    """``(imported module, names, enclosing function or None)`` of every import."""

    def walk(node, func):
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, ast.FunctionDef) else func
            if isinstance(child, ast.Import):
                for alias in child.names:
                    yield alias.name, [], func
            elif isinstance(child, ast.ImportFrom) and child.module:
                yield child.module, [a.name for a in child.names], func
            yield from walk(child, inner)

    yield from walk(tree, None)


def test_only_tasks_and_entry_points_import_tasks_or_datamodules():
    offences = []
    for path in sorted(SRC.rglob("*.py")):
        module = _module_name(path)
        if module.startswith("phrit.tasks") or module in ENTRY_POINTS:
            continue
        for imported, names, _ in _imports(ast.parse(path.read_text())):
            if imported.startswith("phrit.tasks"):
                offences.append(f"{module} imports {imported}")
            if imported.startswith("phrit.data") and any(n.endswith("DataModule") for n in names):
                if not module.startswith("phrit.data"):
                    offences.append(f"{module} imports a datamodule from {imported}")
    assert not offences, offences


def test_the_scanner_sees_function_level_imports():
    tree = ast.parse("def f():\n    from phrit.tasks.x import T\nimport phrit.data.scans\n")
    assert list(_imports(tree)) == [("phrit.tasks.x", ["T"], "f"), ("phrit.data.scans", [], None)]


MODULES = {_module_name(p): p for p in SRC.rglob("*.py")}
#: The layer: what ``from phrit import HandModel`` and a checkpoint load need.
LAYER = ("phrit", "phrit.model", "phrit.nets", "phrit.skeleton", "phrit.mesh", "phrit.conventions")
LAYER_PACKAGES = ("phrit.nets.", "phrit.geometry")
#: Training code: the layer reaches none of it, at any level of import.
TRAINING = ("phrit.tasks", "phrit.objectives", "phrit.losses", "phrit.train", "phrit.data")
LIGHTNING = ("lightning", "pytorch_lightning", "lightning_fabric")


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _edges(module: str, path: Path):
    """``(imported, module_level)`` of every import of ``module`` outside ``if TYPE_CHECKING``
    blocks: phrit modules by their file's name (``from phrit.nets import fused`` is
    ``phrit.nets.fused``), other packages by their top-level name."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]

    def named(name: str) -> str:
        if not name.startswith("phrit"):
            return name.split(".")[0]
        while name not in MODULES and "." in name:
            name = name.rpartition(".")[0]
        return name

    def walk(node, top):
        for child in ast.iter_child_nodes(node):
            if _is_type_checking(child):
                continue
            inner = top and not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    yield named(alias.name), top
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = package.split(".")
                    base = ".".join(
                        parts[: len(parts) - child.level + 1] + ([base] if base else [])
                    )
                for alias in child.names:
                    sub = f"{base}.{alias.name}"
                    yield named(sub if sub in MODULES else base), top
            yield from walk(child, inner)

    for imported, top in walk(ast.parse(path.read_text()), True):
        if imported != module:
            yield imported, top


def _graph(module_level_only: bool) -> dict[str, set[str]]:
    return {
        m: {i for i, top in _edges(m, p) if top or not module_level_only}
        for m, p in MODULES.items()
    }


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) per strongly connected group of phrit modules."""
    index, low, stack, on, groups = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                on.discard(w)
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(group)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for group in groups:
        start = min(group)
        path, seen = [start], {start}
        while True:  # walk inside the group until a module repeats
            nxt = min(w for w in graph[path[-1]] if w in group)
            if nxt in seen:
                cycles.append(path[path.index(nxt) :] + [nxt])
                break
            path.append(nxt)
            seen.add(nxt)
    return cycles


def test_the_cycle_finder_reports_a_cycle():
    graph = {"a": {"b"}, "b": {"c", "x"}, "c": {"a"}, "d": {"a"}, "x": set()}
    assert _cycles(graph) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circles():
    """Neither at import time (module level) nor counting the imports inside functions."""
    assert _cycles(_graph(module_level_only=True)) == []
    assert _cycles(_graph(module_level_only=False)) == []


def test_the_layer_never_imports_training_code():
    """Every import the layer's modules can reach (module and function level, transitively):
    no task, objective, loss, datamodule, training entry point, nor Lightning."""
    graph = _graph(module_level_only=False)
    layer = [m for m in MODULES if m in LAYER or m.startswith(LAYER_PACKAGES)]
    assert "phrit.model" in layer and "phrit.nets.deformnets" in layer
    assert "phrit.geometry.closest" in layer
    offences = []
    for start in layer:
        came_from, todo = {start: None}, [start]
        while todo:
            v = todo.pop()
            for w in graph.get(v, ()):
                if w in came_from:
                    continue
                came_from[w] = v
                if w.startswith(TRAINING) or w in LIGHTNING:
                    chain, x = [w], v
                    while x is not None:
                        chain.append(x)
                        x = came_from[x]
                    offences.append(" -> ".join(reversed(chain)))
                elif w in graph:
                    todo.append(w)
    assert not offences, offences


def test_the_scanner_resolves_submodules_and_skips_type_checking(tmp_path):
    path = SRC / "nets" / "fused.py"
    imported = {i for i, _ in _edges("phrit.nets.fused", path)}
    assert "torch" in imported and "phrit.nets.deformnets" not in imported  # a type only
    activations = {i for i, _ in _edges("phrit.nets.activations", SRC / "nets" / "activations.py")}
    assert "phrit.nets.fused" in activations
    relative = tmp_path / "x.py"
    relative.write_text("from .fused import supports\nfrom .. import skeleton\n")
    got = [i for i, _ in _edges("phrit.nets.x", relative)]
    assert got == ["phrit.nets.fused", "phrit.skeleton"]


def test_from_phrit_import_hand_model_needs_no_lightning():
    code = (
        "import sys\n"
        "import phrit\n"
        "assert 'torch' not in sys.modules\n"
        "from phrit import HandModel\n"
        "from phrit.model import HandModel as Layer\n"
        "assert HandModel is Layer\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'lightning', 'pytorch_lightning', 'lightning_fabric', 'hydra'}))\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(SRC.parent), "PATH": "/usr/bin:/bin"},
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]"


TESTS = SRC.parents[1] / "tests"


def test_no_test_module_imports_another():
    """Shared test code lives in tests/helpers.py (and fixtures in conftest.py), not in a test
    module that another test imports."""
    offences = []
    for path in sorted(TESTS.rglob("*.py")):
        for imported, _, _ in _imports(ast.parse(path.read_text())):
            if imported.startswith("tests") and imported != "tests.helpers":
                offences.append(f"{path.relative_to(TESTS)} imports {imported}")
    assert not offences, offences
