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


# --------------------------------------------------------------------------- the demo terrain

#: The synthetic demo terrain (not a survey of the real place): flat ground at
#: ``DEMO_GROUND_AMSL_M`` with one Gaussian hill of ``DEMO_HILL_M`` under the dense crowd
#: (cluster 3 of the scenario, centred at ``DEMO_HILL_ENU_M``), sigma ``DEMO_HILL_SIGMA_M``.
DEMO_GROUND_AMSL_M = 584.0
DEMO_HILL_M = 60.0
DEMO_HILL_ENU_M = (235.0, -185.0)
DEMO_HILL_SIGMA_M = 70.0
DEMO_DEM_HALF_SIDE_M = 5000.0       # ArduPilot asks for 3 km grids around home: cover them
DEMO_DEM_SPACING_M = 10.0
DEMO_DEM_CRS = "EPSG:32611"         # UTM zone 11N: a projected CRS, as many DEMs are


def demo_ground_amsl_m(xy_enu_m) -> np.ndarray:
    """The synthetic demo terrain's height above the geoid at ENU points about ``DEMO_ORIGIN``."""
    xy = np.asarray(xy_enu_m, dtype=float).reshape(-1, 2)
    d2 = np.sum((xy - np.asarray(DEMO_HILL_ENU_M)) ** 2, axis=1)
    return DEMO_GROUND_AMSL_M + DEMO_HILL_M * np.exp(-0.5 * d2 / DEMO_HILL_SIGMA_M ** 2)


_DEMO_DEM_TAG = "synthetic demo terrain made by missionplan: not real terrain"


def is_demo_dem(path) -> bool:
    """``path`` is a demo DEM this module wrote (its description tag says so)."""
    try:
        import rasterio

        with rasterio.open(path) as ds:
            return ds.tags().get("DESCRIPTION") == _DEMO_DEM_TAG
    except Exception:  # noqa: BLE001 - anything unreadable is not ours
        return False


def check_demo_dem_path(path, what: str = "--out", *, force: bool = False) -> None:
    """The demo DEM replaces only a demo DEM this module wrote (or anything with ``force``)."""
    from pathlib import Path

    from .errors import InputError

    p = Path(path)
    if force or not p.exists() or p.is_dir() or p.stat().st_size == 0 or is_demo_dem(p):
        return
    raise InputError(f"{what} {p}: exists and is not the demo terrain missionplan wrote; missionplan "
                     "replaces only files it wrote (give another path, remove the file, or --force)")


def demo_terrain(dem: str, out, *, force: bool = False, say=lambda _text: None, file: bool = False):
    """``demo --terrain [DEM]``: that DEM opened, or with "" the synthetic demo DEM written to
    ``out/demo_dem.tif`` (``file``: to the file ``out``, ``demo-terrain``), said through ``say``,
    and opened. It replaces only a demo DEM this module wrote, unless ``force``."""
    from pathlib import Path

    from .planning.terrain import open_dem

    if dem:
        return open_dem(dem)
    path = Path(out) if file else Path(out) / "demo_dem.tif"
    if file:
        from .files import check_writable_file

        check_writable_file(str(path), "--out")
    check_demo_dem_path(path, "--out", force=force)
    path.parent.mkdir(parents=True, exist_ok=True)
    say(f"wrote the {write_demo_dem(path)} to {path}")
    return open_dem(path)


def write_demo_dem(path) -> str:
    """Write the synthetic demo terrain as a GeoTIFF (float32, UTM zone 11N, 10 m) at ``path``;
    returns a one-line description. It is made up: a hill under one cluster of the demo
    targets, no real terrain."""
    import rasterio
    from pyproj import Transformer
    from rasterio.transform import from_origin

    from . import geo

    to_utm = Transformer.from_crs("EPSG:4326", DEMO_DEM_CRS, always_xy=True)
    to_wgs = Transformer.from_crs(DEMO_DEM_CRS, "EPSG:4326", always_xy=True)
    e0, n0 = to_utm.transform(DEMO_ORIGIN.lon_deg, DEMO_ORIGIN.lat_deg)
    s, half = DEMO_DEM_SPACING_M, DEMO_DEM_HALF_SIDE_M
    n = int(2 * half / s) + 1
    west, north = round(e0 - half - s / 2), round(n0 + half + s / 2)
    cols = west + s * (np.arange(n) + 0.5)
    rows = north - s * (np.arange(n) + 0.5)
    ge, gn = np.meshgrid(cols, rows)
    lon, lat = to_wgs.transform(ge.ravel(), gn.ravel())
    heights = demo_ground_amsl_m(geo.to_enu_xy(DEMO_ORIGIN, lat, lon)).reshape(n, n)
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1, dtype="float32",
                       crs=DEMO_DEM_CRS, transform=from_origin(west, north, s, s), nodata=-9999.0,
                       compress="deflate", predictor=3, tiled=True) as ds:
        ds.write(heights.astype(np.float32), 1)
        ds.update_tags(DESCRIPTION=_DEMO_DEM_TAG,
                       HILL=f"{DEMO_HILL_M:g} m Gaussian hill, sigma {DEMO_HILL_SIGMA_M:g} m, at ENU "
                            f"{DEMO_HILL_ENU_M} m about {DEMO_ORIGIN.lat_deg}, {DEMO_ORIGIN.lon_deg}")
        ds.set_band_unit(1, "metre")
    return (f"synthetic demo terrain (not real terrain): ground {DEMO_GROUND_AMSL_M:g} m AMSL with a "
            f"{DEMO_HILL_M:g} m hill under the dense crowd, {2 * half / 1000:g} km square, {s:g} m, "
            f"{DEMO_DEM_CRS}")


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
