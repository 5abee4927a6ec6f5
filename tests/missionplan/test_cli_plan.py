"""`missionplan plan` end to end, in a real subprocess where exit codes and stderr matter."""

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from missionplan.cli import main
from missionplan.demo import bundled_targets_path, demo_targets_wgs84
from missionplan.planning.targets import read_targets

REPO = Path(__file__).resolve().parents[2]


def run_cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "missionplan.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, env=env, timeout=300)


def test_bundled_demo_equals_generator():
    t = read_targets(str(bundled_targets_path()))
    lat, lon = demo_targets_wgs84(0)
    assert len(t) == 1000
    assert np.array_equal(t.lat_deg, lat) and np.array_equal(t.lon_deg, lon)


@pytest.fixture(scope="module")
def demo_plan(demo_plan_dir):
    """The shared demo plan (``missionplan plan --targets <bundled> --out DIR --no-log``): its
    folder and plan.json."""
    return demo_plan_dir, json.loads((demo_plan_dir / "plan.json").read_text())


def test_plan_outputs(demo_plan):
    out, plan = demo_plan
    names = sorted(p.name for p in out.iterdir())
    assert {"plan.json", "plan.geojson", "plan.png"} <= set(names)
    for v in ("uav1", "uav2", "uav3", "uav4"):
        assert f"{v}.waypoints" in names and f"{v}.plan" in names
    assert (out / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plan["clusters"]["k"] == 5
    assert len(plan["vehicles"]) == 4 and plan["idle"] == []
    clusters = [v["cluster"] for v in plan["vehicles"]]
    # the default objective (detections) may send two drones to one cluster; every cluster is
    # either covered or reported uncovered
    assert set(clusters) | set(plan["clusters"]["uncovered"]) == set(range(5))
    assert not set(clusters) & set(plan["clusters"]["uncovered"])
    for v in plan["vehicles"]:
        for key in ("name", "sysid", "cluster", "lat_deg", "lon_deg", "alt_m", "yaw_deg",
                    "gimbal_pitch_deg", "cost"):
            assert key in v
        assert 0 <= v["yaw_deg"] < 360
        assert abs(v["lat_deg"] - 33.659) < 0.01 and abs(v["lon_deg"] + 117.8495) < 0.01
        ring = v["footprint_lonlat_deg"]
        assert ring[0] == ring[-1] and len(ring) >= 4
    assert sorted(v["alt_m"] for v in plan["vehicles"]) == [15, 30, 45, 60]
    cov = plan["coverage"]
    assert 0 < cov["fraction_inside"] <= 1 and 0 < cov["expected_detections"] <= 1000
    gj = json.loads((out / "plan.geojson").read_text())
    kinds = [f["properties"]["kind"] for f in gj["features"]]
    assert kinds.count("footprint") == 4 and kinds.count("vehicle") == 4 and kinds.count("targets") == 5


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def test_plan_outputs_get_the_usual_mode(demo_plan):
    out, _ = demo_plan
    expected = 0o666 & ~_umask()
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in out.iterdir()}
    assert modes and all(m == expected for m in modes.values()), modes


def test_demo_targets_file_gets_the_usual_mode(tmp_path):
    assert main(["demo-targets", "--out", str(tmp_path / "geo.csv")]) == 0
    assert stat.S_IMODE((tmp_path / "geo.csv").stat().st_mode) == 0o666 & ~_umask()


def test_plan_vehicle_sits_on_its_footprint(demo_plan):
    """The footprint polygon of an oblique camera lies ahead of the vehicle along its yaw."""
    from missionplan import geo
    from missionplan.types import GeoOrigin

    _, plan = demo_plan
    for v in plan["vehicles"]:
        o = GeoOrigin(v["lat_deg"], v["lon_deg"])
        ring = np.array(v["footprint_lonlat_deg"][:-1])
        xy = geo.to_enu_xy(o, ring[:, 1], ring[:, 0])
        centre = xy.mean(axis=0)
        bearing = np.degrees(np.arctan2(centre[0], centre[1])) % 360  # compass bearing of the centre
        diff = (bearing - v["yaw_deg"] + 180) % 360 - 180
        assert abs(diff) < 1.0, (v["name"], bearing, v["yaw_deg"])


def test_same_seed_same_plan(demo_plan, tmp_path):
    out, plan = demo_plan
    out2 = tmp_path / "again"
    # the shared plan's arguments (the bundled targets, the default seed), planned again elsewhere
    assert main(["plan", "--targets", str(bundled_targets_path()), "--out", str(out2), "--no-log",
                 "--no-picture"]) == 0
    again = json.loads((out2 / "plan.json").read_text())
    for key in ("vehicles", "clusters", "coverage", "total_cost", "cost_matrix"):
        assert again[key] == plan[key]
    assert (out2 / "uav1.waypoints").read_text() == (out / "uav1.waypoints").read_text()


def _camera_fleet_toml(names) -> str:
    """One camera drone per name (sysids 10, 11, ..., altitudes 20, 30, ... m)."""
    return "\n".join(f"""[[vehicle]]
name = "{n}"
sysid = {10 + i}
altitude_m = {20 + 10 * i}
[vehicle.camera]
image_width_px = 4000
image_height_px = 3000
focal_length_mm = 4.5
sensor_width_mm = 6.17
sensor_height_mm = 4.55
pitch_deg = -50
""" for i, n in enumerate(names))


def test_more_vehicles_than_clusters_reports_idle(tmp_path):
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(_camera_fleet_toml([f"d{i}" for i in range(4)]))
    geo_csv = tmp_path / "geo.csv"
    rng = np.random.default_rng(0)
    pts = np.vstack([rng.normal([0, 0], 20, (60, 2)), rng.normal([300, 0], 20, (60, 2))])
    from missionplan import geo as g
    from missionplan.planning.targets import write_targets_csv
    from missionplan.types import GeoOrigin

    lat, lon = g.from_enu_ground(GeoOrigin(47.0, 8.0), pts)
    write_targets_csv(geo_csv, lat, lon)
    out = tmp_path / "p"
    # the paper's objective: one drone per cluster, the others reported idle
    assert main(["plan", "--targets", str(geo_csv), "--fleet", str(fleet), "--out", str(out), "--no-log",
                 "--clusters", "2", "--no-picture", "--objective", "emd"]) == 0
    plan = json.loads((out / "plan.json").read_text())
    assert len(plan["vehicles"]) == 2 and len(plan["idle"]) == 2
    assert {v["sysid"] for v in plan["vehicles"]} | {int(n[1:]) + 10 for n in plan["idle"]} == {10, 11, 12, 13}
    # detections: the spare drones help too
    assert main(["plan", "--targets", str(geo_csv), "--fleet", str(fleet), "--out", str(out), "--no-log",
                 "--clusters", "2", "--no-picture"]) == 0
    plan = json.loads((out / "plan.json").read_text())
    assert len(plan["vehicles"]) == 4 and plan["idle"] == []


@pytest.mark.parametrize("content, expect", [
    ("", "geo.csv: file is empty"),
    ("lat,lon\n33.1,-117.2\n33.2,abc\n", "geo.csv, row 3, column 'lon': 'abc' is not a number"),
    ("lat,lon\n33.1,-117.2\n", "1 target for 4 vehicles"),
    ("lat,lon\n95,1\n", "row 2, column 'lat'"),
])
def test_bad_targets_exit_2_no_output(tmp_path, content, expect):
    p = tmp_path / "geo.csv"
    p.write_text(content)
    r = run_cli("plan", "--targets", p, "--out", tmp_path / "out", "--no-log", cwd=tmp_path)
    assert r.returncode in (2, 3), r.stderr
    assert r.stderr.startswith("missionplan: error: ") and expect in r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()
    assert not list(tmp_path.glob(".out.*")) and not list(tmp_path.glob(".missionplan-*"))


def test_bad_fleet_exit_2(tmp_path):
    f = tmp_path / "fleet.toml"
    f.write_text("[[vehicle]]\nname='a'\naltitude_m=30\nwings=2\n[vehicle.camera]\n")
    r = run_cli("plan", "--targets", bundled_targets_path(), "--fleet", f, "--out", tmp_path / "out", "--no-log", cwd=tmp_path)
    assert r.returncode == 2
    assert "key 'vehicle[1].wings': unknown key" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def test_usage_error_exit_2(tmp_path):
    r = run_cli("plan", "--clusters", "many", cwd=tmp_path)
    assert r.returncode == 2 and "argument --clusters: expected a whole number, got 'many'" in r.stderr
    r = run_cli("plan", "--seed", "-1", cwd=tmp_path)
    assert r.returncode == 2 and "argument --seed: must be a whole number in 0..4294967295" in r.stderr
    r = run_cli("download", "--connect", "udpout:127.0.0.1:9", "--sysid", "300", cwd=tmp_path)
    assert r.returncode == 2 and "argument --sysid: must be in 1..254" in r.stderr


@pytest.mark.parametrize("args, line", [
    (("plan", "--clusters", "many"), "argument --clusters: expected a whole number, got 'many' "
                                     "(see missionplan plan --help)"),
    (("upload",), "the following arguments are required: PLAN_JSON, --connect (see missionplan upload --help)"),
    (("plan", "--bogus", "x"), "unrecognized arguments: --bogus x (see missionplan plan --help)"),
    (("bogus",), "argument COMMAND: invalid choice: 'bogus'"),
    (("fly", "p.json"), "one of the arguments --sim --sitl --connect is required (see missionplan fly --help)"),
])
def test_argument_errors_are_the_one_documented_line(tmp_path, args, line):
    r = run_cli(*args, cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == "" and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith(f"missionplan: error: {line}") and "usage:" not in r.stderr


@pytest.mark.parametrize("conn", ["foo:127.0.0.1:14550", "udpout:127.0.0.1:99999", "udpout:127.0.0.1", ""])
def test_bad_connection_string_is_a_usage_error(tmp_path, conn):
    r = run_cli("clear", "--connect", conn, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("missionplan: error: --connect: bad connection string") and "Traceback" not in r.stderr


def test_plan_without_targets_is_refused_in_one_line_pointing_at_the_demo(tmp_path):
    r = run_cli("plan", "--out", tmp_path / "p", "--no-log", cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == "" and r.stderr.count("\n") == 1, r.stdout + r.stderr
    assert r.stderr.startswith("missionplan: error: plan: give --targets CSV")
    assert "missionplan demo-targets" in r.stderr and "missionplan demo" in r.stderr
    assert not (tmp_path / "p").exists() and not (tmp_path / "logs").exists()


def test_out_that_is_a_file_or_missing_folder(tmp_path):
    (tmp_path / "afile").write_text("x")
    r = run_cli("plan", "--targets", bundled_targets_path(), "--out", tmp_path / "afile", "--no-log", cwd=tmp_path)
    assert r.returncode == 2 and "--out" in r.stderr and "is not a folder" in r.stderr
    r = run_cli("demo-targets", "--out", tmp_path, cwd=tmp_path)
    assert r.returncode == 2 and "is a directory" in r.stderr
    r = run_cli("demo-targets", "--out", tmp_path / "no" / "such" / "geo.csv", cwd=tmp_path)
    assert r.returncode == 2 and "does not exist" in r.stderr


@pytest.mark.slow
def test_duplicate_targets_are_infeasible_in_one_line(tmp_path):
    p = tmp_path / "same.csv"
    p.write_text("lat,lon\n" + "33.1,-117.2\n" * 50)
    for extra in ([], ["--clusters", "4"]):
        r = run_cli("plan", "--targets", p, "--out", tmp_path / "o", "--no-log", *extra, cwd=tmp_path)
        assert r.returncode == 3, r.stderr
        assert r.stderr.count("\n") == 1 and str(p) in r.stderr and "collapse" in r.stderr


def test_summaries_count_in_the_singular():
    from missionplan.errors import InfeasibleError
    from missionplan.planning.fleet import DEFAULT_CAMERA, default_fleet, parse_fleet
    from missionplan.planning.pipeline import plan, summary_lines
    from missionplan.planning.targets import parse_targets

    one = parse_fleet({"vehicle": [{"name": "uav1", "sysid": 1, "altitude_m": 30, "camera": dict(DEFAULT_CAMERA)}]})
    three = parse_targets("lat,lon\n33.66,-117.85\n33.66,-117.8501\n33.70,-117.80\n", "three.csv")
    lines = summary_lines(plan(three, one, seed=0, workers=1, clusters=2))
    assert lines[0].startswith("planned 1 vehicle(s) over 3 targets in K = 2 clusters,"), lines
    assert "  cluster 1 (1 target): no drone" in lines
    single = parse_targets("lat,lon\n33.66,-117.85\n", "one.csv")
    assert summary_lines(plan(single, one, seed=0, workers=1))[0].startswith(
        "planned 1 vehicle(s) over 1 target in K = 1 cluster,")
    with pytest.raises(InfeasibleError, match="^one.csv: 1 target for 4 vehicles;"):
        plan(single, default_fleet())


def test_help_imports_nothing_heavy():
    code = ("import sys; from missionplan import cli; cli.build_parser().format_help(); "
            "heavy = [m for m in ('numpy', 'scipy', 'sklearn', 'pymavlink', 'mcap', 'matplotlib') "
            "if m in sys.modules]; print(','.join(heavy))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(REPO)), timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "", r.stdout


# --------------------------------------------------------------------------- re-planning into one --out


def _small_plan(tmp_path, names):
    """A plan of two target clusters for a fleet of cameras called ``names`` (fast)."""
    from missionplan import geo as g
    from missionplan.planning.fleet import read_fleet
    from missionplan.vehicles.mission import build_mission
    from missionplan.planning.pipeline import plan
    from missionplan.planning.targets import parse_targets
    from missionplan.types import GeoOrigin

    rng = np.random.default_rng(0)
    xy = np.vstack([rng.normal([0, 0], 20, (60, 2)), rng.normal([300, 0], 20, (60, 2))])
    lat, lon = g.from_enu_ground(GeoOrigin(47.0, 8.0), xy)
    text = "lat,lon\n" + "".join(f"{a:.8f},{b:.8f}\n" for a, b in zip(lat, lon))
    fleet_toml = tmp_path / f"fleet-{'-'.join(names)}.toml"
    fleet_toml.write_text(_camera_fleet_toml(names))
    result = plan(parse_targets(text, "geo.csv"), read_fleet(fleet_toml), clusters=2)
    missions = [build_mission(p, autopilot="ardupilot", home_lat_deg=result.deployment.home_lat_deg,
                              home_lon_deg=result.deployment.home_lon_deg) for p in result.deployment.poses]
    return result, missions


def test_replanning_removes_the_previous_plans_files_and_only_those(tmp_path):
    from missionplan.operations import write_plan
    from missionplan.planning.pipeline import OUTPUTS_MANIFEST

    out = tmp_path / "plans"
    first, first_missions = _small_plan(tmp_path, ["ear1", "ear2"])
    written = write_plan(first, out, missions=first_missions, picture=True)
    assert sorted(p.name for p in written) == ["ear1.plan", "ear1.waypoints", "ear2.plan", "ear2.waypoints",
                                               "plan.geojson", "plan.json", "plan.png"]
    assert written.removed == []
    # the operator's own files, some with names a plan could have written
    for name in ("notes.txt", "mine.plan", "uav9.waypoints"):
        (out / name).write_text("mine")
    (out / "sub").mkdir()

    second, second_missions = _small_plan(tmp_path, ["cam1", "cam2"])
    written = write_plan(second, out, missions=second_missions, picture=False)
    new = ["cam1.plan", "cam1.waypoints", "cam2.plan", "cam2.waypoints", "plan.geojson", "plan.json"]
    assert sorted(p.name for p in written) == new
    assert sorted(p.name for p in written.removed) == ["ear1.plan", "ear1.waypoints", "ear2.plan",
                                                       "ear2.waypoints", "plan.png"]
    on_disk = sorted(p.name for p in out.iterdir())
    assert on_disk == sorted(new + ["notes.txt", "mine.plan", "uav9.waypoints", "sub", OUTPUTS_MANIFEST])
    assert all((out / n).read_text() == "mine" for n in ("notes.txt", "mine.plan", "uav9.waypoints"))
    assert json.loads((out / OUTPUTS_MANIFEST).read_text())["files"] == new
    assert not [p for p in tmp_path.rglob(".missionplan-*.tmp")]


def test_replanning_a_folder_from_before_the_manifest_uses_its_plan_json(tmp_path):
    from missionplan.operations import write_plan
    from missionplan.planning.pipeline import OUTPUTS_MANIFEST

    out = tmp_path / "plans"
    first, first_missions = _small_plan(tmp_path, ["ear1", "ear2"])
    write_plan(first, out, missions=first_missions, picture=False)
    (out / OUTPUTS_MANIFEST).unlink()                # as an older missionplan left it
    (out / "ear3.plan").write_text("not in that plan")
    second, second_missions = _small_plan(tmp_path, ["cam1", "cam2"])
    written = write_plan(second, out, missions=second_missions, picture=False)
    assert sorted(p.name for p in written.removed) == ["ear1.plan", "ear1.waypoints", "ear2.plan", "ear2.waypoints"]
    assert (out / "ear3.plan").read_text() == "not in that plan"


def test_a_manifest_never_removes_what_a_plan_cannot_have_written(tmp_path):
    from missionplan.operations import write_plan
    from missionplan.planning.pipeline import OUTPUTS_MANIFEST

    out = tmp_path / "plans"
    out.mkdir()
    (tmp_path / "outside.plan").write_text("keep")
    for name in ("thesis.docx", ".hidden.plan"):
        (out / name).write_text("keep")
    (out / OUTPUTS_MANIFEST).write_text(json.dumps({"format": "missionplan.outputs", "version": 1, "files": [
        "thesis.docx", "../outside.plan", ".hidden.plan", "/etc/passwd", 7, None]}))
    result, missions = _small_plan(tmp_path, ["cam1"])
    written = write_plan(result, out, missions=missions, picture=False)
    assert written.removed == []
    assert (out / "thesis.docx").exists() and (out / ".hidden.plan").exists() and (tmp_path / "outside.plan").exists()


def test_a_failed_replan_leaves_the_previous_plan_as_it_was(tmp_path):
    import dataclasses

    from missionplan.errors import InputError
    from missionplan.operations import write_plan

    out = tmp_path / "plans"
    first, first_missions = _small_plan(tmp_path, ["ear1", "ear2"])
    write_plan(first, out, missions=first_missions, picture=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    second, second_missions = _small_plan(tmp_path, ["cam1", "cam2"])
    bad = [second_missions[0], dataclasses.replace(second_missions[1], vehicle="../evil")]
    with pytest.raises(InputError, match="cannot be used as a file name"):
        write_plan(second, out, missions=bad, picture=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not list(tmp_path.rglob(".missionplan-*.tmp"))


@pytest.mark.parametrize("args, needle", [
    (["plan", "--targets", str(bundled_targets_path()), "--out", "/proc/plans", "--no-log"], "--out /proc/plans: cannot create files in /proc"),
    (["plan", "--targets", str(bundled_targets_path()), "--out", "{tmp}/somefile/sub", "--no-log"], "--out {tmp}/somefile/sub: {tmp}/somefile is a file"),
    (["demo-targets", "--out", "/proc/x.csv"], "--out /proc/x.csv: cannot create files in /proc"),
    # checked before connecting: port 9 (discard) never answers, so a late check would wait out a timeout
    (["download", "--connect", "udpout:127.0.0.1:9", "--sysid", "1", "--out", "/proc/x.wp"],
     "--out /proc/x.wp: cannot create files in /proc"),
])
def test_unwritable_out_is_a_usage_error_before_any_work(tmp_path, args, needle):
    (tmp_path / "somefile").write_text("x")
    r = run_cli(*[a.format(tmp=tmp_path) for a in args], cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith(f"missionplan: error: {needle.format(tmp=tmp_path)}"), r.stderr
    assert r.stderr.count("\n") == 1 and "internal error" not in r.stderr and "Traceback" not in r.stderr
    assert r.stdout == "" and sorted(p.name for p in tmp_path.iterdir()) == ["somefile"]


def test_download_out_over_udp_writes_short_float32_numbers_with_the_usual_mode(tmp_path):
    """A real download (mock ArduPilot on loopback): the yaw comes back as float32 38.54399871826172."""
    from sitl.mock_vehicle import MockVehicle

    from missionplan.vehicles.mission import build_mission
    from missionplan.types import VehiclePose
    from missionplan.operations import GroundStation

    pose = VehiclePose("uav4", 4, "camera", 0, 0.0, 0.0, 0.0, 47.3979, 8.5456, 30.0, 38.544, -45.0, 1.0)
    mission = build_mission(pose, autopilot="ardupilot", home_lat_deg=47.397, home_lon_deg=8.545)
    v = MockVehicle(4, autopilot="ardupilot")
    v.start()
    try:
        with GroundStation(v.connection_string) as gs:
            (r,) = gs.upload([mission])
        assert r.ok
        out = tmp_path / "uav4.waypoints"
        assert main(["download", "--connect", v.connection_string, "--sysid", "4", "--out", str(out)]) == 0
    finally:
        v.stop()
    rows = [ln.split("\t") for ln in out.read_text().splitlines()[1:]]
    yaw = next(r for r in rows if r[3] == "115")
    assert yaw[4] == "38.54400000", yaw
    assert "38.543998" not in out.read_text()
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~_umask()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["uav4.waypoints"]
