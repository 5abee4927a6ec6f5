"""Fence and rally points uploaded in the mission's job and verified by read-back, download and
clear by type, and ``fly --fence`` on the simulated fleet (real UDP on loopback)."""

import dataclasses
import json

import pytest

from missionplan import operations as ops
from missionplan.cli import main
from missionplan.demo import bundled_targets_path, demo_airspace
from missionplan.planning.airspace import parse_airspace
from missionplan.planning.fleet import default_fleet
from missionplan.planning.pipeline import plan
from missionplan.planning.targets import read_targets
from missionplan.vehicles.fence import fence_items, rally_items
from sitl.mock_vehicle import MockVehicle

PLAN = ["plan", "--targets", str(bundled_targets_path())]     # the bundled demo targets


@pytest.fixture(scope="module")
def zoned():
    spec = parse_airspace(demo_airspace(), "zones.geojson")
    return plan(read_targets(str(bundled_targets_path())), default_fleet(), airspace=spec)


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_fence_and_rally_go_with_the_mission_and_are_verified(zoned, autopilot):
    dep = zoned.deployment
    # a vehicle whose transit goes around a zone
    pose = next(p for p in dep.poses if dep.transit.for_vehicle(p.name).outbound)
    one = dataclasses.replace(dep, poses=(pose,))
    with MockVehicle(pose.sysid, autopilot=autopilot, home_lat_deg=dep.home_lat_deg,
                     home_lon_deg=dep.home_lon_deg) as v:
        report = ops.upload(one, v.connection_string, policy=ops.MissionPolicy(autopilot=autopilot, hold_s=5))
        (r,) = report.results
        assert r.ok and r.verified, r.error
        assert (r.fence_items, r.rally_items) == (13, 2)
        (m,) = report.missions
        assert [(i.command, i.x, i.y) for i in v.fence] == [(i.command, i.x, i.y) for i in fence_items(dep.airspace)]
        assert [(i.x, i.y, i.z) for i in v.rally] == [(i.x, i.y, i.z) for i in rally_items(dep.airspace, autopilot)]
        # the transit's via points are in the stored mission, out and back
        via = dep.transit.for_vehicle(pose.name).outbound
        stored = {(i.x, i.y) for i in v.mission if i.command == 16}
        assert via and all((round(w.lat_deg * 1e7), round(w.lon_deg * 1e7)) in stored for w in via)


def test_a_refused_fence_fails_the_upload_naming_the_fence(zoned):
    dep = zoned.deployment
    pose = dep.poses[0]
    one = dataclasses.replace(dep, poses=(pose,))
    with MockVehicle(pose.sysid, autopilot="ardupilot", home_lat_deg=dep.home_lat_deg,
                     home_lon_deg=dep.home_lon_deg) as v:
        v._typed[1].max_items = 5                     # room for less than this fence
        report = ops.upload(one, v.connection_string, policy=ops.MissionPolicy(autopilot="ardupilot"))
        (r,) = report.results
        assert not r.ok and "fence upload to sysid" in r.error and "NO_SPACE" in r.error
        assert len(v.mission) > 0 and v.fence == []


def test_a_plan_without_airspace_leaves_the_vehicles_fence_alone():
    plain = plan(read_targets(str(bundled_targets_path())), default_fleet())
    dep = dataclasses.replace(plain.deployment, poses=plain.deployment.poses[:1])
    (m,) = ops.build_missions(dep, ops.MissionPolicy())
    assert m.fence is None and m.rally is None


def _write_plan(tmp_path, extra=()):
    zones = tmp_path / "zones.geojson"
    zones.write_text(json.dumps(demo_airspace()))
    out = tmp_path / "plans"
    assert main([*PLAN, "--out", str(out), "--no-log", "--no-picture", "--airspace", str(zones), *extra]) == 0
    return out / "plan.json"


@pytest.mark.slow
def test_fly_sim_with_the_fence_switched_on(tmp_path, capsys):
    plan_json = _write_plan(tmp_path)
    log = tmp_path / "fly.mcap"
    code = main(["fly", str(plan_json), "--sim", "--fence", "--speedup", "10",
                 "--log", str(log), "--watch-s", "0"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "+ 13 fence + 2 rally" in out
    from missionplan.log.reader import read_log

    events = [m.data for m in read_log(log).iter_messages() if m.topic.endswith("fence_parameters")]
    assert len(events) == 4 and all(e["ok"] and e["values"]["FENCE_ENABLE"] == 1.0 for e in events)
    assert all(e["values"]["FENCE_ALT_MAX"] == 80.0 for e in events)
    # replay lists the zones and the rally points
    assert main(["replay", str(log)]) == 0
    text = capsys.readouterr().out
    assert "airspace: 4 zone(s), 2 rally point(s), ceiling 80 m, margin 5 m" in text
    assert "exclusion zone mast: circle of 40 m" in text and "rally point r2" in text


def test_fly_fence_needs_an_airspace(tmp_path, capsys):
    out = tmp_path / "plans"
    assert main([*PLAN, "--out", str(out), "--no-log", "--no-picture"]) == 0
    assert main(["fly", str(out / "plan.json"), "--sim", "--fence", "--no-log"]) == 2
    assert "has no airspace to fence" in capsys.readouterr().err


def test_download_and_clear_name_the_type(zoned, capsys):
    dep = zoned.deployment
    pose = dep.poses[0]
    one = dataclasses.replace(dep, poses=(pose,))
    with MockVehicle(pose.sysid, autopilot="ardupilot", home_lat_deg=dep.home_lat_deg,
                     home_lon_deg=dep.home_lon_deg) as v:
        assert ops.upload(one, v.connection_string, policy=ops.MissionPolicy(autopilot="ardupilot")).ok
        conn = v.connection_string
        assert main(["download", "--connect", conn, "--sysid", str(pose.sysid), "--type", "fence"]) == 0
        lines = capsys.readouterr().out.strip().splitlines()
        assert len(lines) == 13 and lines[-1].startswith("seq 12 FENCE_CIRCLE_EXCLUSION") and "radius 40 m" in lines[-1]
        assert main(["download", "--connect", conn, "--sysid", str(pose.sysid), "--type", "rally"]) == 0
        assert capsys.readouterr().out.count("RALLY_POINT") == 2
        assert main(["clear", "--connect", conn, "--sysid", str(pose.sysid), "--type", "fence"]) == 0
        assert "cleared the fence of sysid" in capsys.readouterr().out
        assert v.fence == [] and len(v.rally) == 2 and len(v.mission) > 0
        assert main(["download", "--connect", conn, "--sysid", str(pose.sysid), "--type", "fence"]) == 0
        assert "has no fence items" in capsys.readouterr().out


def test_the_fleet_file_can_switch_the_fence_on(tmp_path):
    from missionplan.planning.fleet import parse_fleet
    from missionplan.errors import FleetError

    fleet = tmp_path / "fleet.toml"
    fleet.write_text('fence = true\n\n[[vehicle]]\nname = "a"\naltitude_m = 30\n'
                     '[vehicle.camera]\nimage_width_px = 4000\nimage_height_px = 3000\nfocal_length_mm = 4.5\n'
                     'sensor_width_mm = 6.17\nsensor_height_mm = 4.55\npitch_deg = -40\n')
    plan_json = _write_plan(tmp_path, ["--fleet", str(fleet)])
    planned = json.loads(plan_json.read_text())
    assert planned["inputs"]["fleet"]["fence"] is True
    assert ops.MissionPolicy.from_plan(planned).fence is True
    assert ops.MissionPolicy.from_plan(planned, fence=False).fence is False
    with pytest.raises(FleetError, match="key 'fence': must be true or false"):
        parse_fleet({"fence": "yes", "vehicle": []}, "f.toml")


def test_the_logs_map_channel_shows_zones_rally_points_and_transit(zoned, tmp_path):
    from missionplan.log.reader import read_log
    from missionplan.planning.planfile import plan_document_geojson

    kinds = [f["properties"]["kind"] for f in plan_document_geojson(zoned.plan)["features"]]
    assert kinds.count("exclusion_zone") == 3 and kinds.count("rally_point") == 2 and kinds.count("transit") == 4
    path = tmp_path / "p.mcap"
    with ops.GroundStation() as gs:
        gs.open_log(path, ["test"])
        gs.record_plan_document(zoned.plan)
    geo = read_log(path).last("/plan/geo")
    text = json.loads(geo["geojson"])
    names = {f["properties"].get("zone") for f in text["features"]}
    assert {"field", "mast", "road", "pond"} <= names
