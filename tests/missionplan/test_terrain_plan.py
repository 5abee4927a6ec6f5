"""Plans over a DEM: on the synthetic demo terrain (a 60 m hill under the dense crowd), poses
stand at their altitude above the ground, the terrain-aware plan beats the flat one judged on
the terrain, ridges hide targets, and plan.json carries the ground."""

from __future__ import annotations

import json

import numpy as np
import pytest

from missionplan import geo
from missionplan.demo import DEMO_HILL_ENU_M, DEMO_ORIGIN, demo_ground_amsl_m, demo_targets_enu, write_demo_dem
from missionplan.errors import InfeasibleError, InputError
from missionplan.planning.deployment import coverage
from missionplan.planning.fleet import DEFAULT_CAMERA, parse_fleet
from missionplan.planning.pipeline import plan, write_outputs
from missionplan.planning.planfile import read_plan
from missionplan.planning.terrain import open_dem
from missionplan.types import Targets

pytest.importorskip("rasterio")


def scenario(keep=np.r_[550:750, 850:1000]):
    """The dense crowd (on the hill) and the ring of the demo targets, about DEMO_ORIGIN."""
    xy = demo_targets_enu(0)[keep]
    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, xy)
    return Targets(lat, lon, np.ones(len(xy)), tuple(f"t{i}" for i in range(len(xy))), "scenario")


def fleet(reference="ground", altitudes=(20.0, 40.0)):
    return parse_fleet({"home": {"lat": DEMO_ORIGIN.lat_deg, "lon": DEMO_ORIGIN.lon_deg},
                        "altitude_reference": reference,
                        "vehicle": [{"name": f"v{i + 1}", "sysid": i + 1, "altitude_m": a,
                                     "camera": dict(DEFAULT_CAMERA)} for i, a in enumerate(altitudes)]})


@pytest.fixture(scope="module")
def dem(tmp_path_factory):
    path = tmp_path_factory.mktemp("dem") / "demo_dem.tif"
    write_demo_dem(path)
    return open_dem(path)


@pytest.fixture(scope="module")
def plans(dem):
    t, f = scenario(), fleet()
    flat = plan(t, f, seed=0, objective="detections", workers=1)
    aware = plan(t, f, seed=0, objective="detections", workers=1, terrain=dem)
    return flat, aware


def judged(result, ground, reference):
    by = {v.name: v for v in result.fleet.vehicles}
    poses = result.deployment.poses
    return coverage(result.local, [by[p.name].sensor for p in poses],
                    [(p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in poses], ground=ground,
                    references=[reference] * len(poses))[1]


def test_every_pose_stands_at_its_altitude_above_the_ground_within_half_a_metre(plans):
    _, aware = plans
    dep = aware.deployment
    assert dep.origin.alt_m == pytest.approx(float(demo_ground_amsl_m([[0.0, 0.0]])[0]), abs=0.3)
    wanted = {v.name: v.altitude_m for v in aware.fleet.vehicles}
    on_hill = 0
    for p in dep.poses:
        # independent: the hill's formula at the pose's lat/lon, against the pose's AMSL
        xy = geo.to_enu_xy(DEMO_ORIGIN, p.lat_deg, p.lon_deg)
        ground = float(demo_ground_amsl_m(xy)[0])
        assert dep.origin.alt_m + p.alt_m - ground == pytest.approx(wanted[p.name], abs=0.5), p
        assert p.agl_m == pytest.approx(wanted[p.name]) and p.ground_amsl_m == pytest.approx(ground, abs=0.5)
        on_hill += ground > 600.0
    assert on_hill >= 1          # the hill is under one of them


def test_the_terrain_aware_plan_beats_the_flat_plan_judged_on_the_terrain(plans):
    flat, aware = plans
    g = aware.ground
    as_written = judged(flat, g, "home")      # today's missions: altitudes above home
    at_agl = judged(flat, g, "ground")        # the same poses flown above the ground
    mine = judged(aware, g, "ground")
    assert mine == pytest.approx(aware.deployment.expected_detections)
    assert mine > at_agl > as_written, (mine, at_agl, as_written)
    assert mine > 1.05 * at_agl


def test_plan_json_gives_each_pose_its_ground_agl_amsl_and_transit(plans, tmp_path):
    _, aware = plans
    write_outputs(aware, tmp_path / "out", picture=False)
    doc = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert doc["terrain"]["kind"] == "geotiff" and "EGM96" in doc["terrain"]["vertical_datum"]
    assert doc["inputs"]["terrain"]["sha256"] == doc["terrain"]["sha256"]
    for v in doc["vehicles"]:
        assert v["amsl_m"] == pytest.approx(doc["origin"]["alt_m"] + v["alt_m"])
        assert v["amsl_m"] - v["ground_amsl_m"] == pytest.approx(v["agl_m"])
        assert v["terrain_transit"]["clearance_m"] >= v["terrain_transit"]["margin_m"] - 1e-6
    _, dep = read_plan(tmp_path / "out" / "plan.json")
    assert [p.agl_m for p in dep.poses] == [p.agl_m for p in aware.deployment.poses]
    assert [p.ground_amsl_m for p in dep.poses] == [p.ground_amsl_m for p in aware.deployment.poses]


def test_a_vehicle_flying_above_home_over_the_hill_is_refused(dem):
    # the earth-mover pose of the crowd is on the hill: 15 m above home is under its surface
    t = scenario(np.r_[550:750])
    with pytest.raises(InfeasibleError, match=r"above the ground at its pose"):
        plan(t, fleet("home", (15.0,)), seed=0, objective="emd", workers=1, terrain=dem)


def test_targets_outside_the_dem_are_named(dem):
    xy = np.vstack([demo_targets_enu(0)[550:600], [[9000.0, 0.0]]])
    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, xy)
    t = Targets(lat, lon, np.ones(len(xy)), tuple(f"t{i}" for i in range(len(xy))), "far.csv")
    with pytest.raises(InputError, match=r"target t50 at .* is outside the DEM's coverage"):
        plan(t, fleet(), seed=0, workers=1, terrain=dem)


def test_no_data_under_a_target_is_named(tmp_path):
    import rasterio
    from rasterio.transform import from_origin

    # a geographic DEM with a hole over the crowd
    step = 10.0 / 111_000.0
    n = 300
    west, north = DEMO_ORIGIN.lon_deg - n / 2 * step, DEMO_ORIGIN.lat_deg + n / 2 * step
    z = np.full((n, n), 584.0, dtype="float32")
    lat_c, lon_c = geo.from_enu_ground(DEMO_ORIGIN, [DEMO_HILL_ENU_M])
    r = int((north - lat_c[0]) / step)
    c = int((lon_c[0] - west) / step)
    z[r - 20:r + 20, c - 20:c + 20] = -9999.0
    path = tmp_path / "holes.tif"
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1, dtype="float32",
                       crs="EPSG:4326", transform=from_origin(west, north, step, step), nodata=-9999.0) as ds:
        ds.write(z, 1)
    with pytest.raises(InputError, match=r"holes.tif: target t\d+ at .* is over no-data in the DEM"):
        plan(scenario(np.r_[550:750]), fleet(), seed=0, workers=1, terrain=open_dem(path))


def test_a_target_behind_a_ridge_is_not_counted(tmp_path):
    import rasterio
    from rasterio.transform import from_origin

    from missionplan.planning.objective import expected_detections
    from sensors import CameraModel

    # flat ground with a 40 m ridge running north-south 60 m east of home
    step = 2.0 / 111_000.0
    n = 400
    west, north = DEMO_ORIGIN.lon_deg - n / 2 * step, DEMO_ORIGIN.lat_deg + n / 2 * step
    lon = west + step * (np.arange(n) + 0.5)
    xs = geo.to_enu_xy(DEMO_ORIGIN, np.full(n, DEMO_ORIGIN.lat_deg), lon)[:, 0]
    z = np.tile((100.0 + 40.0 * np.exp(-0.5 * ((xs - 60.0) / 5.0) ** 2)).astype("float32"), (n, 1))
    path = tmp_path / "ridge.tif"
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1, dtype="float32",
                       crs="EPSG:4326", transform=from_origin(west, north, step, step)) as ds:
        ds.write(z, 1)
    dem = open_dem(path)
    origin = DEMO_ORIGIN.__class__(DEMO_ORIGIN.lat_deg, DEMO_ORIGIN.lon_deg,
                                   float(dem.height_amsl_m(DEMO_ORIGIN.lat_deg, DEMO_ORIGIN.lon_deg)[0]))
    ground = dem.ground(origin, (-200, -200), (200, 200), margin_m=0.0)
    cam = CameraModel(image_width_px=1920, image_height_px=1080, fx_px=1400.0, fy_px=1400.0,
                      altitude_m=20.0, pitch_deg=-20.0)
    targets = np.array([[35.0, 0.0], [80.0, 0.0], [85.0, 3.0]])      # before, behind, behind
    pose = {0: (0.0, 0.0, 0.0)}                                      # at home, looking east
    assert expected_detections([cam], targets[1:], None, pose) > 0.1                # flat: seen
    assert expected_detections([cam], targets[1:], None, pose, ground=ground) == 0.0  # behind
    before = expected_detections([cam], targets[:1], None, pose, ground=ground)
    assert before > 0.5 and expected_detections([cam], targets, None, pose, ground=ground) == before
