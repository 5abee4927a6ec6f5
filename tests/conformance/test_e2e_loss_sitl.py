"""End to end on the real autopilot: a vehicle lost while the fleet holds its poses.

``missionplan fly plan.json --connect ...`` to four ArduCopter SITL instances (speed-up 10) with
the demo plan; once the CLI says all four hold, the instance of sysid 3 is killed. The other
three must get new missions verified by read-back and arrive at their new poses, judged from
their own telemetry in the MCAP log (1 m, 1 m, 2 degrees of heading and gimbal pitch from the
new missions' poses), and the poses they reached must give at least 95 % of the expected
detections of a fresh plan for the three (``bench/bench_loss.py`` runs the same at any speed-up
and prints the timings).

Skipped without ``MISSIONPLAN_ARDUPILOT_BIN`` or where no network namespace can be made.
"""

from __future__ import annotations

import importlib.util
import math
import os
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_loss", REPO / "bench" / "bench_loss.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def demo_plan(request) -> Path:
    if not os.environ.get("MISSIONPLAN_ARDUPILOT_BIN"):
        pytest.skip("MISSIONPLAN_ARDUPILOT_BIN is not set: no ArduCopter SITL binary here")
    return request.getfixturevalue("demo_plan_dir") / "plan.json"


def _run(bench, plan_json: str, binary: str, run_dir: str, log_path: str) -> dict:
    return bench.run_loss(plan_json, binary, run_dir, log_path, speedup=10.0, watch_s=40.0, timeout_s=400.0)


@pytest.mark.sitl
@pytest.mark.timeout(600)
def test_a_killed_instance_is_noticed_and_the_three_survivors_are_replanned_and_retasked(tmp_path, sitl_tools,
                                                                                        demo_plan):
    from missionplan.log.reader import read_log
    from missionplan.planning.planfile import read_plan

    bench = _bench()
    binary = sitl_tools.ardupilot_binary()
    log_path = tmp_path / "fly.mcap"
    got = sitl_tools.in_fresh_netns(_run, bench, str(demo_plan), binary, str(tmp_path / "run"), str(log_path),
                                    timeout_s=450)
    out = got["out"]
    assert got["killed_at"] is not None, f"the CLI never said all four hold:\n{out}"
    assert got["code"] == 0, out
    plan, _ = read_plan(demo_plan)
    log = read_log(log_path)

    losses = [e.data for e in log.vehicle_events("vehicle_lost")]
    print(out)
    # a killed SITL closes its TCP port: the link breaks (over a radio it would be silence)
    assert [(x["sysid"], x["reason"]) for x in losses] == [(bench.KILLED_SYSID, "link_broke")], losses
    retasks = [m.data for m in log.messages.get("/run/retask", [])]
    assert len(retasks) == 1 and retasks[0]["ok"], retasks
    timings = retasks[0]["timings"]
    print(f"from the last heartbeat: noticed {timings['noticed_s']:.1f} s, verified {timings['verified_s']:.1f} s, "
          f"arrived {timings['arrived_s']:.1f} s (wall, speed-up 10)")

    # the survivors' new missions: uploaded again and verified by read-back
    survivors = sorted(p.sysid for p in read_plan(demo_plan)[1].poses if p.sysid != bench.KILLED_SYSID)
    results = {}
    for e in log.vehicle_events("upload_result"):
        results.setdefault(e.data["sysid"], []).append(e.data)
    for sysid in survivors:
        assert len(results[sysid]) == 2 and all(r["ok"] and r["verified"] for r in results[sysid]), results[sysid]
    replans = [m.data for m in log.messages.get("/run/replan", [])]
    assert len(replans) == 1 and replans[0]["lost"] == ["uav3"], replans
    assert "/replan/geo" in log.messages

    # at the new poses, from their own telemetry (after the re-task)
    flown = bench.flown_poses(log)
    missions = {m.sysid: m for m in log.missions()}
    first = {p["sysid"]: p for p in plan["vehicles"]}
    moved = 0
    for sysid in survivors:
        want = bench.planned_pose(missions[sysid])
        have = flown[sysid]
        north = (have["lat_deg"] - want["lat_deg"]) * 111_320.0
        east = (have["lon_deg"] - want["lon_deg"]) * 111_320.0 * math.cos(math.radians(want["lat_deg"]))
        assert math.hypot(north, east) <= 1.0, (sysid, north, east)
        assert abs(have["alt_m"] - want["alt_m"]) <= 1.0, (sysid, have, want)
        assert abs((have["yaw_deg"] - want["yaw_deg"] + 180.0) % 360.0 - 180.0) <= 2.0, (sysid, have, want)
        assert have["pitch_deg"] is not None and abs(have["pitch_deg"] - want["pitch_deg"]) <= 2.0, (sysid, have)
        old_north = (want["lat_deg"] - first[sysid]["lat_deg"]) * 111_320.0
        moved += abs(old_north) > 1.0
    assert moved >= 1, "no survivor was given a new pose"

    fig = bench.figures(plan, log)
    print(f"expected detections: before {fig['before']:.1f}, survivors held {fig['hold']:.1f}, "
          f"re-planned as flown {fig['after']:.1f}, fresh plan {fig['fresh']:.1f}")
    assert fig["after"] >= 0.95 * fig["fresh"], fig
    assert fig["after"] > fig["hold"], fig
