"""The ``detections`` objective: poses that maximise the fleet's expected detections.

The paper's stated aim is the probability of detection; its earth-mover cost is a proxy
whose value grows with cluster size (so the biggest cluster is the one left without a
drone). This stage maximises what the operator gets,

    E = sum_t w_t (1 - prod_i (1 - P_i(t))),

with ``P_i(t)`` the real QoS of vehicle ``i`` (its sensor model at its pose) at target
``t``, ``w_t`` the target weight from the CSV, and a target seen by several vehicles counted
once. Each vehicle keeps its altitude and gimbal pitch (the sensor model is fixed); only
the position ``d`` and heading of the body frame move.

Method: block coordinate ascent from the earth-mover poses. Holding the other vehicles
fixed, what vehicle ``i`` adds at a pose is ``sum_t u_t P_i(t)`` with the residual weights
``u_t = w_t prod_{k != i} (1 - P_k(t))``: a correlation of the ``u``-weighted target
histogram with the QoS kernel turned to a heading. Its best response:

1. screening: the correlation at ``SCREEN_HEADINGS`` headings by FFT on a grid of about
   ``SCREEN_CELLS`` cells per footprint diameter over the whole area; the best
   ``SCREEN_PEAKS`` distinct positions (with their best heading) are candidates, with the
   vehicle's current pose and its earth-mover pose on every cluster;
2. every candidate scored exactly on the targets; the best few refined by a compass search
   over (x, y, heading) (all six moves scored at once; steps halve down to
   ``MIN_STEP_M`` / ``MIN_STEP_RAD``);
3. the best is kept only if it beats the current pose, so E never falls.

Rounds over the vehicles (in index order) repeat until a round gains less than ``RTOL`` of
E, at most ``MAX_ROUNDS``. Vehicles without an earth-mover cluster (more drones than
clusters) start undeployed and go where they add the most. Everything is deterministic:
no random choice is made.

``local_search`` is the plain baseline the bench compares with: the same rounds with the
compass search only, from given poses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import InputError

OBJECTIVES = ("detections", "emd")

SCREEN_HEADINGS = 24
SCREEN_CELLS = 10            # screening cells across a footprint's diameter ...
SCREEN_MAX_SIDE = 384        # ... coarser when the area would need more cells than this a side
SCREEN_PEAKS = 3
SEARCH_STARTS = 2            # candidates refined by the compass search (plus the current pose) ...
SEARCH_WITHIN = 0.9          # ... when they score at least this fraction of the best one
MIN_STEP_M = 0.5
MIN_STEP_RAD = math.radians(0.5)
MAX_ROUNDS = 3
RTOL = 1e-3

Pose = tuple[float, float, float]      # x_enu_m, y_enu_m, heading_enu_rad


@dataclass(frozen=True)
class DetectionResult:
    poses: dict[int, Pose]               # vehicle index -> pose
    cluster_of: dict[int, int]           # vehicle index -> cluster it mostly sees
    uncovered: tuple[int, ...]           # clusters no vehicle is sent to
    objective: float                     # weighted expected detections at the poses
    start_objective: float               # ... at the starting poses
    rounds: int
    evaluations: int                     # poses scored exactly (single-vehicle scores)


def _rot_t(points: np.ndarray, heading: float) -> np.ndarray:
    """``points @ R(heading)`` (= R^T applied to each row)."""
    c, s = math.cos(heading), math.sin(heading)
    return points @ np.array([[c, -s], [s, c]])


class _Vehicle:
    """One sensor model with what the search needs: footprint circle and screening kernels."""

    def __init__(self, sensor):
        self.sensor = sensor
        poly = np.asarray(sensor.footprint_body_m(), dtype=float)
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        self.centre_body = (lo + hi) / 2.0
        self.radius = float(np.max(np.hypot(*(poly - self.centre_body).T))) + 1e-6
        self.kernels: dict[tuple, np.ndarray] = {}

    def centre_enu(self, pose: Pose) -> np.ndarray:
        x, y, h = pose
        c, s = math.cos(h), math.sin(h)
        cb = self.centre_body
        return np.array([x + c * cb[0] - s * cb[1], y + s * cb[0] + c * cb[1]])

    def qos_at(self, xy: np.ndarray, pose: Pose) -> np.ndarray:
        x, y, h = pose
        return self.sensor.qos(_rot_t(xy - (x, y), h))


class _Problem:
    def __init__(self, sensors: Sequence, xy: np.ndarray, weights: np.ndarray):
        from scipy.spatial import cKDTree

        self.xy = np.asarray(xy, dtype=float)
        self.w = np.asarray(weights, dtype=float)
        self.tree = cKDTree(self.xy)
        self.vehicles = [_Vehicle(s) for s in sensors]
        self.evaluations = 0
        lo, hi = self.xy.min(axis=0), self.xy.max(axis=0)
        self.lo, self.hi = lo, hi

    def near(self, centre: np.ndarray, radius: float) -> np.ndarray:
        return np.asarray(self.tree.query_ball_point(centre, radius), dtype=np.int64)

    def p_full(self, i: int, pose: Pose | None) -> np.ndarray:
        out = np.zeros(len(self.xy))
        if pose is None:
            return out
        v = self.vehicles[i]
        idx = self.near(v.centre_enu(pose), v.radius)
        if idx.size:
            out[idx] = v.qos_at(self.xy[idx], pose)
        return out

    def gains(self, i: int, poses: Sequence[Pose], u: np.ndarray) -> np.ndarray:
        """``sum_t u_t P_i(t)`` for each pose."""
        v = self.vehicles[i]
        out = np.zeros(len(poses))
        for k, pose in enumerate(poses):
            idx = self.near(v.centre_enu(pose), v.radius)
            if idx.size:
                out[k] = float(u[idx] @ v.qos_at(self.xy[idx], pose))
        self.evaluations += len(poses)
        return out

    # ---------------------------------------------------------------- compass search

    def search(self, i: int, pose: Pose, u: np.ndarray, step_m: float,
               step_rad: float) -> tuple[Pose, float]:
        v = self.vehicles[i]
        reach = 4.0 * step_m + 4.0 * step_rad * float(np.hypot(*v.centre_body))
        sub_centre = v.centre_enu(pose)
        idx = self.near(sub_centre, v.radius + reach)
        pts, uu = self.xy[idx], u[idx]
        best = float(uu @ v.qos_at(pts, pose)) if idx.size else 0.0
        self.evaluations += 1
        x, y, h = pose
        while step_m >= MIN_STEP_M or step_rad >= MIN_STEP_RAD:
            moves = [(x + step_m, y, h), (x - step_m, y, h), (x, y + step_m, h),
                     (x, y - step_m, h), (x, y, h + step_rad), (x, y, h - step_rad)]
            if float(np.hypot(*(v.centre_enu((x, y, h)) - sub_centre))) > 0.5 * reach:
                sub_centre = v.centre_enu((x, y, h))
                idx = self.near(sub_centre, v.radius + reach)
                pts, uu = self.xy[idx], u[idx]
            if idx.size == 0:
                break
            body = np.concatenate([_rot_t(pts - (mx, my), mh) for mx, my, mh in moves])
            values = (self.vehicles[i].sensor.qos(body).reshape(len(moves), -1) @ uu)
            self.evaluations += len(moves)
            k = int(np.argmax(values))
            if values[k] > best * (1.0 + 1e-12) + 1e-12:
                best = float(values[k])
                x, y, h = moves[k]
            else:
                step_m *= 0.5
                step_rad *= 0.5
        return (x, y, math.atan2(math.sin(h), math.cos(h))), best

    # ---------------------------------------------------------------- screening

    def screen(self, i: int, u: np.ndarray) -> tuple[list[Pose], float]:
        """Best distinct poses of vehicle ``i`` against weights ``u`` on a grid, and the cell."""
        from scipy import fft

        v = self.vehicles[i]
        span = float(max(self.hi - self.lo))
        cell = max(2.0 * v.radius / SCREEN_CELLS, span / SCREEN_MAX_SIDE, 1e-3)
        reach = int(math.ceil((v.radius + float(np.hypot(*v.centre_body))) / cell)) + 1
        origin = self.lo - reach * cell
        shape = tuple(int(math.ceil((self.hi[k] - self.lo[k]) / cell)) + 2 * reach + 1
                      for k in range(2))
        shape = tuple(fft.next_fast_len(s, real=True) for s in shape)
        gi = np.floor((self.xy - origin) / cell).astype(np.int64)
        hist = np.bincount(gi[:, 0] * shape[1] + gi[:, 1], weights=u,
                           minlength=shape[0] * shape[1]).reshape(shape)
        spec = fft.rfft2(hist)
        corr = fft.irfft2(spec[None] * self._kernels(v, cell, reach, shape), shape, axes=(1, 2))
        best_h = np.argmax(corr, axis=0)
        best = np.take_along_axis(corr, best_h[None], axis=0)[0]
        # non-maximum suppression: distinct positions at least a footprint radius apart
        out: list[Pose] = []
        flat = best.ravel().copy()
        sup = max(1, int(round(v.radius / cell)))
        for _ in range(SCREEN_PEAKS):
            k = int(np.argmax(flat))
            if not np.isfinite(flat[k]) or flat[k] <= 0.0:
                break
            a, b = divmod(k, shape[1])
            out.append((float(origin[0] + (a + 0.5) * cell), float(origin[1] + (b + 0.5) * cell),
                        2.0 * math.pi * int(best_h[a, b]) / SCREEN_HEADINGS))
            grid = flat.reshape(shape)
            grid[max(0, a - sup):a + sup + 1, max(0, b - sup):b + sup + 1] = -np.inf
        return out, cell

    def _kernels(self, v: _Vehicle, cell: float, reach: int, shape) -> np.ndarray:
        """conj(rfft2) of the QoS kernel at every screening heading, wrapped onto the grid."""
        key = (cell, reach, shape)
        hit = v.kernels.get(key)
        if hit is not None:
            return hit
        from scipy import fft

        off = np.arange(-reach, reach + 1)
        dx, dy = np.meshgrid(off, off, indexing="ij")
        delta = np.column_stack([dx.ravel(), dy.ravel()]) * cell
        kern = np.zeros((SCREEN_HEADINGS,) + tuple(shape))
        ix, iy = dx.ravel() % shape[0], dy.ravel() % shape[1]
        turned = np.concatenate([_rot_t(delta, 2.0 * math.pi * k / SCREEN_HEADINGS)
                                 for k in range(SCREEN_HEADINGS)])
        kern[:, ix, iy] = v.sensor.qos(turned).reshape(SCREEN_HEADINGS, -1)
        out = np.conj(fft.rfft2(kern, axes=(1, 2)))
        v.kernels.clear()
        v.kernels[key] = out
        return out


def _objective(p: np.ndarray, w: np.ndarray) -> float:
    return float(w @ (1.0 - np.prod(1.0 - p, axis=0))) if p.size else 0.0


def _ascent(problem: _Problem, poses: list[Pose | None], candidates, *, screen: bool,
            max_rounds: int) -> tuple[list[Pose | None], int]:
    n = len(problem.vehicles)
    w = problem.w
    p = np.stack([problem.p_full(i, poses[i]) for i in range(n)]) if n else np.zeros((0, len(w)))
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        before = _objective(p, w)
        for i in range(n):
            others = np.delete(p, i, axis=0)
            u = w * (np.prod(1.0 - others, axis=0) if others.size else 1.0)
            current = poses[i]
            cur_gain = float(u @ p[i])
            options: list[Pose] = []
            step_m = None
            if screen:
                peaks, cell = problem.screen(i, u)
                options += peaks
                step_m = cell
                options += list(candidates[i]) if candidates is not None else []
            if step_m is None:
                step_m = 2.0 * problem.vehicles[i].radius / SCREEN_CELLS
            step_rad = math.pi / SCREEN_HEADINGS
            starts: list[Pose] = []
            if options:
                scores = problem.gains(i, options, u)
                order = np.argsort(-scores, kind="stable")
                floor = SEARCH_WITHIN * max(float(scores[order[0]]), cur_gain)
                for k in order[:SEARCH_STARTS]:
                    if scores[k] > 0.0 and scores[k] >= floor:
                        starts.append(options[int(k)])
            if current is not None:
                starts.insert(0, current)
            best_pose, best_gain = current, cur_gain
            for start in starts:
                pose, gain = problem.search(i, start, u, step_m, step_rad)
                if gain > best_gain * (1.0 + 1e-12) + 1e-12:
                    best_pose, best_gain = pose, gain
            if best_pose is not current:
                poses[i] = best_pose
                p[i] = problem.p_full(i, best_pose)
        after = _objective(p, w)
        if after - before <= RTOL * max(after, 1e-12):
            break
    return poses, rounds


def _clusters_of(problem: _Problem, poses: list[Pose | None], labels: np.ndarray, k: int,
                 centres: np.ndarray) -> dict[int, int]:
    out = {}
    for i, pose in enumerate(poses):
        if pose is None:
            continue
        seen = problem.w * problem.p_full(i, pose)
        per = np.bincount(labels, weights=seen, minlength=k)
        if per.max() > 0.0:
            out[i] = int(np.argmax(per))
        else:
            c = problem.vehicles[i].centre_enu(pose)
            out[i] = int(np.argmin(np.hypot(*(centres - c).T)))
    return out


def _check(sensors, xy, weights) -> tuple[np.ndarray, np.ndarray]:
    xy = np.asarray(xy, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] == 0:
        raise InputError(f"targets: expected an (m, 2) array of x, y metres, got shape {xy.shape}")
    w = np.ones(len(xy)) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (len(xy),) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InputError(f"weights: expected {len(xy)} finite weights >= 0")
    if not sensors:
        raise InputError("no vehicles")
    return xy, w


def maximise_detections(sensors: Sequence, xy_enu_m, weights, start: dict[int, Pose],
                        *, labels: np.ndarray, k: int, centres_enu_m: np.ndarray,
                        candidates: Sequence[Sequence[Pose]] | None = None,
                        max_rounds: int = MAX_ROUNDS) -> DetectionResult:
    """Poses of every vehicle that maximise the fleet's weighted expected detections.

    ``sensors[i]`` is vehicle ``i``'s sensor model, ``start`` its earth-mover pose (vehicles
    missing from it start undeployed), ``candidates[i]`` further poses to consider (its
    earth-mover pose on every cluster). ``labels``/``k``/``centres_enu_m`` are the clusters,
    used to name the cluster each vehicle is sent to: the one whose targets it detects most
    (by weight). Every vehicle ends deployed.
    """
    xy, w = _check(sensors, xy_enu_m, weights)
    problem = _Problem(sensors, xy, w)
    poses: list[Pose | None] = [start.get(i) for i in range(len(sensors))]
    p0 = np.stack([problem.p_full(i, poses[i]) for i in range(len(sensors))])
    start_value = _objective(p0, w)
    poses, rounds = _ascent(problem, poses, candidates, screen=True, max_rounds=max_rounds)
    for i, pose in enumerate(poses):     # a vehicle that adds nothing anywhere keeps its start
        if pose is None:
            fallback = (list(candidates[i]) if candidates is not None else []) or [(0.0, 0.0, 0.0)]
            poses[i] = fallback[0]
    p = np.stack([problem.p_full(i, poses[i]) for i in range(len(sensors))])
    cluster_of = _clusters_of(problem, poses, np.asarray(labels), k, np.asarray(centres_enu_m))
    uncovered = tuple(j for j in range(k) if j not in set(cluster_of.values()))
    return DetectionResult(poses={i: tuple(map(float, pz)) for i, pz in enumerate(poses)},
                           cluster_of=cluster_of, uncovered=uncovered,
                           objective=_objective(p, w), start_objective=start_value,
                           rounds=rounds, evaluations=problem.evaluations)


def local_search(sensors: Sequence, xy_enu_m, weights, start: dict[int, Pose], *,
                 max_rounds: int = MAX_ROUNDS) -> tuple[dict[int, Pose], float]:
    """The plain baseline: compass search on the fleet objective from ``start``, no screening.

    Returns the poses and the weighted expected detections there.
    """
    xy, w = _check(sensors, xy_enu_m, weights)
    problem = _Problem(sensors, xy, w)
    poses: list[Pose | None] = [start.get(i) for i in range(len(sensors))]
    poses, _ = _ascent(problem, poses, None, screen=False, max_rounds=max_rounds)
    p = np.stack([problem.p_full(i, poses[i]) for i in range(len(sensors))])
    return {i: pz for i, pz in enumerate(poses) if pz is not None}, _objective(p, w)


def expected_detections(sensors: Sequence, xy_enu_m, weights, poses: dict[int, Pose]) -> float:
    """Weighted expected detections of vehicles ``poses`` (index -> pose)."""
    xy, w = _check(sensors, xy_enu_m, weights)
    problem = _Problem(sensors, xy, w)
    p = np.stack([problem.p_full(i, poses.get(i)) for i in range(len(sensors))])
    return _objective(p, w)


def detections_assignment(sensors: Sequence, targets, clusters, matrix, emd_assignment):
    """The ``detections`` stage of a plan: (Assignment, poses, DetectionResult).

    ``targets`` is the ``LocalTargets``, ``clusters`` the ``Clusters``, ``matrix`` the
    ``MatchMatrix`` and ``emd_assignment`` the earth-mover ``Assignment`` whose poses are the
    start. Every vehicle is deployed; ``cost`` totals C* of the clusters named.
    """
    from .types import Assignment

    start = {}
    for i, j in emd_assignment.cluster_of.items():
        m = matrix.matches[i][j]
        start[i] = (float(m.translation_enu_m[0]), float(m.translation_enu_m[1]),
                    float(m.heading_enu_rad))
    candidates = [[(float(m.translation_enu_m[0]), float(m.translation_enu_m[1]),
                    float(m.heading_enu_rad)) for m in row] for row in matrix.matches]
    res = maximise_detections(sensors, targets.xy_enu_m, targets.weight, start,
                              labels=clusters.labels, k=clusters.k,
                              centres_enu_m=clusters.centers_enu_m, candidates=candidates)
    total = float(sum(matrix.costs[i, j] for i, j in res.cluster_of.items()))
    assignment = Assignment(cluster_of=dict(res.cluster_of), idle=(), uncovered=res.uncovered,
                            total_cost=total)
    return assignment, res.poses, res
