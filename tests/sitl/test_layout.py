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


def test_the_vehicles_parts_work_through_its_public_interface():
    """No module of sitl/ touches a private member of another object (only ``self._x`` /
    ``cls._x``), and none imports mock_vehicle but fleet (which builds vehicles)."""
    names = sorted(p.stem for p in SITL.glob("*.py"))
    assert {"endpoint", "mission_server", "commands", "telemetry", "interface"} <= set(names)
    for name in names:
        tree = ast.parse((SITL / f"{name}.py").read_text())
        if name not in ("fleet", "mock_vehicle", "__init__"):
            assert "sitl.mock_vehicle" not in imports(SITL / f"{name}.py"), name
            assert not any(isinstance(n, ast.ImportFrom) and n.level and n.module == "mock_vehicle"
                           for n in ast.walk(tree)), name
        foreign = sorted({f"{ast.unparse(n.value)}.{n.attr} (line {n.lineno})" for n in ast.walk(tree)
                          if isinstance(n, ast.Attribute) and n.attr.startswith("_")
                          and not n.attr.startswith("__")
                          and not (isinstance(n.value, ast.Name) and n.value.id in ("self", "cls"))})
        assert not foreign, f"sitl/{name}.py reaches into private members: {foreign}"


def test_mock_vehicle_provides_every_member_of_the_interface():
    import typing

    from sitl import interface
    from sitl.mock_vehicle import MockVehicle

    v = MockVehicle(sysid=7)
    for proto in (interface.Vehicle, interface.Served):
        wanted = {n for n in vars(proto) if not n.startswith("_")} | set(typing.get_type_hints(proto))
        assert wanted, proto
        missing = sorted(n for n in wanted if not hasattr(v, n))
        assert not missing, f"MockVehicle lacks {proto.__name__} members {missing}"
    for part, proto in ((v._server, interface.MissionStore), (v._telemetry, interface.Streams)):
        wanted = {n for n in vars(proto) if not n.startswith("_")} | set(typing.get_type_hints(proto))
        assert not sorted(n for n in wanted if not hasattr(part, n)), proto.__name__
