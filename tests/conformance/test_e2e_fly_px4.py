"""End to end on PX4 SIH: ``missionplan fly plan.json --sitl px4`` at its default speed-up with
the demo plan (4 vehicles) inside a loopback-only network namespace, judged from the vehicles'
own telemetry in the MCAP log (not from the tool's arrival table); ``fly --connect`` to instances
started a second earlier; a vehicle that never gets a GPS fix failing alone with PX4's report.

Skipped without ``MISSIONPLAN_PX4_BIN`` or where no network namespace can be made. PX4 keeps a
lock per instance number in /tmp, so these take the machine-wide PX4 turn (conftest).
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
NAV = (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME)


#: PX4's own stall: its HRT callout queue loops and SIH's simulated baro, compass, GPS and battery
#: stop together, and the vehicle lands on a failsafe (measured: one run in two at speed-ups 2-20
#: with 4 instances on 2 cores). The bridge avoids its trigger (``sitl.bridge.PX4_SITL_PARAMS``,
#: tests/conformance/README.md); should it come back, such a run is flown once more.
PX4_SIM_STALL = "Preflight Fail: No valid data from Baro 0"


def px4_stalled(out: str, run_dir: Path) -> bool:
    """True when every vehicle that failed failed because PX4's simulated sensors stopped: each
    failed vehicle's console log (instance sysid - 1, kept in ``run_dir``) shows the stall."""
    failed = {int(m.group(1) or m.group(2)) for m in re.finditer(
        r"FAILED: \S+ sysid (\d+)|sysid (\d+): FAILED", out)}
    logs = [run_dir / f"px4-{sysid - 1}" / "sitl.log" for sysid in sorted(failed)]
    return bool(failed) and all(p.is_file() and PX4_SIM_STALL in p.read_text(errors="replace")
                                for p in logs)


def _run(argv: list[str], env: dict, timeout_s: float) -> tuple[int, str]:
    r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=timeout_s)
    return r.returncode, r.stdout + r.stderr


def _locked_run(lock, argv: list[str], env: dict, timeout_s: float) -> tuple[int, str]:
    with lock():
        return _run(argv, env, timeout_s)


def _decode(raw: bytes):
    parser = M.MAVLink(None, 0, 0)
    parser.robust_parsing = True
    msgs = [m for m in parser.parse_buffer(raw) or [] if m.get_type() != "BAD_DATA"]
    return msgs[-1] if msgs else None


def _planned(mission) -> dict:
    """Where a PX4 mission puts the vehicle: its last navigation item (yaw in param4), gimbal pitch."""
    last = [it for it in mission.items if it.command in NAV][-1]
    pitch = [it.param1 for it in mission.items if it.command == M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW]
    return {"lat_deg": last.x * 1e-7, "lon_deg": last.y * 1e-7, "alt_m": float(last.z),
            "yaw_deg": float(last.param4), "pitch_deg": pitch[-1] if pitch else None}


def judge_from_log(log_path: Path, out: str, n: int = 4) -> dict[int, dict]:
    """Every vehicle's last reported pose against its mission, from its own frames in the log."""
    from missionplan.log.reader import read_log

    log = read_log(log_path)
    missions = {m.sysid: m for m in log.missions()}
    assert len(missions) == n, sorted(missions)
    found = {}
    for sysid, mission in sorted(missions.items()):
        want = _planned(mission)
        rx = log.frames(sysid=sysid, direction="rx")
        pos = [f for f in rx if f.msg_name == "GLOBAL_POSITION_INT"]
        gim = [f for f in rx if f.msg_name == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
        assert pos, f"sysid {sysid}: no GLOBAL_POSITION_INT in the log"
        # the median over its last second of vehicle time in the log (fly's hold window): SIH's
        # estimate wanders around a held pose (one sample measured 1.003 m off while fly had it
        # holding within 1 m)
        decoded = [_decode(f.raw) for f in pos[-400:]]
        last = [p for p in decoded if p.time_boot_ms >= decoded[-1].time_boot_ms - 1000]
        errs = []
        for p in last:
            north = (p.lat * 1e-7 - want["lat_deg"]) * 111_320.0
            east = (p.lon * 1e-7 - want["lon_deg"]) * 111_320.0 * math.cos(math.radians(want["lat_deg"]))
            errs.append((math.hypot(north, east), p.relative_alt / 1000.0 - want["alt_m"],
                         (p.hdg / 100.0 - want["yaw_deg"] + 180.0) % 360.0 - 180.0))
        pos_m, alt_m, yaw_deg = (sorted(col)[len(col) // 2] for col in zip(*errs))
        err = {"pos_m": pos_m, "alt_m": alt_m, "yaw_deg": yaw_deg, "pitch_deg": None, "samples": len(errs)}
        assert err["pos_m"] <= 1.0, (sysid, err, out)
        assert abs(err["alt_m"]) <= 1.0, (sysid, err, out)
        assert abs(err["yaw_deg"]) <= 2.0, (sysid, err, out)
        if want["pitch_deg"] is not None:
            assert gim, f"sysid {sysid}: PX4 sent no GIMBAL_DEVICE_ATTITUDE_STATUS"
            w, x, y, z = _decode(gim[-1].raw).q
            pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
            err["pitch_deg"] = pitch - want["pitch_deg"]
            assert abs(err["pitch_deg"]) <= 2.0, (sysid, err, out)
        found[sysid] = err
    return found


@pytest.fixture(scope="module")
def demo_plan(request) -> Path:
    """The shared demo plan's plan.json (4 vehicles; not planned at all without PX4)."""
    if not os.environ.get("MISSIONPLAN_PX4_BIN"):
        pytest.skip("MISSIONPLAN_PX4_BIN is not set: no PX4 SITL binary here")
    return request.getfixturevalue("demo_plan_dir") / "plan.json"


@pytest.mark.sitl
@pytest.mark.timeout(900)
def test_fly_the_demo_plan_on_four_px4_sih_instances_at_the_default_speedup(tmp_path, sitl_tools, demo_plan):
    binary = sitl_tools.px4_binary()
    for attempt in (1, 2):
        log_path = tmp_path / f"fly{attempt}.mcap"
        argv = [sys.executable, "-m", "missionplan.cli", "fly", str(demo_plan), "--sitl", "px4",
                "--sitl-bin", binary, "--log", str(log_path), "--timeout-s", "150",
                "--watch-s", "0"]
        code, out = sitl_tools.in_fresh_netns(_locked_run, sitl_tools.px4_machine_lock, argv,
                                              dict(os.environ, PYTHONPATH=str(REPO)), 600, timeout_s=700)
        if code == 0 or not px4_stalled(out, log_path.with_suffix("")):
            break
    assert code == 0, out
    assert "gimbal" not in out or "no telemetry" not in out, out
    judge_from_log(log_path, out)


def _fly_connect_to_running_instances(plan_json: str, binary: str, run_dir: str, log_path: str,
                                      lock) -> tuple[int, str]:
    """In the namespace: four PX4 instances started a second before ``fly --connect`` attaches."""
    from missionplan.planning.planfile import read_plan
    from sitl.bridge import launch_sitl

    _, dep = read_plan(plan_json)
    with lock():
        fleets, conns = launch_sitl(dep, kind="px4", binary=binary, run_dir=run_dir, settle_s=1.0,
                                    progress=None)
        try:
            argv = [sys.executable, "-m", "missionplan.cli", "fly", plan_json, "--log", log_path,
                    "--timeout-s", "150", "--link-timeout-s", "30", "--watch-s", "0"]
            for p in dep.poses:
                argv += ["--connect", f"{p.name}={conns[p.sysid]}"]
            code, out = _run(argv, dict(os.environ, PYTHONPATH=str(REPO)), 600)
            if code != 0:                           # keep every console log, to tell a PX4 stall
                for p in dep.poses:
                    fleets[0].mark_failed(p.sysid, "the run failed")
            return code, out
        finally:
            for f in fleets:
                f.stop()


@pytest.mark.sitl
@pytest.mark.timeout(900)
def test_fly_connect_waits_out_the_readiness_of_px4_instances_started_a_second_earlier(tmp_path, sitl_tools,
                                                                                      demo_plan):
    binary = sitl_tools.px4_binary()
    for attempt in (1, 2):
        log_path, run_dir = tmp_path / f"connect{attempt}.mcap", tmp_path / f"run{attempt}"
        code, out = sitl_tools.in_fresh_netns(_fly_connect_to_running_instances, str(demo_plan), binary,
                                              str(run_dir), str(log_path), sitl_tools.px4_machine_lock,
                                              timeout_s=700)
        if code == 0 or not px4_stalled(out, run_dir):
            break
    assert code == 0, out
    # it said what it waited for while it waited (at its default speed-up PX4 is ready ~1 s after its
    # start, so often only for the home it had not reported yet), and started no mission
    # before PX4 had reported its home
    waits = [line for line in out.splitlines() if "waiting to be ready" in line]
    assert {line.split()[0] for line in waits} == {"uav1", "uav2", "uav3", "uav4"}, out
    assert all(line.split(": ", 1)[1].strip() for line in waits), waits
    rows = [line.split() for line in out.splitlines() if "holding pose" in line and " px4 " in line]
    assert len(rows) == 4, out
    judge_from_log(log_path, out)
    assert started_after_home(log_path) == {1: True, 2: True, 3: True, 4: True}, out


def started_after_home(log_path: Path) -> dict[int, bool]:
    """Per vehicle: its first MISSION_START went out after its first HOME_POSITION came in."""
    from missionplan.log.reader import read_log

    log = read_log(log_path)
    out = {}
    for sysid in sorted(m.sysid for m in log.missions()):
        home = [f.time_ns for f in log.frames(sysid=sysid, direction="rx") if f.msg_name == "HOME_POSITION"]
        starts = [f.time_ns for f in log.frames(sysid=sysid, direction="tx") if f.msg_name == "COMMAND_LONG"
                  and _decode(f.raw).command == M.MAV_CMD_MISSION_START]
        out[sysid] = bool(home and starts and starts[0] > home[0])
    return out


def _fly_with_one_vehicle_without_gps(plan_json: str, binary: str, no_gps_sysid: int, run_dir: str,
                                      lock):
    """In the namespace: ops.fly_sitl on PX4 with one instance that never gets a GPS fix."""
    from missionplan import operations as ops
    from missionplan.planning.planfile import read_plan
    from sitl.bridge import PX4_NO_GPS_PARAMS

    plan, deployment = read_plan(plan_json)
    with lock():
        report = ops.fly_sitl(deployment, kind="px4", binary=binary,
                              policy=ops.MissionPolicy.from_plan(plan),
                              settings=ops.FlightSettings(ready_timeout_s=60.0),
                              instance_params={no_gps_sysid: PX4_NO_GPS_PARAMS}, run_dir=run_dir)
    return [(f.sysid, f.ok, f.state, f.error) for f in report.flights]


@pytest.mark.sitl
@pytest.mark.timeout(900)
def test_a_px4_vehicle_that_never_gets_ready_fails_alone_with_px4s_reason(tmp_path, sitl_tools, demo_plan):
    binary = sitl_tools.px4_binary()
    from missionplan.planning.planfile import read_plan

    _, deployment = read_plan(demo_plan)
    sysids = [p.sysid for p in deployment.poses]
    flights = sitl_tools.in_fresh_netns(_fly_with_one_vehicle_without_gps, str(demo_plan), binary,
                                        sysids[-1], str(tmp_path / "run"), sitl_tools.px4_machine_lock,
                                        timeout_s=700)
    by = {s: (ok, state, err) for s, ok, state, err in flights}
    assert sorted(by) == sorted(sysids)
    ok, _, err = by[sysids[-1]]
    assert not ok and err and "not ready to arm after 60 s" in err, by[sysids[-1]]
    # PX4 sets no home without a fix, and fly arms nothing whose home it has not checked; its GPS
    # report says why (and, when its latest answer to MAV_CMD_RUN_PREARM_CHECKS carried one, its
    # "Preflight: GPS fix too low": measured in most runs, not all, at speed-up 20)
    assert "no home position reported yet" in err and "GPS no GPS" in err, err
    assert all(by[s][0] for s in sysids[:-1]), by
    kept = sorted(p.name for p in (tmp_path / "run").iterdir())
    assert kept == [f"px4-{len(sysids) - 1}"], kept
    assert (tmp_path / "run" / kept[0] / "sitl.log").stat().st_size > 0
