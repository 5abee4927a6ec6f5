"""The vehicle side stays independent of the ground side, and its modules stay readable."""

import ast
from pathlib import Path

SITL = Path(__file__).resolve().parents[2] / "sitl"
GROUND = ("missionplan.vehicles.transfer", "missionplan.vehicles.upload", "missionplan.vehicles.flight", "missionplan.vehicles.link",
          "missionplan.operations", "missionplan.cli", "missionplan.errors")


def imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_sitl_never_imports_the_ground_side():
    bad = {p.name: sorted(m for m in imports(p) if m.startswith(GROUND))
           for p in SITL.glob("*.py")}
    assert {k: v for k, v in bad.items() if v} == {}


def test_no_sitl_module_over_600_lines_without_a_reason():
    for p in SITL.glob("*.py"):
        text = p.read_text()
        doc = ast.get_docstring(ast.parse(text)) or ""
        if text.count("\n") > 600:
            assert "Over 600 lines on purpose" in doc, f"{p.name}: {text.count(chr(10))} lines"
