"""The airspace of a plan: zones, rally points, a ceiling and a margin, read from a GeoJSON
FeatureCollection or a QGroundControl ``.plan``, and the region where a vehicle may stand.

Two values:

* ``AirspaceSpec`` (``missionplan.types``): the file as written, in WGS84, for plan.json, the
  fence and rally items and the map. ``read_airspace(path)`` reads it; every problem is one
  line naming the file and the feature, ``InputError`` (exit 2) for a malformed zone (fewer
  than 3 vertices, a self-intersecting ring, an unknown property, ...).
* ``ZoneAirspace``: the same in the plan's local ENU metres (shapely geometry), the world's
  ``Airspace`` (``planning.world``). ``ZoneAirspace.build(spec, origin)`` checks what makes a
  plan impossible (``InfeasibleError``, exit 3): home outside the inclusion area or inside an
  exclusion zone, no admissible position left, a rally point that is not admissible.

GeoJSON input::

    {"type": "FeatureCollection",
     "properties": {"max_alt_m": 80, "margin_m": 5},            # both optional
     "features": [
       {"type": "Feature", "properties": {"kind": "inclusion", "name": "field"},
        "geometry": {"type": "Polygon", "coordinates": [[[lon, lat], ...]]}},
       {"type": "Feature", "properties": {"kind": "exclusion", "name": "mast", "radius_m": 30},
        "geometry": {"type": "Point", "coordinates": [lon, lat]}},        # a circle
       {"type": "Feature", "properties": {"kind": "rally", "name": "r1", "alt_m": 25},
        "geometry": {"type": "Point", "coordinates": [lon, lat]}}]}

Feature properties: ``kind`` (inclusion, exclusion, rally; required), ``name``, ``description``,
``radius_m`` (circles), ``alt_m`` (rally points, metres above home). Anything else is refused,
so a misspelt ``radius`` never silently turns a circle into nothing.

**The admissible region.** A vehicle may stand where it is inside every inclusion zone
(ArduPilot's AC_PolyFence_loader and PX4's Geofence both breach outside any one of them) and
outside every exclusion zone, in both cases at least ``margin_m`` from the zone's
edge, and at or below the ceiling (above home, as FENCE_ALT_MAX). In ENU metres, with ``d`` the
margin: ``region = inclusions.buffer(-d) - exclusions.buffer(d)``, taken as the connected part
a vehicle can reach from home (a zone that cuts the area in two leaves the far side
unreachable). Shapely approximates arcs by chords; buffers use ``d / cos(pi / 4q)`` with ``q``
segments a quarter circle (and a centimetre more), and circles are circumscribed polygons
(exclusion) or inscribed ones (inclusion), so a point of the region, and any segment inside it,
is at least ``d`` from every zone. The transit stage plans its legs inside the same region.

A camera may look into a zone it may not enter: only the vehicle's position is constrained.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import geo
from ..errors import InfeasibleError, InputError
from ..types import AirspaceSpec, GeoOrigin, RallyPoint, Zone

KINDS = ("inclusion", "exclusion", "rally")
FEATURE_PROPERTIES = frozenset({"kind", "name", "description", "radius_m", "alt_m"})
TOP_PROPERTIES = frozenset({"max_alt_m", "margin_m"})
DEFAULT_MARGIN_M = 2.0           # ArduPilot's FENCE_MARGIN default
QUAD_SEGS = 4                    # buffer arcs: segments per quarter circle
CIRCLE_VERTICES = 48             # a circle zone as a polygon of this many vertices
_INFLATE = 1.0 / math.cos(math.pi / (4 * QUAD_SEGS))
_INSIDE_M = 0.01                 # projected points land this far inside the region
_SLACK_M = 0.01                  # buffers reach this much further (float and degree round-off)


# --------------------------------------------------------------------------- reading


def read_airspace(path: str | Path, *, margin_m: float | None = None,
                  max_alt_m: float | None = None) -> AirspaceSpec:
    """An airspace file (GeoJSON FeatureCollection or QGroundControl .plan) -> AirspaceSpec.

    ``margin_m`` / ``max_alt_m`` override the file's (a .plan has neither). InputError naming
    the file and the feature on anything malformed.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a directory, not an airspace file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read ({exc})") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: not JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from exc
    return parse_airspace(data, str(p), margin_m=margin_m, max_alt_m=max_alt_m)


def require_shapely() -> None:
    """InputError (exit 2) saying how to install shapely, when it is not installed."""
    try:
        import shapely  # noqa: F401
    except ImportError as exc:
        raise InputError("airspace: zones need shapely (pip install 'missionplan[airspace]')") from exc


def parse_airspace(data: Any, path: str = "<airspace>", *, margin_m: float | None = None,
                   max_alt_m: float | None = None) -> AirspaceSpec:
    """A parsed GeoJSON FeatureCollection or QGroundControl .plan -> AirspaceSpec."""
    require_shapely()
    if isinstance(data, dict) and data.get("type") == "FeatureCollection":
        spec = _parse_geojson(data, path)
    elif isinstance(data, dict) and data.get("fileType") == "Plan":
        spec = _parse_qgc(data, path)
    else:
        raise InputError(f"{path}: not an airspace file (expected a GeoJSON FeatureCollection or a "
                         "QGroundControl .plan)")
    if margin_m is not None:
        spec = AirspaceSpec(spec.zones, spec.rally, spec.max_alt_m,
                            _number(margin_m, f"{path}: margin_m", minimum=0.0), spec.source)
    if max_alt_m is not None:
        spec = AirspaceSpec(spec.zones, spec.rally, _number(max_alt_m, f"{path}: max_alt_m", positive=True),
                            spec.margin_m, spec.source)
    if not spec.zones and not spec.rally and spec.max_alt_m is None:
        raise InputError(f"{path}: no zones, rally points or ceiling: nothing to plan around")
    return spec


def _number(value: Any, where: str, *, positive: bool = False, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: expected a finite number, got {value!r}")
    v = float(value)
    if positive and v <= 0:
        raise InputError(f"{where}: must be > 0, got {v:g}")
    if minimum is not None and v < minimum:
        raise InputError(f"{where}: must be >= {minimum:g}, got {v:g}")
    return v


def _lon_lat(pos: Any, where: str) -> tuple[float, float]:
    """A GeoJSON position [lon, lat(, alt)] -> (lat, lon)."""
    if not isinstance(pos, (list, tuple)) or len(pos) not in (2, 3):
        raise InputError(f"{where}: expected a position [lon, lat], got {pos!r}")
    lon = _number(pos[0], where + " longitude")
    lat = _number(pos[1], where + " latitude")
    if not -90.0 <= lat <= 90.0 or not -180.0 <= lon <= 180.0:
        raise InputError(f"{where}: [{lon:g}, {lat:g}] is not a [longitude, latitude] in degrees")
    return lat, lon


def _ring(points: list[tuple[float, float]], where: str) -> tuple[tuple[float, float], ...]:
    """A polygon ring of (lat, lon): closing point and repeated vertices dropped, checked for
    at least 3 vertices and for crossing itself."""
    out: list[tuple[float, float]] = []
    for pt in points:
        if not out or pt != out[-1]:
            out.append(pt)
    if len(out) > 1 and out[0] == out[-1]:
        out.pop()
    if len(out) < 3:
        raise InputError(f"{where}: polygon has {len(out)} vertices; a zone needs at least 3")
    from shapely import Polygon
    from shapely.validation import explain_validity

    poly = Polygon([(lon, lat) for lat, lon in out])
    if not poly.is_valid:
        why = explain_validity(poly)
        if "Self-intersection" in why or "Ring Self-intersection" in why:
            at = why[why.find("[") + 1:why.find("]")] if "[" in why else ""
            raise InputError(f"{where}: polygon is self-intersecting (edges cross at lon lat {at})")
        raise InputError(f"{where}: polygon is not a valid ring ({why})")
    if poly.area <= 0.0:
        raise InputError(f"{where}: polygon has no area")
    return tuple(out)


def _parse_geojson(data: dict, path: str) -> AirspaceSpec:
    top = data.get("properties") or {}
    if not isinstance(top, dict):
        raise InputError(f"{path}: properties: expected an object")
    for key in top:
        if key not in TOP_PROPERTIES:
            raise InputError(f"{path}: properties: unknown property '{key}' (allowed: "
                             f"{', '.join(sorted(TOP_PROPERTIES))})")
    margin = _number(top["margin_m"], f"{path}: properties.margin_m", minimum=0.0) \
        if "margin_m" in top else DEFAULT_MARGIN_M
    ceiling = _number(top["max_alt_m"], f"{path}: properties.max_alt_m", positive=True) \
        if top.get("max_alt_m") is not None else None
    feats = data.get("features")
    if not isinstance(feats, list):
        raise InputError(f"{path}: features: expected a list of Features")
    zones: list[Zone] = []
    rally: list[RallyPoint] = []
    names: dict[str, int] = {}
    for i, f in enumerate(feats):
        where = f"{path}, feature {i}"
        if not isinstance(f, dict) or f.get("type") != "Feature":
            raise InputError(f"{where}: expected a GeoJSON Feature")
        props = f.get("properties") or {}
        if not isinstance(props, dict):
            raise InputError(f"{where}: properties: expected an object")
        name = props.get("name")
        if name is not None:
            if not isinstance(name, str) or not name.strip():
                raise InputError(f"{where}: name: expected a non-empty text, got {name!r}")
            where = f"{where} '{name}'"
        for key in props:
            if key not in FEATURE_PROPERTIES:
                raise InputError(f"{where}: unknown property '{key}' (allowed: "
                                 f"{', '.join(sorted(FEATURE_PROPERTIES))})")
        kind = props.get("kind")
        if kind not in KINDS:
            raise InputError(f"{where}: kind {kind!r} is not one of {', '.join(KINDS)}")
        name = name or f"{kind} {i}"
        if name in names:
            raise InputError(f"{where}: name '{name}' already used by feature {names[name]}")
        names[name] = i
        geom = f.get("geometry")
        if not isinstance(geom, dict):
            raise InputError(f"{where}: geometry: expected a Polygon or a Point")
        gtype = geom.get("type")
        coords = geom.get("coordinates")
        if kind == "rally":
            if gtype != "Point":
                raise InputError(f"{where}: a rally point is a Point, got {gtype!r}")
            if "radius_m" in props:
                raise InputError(f"{where}: radius_m is for circle zones, not rally points")
            if "alt_m" not in props:
                raise InputError(f"{where}: a rally point needs alt_m (metres above home)")
            lat, lon = _lon_lat(coords, f"{where}: coordinates")
            rally.append(RallyPoint(name, lat, lon, _number(props["alt_m"], f"{where}: alt_m", positive=True)))
            continue
        if "alt_m" in props:
            raise InputError(f"{where}: alt_m is for rally points; a zone's ceiling is the file's max_alt_m")
        if gtype == "Point":
            if "radius_m" not in props:
                raise InputError(f"{where}: a circle zone (a Point) needs radius_m")
            lat, lon = _lon_lat(coords, f"{where}: coordinates")
            zones.append(Zone(name, kind, center_lat_lon_deg=(lat, lon),
                              radius_m=_number(props["radius_m"], f"{where}: radius_m", positive=True)))
        elif gtype == "Polygon":
            if "radius_m" in props:
                raise InputError(f"{where}: radius_m is for circle zones (Points), not polygons")
            if not isinstance(coords, list) or not coords:
                raise InputError(f"{where}: coordinates: expected a list of rings")
            if len(coords) > 1:
                raise InputError(f"{where}: polygon holes are not supported (give the hole as a zone "
                                 "of its own)")
            ring = coords[0]
            if not isinstance(ring, list):
                raise InputError(f"{where}: coordinates[0]: expected a list of positions")
            pts = [_lon_lat(p, f"{where}: coordinates[0][{k}]") for k, p in enumerate(ring)]
            zones.append(Zone(name, kind, vertices_lat_lon_deg=_ring(pts, where)))
        else:
            raise InputError(f"{where}: geometry {gtype!r} is not supported (Polygon or Point)")
    return AirspaceSpec(tuple(zones), tuple(rally), ceiling, margin, path)


def _parse_qgc(data: dict, path: str) -> AirspaceSpec:
    zones: list[Zone] = []
    rally: list[RallyPoint] = []
    fence = data.get("geoFence") or {}
    if not isinstance(fence, dict):
        raise InputError(f"{path}: geoFence: expected an object")

    def latlon(pos, where):
        if not isinstance(pos, list) or len(pos) < 2:
            raise InputError(f"{where}: expected [lat, lon], got {pos!r}")
        lat, lon = _number(pos[0], where + " latitude"), _number(pos[1], where + " longitude")
        if not -90.0 <= lat <= 90.0 or not -180.0 <= lon <= 180.0:
            raise InputError(f"{where}: [{lat:g}, {lon:g}] is not a [latitude, longitude] in degrees")
        return lat, lon

    for i, poly in enumerate(fence.get("polygons") or []):
        where = f"{path}, geoFence.polygons[{i}]"
        if not isinstance(poly, dict) or not isinstance(poly.get("polygon"), list):
            raise InputError(f"{where}: expected an object with a polygon list")
        kind = "inclusion" if poly.get("inclusion", True) else "exclusion"
        pts = [latlon(p, f"{where}.polygon[{k}]") for k, p in enumerate(poly["polygon"])]
        zones.append(Zone(f"polygon {i}", kind, vertices_lat_lon_deg=_ring(pts, where)))
    for i, circ in enumerate(fence.get("circles") or []):
        where = f"{path}, geoFence.circles[{i}]"
        c = circ.get("circle") if isinstance(circ, dict) else None
        if not isinstance(c, dict):
            raise InputError(f"{where}: expected an object with a circle")
        kind = "inclusion" if circ.get("inclusion", True) else "exclusion"
        lat, lon = latlon(c.get("center"), f"{where}.circle.center")
        zones.append(Zone(f"circle {i}", kind, center_lat_lon_deg=(lat, lon),
                          radius_m=_number(c.get("radius"), f"{where}.circle.radius", positive=True)))
    points = (data.get("rallyPoints") or {}).get("points") or []
    for i, pt in enumerate(points):
        where = f"{path}, rallyPoints.points[{i}]"
        lat, lon = latlon(pt, where)
        if len(pt) < 3:
            raise InputError(f"{where}: expected [lat, lon, alt]")
        rally.append(RallyPoint(f"rally {i}", lat, lon, _number(pt[2], f"{where} altitude", positive=True)))
    return AirspaceSpec(tuple(zones), tuple(rally), None, DEFAULT_MARGIN_M, path)


# --------------------------------------------------------------------------- plan.json


def spec_to_dict(spec: AirspaceSpec) -> dict[str, Any]:
    """The airspace for plan.json (WGS84, as written)."""
    zones = []
    for z in spec.zones:
        entry: dict[str, Any] = {"name": z.name, "kind": z.kind}
        if z.is_circle:
            entry["center_lat_lon_deg"] = list(z.center_lat_lon_deg)
            entry["radius_m"] = z.radius_m
        else:
            entry["vertices_lat_lon_deg"] = [list(v) for v in z.vertices_lat_lon_deg]
        zones.append(entry)
    return {"source": spec.source, "max_alt_m": spec.max_alt_m, "margin_m": spec.margin_m,
            "zones": zones,
            "rally": [{"name": r.name, "lat_deg": r.lat_deg, "lon_deg": r.lon_deg, "alt_m": r.alt_m}
                      for r in spec.rally]}


def spec_from_dict(d: Any, where: str = "airspace") -> AirspaceSpec:
    """Inverse of ``spec_to_dict``; ValueError/KeyError/TypeError on a malformed block (the
    plan reader turns them into its PlanFileError)."""
    zones = []
    for z in d["zones"]:
        if "radius_m" in z:
            zones.append(Zone(str(z["name"]), str(z["kind"]),
                              center_lat_lon_deg=tuple(float(v) for v in z["center_lat_lon_deg"]),
                              radius_m=float(z["radius_m"])))
        else:
            zones.append(Zone(str(z["name"]), str(z["kind"]),
                              vertices_lat_lon_deg=tuple((float(a), float(b))
                                                         for a, b in z["vertices_lat_lon_deg"])))
        if zones[-1].kind not in ("inclusion", "exclusion"):
            raise ValueError(f"{where}: zone {zones[-1].name!r} has kind {zones[-1].kind!r}")
    rally = tuple(RallyPoint(str(r["name"]), float(r["lat_deg"]), float(r["lon_deg"]), float(r["alt_m"]))
                  for r in d.get("rally", ()))
    ceiling = d.get("max_alt_m")
    return AirspaceSpec(tuple(zones), rally, None if ceiling is None else float(ceiling),
                        float(d.get("margin_m", DEFAULT_MARGIN_M)), str(d.get("source", "<plan>")))


def geojson_features(spec: AirspaceSpec) -> list[dict[str, Any]]:
    """The zones (polygons; circles as 48-gons) and rally points as GeoJSON features for the map
    (plan.geojson, the log's /plan/geo)."""
    feats = []
    for z in spec.zones:
        ring = [[round(lon, 8), round(lat, 8)] for lat, lon in _zone_ring_lat_lon(z)]
        colour = "#2ca02c" if z.kind == "inclusion" else "#d62728"
        label = f"{z.kind} zone {z.name}" + (f" (radius {z.radius_m:g} m)" if z.is_circle else "")
        feats.append({"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [ring + [ring[0]]]},
                      "properties": {"kind": f"{z.kind}_zone", "zone": z.name, "name": label,
                                     "style": {"color": colour, "weight": 2, "fill": z.kind == "exclusion"}}})
    for r in spec.rally:
        feats.append({"type": "Feature",
                      "geometry": {"type": "Point", "coordinates": [round(r.lon_deg, 8), round(r.lat_deg, 8)]},
                      "properties": {"kind": "rally_point", "name": f"rally {r.name} ({r.alt_m:g} m)",
                                     "alt_m": r.alt_m}})
    return feats


def plan_features(plan: dict[str, Any]) -> list[dict[str, Any]]:
    """Zones, rally points and transit paths of a plan.json document, as GeoJSON features
    (``plan.geojson``, and the log's map channel of a plan read back); [] for a plan without."""
    from .transit import transit_from_dict, transit_geojson_features

    feats: list[dict[str, Any]] = []
    try:
        if isinstance(plan.get("airspace"), dict):
            feats += geojson_features(spec_from_dict(plan["airspace"]))
        if isinstance(plan.get("transit"), dict):
            ends = {v["name"]: (v["lon_deg"], v["lat_deg"]) for v in plan.get("vehicles", [])}
            feats += transit_geojson_features(transit_from_dict(plan["transit"]), ends)
    except (KeyError, TypeError, ValueError):
        return feats                 # a damaged block: the map shows what could be read
    return feats


def _zone_ring_lat_lon(z: Zone) -> list[tuple[float, float]]:
    if not z.is_circle:
        return list(z.vertices_lat_lon_deg)
    lat0, lon0 = z.center_lat_lon_deg
    o = GeoOrigin(lat0, lon0, 0.0)
    ang = np.linspace(0.0, 2.0 * math.pi, CIRCLE_VERTICES, endpoint=False)
    xy = np.column_stack([np.cos(ang), np.sin(ang)]) * float(z.radius_m)
    lat, lon = geo.from_enu_ground(o, xy)
    return list(zip(lat.tolist(), lon.tolist()))


def describe_spec(spec: AirspaceSpec) -> str:
    inc = sum(z.kind == "inclusion" for z in spec.zones)
    exc = sum(z.kind == "exclusion" for z in spec.zones)
    parts = [f"{inc} inclusion and {exc} exclusion zone(s)", f"{len(spec.rally)} rally point(s)"]
    parts.append(f"ceiling {spec.max_alt_m:g} m" if spec.max_alt_m is not None else "no ceiling")
    parts.append(f"margin {spec.margin_m:g} m")
    return f"airspace {spec.source}: " + ", ".join(parts)


# --------------------------------------------------------------------------- local geometry


@dataclass(frozen=True)
class ZoneGeometry:
    """One zone in ENU metres: ``shape`` the zone itself (a circle: its polygon), for the
    pictures and the transit; ``centre``/``radius_m`` of a circle for exact distances."""

    zone: Zone
    shape: Any
    centre: tuple[float, float] | None = None
    radius_m: float | None = None

    def distance_m(self, xy: np.ndarray) -> np.ndarray:
        """Distance of each point from the zone's forbidden side (0 on it): for an exclusion
        zone from the zone, for an inclusion zone from outside it."""
        import shapely

        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if self.centre is not None:
            r = np.hypot(xy[:, 0] - self.centre[0], xy[:, 1] - self.centre[1])
            d = r - self.radius_m if self.zone.kind == "exclusion" else self.radius_m - r
            return np.maximum(d, 0.0)
        pts = shapely.points(xy)
        if self.zone.kind == "exclusion":
            return shapely.distance(self.shape, pts)
        inside = shapely.contains_xy(self.shape, xy[:, 0], xy[:, 1])
        return np.where(inside, shapely.distance(self.shape.exterior, pts), 0.0)


@dataclass(frozen=True)
class ZoneAirspace:
    """An airspace in the plan's ENU frame: the ``Airspace`` of ``planning.world``.

    ``region`` is the admissible region (see the module doc) reachable from home; ``admissible``
    tests points against it and the ceiling, ``project`` moves points to its nearest point,
    ``clearance_m`` gives each point's distance from the nearest zone edge (and its name).
    """

    spec: AirspaceSpec
    origin: GeoOrigin
    zones: tuple[ZoneGeometry, ...]
    region: Any                      # shapely Polygon, prepared
    home_enu_m: tuple[float, float] = (0.0, 0.0)
    rally_enu_m: tuple[tuple[float, float], ...] = ()
    _inner: Any = field(default=None, repr=False, compare=False)

    @property
    def margin_m(self) -> float:
        return self.spec.margin_m

    @property
    def max_alt_m(self) -> float | None:
        return self.spec.max_alt_m

    @property
    def has_zones(self) -> bool:
        return bool(self.zones)

    @classmethod
    def build(cls, spec: AirspaceSpec, origin: GeoOrigin, home_enu_m=(0.0, 0.0),
              extent_m: float = 0.0) -> "ZoneAirspace":
        """The spec in ENU metres about ``origin``. ``extent_m``: how far the area of interest
        reaches from the origin (the box standing for "everywhere" without an inclusion zone).
        InfeasibleError naming the zone for home outside the inclusion area or inside an
        exclusion zone, no admissible position left, or an inadmissible rally point."""
        require_shapely()
        import shapely
        from shapely import Point, Polygon, box
        from shapely.ops import unary_union

        geoms: list[ZoneGeometry] = []
        for z in spec.zones:
            if z.is_circle:
                c = geo.to_enu_xy(origin, [z.center_lat_lon_deg[0]], [z.center_lat_lon_deg[1]])[0]
                n = CIRCLE_VERTICES
                r = float(z.radius_m) / math.cos(math.pi / n) if z.kind == "exclusion" else float(z.radius_m)
                ang = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
                shape = Polygon(np.column_stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)]))
                geoms.append(ZoneGeometry(z, shape, (float(c[0]), float(c[1])), float(z.radius_m)))
            else:
                lat, lon = zip(*z.vertices_lat_lon_deg)
                xy = geo.to_enu_xy(origin, np.array(lat), np.array(lon))
                shape = Polygon(xy)
                if not shape.is_valid:        # valid in degrees, crossing once projected: refuse
                    raise InputError(f"{spec.source}: zone '{z.name}' is self-intersecting")
                geoms.append(ZoneGeometry(z, shape))
        d = float(spec.margin_m) * _INFLATE + (_SLACK_M if spec.margin_m > 0 else 0.0)
        home = Point(*home_enu_m)
        inclusions = [g for g in geoms if g.zone.kind == "inclusion"]
        exclusions = [g for g in geoms if g.zone.kind == "exclusion"]
        for g in inclusions:
            if not g.shape.covers(home):
                raise InfeasibleError(f"{spec.source}: home lies outside inclusion zone '{g.zone.name}' "
                                      "(a vehicle must start inside every inclusion zone)")
        for g in exclusions:
            if g.shape.covers(home):
                raise InfeasibleError(f"{spec.source}: home lies inside exclusion zone '{g.zone.name}'")
        if inclusions:
            area = inclusions[0].shape
            for g in inclusions[1:]:
                area = area.intersection(g.shape)
            free = area.buffer(-d, quad_segs=QUAD_SEGS) if d > 0 else area
        else:
            reach = max([extent_m, float(np.hypot(*home_enu_m))]
                        + [float(np.abs(np.asarray(g.shape.bounds)).max()) for g in geoms]) + 5000.0
            free = box(-reach, -reach, reach, reach)
        if exclusions:
            blocked = unary_union([g.shape.buffer(d, quad_segs=QUAD_SEGS) if d > 0 else g.shape
                                   for g in exclusions])
            free = free.difference(blocked)
        parts = [p for p in getattr(free, "geoms", [free]) if isinstance(p, Polygon) and p.area > 0]
        if not parts:
            names = ", ".join(f"'{g.zone.name}'" for g in geoms)
            raise InfeasibleError(f"{spec.source}: zones {names} with margin {spec.margin_m:g} m leave no "
                                  "admissible position")
        # the part a vehicle can reach from home: the one containing it, else the nearest
        region = min(parts, key=lambda p: (not p.covers(home), p.distance(home)))
        shapely.prepare(region)
        inner = region.buffer(-_INSIDE_M)
        if inner.is_empty:
            inner = region
        rally_xy = []
        for r in spec.rally:
            xy = geo.to_enu_xy(origin, [r.lat_deg], [r.lon_deg])[0]
            rally_xy.append((float(xy[0]), float(xy[1])))
        out = cls(spec, origin, tuple(geoms), region, (float(home_enu_m[0]), float(home_enu_m[1])),
                  tuple(rally_xy), inner)
        for r, xy in zip(spec.rally, rally_xy):
            if spec.max_alt_m is not None and r.alt_m > spec.max_alt_m:
                raise InfeasibleError(f"{spec.source}: rally point '{r.name}' at {r.alt_m:g} m is above the "
                                      f"ceiling of {spec.max_alt_m:g} m")
            for g in geoms:
                if g.distance_m(np.array([xy]))[0] <= 0.0:
                    side = "inside" if g.zone.kind == "exclusion" else "outside"
                    raise InfeasibleError(f"{spec.source}: rally point '{r.name}' lies {side} "
                                          f"{g.zone.kind} zone '{g.zone.name}'")
        return out

    # ---------------------------------------------------------------- the Airspace protocol
    def admissible(self, xy_enu_m: np.ndarray, alt_m: float | np.ndarray = 0.0) -> np.ndarray:
        import shapely

        xy = np.asarray(xy_enu_m, dtype=float).reshape(-1, 2)
        ok = shapely.contains_xy(self.region, xy[:, 0], xy[:, 1])
        if self.spec.max_alt_m is not None:
            ok &= np.asarray(alt_m, dtype=float) <= self.spec.max_alt_m + 1e-9
        return ok

    def admissible_xy(self, xy_enu_m: np.ndarray) -> np.ndarray:
        """``admissible`` in the plane (the ceiling checked once per vehicle, ``check_altitude``)."""
        import shapely

        xy = np.asarray(xy_enu_m, dtype=float).reshape(-1, 2)
        return shapely.contains_xy(self.region, xy[:, 0], xy[:, 1])

    def describe(self) -> str:
        return describe_spec(self.spec)

    # ---------------------------------------------------------------- helpers of the stages
    def check_altitude(self, name: str, alt_m: float) -> None:
        """InfeasibleError when the ceiling leaves vehicle ``name`` no admissible pose."""
        if self.spec.max_alt_m is not None and alt_m > self.spec.max_alt_m + 1e-9:
            raise InfeasibleError(f"{self.spec.source}: the ceiling of {self.spec.max_alt_m:g} m removes every "
                                  f"admissible pose of vehicle '{name}' (it flies at {alt_m:g} m)")

    def project(self, xy_enu_m: np.ndarray) -> np.ndarray:
        """Each point, or the region's nearest point to it (a centimetre inside) if it is not
        admissible: the best translation of a rigid match for a fixed heading (see
        ``planning.constrained``)."""
        import shapely

        xy = np.asarray(xy_enu_m, dtype=float).reshape(-1, 2).copy()
        bad = ~self.admissible_xy(xy)
        if bad.any():
            lines = shapely.shortest_line(shapely.points(xy[bad]), self._inner)
            ends = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 1]
            xy[bad] = ends
            still = ~self.admissible_xy(xy[bad])
            if still.any():          # a sliver thinner than the nudge: the boundary point itself
                lines = shapely.shortest_line(shapely.points(xy[bad][still]), self.region)
                idx = np.flatnonzero(bad)[still]
                xy[idx] = shapely.get_coordinates(lines).reshape(-1, 2, 2)[:, 1]
        return xy

    def clearance_m(self, xy_enu_m: np.ndarray) -> tuple[np.ndarray, list[str | None]]:
        """Each point's distance from the nearest zone's forbidden side (inf without zones) and
        that zone's name."""
        xy = np.asarray(xy_enu_m, dtype=float).reshape(-1, 2)
        if not self.zones:
            return np.full(len(xy), np.inf), [None] * len(xy)
        d = np.vstack([g.distance_m(xy) for g in self.zones])
        k = np.argmin(d, axis=0)
        return d[k, np.arange(len(xy))], [self.zones[int(i)].zone.name for i in k]

    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the zones (the region without inclusion zones is a big box)."""
        from shapely.ops import unary_union

        if not self.zones:
            return self.region.bounds
        return unary_union([g.shape for g in self.zones]).bounds


def local_airspace(spec: AirspaceSpec | None, origin: GeoOrigin, home_enu_m=(0.0, 0.0),
                   extent_m: float = 0.0):
    """The world's airspace for a spec: ``ZoneAirspace`` or, for None, ``world.OpenSky``."""
    if spec is None:
        from .world import OpenSky

        return OpenSky()
    return ZoneAirspace.build(spec, origin, home_enu_m, extent_m)
