"""The import graph stays the one in docs/ARCHITECTURE.md."""

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("missionplan", "sensors", "sitl")
# the planning and mission stages: each a function from one artefact to the next
STAGES = {"missionplan.planning." + m for m in ("targets", "clustering", "matching", "assignment",
                                                "deployment", "objective")} | \
    {"missionplan.vehicles." + m for m in ("mission", "transfer")}
STAGE_MAY_USE = {"missionplan." + m for m in ("types", "errors", "geo", "files")}


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Modules imported anywhere in the file (functions included), but not under TYPE_CHECKING."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for n in ast.walk(node))
    pkg = _module_name(path).rsplit(".", 1)[0] if path.name != "__init__.py" else _module_name(path)
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg
                if node.module:
                    out.add(f"{base}.{node.module}")
                else:
                    out.update(f"{base}.{a.name}" for a in node.names)
            elif node.module:
                out.add(node.module)
                out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def _graph() -> dict[str, set[str]]:
    mods = {_module_name(p): p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}
    return {m: {d for d in _imports(p) if d in mods and d != m} for m, p in mods.items()}, mods


def test_no_import_cycles():
    graph, _ = _graph()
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
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_stages_never_import_each_other():
    graph, _ = _graph()
    bad = {m: sorted(d for d in deps if d.startswith("missionplan.") and d not in STAGE_MAY_USE)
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


def test_big_modules_say_why():
    for pkg in PACKAGES:
        for p in (REPO / pkg).rglob("*.py"):
            lines = p.read_text(encoding="utf-8").splitlines()
            if len(lines) > 650:
                head = "\n".join(lines[:60]).lower()
                assert "lines" in head and ("why" in head or "reason" in head or "kept whole" in head), \
                    f"{p.relative_to(REPO)} has {len(lines)} lines and no reason at its top"


def test_the_layers_import_downwards_only():
    graph, _ = _graph()

    def deps(package: str) -> set[str]:
        return {d for m, ds in graph.items() if m == package or m.startswith(package + ".") for d in ds}

    up = ("missionplan.operations", "missionplan.replay", "missionplan.cli", "missionplan.demo")
    assert not {d for d in deps("missionplan.planning") if d.startswith(up + ("missionplan.vehicles",
                                                                              "missionplan.log"))}
    # the log's writer sits below the vehicles and the façade: the log imports neither
    assert not {d for d in deps("missionplan.log") if d.startswith(up + ("missionplan.vehicles",
                                                                         "missionplan.planning"))}
    assert not {d for d in deps("missionplan.vehicles") if d.startswith(up)}
    # the shared modules at the bottom import only each other; the run model only types and errors
    shared = {f"missionplan.{m}" for m in ("types", "errors", "files", "geo", "console", "run", "codec")}
    for m in shared:
        assert graph[m] <= shared, (m, graph[m] - shared)
    assert graph["missionplan.run"] <= {"missionplan.types", "missionplan.errors"}
    assert graph["missionplan"] == set()                 # the API is re-exported lazily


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
