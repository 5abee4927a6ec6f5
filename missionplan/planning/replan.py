"""Re-planning the survivors of a fleet in flight, when vehicles are lost.

    replan(targets, fleet, lost, at, *, seed, ...) -> Replan

With the lost vehicles removed from the fleet, the survivors are planned again by the one
planning pipeline (``pipeline.plan``, the detections objective, in the same world: airspace and
terrain as planned), with ``SEEDS`` seeds (``seed``, ``seed + 1``, ...), and once more *from where
they are now*: the same detections ascent (``objective.maximise_detections``) started at their
current poses, on the first fresh plan's clusters and matches. Where survivors carry the same
sensor (the same ``describe()``), any of them can take any of those poses: the poses are given
to them by the shortest total flight (``linear_sum_assignment`` on the distances).

The choice: among the candidates whose weighted expected detections are within ``tolerance``
(1 %) of the best candidate's, the one with the shortest total horizontal flight from the
vehicles' current positions to their new poses (a vehicle keeps its altitude: it is its
sensor's); ties go to the candidate made first. Every candidate is scored by the same function
(``objective.expected_detections``) on the same targets, in the plan's local frame (the fleet's
home, else the targets' centre: the same origin as the first plan). Everything is seeded: the
same inputs give the same plan.

``Replan`` also carries the figures an operator weighs the re-plan by: the expected detections
of the whole fleet before the loss (at its planned poses), of the survivors left where they
are (no re-plan) and of the best fresh plan for the survivors.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from .. import geo
from ..errors import InfeasibleError
from ..types import Assignment, Deployment, FleetSpec, Targets

__all__ = ["SEEDS", "TOLERANCE", "Candidate", "Replan", "replan", "warm_up"]

SEEDS = 1                 # fresh plans, one per seed (each costs a plan: seconds)
TOLERANCE = 0.01          # candidates within this fraction of the best detections compete on flight


@dataclass(frozen=True)
class Candidate:
    label: str                              # 'fresh seed N' | 'from where they are'
    detections: float                       # weighted expected detections of the survivors
    flight_m: float                         # total horizontal flight to the poses


@dataclass(frozen=True)
class Replan:
    deployment: Deployment                  # the survivors' new poses
    lost: tuple[str, ...]
    chosen: str                             # the label of the chosen candidate
    detections: float                       # weighted expected detections of the chosen plan
    fresh_detections: float                 # ... of the best fresh plan for the survivors
    hold_detections: float                  # ... of the survivors left at their poses
    before_detections: float                # ... of the whole fleet before the loss
    flight_m: Mapping[str, float]           # vehicle -> horizontal flight to its new pose
    candidates: tuple[Candidate, ...]
    elapsed_s: float
    plan: Any = field(default=None, repr=False, compare=False)   # the chosen plan (a PlanResult)

    def to_dict(self) -> dict[str, Any]:
        """The record's form (the log's ``/run/replan``)."""
        from .planfile import pose_to_dict

        return {"lost": list(self.lost), "chosen": self.chosen, "detections": self.detections,
                "fresh_detections": self.fresh_detections, "hold_detections": self.hold_detections,
                "before_detections": self.before_detections, "flight_m": dict(self.flight_m),
                "elapsed_s": self.elapsed_s,
                "candidates": [{"label": c.label, "detections": c.detections, "flight_m": c.flight_m}
                               for c in self.candidates],
                "poses": [pose_to_dict(p) for p in self.deployment.poses]}

    def lines(self) -> list[str]:
        """What the operator reads: the figures and the choice."""
        ratio = self.detections / self.fresh_detections if self.fresh_detections > 0 else 1.0
        return [f"re-planned {len(self.deployment.poses)} survivor(s) in {self.elapsed_s:.1f} s ({self.chosen}): "
                f"{self.detections:.1f} expected detections ({ratio:.1%} of a fresh plan's "
                f"{self.fresh_detections:.1f}); left where they are {self.hold_detections:.1f}, "
                f"before the loss {self.before_detections:.1f}",
                *(f"  {p.name} sysid {p.sysid}: to {p.lat_deg:.7f} {p.lon_deg:.7f}, yaw {p.yaw_deg:.1f} deg, "
                  f"{self.flight_m[p.name]:.0f} m away" for p in self.deployment.poses)]


Pose = tuple[float, float, float]          # x_enu_m, y_enu_m, heading_enu_rad


def replan(targets: Targets, fleet: FleetSpec, lost: Sequence[str], at: Mapping[str, tuple[float, float, float]],
           *, current: Deployment, seed: int = 0, clusters: int | None = None, airspace: Any = None,
           terrain: Any = None, seeds: int = SEEDS, tolerance: float = TOLERANCE,
           workers: int | None = 1) -> Replan:
    """The survivors' new deployment (see the module doc). ``lost``: names of the lost vehicles;
    ``at``: vehicle name -> (lat_deg, lon_deg, yaw_deg) where each survivor is now (one not in
    it: at its pose in ``current``, the deployment flown until now). ``airspace`` / ``terrain``:
    the world the first plan was made in (an ``AirspaceSpec``, a ``terrain.Dem``). Raises
    InfeasibleError when no vehicle survives."""
    from .objective import expected_detections, maximise_detections
    from .pipeline import plan, plan_dict

    t0 = time.perf_counter()
    lost_set = set(lost)
    survivors = tuple(v for v in fleet.vehicles if v.name not in lost_set)
    if not survivors:
        raise InfeasibleError("re-plan: every vehicle of the fleet is lost")
    sub = replace(fleet, vehicles=survivors)
    planned = {p.name: p for p in current.poses}
    fresh = [plan(targets, sub, seed=seed + k, clusters=clusters, objective="detections", airspace=airspace,
                  terrain=terrain, workers=workers) for k in range(max(1, seeds))]
    base = fresh[0]
    local, origin = base.local, base.local.origin
    sensors = [v.sensor for v in survivors]
    refs = [v.altitude_reference for v in survivors]
    ground = base.ground
    names = [v.name for v in survivors]

    def score(poses: Mapping[int, Pose]) -> float:
        return float(expected_detections(sensors, local.xy_enu_m, local.weight, dict(poses), ground=ground,
                                         references=refs))

    def enu_of(lat: float, lon: float, yaw_deg: float) -> Pose:
        x, y = geo.to_enu_xy(origin, [lat], [lon])[0]
        return float(x), float(y), float(geo.yaw_deg_to_heading_enu_rad(yaw_deg))

    now: dict[int, Pose] = {}
    for i, v in enumerate(survivors):
        where = at.get(v.name)
        if where is None and v.name in planned:
            p = planned[v.name]
            where = (p.lat_deg, p.lon_deg, p.yaw_deg)
        now[i] = enu_of(*where) if where is not None else (0.0, 0.0, 0.0)

    groups = _same_sensor_groups(sensors)
    candidates: list[tuple[str, dict[int, Pose], Any]] = []
    for k, res in enumerate(fresh):
        by_name = {p.name: p for p in res.deployment.poses}
        poses = {i: (by_name[n].x_enu_m, by_name[n].y_enu_m, by_name[n].heading_enu_rad) for i, n in enumerate(names)}
        candidates.append((f"fresh plan, seed {seed + k}", _nearest(poses, now, groups), res))
    ascent = maximise_detections(sensors, local.xy_enu_m, local.weight, dict(now), labels=base.clusters.labels,
                                 k=base.clusters.k, centres_enu_m=base.clusters.centers_enu_m,
                                 candidates=[[(float(m.translation_enu_m[0]), float(m.translation_enu_m[1]),
                                               float(m.heading_enu_rad)) for m in row]
                                             for row in base.matrix.matches],
                                 admissible=base.world.airspace.admissible_xy
                                 if getattr(base.world.airspace, "zones", ()) else None,
                                 ground=ground, references=refs)
    candidates.append(("from where they are", _nearest(dict(ascent.poses), now, groups), ascent))

    scored = []
    for label, poses, src in candidates:
        flight = {names[i]: math.hypot(poses[i][0] - now[i][0], poses[i][1] - now[i][1]) for i in poses}
        scored.append((label, poses, src, score(poses), flight))
    best = max(s[3] for s in scored)
    fresh_best = max(s[3] for s in scored if s[0].startswith("fresh"))
    within = [s for s in scored if s[3] >= (1.0 - tolerance) * best]
    label, poses, src, value, flight = min(within, key=lambda s: sum(s[4].values()))   # stable: first wins ties
    deployment = _deployment(base, sub, poses, src)
    chosen = replace(base, deployment=deployment)
    chosen.plan = plan_dict(chosen, clusters_requested=clusters)

    hold = {i: now[i] for i in range(len(survivors))}
    everyone = [v for v in fleet.vehicles if v.name in planned]
    before = float(expected_detections([v.sensor for v in everyone], local.xy_enu_m, local.weight,
                                       {i: (planned[v.name].x_enu_m, planned[v.name].y_enu_m,
                                            planned[v.name].heading_enu_rad) for i, v in enumerate(everyone)},
                                       ground=ground, references=[v.altitude_reference for v in everyone])) \
        if everyone else 0.0
    return Replan(deployment=deployment, lost=tuple(sorted(lost_set)), chosen=label, detections=value,
                  fresh_detections=fresh_best, hold_detections=score(hold), before_detections=before,
                  flight_m=flight, candidates=tuple(Candidate(s[0], s[3], sum(s[4].values())) for s in scored),
                  elapsed_s=time.perf_counter() - t0, plan=chosen)


def warm_up(targets: Targets, fleet: FleetSpec, *, seed: int = 0, sample: int = 200) -> float:
    """Plan once on every k-th of ``targets`` (about ``sample``) and throw the plan away: the
    first plan of a process pays for its libraries' start (measured: 5-13 s for the first
    K-means on a loaded machine, 0.1 s after), which a re-plan after a loss must not. Returns
    the seconds it took."""
    from .pipeline import plan

    t0 = time.perf_counter()
    step = max(1, len(targets) // sample)
    idx = np.arange(0, len(targets), step)
    if len(idx) < len(fleet.vehicles):
        return 0.0
    sub = replace(targets, lat_deg=targets.lat_deg[idx], lon_deg=targets.lon_deg[idx],
                  weight=targets.weight[idx], ids=tuple(targets.ids[i] for i in idx))
    plan(sub, fleet, seed=seed, objective="detections", workers=1)
    return time.perf_counter() - t0


def _same_sensor_groups(sensors: Sequence[Any]) -> list[list[int]]:
    """Indices of vehicles whose sensors are the same model (any of them can take the others' poses)."""
    groups: dict[str, list[int]] = {}
    for i, s in enumerate(sensors):
        groups.setdefault(repr(sorted(s.describe().items())), []).append(i)
    return [g for g in groups.values() if len(g) > 1]


def _nearest(poses: dict[int, Pose], now: Mapping[int, Pose], groups: list[list[int]]) -> dict[int, Pose]:
    """The poses handed out within each group of same-sensor vehicles by the shortest total flight."""
    from scipy.optimize import linear_sum_assignment

    out = dict(poses)
    for g in groups:
        cost = np.array([[math.hypot(poses[j][0] - now[i][0], poses[j][1] - now[i][1]) for j in g] for i in g])
        rows, cols = linear_sum_assignment(cost)
        for r, c in zip(rows, cols):
            out[g[r]] = poses[g[c]]
    return out


def _deployment(base: Any, fleet: FleetSpec, poses: Mapping[int, Pose], src: Any) -> Deployment:
    """The deployment of the chosen poses: the fresh plan's own when nothing was swapped, else
    made by the deployment stage from the poses (with the transit, where the plan has one)."""
    from .deployment import deploy

    dep = getattr(src, "deployment", None)
    if dep is not None:
        mine = {p.name: p for p in dep.poses}
        if all(np.allclose((mine[v.name].x_enu_m, mine[v.name].y_enu_m, mine[v.name].heading_enu_rad), poses[i])
               for i, v in enumerate(fleet.vehicles)):
            return dep
    cluster_of = dict(getattr(src, "cluster_of", None) or base.assignment.cluster_of)
    if getattr(src, "deployment", None) is not None:
        cluster_of = {i: {p.name: p for p in src.deployment.poses}[v.name].cluster
                      for i, v in enumerate(fleet.vehicles)}
    asg = Assignment(cluster_of=cluster_of, idle=(), uncovered=(), total_cost=float(
        sum(base.matrix.costs[i, j] for i, j in cluster_of.items())))
    dep = deploy(fleet, base.local, base.matrix, asg, home_lat_deg=base.deployment.home_lat_deg,
                 home_lon_deg=base.deployment.home_lon_deg, poses_enu=dict(poses),
                 clusters_labels=base.clusters.labels, k=base.clusters.k, ground=base.ground,
                 references=[v.altitude_reference for v in fleet.vehicles])
    if base.deployment.transit is not None:
        from .transit import plan_transit

        dep = replace(dep, transit=plan_transit(dep, base.world.airspace), airspace=base.deployment.airspace)
    return dep

