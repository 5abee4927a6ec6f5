"""Recording real uploads to mock vehicles, and replaying them: the recorded ground-station
frames sent into a fresh vehicle store the same mission; a re-upload does too; a recording
killed mid-upload is read back and still replays what it holds."""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from missionplan import replay
from missionplan.vehicles.mission import build_mission
from missionplan.log.reader import read_log
from missionplan.log.writer import Recorder
from missionplan.types import VehiclePose
from missionplan import operations as ops
from sitl.mock_vehicle import MockVehicle

REPO = Path(__file__).resolve().parents[2]
HOME = (33.6405, -117.8443, 10.0)          # the mock's default home


def _mission(sysid: int, autopilot: str, yaw_deg: float = 45.0):
    pose = VehiclePose(name=f"uav{sysid}", sysid=sysid, sensor_kind="camera", cluster=0,
                       x_enu_m=0.0, y_enu_m=0.0, heading_enu_rad=0.0,
                       lat_deg=HOME[0] + 0.0004 * sysid, lon_deg=HOME[1] + 0.0003 * sysid,
                       alt_m=25.0 + sysid, yaw_deg=yaw_deg, gimbal_pitch_deg=-35.0, cost=1.0)
    return build_mission(pose, autopilot=autopilot, home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                         home_alt_m=HOME[2])


def _items(items) -> list[tuple]:
    """Items as comparable tuples (NaN, which PX4 missions carry, equal to NaN)."""
    return [tuple("nan" if isinstance(v, float) and math.isnan(v) else v
                  for v in dataclasses.astuple(it)) for it in items]


def _wait_for(predicate, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def _record_upload(path: Path, missions, vehicles):
    conns = {v.sysid: v.connection_string for v in vehicles}
    with ops.GroundStation(conns, log=path, command_line=["missionplan", "upload"]) as gs:
        results = gs.upload(missions)             # recorded: the missions, then every frame
    assert all(r.ok and r.verified for r in results), results
    return results


@pytest.mark.timeout(60)
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_recorded_frames_replayed_into_a_fresh_vehicle_store_the_same_mission(tmp_path, autopilot):
    path = tmp_path / "upload.mcap"
    mission = _mission(1, autopilot)
    with MockVehicle(1, autopilot=autopilot) as original:
        _record_upload(path, [mission], [original])
        stored = _items(original.mission)
    assert len(stored) == len(mission.items)

    log = read_log(path)
    assert log.complete
    tx = log.frames(sysid=1, direction="tx")
    rx = log.frames(sysid=1, direction="rx")
    assert [f.fields["seq"] for f in tx if f.msg_name == "MISSION_ITEM_INT"] == list(range(len(stored)))
    assert any(f.msg_name == "MISSION_ACK" and f.fields["type"] == 0 for f in rx)
    assert log.last("/vehicle/1/upload_result")["ok"] is True
    assert [a.data["type"] for a in log.vehicle_events("mission_ack", 1)][0] == 0

    with MockVehicle(1, autopilot=autopilot) as fresh:
        assert fresh.mission == []
        sent = replay.send_to(path, fresh.connection_string, direction="tx", sysid=1, speed=1.0)
        assert sent == len(tx)
        assert _wait_for(lambda: _items(fresh.mission) == stored), (fresh.mission, stored)


@pytest.mark.timeout(60)
def test_reupload_of_a_log_stores_the_same_missions_and_records_again(tmp_path):
    first = tmp_path / "first.mcap"
    missions = [_mission(1, "ardupilot"), _mission(2, "px4", yaw_deg=300.0)]
    with MockVehicle(1, autopilot="ardupilot") as a, MockVehicle(2, autopilot="px4") as b:
        _record_upload(first, missions, [a, b])
        stored = {1: _items(a.mission), 2: _items(b.mission)}
    again = tmp_path / "again.mcap"
    with MockVehicle(1, autopilot="ardupilot") as a, MockVehicle(2, autopilot="px4") as b, \
            Recorder(again, command_line=["missionplan", "replay", "--reupload"]) as rec:
        results = replay.reupload(first, {1: a.connection_string, 2: b.connection_string}, recorder=rec)
        assert [r.ok and r.verified for r in results] == [True, True], results
        assert {1: _items(a.mission), 2: _items(b.mission)} == stored
    log = read_log(again)
    assert [_items(m.items) for m in log.missions()] == [_items(m.items) for m in missions]
    assert [log.last(f"/vehicle/{s}/upload_result")["ok"] for s in (1, 2)] == [True, True]
    text = replay.summary(again)
    assert text.count("verified") == 2


# The child uploads to two vehicles; the second one's link is slow (seeded delays on mission
# messages), so the first finishes long before the second: the parent kills the child then.
CHILD = textwrap.dedent("""
    import sys, time
    from sitl.mock_vehicle import MockVehicle
    from sitl.faults import FaultConfig, MISSION_MESSAGES
    from missionplan.vehicles.mission import build_mission
    from missionplan.operations import GroundStation
    from missionplan.types import VehiclePose
    path, seed = sys.argv[1], int(sys.argv[2])
    def mission(sysid):
        pose = VehiclePose(f"uav{sysid}", sysid, "camera", 0, 0.0, 0.0, 0.0, 33.6405 + 0.0004 * sysid,
                           -117.8443 + 0.0003 * sysid, 25.0, 90.0, -35.0, 1.0)
        return build_mission(pose, autopilot="ardupilot", home_lat_deg=33.6405,
                             home_lon_deg=-117.8443, home_alt_m=10.0)
    fast = MockVehicle(1).start()
    slow = MockVehicle(2, faults=FaultConfig(seed=seed, delay_s=(0.4, 0.5),
                                             only_msgs=MISSION_MESSAGES)).start()
    gs = GroundStation({1: fast.connection_string, 2: slow.connection_string}, log=path,
                       command_line=["child"])
    ms = [mission(1), mission(2)]
    print("uploading", flush=True)
    gs.upload(ms)
    print("finished", flush=True)
    time.sleep(60)
""")


@pytest.mark.timeout(90)
def test_sigkill_mid_upload_keeps_the_finished_vehicle_and_it_still_replays(tmp_path):
    seed = 4242
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(seed)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
    try:
        assert proc.stdout.readline().strip() == "uploading", proc.stderr.read()

        def first_done() -> bool:
            try:
                return read_log(path).last("/vehicle/1/upload_result") is not None
            except Exception:
                return False

        assert _wait_for(first_done, 30), f"seed {seed}: vehicle 1 never finished"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    log = read_log(path)
    assert log.recovered and not log.complete, f"seed {seed}"
    assert log.last("/vehicle/1/upload_result")["ok"] is True
    assert log.last("/vehicle/2/upload_result") is None, f"seed {seed}: vehicle 2 finished before the kill"
    assert any(f.msg_name == "MISSION_COUNT" for f in log.frames(sysid=2, direction="tx")), \
        f"seed {seed}: vehicle 2's upload had not started"
    assert "recovered:" in replay.summary(path)

    # What was recovered of vehicle 1 is enough to do its upload again, frame by frame.
    expected = None
    with MockVehicle(1) as reference:
        with ops.GroundStation(reference.connection_string) as gs:
            gs.upload([log.missions()[0]])
        expected = _items(reference.mission)
    with MockVehicle(1) as fresh:
        replay.send_to(path, fresh.connection_string, direction="tx", sysid=1, speed=4.0)
        assert _wait_for(lambda: _items(fresh.mission) == expected), f"seed {seed}"
