"""Assignment + matches -> a pose per vehicle, and the coverage the deployment gives.

Robot position = d* (where the body origin lands), heading from R*; altitude from the
vehicle; gimbal pitch from the camera model. Coverage figures are computed against every
target: the fraction inside at least one footprint, and the expected number detected,
sum over targets of 1 - prod_i (1 - p_i(t)).
"""

from __future__ import annotations

import numpy as np

from . import geo
from .types import (Assignment, Deployment, FleetSpec, GeoOrigin, LocalTargets, MatchMatrix,
                    VehiclePose)


def body_to_enu(points_body_m: np.ndarray, heading_enu_rad: float, translation_enu_m) -> np.ndarray:
    c, s = np.cos(heading_enu_rad), np.sin(heading_enu_rad)
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(points_body_m, dtype=float) @ rot.T + np.asarray(translation_enu_m, dtype=float)


def enu_to_body(points_enu_m: np.ndarray, heading_enu_rad: float, translation_enu_m) -> np.ndarray:
    c, s = np.cos(heading_enu_rad), np.sin(heading_enu_rad)
    rot = np.array([[c, -s], [s, c]])
    return (np.asarray(points_enu_m, dtype=float) - np.asarray(translation_enu_m, dtype=float)) @ rot


def coverage(targets: LocalTargets, sensors, poses: list[tuple[float, float, float]]) -> tuple[float, float, np.ndarray]:
    """(fraction inside >= 1 footprint, expected detections, per-target detection probability)."""
    m = len(targets)
    miss = np.ones(m)
    inside = np.zeros(m, dtype=bool)
    for sensor, (x, y, heading) in zip(sensors, poses):
        body = enu_to_body(targets.xy_enu_m, heading, (x, y))
        inside |= sensor.contains(body)
        miss *= 1.0 - np.clip(sensor.qos(body), 0.0, 1.0)
    p = 1.0 - miss
    return float(inside.mean()) if m else 0.0, float(p.sum()), p


def deploy(fleet: FleetSpec, targets: LocalTargets, matrix: MatchMatrix, assignment: Assignment,
           *, home_lat_deg: float, home_lon_deg: float,
           poses_enu: dict[int, tuple[float, float, float]] | None = None) -> Deployment:
    """A pose per assigned vehicle: its match's (the earth-mover pose), or ``poses_enu[i]``
    ((x_enu_m, y_enu_m, heading_enu_rad), e.g. from the detections objective) when given."""
    origin: GeoOrigin = targets.origin
    poses: list[VehiclePose] = []
    used_sensors, used_poses = [], []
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
        poses.append(VehiclePose(
            name=vehicle.name, sysid=vehicle.sysid, sensor_kind=vehicle.sensor.kind, cluster=j,
            x_enu_m=x, y_enu_m=y, heading_enu_rad=heading, lat_deg=float(lat[0]), lon_deg=float(lon[0]),
            alt_m=float(vehicle.altitude_m), yaw_deg=float(geo.heading_enu_rad_to_yaw_deg(heading)),
            gimbal_pitch_deg=vehicle.sensor.gimbal_pitch_deg, cost=float(match.cost),
            autopilot=vehicle.autopilot, link=vehicle.link))
        used_sensors.append(vehicle.sensor)
        used_poses.append((x, y, heading))
    frac, expected, _ = coverage(targets, used_sensors, used_poses)
    idle = tuple(fleet.vehicles[i].name for i in assignment.idle)
    return Deployment(origin=origin, home_lat_deg=home_lat_deg, home_lon_deg=home_lon_deg,
                      poses=tuple(poses), idle=idle, coverage_fraction=frac,
                      expected_detections=expected, total_cost=assignment.total_cost)


def vehicle_coverage(fleet: FleetSpec, targets: LocalTargets, deployment: Deployment,
                     clusters_labels: np.ndarray | None = None, k: int | None = None) -> dict:
    """Per deployed vehicle and fleet-wide: expected detections (plain and weighted), the
    fraction of targets inside the footprint, and what the fleet loses without the vehicle.

    Returns ``{"vehicles": {name: {...}}, "fleet": {...}}``; with ``clusters_labels`` the
    fleet entry also lists, per cluster, its weighted expected detections.
    """
    by_name = {v.name: v for v in fleet.vehicles}
    m = len(targets)
    w = np.asarray(targets.weight, dtype=float)
    p = np.zeros((len(deployment.poses), m))
    inside = np.zeros((len(deployment.poses), m), dtype=bool)
    for r, pose in enumerate(deployment.poses):
        sensor = by_name[pose.name].sensor
        body = enu_to_body(targets.xy_enu_m, pose.heading_enu_rad, (pose.x_enu_m, pose.y_enu_m))
        inside[r] = sensor.contains(body)
        p[r] = np.clip(sensor.qos(body), 0.0, 1.0)
    miss = np.prod(1.0 - p, axis=0) if len(p) else np.ones(m)
    fleet_p = 1.0 - miss
    vehicles = {}
    for r, pose in enumerate(deployment.poses):
        without = 1.0 - np.prod(np.delete(1.0 - p, r, axis=0), axis=0) if len(p) > 1 else np.zeros(m)
        vehicles[pose.name] = {
            "expected_detections": float(p[r].sum()),
            "weighted_expected_detections": float(w @ p[r]),
            "fraction_inside": float(inside[r].mean()) if m else 0.0,
            "marginal_detections": float(w @ (fleet_p - without)),
        }
    fleet_entry = {
        "expected_detections": float(fleet_p.sum()),
        "weighted_expected_detections": float(w @ fleet_p),
        "fraction_inside": float(inside.any(axis=0).mean()) if m else 0.0,
    }
    if clusters_labels is not None and k is not None:
        fleet_entry["weighted_expected_detections_by_cluster"] = [
            float(x) for x in np.bincount(clusters_labels, weights=w * fleet_p, minlength=k)]
    return {"vehicles": vehicles, "fleet": fleet_entry}
