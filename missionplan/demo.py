"""The bundled demo scenario, like the paper's section IV: 1000 targets over a 700 m x 600 m
area ([-350, 350] x [-300, 300] m ENU) in five clusters of different shapes, geo-referenced
at the San Joaquin Marsh next to UC Irvine (33.6590 N, 117.8495 W).

``missionplan/data/demo_targets.csv`` is this generator's output for seed 0 (a test keeps
them equal); ``missionplan demo-targets`` writes it for any seed.
"""

from __future__ import annotations

import numpy as np

from .types import GeoOrigin

DEMO_ORIGIN = GeoOrigin(lat_deg=33.6590, lon_deg=-117.8495, alt_m=0.0)
HALF_WIDTH_M, HALF_HEIGHT_M = 350.0, 300.0


def _rot(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def demo_targets_enu(seed: int = 0) -> np.ndarray:
    """(1000, 2) ENU metres about ``DEMO_ORIGIN``."""
    rng = np.random.default_rng(seed)
    parts = []
    # 1. a long band (a road or a stream bank), 300 targets
    band = rng.normal(0.0, 1.0, (300, 2)) * [80.0, 14.0]
    parts.append(band @ _rot(28.0).T + [-165.0, 150.0])
    # 2. a crescent (the edge of a pond), 250 targets
    ang = rng.uniform(np.radians(200.0), np.radians(340.0), 250)
    rad = 105.0 + rng.normal(0.0, 9.0, 250)
    parts.append(np.column_stack([rad * np.cos(ang), rad * np.sin(ang)]) + [165.0, 240.0])
    # 3. a dense crowd, 200 targets
    parts.append(rng.normal(0.0, 28.0, (200, 2)) + [235.0, -185.0])
    # 4. a field, uniform over a rotated rectangle, 150 targets
    field = rng.uniform(-1.0, 1.0, (150, 2)) * [80.0, 40.0]
    parts.append(field @ _rot(-20.0).T + [-185.0, -175.0])
    # 5. a ring around a building, 100 targets
    ang = rng.uniform(0.0, 2.0 * np.pi, 100)
    rad = 38.0 + rng.normal(0.0, 4.0, 100)
    parts.append(np.column_stack([rad * np.cos(ang), rad * np.sin(ang)]) + [15.0, -45.0])
    xy = np.vstack(parts)
    xy[:, 0] = np.clip(xy[:, 0], -HALF_WIDTH_M, HALF_WIDTH_M)
    xy[:, 1] = np.clip(xy[:, 1], -HALF_HEIGHT_M, HALF_HEIGHT_M)
    return xy


def demo_targets_wgs84(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    from . import geo

    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, demo_targets_enu(seed))
    return np.round(lat, 8), np.round(lon, 8)


def bundled_targets_path():
    from importlib.resources import files

    return files("missionplan") / "data" / "demo_targets.csv"


def write_demo_targets(path, seed: int = 0) -> int:
    from .planning.targets import write_targets_csv

    lat, lon = demo_targets_wgs84(seed)
    write_targets_csv(path, lat, lon, ids=[f"t{k + 1:04d}" for k in range(len(lat))])
    return len(lat)


# ENU metres about DEMO_ORIGIN: the demo area fenced in, a mast where the crowd's best pose would
# be, a road through the crescent's, a pond between home and the crowd, two rally points.
DEMO_ZONES_ENU = {
    "field": ("inclusion", [(-400.0, -320.0), (400.0, -320.0), (400.0, 420.0), (-400.0, 420.0)]),
    "mast": ("exclusion", (283.0, -217.0), 40.0),
    "road": ("exclusion", [(-10.0, 115.0), (95.0, 115.0), (95.0, 215.0), (-10.0, 215.0)]),
    "pond": ("exclusion", [(90.0, -60.0), (175.0, -40.0), (195.0, -135.0), (110.0, -155.0)]),
}
DEMO_RALLY_ENU = {"r1": ((-50.0, -30.0), 20.0), "r2": ((60.0, 60.0), 25.0)}


def demo_airspace(max_alt_m: float | None = 80.0, margin_m: float = 5.0) -> dict:
    """The demo's airspace as a GeoJSON FeatureCollection (``plan --airspace``'s input)."""
    from . import geo

    def lonlat(xy):
        lat, lon = geo.from_enu_ground(DEMO_ORIGIN, [xy])
        return [round(float(lon[0]), 8), round(float(lat[0]), 8)]

    feats = []
    for name, zone in DEMO_ZONES_ENU.items():
        kind = zone[0]
        if isinstance(zone[1], list):
            ring = [lonlat(p) for p in zone[1]]
            geom = {"type": "Polygon", "coordinates": [ring + [ring[0]]]}
            props = {"kind": kind, "name": name}
        else:
            geom = {"type": "Point", "coordinates": lonlat(zone[1])}
            props = {"kind": kind, "name": name, "radius_m": zone[2]}
        feats.append({"type": "Feature", "properties": props, "geometry": geom})
    for name, (xy, alt) in DEMO_RALLY_ENU.items():
        feats.append({"type": "Feature", "properties": {"kind": "rally", "name": name, "alt_m": alt},
                      "geometry": {"type": "Point", "coordinates": lonlat(xy)}})
    top = {"margin_m": margin_m}
    if max_alt_m is not None:
        top["max_alt_m"] = max_alt_m
    return {"type": "FeatureCollection", "properties": top, "features": feats}
