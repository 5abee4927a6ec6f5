"""Chains the stages and decides policy. Stages never import each other; this module does.

    Targets -> LocalTargets -> Clusters --+
    FleetSpec -> SensorModels ------------+-> MatchMatrix -> Assignment -> Deployment -> Transit -> plan.json

The world (``planning.world``: the airspace, ``planning.airspace``; the ground, a DEM's,
``planning.terrain``) is made once the local frame is known and shapes the match
(``planning.constrained``; over a DEM a second match on the terrain footprints), the detections
search and the transit; with zones, the same plan is also made without them, for the detections
they cost.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import __version__, geo
from ..errors import InfeasibleError, InputError
from ..types import (Assignment, Clusters, Deployment, FleetSpec, GeoOrigin, LocalTargets,
                    MatchMatrix, Targets)


@dataclass
class PlanResult:
    targets: Targets
    local: LocalTargets
    fleet: FleetSpec
    clusters: Clusters
    matrix: MatchMatrix
    assignment: Assignment
    deployment: Deployment
    seed: int
    matcher: str
    timings_s: dict[str, float] = field(default_factory=dict)
    plan: dict[str, Any] = field(default_factory=dict)
    objective: str = "emd"                 # 'detections' | 'emd' (see missionplan.planning.objective)
    objective_requested: str = "emd"       # as asked: 'auto' | 'detections' | 'emd'
    detections: Any = None                 # objective.DetectionResult with 'detections'
    swarm: Any = None                      # swarm.SwarmReport of the match stage
    terrain: Any = None                    # terrain.DemInfo of the DEM planned over, None on flat ground

    @property
    def ground(self):
        """The ground of the plan's world when it is a DEM's (``terrain.DemGround``), else None."""
        g = getattr(self.world, "ground", None)
        return g if self.terrain is not None else None
    world: Any = None                      # world.World the plan was made in
    free: Any = None                       # with zones: the Deployment planned without them
    constrained: list = field(default_factory=list)   # constrained.ConstrainedPair per moved match


def localise(targets: Targets, fleet: FleetSpec, terrain=None) -> tuple[LocalTargets, float, float]:
    """Pick the ENU origin (fleet home, else the targets' centre) and project the targets.
    Over a DEM (``terrain``, a ``terrain.Dem``) the origin's altitude is the ground's at home
    (metres above the geoid); else 0."""
    if fleet.home_lat_deg is not None:
        origin = GeoOrigin(fleet.home_lat_deg, fleet.home_lon_deg, 0.0)
    else:
        lat0 = float((targets.lat_deg.min() + targets.lat_deg.max()) / 2)
        # longitude centre taken on the circle so that data across the antimeridian works
        lon_rad = np.radians(targets.lon_deg)
        lon0 = float(np.degrees(np.arctan2(np.sin(lon_rad).mean(), np.cos(lon_rad).mean())))
        origin = GeoOrigin(lat0, lon0, 0.0)
    if terrain is not None:
        alt = float(terrain.height_amsl_m(origin.lat_deg, origin.lon_deg)[0])
        if not np.isfinite(alt):
            raise InputError(f"{terrain.source}: home at {origin.lat_deg:.6f}, {origin.lon_deg:.6f} is "
                             "outside the DEM's coverage (or over no-data)")
        origin = GeoOrigin(origin.lat_deg, origin.lon_deg, alt)
    xy = geo.to_enu_xy(origin, targets.lat_deg, targets.lon_deg)
    span_m = float(np.ptp(xy, axis=0).max()) if len(xy) > 1 else 0.0
    if span_m > 200_000:
        raise InfeasibleError(f"{targets.source}: targets span {span_m / 1000:.0f} km; a deployment area "
                              "must fit a local tangent plane (< 200 km)")
    local = LocalTargets(xy_enu_m=xy, weight=targets.weight, ids=targets.ids, origin=origin)
    home_lat = fleet.home_lat_deg if fleet.home_lat_deg is not None else origin.lat_deg
    home_lon = fleet.home_lon_deg if fleet.home_lon_deg is not None else origin.lon_deg
    return local, home_lat, home_lon


def plan(targets: Targets, fleet: FleetSpec, *, seed: int = 0, clusters: int | None = None,
         matcher: str = "auto", workers: int | None = None,
         objective: str = "auto", dask: str | None = None,
         progress: Callable[[str], None] | None = None, airspace=None, terrain=None,
         hold_s: float | None = None) -> PlanResult:
    """Plan a deployment. ``objective``: 'detections' (maximise the fleet's expected
    detections, starting from the earth-mover poses), 'emd' (the paper's: assignment on the
    earth-mover costs, poses from the matches) or 'auto' (detections up to
    ``objective.AUTO_DETECTIONS_MAX_VEHICLES`` vehicles, emd above; the plan records which ran).
    ``progress(text)`` hears each stage as it starts (the CLI shows it on a terminal).
    ``airspace``: an ``AirspaceSpec`` (``planning.airspace.read_airspace``) to plan around;
    None: open sky.

    ``terrain``: a ``terrain.Dem`` (``terrain.open_dem``), None for flat ground. Over a DEM the
    origin's altitude is the ground's at home, every vehicle's ``altitude_m`` is above the
    ground under its pose (fleet ``altitude_reference = "home"`` keeps it above home), the
    matcher samples each sensor's footprint on the terrain at its earth-mover pose (a second
    match, see ``_terrain_matches``), the detections objective and the coverage figures score
    poses on the terrain (slopes, slant range, ridges hiding targets), and each pose gets its
    ground height, AGL and the altitude to climb to before its transit where the legs would pass
    closer than ``terrain.DEFAULT_CLEARANCE_M`` to the ground.

    ``hold_s``: the hold at the poses the flight's separation is predicted with (None: the
    vehicles hold their poses until told otherwise); the launch pads and the separation
    minimum are the fleet's (``planning.separation``)."""
    say = progress or (lambda _text: None)
    from .assignment import assign
    from .clustering import cluster_targets
    from .deployment import deploy
    from .objective import OBJECTIVES, resolve_objective

    if objective not in OBJECTIVES:
        raise InputError(f"objective '{objective}' is unknown; choose one of {', '.join(OBJECTIVES)}")
    requested, objective = objective, resolve_objective(objective, len(fleet.vehicles))
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    n = len(fleet.vehicles)
    if len(targets) < n:
        raise InfeasibleError(f"{targets.source}: {len(targets)} target{'' if len(targets) == 1 else 's'} for "
                              f"{n} vehicles; "
                              "need at least as many targets as vehicles")
    local, home_lat, home_lon = localise(targets, fleet, terrain)
    references = [v.altitude_reference for v in fleet.vehicles]
    ground = None
    if terrain is not None:
        say("reading the terrain")
        ground = _ground_for(terrain, fleet, local)
    world = _world(local, home_lat, home_lon, fleet, airspace, ground)
    zoned = bool(getattr(world.airspace, "zones", ()))
    timings["project"] = time.perf_counter() - t0

    t = time.perf_counter()
    say(f"clustering {len(targets):,} targets")
    try:
        cl = cluster_targets(local, n_vehicles=n, k=clusters, seed=seed)
    except InfeasibleError as exc:
        raise InfeasibleError(f"{targets.source}: {exc}") from exc
    timings["cluster"] = time.perf_counter() - t

    t = time.perf_counter()
    # Members of every cluster in ascending target order (as cl.members(j)), in one pass.
    order = np.argsort(cl.labels, kind="stable")
    bounds = np.concatenate(([0], np.cumsum(np.bincount(cl.labels, minlength=cl.k))))
    members = [order[bounds[j]:bounds[j + 1]] for j in range(cl.k)]
    clusters_xy = [local.xy_enu_m[idx] for idx in members]
    weights_equal = bool(np.all(local.weight == local.weight[0]))
    clusters_w = None if weights_equal else [local.weight[idx] for idx in members]
    # One match per distinct sensor model and cluster, screened at swarm scale, on the local
    # pool or a Dask cluster (``dask``); a fleet without duplicates gets match_matrix's matrix.
    from .swarm import match_fleet

    say(f"matching {n} vehicle(s) to {cl.k} clusters")
    matrix, swarm_report = match_fleet([v.sensor for v in fleet.vehicles], clusters_xy, clusters_w,
                                       method=matcher, seed=seed, workers=workers, dask=dask)
    free_matrix, constrained = matrix, []
    if zoned:
        from .constrained import constrain_matrix

        say("constraining the matches to the airspace")
        matrix, constrained = constrain_matrix(free_matrix, [v.sensor for v in fleet.vehicles], clusters_xy,
                                               clusters_w, world.airspace, seed=seed)
    if ground is not None:
        say("matching again on the terrain")
        matrix = _terrain_matches(fleet, matrix, clusters_xy, clusters_w, ground, references,
                                  matcher=matcher, seed=seed, workers=workers, dask=dask)
    timings["match"] = time.perf_counter() - t

    t = time.perf_counter()
    say("assigning vehicles to clusters" + (" and refining poses for detections"
                                            if objective == "detections" else ""))
    n_workers = workers if workers is not None else (os.cpu_count() or 1)

    def assign_and_deploy(mm, admissible):
        asg = assign(mm.costs)
        poses, det = None, None
        if objective == "detections":
            from .objective import detections_assignment

            asg, poses, det = detections_assignment([v.sensor for v in fleet.vehicles], local, cl, mm, asg,
                                                    workers=n_workers, admissible=admissible,
                                                    ground=ground, references=references, dask=dask)
        dep = deploy(fleet, local, mm, asg, home_lat_deg=home_lat, home_lon_deg=home_lon,
                     poses_enu=poses, clusters_labels=cl.labels, k=cl.k, ground=ground,
                     references=references)
        return asg, dep, det

    assignment, deployment, detections = assign_and_deploy(
        matrix, world.airspace.admissible_xy if zoned else None)
    timings["assign_deploy"] = time.perf_counter() - t
    free = None
    if zoned:
        t = time.perf_counter()
        say("planning without the zones, for comparison")
        _check_admissible(world.airspace, deployment)
        free = assign_and_deploy(free_matrix, None)[1]
        timings["unconstrained"] = time.perf_counter() - t
    from dataclasses import replace

    from .separation import deconflict, launch_pads
    from .transit import plan_transit

    t = time.perf_counter()
    deployment = replace(deployment, transit=plan_transit(deployment, world.airspace,
                                                          pads_enu_m=launch_pads(deployment, fleet)),
                         airspace=airspace)
    if ground is not None:
        deployment = _check_terrain_poses(deployment, ground)
    timings["transit"] = time.perf_counter() - t
    t = time.perf_counter()
    deployment = replace(deployment, transit=deconflict(
        deployment, deployment.transit, fleet.launch, hold_s=hold_s,
        ceiling_m=getattr(world.airspace, "max_alt_m", None)))
    timings["separation"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    result = PlanResult(targets=targets, local=local, fleet=fleet, clusters=cl, matrix=matrix,
                        assignment=assignment, deployment=deployment, seed=seed, matcher=matcher,
                        timings_s=timings, objective=objective, objective_requested=requested,
                        detections=detections, swarm=swarm_report, world=world, free=free,
                        constrained=constrained, terrain=terrain.info if terrain is not None else None)
    result.plan = plan_dict(result, clusters_requested=clusters)
    return result


def _world(local: LocalTargets, home_lat: float, home_lon: float, fleet: FleetSpec, airspace,
           ground=None):
    """The plan's world: the airspace in the local frame, the vehicles' altitudes checked
    against its ceiling (InfeasibleError naming the vehicle), and the ground (a DEM's, or flat)."""
    from .world import FlatGround, World

    ground = ground if ground is not None else FlatGround()
    if airspace is None:
        return World(ground=ground)
    from .airspace import ZoneAirspace

    home = geo.to_enu_xy(local.origin, [home_lat], [home_lon])[0]
    extent = float(np.abs(local.xy_enu_m).max()) if len(local) else 0.0
    zones = ZoneAirspace.build(airspace, local.origin, (float(home[0]), float(home[1])), extent)
    for v in fleet.vehicles:
        zones.check_altitude(v.name, v.altitude_m)
    return World(ground=ground, airspace=zones)


def _check_admissible(airspace, deployment: Deployment) -> None:
    """Every pose planned is admissible (the search guarantees it; a bug if not)."""
    xy = np.array([[p.x_enu_m, p.y_enu_m] for p in deployment.poses]).reshape(-1, 2)
    ok = airspace.admissible_xy(xy)
    if not ok.all():
        bad = deployment.poses[int(np.flatnonzero(~ok)[0])]
        raise InfeasibleError(f"vehicle '{bad.name}': no admissible pose found for it")


def _ground_for(terrain, fleet: FleetSpec, local: LocalTargets):
    """The DEM on the plan's ENU grid: the targets and home, plus the farthest a sensor reaches
    (at most ``MAX_TERRAIN_MARGIN_M``); InputError naming the first target it does not cover."""
    from .terrain import DEFAULT_MARGIN_M, check_covered

    xy = np.vstack([local.xy_enu_m, np.zeros((1, 2))])
    reach = max([float(v.sensor.terrain_reach_m()) for v in fleet.vehicles] + [DEFAULT_MARGIN_M])
    ground = terrain.ground(local.origin, xy.min(axis=0), xy.max(axis=0),
                            margin_m=min(reach, MAX_TERRAIN_MARGIN_M))
    check_covered(ground, local.xy_enu_m, local.ids, "target")
    return ground


MAX_TERRAIN_MARGIN_M = 1500.0


def _terrain_matches(fleet: FleetSpec, matrix: MatchMatrix, clusters_xy, clusters_w, ground, references,
                     *, matcher: str, seed: int, workers, dask) -> MatchMatrix:
    """The match matrix again, each vehicle's QoS samples drawn from its footprint on the terrain
    under its first (flat) match on that cluster (``sensors.terrain.OnTerrain``): the matcher
    then places the footprint the vehicle will really have there. Where that pose is not
    admissible or sees no ground, the flat match stays. Cluster ``j``'s pairs use seed
    ``seed + 7919 (j + 1)`` (mod 2^32), so the result depends only on the seed."""
    from sensors.terrain import OnTerrain, terrain_under_pose

    from .swarm import match_fleet

    n, k = matrix.costs.shape
    grid = [list(row) for row in matrix.matches]
    for j in range(k):
        sensors_j, changed = [], False
        for i, v in enumerate(fleet.vehicles):
            m = matrix.matches[i][j]
            t = terrain_under_pose(ground, float(m.translation_enu_m[0]), float(m.translation_enu_m[1]),
                                   float(m.heading_enu_rad), v.sensor.altitude_m, references[i])
            placed = OnTerrain(v.sensor, t) if t is not None else None
            if placed is not None and len(placed.footprint_body_m()) >= 3:
                try:
                    placed.sample(1, np.random.default_rng(0))
                except RuntimeError:                  # sees no ground there
                    placed = None
            else:
                placed = None
            sensors_j.append(placed if placed is not None else v.sensor)
            changed |= placed is not None
        if not changed:
            continue
        w = None if clusters_w is None else [clusters_w[j]]
        mm, _ = match_fleet(sensors_j, [clusters_xy[j]], w, method=matcher,
                            seed=(int(seed) + 7919 * (j + 1)) % 2**32, workers=workers, dask=dask)
        for i in range(n):
            grid[i][j] = mm.matches[i][0]
    costs = np.array([[grid[i][j].cost for j in range(k)] for i in range(n)])
    return MatchMatrix(costs, tuple(tuple(row) for row in grid))


def _check_terrain_poses(deployment: Deployment, ground) -> Deployment:
    """Every pose over known ground and clear of it; where its transit (pad, via points, pose:
    ``planning.transit``) would pass closer than the margin to the ground, the climb before it:
    the pose's ``transit_alt_m``, and its ``VehicleTransit`` at that altitude (via points too)."""
    from dataclasses import replace

    from .terrain import DEFAULT_CLEARANCE_M, check_covered, climb_for_path

    poses = deployment.poses
    check_covered(ground, [[p.x_enu_m, p.y_enu_m] for p in poses], [p.name for p in poses], "the pose of")
    out, legs = [], []
    for p in poses:
        if p.agl_m is not None and p.agl_m < MIN_AGL_M:
            raise InfeasibleError(
                f"vehicle {p.name}: altitude {p.alt_m:g} m above home is {p.agl_m:+.1f} m above the ground "
                f"at its pose ({p.lat_deg:.6f}, {p.lon_deg:.6f}, ground {p.ground_amsl_m:.1f} m AMSL); "
                f"use altitude_reference = \"ground\" or a higher altitude_m")
        vt = deployment.transit.for_vehicle(p.name) if deployment.transit is not None else None
        path = [vt.pad_enu_m, *[(w.x_enu_m, w.y_enu_m) for w in vt.outbound]] if vt is not None else [(0.0, 0.0)]
        climb = climb_for_path(ground, path, (p.x_enu_m, p.y_enu_m), p.alt_m, start_alt_m=p.alt_m,
                               margin_m=DEFAULT_CLEARANCE_M)
        transit = climb if climb > p.alt_m + 1e-6 else None
        out.append(replace(p, transit_alt_m=transit))
        if vt is not None and transit is not None:
            vt = replace(vt, alt_m=transit, outbound=tuple(replace(w, alt_m=transit) for w in vt.outbound),
                         inbound=tuple(replace(w, alt_m=transit) for w in vt.inbound))
        legs.append(vt)
    transit = (replace(deployment.transit, vehicles=tuple(v for v in legs if v is not None))
               if deployment.transit is not None else None)
    return replace(deployment, poses=tuple(out), transit=transit)


MIN_AGL_M = 2.0


def footprint_body(result: PlanResult, vehicle_index: int, pose) -> np.ndarray:
    """A deployed vehicle's footprint polygon in its body frame: on the terrain under its pose
    when the plan has a DEM, else the flat one."""
    from .deployment import pose_footprint_body

    return pose_footprint_body(result.fleet.vehicles[vehicle_index].sensor, pose, result.ground)


def footprint_wgs84(result: PlanResult, vehicle_index: int) -> list[list[float]]:
    """Footprint polygon of a deployed vehicle as [[lon, lat], ...] (GeoJSON order), closed."""
    from .deployment import body_to_enu

    pose = next(p for p in result.deployment.poses if p.name == result.fleet.vehicles[vehicle_index].name)
    poly = footprint_body(result, vehicle_index, pose)
    enu = body_to_enu(poly, pose.heading_enu_rad, (pose.x_enu_m, pose.y_enu_m))
    lat, lon = geo.from_enu_ground(result.local.origin, enu)
    ring = [[round(float(a), 8), round(float(b), 8)] for a, b in zip(lon, lat)]
    return ring + [ring[0]]


def plan_dict(result: PlanResult, *, clusters_requested: int | None) -> dict[str, Any]:
    from .fleet import fleet_to_dict
    from .planfile import PLAN_FORMAT, PLAN_VERSION, pose_to_dict

    d = result.deployment
    cl = result.clusters
    c_lat, c_lon = geo.from_enu_ground(result.local.origin, cl.centers_enu_m)
    sizes = np.bincount(cl.labels, minlength=cl.k)
    index_of = {v.name: i for i, v in enumerate(result.fleet.vehicles)}
    stats = d.vehicle_stats
    if (stats is None or "weighted_expected_detections_by_cluster" not in stats["fleet"]
            or list(stats["vehicles"]) != [p.name for p in d.poses]):     # a replaced deployment
        from .deployment import vehicle_coverage

        stats = vehicle_coverage(result.fleet, result.local, d, cl.labels, cl.k, ground=result.ground)
    vehicles = []
    for pose in d.poses:
        i = index_of[pose.name]
        m = result.matrix.matches[i][pose.cluster]
        entry = pose_to_dict(pose)
        entry["coverage"] = stats["vehicles"][pose.name]
        entry["match"] = {"method": m.method, "iterations": m.iterations, "converged": m.converged,
                          "starts": m.starts, "n_samples": m.n_samples, "n_targets": m.n_targets}
        entry["sensor"] = result.fleet.vehicles[i].sensor.describe()
        entry["notes"] = list(result.fleet.vehicles[i].sensor.notes)
        entry["footprint_lonlat_deg"] = footprint_wgs84(result, i)
        if pose.agl_m is not None:
            entry["amsl_m"] = float(d.origin.alt_m + pose.alt_m)
            entry["terrain_transit"] = _transit_entry(result, pose)
        vehicles.append(entry)
    out = {
        "format": PLAN_FORMAT,
        "version": PLAN_VERSION,
        "generator": f"missionplan {__version__}",
        "inputs": {
            "targets": {"file": result.targets.source, "sha256": result.targets.sha256,
                        "count": len(result.targets), "weighted": bool(np.any(result.targets.weight != 1.0))},
            "fleet": fleet_to_dict(result.fleet),
            "seed": result.seed,
            "clusters_requested": clusters_requested,
            "matcher": result.matcher,
            "objective": result.objective,
            "objective_requested": result.objective_requested,
            **({"terrain": {"file": result.terrain.source, "sha256": result.terrain.sha256}}
               if result.terrain is not None else {}),
        },
        "origin": {"lat_deg": d.origin.lat_deg, "lon_deg": d.origin.lon_deg, "alt_m": d.origin.alt_m},
        **({"terrain": _terrain_entry(result)} if result.terrain is not None else {}),
        "home": {"lat_deg": d.home_lat_deg, "lon_deg": d.home_lon_deg},
        "clusters": {
            "k": cl.k, "silhouette": cl.silhouette,
            "silhouette_by_k": {str(k): v for k, v in cl.silhouette_by_k.items()},
            "items": [{"index": j, "size": int(sizes[j]), "lat_deg": float(c_lat[j]), "lon_deg": float(c_lon[j]),
                       "x_enu_m": float(cl.centers_enu_m[j][0]), "y_enu_m": float(cl.centers_enu_m[j][1])}
                      for j in range(cl.k)],
            "uncovered": list(result.assignment.uncovered),
        },
        "cost_matrix": {"vehicles": [v.name for v in result.fleet.vehicles],
                        "costs_m2": [[float(c) for c in row] for row in result.matrix.costs]},
        "vehicles": vehicles,
        "idle": list(d.idle),
        "coverage": {"targets": len(result.targets), "fraction_inside": d.coverage_fraction,
                     "expected_detections": d.expected_detections,
                     "weighted_expected_detections": stats["fleet"]["weighted_expected_detections"],
                     "weighted_expected_detections_by_cluster":
                         stats["fleet"]["weighted_expected_detections_by_cluster"],
                     "clusters_without_drone": list(result.assignment.uncovered)},
        "total_cost": d.total_cost,
        "timings_s": {k: round(v, 4) for k, v in result.timings_s.items()},
    }
    search = getattr(result.detections, "search", None)
    if search is not None:
        out["detections_search"] = {
            **search.to_dict(),
            "note": "value: weighted expected detections of the plan; upper_bound: no plan over the "
                    "candidate poses detects more (submodular: the value plus, per sensor model, its "
                    "largest marginal gains); gap = (upper_bound - value) / upper_bound"}
    if d.airspace is not None or d.transit is not None:
        _airspace_dict(result, out)
    return out


def _airspace_dict(result: PlanResult, out: dict[str, Any]) -> None:
    """plan.json's airspace and transit blocks, and each vehicle's clearance and transit."""
    from .airspace import spec_to_dict
    from .transit import transit_to_dict

    d = result.deployment
    zones = getattr(result.world, "airspace", None) if result.world is not None else None
    if d.airspace is not None:
        block = spec_to_dict(d.airspace)
        out["inputs"]["airspace"] = {"file": d.airspace.source, "zones": len(d.airspace.zones),
                                     "rally": len(d.airspace.rally)}
        region = getattr(zones, "region", None)
        block["admissible_area_m2"] = float(region.area) if region is not None and zones.zones else None
        free = result.free
        if free is not None:
            stats_free = free.vehicle_stats["fleet"]
            stats = out["coverage"]
            block["unconstrained"] = {
                "expected_detections": free.expected_detections,
                "weighted_expected_detections": stats_free["weighted_expected_detections"],
                "fraction_inside": free.coverage_fraction,
                "detections_lost": free.expected_detections - d.expected_detections,
                "weighted_detections_lost": stats_free["weighted_expected_detections"]
                - stats["weighted_expected_detections"],
                "poses": {p.name: {"cluster": p.cluster, "lat_deg": p.lat_deg, "lon_deg": p.lon_deg,
                                   "x_enu_m": p.x_enu_m, "y_enu_m": p.y_enu_m, "yaw_deg": p.yaw_deg}
                          for p in free.poses}}
            block["constrained_matches"] = [
                {"model": c.model, "cluster": c.cluster, "free_cost_m2": c.free_cost, "cost_m2": c.cost,
                 "moved_m": c.moved_m, "evaluations": c.evaluations} for c in result.constrained]
        out["airspace"] = block
    if d.transit is not None:
        out["transit"] = transit_to_dict(d.transit)
    free_pose = {p.name: p for p in (result.free.poses if result.free is not None else ())}
    for entry in out["vehicles"]:
        name = entry["name"]
        info: dict[str, Any] = {}
        if zones is not None and getattr(zones, "zones", ()):
            clearance, nearest = zones.clearance_m(np.array([[entry["x_enu_m"], entry["y_enu_m"]]]))
            info["clearance_m"] = float(clearance[0])
            info["nearest_zone"] = nearest[0]
            fp = free_pose.get(name)
            if fp is not None:
                info["moved_from_unconstrained_m"] = float(np.hypot(entry["x_enu_m"] - fp.x_enu_m,
                                                                    entry["y_enu_m"] - fp.y_enu_m))
        vt = d.transit.for_vehicle(name) if d.transit is not None else None
        if vt is not None:
            info["transit"] = {"via_points": len(vt.outbound), "length_m": vt.length_m,
                               "straight_m": vt.straight_m, "clearance_m": vt.clearance_m}
        if info:
            entry["airspace"] = info


def _terrain_entry(result: PlanResult) -> dict[str, Any]:
    from .terrain import DEFAULT_CLEARANCE_M

    g = result.ground
    return {**result.terrain.to_dict(), "grid_spacing_m": g.spacing_m,
            "home_ground_amsl_m": float(result.deployment.origin.alt_m),
            "transit_margin_m": DEFAULT_CLEARANCE_M,
            "note": "heights above the EGM96 geoid (MAVLink AMSL); alt_m above home, agl_m above the "
                    "ground under the pose"}


def _transit_entry(result: PlanResult, pose) -> dict[str, Any]:
    """The transit from the pad (home) through its via points to the pose: its least height
    above the ground as flown (climbing first when needed) and flown level at the pose's altitude."""
    from .terrain import DEFAULT_CLEARANCE_M, path_clearance_m

    d = result.deployment
    vt = d.transit.for_vehicle(pose.name) if d.transit is not None else None
    path = ([vt.pad_enu_m, *[(w.x_enu_m, w.y_enu_m) for w in vt.outbound]] if vt is not None
            else [(0.0, 0.0)]) + [(pose.x_enu_m, pose.y_enu_m)]
    takeoff = pose.transit_alt_m if pose.transit_alt_m is not None else pose.alt_m
    flown = [takeoff] * (len(path) - 1) + [pose.alt_m]
    return {"takeoff_alt_m": float(takeoff),
            "climb_first": pose.transit_alt_m is not None,
            "clearance_m": path_clearance_m(result.ground, path, flown),
            "straight_clearance_m": path_clearance_m(result.ground, path, [pose.alt_m] * len(path)),
            "margin_m": DEFAULT_CLEARANCE_M}


_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
            "#bcbd22", "#17becf")


def plan_geojson(result: PlanResult) -> dict[str, Any]:
    """Targets (one MultiPoint per cluster), then the plan's own layers: cluster centres,
    footprints and vehicle positions (``planfile.plan_document_geojson`` of ``result.plan``)."""
    from .planfile import plan_document_geojson

    feats: list[dict[str, Any]] = []
    labels = result.clusters.labels
    for j in range(result.clusters.k):
        idx = np.flatnonzero(labels == j)
        coords = [[round(float(result.targets.lon_deg[k]), 8), round(float(result.targets.lat_deg[k]), 8)]
                  for k in idx]
        feats.append({"type": "Feature", "geometry": {"type": "MultiPoint", "coordinates": coords},
                      "properties": {"kind": "targets", "cluster": j, "count": int(len(idx)),
                                     "name": f"cluster {j} targets",
                                     "style": {"color": _PALETTE[j % len(_PALETTE)], "weight": 2}}})
    return {"type": "FeatureCollection", "features": feats + plan_document_geojson(result.plan)["features"]}


OUTPUTS_MANIFEST = ".missionplan-outputs"     # in --out: the names the last plan wrote there
_OUTPUTS_FORMAT = "missionplan.outputs"
_PLAN_OUTPUT_NAMES = frozenset({"plan.json", "plan.geojson", "plan.png"})


class OutputFiles(list):
    """The files ``write_outputs`` wrote (a list of paths, by name), and in ``removed`` the files
    the previous plan in that folder had written and this one did not write again."""

    def __init__(self, written=(), removed=()):
        super().__init__(written)
        self.removed: list[Path] = list(removed)


def _is_plan_output(name: object) -> bool:
    """A name ``write_outputs`` can have written: a plain file name, plan.* or a mission export."""
    return (isinstance(name, str) and bool(name) and not name.startswith(".") and "/" not in name
            and "\\" not in name and "\0" not in name
            and (name in _PLAN_OUTPUT_NAMES or name.endswith((".waypoints", ".plan"))))


def _previous_outputs(out: Path) -> set[str]:
    """Names the previous plan wrote into ``out``: its manifest, or for a folder written before
    there were manifests, what that plan.json implies (plan.*, ``<vehicle>.waypoints/.plan``)."""
    import json

    from .planfile import PLAN_FORMAT

    def load(name):
        try:
            return json.loads((out / name).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            return None

    manifest = load(OUTPUTS_MANIFEST)
    if isinstance(manifest, dict) and manifest.get("format") == _OUTPUTS_FORMAT \
            and isinstance(manifest.get("files"), list):
        return {n for n in manifest["files"] if _is_plan_output(n)}
    plan = load("plan.json")
    if not isinstance(plan, dict) or plan.get("format") != PLAN_FORMAT:
        return set()
    names = set(_PLAN_OUTPUT_NAMES)
    for v in plan.get("vehicles") or ():
        if isinstance(v, dict) and isinstance(v.get("name"), str):
            names |= {f"{v['name']}.waypoints", f"{v['name']}.plan"}
    return {n for n in names if _is_plan_output(n)}


def _write_manifest(out: Path, names) -> None:
    import json

    from ..files import write_atomic

    write_atomic(out / OUTPUTS_MANIFEST, json.dumps(
        {"format": _OUTPUTS_FORMAT, "version": 1, "files": sorted(names)}, indent=2) + "\n")


_OUTPUT_KINDS = {"plan.json": ("plan-json",), "plan.geojson": ("geojson",), "plan.png": ("png",)}


def check_outputs(out_dir: str | Path, vehicle_names, *, picture: bool = True, inputs=(),
                  force: bool = False, what: str = "--out") -> None:
    """Before any work: InputError (one line, exit 2) when a file ``write_outputs`` would write
    into ``out_dir`` (plan.*, ``<vehicle>.waypoints`` / ``.plan`` of ``vehicle_names``) is one of
    the run's ``inputs`` or an existing file missionplan did not write there (a targets CSV,
    a fleet file, notes) -- unless ``force`` (never over an input)."""
    from ..files import check_replaceable

    out = Path(out_dir)
    if not out.is_dir():
        return
    names = dict(_OUTPUT_KINDS)
    if not picture:
        names.pop("plan.png")
    for v in vehicle_names:
        names[f"{v}.waypoints"] = ("wpl",)
        names[f"{v}.plan"] = ("qgc-plan",)
    names[OUTPUTS_MANIFEST] = ("outputs",)
    for name, kinds in names.items():
        check_replaceable(out / name, what, kinds, inputs=inputs, force=force)


def write_outputs(result: PlanResult, out_dir: str | Path, *,
                  exports: Callable[[Path], object] | None = None, picture: bool = True,
                  render: Callable[[PlanResult, Path], object] | None = None) -> OutputFiles:
    """Write plan.json, plan.geojson, plan.png and what ``exports(folder)`` writes (the
    per-vehicle mission files), all or nothing, and remove what the previous plan in that folder
    wrote that this one does not. The façade's writer of a plan (``operations.write_plan``)
    puts the mission policy into ``result.plan`` and gives the exports; planning knows no missions.

    Everything is written into a temporary folder first (inside ``out_dir`` when it exists, else
    beside it); only when every file is complete are they moved into place, so a failure never
    leaves a half-written plan. ``out_dir/.missionplan-outputs`` lists the files written; the next
    plan into the folder removes those of them it does not write again (a folder from before the
    manifest: the files its plan.json implies), and never touches any other file. Returns the
    written paths (``.removed``: the removed ones). InputError when the folder cannot be written.
    ``render(result, path)`` draws plan.png: ``plot.render_plan`` unless given (the CLI gives
    its picture process's, which has been drawing since the plan was computed).
    """
    from ..errors import InputError
    from ..files import write_atomic
    from .planfile import dumps

    out = Path(out_dir)
    if os.path.lexists(out) and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    try:
        previous = _previous_outputs(out) if out.is_dir() else set()
        if out.is_dir():
            stage_in = out
        else:
            stage_in = Path(os.path.abspath(out)).parent
            stage_in.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".missionplan-", suffix=".tmp", dir=stage_in))
    except OSError as exc:
        raise InputError(f"{exc.filename or out}: cannot write the plan: {exc.strerror or exc}") from exc
    try:
        write_atomic(tmp / "plan.json", dumps(result.plan))
        write_atomic(tmp / "plan.geojson", dumps(plan_geojson(result)))
        if exports is not None:
            exports(tmp)
        if picture:
            if render is None:
                from .plot import render_plan as render
            render(result, tmp / "plan.png")
        names = sorted(f.name for f in tmp.iterdir())
        out.mkdir(parents=True, exist_ok=True)
        # Until the stale files are gone, the manifest names both plans' files, so that a run cut
        # short here leaves the next one a complete list.
        _write_manifest(out, previous | set(names))
        written = []
        for name in names:
            os.replace(tmp / name, out / name)
            written.append(out / name)
        removed = []
        for name in sorted(previous - set(names)):
            stale = out / name
            if stale.is_file() and not stale.is_symlink():
                stale.unlink()
                removed.append(stale)
        _write_manifest(out, names)
        return OutputFiles(written, removed)
    except OSError as exc:
        raise InputError(f"{exc.filename or out}: cannot write the plan: {exc.strerror or exc}") from exc
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def summary_lines(result: PlanResult) -> list[str]:
    """The console summary of a plan: one line per vehicle (cluster, position, yaw, C* of its
    cluster, expected detections), idle vehicles, clusters without a drone, fleet coverage."""
    dep = result.deployment
    cov = result.plan.get("coverage", {})
    by_name = {v["name"]: v for v in result.plan.get("vehicles", [])}
    sizes = np.bincount(result.clusters.labels, minlength=result.clusters.k)
    m, k = len(result.targets), result.clusters.k
    out = [f"planned {len(dep.poses)} vehicle(s) over {m} target{'' if m == 1 else 's'} in K = "
           f"{k} cluster{'' if k == 1 else 's'}, objective {result.objective}"
           f"{' (auto)' if result.objective_requested == 'auto' else ''} "
           f"({result.timings_s.get('total', 0.0):.2f} s)"]
    for p in dep.poses:
        vc = by_name.get(p.name, {}).get("coverage", {})
        over = (f" ({p.agl_m:.1f} m above the ground at {p.ground_amsl_m:.1f} m AMSL"
                f"{f', climbs to {p.transit_alt_m:.0f} m first' if p.transit_alt_m is not None else ''})"
                if p.agl_m is not None else "")
        out.append(f"  {p.name} sysid {p.sysid}: cluster {p.cluster}, {p.lat_deg:.7f} {p.lon_deg:.7f}, "
                   f"alt {p.alt_m:g} m{over}, yaw {p.yaw_deg:.1f} deg, cost {p.cost:.4g} m2, "
                   f"{vc.get('expected_detections', float('nan')):.1f} expected detections "
                   f"({100 * vc.get('fraction_inside', float('nan')):.1f}% of targets inside)")
    for name in dep.idle:
        out.append(f"  {name}: idle (more vehicles than clusters)")
    for j in result.assignment.uncovered:
        out.append(f"  cluster {j} ({int(sizes[j])} target{'' if sizes[j] == 1 else 's'}): no drone")
    line = (f"coverage: {100 * dep.coverage_fraction:.1f}% of targets inside a footprint, "
            f"{dep.expected_detections:.1f} expected detections")
    weighted = cov.get("weighted_expected_detections")
    if weighted is not None and bool(np.any(result.local.weight != 1.0)):
        line += f" ({weighted:.1f} weighted)"
    search = result.plan.get("detections_search")
    if search is not None:
        line += (f"; at most {search['upper_bound']:.1f} over its {search['candidates']:,} candidate poses "
                 f"(gap {100 * search['gap']:.1f}%)")
    out.append(line)
    out += _airspace_lines(result)
    if dep.transit is not None:
        from .separation import summary_line

        out += [x for x in (summary_line(dep.transit),) if x]
    return out


def _airspace_lines(result: PlanResult) -> list[str]:
    """The summary's airspace part: the zones, each vehicle's clearance and transit, and the
    detections the zones cost against the plan without them."""
    from .airspace import describe_spec

    dep = result.deployment
    if dep.airspace is None:
        return []
    out = [describe_spec(dep.airspace)]
    for v in result.plan.get("vehicles", []):
        info = v.get("airspace") or {}
        parts = []
        if "clearance_m" in info:
            parts.append(f"clearance {info['clearance_m']:.1f} m (from '{info['nearest_zone']}')")
        if "moved_from_unconstrained_m" in info:
            parts.append(f"{info['moved_from_unconstrained_m']:.1f} m from its unconstrained pose")
        tr = info.get("transit")
        if tr is not None:
            via = tr["via_points"]
            parts.append(f"transit {tr['length_m']:.0f} m" + (
                f" via {via} point(s) around the zones (straight {tr['straight_m']:.0f} m)" if via else " straight"))
        if parts:
            out.append(f"  {v['name']}: " + ", ".join(parts))
    unc = (result.plan.get("airspace") or {}).get("unconstrained")
    if unc is not None:
        lost = unc["detections_lost"]
        base = unc["expected_detections"]
        out.append(f"  the zones cost {lost:.1f} expected detections: {dep.expected_detections:.1f} against "
                   f"{base:.1f} unconstrained ({100 * lost / base if base > 0 else 0.0:.1f}%)")
    return out
