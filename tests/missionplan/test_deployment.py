import json

import numpy as np
import pytest

from missionplan.planning.deployment import body_to_enu, coverage, enu_to_body
from missionplan.errors import PlanFileError
from missionplan.planning.planfile import dumps, read_plan
from missionplan.types import GeoOrigin, LocalTargets
from sensors.camera import CameraModel


def cam():
    return CameraModel.from_sensor_size(focal_length_mm=4.5, sensor_width_mm=6.17, sensor_height_mm=4.55,
                                        image_width_px=4000, image_height_px=3000, altitude_m=30,
                                        pitch_deg=-90)


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.5, np.pi])
def test_body_enu_inverse(heading):
    p = np.random.default_rng(0).normal(0, 50, (20, 2))
    d = (12.0, -40.0)
    assert np.allclose(enu_to_body(body_to_enu(p, heading, d), heading, d), p)
    # body +x maps to the heading direction
    assert np.allclose(body_to_enu([[1.0, 0.0]], heading, (0, 0)), [[np.cos(heading), np.sin(heading)]])


def test_coverage_counts_inside_and_expected():
    sensor = cam()
    # nadir footprint at 30 m is 41.1 x 30.3 m centred on the vehicle
    xy = np.array([[0.0, 0.0], [5.0, 5.0], [100.0, 0.0], [0.0, 100.0]])
    t = LocalTargets(xy_enu_m=xy, weight=np.ones(4), ids=("a", "b", "c", "d"), origin=GeoOrigin(0, 0))
    frac, expected, p = coverage(t, [sensor], [(0.0, 0.0, 0.3)])
    assert frac == pytest.approx(0.5)
    assert p[2] == 0 and p[3] == 0 and p[0] > 0.9
    assert expected == pytest.approx(p.sum())
    # a second vehicle over the far targets raises both figures; probabilities combine as 1-(1-p)(1-q)
    frac2, expected2, p2 = coverage(t, [sensor, sensor], [(0.0, 0.0, 0.3), (0.0, 0.0, 0.3)])
    assert frac2 == frac and np.allclose(p2, 1 - (1 - p) ** 2)


def test_plan_file_errors(tmp_path):
    p = tmp_path / "plan.json"
    with pytest.raises(PlanFileError, match="no such file"):
        read_plan(p)
    p.write_text("{not json")
    with pytest.raises(PlanFileError, match="not valid JSON \\(line 1"):
        read_plan(p)
    p.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(PlanFileError, match="not a missionplan plan"):
        read_plan(p)
    p.write_text(json.dumps({"format": "missionplan.plan", "version": 99}))
    with pytest.raises(PlanFileError, match="version 99 is newer"):
        read_plan(p)
    p.write_text(json.dumps({"format": "missionplan.plan", "version": 1, "origin": {"lat_deg": 0, "lon_deg": 0,
                 "alt_m": 0}, "home": {"lat_deg": 0, "lon_deg": 0}, "vehicles": [{"name": "a"}]}))
    with pytest.raises(PlanFileError, match="vehicles\\[0\\] is missing 'sysid'"):
        read_plan(p)


def test_dumps_writes_nan_as_null():
    assert json.loads(dumps({"a": float("nan"), "b": [float("inf"), 1.5]})) == {"a": None, "b": [None, 1.5]}


def test_per_vehicle_coverage_equals_the_dense_computation_with_overlaps_and_certain_detections():
    """The k-d tree prefilter and the exact take-out of one vehicle's factor give what the dense
    vehicles x targets arrays give, including a target one vehicle detects with p = 1."""
    from missionplan.planning.deployment import vehicle_coverage
    from missionplan.types import Deployment, FleetSpec, VehiclePose, VehicleSpec
    from sensors.acoustic import AcousticModel

    rng = np.random.default_rng(3)
    xy = rng.uniform(-120, 120, (3000, 2))
    xy[0] = (60.0 + 5.0, 0.0)                 # at the acoustic receiver's minimum range: p = 1
    w = rng.uniform(0.5, 2.0, len(xy))
    t = LocalTargets(xy_enu_m=xy, weight=w, ids=tuple(map(str, range(len(xy)))), origin=GeoOrigin(33.0, -117.0))
    ear = AcousticModel(min_range_m=5.0, max_range_m=80.0, altitude_m=10.0)
    sensors = [cam(), cam(), ear]
    poses_xyh = [(0.0, 0.0, 0.3), (10.0, 5.0, 1.0), (60.0, 0.0, 0.0)]
    vehicles = tuple(VehicleSpec(name=f"v{i}", sysid=i + 1, altitude_m=30.0, sensor=s, sensor_config={})
                     for i, s in enumerate(sensors))
    poses = tuple(VehiclePose(name=f"v{i}", sysid=i + 1, sensor_kind=s.kind, cluster=0, x_enu_m=x, y_enu_m=y,
                              heading_enu_rad=h, lat_deg=33.0, lon_deg=-117.0, alt_m=30.0, yaw_deg=0.0,
                              gimbal_pitch_deg=None, cost=0.0)
                  for i, (s, (x, y, h)) in enumerate(zip(sensors, poses_xyh)))
    dep = Deployment(origin=t.origin, home_lat_deg=33.0, home_lon_deg=-117.0, poses=poses, idle=(),
                     coverage_fraction=0.0, expected_detections=0.0, total_cost=0.0)
    got = vehicle_coverage(FleetSpec(vehicles=vehicles), t, dep)

    p = np.array([s.qos(enu_to_body(xy, h, (x, y))) for s, (x, y, h) in zip(sensors, poses_xyh)])
    inside = np.array([s.contains(enu_to_body(xy, h, (x, y))) for s, (x, y, h) in zip(sensors, poses_xyh)])
    assert p[2, 0] == pytest.approx(1.0)
    fleet_p = 1 - np.prod(1 - p, axis=0)
    for r in range(3):
        without = 1 - np.prod(np.delete(1 - p, r, axis=0), axis=0)
        v = got["vehicles"][f"v{r}"]
        assert v["expected_detections"] == pytest.approx(p[r].sum())
        assert v["weighted_expected_detections"] == pytest.approx(w @ p[r])
        assert v["fraction_inside"] == pytest.approx(inside[r].mean())
        assert v["marginal_detections"] == pytest.approx(w @ (fleet_p - without), abs=1e-9)
    assert got["fleet"]["weighted_expected_detections"] == pytest.approx(w @ fleet_p)
    assert got["fleet"]["fraction_inside"] == pytest.approx(inside.any(axis=0).mean())
    frac, expected, pp = coverage(t, sensors, poses_xyh)
    assert np.allclose(pp, fleet_p) and expected == pytest.approx(fleet_p.sum())


def test_a_plan_builds_its_footprint_index_once_and_its_figures_match_a_fresh_computation(monkeypatch):
    from missionplan.planning import deployment
    from missionplan.demo import bundled_targets_path
    from missionplan.planning.fleet import default_fleet
    from missionplan.planning.pipeline import plan
    from missionplan.planning.targets import read_targets

    built = []
    real = deployment._Footprints

    class Counting(real):
        def __init__(self, *a, **kw):
            built.append(1)
            super().__init__(*a, **kw)

    monkeypatch.setattr(deployment, "_Footprints", Counting)
    res = plan(read_targets(bundled_targets_path()), default_fleet(), seed=0, objective="emd", workers=1)
    assert len(built) == 1
    fresh = deployment.vehicle_coverage(res.fleet, res.local, res.deployment, res.clusters.labels, res.clusters.k)
    assert [v["coverage"] for v in res.plan["vehicles"]] == [fresh["vehicles"][p.name] for p in res.deployment.poses]
    assert res.plan["coverage"]["weighted_expected_detections"] == fresh["fleet"]["weighted_expected_detections"]
    assert res.deployment.expected_detections == fresh["fleet"]["expected_detections"]
