"""Files kept safe: every output path of a command is checked against the run's inputs and
against files missionplan did not write, before any work."""

from __future__ import annotations

import pytest

from missionplan.cli import main
from missionplan.demo import bundled_targets_path
from missionplan.errors import InputError
from missionplan.files import check_replaceable, sniff
from sitl.mock_vehicle import MockVehicle

DEMO = str(bundled_targets_path())
FLEET = """[[vehicle]]
name = "uav1"
sysid = 1
altitude_m = 30
[vehicle.camera]
image_width_px = 4000
image_height_px = 3000
focal_length_mm = 4.5
sensor_width_mm = 6.17
sensor_height_mm = 4.55
pitch_deg = -40
"""


def _one_error(capsys, *words) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("missionplan: error: "), err
    for w in words:
        assert w in err, err
    return err


def _tree(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def test_sniff_knows_what_missionplan_writes(tmp_path):
    cases = {"a.waypoints": b"QGC WPL 110\n0\t1\t0\t16\n", "b.png": b"\x89PNG\r\n\x1a\n....",
             "c.csv": b"id,lat,lon\nt1,1,2\n", "d.plan": b'{\n    "fileType": "Plan",\n',
             "plan.json": b'{\n  "format": "missionplan.plan",\n', "e.geojson": b'{"type": "FeatureCollection"}',
             "geo.csv": b"lat,lon\n1,2\n", "fleet.toml": b"[[vehicle]]\n", "notes.txt": b"QGC\n"}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
    got = {name: sniff(tmp_path / name) for name in cases}
    assert got == {"a.waypoints": "wpl", "b.png": "png", "c.csv": "targets-csv", "d.plan": "qgc-plan",
                   "plan.json": "plan-json", "e.geojson": "geojson", "geo.csv": None,
                   "fleet.toml": None, "notes.txt": None}
    check_replaceable(tmp_path / "a.waypoints", "--out", ("wpl",))
    check_replaceable(tmp_path / "missing.waypoints", "--out", ("wpl",))
    check_replaceable(tmp_path / "geo.csv", "--out", ("wpl",), force=True)
    with pytest.raises(InputError, match="an input of this run"):
        check_replaceable(tmp_path / "geo.csv", "--out", ("wpl",), inputs=[tmp_path / "geo.csv"], force=True)


def test_download_never_replaces_a_targets_csv_without_force(tmp_path, capsys):
    geo = tmp_path / "geo.csv"
    assert main(["demo-targets", "--out", str(geo)]) == 0
    before = geo.read_bytes()
    capsys.readouterr()
    # refused before connecting (port 9 would never answer)
    code = main(["download", "--connect", "udpout:127.0.0.1:9", "--out", str(geo)])
    assert code == 2 and geo.read_bytes() == before
    _one_error(capsys, f"--out {geo}: exists and is not a QGC WPL mission", "--force")
    with MockVehicle(1, autopilot="px4") as v:
        wp = tmp_path / "uav1.waypoints"
        assert main(["download", "--connect", v.connection_string, "--out", str(wp)]) == 0
        assert main(["download", "--connect", v.connection_string, "--out", str(wp)]) == 0   # ours: replaced
        assert main(["download", "--connect", v.connection_string, "--out", str(geo), "--force"]) == 0
    assert geo.read_bytes().startswith(b"QGC WPL 110")


def test_plan_never_writes_over_its_inputs_in_out(tmp_path, capsys):
    out = tmp_path / "plans"
    out.mkdir()
    targets = out / "plan.json"                       # the targets CSV under an output's name
    targets.write_bytes(bundled_targets_path().read_bytes())
    fleet = out / "uav1.waypoints"                    # the fleet file under an output's name
    fleet.write_text(FLEET)
    before = _tree(out)
    code = main(["plan", "--targets", str(targets), "--out", str(out), "--no-log", "--no-picture"])
    assert code == 2 and _tree(out) == before
    _one_error(capsys, f"--out {targets}: is {targets}, an input of this run")
    code = main(["plan", "--targets", DEMO, "--fleet", str(fleet), "--out", str(out), "--no-log",
                 "--no-picture", "--force"])
    assert code == 2 and _tree(out) == before         # not even with --force
    _one_error(capsys, f"--out {fleet}: is {fleet}, an input of this run")


@pytest.mark.slow
def test_plan_replaces_its_own_outputs_but_not_a_foreign_file_there(tmp_path, capsys):
    out = tmp_path / "plans"
    argv = ["plan", "--targets", DEMO, "--out", str(out), "--no-log", "--no-picture"]
    assert main(argv) == 0 and main(argv) == 0        # its own files: replaced
    notes = out / "uav2.plan"
    notes.write_text("my notes\n")
    capsys.readouterr()
    before = _tree(out)
    assert main(argv) == 2 and _tree(out) == before
    _one_error(capsys, f"--out {notes}: exists and is not a QGC .plan mission")
    assert main(argv + ["--force"]) == 0
    assert sniff(notes) == "qgc-plan"


def test_demo_targets_replaces_a_demo_csv_but_not_other_files(tmp_path, capsys):
    geo = tmp_path / "geo.csv"
    assert main(["demo-targets", "--out", str(geo)]) == 0
    assert main(["demo-targets", "--out", str(geo), "--seed", "2"]) == 0
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(FLEET)
    capsys.readouterr()
    assert main(["demo-targets", "--out", str(fleet)]) == 2 and fleet.read_text() == FLEET
    _one_error(capsys, f"--out {fleet}: exists and is not a targets CSV missionplan wrote")
