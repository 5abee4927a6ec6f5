"""The transit stage: each deployed vehicle's way from its launch pad to its pose and back.

Deployment + world -> ``Transit`` (``missionplan.types``): per vehicle the via waypoints of the
outbound leg (pad -> pose, after take-off) and of the inbound leg (pose -> pad, before the
landing), its length against the straight leg, and its clearance from the zones. Missions
are built from deployment + transit (``vehicles.mission.build_mission`` gets the via points).

**Legs around zones.** A straight leg is kept where it lies inside the airspace's admissible
region (``planning.airspace``: inside the inclusion area and outside every exclusion zone, by
the margin). Elsewhere the leg is the shortest path inside that region: in a polygon with
holes the shortest path between two points is a polyline that bends only at reflex vertices
of the region (the corners of the buffered exclusion zones, the inner corners of the shrunk
inclusion area), so it is found exactly, for the polygonal region, on the visibility graph of
those vertices (an edge wherever the segment lies in the region; shapely, vectorised) by
Dijkstra (scipy). The graph is built once per plan; each vehicle adds its two ends. The
inbound leg is the outbound one reversed. A pad inside a zone's margin (but outside the zone)
first leaves the margin to the region's nearest point (a 'margin' waypoint).

Extending it: a stage that needs more of the legs (climbing first where a leg comes too close
to the ground, deconflicted altitudes per vehicle, launch pads of their own, the predicted
separation) takes this ``Transit`` and returns a new one: ``VehicleTransit`` keeps the pad,
the altitude and the waypoints (each with its ``reason``), and ``Transit`` the fleet's
``predicted_min_separation_m``.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from .. import geo
from ..types import Deployment, Transit, VehicleTransit, Waypoint

_COVER_TOL_M = 1e-6


class _Graph:
    """The visibility graph of a region's reflex vertices (built once, queried per vehicle)."""

    def __init__(self, region):
        import shapely
        from shapely.geometry.polygon import orient

        self.region = orient(region, 1.0)        # exterior ccw, holes cw: free space on the left
        self.tol = self.region.buffer(_COVER_TOL_M)
        shapely.prepare(self.tol)
        nodes = []
        for ring in [self.region.exterior, *self.region.interiors]:
            pts = np.asarray(ring.coords)[:-1]
            prev, nxt = np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0)
            a, b = pts - prev, nxt - pts
            cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
            nodes.append(pts[cross < 0])                # a right turn: a reflex corner of the region
        self.nodes = np.vstack(nodes) if nodes else np.zeros((0, 2))
        n = len(self.nodes)
        self.weights = np.zeros((n, n))
        if n > 1:
            i, j = np.triu_indices(n, 1)
            ok = self._visible(self.nodes[i], self.nodes[j])
            w = np.hypot(*(self.nodes[i] - self.nodes[j]).T)
            self.weights[i[ok], j[ok]] = w[ok]
            self.weights[j[ok], i[ok]] = w[ok]

    def _visible(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        import shapely

        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        return shapely.covers(self.tol, lines)

    def clear(self, a, b) -> bool:
        return bool(self._visible(np.asarray([a], float), np.asarray([b], float))[0])

    def path(self, a, b) -> list[tuple[float, float]] | None:
        """The via points of the shortest path from ``a`` to ``b`` inside the region ([] when
        the straight segment is clear; None when no path exists)."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra

        if self.clear(a, b):
            return []
        n = len(self.nodes)
        ends = np.asarray([a, b], dtype=float)
        w = np.zeros((n + 2, n + 2))
        w[:n, :n] = self.weights
        for k in range(2):
            ok = self._visible(np.repeat(ends[k:k + 1], n, axis=0), self.nodes)
            d = np.hypot(*(self.nodes - ends[k]).T)
            w[n + k, :n][ok] = d[ok]
            w[:n, n + k][ok] = d[ok]
        dist, pred = dijkstra(csr_matrix(w), directed=False, indices=n, return_predecessors=True)
        if not np.isfinite(dist[n + 1]):
            return None
        out = []
        k = pred[n + 1]
        while k != n and k >= 0:
            out.append((float(self.nodes[k][0]), float(self.nodes[k][1])))
            k = pred[k]
        return out[::-1]


def _length(points: Sequence[Sequence[float]]) -> float:
    pts = np.asarray(points, dtype=float)
    return float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0


def path_clearance_m(airspace: Any, points: Sequence[Sequence[float]]) -> float | None:
    """The least distance of the polyline through ``points`` from any zone's forbidden side
    (None without zones): exact for circles, shapely's for polygons."""
    import shapely
    from shapely import LineString, Point

    zones = getattr(airspace, "zones", ())
    if not zones:
        return None
    pts = np.asarray(points, dtype=float)
    line = LineString(pts) if len(pts) > 1 else Point(pts[0])
    best = math.inf
    for g in zones:
        if g.centre is not None:
            d_centre = shapely.distance(Point(g.centre), line)
            if g.zone.kind == "exclusion":
                d = d_centre - g.radius_m
            else:
                far = max(math.hypot(p[0] - g.centre[0], p[1] - g.centre[1]) for p in pts)
                d = g.radius_m - far
        elif g.zone.kind == "exclusion":
            d = shapely.distance(g.shape, line)
        else:
            d = shapely.distance(g.shape.exterior, line) if g.shape.covers(line) else 0.0
        best = min(best, max(d, 0.0))
    return float(best)


def plan_transit(deployment: Deployment, airspace: Any = None, *,
                 pads_enu_m: dict[str, tuple[float, float]] | None = None) -> Transit:
    """Legs from each vehicle's pad (default: home) to its pose and back, around the zones.

    ``airspace``: the world's airspace (``planning.airspace.ZoneAirspace``; None or
    ``world.OpenSky``: every leg straight). Raises nothing for a reachable pose: poses are
    planned inside the region reachable from home.
    """
    origin = deployment.origin
    home = geo.to_enu_xy(origin, [deployment.home_lat_deg], [deployment.home_lon_deg])[0]
    region = getattr(airspace, "region", None)
    zoned = region is not None and bool(getattr(airspace, "zones", ()))
    graph = _Graph(region) if zoned else None
    out = []
    for pose in deployment.poses:
        pad = tuple(float(v) for v in (pads_enu_m or {}).get(pose.name, home))
        goal = (float(pose.x_enu_m), float(pose.y_enu_m))
        via: list[tuple[float, float]] = []
        reasons: list[str] = []
        if graph is not None:
            start = pad
            if not airspace.admissible_xy(np.array([pad]))[0]:
                start = tuple(float(v) for v in airspace.project(np.array([pad]))[0])
                via.append(start)
                reasons.append("margin")
            around = graph.path(start, goal)
            if around is None:
                from ..errors import InfeasibleError

                raise InfeasibleError(f"vehicle '{pose.name}': no transit inside the admissible region "
                                      "from its pad to its pose")
            via += around
            reasons += ["around"] * len(around)
        alt = float(pose.alt_m)
        wps = []
        if via:
            lat, lon = geo.from_enu_ground(origin, np.asarray(via))
            wps = [Waypoint(x, y, alt, float(la), float(lo), r)
                   for (x, y), la, lo, r in zip(via, lat, lon, reasons)]
        inbound = tuple(Waypoint(w.x_enu_m, w.y_enu_m, w.alt_m, w.lat_deg, w.lon_deg, w.reason)
                        for w in reversed(wps))
        pts = [pad, *via, goal]
        p_lat, p_lon = geo.from_enu_ground(origin, np.asarray([pad]))
        out.append(VehicleTransit(
            name=pose.name, pad_enu_m=pad, pad_lat_deg=float(p_lat[0]), pad_lon_deg=float(p_lon[0]),
            alt_m=alt, outbound=tuple(wps), inbound=inbound, length_m=_length(pts),
            straight_m=_length([pad, goal]),
            clearance_m=path_clearance_m(airspace, pts) if zoned else None))
    return Transit(vehicles=tuple(out))


# --------------------------------------------------------------------------- plan.json


def _wp_to_dict(w: Waypoint) -> dict[str, Any]:
    out = {"lat_deg": w.lat_deg, "lon_deg": w.lon_deg, "alt_m": w.alt_m, "x_enu_m": w.x_enu_m,
           "y_enu_m": w.y_enu_m, "reason": w.reason}
    if w.hold_s:
        out["hold_s"] = w.hold_s
    return out


def _wp_from_dict(d: dict) -> Waypoint:
    return Waypoint(float(d["x_enu_m"]), float(d["y_enu_m"]), float(d["alt_m"]), float(d["lat_deg"]),
                    float(d["lon_deg"]), str(d.get("reason", "around")), float(d.get("hold_s", 0.0)))


def transit_to_dict(transit: Transit) -> dict[str, Any]:
    out = {"predicted_min_separation_m": transit.predicted_min_separation_m,
           "vehicles": [{"name": v.name, "pad_lat_deg": v.pad_lat_deg, "pad_lon_deg": v.pad_lon_deg,
                         "pad_enu_m": list(v.pad_enu_m), "alt_m": v.alt_m,
                         "outbound": [_wp_to_dict(w) for w in v.outbound],
                         "inbound": [_wp_to_dict(w) for w in v.inbound],
                         "length_m": v.length_m, "straight_m": v.straight_m,
                         "clearance_m": v.clearance_m, "land": v.land} for v in transit.vehicles]}
    if transit.separation is not None:
        out["separation"] = transit.separation
    return out


def transit_from_dict(d: dict) -> Transit:
    """Inverse of ``transit_to_dict`` (KeyError/TypeError/ValueError on a malformed block)."""
    vehicles = []
    for v in d["vehicles"]:
        vehicles.append(VehicleTransit(
            name=str(v["name"]), pad_enu_m=tuple(float(x) for x in v["pad_enu_m"]),
            pad_lat_deg=float(v["pad_lat_deg"]), pad_lon_deg=float(v["pad_lon_deg"]),
            alt_m=float(v["alt_m"]), outbound=tuple(_wp_from_dict(w) for w in v.get("outbound", ())),
            inbound=tuple(_wp_from_dict(w) for w in v.get("inbound", ())),
            length_m=float(v.get("length_m", 0.0)), straight_m=float(v.get("straight_m", 0.0)),
            clearance_m=None if v.get("clearance_m") is None else float(v["clearance_m"]),
            land=bool(v.get("land", False))))
    sep = d.get("predicted_min_separation_m")
    return Transit(vehicles=tuple(vehicles), predicted_min_separation_m=None if sep is None else float(sep),
                   separation=d.get("separation"))


def transit_geojson_features(transit: Transit, poses_lon_lat: dict[str, tuple[float, float]]) -> list[dict]:
    """Each vehicle's outbound path (pad, via points, pose) as a LineString for the map."""
    feats = []
    for v in transit.vehicles:
        end = poses_lon_lat.get(v.name)
        if end is None:
            continue
        coords = [[round(v.pad_lon_deg, 8), round(v.pad_lat_deg, 8)]]
        coords += [[round(w.lon_deg, 8), round(w.lat_deg, 8)] for w in v.outbound]
        coords.append([round(end[0], 8), round(end[1], 8)])
        feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
                      "properties": {"kind": "transit", "vehicle": v.name,
                                     "name": f"{v.name} transit ({v.length_m:.0f} m, {len(v.outbound)} via)",
                                     "style": {"color": "#555555", "weight": 1, "dashArray": "4 4"}}})
    return feats
