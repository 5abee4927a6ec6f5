"""Our mission files read by software we did not write: pymavlink's mavwp, MAVProxy, MAVSDK.

MAVProxy runs as a real process (``python -m MAVProxy.mavproxy --non-interactive``) with
``--cmd "wp load FILE"``: it reads the file with its own loader, converts each row to
MISSION_ITEM_INT itself (``int(deg * 1e7)``, a truncation) and uploads it over UDP to a vehicle
this test plays with pymavlink on a loopback socket bound to port 0.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import random
import subprocess
import sys
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"          # pymavlink picks its dialect at import time

import pytest
from pymavlink import mavutil, mavwp

from missionplan.vehicles import mission as M
from missionplan.vehicles import missionfiles as F
from missionplan.vehicles import readback as R
from missionplan.types import MissionItem, VehiclePose

pytestmark = pytest.mark.interop
HOME = dict(home_lat_deg=33.6400000, home_lon_deg=-117.8450000, home_alt_m=12.5)


def pose(**kw) -> VehiclePose:
    base = dict(name="uav1", sysid=1, sensor_kind="camera", cluster=0, x_enu_m=48.2, y_enu_m=56.9,
                heading_enu_rad=0.3, lat_deg=33.6405123, lon_deg=-117.8443456, alt_m=30.0,
                yaw_deg=72.8112, gimbal_pitch_deg=-45.3, cost=1.5)
    base.update(kw)
    return VehiclePose(**base)


def truncation_trap(near_e7: int, seed: int = 7) -> int:
    """A degE7 value within 0.01 deg of ``near_e7`` whose 7-decimal text truncates to another int
    (about 5 % of values do; they come in runs, so candidates are drawn at random, seeded)."""
    rng = random.Random(seed)
    for _ in range(10_000):
        x = near_e7 + rng.randint(-100_000, 100_000)
        if int(float(f"{x / 1e7:.7f}") * 1e7) != x:
            return x
    raise AssertionError(f"no truncation trap near {near_e7} (seed {seed})")


TRAP_LAT_E7 = truncation_trap(336405123)
LON_E7 = -1178443456        # truncation is harmless around here: only the latitude traps


def trap_mission(autopilot: str, hold_s=None):
    return M.build_mission(pose(lat_deg=TRAP_LAT_E7 / 1e7, lon_deg=LON_E7 / 1e7), autopilot=autopilot,
                           hold_s=hold_s, **HOME)


def rows_of(mission) -> list[MissionItem]:
    """What the .waypoints file holds, row by row (PX4: a home row, then the items)."""
    return F.read_wpl(F.to_wpl(mission))


def same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


# --------------------------------------------------------------------------- pymavlink mavwp


@pytest.mark.parametrize("autopilot", M.AUTOPILOTS)
@pytest.mark.parametrize("hold_s", [None, 20.0])
def test_mavwp_loads_our_waypoints_to_the_same_items(autopilot, hold_s, tmp_path):
    mission = trap_mission(autopilot, hold_s)
    path = F.write_exports([mission], tmp_path)[0]
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(rows_of(mission))
    expected = rows_of(mission)
    if autopilot == "ardupilot":
        assert [(r.seq, r.command) for r in expected] == [(it.seq, it.command) for it in mission.items]
    else:
        assert [r.command for r in expected[1:]] == [it.command for it in mission.items]
    for w, r in zip(loader.wpoints, expected):
        assert (w.seq, w.current, w.frame, w.command, w.autocontinue) == (r.seq, r.current, r.frame, r.command,
                                                                         r.autocontinue), r
        for k in ("param1", "param2", "param3", "param4", "z"):
            assert same(getattr(w, k), getattr(r, k)), (r.seq, k)
        if M.has_location(w.command):
            # both rounding and truncating conversions of mavwp's float degrees give our integers
            assert (round(w.x * 1e7), round(w.y * 1e7)) == (r.x, r.y)
            assert (int(w.x * 1e7), int(w.y * 1e7)) == (r.x, r.y)
        else:
            assert (w.x, w.y) == (r.x, r.y)


def test_we_read_waypoints_that_mavwp_saved(tmp_path):
    mission = trap_mission("ardupilot", 20.0)
    loader = mavwp.MAVWPLoader()
    loader.load(str(F.write_exports([mission], tmp_path)[0]))
    saved = tmp_path / "saved.waypoints"
    loader.save(str(saved))                       # pymavlink writes "%f": 6 decimals
    items = F.read_wpl(saved.read_text(), str(saved))
    assert len(items) == len(mission.items)
    for got, want in zip(items, mission.items):
        assert (got.seq, got.frame, got.command, got.current, got.autocontinue) == (
            want.seq, want.frame, want.command, want.current, want.autocontinue)
        assert abs(got.x - want.x) <= 5 and abs(got.y - want.y) <= 5      # 1e-6 deg text
        assert abs(got.z - want.z) <= 1e-6 and abs(got.param1 - want.param1) <= 1e-6
    assert R.compare_readback(mission.items, items, "ardupilot") is not None   # 6 decimals lose the cm


# --------------------------------------------------------------------------- MAVProxy


def mavproxy_upload(path: Path, workdir: Path, timeout_s: float = 30.0) -> list:
    """Run MAVProxy's ``wp load`` on ``path``; return the MISSION_ITEM_INTs it uploaded to us."""
    pytest.importorskip("MAVProxy", reason="MAVProxy is not installed (pip install mavproxy)")
    vehicle = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
    port = vehicle.port.getsockname()[1]
    log = workdir / f"mavproxy-{path.stem}.log"
    env = dict(os.environ, HOME=str(workdir))      # no user start-up scripts
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpout:127.0.0.1:{port}",
             "--non-interactive", "--no-state", "--default-modules=wp", "--target-system=1",
             "--target-component=1", f"--cmd=wp load {path}"],
            stdout=out, stderr=subprocess.STDOUT, cwd=workdir, env=env)
    items: dict[int, object] = {}
    count = None
    peer = None
    deadline = time.monotonic() + timeout_s
    last_heartbeat = 0.0
    try:
        while time.monotonic() < deadline:
            now = time.monotonic()
            if vehicle.clients and now - last_heartbeat > 0.5:
                vehicle.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR,
                                           mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
                last_heartbeat = now
            msg = vehicle.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "MISSION_COUNT" and msg.mission_type == 0:
                count, peer = msg.count, (msg.get_srcSystem(), msg.get_srcComponent())
                items.clear()
                vehicle.mav.mission_request_int_send(peer[0], peer[1], 0, 0)
            elif kind == "MISSION_ITEM":
                pytest.fail("MAVProxy sent the legacy float MISSION_ITEM")
            elif kind == "MISSION_ITEM_INT" and count is not None and msg.seq == len(items):
                items[msg.seq] = msg
                if len(items) < count:
                    vehicle.mav.mission_request_int_send(peer[0], peer[1], len(items), 0)
                else:
                    vehicle.mav.mission_ack_send(peer[0], peer[1], 0, 0)
                    break
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        vehicle.close()
    assert count is not None and len(items) == count, \
        f"MAVProxy uploaded {len(items)} of {count} items; its output:\n{log.read_text()[-2000:]}"
    return [items[i] for i in range(count)]


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("autopilot", M.AUTOPILOTS)
def test_mavproxy_uploads_our_waypoints_exactly(autopilot, tmp_path):
    mission = trap_mission(autopilot, 20.0)
    path = F.write_exports([mission], tmp_path)[0]
    sent = mavproxy_upload(path, tmp_path)
    expected = rows_of(mission)
    assert len(sent) == len(expected)
    for msg, r in zip(sent, expected):
        assert (msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.x, msg.y) == (
            r.seq, r.frame, r.command, r.current, r.autocontinue, r.x, r.y), M.describe_item(r)
        for k in ("param1", "param2", "param3", "param4", "z"):
            a, b = float(getattr(msg, k)), float(getattr(r, k))
            assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-5 * max(1.0, abs(b)), (r.seq, k)
    received = [MissionItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                            m.param3, m.param4, m.x, m.y, m.z, m.mission_type) for m in sent]
    if autopilot == "px4":
        received = [MissionItem(**{**{f: getattr(it, f) for f in MissionItem.__dataclass_fields__},
                                   "seq": it.seq - 1}) for it in received[1:]]
    assert R.compare_readback(mission.items, received, autopilot) is None


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_mavproxy_truncates_plain_seven_decimal_coordinates(tmp_path):
    """Why the files carry a quarter-unit bias: without it MAVProxy lands 1e-7 deg off."""
    mission = trap_mission("ardupilot")
    lines = F.to_wpl(mission).splitlines()
    for i, it in enumerate(mission.items, start=1):
        if M.has_location(it.command) and (it.x or it.y):
            f = lines[i].split("\t")
            f[8], f[9] = f"{it.x / 1e7:.7f}", f"{it.y / 1e7:.7f}"
            lines[i] = "\t".join(f)
    plain = tmp_path / "plain.waypoints"
    plain.write_text("\n".join(lines) + "\n")
    assert F.read_wpl(plain.read_text())[2].x == TRAP_LAT_E7            # rounding readers are fine
    sent = mavproxy_upload(plain, tmp_path)
    assert sent[2].x == TRAP_LAT_E7 - 1 and sent[2].y == LON_E7


# --------------------------------------------------------------------------- MAVSDK importers


@contextlib.contextmanager
def mavsdk_mission_raw(autopilot: str, timeout_s: float = 10.0):
    """MAVSDK's MissionRaw plugin for a vehicle of the given autopilot, over loopback UDP.

    MAVSDK's importers need a discovered system (the ArduPilot variants insert a home item),
    so the test plays a vehicle that sends HEARTBEATs from a socket bound to port 0.
    """
    pytest.importorskip("mavsdk", reason="mavsdk is not installed (pip install mavsdk)")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw.mission_raw import MissionRaw

    vehicle = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
    port = vehicle.port.getsockname()[1]
    ap_id = (mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA if autopilot == "ardupilot"
             else mavutil.mavlink.MAV_AUTOPILOT_PX4)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        deadline = time.monotonic() + timeout_s
        systems = []
        beats = 0
        while time.monotonic() < deadline and (not systems or beats < 5):
            vehicle.recv_match(blocking=True, timeout=0.1)
            if vehicle.clients:
                vehicle.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, ap_id, 0, 0, 3)
                beats += 1
            systems = sdk.get_systems()
        assert systems, f"MAVSDK did not discover the test vehicle on port {port} within {timeout_s} s"
        yield MissionRaw(systems[0])
    finally:
        sdk.destroy()
        vehicle.close()


def as_items(raw_items) -> list[MissionItem]:
    return [MissionItem(i.seq, i.frame, i.command, i.current, i.autocontinue, i.param1, i.param2, i.param3,
                        i.param4, i.x, i.y, i.z, i.mission_type) for i in raw_items]


def assert_same_rows(got: list[MissionItem], want: list[MissionItem]):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert (g.seq, g.frame, g.command, g.autocontinue, g.x, g.y, g.mission_type) == (
            w.seq, w.frame, w.command, w.autocontinue, w.x, w.y, w.mission_type), M.describe_item(w)
        for k in ("param1", "param2", "param3", "param4", "z"):
            a, b = float(getattr(g, k)), float(getattr(w, k))
            assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-5 * max(1.0, abs(b)), (w.seq, k)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("autopilot", M.AUTOPILOTS)
def test_mavsdk_qgc_importer_reads_our_plan_to_the_same_items(autopilot, tmp_path):
    mission = trap_mission(autopilot, 20.0)
    plan_path = F.write_exports([mission], tmp_path)[1]
    with mavsdk_mission_raw(autopilot) as mission_raw:
        imported = as_items(mission_raw.import_qgroundcontrol_mission(str(plan_path)).mission_items)
    assert R.compare_readback(mission.items, imported, autopilot) is None
    if autopilot == "ardupilot":
        # MAVSDK rebuilds seq 0 from plannedHomePosition (frame GLOBAL_INT, not current)
        home = imported[0]
        assert (home.command, home.frame, home.x, home.y, home.z) == (16, 5, *[mission.items[0].x,
                                                                          mission.items[0].y], 12.5)
        assert_same_rows([dataclasses.replace(i, current=0) for i in imported[1:]],
                         [dataclasses.replace(i, current=0) for i in mission.items[1:]])
    else:
        assert_same_rows(imported, list(mission.items))
        assert [i.current for i in imported] == [it.current for it in mission.items]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("autopilot", M.AUTOPILOTS)
def test_mavsdk_mission_planner_importer_reads_our_waypoint_rows(autopilot, tmp_path):
    """MAVSDK takes every WPL row as an item (row 0 too), unlike QGroundControl and Mission
    Planner, which take row 0 as home; for ArduPilot it then prepends a copy of row 0 as home.
    The rows themselves come through exactly."""
    mission = trap_mission(autopilot, 20.0)
    wpl_path = F.write_exports([mission], tmp_path)[0]
    with mavsdk_mission_raw(autopilot) as mission_raw:
        imported = as_items(mission_raw.import_mission_planner_mission(str(wpl_path)).mission_items)
    rows = rows_of(mission)
    if autopilot == "ardupilot":
        assert (imported[0].x, imported[0].y, imported[0].z) == (rows[0].x, rows[0].y, rows[0].z)
        imported = [dataclasses.replace(i, seq=i.seq - 1) for i in imported[1:]]
    assert_same_rows(imported, rows)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("autopilot", M.AUTOPILOTS)
def test_mavsdk_qgc_importer_reads_our_fence_and_rally_points(autopilot, tmp_path):
    """The .plan's geoFence and rallyPoints, read by MAVSDK's import_qgroundcontrol_mission,
    are our fence and rally items (it orders polygons before circles, as we emit them)."""
    from missionplan.demo import demo_airspace
    from missionplan.planning.airspace import parse_airspace
    from missionplan.vehicles.fence import fence_items, rally_items

    spec = parse_airspace(demo_airspace(), "zones.geojson")
    mission = dataclasses.replace(trap_mission(autopilot, 20.0), fence=fence_items(spec),
                                  rally=rally_items(spec, autopilot))
    plan_path = F.write_exports([mission], tmp_path)[1]
    with mavsdk_mission_raw(autopilot) as mission_raw:
        data = mission_raw.import_qgroundcontrol_mission(str(plan_path))
    fence, rally = as_items(data.geofence_items), as_items(data.rally_items)
    assert len(fence) == 13 and len(rally) == 2
    for got, want in ((fence, mission.fence), (rally, mission.rally)):      # MAVSDK leaves autocontinue 0
        assert_same_rows([dataclasses.replace(i, current=0, autocontinue=0) for i in got],
                         [dataclasses.replace(i, current=0, autocontinue=0) for i in want])
    # the mission itself is unchanged by carrying them
    assert R.compare_readback(mission.items, as_items(data.mission_items), autopilot) is None
