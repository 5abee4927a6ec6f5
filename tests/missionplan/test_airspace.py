"""The airspace input: GeoJSON and QGroundControl .plan zones, their one-line errors and exit
codes, and the admissible region (the margin kept, projection, clearance)."""

import copy
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from missionplan import geo
from missionplan.cli import main
from missionplan.demo import bundled_targets_path
from missionplan.demo import DEMO_ORIGIN, DEMO_ZONES_ENU, demo_airspace
from missionplan.errors import InfeasibleError, InputError
from missionplan.planning.airspace import ZoneAirspace, parse_airspace, read_airspace, spec_from_dict, spec_to_dict
from missionplan.types import GeoOrigin

PLAN = ["plan", "--targets", str(bundled_targets_path())]     # the bundled demo targets


def _lonlat(x, y, origin=DEMO_ORIGIN):
    lat, lon = geo.from_enu_ground(origin, [[x, y]])
    return [float(lon[0]), float(lat[0])]


def _square(x0, y0, x1, y1):
    ring = [_lonlat(x0, y0), _lonlat(x1, y0), _lonlat(x1, y1), _lonlat(x0, y1)]
    return {"type": "Polygon", "coordinates": [ring + [ring[0]]]}


def _fc(*features, **props):
    out = {"type": "FeatureCollection", "features": list(features)}
    if props:
        out["properties"] = props
    return out


def _feature(kind, geometry, **props):
    return {"type": "Feature", "properties": {"kind": kind, **props}, "geometry": geometry}


def test_demo_airspace_reads_back_as_written():
    spec = parse_airspace(demo_airspace(), "zones.geojson")
    assert [z.name for z in spec.zones] == list(DEMO_ZONES_ENU)
    assert [z.kind for z in spec.zones] == [v[0] for v in DEMO_ZONES_ENU.values()]
    mast = next(z for z in spec.zones if z.name == "mast")
    assert mast.is_circle and mast.radius_m == 40.0
    assert len(next(z for z in spec.zones if z.name == "road").vertices_lat_lon_deg) == 4  # closing point dropped
    assert [r.name for r in spec.rally] == ["r1", "r2"] and spec.rally[1].alt_m == 25.0
    assert spec.max_alt_m == 80.0 and spec.margin_m == 5.0
    assert spec_from_dict(json.loads(json.dumps(spec_to_dict(spec)))) == spec


def test_qgc_plan_geofence_reads_as_the_same_zones():
    spec = parse_airspace(demo_airspace(), "zones.geojson")
    plan = {"fileType": "Plan", "version": 1, "mission": {"items": [], "version": 2},
            "geoFence": {"version": 2, "polygons": [], "circles": []},
            "rallyPoints": {"version": 2, "points": []}}
    for z in spec.zones:
        if z.is_circle:
            plan["geoFence"]["circles"].append({"circle": {"center": list(z.center_lat_lon_deg), "radius": z.radius_m},
                                                "inclusion": z.kind == "inclusion", "version": 1})
        else:
            plan["geoFence"]["polygons"].append({"polygon": [list(v) for v in z.vertices_lat_lon_deg],
                                                 "inclusion": z.kind == "inclusion", "version": 1})
    plan["rallyPoints"]["points"] = [[r.lat_deg, r.lon_deg, r.alt_m] for r in spec.rally]
    got = parse_airspace(plan, "field.plan")
    assert sorted((z.kind, z.vertices_lat_lon_deg, z.center_lat_lon_deg, z.radius_m) for z in got.zones) == \
        sorted((z.kind, z.vertices_lat_lon_deg, z.center_lat_lon_deg, z.radius_m) for z in spec.zones)
    assert [(r.lat_deg, r.lon_deg, r.alt_m) for r in got.rally] == [(r.lat_deg, r.lon_deg, r.alt_m) for r in spec.rally]
    assert got.margin_m == 2.0 and got.max_alt_m is None           # a .plan has neither
    assert parse_airspace(plan, "field.plan", margin_m=7, max_alt_m=50).margin_m == 7.0


# --------------------------------------------------------------------------- malformed input: exit 2

_TWO = {"type": "Polygon", "coordinates": [[_lonlat(0, 0), _lonlat(10, 0), _lonlat(0, 0)]]}
_BOWTIE = {"type": "Polygon", "coordinates": [[_lonlat(0, 0), _lonlat(50, 50), _lonlat(50, 0), _lonlat(0, 50),
                                               _lonlat(0, 0)]]}
MALFORMED = [
    (_fc(_feature("exclusion", _TWO, name="lake")), "feature 0 'lake': polygon has 2 vertices; a zone needs at least 3"),
    (_fc(_feature("exclusion", _BOWTIE, name="bow")), "feature 0 'bow': polygon is self-intersecting"),
    (_fc(_feature("exclusion", _square(0, 0, 9, 9), name="a", colour="red")), "feature 0 'a': unknown property 'colour'"),
    (_fc(_feature("exclusion", {"type": "Point", "coordinates": _lonlat(5, 5)}, name="mast")),
     "feature 0 'mast': a circle zone (a Point) needs radius_m"),
    (_fc(_feature("exclusion", {"type": "Point", "coordinates": _lonlat(5, 5)}, radius_m=0)),
     "feature 0: radius_m: must be > 0, got 0"),
    (_fc(_feature("nofly", _square(0, 0, 9, 9))), "feature 0: kind 'nofly' is not one of inclusion, exclusion, rally"),
    (_fc(_feature("rally", {"type": "Point", "coordinates": _lonlat(5, 5)}, name="r")),
     "feature 0 'r': a rally point needs alt_m"),
    (_fc(_feature("exclusion", _square(0, 0, 9, 9)), margin=3), "properties: unknown property 'margin'"),
    (_fc(_feature("exclusion", {"type": "Point", "coordinates": [200.0, 33.0]}, radius_m=5)),
     "is not a [longitude, latitude] in degrees"),
    (_fc(_feature("exclusion", _square(0, 0, 9, 9), name="x"), _feature("exclusion", _square(20, 0, 29, 9), name="x")),
     "feature 1 'x': name 'x' already used by feature 0"),
    ({"type": "Feature"}, "not an airspace file"),
]


@pytest.mark.parametrize("data, message", MALFORMED, ids=[m for _, m in MALFORMED])
def test_malformed_zones_give_one_line_naming_the_feature(data, message):
    with pytest.raises(InputError) as exc:
        parse_airspace(data, "zones.geojson")
    text = str(exc.value)
    assert "\n" not in text and text.startswith("zones.geojson")
    assert message in text
    assert exc.value.exit_code == 2


def test_the_cli_refuses_a_malformed_zone_with_exit_2_and_writes_nothing(tmp_path, capsys):
    zones = tmp_path / "zones.geojson"
    zones.write_text(json.dumps(MALFORMED[0][0]))
    out = tmp_path / "plans"
    assert main([*PLAN, "--out", str(out), "--no-log", "--airspace", str(zones)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"missionplan: error: {zones}, feature 0 'lake': polygon has 2 vertices; a zone needs at least 3"]
    assert not out.exists()


# --------------------------------------------------------------------------- infeasible: exit 3


def test_home_outside_the_inclusion_area_is_infeasible():
    spec = parse_airspace(_fc(_feature("inclusion", _square(100, 100, 300, 300), name="far")), "z.geojson")
    with pytest.raises(InfeasibleError, match=r"z.geojson: home lies outside inclusion zone 'far'") as exc:
        ZoneAirspace.build(spec, DEMO_ORIGIN)
    assert exc.value.exit_code == 3


def test_home_inside_an_exclusion_zone_is_infeasible():
    spec = parse_airspace(_fc(_feature("exclusion", _square(-10, -10, 10, 10), name="pad")), "z.geojson")
    with pytest.raises(InfeasibleError, match="home lies inside exclusion zone 'pad'"):
        ZoneAirspace.build(spec, DEMO_ORIGIN)


def test_zones_that_leave_no_admissible_position_are_infeasible():
    # a 20 m wide inclusion area with a 12 m margin: nothing is 12 m from both edges
    spec = parse_airspace(_fc(_feature("inclusion", _square(-10, -10, 10, 500), name="strip"), margin_m=12),
                          "z.geojson")
    with pytest.raises(InfeasibleError, match="zones 'strip' with margin 12 m leave no admissible position"):
        ZoneAirspace.build(spec, DEMO_ORIGIN)


def test_a_ceiling_below_a_vehicle_removes_its_poses(tmp_path, capsys):
    zones = tmp_path / "zones.geojson"
    zones.write_text(json.dumps(demo_airspace(max_alt_m=50.0)))
    out = tmp_path / "plans"
    assert main([*PLAN, "--out", str(out), "--no-log", "--airspace", str(zones)]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"missionplan: error: {zones}: the ceiling of 50 m removes every admissible pose of vehicle "
                   "'uav4' (it flies at 60 m)"]
    assert not out.exists()


def test_a_rally_point_inside_an_exclusion_zone_is_infeasible():
    data = demo_airspace()
    data["features"].append(_feature("rally", {"type": "Point", "coordinates": _lonlat(283.0, -210.0)},
                                     name="wet", alt_m=10))
    with pytest.raises(InfeasibleError, match="rally point 'wet' lies inside exclusion zone 'mast'"):
        ZoneAirspace.build(parse_airspace(data, "z"), DEMO_ORIGIN)


# --------------------------------------------------------------------------- the region


@pytest.fixture(scope="module")
def demo_zones():
    return ZoneAirspace.build(parse_airspace(demo_airspace(), "zones.geojson"), DEMO_ORIGIN, extent_m=400.0)


def _raw_distance(zones, xy):
    """Distance of each point from every zone's forbidden side, from the zones' definition
    (exact circles), not from the region: (n,)."""
    out = []
    for name, zone in DEMO_ZONES_ENU.items():
        kind = zone[0]
        if isinstance(zone[1], list):
            from shapely import Point, Polygon

            poly = Polygon(zone[1])
            d = [poly.exterior.distance(Point(p)) if (poly.contains(Point(p)) == (kind == "inclusion"))
                 else 0.0 for p in xy]
        else:
            r = np.hypot(*(np.asarray(xy) - zone[1]).T)
            d = r - zone[2] if kind == "exclusion" else zone[2] - r
        out.append(np.maximum(d, 0.0))
    return np.min(out, axis=0)


def test_admissible_points_keep_the_margin_from_every_zone(demo_zones):
    rng = np.random.default_rng(7)
    xy = rng.uniform([-420, -340], [420, 440], (20000, 2))
    ok = demo_zones.admissible(xy, 30.0)
    assert 0.5 < ok.mean() < 0.95
    assert _raw_distance(demo_zones, xy[ok]).min() >= 5.0 - 1e-6
    # ... and the region is not much smaller than the margin asks: a point 6 m clear is admissible
    clear = _raw_distance(demo_zones, xy) >= 6.0
    assert ok[clear].mean() > 0.999
    assert not demo_zones.admissible(xy[:10], 81.0).any()          # above the ceiling


def test_project_lands_inside_and_is_the_nearest_admissible_point(demo_zones):
    rng = np.random.default_rng(3)
    xy = rng.uniform([-420, -340], [420, 440], (400, 2))
    p = demo_zones.project(xy)
    assert demo_zones.admissible_xy(p).all()
    ok = demo_zones.admissible_xy(xy)
    assert np.array_equal(p[ok], xy[ok])
    # nearest: no admissible sample point is closer than the projection (to within the nudge)
    cloud = rng.uniform([-420, -340], [420, 440], (40000, 2))
    cloud = cloud[demo_zones.admissible_xy(cloud)]
    for q, pq in zip(xy[~ok][:40], p[~ok][:40]):
        assert np.hypot(*(pq - q)) <= np.hypot(*(cloud - q).T).min() + 0.02


def test_clearance_names_the_nearest_zone(demo_zones):
    d, names = demo_zones.clearance_m(np.array([[283.0, -217.0 + 60.0], [0.0, 0.0]]))
    assert names[0] == "mast" and d[0] == pytest.approx(20.0, abs=1e-3)     # 8-decimal degrees: mm
    assert d[1] == pytest.approx(_raw_distance(demo_zones, [[0.0, 0.0]])[0], abs=1e-3)


def test_a_zone_cutting_the_area_in_two_leaves_the_far_side_out():
    # inclusion 0..400 east, a wall across it at 150..170: the part beyond is unreachable from home
    data = _fc(_feature("inclusion", _square(-50, -50, 400, 50), name="field"),
               _feature("exclusion", _square(150, -60, 170, 60), name="wall"), margin_m=2)
    zones = ZoneAirspace.build(parse_airspace(data, "z"), DEMO_ORIGIN)
    assert zones.admissible_xy(np.array([[100.0, 0.0]]))[0]
    assert not zones.admissible_xy(np.array([[300.0, 0.0]]))[0]


@settings(max_examples=30, deadline=None)
@given(st.floats(1.0, 60.0), st.floats(0.0, 15.0), st.floats(-80.0, 80.0), st.floats(-80.0, 80.0))
def test_circle_margin_is_kept_for_any_radius(radius, margin, cx, cy):
    if math.hypot(cx, cy) <= radius + margin + 1.0:
        return                                   # home would be inside the zone or its margin
    origin = GeoOrigin(10.0, 20.0, 0.0)
    data = _fc(_feature("exclusion", {"type": "Point", "coordinates": _lonlat(cx, cy, origin)}, radius_m=radius),
               margin_m=margin)
    zones = ZoneAirspace.build(parse_airspace(data, "z"), origin)
    ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    c = np.array(zones.zones[0].centre)
    ring = c + (radius + margin) * np.column_stack([np.cos(ang), np.sin(ang)])
    inside = c + (radius + margin - 1e-3) * np.column_stack([np.cos(ang), np.sin(ang)])
    assert not zones.admissible_xy(inside).any()
    far = c + (radius + margin) * 1.03 * np.column_stack([np.cos(ang), np.sin(ang)]) + 1e-3
    assert zones.admissible_xy(far).all()
    assert ring.shape == (720, 2)
