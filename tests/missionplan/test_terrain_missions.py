"""Missions that fly terrain and the ground station that serves it: terrain-frame (ArduPilot) and
AMSL (PX4) items, the terrain server on a fake clock (checked against MAVProxy's point geometry
and against our simulated vehicle's own terrain database), the flight waiting for terrain, and a
simulated flight over the demo DEM judged against the DEM."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from missionplan.errors import InputError
from missionplan.types import VehiclePose
from missionplan.vehicles.flight import FlightSettings, Flyer
from missionplan.vehicles.mission import build_mission
from missionplan.vehicles.terrain_server import (TerrainServer, TerrainSource, ardupilot_terrain_alt_m,
                                                 grid_point_latlon)

HOME = (33.6590, -117.8495)
POSE = VehiclePose(name="uav1", sysid=1, sensor_kind="camera", cluster=0, x_enu_m=200.0, y_enu_m=-150.0,
                   heading_enu_rad=0.0, lat_deg=33.65765, lon_deg=-117.84734, alt_m=64.5, yaw_deg=90.0,
                   gimbal_pitch_deg=-40.0, cost=1.0, agl_m=15.0, ground_amsl_m=633.5,
                   altitude_reference="ground")
HOME_AMSL = 584.0


def hill(lat, lon):
    """A 60 m hill 250 m south-east of home on 584 m ground (heights AMSL)."""
    lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
    north = (lat - 33.6570) * 111_195.0
    east = (lon + 117.8475) * 111_195.0 * math.cos(math.radians(33.658))
    return 584.0 + 60.0 * np.exp(-0.5 * (north ** 2 + east ** 2) / 70.0 ** 2)


SOURCE = TerrainSource(hill, "hill")


# --------------------------------------------------------------------------- mission items


def test_ardupilot_terrain_frame_and_px4_amsl_items():
    ap = build_mission(POSE, autopilot="ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                       home_alt_m=HOME_AMSL, altitude_frame="terrain")
    nav = [it for it in ap.items if it.command in (16, 17) and it.seq > 0]
    assert [it.frame for it in nav] == [10, 10] and all(it.z == 15.0 for it in nav)
    takeoff = next(it for it in ap.items if it.command == 22)
    assert takeoff.frame == 3 and takeoff.z == pytest.approx(64.5)
    px4 = build_mission(POSE, autopilot="px4", home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                        home_alt_m=HOME_AMSL, altitude_frame="amsl")
    located = [it for it in px4.items if it.command in (16, 17, 22)]
    assert [it.frame for it in located] == [0, 0, 0]
    assert [it.z for it in located][1:] == [pytest.approx(HOME_AMSL + 64.5)] * 2
    with pytest.raises(InputError, match="PX4 refuses terrain-relative"):
        build_mission(POSE, autopilot="px4", home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                      altitude_frame="terrain")
    flat = dataclasses.replace(POSE, agl_m=None)
    with pytest.raises(InputError, match="needs a plan made over a DEM"):
        build_mission(flat, autopilot="ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                      altitude_frame="terrain")


def test_a_climb_first_goes_into_the_takeoff():
    pose = dataclasses.replace(POSE, transit_alt_m=90.0)
    m = build_mission(pose, autopilot="ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                      altitude_frame="terrain")
    assert next(it for it in m.items if it.command == 22).z == 90.0


def test_the_mission_policy_picks_terrain_on_ardupilot_and_amsl_on_px4():
    from missionplan.operations import MissionPolicy

    p = MissionPolicy()
    assert p.frame_for(POSE, "ardupilot") == "terrain" and p.frame_for(POSE, "px4") == "amsl"
    assert p.frame_for(dataclasses.replace(POSE, agl_m=None), "ardupilot") == "relative"
    assert MissionPolicy(altitude_frame="amsl").frame_for(POSE, "ardupilot") == "amsl"
    assert MissionPolicy.from_plan({"missions": {"altitude_frame": "relative"}}).frame_for(POSE, "px4") == "relative"


def test_a_plan_over_a_dem_finds_its_dem_or_says_to_give_it(tmp_path):
    pytest.importorskip("rasterio")
    from missionplan.demo import write_demo_dem
    from missionplan.operations import plan_terrain
    from missionplan.planning.terrain import open_dem

    path = tmp_path / "dem.tif"
    write_demo_dem(path)
    rec = {"inputs": {"terrain": {"file": str(path), "sha256": open_dem(path).info.sha256}}}
    assert plan_terrain(rec, where="p.json").label == str(path)
    assert plan_terrain({"inputs": {}}, where="p.json", required=True) is None        # a flat plan
    changed = {"inputs": {"terrain": {"file": str(path), "sha256": "0" * 64}}}
    with pytest.raises(InputError, match=r"p.json: the plan was made over the DEM .* give --terrain DEM"):
        plan_terrain(changed, where="p.json", required=True)
    assert plan_terrain(changed, where="p.json") is None
    assert plan_terrain(changed, path, where="p.json").label == str(path)              # --terrain wins


# --------------------------------------------------------------------------- where the points are


def test_each_served_point_is_where_the_vehicle_reads_it():
    """Against our simulated vehicle's own AP_Terrain geometry (written apart): the location of
    point i of block b is exactly grid point (4 (b // 8) + i // 4, 4 (b % 8) + i % 4) of its grid."""
    from sitl.terrain_client import TerrainClient

    client = TerrainClient(100)
    lat_e7, lon_e7 = client.grid_info(round(HOME[0] * 1e7), round(HOME[1] * 1e7))[:2]
    for bit in (0, 7, 9, 31, 48, 55):
        for i in range(16):
            lat, lon = grid_point_latlon(lat_e7, lon_e7, 100, bit, i)
            clat, clon, ix, iy, fx, fy = client.grid_info(round(lat * 1e7), round(lon * 1e7))
            x, y = 4 * (bit // 8) + i // 4, 4 * (bit % 8) + i % 4
            # the point lies on its grid node (to 1e-7 degree rounding), in this grid or, on the
            # one-block overlap, at the next grid's first row/column
            assert min(fx, 1 - fx) < 1e-3 and min(fy, 1 - fy) < 1e-3, (bit, i, fx, fy)
            if (clat, clon) == (lat_e7, lon_e7):
                assert (ix + round(fx), iy + round(fy)) == (x, y), (bit, i, ix, iy)


def test_grid_points_against_mavproxys_terrain_module():
    """MAVProxy offsets along rhumb lines from the request's corner; ArduPilot measures east from
    the whole-degree meridian at the mid-latitude. Corners and latitudes agree; the longitudes
    differ by about cos(lat) / cos(mid-latitude) - 1 of the offset (0.4 % here, 33.6 N: up to
    11.5 m at a request's far corner)."""
    mp_util = pytest.importorskip("MAVProxy.modules.lib.mp_util")
    from sitl.terrain_client import TerrainClient

    client = TerrainClient(100)
    lat_e7, lon_e7 = client.grid_info(round(HOME[0] * 1e7), round(HOME[1] * 1e7))[:2]
    for bit in (0, 7, 9, 31, 48, 55):
        blat, blon = mp_util.gps_offset(lat_e7 * 1e-7, lon_e7 * 1e-7, east=400 * (bit % 8), north=400 * (bit // 8))
        for i in range(16):
            east = 400 * (bit % 8) + 100 * (i % 4)
            north = 400 * (bit // 8) + 100 * (i // 4)
            want = mp_util.gps_offset(blat, blon, east=100 * (i % 4), north=100 * (i // 4))
            got = grid_point_latlon(lat_e7, lon_e7, 100, bit, i)
            assert abs(got[0] - want[0]) * 111_195.0 < 0.05
            off = mp_util.gps_distance(want[0], want[1], got[0], got[1])
            assert off <= 0.005 * math.hypot(east, north) + 0.05, (bit, i, off)


def serve_until_complete(client, source, spacing=100):
    """Fill a simulated vehicle's terrain database from the source, request by request."""
    for _ in range(20):
        req = client.request()
        if req is None:
            return
        mask, lat, lon, sp = req
        for bit in range(56):
            if mask >> bit & 1:
                data = source.block(lat, lon, sp, bit)
                assert data is not None
                client.on_data(lat, lon, sp, bit, data)
    raise AssertionError("the vehicle kept asking")


def test_a_terrain_item_puts_an_ardupilot_vehicle_at_the_planned_amsl():
    from sitl.terrain_client import TerrainClient

    client = TerrainClient(100)
    client.want(*HOME)
    client.want(POSE.lat_deg, POSE.lon_deg)
    serve_until_complete(client, SOURCE)
    home_alt = float(hill(*HOME))
    g = float(hill(POSE.lat_deg, POSE.lon_deg))
    pose = dataclasses.replace(POSE, alt_m=g + 15.0 - home_alt, agl_m=15.0, ground_amsl_m=g)
    z = ardupilot_terrain_alt_m(SOURCE, pose, *HOME)
    # the vehicle's side: its terrain height at the item, corrected to its home altitude
    ground = client.height_amsl(pose.lat_deg, pose.lon_deg) + client.reference_offset_m(*HOME, home_alt)
    assert ground + z == pytest.approx(g + 15.0, abs=0.05)
    # flown at the plain AGL, the 100 m grid's error on the hill would be in the altitude
    assert abs(ground + pose.agl_m - (g + 15.0)) > 1.0


# --------------------------------------------------------------------------- the server


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_the_terrain_server_answers_each_set_bit_once_at_its_rate():
    clock, sent = Clock(), []
    done = {"flag": False}
    srv = TerrainServer(1, SOURCE, now=clock, send=lambda n, f: sent.append((n, dict(f))),
                        done_when=lambda: done["flag"], rate_hz=10.0)
    srv.tick()
    asked = sorted(int(f["param1"]) for n, f in sent if n == "COMMAND_LONG")
    assert asked == [133, 136]
    sent.clear()
    lat, lon = 336_000_000, -1_178_600_000
    mask = (1 << 0) | (1 << 9) | (1 << 55)
    srv.handle("TERRAIN_REQUEST", {"lat": lat, "lon": lon, "grid_spacing": 100, "mask": mask})
    srv.tick()
    assert [f["gridbit"] for n, f in sent] == [0]            # one now ...
    clock.t += 0.05
    srv.tick()
    assert len(sent) == 1                                   # ... none before 1 / rate_hz
    clock.t += 0.06
    srv.tick()
    clock.t += 1.0
    srv.tick()
    bits = [f["gridbit"] for n, f in sent]
    assert bits == [0, 9, 55]
    for n, f in sent:
        assert n == "TERRAIN_DATA" and (f["lat"], f["lon"], f["grid_spacing"]) == (lat, lon, 100)
        pts = [grid_point_latlon(lat, lon, 100, f["gridbit"], i) for i in range(16)]
        want = np.round(hill([p[0] for p in pts], [p[1] for p in pts]))
        assert f["data"] == [int(v) for v in want]
    # a new request replaces the one being served
    sent.clear()
    srv.handle("TERRAIN_REQUEST", {"lat": lat, "lon": lon, "grid_spacing": 100, "mask": 1 << 3 | 1 << 4})
    srv.handle("TERRAIN_REQUEST", {"lat": lat, "lon": lon, "grid_spacing": 100, "mask": 1 << 5})
    clock.t += 1.0
    srv.tick()
    assert [f["gridbit"] for _, f in sent] == [5]
    # asked again for a block sent a moment ago: not yet (the vehicle may not have read it)
    sent.clear()
    srv.handle("TERRAIN_REQUEST", {"lat": lat, "lon": lon, "grid_spacing": 100, "mask": 1 << 5 | 1 << 6})
    clock.t += 0.5
    srv.tick()
    assert [f["gridbit"] for _, f in sent] == [6]
    srv.handle("TERRAIN_REPORT", {"pending": 0, "loaded": 56, "spacing": 100, "terrain_height": 600.0,
                                  "current_height": 15.0, "lat": lat, "lon": lon})
    assert srv.status.ready and "0 blocks pending, 56 loaded" in srv.status.text()
    assert not srv.done
    done["flag"] = True
    assert srv.done


def test_requests_faster_than_a_grid_goes_out_still_get_every_block():
    """A vehicle at a speed-up asks for its missing blocks every 0.2 s and holds a block only
    0.6 s after it was sent (the link, its loop): at 50 blocks a second every one of the 56 still
    arrives, each sent once (answered from its first missing bit, a request repeats the blocks
    in flight and the last ones starve)."""
    clock, sent = Clock(), []
    srv = TerrainServer(1, SOURCE, now=clock, rate_hz=50.0,
                        send=lambda n, f: sent.append((clock.t, f["gridbit"])) if n == "TERRAIN_DATA" else None)
    lat, lon = 336_000_000, -1_178_600_000
    for _ in range(15):                         # 3 s
        held = {bit for t, bit in sent if clock.t - t >= 0.6}
        mask = sum(1 << b for b in range(56) if b not in held)
        srv.handle("TERRAIN_REQUEST", {"lat": lat, "lon": lon, "grid_spacing": 100, "mask": mask})
        for _ in range(10):
            clock.t += 0.02
            srv.tick()
    assert {bit for _, bit in sent} == set(range(56))
    assert len(sent) == 56


def test_a_grounded_vehicle_far_off_its_terrain_is_reported():
    clock, sent = Clock(), []
    srv = TerrainServer(1, SOURCE, now=clock, send=lambda n, f: sent.append((n, f)))
    srv.handle("HEARTBEAT", {"base_mode": 1, "autopilot": 3})
    report = {"pending": 0, "loaded": 336, "spacing": 100, "terrain_height": 634.0, "lat": 0, "lon": 0}
    srv.handle("TERRAIN_REPORT", {**report, "current_height": 0.4})
    assert srv.status.home_off_m is None and "WARNING" not in srv.status.text()
    srv.handle("TERRAIN_REPORT", {**report, "current_height": -603.9})      # measured on ArduCopter
    assert srv.status.home_off_m == pytest.approx(-603.9) and "home altitude does not match" in srv.status.text()
    srv.handle("HEARTBEAT", {"base_mode": 129, "autopilot": 3})           # flying: no check
    srv.handle("TERRAIN_REPORT", {**report, "current_height": 15.0})
    assert srv.status.home_off_m == pytest.approx(-603.9)


def test_blocks_the_dem_does_not_cover_are_counted_not_sent():
    clock, sent = Clock(), []
    gap = TerrainSource(lambda lat, lon: np.where(np.asarray(lon) > -117.85, np.nan, 500.0), "half")
    srv = TerrainServer(1, gap, now=clock, send=lambda n, f: sent.append((n, f)), rate_hz=1000.0)
    srv.handle("TERRAIN_REQUEST", {"lat": 336_000_000, "lon": -1_178_700_000, "grid_spacing": 100,
                                   "mask": (1 << 56) - 1})
    for _ in range(100):
        clock.t += 0.1
        srv.tick()
    data = [f for n, f in sent if n == "TERRAIN_DATA"]
    assert 0 < len(data) < 56 and srv.status.blocks_unavailable == 56 - len(data)


class TerrainHarness:
    """A flyer of a terrain-relative mission (home 584 m AMSL) on a fake clock."""

    def __init__(self):
        self.clock, self.sent, self.status = Clock(), [], []
        self.mission = build_mission(POSE, autopilot="ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                                     home_alt_m=HOME_AMSL, altitude_frame="terrain")
        self.fl = Flyer(POSE, self.mission, now=self.clock, send=lambda n, f: self.sent.append((n, dict(f))),
                        settings=FlightSettings(), progress=lambda k, t: self.status.append(t))
        self.boot = 10.0

    def step(self, report=None, home_alt_m=HOME_AMSL):
        self.clock.t += 0.5
        self.boot += 2.5
        fl = self.fl
        fl.handle("SYSTEM_TIME", {"time_boot_ms": int(self.boot * 1000)})
        fl.handle("HEARTBEAT", {"autopilot": 3, "base_mode": 1, "custom_mode": 4, "type": 2})
        fl.handle("HOME_POSITION", {"latitude": round(HOME[0] * 1e7), "longitude": round(HOME[1] * 1e7),
                                    "altitude": round(home_alt_m * 1000)})
        if report is not None:
            fl.handle("TERRAIN_REPORT", {"pending": report[0], "loaded": report[1]})
        fl.tick()

    def arms(self):
        return [f for n, f in self.sent if n == "COMMAND_LONG" and f["command"] == 400]


def test_a_terrain_mission_waits_for_the_terrain_before_arming():
    h = TerrainHarness()
    for _ in range(6):
        h.step((12, 0))
    assert not h.arms() and "terrain: 12 blocks pending, 0 loaded" in h.status[-1]
    h.step((0, 56))
    h.step((0, 56))
    assert h.arms()


def test_a_vehicle_whose_home_altitude_is_off_the_ground_is_not_armed():
    # measured on ArduCopter: home given as 30 m AMSL under terrain served at 634 m
    h = TerrainHarness()
    for _ in range(4):
        h.step((0, 56), home_alt_m=30.0)
    r = h.fl.result
    assert r is not None and not r.ok and not h.arms()
    assert "home altitude 30.0 m AMSL is -554.0 m off the plan's home ground 584.0 m AMSL" in r.error


# --------------------------------------------------------------------------- end to end (simulated)


@pytest.mark.timeout(240)
def test_a_simulated_fleet_flies_the_terrain_plan_to_its_agl(tmp_path):
    pytest.importorskip("rasterio")
    from missionplan import operations as ops
    from missionplan.demo import write_demo_dem
    from missionplan.planning.terrain import open_dem
    from missionplan.types import Deployment, GeoOrigin

    dem = open_dem(write_demo_dem(tmp_path / "dem.tif") and tmp_path / "dem.tif")
    home_alt = float(dem.height_amsl_m(*HOME)[0])
    # two poses: one on the hill's flank, one on flat ground
    poses = []
    for k, (lat, lon, agl) in enumerate([(33.65765, -117.84734, 15.0), (33.6600, -117.8510, 30.0)], start=1):
        g = float(dem.height_amsl_m(lat, lon)[0])
        poses.append(dataclasses.replace(POSE, name=f"uav{k}", sysid=k, lat_deg=lat, lon_deg=lon,
                                         alt_m=g + agl - home_alt, agl_m=agl, ground_amsl_m=g))
    dep = Deployment(origin=GeoOrigin(HOME[0], HOME[1], home_alt), home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                     poses=tuple(poses), idle=(), coverage_fraction=0.0, expected_detections=0.0, total_cost=0.0)
    source = TerrainSource(dem.height_amsl_m, "demo")
    report = ops.fly_simulated(dep, policy=ops.MissionPolicy(terrain=source), speedup=20.0,
                               settings=ops.FlightSettings(timeout_s=120.0, ready_timeout_s=200.0))
    assert report.ok, [f.error for f in report.flights]
    assert all(it.frame == 10 for m in report.missions for it in m.items if it.command in (16, 17) and it.seq)
    for p in poses:
        st = report.terrain[p.name]
        assert st.pending == 0 and st.loaded >= 56 and st.blocks_sent >= 56
        assert st.agl_m == pytest.approx(p.agl_m, abs=0.5), (p.name, st)
