"""Planning around the zones: a zone covering a cluster's best pose, every pose admissible,
transit legs that cross no zone (checked on the zones' own geometry), the detections the zones
cost against the plan without them, and the constrained searches on their own."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from shapely import LineString, Point, Polygon

from missionplan.cli import main
from missionplan.demo import DEMO_ORIGIN, DEMO_ZONES_ENU, bundled_targets_path, demo_airspace
from missionplan.planning.airspace import ZoneAirspace, parse_airspace
from missionplan.planning.fleet import default_fleet
from missionplan.planning.pipeline import plan, summary_lines
from missionplan.planning.targets import read_targets
from missionplan.planning.transit import plan_transit
from missionplan.types import Deployment, GeoOrigin, VehiclePose

MARGIN_M = 5.0

PLAN = ["plan", "--targets", str(bundled_targets_path())]     # the bundled demo targets


def _zone_shapes(origin):
    """The demo's zones from their definition, in the ENU frame about ``origin`` (the plan's:
    the targets' centre, not the demo's origin): (name, kind, shapely geometry, exact circle)."""
    from missionplan import geo

    def enu(xy):
        lat, lon = geo.from_enu_ground(DEMO_ORIGIN, [xy])
        return tuple(geo.to_enu_xy(origin, lat, lon)[0])

    out = []
    for name, zone in DEMO_ZONES_ENU.items():
        if isinstance(zone[1], list):
            out.append((name, zone[0], Polygon([enu(p) for p in zone[1]]), None))
        else:
            c = enu(zone[1])
            out.append((name, zone[0], Point(c).buffer(zone[2], quad_segs=256), (c, zone[2])))
    return out


def _exclusion_distance(geom, shape, circle):
    """Distance of a point or line from an exclusion zone (exact for circles)."""
    if circle is not None:
        return Point(circle[0]).distance(geom) - circle[1]
    return shape.distance(geom)


def _path_violations(origin, points, margin=MARGIN_M):
    """Where a polyline (pad, via points, pose) comes closer than ``margin`` to an exclusion
    zone or leaves the inclusion area by the margin: [(zone, distance)]."""
    line = LineString(points) if len(points) > 1 else Point(points[0])
    bad = []
    for name, kind, shape, circle in _zone_shapes(origin):
        if kind == "exclusion":                 # zones written in 8-decimal degrees: mm off
            d = _exclusion_distance(line, shape, circle)
            if d < margin - 2e-3:
                bad.append((name, d))
        else:
            inner = shape.buffer(-margin + 2e-3)
            if not inner.covers(LineString(points[1:]) if len(points) > 2 else Point(points[-1])):
                bad.append((name, None))
            if not shape.covers(line):
                bad.append((name, -1.0))
    return bad


@pytest.fixture(scope="module")
def zoned():
    spec = parse_airspace(demo_airspace(margin_m=MARGIN_M), "zones.geojson")
    return plan(read_targets(str(bundled_targets_path())), default_fleet(), airspace=spec)


def test_a_zone_covers_the_best_pose_of_a_cluster(zoned):
    """The scenario is the one the issue asks for: without the zones, a pose stands in one."""
    inside = []
    for p in zoned.free.poses:
        for name, kind, shape, circle in _zone_shapes(zoned.local.origin):
            if kind == "exclusion" and shape.contains(Point(p.x_enu_m, p.y_enu_m)):
                inside.append((p.name, name))
    # (which vehicle stands in which zone is the detections search's choice)
    assert inside and {name for name, _ in inside} <= {v.name for v in zoned.fleet.vehicles}


def test_every_pose_is_admissible(zoned):
    for p in zoned.deployment.poses:
        assert not _path_violations(zoned.local.origin, [(p.x_enu_m, p.y_enu_m)]), p.name
        assert p.alt_m <= 80.0


def test_no_transit_leg_crosses_a_zone(zoned):
    dep = zoned.deployment
    around = 0
    for p in dep.poses:
        vt = dep.transit.for_vehicle(p.name)
        # the separation stage's points (a wait over the pad, a level at the pose) stand on the ends
        legs = [w for w in vt.outbound if w.reason in ("around", "margin")]
        pts = [vt.pad_enu_m] + [(w.x_enu_m, w.y_enu_m) for w in legs] + [(p.x_enu_m, p.y_enu_m)]
        bad = _path_violations(zoned.local.origin, pts)
        # the pad (home) is no zone's margin here, so every leg keeps the margin
        assert not bad, (p.name, bad)
        back = [(p.x_enu_m, p.y_enu_m)] + [(w.x_enu_m, w.y_enu_m) for w in vt.inbound
                                             if w.reason in ("around", "margin")] + [vt.pad_enu_m]
        assert back == pts[::-1]
        assert vt.clearance_m >= MARGIN_M
        straight = LineString([vt.pad_enu_m, (p.x_enu_m, p.y_enu_m)])
        if legs:
            around += 1
            assert any(_exclusion_distance(straight, s, c) < MARGIN_M for _, k, s, c in
                       _zone_shapes(zoned.local.origin) if k == "exclusion"), \
                f"{p.name}: via points where the straight leg was clear"
            assert vt.length_m > vt.straight_m
        else:
            assert vt.length_m == pytest.approx(vt.straight_m)
    assert around >= 1                       # the pond lies between home and the crowd


def test_detections_reported_against_the_unconstrained_plan(zoned):
    block = zoned.plan["airspace"]["unconstrained"]
    assert block["expected_detections"] == pytest.approx(zoned.free.expected_detections)
    assert block["detections_lost"] == pytest.approx(zoned.free.expected_detections
                                                     - zoned.deployment.expected_detections)
    assert zoned.deployment.expected_detections > 0.8 * zoned.free.expected_detections
    for v in zoned.plan["vehicles"]:
        assert v["airspace"]["clearance_m"] >= MARGIN_M
        assert v["airspace"]["nearest_zone"] in DEMO_ZONES_ENU
    moved = {v["name"]: v["airspace"]["moved_from_unconstrained_m"] for v in zoned.plan["vehicles"]}
    # every vehicle whose free pose stands in an exclusion zone is moved out of it
    for p in zoned.free.poses:
        if any(kind == "exclusion" and shape.contains(Point(p.x_enu_m, p.y_enu_m))
               for _, kind, shape, _ in _zone_shapes(zoned.local.origin)):
            assert moved[p.name] > 1.0, p.name
    text = "\n".join(summary_lines(zoned))
    assert "airspace zones.geojson: 1 inclusion and 3 exclusion zone(s), 2 rally point(s)" in text
    assert f"expected detections: {zoned.deployment.expected_detections:.1f} against " \
           f"{zoned.free.expected_detections:.1f} unconstrained" in text
    assert "uav2: clearance" in text


def test_the_plan_without_zones_is_unchanged_by_the_airspace_code():
    targets, fleet = read_targets(str(bundled_targets_path())), default_fleet()
    a = plan(targets, fleet)
    # the transit (launch pads, the fleet's separation) has no leg around anything
    assert not [w for v in a.deployment.transit.vehicles for w in v.outbound if w.reason in ("around", "margin")]
    assert "airspace" not in a.plan and a.free is None
    ceiling_only = parse_airspace({"type": "FeatureCollection", "features": [],
                                   "properties": {"max_alt_m": 100}}, "sky")
    b = plan(targets, fleet, airspace=ceiling_only)
    assert [(p.x_enu_m, p.y_enu_m, p.yaw_deg) for p in a.deployment.poses] == \
        [(p.x_enu_m, p.y_enu_m, p.yaw_deg) for p in b.deployment.poses]
    assert not [w for v in b.deployment.transit.vehicles for w in v.outbound if w.reason in ("around", "margin")]


def test_cli_plan_with_airspace_writes_zones_transit_and_missions(tmp_path):
    zones = tmp_path / "zones.geojson"
    zones.write_text(json.dumps(demo_airspace(margin_m=MARGIN_M)))
    out = tmp_path / "plans"
    assert main([*PLAN, "--out", str(out), "--no-log", "--no-picture", "--airspace", str(zones),
                 "--autopilot", "ardupilot", "--hold-s", "10"]) == 0
    planned = json.loads((out / "plan.json").read_text())
    assert planned["inputs"]["airspace"] == {"file": str(zones), "zones": 4, "rally": 2}
    assert planned["airspace"]["margin_m"] == MARGIN_M and len(planned["transit"]["vehicles"]) == 4
    kinds = [f["properties"]["kind"] for f in json.loads((out / "plan.geojson").read_text())["features"]]
    assert kinds.count("exclusion_zone") == 3 and kinds.count("inclusion_zone") == 1
    assert kinds.count("rally_point") == 2 and kinds.count("transit") == 4
    qgc = json.loads((out / "uav2.plan").read_text())
    assert len(qgc["geoFence"]["polygons"]) == 3 and len(qgc["geoFence"]["circles"]) == 1
    assert qgc["geoFence"]["circles"][0]["circle"]["radius"] == 40.0
    assert [p[2] for p in qgc["rallyPoints"]["points"]] == [20.0, 25.0]
    # the via points are waypoints of the mission, on the way out and back
    vt = next(v for v in planned["transit"]["vehicles"] if v["outbound"])
    items = qgc["mission"]["items"] if vt["name"] == "uav2" else \
        json.loads((out / f"{vt['name']}.plan").read_text())["mission"]["items"]
    wps = [(round(i["params"][4], 6), round(i["params"][5], 6)) for i in items if i["command"] == 16]
    via = [(round(w["lat_deg"], 6), round(w["lon_deg"], 6)) for w in vt["outbound"]
           if w["reason"] in ("around", "margin")]
    legs = [w for w in wps if w in via]                 # (and the separation stage's points)
    assert legs[:len(via)] == via and legs[-len(via):] == via[::-1]


# --------------------------------------------------------------------------- the constrained searches


def test_constrained_match_is_the_best_admissible_pose_over_headings():
    from missionplan.planning.constrained import constrained_match
    from missionplan.planning.matching import exact_cost, match_pair
    from sensors.camera import CameraModel

    cam = CameraModel.from_sensor_size(focal_length_mm=4.5, sensor_width_mm=6.17, sensor_height_mm=4.55,
                                       image_width_px=4000, image_height_px=3000, altitude_m=30.0, pitch_deg=-40.0)
    rng = np.random.default_rng(0)
    targets = rng.normal(0.0, 12.0, (120, 2)) + [60.0, 0.0]
    samples = cam.sample(120, np.random.default_rng(1))
    free = match_pair(samples, targets)
    d = np.asarray(free.translation_enu_m)
    data = {"type": "FeatureCollection", "properties": {"margin_m": 3.0}, "features": [
        {"type": "Feature", "properties": {"kind": "exclusion", "radius_m": 25.0, "name": "disc"},
         "geometry": {"type": "Point", "coordinates": _lonlat(*d)}}]}
    zones = ZoneAirspace.build(parse_airspace(data, "z"), DEMO_ORIGIN)
    assert not zones.admissible_xy(d[None, :])[0]
    got, evaluations = constrained_match(free, samples, targets, None, zones.project)
    assert zones.admissible_xy(np.asarray(got.translation_enu_m)[None, :])[0]
    assert got.cost >= free.cost
    assert got.cost == pytest.approx(exact_cost(samples, targets, None, got.heading_enu_rad, got.translation_enu_m))
    # no heading of a 1-degree grid, each with its best (projected) translation, does better
    a_mean, b_mean = samples.mean(axis=0), targets.mean(axis=0)
    grid = []
    for th in np.radians(np.arange(0.0, 360.0, 1.0)):
        c, s = math.cos(th), math.sin(th)
        t = zones.project((b_mean - np.array([[c, -s], [s, c]]) @ a_mean)[None, :])[0]
        grid.append(exact_cost(samples, targets, None, th, t))
    assert got.cost <= min(grid) * 1.002
    assert evaluations < 80


def _lonlat(x, y):
    from missionplan import geo

    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, [[x, y]])
    return [float(lon[0]), float(lat[0])]


def test_detections_search_keeps_every_pose_admissible():
    from missionplan.planning.objective import maximise_detections
    from sensors.camera import CameraModel

    cam = CameraModel.from_sensor_size(focal_length_mm=4.5, sensor_width_mm=6.17, sensor_height_mm=4.55,
                                       image_width_px=4000, image_height_px=3000, altitude_m=30.0, pitch_deg=-40.0)
    rng = np.random.default_rng(5)
    xy = np.vstack([rng.normal(0, 15, (300, 2)) + [40, 0], rng.normal(0, 15, (200, 2)) + [-60, 50]])
    start = {0: (-10.0, -40.0, math.pi / 2), 1: (-60.0, 0.0, math.pi / 2)}
    labels = (np.arange(len(xy)) >= 300).astype(int)
    kw = dict(labels=labels, k=2, centres_enu_m=np.array([[40, 0], [-60, 50]]))
    free = maximise_detections([cam, cam], xy, None, start, **kw)
    # forbid 25 m round each free optimum (and the start poses stay allowed)
    best = np.array([p[:2] for p in free.poses.values()])
    ok = lambda p: np.all(np.hypot(*(p[:, None, :] - best[None]).transpose(2, 0, 1)) > 25.0, axis=1)  # noqa: E731
    assert ok(np.array([p[:2] for p in start.values()])).all()
    res = maximise_detections([cam, cam], xy, None, start, admissible=ok, **kw)
    poses = np.array([p[:2] for p in res.poses.values()])
    assert ok(poses).all()
    assert 0.5 * free.objective < res.objective < free.objective
    assert res.objective > res.start_objective


# --------------------------------------------------------------------------- transit, on random zones


def _grid_shortest(region, a, b, step=2.0):
    """An upper bound of the shortest path inside ``region``: Dijkstra on an 8-connected grid."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    import shapely

    x0, y0, x1, y1 = region.bounds
    xs, ys = np.arange(x0, x1 + step, step), np.arange(y0, y1 + step, step)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    inside = shapely.contains_xy(region, gx, gy)
    idx = -np.ones(gx.shape, dtype=int)
    idx[inside] = np.arange(inside.sum())
    rows, cols, w = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a_ = idx[max(0, -dx):gx.shape[0] - max(0, dx), max(0, -dy):gx.shape[1] - max(0, dy)]
        b_ = idx[max(0, dx):, max(0, dy):][:a_.shape[0], :a_.shape[1]] if dy >= 0 else \
            idx[max(0, dx):, :gx.shape[1] + dy][:a_.shape[0], :a_.shape[1]]
        m = (a_ >= 0) & (b_ >= 0)
        rows += list(a_[m]); cols += list(b_[m]); w += [step * math.hypot(dx, dy)] * int(m.sum())
    n = int(inside.sum())
    g = coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr()
    pts = np.column_stack([gx[inside], gy[inside]])
    ia = int(np.argmin(np.hypot(*(pts - a).T)))
    ib = int(np.argmin(np.hypot(*(pts - b).T)))
    d = dijkstra(g, directed=False, indices=ia)[ib]
    return d + np.hypot(*(pts[ia] - a)) + np.hypot(*(pts[ib] - b))


@settings(max_examples=10, deadline=None)
@given(st.lists(st.tuples(st.floats(-120, 120), st.floats(-120, 120), st.floats(8, 30)), min_size=1, max_size=4),
       st.floats(0, 8), st.floats(-math.pi, math.pi))
def test_transit_legs_are_clear_and_shortest(discs, margin, bearing):
    origin = GeoOrigin(33.0, -117.0, 0.0)
    from missionplan import geo

    def lonlat(x, y):
        lat, lon = geo.from_enu_ground(origin, [[x, y]])
        return [float(lon[0]), float(lat[0])]

    discs = [(x, y, r) for x, y, r in discs if math.hypot(x, y) > r + margin + 3]
    if not discs:
        return
    feats = [{"type": "Feature", "properties": {"kind": "exclusion", "radius_m": r},
              "geometry": {"type": "Point", "coordinates": [round(v, 8) for v in lonlat(x, y)]}}
             for x, y, r in discs]
    spec = parse_airspace({"type": "FeatureCollection", "features": feats, "properties": {"margin_m": margin}}, "z")
    zones = ZoneAirspace.build(spec, origin, extent_m=200.0)
    goal = zones.project(np.array([[170 * math.cos(bearing), 170 * math.sin(bearing)]]))[0]
    pose = VehiclePose("v", 1, "camera", 0, float(goal[0]), float(goal[1]), 0.0, 0.0, 0.0, 20.0, 0.0, None, 0.0)
    lat0, lon0 = origin.lat_deg, origin.lon_deg
    dep = Deployment(origin, lat0, lon0, (pose,), (), 0.0, 0.0, 0.0)
    vt = plan_transit(dep, zones).vehicles[0]
    pts = [vt.pad_enu_m] + [(w.x_enu_m, w.y_enu_m) for w in vt.outbound] + [tuple(goal)]
    line = LineString(pts)
    for x, y, r in discs:            # the zones as written (8-decimal degrees: within a millimetre)
        assert Point(x, y).distance(line) >= r + margin - 2e-3
    assert vt.length_m >= vt.straight_m - 1e-9
    from shapely import box

    near = zones.region.intersection(box(-260, -260, 260, 260))      # paths stay well inside this
    assert vt.length_m <= _grid_shortest(near, np.array(vt.pad_enu_m), goal) + 1e-6
