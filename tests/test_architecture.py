"""The import graph stays the one in docs/ARCHITECTURE.md.

Read from the source (no module is imported): every module of ``missionplan/``, ``sensors/`` and
``sitl/`` with every import it makes, in functions and under ``TYPE_CHECKING`` included (a
type-only import is still an arrow of the picture).
"""

import ast
import functools
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("missionplan", "sensors", "sitl")
#: Outside tests, no module of these imports another module's private names.
NO_PRIVATE_IMPORTS = PACKAGES + ("bench",)
MAX_LINES = 850
# the planning and mission stages: each a function from one artefact to the next
STAGES = {"missionplan.planning." + m for m in ("targets", "clustering", "matching", "assignment",
                                                "deployment", "objective")} | \
    {"missionplan.vehicles." + m for m in ("mission", "transfer")}
STAGE_MAY_USE = {"missionplan." + m for m in ("types", "errors", "geo", "files",
                                               "vehicles.mavlink_names")}
# the matcher is one stage in five modules (its API, the transport half, the heading search, its
# settings, the executor of its pairs): they import each other, and no other stage
MATCHER = {"missionplan.planning." + m for m in ("matching", "transport", "rotation",
                                                 "matcher_settings", "executor")}
STAGES |= MATCHER
# the detections objective is one stage in two modules (the objective and its search over candidate
# poses), whose candidate tasks run on the matcher's executor
DETECTIONS = {"missionplan.planning." + m for m in ("objective", "detsearch")}
DETECTIONS_MAY_USE = DETECTIONS | {"missionplan.planning.executor"}
STAGES |= DETECTIONS

# The folders are the layers (docs/ARCHITECTURE.md): what a package never imports.
LAYERS = {
    "missionplan.planning": ("missionplan.vehicles", "missionplan.log", "missionplan.operations"),
    "missionplan.vehicles": ("missionplan.planning", "missionplan.operations"),
    "missionplan.log": ("missionplan.operations", "missionplan.planning", "missionplan.vehicles"),
}
#: Arrows against the layers that stay, and why (none now: the mission exports a plan folder holds
#: are written by the façade, operations.write_plan, through pipeline.write_outputs' ``exports``).
LAYER_EXCEPTIONS: dict[tuple[str, str], str] = {}
#: Layer rules the tree still breaks while other work is under way (none now).
LAYERS_PENDING: dict[str, str] = {}


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _package(path: Path) -> str:
    """The package a relative import of this file starts from (level 1)."""
    name = _module_name(path)
    return name if path.name == "__init__.py" else name.rsplit(".", 1)[0]


def _from_module(path: Path, node: ast.ImportFrom) -> str:
    """The module a ``from ... import`` names, relative levels resolved."""
    if not node.level:
        return node.module or ""
    parts = _package(path).split(".")
    base = ".".join(parts[:len(parts) - (node.level - 1)])
    return f"{base}.{node.module}" if node.module else base


@functools.cache                       # one parse of each file per test run (none is changed)
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"))


def _imports(path: Path, *, type_checking: bool = True) -> set[str]:
    """Modules imported anywhere in the file (functions included; under ``TYPE_CHECKING`` too
    unless ``type_checking`` is False). ``from X import Y`` counts as X and X.Y."""
    tree = _tree(path)
    skip = set()
    if not type_checking:
        for node in ast.walk(tree):
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                skip.update(id(n) for n in ast.walk(node))
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom):
            mod = _from_module(path, node)
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def _modules(packages=PACKAGES) -> dict[str, Path]:
    return {_module_name(p): p for pkg in packages for p in sorted((REPO / pkg).rglob("*.py"))}


def _graph(*, type_checking: bool = True):
    mods = _modules()
    graph = {m: {d for d in _imports(p, type_checking=type_checking) if d in mods and d != m}
             for m, p in mods.items()}
    return graph, mods


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    state: dict[str, int] = {}
    cycles = []

    def visit(m, path):
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(path[path.index(d):] + [d] if d in path else [m, d])
            elif d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    return cycles


def test_relative_imports_resolve_to_the_module_they_name():
    """The reader of the graph itself: ``from ..errors`` in a sub-package is missionplan.errors."""
    graph, _ = _graph()
    assert "missionplan.errors" in graph["missionplan.vehicles.upload"]
    assert "missionplan.vehicles.driver" in graph["missionplan.vehicles.upload"]
    assert "missionplan.types" in graph["missionplan.planning.matching"]


def test_no_import_cycles_even_counting_type_checking_imports():
    graph, _ = _graph(type_checking=True)
    cycles = _cycles(graph)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_cycle_finder_finds_a_type_only_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}
    assert _cycles(graph) == [["a", "b", "c", "a"]]


def test_stages_never_import_each_other():
    graph, _ = _graph()
    bad = {m: sorted(d for d in deps if d.startswith("missionplan.") and d not in STAGE_MAY_USE
                     and not (m in MATCHER and d in MATCHER)
                     and not (m in DETECTIONS and d in DETECTIONS_MAY_USE))
           for m, deps in graph.items() if m in STAGES}
    assert not {m: d for m, d in bad.items() if d}, bad


def test_only_link_imports_mavutil_and_nothing_imports_cli():
    _, mods = _graph()
    for m, p in mods.items():
        imps = _imports(p)
        if m.startswith("missionplan.") and m != "missionplan.vehicles.link":
            assert not any(i == "pymavlink.mavutil" or i.startswith("pymavlink.mavutil") for i in imps), m
        assert "missionplan.cli" not in imps, f"{m} imports missionplan.cli"


def test_the_picture_names_every_module():
    text = (REPO / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    boxes = set(re.findall(r"\[([a-z0-9_]+)\]", text))
    _, mods = _graph()
    missing = sorted(m for m in mods if "." in m and m.rsplit(".", 1)[1] not in boxes)
    assert not missing, f"docs/ARCHITECTURE.md does not show {missing}"


# --------------------------------------------------------------------------- private names


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_uses(path: Path) -> list[str]:
    """Where a file imports a private name of another module (``from X import _y``,
    ``import X._y``) or reads one off a name it imported (``X._y``, ``X.sub._y``)."""
    tree = _tree(path)
    found, bound = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = _from_module(path, node)
            for a in node.names:
                if _private(a.name) or any(_private(p) for p in mod.split(".")):
                    found.append(f"line {node.lineno}: from {mod} import {a.name}")
                bound.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if any(_private(p) for p in a.name.split(".")):
                    found.append(f"line {node.lineno}: import {a.name}")
                bound.add(a.asname or a.name.split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            root = node.value
            while isinstance(root, ast.Attribute):
                root = root.value
            if isinstance(root, ast.Name) and root.id in bound:
                found.append(f"line {node.lineno}: {ast.unparse(node)}")
    return found


def test_no_module_outside_tests_uses_a_private_name_of_another():
    bad = {str(p.relative_to(REPO)): uses for p in _modules(NO_PRIVATE_IMPORTS).values()
           if (uses := private_uses(p))}
    assert not bad, bad


def test_the_private_name_check_sees_each_form(tmp_path, monkeypatch):
    monkeypatch.setitem(globals(), "REPO", tmp_path)
    (tmp_path / "pkg").mkdir()
    f = tmp_path / "pkg" / "mod.py"
    f.write_text("from .other import _hidden, shown\nimport os\nimport pkg.sub as s\n"
                 "x = os._exit\ny = s._z\nz = shown._w\nclass A:\n    def f(self):\n"
                 "        return self._own\n")
    uses = private_uses(f)
    assert uses == ["line 1: from pkg.other import _hidden", "line 4: os._exit", "line 5: s._z",
                    "line 6: shown._w"], uses


# --------------------------------------------------------------------------- size


def _lines(path: Path) -> int:
    return len(path.read_text(encoding="utf-8").splitlines())


def test_no_module_over_850_lines():
    big = {str(p.relative_to(REPO)): n for p in _modules().values()
           if (n := _lines(p)) > MAX_LINES}
    assert not big, f"modules over {MAX_LINES} lines: {big}"


# --------------------------------------------------------------------------- layers


def _layer_violations(layer: str) -> list[str]:
    graph, _ = _graph()
    forbidden = LAYERS[layer]
    return sorted(f"{m} -> {d}" for m, deps in graph.items() if m.startswith(layer + ".")
                  for d in deps if d.startswith(forbidden) and (m, d) not in LAYER_EXCEPTIONS)


@pytest.mark.parametrize("layer", [
    pytest.param(layer, marks=pytest.mark.xfail(strict=False, reason=LAYERS_PENDING[layer]))
    if layer in LAYERS_PENDING else layer for layer in LAYERS])
def test_the_folders_are_the_layers(layer):
    bad = _layer_violations(layer)
    assert not bad, f"{layer} imports what its layer never does: {bad}"


def test_every_layer_exception_is_still_an_import():
    graph, _ = _graph()
    stale = [pair for pair in LAYER_EXCEPTIONS if pair[1] not in graph.get(pair[0], ())]
    assert not stale, f"layer exceptions no longer needed: {stale}"


def test_the_shared_modules_import_only_each_other():
    """The bottom of missionplan/: the run model only the types and errors, and missionplan
    itself nothing (its API is re-exported lazily)."""
    graph, _ = _graph()
    shared = {f"missionplan.{m}" for m in ("types", "errors", "files", "geo", "console", "run", "codec")}
    for m in sorted(shared):
        assert graph[m] <= shared, (m, graph[m] - shared)
    assert graph["missionplan.run"] <= {"missionplan.types", "missionplan.errors"}
    assert graph["missionplan"] == set()


def test_the_facade_imports_the_simulator_only_where_it_starts_a_simulated_fleet():
    tree = ast.parse((REPO / "missionplan" / "operations.py").read_text(encoding="utf-8"))
    where = set()

    def visit(node, scope):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
            if any(n.split(".")[0] == "sitl" for n in names):
                where.add(".".join(scope) or "<module>")
        inner = scope + [node.name] if isinstance(node, (ast.ClassDef, ast.FunctionDef)) else scope
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(tree, [])
    assert where == {"SimulatedFleet.start"}, where
