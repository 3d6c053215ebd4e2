"""The structure drawn from the imports: only the tasks and the entry points import a task or a
datamodule; the two checkpoint loaders that go through their task's ``load_from_checkpoint``
are the named exceptions (a function-level import: a task owns its checkpoint format)."""

from __future__ import annotations

import ast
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
#: (module, function) allowed one function-level import of a task: the checkpoint loaders.
LOADERS = {
    ("phrit.model", "_network_from_checkpoint"),
    ("phrit.baselines.occupancy", "from_checkpoint"),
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
        for imported, names, func in _imports(ast.parse(path.read_text())):
            if imported.startswith("phrit.tasks") and (module, func) not in LOADERS:
                offences.append(f"{module} imports {imported}")
            if imported.startswith("phrit.data") and any(n.endswith("DataModule") for n in names):
                if not module.startswith("phrit.data"):
                    offences.append(f"{module} imports a datamodule from {imported}")
    assert not offences, offences


def test_the_scanner_sees_function_level_imports():
    tree = ast.parse("def f():\n    from phrit.tasks.x import T\nimport phrit.data.scans\n")
    assert list(_imports(tree)) == [("phrit.tasks.x", ["T"], "f"), ("phrit.data.scans", [], None)]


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
