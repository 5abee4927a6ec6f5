"""Assignment + matches -> a pose per vehicle, and the coverage the deployment gives.

Robot position = d* (where the body origin lands), heading from R*; altitude from the
vehicle; gimbal pitch from the camera model. Coverage figures are computed against every
target: the fraction inside at least one footprint, and the expected number detected,
sum over targets of 1 - prod_i (1 - p_i(t)).

Over terrain (``ground``, from a DEM; None is flat ground) a target's probability is the
sensor's ``qos_on_terrain`` at the pose (``sensors.terrain``): seen only where the line of sight
clears the ground, with the real slant range; ``references[i]`` says whether vehicle ``i``'s
``altitude_m`` is above the ground under it ("ground") or above home ("home").
"""

from __future__ import annotations

import numpy as np

from .. import geo
from ..types import (Assignment, Deployment, FleetSpec, GeoOrigin, LocalTargets, MatchMatrix,
                    VehiclePose)


def body_to_enu(points_body_m: np.ndarray, heading_enu_rad: float, translation_enu_m) -> np.ndarray:
    c, s = np.cos(heading_enu_rad), np.sin(heading_enu_rad)
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(points_body_m, dtype=float) @ rot.T + np.asarray(translation_enu_m, dtype=float)


def enu_to_body(points_enu_m: np.ndarray, heading_enu_rad: float, translation_enu_m) -> np.ndarray:
    c, s = np.cos(heading_enu_rad), np.sin(heading_enu_rad)
    rot = np.array([[c, -s], [s, c]])
    return (np.asarray(points_enu_m, dtype=float) - np.asarray(translation_enu_m, dtype=float)) @ rot


def placed_sensor(sensor, pose, ground):
    """The sensor as it sees from ``pose`` (a VehiclePose): over ``ground`` a
    ``sensors.terrain.OnTerrain`` (footprint, QoS and samples on the terrain), else itself."""
    if ground is None:
        return sensor
    from sensors.terrain import OnTerrain, terrain_under_pose

    t = terrain_under_pose(ground, pose.x_enu_m, pose.y_enu_m, pose.heading_enu_rad, sensor.altitude_m,
                           pose.altitude_reference or "ground")
    return sensor if t is None else OnTerrain(sensor, t)


def pose_footprint_body(sensor, pose, ground) -> np.ndarray:
    """A deployed vehicle's footprint in its body frame: on the terrain under its pose over
    ``ground``, else the flat one."""
    placed = placed_sensor(sensor, pose, ground)
    poly = placed.footprint_body_m()
    return poly if len(poly) >= 3 else sensor.footprint_body_m()


class _Footprints:
    """Each vehicle's targets (those within its footprint's radius, found with a k-d tree, so a
    swarm over a million targets costs what its footprints cover, not vehicles x targets), the
    detection probability and inside flag on each, and per target the product of the misses
    (kept as the product of the factors below 1 and the count of certain detections, so a
    vehicle's own factor can be taken back out exactly)."""

    def __init__(self, targets: LocalTargets, sensors, poses: list[tuple[float, float, float]],
                 ground=None, references=None):
        m = len(targets)
        self.m = m
        self.idx: list[np.ndarray] = []
        self.p: list[np.ndarray] = []
        self.inside: list[np.ndarray] = []
        self.miss_nz = np.ones(m)                  # product of (1 - p) over factors with p < 1
        self.certain = np.zeros(m, dtype=np.int32)  # how many vehicles see the target with p = 1
        tree = None
        if poses and m:
            from scipy.spatial import cKDTree

            tree = cKDTree(targets.xy_enu_m)
        refs = list(references) if references is not None else ["ground"] * len(poses)
        for sensor, (x, y, heading), ref in zip(sensors, poses, refs):
            terrain = None
            if ground is None:
                radius_m = float(np.hypot(*np.asarray(sensor.footprint_body_m(), dtype=float).T).max())
            else:
                from sensors.terrain import terrain_under_pose

                terrain = terrain_under_pose(ground, x, y, heading, sensor.altitude_m, ref)
                radius_m = float(sensor.terrain_reach_m()) if terrain is not None else 0.0
            idx = np.asarray(tree.query_ball_point((x, y), r=radius_m * (1 + 1e-9) + 1e-6),
                             dtype=np.intp) if tree is not None and radius_m > 0 else np.zeros(0, dtype=np.intp)
            idx.sort()
            body = enu_to_body(targets.xy_enu_m[idx], heading, (x, y))
            if terrain is None:
                inside = sensor.contains(body) if len(idx) else np.zeros(0, dtype=bool)
                p = np.clip(sensor.qos(body), 0.0, 1.0) if len(idx) else np.zeros(0)
            else:
                inside = sensor.contains_on_terrain(body, terrain) if len(idx) else np.zeros(0, dtype=bool)
                p = np.clip(sensor.qos_on_terrain(body, terrain), 0.0, 1.0) if len(idx) else np.zeros(0)
            self.idx.append(idx)
            self.p.append(p)
            self.inside.append(inside)
            one = p >= 1.0
            self.certain[idx[one]] += 1
            self.miss_nz[idx[~one]] *= 1.0 - p[~one]

    def fleet_p(self) -> np.ndarray:
        """(m,) probability that at least one vehicle detects each target."""
        return 1.0 - np.where(self.certain > 0, 0.0, self.miss_nz)

    def fleet_p_without(self, r: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices, fleet probability there) with vehicle ``r`` taken out, on its own targets."""
        idx, p = self.idx[r], self.p[r]
        one = p >= 1.0
        certain = self.certain[idx] - one
        with np.errstate(divide="ignore", invalid="ignore"):
            miss_nz = np.where(one, self.miss_nz[idx], self.miss_nz[idx] / (1.0 - p))
        return idx, 1.0 - np.where(certain > 0, 0.0, miss_nz)

    def inside_any(self) -> np.ndarray:
        out = np.zeros(self.m, dtype=bool)
        for idx, inside in zip(self.idx, self.inside):
            out[idx[inside]] = True
        return out


def coverage(targets: LocalTargets, sensors, poses: list[tuple[float, float, float]], *, ground=None,
             references=None) -> tuple[float, float, np.ndarray]:
    """(fraction inside >= 1 footprint, expected detections, per-target detection probability)."""
    fp = _Footprints(targets, sensors, poses, ground, references)
    p = fp.fleet_p()
    return float(fp.inside_any().mean()) if fp.m else 0.0, float(p.sum()), p


def deploy(fleet: FleetSpec, targets: LocalTargets, matrix: MatchMatrix, assignment: Assignment,
           *, home_lat_deg: float, home_lon_deg: float,
           poses_enu: dict[int, tuple[float, float, float]] | None = None,
           clusters_labels: np.ndarray | None = None, k: int | None = None,
           ground=None, references=None) -> Deployment:
    """A pose per assigned vehicle: its match's (the earth-mover pose), or ``poses_enu[i]``
    ((x_enu_m, y_enu_m, heading_enu_rad), e.g. from the detections objective) when given.
    The coverage fields and ``vehicle_stats`` (``vehicle_coverage``'s figures, by cluster
    with ``clusters_labels``/``k``) come from one footprint index.

    Over ``ground`` (a DEM's, with ``references[i]`` per fleet vehicle) each pose also gets
    ``agl_m`` and ``ground_amsl_m``, and ``alt_m`` stays metres above home: its AGL plus the
    ground's height above home under it ("ground"), or the fleet's altitude ("home")."""
    origin: GeoOrigin = targets.origin
    poses: list[VehiclePose] = []
    used_sensors, used_poses, used_refs = [], [], []
    for i, vehicle in enumerate(fleet.vehicles):
        if i not in assignment.cluster_of:
            continue
        j = assignment.cluster_of[i]
        match = matrix.matches[i][j]
        if poses_enu is not None and i in poses_enu:
            x, y, heading = (float(v) for v in poses_enu[i])
        else:
            x, y = (float(v) for v in match.translation_enu_m)
            heading = float(match.heading_enu_rad)
        heading = float(np.arctan2(np.sin(heading), np.cos(heading)))
        lat, lon = geo.from_enu_ground(origin, [[x, y]])
        alt_m, terrain_fields = float(vehicle.altitude_m), {}
        if ground is not None:
            ref = references[i] if references is not None else "ground"
            g = float(ground.height_m(np.array([[x, y]]))[0])
            if ref == "ground":
                alt_m = float(vehicle.altitude_m) + g
            terrain_fields = {"agl_m": alt_m - g, "ground_amsl_m": g + float(origin.alt_m),
                              "altitude_reference": ref}
        poses.append(VehiclePose(
            name=vehicle.name, sysid=vehicle.sysid, sensor_kind=vehicle.sensor.kind, cluster=j,
            x_enu_m=x, y_enu_m=y, heading_enu_rad=heading, lat_deg=float(lat[0]), lon_deg=float(lon[0]),
            alt_m=alt_m, yaw_deg=float(geo.heading_enu_rad_to_yaw_deg(heading)),
            gimbal_pitch_deg=vehicle.sensor.gimbal_pitch_deg, cost=float(match.cost),
            autopilot=vehicle.autopilot, link=vehicle.link, **terrain_fields))
        used_sensors.append(vehicle.sensor)
        used_poses.append((x, y, heading))
        used_refs.append(references[i] if references is not None else "ground")
    fp = _Footprints(targets, used_sensors, used_poses, ground, used_refs)
    stats = _stats(fp, np.asarray(targets.weight, dtype=float), [p.name for p in poses], clusters_labels, k)
    idle = tuple(fleet.vehicles[i].name for i in assignment.idle)
    return Deployment(origin=origin, home_lat_deg=home_lat_deg, home_lon_deg=home_lon_deg,
                      poses=tuple(poses), idle=idle, coverage_fraction=stats["fleet"]["fraction_inside"],
                      expected_detections=stats["fleet"]["expected_detections"],
                      total_cost=assignment.total_cost, vehicle_stats=stats)


def vehicle_coverage(fleet: FleetSpec, targets: LocalTargets, deployment: Deployment,
                     clusters_labels: np.ndarray | None = None, k: int | None = None, *,
                     ground=None) -> dict:
    """Per deployed vehicle and fleet-wide: expected detections (plain and weighted), the
    fraction of targets inside the footprint, and what the fleet loses without the vehicle.

    Returns ``{"vehicles": {name: {...}}, "fleet": {...}}``; with ``clusters_labels`` the
    fleet entry also lists, per cluster, its weighted expected detections.
    """
    by_name = {v.name: v for v in fleet.vehicles}
    refs = [p.altitude_reference or "ground" for p in deployment.poses]
    fp = _Footprints(targets, [by_name[p.name].sensor for p in deployment.poses],
                     [(p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in deployment.poses],
                     ground, refs)
    return _stats(fp, np.asarray(targets.weight, dtype=float), [p.name for p in deployment.poses],
                  clusters_labels, k)


def _stats(fp: _Footprints, w: np.ndarray, names: list[str], clusters_labels: np.ndarray | None,
           k: int | None) -> dict:
    m = fp.m
    fleet_p = fp.fleet_p()
    vehicles = {}
    for r, name in enumerate(names):
        idx, p_r = fp.idx[r], fp.p[r]
        _, without = fp.fleet_p_without(r)
        vehicles[name] = {
            "expected_detections": float(p_r.sum()),
            "weighted_expected_detections": float(w[idx] @ p_r),
            "fraction_inside": float(fp.inside[r].sum() / m) if m else 0.0,
            "marginal_detections": float(w[idx] @ (fleet_p[idx] - without)),
        }
    inside_any = fp.inside_any()
    fleet_entry = {
        "expected_detections": float(fleet_p.sum()),
        "weighted_expected_detections": float(w @ fleet_p),
        "fraction_inside": float(inside_any.mean()) if m else 0.0,
    }
    if clusters_labels is not None and k is not None:
        fleet_entry["weighted_expected_detections_by_cluster"] = [
            float(x) for x in np.bincount(clusters_labels, weights=w * fleet_p, minlength=k)]
    return {"vehicles": vehicles, "fleet": fleet_entry}
