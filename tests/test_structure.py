"""The structure drawn from the imports: only the tasks and the entry points import a task or a
datamodule; no import circles; no import points up the packages' ranks; the layer never reaches
training code; ``from phrit import HandModel`` is the layer's one import line and pulls in no
Lightning."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "phrit"
#: Modules that may import tasks and datamodules: the tasks and the entry points.
ENTRY_POINTS = {
    "phrit.cli.train",
    "phrit.cli.evaluate",
    "phrit.cli.errors",
    "phrit.benchmarks.images",
    "phrit.cli.image",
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
LAYER = ("phrit", "phrit.conventions", "phrit.nets", "phrit.mano")
LAYER_PACKAGES = ("phrit.layer", "phrit.nets.", "phrit.geometry", "phrit.mano.")
#: Training code: the layer reaches none of it, at any level of import.
TRAINING = ("phrit.tasks", "phrit.training", "phrit.cli", "phrit.data", "phrit.fitting")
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


#: The packages' ranks, lowest first: a module imports only modules of its own package (its
#: entry here) or of a lower rank; packages of one rank import none of each other. A dotted
#: name is a package or a module; a module's entry is the longest that names it or a package
#: above it ("phrit" itself: the package's ``__init__`` only). Three modules rank below their
#: package, each for the edges named:
#:
#: * ``phrit.layer.skeleton``: the kinematic skeleton (keypoints -> frames) is the vocabulary
#:   of the networks, the MANO-format layer and the error helpers too, not only of the layer;
#: * ``phrit.benchmarks.metrics``: the mesh metrics are shared by the fitters, the tasks and the
#:   reports as well as the benchmarks;
#: * ``phrit.cli.errors``: the one-line error helpers serve every entry point, also the
#:   world's (``phrit.world.build``, ``audit``, ``images``) and the benchmarks' ``python -m``
#:   mains;
#:
#: and one module of a higher package is allowed to the layer: ``phrit.layer.texture`` reads
#: the WebXR hand asset (its UV layout) with ``phrit.world.template``, which therefore ranks
#: with the layer's lower neighbours (it needs only ``phrit.conventions``), not with the world
#: builder.
RANKS: tuple[tuple[str, ...], ...] = (
    ("phrit.util",),
    ("phrit.conventions",),
    ("phrit.geometry", "phrit.formats", "phrit.layer.skeleton"),
    ("phrit.nets", "phrit.mano", "phrit.benchmarks.metrics", "phrit.cli.errors"),
    ("phrit.world.template",),
    ("phrit.layer",),
    ("phrit",),
    ("phrit.imaging",),
    ("phrit.world", "phrit.reports"),
    ("phrit.data", "phrit.training", "phrit.baselines"),
    ("phrit.fitting",),
    ("phrit.tasks",),
    ("phrit.benchmarks",),
    ("phrit.cli",),
)
RANK = {name: rank for rank, names in enumerate(RANKS) for name in names}


def _ranked(module: str) -> str | None:
    """The entry of :data:`RANKS` that ranks ``module`` (None: not ranked)."""
    if module == "phrit":
        return "phrit"
    names = [n for n in RANK if n != "phrit" and (module == n or module.startswith(n + "."))]
    return max(names, key=len, default=None)


def test_every_module_has_a_rank():
    assert _ranked("phrit.layer.model") == "phrit.layer"
    assert _ranked("phrit.layer.skeleton") == "phrit.layer.skeleton"
    assert _ranked("phrit.cli.errors") == "phrit.cli.errors" and _ranked("phrit.x") is None
    assert sorted(m for m in MODULES if _ranked(m) is None) == []


def test_no_upward_arrows():
    """No module imports (at module or function level) a module of a higher rank, nor one of
    another package of its own rank (:data:`RANKS`)."""
    offences = []
    for module, imported in sorted(_graph(module_level_only=False).items()):
        mine = _ranked(module)
        for other in sorted(i for i in imported if i in MODULES):
            theirs = _ranked(other)
            if RANK[theirs] > RANK[mine] or (RANK[theirs] == RANK[mine] and theirs != mine):
                offences.append(f"{module} ({mine}) imports {other} ({theirs})")
    assert not offences, offences


def test_the_layer_never_imports_training_code():
    """Every import the layer's modules can reach (module and function level, transitively):
    no task, objective, loss, datamodule, training entry point, nor Lightning."""
    graph = _graph(module_level_only=False)
    layer = [m for m in MODULES if m in LAYER or m.startswith(LAYER_PACKAGES)]
    assert {"phrit.layer.model", "phrit.layer.skeleton", "phrit.layer.texture"} <= set(layer)
    assert "phrit.layer.registry" in layer and "phrit.nets.deformnets" in layer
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
    relative.write_text("from .fused import supports\nfrom ..layer import skeleton\n")
    got = [i for i, _ in _edges("phrit.nets.x", relative)]
    assert got == ["phrit.nets.fused", "phrit.layer.skeleton"]


def test_from_phrit_import_hand_model_needs_no_lightning():
    code = (
        "import sys\n"
        "import phrit\n"
        "assert 'torch' not in sys.modules\n"
        "from phrit import HandModel\n"
        "from phrit.layer.model import HandModel as Layer\n"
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
