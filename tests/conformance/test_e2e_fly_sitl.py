"""End to end on the real autopilot: ``missionplan fly plan.json --sitl ardupilot`` with the demo
plan (4 vehicles) inside a loopback-only network namespace, judged from the vehicles' own
telemetry in the MCAP log (not from the tool's arrival table).

Skipped without ``MISSIONPLAN_ARDUPILOT_BIN`` or where no network namespace can be made.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]


def _run(argv: list[str], env: dict, timeout_s: float) -> tuple[int, str]:
    r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=timeout_s)
    return r.returncode, r.stdout + r.stderr


def _decode(raw: bytes):
    parser = M.MAVLink(None, 0, 0)
    parser.robust_parsing = True
    msgs = [m for m in parser.parse_buffer(raw) or [] if m.get_type() != "BAD_DATA"]
    return msgs[-1] if msgs else None


def _planned(mission) -> dict:
    """Where the mission puts the vehicle: the last navigation item, CONDITION_YAW, gimbal pitch."""
    nav = [it for it in mission.items if it.command in (M.MAV_CMD_NAV_WAYPOINT,
                                                         M.MAV_CMD_NAV_LOITER_UNLIM,
                                                         M.MAV_CMD_NAV_LOITER_TIME)]
    yaw = [it.param1 for it in mission.items if it.command == M.MAV_CMD_CONDITION_YAW]
    pitch = [it.param1 for it in mission.items if it.command == M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW]
    last = nav[-1]
    return {"lat_deg": last.x * 1e-7, "lon_deg": last.y * 1e-7, "alt_m": float(last.z),
            "yaw_deg": yaw[-1] if yaw else None, "pitch_deg": pitch[-1] if pitch else None}


@pytest.fixture(scope="module")
def demo_plan(request) -> Path:
    """The shared demo plan's plan.json (4 vehicles; not planned at all without SITL)."""
    if not os.environ.get("MISSIONPLAN_ARDUPILOT_BIN"):
        pytest.skip("MISSIONPLAN_ARDUPILOT_BIN is not set: no ArduCopter SITL binary here")
    return request.getfixturevalue("demo_plan_dir") / "plan.json"


@pytest.mark.sitl
@pytest.mark.timeout(900)
def test_fly_the_demo_plan_on_four_arducopter_sitl_instances(tmp_path, sitl_tools, demo_plan):
    from missionplan.log.reader import read_log

    binary = sitl_tools.ardupilot_binary()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    plan_json = demo_plan
    log_path = tmp_path / "fly.mcap"
    argv = [sys.executable, "-m", "missionplan.cli", "fly", str(plan_json), "--sitl", "ardupilot",
            "--sitl-bin", binary, "--speedup", "10", "--log", str(log_path), "--timeout-s", "300",
            "--watch-s", "0"]
    code, out = sitl_tools.in_fresh_netns(_run, argv, env, 600, timeout_s=700)
    assert code == 0, out

    log = read_log(log_path)
    missions = {m.sysid: m for m in log.missions()}
    assert len(missions) == 4, sorted(missions)
    for sysid, mission in sorted(missions.items()):
        want = _planned(mission)
        rx = log.frames(sysid=sysid, direction="rx")
        pos = [f for f in rx if f.msg_name == "GLOBAL_POSITION_INT"]
        gim = [f for f in rx if f.msg_name == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
        assert pos, f"sysid {sysid}: no GLOBAL_POSITION_INT in the log"
        p = _decode(pos[-1].raw)
        north = (p.lat * 1e-7 - want["lat_deg"]) * 111_320.0
        east = (p.lon * 1e-7 - want["lon_deg"]) * 111_320.0 * math.cos(math.radians(want["lat_deg"]))
        assert math.hypot(north, east) <= 1.0, (sysid, north, east, out)
        assert abs(p.relative_alt / 1000.0 - want["alt_m"]) <= 1.0, (sysid, p.relative_alt, want)
        if want["yaw_deg"] is not None:
            err = (p.hdg / 100.0 - want["yaw_deg"] + 180.0) % 360.0 - 180.0
            assert abs(err) <= 2.0, (sysid, p.hdg, want)
        if want["pitch_deg"] is not None:
            assert gim, f"sysid {sysid}: the mount sent no GIMBAL_DEVICE_ATTITUDE_STATUS"
            w, x, y, z = _decode(gim[-1].raw).q
            pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
            assert abs(pitch - want["pitch_deg"]) <= 2.0, (sysid, pitch, want)


def _fly_with_one_vehicle_without_gps(plan_json: str, binary: str, no_gps_sysid: int, run_dir: str):
    """In the namespace: ops.fly_sitl with one instance that never gets a GPS fix."""
    from missionplan import operations as ops
    from missionplan.planning.planfile import read_plan
    from sitl.bridge import ARDUPILOT_NO_GPS_PARAMS

    plan, deployment = read_plan(plan_json)
    report = ops.fly_sitl(deployment, kind="ardupilot", binary=binary, speedup=10.0,
                          policy=ops.MissionPolicy.from_plan(plan),
                          settings=ops.FlightSettings(ready_timeout_s=90.0),
                          instance_params={no_gps_sysid: ARDUPILOT_NO_GPS_PARAMS}, run_dir=run_dir)
    return [(f.sysid, f.ok, f.state, f.error) for f in report.flights]


@pytest.mark.sitl
@pytest.mark.timeout(900)
def test_a_vehicle_that_never_gets_ready_is_reported_with_the_autopilots_reason(tmp_path, sitl_tools,
                                                                              demo_plan):
    binary = sitl_tools.ardupilot_binary()
    from missionplan.planning.planfile import read_plan

    _, deployment = read_plan(demo_plan)
    sysids = [p.sysid for p in deployment.poses]
    flights = sitl_tools.in_fresh_netns(_fly_with_one_vehicle_without_gps,
                                        str(demo_plan), binary, sysids[-1],
                                        str(tmp_path / "run"), timeout_s=700)
    by = {s: (ok, state, err) for s, ok, state, err in flights}
    assert sorted(by) == sorted(sysids)
    ok, _, err = by[sysids[-1]]
    # no GPS: no home, so no arm attempt; the reason is the vehicle's own: the missing home, the
    # fix from GPS_RAW_INT and the EKF's state. Asked to run its pre-arm checks, ArduCopter in its
    # STABILIZE start mode passes them (the GPS check is for position modes), so no stale boot
    # text ("PreArm: Gyros inconsistent") may stand in for the reason
    assert not ok and err, by[sysids[-1]]
    for words in ("no home position reported", "GPS no fix", "EKF has no absolute position"):
        assert words in err, (words, err)
    assert "PreArm" not in err, err
    assert all(by[s][0] for s in sysids[:-1]), by
    # the failed vehicle's instance keeps its logs in the run folder; the others are cleaned up
    kept = sorted(p.name for p in (tmp_path / "run").iterdir())
    assert kept == [f"ardupilot-{len(sysids) - 1}"], kept
    assert (tmp_path / "run" / kept[0] / "sitl.log").stat().st_size > 0


def _fly_connect_to_running_instances(plan_json: str, binary: str, run_dir: str) -> tuple[int, str]:
    """In the namespace: four instances started a second before ``fly --connect`` attaches."""
    from missionplan.planning.planfile import read_plan
    from sitl.bridge import launch_sitl

    _, dep = read_plan(plan_json)
    fleets, conns = launch_sitl(dep, kind="ardupilot", binary=binary, speedup=10.0, run_dir=run_dir,
                                settle_s=1.0, progress=None)
    try:
        argv = [sys.executable, "-m", "missionplan.cli", "fly", plan_json, "--no-log", "--timeout-s", "300", "--watch-s", "0"]
        for p in dep.poses:
            argv += ["--connect", f"{p.name}={conns[p.sysid]}"]
        return _run(argv, dict(os.environ, PYTHONPATH=str(REPO)), 600)
    finally:
        for f in fleets:
            f.stop()


@pytest.mark.sitl
@pytest.mark.timeout(900)
def test_fly_connect_waits_out_the_readiness_of_instances_started_a_second_earlier(tmp_path, sitl_tools,
                                                                                  demo_plan):
    binary = sitl_tools.ardupilot_binary()
    code, out = sitl_tools.in_fresh_netns(_fly_connect_to_running_instances, str(demo_plan), binary,
                                          str(tmp_path / "run"), timeout_s=700)
    assert code == 0, out
    # it said what it waited for, in the autopilot's words, while it waited
    waits = [line for line in out.splitlines() if "waiting to be ready" in line]
    assert any("Arm:" in w or "PreArm:" in w for w in waits), out
    rows = [line.split() for line in out.splitlines() if "holding pose" in line and "ardupilot" in line]
    assert len(rows) == 4, out
    for row in rows:      # vehicle sysid autopilot ok, N items holding pose pos alt yaw gimbal ready time
        assert float(row[8]) <= 1.0 and abs(float(row[9])) <= 1.0 and abs(float(row[10])) <= 2.0
        assert abs(float(row[11])) <= 2.0 and float(row[12]) >= 20.0        # it waited for readiness
