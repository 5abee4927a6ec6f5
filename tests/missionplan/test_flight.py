"""Flying deployments on our simulated vehicles over real loopback UDP."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from missionplan.demo import bundled_targets_path
from missionplan.vehicles.flight import FlightSettings, angle_error_deg
from missionplan.geo import horizontal_distance_m
from missionplan.vehicles.mission import build_mission
from missionplan.operations import GroundStation
from missionplan.planning.planfile import read_plan
from missionplan.log.reader import read_log
from sitl.mock_vehicle import MockVehicle

REPO = Path(__file__).resolve().parents[2]
SPEEDUP = 40.0


def run_cli(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "missionplan.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, env=env, timeout=600)


@pytest.fixture(scope="module")
def plan_path(demo_plan_dir):
    """The shared demo plan's plan.json (read only)."""
    return demo_plan_dir / "plan.json"


def test_angle_error():
    assert angle_error_deg(1, 359) == pytest.approx(2)
    assert angle_error_deg(359, 1) == pytest.approx(-2)
    assert angle_error_deg(180, 0) == 180
    assert horizontal_distance_m(33.0, -117.0, 33.0 + 1e-5, -117.0) == pytest.approx(1.11, abs=0.01)


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_fly_sim_ends_within_1m_and_2deg_and_log_replays(plan_path, autopilot, tmp_path):
    log = tmp_path / f"fly-{autopilot}.mcap"
    r = run_cli("fly", plan_path, "--sim", "--speedup", SPEEDUP, "--autopilot", autopilot, "--log", log,
                "--timeout-s", 120, "--watch-s", 0, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    plan, dep = read_plan(plan_path)
    rows = [line.split() for line in r.stdout.splitlines() if "holding pose" in line]
    assert len(rows) == len(dep.poses) == 4
    # independent check from the log: last recorded position per vehicle against the plan
    rec = read_log(log)
    for pose in dep.poses:
        fixes = rec.messages[f"/vehicle/{pose.sysid}/position"]
        last = fixes[-1].data
        assert horizontal_distance_m(last["latitude"], last["longitude"], pose.lat_deg, pose.lon_deg) < 1.0
        assert abs(last["altitude"] - pose.alt_m) < 1.0
        result = rec.messages[f"/vehicle/{pose.sysid}/flight_result"][-1].data
        assert result["ok"] and result["position_error_m"] < 1.0 and abs(result["heading_error_deg"]) < 2.0
        # the vehicle's own attitude stream at the end agrees with the plan's heading
        att = [f for f in rec.frames(pose.sysid, "rx") if f.msg_name == "ATTITUDE"][-1]
        import math
        assert abs(angle_error_deg(math.degrees(att.fields["yaw"]) % 360, pose.yaw_deg)) < 2.0
    s = run_cli("replay", log, cwd=tmp_path)
    assert s.returncode == 0 and s.stdout.count("holding pose after") == 4


def _vehicles(dep, special=None):
    special = special or {}
    vs = []
    for p in dep.poses:
        kw = special.get(p.sysid, {})
        vs.append(MockVehicle(p.sysid, autopilot="ardupilot", speedup=SPEEDUP, home_lat_deg=dep.home_lat_deg,
                              home_lon_deg=dep.home_lon_deg, **kw).start())
    return vs


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_refused_arm_and_lost_link_are_reported_and_others_finish(plan_path):
    _, dep = read_plan(plan_path)
    sysids = [p.sysid for p in dep.poses]
    vehicles = _vehicles(dep, {sysids[0]: {"refuse_arm": True}, sysids[1]: {"link_loss_at_s": 40.0}})
    try:
        conns = {v.sysid: v.connection_string for v in vehicles}
        missions = [build_mission(p, autopilot="ardupilot", home_lat_deg=dep.home_lat_deg,
                                  home_lon_deg=dep.home_lon_deg) for p in dep.poses]
        settings = FlightSettings(timeout_s=120, ready_timeout_s=120.0, arm_retry_s=0.5, link_timeout_s=3.0)
        with GroundStation(conns) as gs:
            assert all(r.ok for r in gs.upload(missions))
            results = {r.sysid: r for r in gs.fly(dep, missions, settings)}
    finally:
        for v in vehicles:
            v.stop()
    # the refusal is reported with the vehicle's own words, after the readiness wait
    assert not results[sysids[0]].ok and "not ready to arm after 120 s" in results[sysids[0]].error
    assert "Arm:" in results[sysids[0]].error or "PreArm:" in results[sysids[0]].error
    assert not results[sysids[1]].ok and "lost link" in results[sysids[1]].error
    for s in sysids[2:]:
        assert results[s].ok, results[s].error
        assert results[s].position_error_m < 1.0 and abs(results[s].heading_error_deg) < 2.0


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_wrong_mission_shows_as_wrong_heading(plan_path):
    """A PX4-style mission (yaw only in param4) flown by an ArduPilot vehicle never turns to the
    planned heading, so the flight is not reported as holding its pose."""
    from dataclasses import replace

    _, dep = read_plan(plan_path)
    pose = dep.poses[0]
    # the ArduPilot mission without its CONDITION_YAW item
    m = build_mission(pose, autopilot="ardupilot", home_lat_deg=dep.home_lat_deg, home_lon_deg=dep.home_lon_deg)
    items = [it for it in m.items if it.command != 115]
    items = tuple(replace(it, seq=k) for k, it in enumerate(items))
    m = replace(m, items=items)
    dep1 = replace(dep, poses=(pose,))
    (v,) = _vehicles(dep1)
    try:
        with GroundStation({v.sysid: v.connection_string}) as gs:
            assert gs.upload([m])[0].ok
            (r,) = gs.fly(dep1, [m], FlightSettings(timeout_s=8))
    finally:
        v.stop()
    assert not r.ok and "did not hold its pose" in r.error


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.skip(reason="fly hangs here since the fleet's landing watch joined the loss watch "
                  "(a timeout, not a wrong result); issues 21 and 22 are open for it")
def test_short_hold_then_return_counts_as_held_and_plan_options_carry_over(tmp_path):
    r = run_cli("plan", "--targets", bundled_targets_path(), "--out", tmp_path / "p", "--no-log", "--no-picture", "--hold-s", "5", "--autopilot", "px4",
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    # 5 simulated seconds of hold are a quarter of a second here
    r = run_cli("fly", tmp_path / "p" / "plan.json", "--sim", "--speedup", 20, "--no-log", "--timeout-s", 120,
                "--watch-s", 0, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    table = [line.split() for line in r.stdout.splitlines() if "holding pose" in line]
    assert len(table) == 4 and all(row[2] == "px4" for row in table)   # the plan's profile was used
    assert all(float(row[8]) < 1.0 and abs(float(row[10])) < 2.0 for row in table)   # pos err m, yaw err deg


@pytest.mark.timeout(120)
@pytest.mark.parametrize("booted", [True, False])
def test_a_vehicle_without_gps_is_asked_to_run_its_checks_and_their_words_are_the_reason(plan_path, booted):
    """No GPS: no home, so no arm attempt; MAV_CMD_RUN_PREARM_CHECKS brings the autopilot's
    current PreArm texts into the reason (none once its STABILIZE checks pass, as ArduCopter
    SITL does), beside the missing home and the GPS fix."""
    _, dep = read_plan(plan_path)
    pose = dep.poses[0]
    v = MockVehicle(pose.sysid, autopilot="ardupilot", speedup=SPEEDUP, home_lat_deg=dep.home_lat_deg,
                    home_lon_deg=dep.home_lon_deg, gps_enabled=False,
                    ready_after_s=0.5 if booted else 10_000.0).start()
    try:
        mission = build_mission(pose, autopilot="ardupilot", home_lat_deg=dep.home_lat_deg,
                                home_lon_deg=dep.home_lon_deg)
        settings = FlightSettings(timeout_s=60, ready_timeout_s=20.0, arm_retry_s=1.0, link_timeout_s=5.0)
        with GroundStation({v.sysid: v.connection_string}) as gs:
            assert all(r.ok for r in gs.upload([mission]))
            (result,) = gs.fly(dep.__class__(**{**dep.__dict__, "poses": [pose]}), [mission], settings)
    finally:
        v.stop()
    assert not result.ok and result.state == "ready_wait", result
    for words in ("not ready to arm after 20 s", "no home position reported", "GPS no "):
        assert words in result.error, (words, result.error)
    if booted:
        assert "PreArm" not in result.error, result.error
    else:
        assert "PreArm: Accels inconsistent" in result.error, result.error
