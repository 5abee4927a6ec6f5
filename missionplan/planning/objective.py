"""The ``detections`` objective: poses that maximise the fleet's expected detections.

The paper's stated aim is the probability of detection; its earth-mover cost is a proxy
whose value grows with cluster size (so the biggest cluster is the one left without a
drone). This stage maximises what the operator gets,

    E = sum_t w_t (1 - prod_i (1 - P_i(t))),

with ``P_i(t)`` the real QoS of vehicle ``i`` (its sensor model at its pose) at target
``t``, ``w_t`` the target weight from the CSV, and a target seen by several vehicles counted
once. Each vehicle keeps its altitude and gimbal pitch (the sensor model is fixed); only
the position ``d`` and heading of the body frame move.

Method (``maximise_detections``): the search over candidate poses of ``planning.detsearch``
(spread alternatives per sensor model, lazy greedy over the one-pose-per-vehicle matroid, the
best of it and the starts, rounds of swaps and best responses in windows, and the submodular
upper bound with its gap), then, for fleets of up to ``BEST_RESPONSE_MAX_VEHICLES``, rounds of
the previous optimiser, block coordinate ascent (``_ascent``): holding the other vehicles
fixed, what vehicle ``i`` adds at a pose is ``sum_t u_t P_i(t)`` with the residual weights
``u_t = w_t prod_{k != i} (1 - P_k(t))``: a correlation of the ``u``-weighted target
histogram with the QoS kernel turned to a heading. Its best response:

1. screening: the correlation at ``SCREEN_HEADINGS`` headings by FFT on a grid of about
   ``SCREEN_CELLS`` cells per footprint diameter over the whole area (coarser on wide areas,
   down to ``SCREEN_MIN_CELLS``; past that, swarms, a window of ``SCREEN_MAX_SIDE`` cells
   about the vehicle); the best
   ``SCREEN_PEAKS`` distinct positions (with their best heading) are candidates, with the
   vehicle's current pose and its earth-mover pose on every cluster (in the window);
2. every candidate scored exactly on the targets; the best few refined by a compass search
   over (x, y, heading) (all six moves scored at once; steps halve down to
   ``MIN_STEP_M`` / ``MIN_STEP_RAD``);
3. the best is kept only if it beats the current pose, so E never falls.

Rounds over the vehicles (in index order) repeat until a round gains less than ``RTOL`` of
E, at most the rounds asked. The fleet's state is sparse: each vehicle's detection
probabilities on the targets its footprint reaches, and ``sum_i log(1 - P_i)`` per target, so
memory grows with targets plus footprint members, not vehicles x targets. Vehicles without an
earth-mover cluster (more drones than clusters) start undeployed and go where they add the
most. Everything is deterministic: no random choice is made.

``local_search`` is the plain baseline the bench compares with: the same rounds with the
compass search only, from given poses.

**Admissible poses only.** With ``admissible`` (a callable: (n, 2) ENU positions -> (n,) bool,
the airspace's region), the search space is the admissible positions: screening cells whose
position is not admissible are no candidates, compass moves onto them are not taken, and
candidate poses outside are dropped. Starting from admissible poses (the constrained
earth-mover matches), every pose the search visits, and so the result, is admissible. Only the
position is constrained: the footprint may reach into a zone.

**Over terrain** (``ground``: a ``world.Ground`` with a ``resolution_m``, from a DEM; None is
flat ground): ``P_i(t)`` is the sensor's ``qos_on_terrain`` at the pose, with the ground under
the pose and its targets (``sensors.terrain.BodyTerrain``): the camera's rays meet the slope,
its QoS uses the real slant range and incidence, and a target behind a ridge counts 0. The
sensor flies ``altitude_m`` above the ground under it (``references[i]`` "ground") or above home
("home"; a pose where that is less than ``MIN_SENSOR_AGL_M`` above the ground sees nothing).
Every pose is scored exactly that way; the FFT screening that proposes candidates keeps the
flat kernels (a translation-invariant kernel cannot know the terrain), which only costs
candidates, never a wrong score.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError

OBJECTIVES = ("auto", "detections", "emd")
#: 'auto' plans for detections up to this many vehicles and with the paper's earth-mover
#: objective above: the detections plan of 1,000 drones over 10^6 targets is not yet measured
#: within 120 s on 2 cores (bench/bench_detections.py --big; docs/BENCHMARKS.md)
AUTO_DETECTIONS_MAX_VEHICLES = 200


def resolve_objective(objective: str, n_vehicles: int) -> str:
    """The objective a plan runs: 'detections' or 'emd' ('auto' chosen by fleet size)."""
    if objective == "auto":
        return "detections" if n_vehicles <= AUTO_DETECTIONS_MAX_VEHICLES else "emd"
    return objective

#: After the candidate search, rounds of best responses (each vehicle screened on the whole
#: area against what the others leave, ``_ascent``) for fleets up to this many vehicles.
BEST_RESPONSE_MAX_VEHICLES = 50
BEST_RESPONSE_ROUNDS = 1

SCREEN_HEADINGS = 24
SCREEN_CELLS = 10            # screening cells across a footprint's diameter ...
SCREEN_MAX_SIDE = 384        # ... coarser when the area would need more cells a side than this,
SCREEN_MIN_CELLS = 4         # ... down to this many; past that a window of SCREEN_MAX_SIDE cells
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
    search: Any = None                   # detsearch.SearchReport: the bound, the gap, the starts

    @property
    def upper_bound(self) -> float | None:
        return None if self.search is None else self.search.upper_bound

    @property
    def gap(self) -> float | None:
        return None if self.search is None else self.search.gap


def _rot_t(points: np.ndarray, heading: float) -> np.ndarray:
    """``points @ R(heading)`` (= R^T applied to each row)."""
    c, s = math.cos(heading), math.sin(heading)
    return points @ np.array([[c, -s], [s, c]])


class _Vehicle:
    """One sensor model with what the search needs: footprint circle and screening kernels;
    over terrain (``ground``), the terrain under each pose (see ``terrain_at``)."""

    def __init__(self, sensor, ground=None, reference: str = "ground"):
        self.sensor = sensor
        self.ground = ground
        self.reference = reference
        poly = np.asarray(sensor.footprint_body_m(), dtype=float)
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        self.centre_body = (lo + hi) / 2.0
        self.radius = float(np.max(np.hypot(*(poly - self.centre_body).T))) + 1e-6
        self.kernels: dict[tuple, np.ndarray] = {}
        # the targets a pose can see: the flat footprint's circle, or over terrain every target
        # within the sensor's reach of the body origin
        if ground is None:
            self.query_centre_body, self.query_radius = self.centre_body, self.radius
        else:
            self.query_centre_body = np.zeros(2)
            self.query_radius = float(sensor.terrain_reach_m()) + 1e-6

    def centre_enu(self, pose: Pose, *, query: bool = False) -> np.ndarray:
        x, y, h = pose
        c, s = math.cos(h), math.sin(h)
        cb = self.query_centre_body if query else self.centre_body
        return np.array([x + c * cb[0] - s * cb[1], y + s * cb[0] + c * cb[1]])

    def terrain_at(self, pose: Pose):
        """The ``sensors.terrain.BodyTerrain`` under a pose, or None where the pose is not
        admissible (``sensors.terrain.terrain_under_pose``)."""
        from sensors.terrain import terrain_under_pose

        x, y, h = pose
        return terrain_under_pose(self.ground, x, y, h, self.sensor.altitude_m, self.reference,
                                  min_agl_m=MIN_SENSOR_AGL_M)

    def qos_at(self, xy: np.ndarray, pose: Pose) -> np.ndarray:
        x, y, h = pose
        body = _rot_t(xy - (x, y), h)
        if self.ground is None:
            return self.sensor.qos(body)
        terrain = self.terrain_at(pose)
        if terrain is None:
            return np.zeros(len(body))
        return self.sensor.qos_on_terrain(body, terrain)


class _Problem:
    def __init__(self, sensors: Sequence, xy: np.ndarray, weights: np.ndarray, workers: int = 1,
                 admissible=None, ground=None, references: Sequence[str] | None = None):
        from scipy.spatial import cKDTree

        self.workers = max(1, int(workers))      # threads of the screening FFTs
        self.admissible = admissible             # (n, 2) positions -> (n,) bool, or None
        self._masks: dict[tuple, np.ndarray] = {}
        self.xy = np.asarray(xy, dtype=float)
        self.w = np.asarray(weights, dtype=float)
        self.tree = cKDTree(self.xy)
        # vehicles with the same sensor model share one _Vehicle (and so its screening kernels,
        # ~SCREEN_HEADINGS FFTs of the grid each: per vehicle they filled 24 GB at 1,000 drones)
        shared: dict[str, _Vehicle] = {}
        self.vehicles = []
        self.ground = ground
        refs = list(references) if references is not None else ["ground"] * len(sensors)
        for s, ref in zip(sensors, refs):
            key = json.dumps(s.describe(), sort_keys=True, default=str) + "|" + ref
            if key not in shared:
                shared[key] = _Vehicle(s, ground, ref)
            self.vehicles.append(shared[key])
        self.evaluations = 0
        lo, hi = self.xy.min(axis=0), self.xy.max(axis=0)
        self.lo, self.hi = lo, hi

    def allowed(self, poses: Sequence[Pose]) -> np.ndarray:
        """(n,) bool: may a vehicle stand at each pose's position."""
        if self.admissible is None or not len(poses):
            return np.ones(len(poses), dtype=bool)
        return np.asarray(self.admissible(np.asarray([p[:2] for p in poses], dtype=float)), dtype=bool)

    def _grid_mask(self, origin: np.ndarray, cell: float, shape) -> np.ndarray | None:
        """Admissible screening cells (cell centres), cached per grid."""
        if self.admissible is None:
            return None
        key = (float(origin[0]), float(origin[1]), cell, tuple(shape))
        hit = self._masks.get(key)
        if hit is None:
            gx = origin[0] + (np.arange(shape[0]) + 0.5) * cell
            gy = origin[1] + (np.arange(shape[1]) + 0.5) * cell
            xx, yy = np.meshgrid(gx, gy, indexing="ij")
            hit = np.asarray(self.admissible(np.column_stack([xx.ravel(), yy.ravel()])),
                             dtype=bool).reshape(shape)
            if len(self._masks) > 8:
                self._masks.clear()
            self._masks[key] = hit
        return hit

    def near(self, centre: np.ndarray, radius: float) -> np.ndarray:
        return np.asarray(self.tree.query_ball_point(centre, radius), dtype=np.int64)

    def gains(self, i: int, poses: Sequence[Pose], u: np.ndarray) -> np.ndarray:
        """``sum_t u_t P_i(t)`` for each pose."""
        v = self.vehicles[i]
        out = np.zeros(len(poses))
        for k, pose in enumerate(poses):
            idx = self.near(v.centre_enu(pose, query=True), v.query_radius)
            if idx.size:
                out[k] = float(u[idx] @ v.qos_at(self.xy[idx], pose))
        self.evaluations += len(poses)
        return out

    # ---------------------------------------------------------------- compass search

    def search(self, i: int, pose: Pose, u: np.ndarray, step_m: float,
               step_rad: float) -> tuple[Pose, float]:
        v = self.vehicles[i]
        reach = 4.0 * step_m + 4.0 * step_rad * float(np.hypot(*v.query_centre_body))
        sub_centre = v.centre_enu(pose, query=True)
        idx = self.near(sub_centre, v.query_radius + reach)
        pts, uu = self.xy[idx], u[idx]
        best = float(uu @ v.qos_at(pts, pose)) if idx.size else 0.0
        self.evaluations += 1
        x, y, h = pose
        while step_m >= MIN_STEP_M or step_rad >= MIN_STEP_RAD:
            moves = [(x + step_m, y, h), (x - step_m, y, h), (x, y + step_m, h),
                     (x, y - step_m, h), (x, y, h + step_rad), (x, y, h - step_rad)]
            if float(np.hypot(*(v.centre_enu((x, y, h), query=True) - sub_centre))) > 0.5 * reach:
                sub_centre = v.centre_enu((x, y, h), query=True)
                idx = self.near(sub_centre, v.query_radius + reach)
                pts, uu = self.xy[idx], u[idx]
            if idx.size == 0:
                break
            if v.ground is None:
                body = np.concatenate([_rot_t(pts - (mx, my), mh) for mx, my, mh in moves])
                values = (v.sensor.qos(body).reshape(len(moves), -1) @ uu)
            else:
                values = np.array([float(uu @ v.qos_at(pts, move)) for move in moves])
            if self.admissible is not None:
                values = np.where(self.allowed(moves), values, -np.inf)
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

    def screen(self, i: int, u: np.ndarray, centre: np.ndarray | None = None):
        """Best distinct poses of vehicle ``i`` against weights ``u`` on a grid, the cell, and
        the window screened ((lo, hi) of footprint centres, None for the whole area).

        The grid has ``SCREEN_CELLS`` cells per footprint diameter, fewer (down to
        ``SCREEN_MIN_CELLS``) when the area would need more than ``SCREEN_MAX_SIDE`` cells a
        side; past that (a swarm over a wide area) a window of ``SCREEN_MAX_SIDE`` cells about
        ``centre`` (the vehicle's footprint centre) is screened instead.
        """
        from scipy import fft

        v = self.vehicles[i]
        span = float(max(self.hi - self.lo))
        cell = max(2.0 * v.radius / SCREEN_CELLS, span / SCREEN_MAX_SIDE, 1e-3)
        lo, hi = self.lo, self.hi
        xy, uu = self.xy, u
        window = None
        if cell > 2.0 * v.radius / SCREEN_MIN_CELLS:
            # too coarse for this footprint over the whole area: a window about the vehicle
            # (always the same size, so the kernels are reused from round to round)
            cell = 2.0 * v.radius / SCREEN_MIN_CELLS
            half = 0.5 * SCREEN_MAX_SIDE * cell
            c = (self.lo + self.hi) / 2.0 if centre is None else np.asarray(centre, dtype=float)
            lo, hi = c - half, c + half
            window = (lo, hi)
            inside = np.all((self.xy >= lo) & (self.xy < hi), axis=1)
            xy, uu = self.xy[inside], u[inside]
        reach = int(math.ceil((v.radius + float(np.hypot(*v.centre_body))) / cell)) + 1
        origin = lo - reach * cell
        shape = tuple(int(math.ceil((hi[k] - lo[k]) / cell)) + 2 * reach + 1 for k in range(2))
        shape = tuple(fft.next_fast_len(s, real=True) for s in shape)
        gi = np.floor((xy - origin) / cell).astype(np.int64)
        hist = np.bincount(gi[:, 0] * shape[1] + gi[:, 1], weights=uu,
                           minlength=shape[0] * shape[1]).reshape(shape)
        spec = fft.rfft2(hist, workers=self.workers)
        corr = fft.irfft2(spec[None] * self._kernels(v, cell, reach, shape), shape, axes=(1, 2),
                          workers=self.workers)
        # the best over headings per cell; which heading, only at the peaks picked below
        best = corr.max(axis=0)
        mask = self._grid_mask(origin, cell, shape)
        if mask is not None:
            best[~mask] = -np.inf
        # non-maximum suppression: distinct positions at least a footprint radius apart
        out: list[Pose] = []
        flat = best.ravel()
        sup = max(1, int(round(v.radius / cell)))
        for _ in range(SCREEN_PEAKS):
            k = int(np.argmax(flat))
            if not np.isfinite(flat[k]) or flat[k] <= 0.0:
                break
            a, b = divmod(k, shape[1])
            out.append((float(origin[0] + (a + 0.5) * cell), float(origin[1] + (b + 0.5) * cell),
                        2.0 * math.pi * int(np.argmax(corr[:, a, b])) / SCREEN_HEADINGS))
            grid = flat.reshape(shape)
            grid[max(0, a - sup):a + sup + 1, max(0, b - sup):b + sup + 1] = -np.inf
        return out, cell, window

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


_P_MAX = 1.0 - 1e-12        # detection probabilities are clipped here before log(1 - p)
MIN_SENSOR_AGL_M = 2.0      # over terrain, flying above home: a pose whose sensor would be lower
                            # than this above the ground is not admissible (it sees nothing)


class _State:
    """The fleet's detections, sparse: per vehicle the targets it sees and their P_i, and
    ``log_miss = sum_i log(1 - P_i)`` per target (memory O(targets + footprint members))."""

    def __init__(self, problem: _Problem, poses: Sequence[Pose | None]):
        self.problem = problem
        self.log_miss = np.zeros(len(problem.xy))
        self.seen: list[tuple[np.ndarray, np.ndarray]] = [(np.zeros(0, np.int64), np.zeros(0))
                                                          for _ in poses]
        self.poses: list[Pose | None] = [None] * len(poses)
        for i, pose in enumerate(poses):
            self.set(i, pose)

    def current(self, i: int) -> Pose | None:
        return self.poses[i]

    def set(self, i: int, pose: Pose | None) -> None:
        self.poses[i] = None if pose is None else tuple(map(float, pose))
        idx, p = self.seen[i]
        if idx.size:
            self.log_miss[idx] -= np.log1p(-p)
        if pose is None:
            self.seen[i] = (np.zeros(0, np.int64), np.zeros(0))
            return
        v = self.problem.vehicles[i]
        idx = self.problem.near(v.centre_enu(pose, query=True), v.query_radius)
        p = np.minimum(v.qos_at(self.problem.xy[idx], pose), _P_MAX) if idx.size else np.zeros(0)
        keep = p > 0.0
        idx, p = idx[keep], p[keep]
        self.log_miss[idx] += np.log1p(-p)
        self.seen[i] = (idx, p)

    def residual(self, i: int) -> np.ndarray:
        """``u_t = w_t prod_{k != i} (1 - P_k(t))``."""
        u = self.problem.w * np.exp(self.log_miss)
        idx, p = self.seen[i]
        if idx.size:
            u[idx] = self.problem.w[idx] * np.exp(self.log_miss[idx] - np.log1p(-p))
        return u

    def gain(self, i: int, u: np.ndarray) -> float:
        idx, p = self.seen[i]
        return float(u[idx] @ p) if idx.size else 0.0

    def objective(self) -> float:
        return float(self.problem.w @ -np.expm1(self.log_miss))


def _ascent(problem: _Problem, poses: list[Pose | None], candidates, *, screen: bool,
            max_rounds: int) -> tuple[list[Pose | None], int, _State]:
    n = len(problem.vehicles)
    state = _State(problem, poses)
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        before = state.objective()
        for i in range(n):
            u = state.residual(i)
            current = poses[i]
            cur_gain = state.gain(i, u)
            options: list[Pose] = []
            step_m = None
            if screen:
                centre = problem.vehicles[i].centre_enu(current) if current is not None else None
                peaks, cell, window = problem.screen(i, u, centre)
                options += peaks
                step_m = cell
                for pose in (candidates[i] if candidates is not None else ()):
                    c = problem.vehicles[i].centre_enu(pose)
                    if window is None or np.all((c >= window[0]) & (c <= window[1])):
                        options.append(pose)
            if step_m is None:
                step_m = 2.0 * problem.vehicles[i].radius / SCREEN_CELLS
            step_rad = math.pi / SCREEN_HEADINGS
            starts: list[Pose] = []
            if options and problem.admissible is not None:
                options = [o for o, ok in zip(options, problem.allowed(options)) if ok]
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
                state.set(i, best_pose)
        after = state.objective()
        if after - before <= RTOL * max(after, 1e-12):
            break
    return poses, rounds, state


def _clusters_of(problem: _Problem, state: _State, poses: list[Pose | None], labels: np.ndarray,
                 k: int, centres: np.ndarray) -> dict[int, int]:
    out = {}
    for i, pose in enumerate(poses):
        if pose is None:
            continue
        idx, p = state.seen[i]
        per = np.bincount(labels[idx], weights=problem.w[idx] * p, minlength=k)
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
                        starts: Sequence[dict[int, Pose]] = (),
                        max_rounds: int | None = None, workers: int = 1,
                        admissible=None, ground=None,
                        references: Sequence[str] | None = None, dask=None) -> DetectionResult:
    """Poses of every vehicle that maximise the fleet's weighted expected detections
    (``planning.detsearch``: candidates, lazy greedy, swaps and a polish, and the bound).

    ``sensors[i]`` is vehicle ``i``'s sensor model, ``start`` its earth-mover pose (vehicles
    missing from it start undeployed), ``starts`` further whole start sets (e.g. the paper
    matcher's poses), ``candidates[i]`` further poses to consider (its earth-mover pose on
    every cluster). The plan is never below any start. ``labels``/``k``/``centres_enu_m`` are
    the clusters, used to name the cluster each vehicle is sent to: the one whose targets it
    detects most (by weight). Every vehicle ends deployed. ``workers``/``dask``: where the
    candidate work runs (``planning.executor``; the result does not depend on it; over terrain
    or with zones it runs in this process). ``admissible``: where a vehicle may stand (see the
    module doc); the starts and candidates are then expected admissible (those that are not
    are left out). ``ground``/``references``: the terrain (module doc). ``max_rounds``: rounds
    of swaps and polish (None: ``detsearch.ROUNDS``).
    """
    from .detsearch import HEADINGS, ROUNDS, screen_cell
    from .detsearch import search as candidate_search
    from .executor import open_executor, pool_size

    xy, w = _check(sensors, xy_enu_m, weights)
    problem = _Problem(sensors, xy, w, 1, admissible, ground, references)
    n = len(sensors)
    models: list[_Vehicle] = []
    model_of: list[int] = []
    for v in problem.vehicles:
        for m, other in enumerate(models):
            if other is v:
                break
        else:
            m = len(models)
            models.append(v)
        model_of.append(m)
    start_sets = [[s.get(i) for i in range(n)] for s in [start, *starts]]
    seeds: dict[int, list[Pose]] = {}
    if candidates is not None:
        for i, row in enumerate(candidates):
            seen = seeds.setdefault(model_of[i], [])
            for pose in row:
                pose = tuple(map(float, pose))
                if pose not in seen:
                    seen.append(pose)
    span = float(max(problem.hi - problem.lo))
    steps = [screen_cell(v, span) for v in models]

    def polish(i, pose, u):
        return problem.search(i, pose, u, steps[model_of[i]], math.pi / HEADINGS)

    def finish(poses):
        # best responses: each vehicle screened against what the others leave (FFT on the area)
        problem.workers = max(1, int(workers))
        out, _, st = _ascent(problem, list(poses), candidates, screen=True, max_rounds=BEST_RESPONSE_ROUNDS)
        return out, st

    local_only = ground is not None or admissible is not None
    shared = {"det": {"vehicles": models, "xy": xy, "w": w, "tree": problem.tree}}
    runner = open_executor(shared, workers=1 if local_only else pool_size(max(1, int(workers)), n * len(xy)),
                           dask=None if local_only else dask)
    try:
        poses, state, report = candidate_search(
            models, model_of, xy, w, start_sets, seeds, make_state=lambda ps: _State(problem, ps),
            polish=polish, runner=runner, allowed=problem.allowed if admissible is not None else None,
            rounds=ROUNDS if max_rounds is None else int(max_rounds),
            finish=finish if n <= BEST_RESPONSE_MAX_VEHICLES else None, tree=problem.tree,
            score=problem.gains, windowed=not local_only, steps=steps)
    finally:
        runner.close()
    start_value = report.start_objectives[0]
    for i, pose in enumerate(poses):     # a vehicle that adds nothing anywhere keeps its start
        if pose is None:
            fallback = (list(candidates[i]) if candidates is not None else []) or [(0.0, 0.0, 0.0)]
            fallback = [f for f, ok in zip(fallback, problem.allowed(fallback)) if ok] or fallback
            poses[i] = fallback[0]
            state.set(i, poses[i])
    cluster_of = _clusters_of(problem, state, poses, np.asarray(labels), k, np.asarray(centres_enu_m))
    uncovered = tuple(j for j in range(k) if j not in set(cluster_of.values()))
    return DetectionResult(poses={i: tuple(map(float, pz)) for i, pz in enumerate(poses)},
                           cluster_of=cluster_of, uncovered=uncovered,
                           objective=state.objective(), start_objective=start_value,
                           rounds=report.rounds, evaluations=problem.evaluations, search=report)


def local_search(sensors: Sequence, xy_enu_m, weights, start: dict[int, Pose], *,
                 max_rounds: int = MAX_ROUNDS, ground=None,
                 references: Sequence[str] | None = None) -> tuple[dict[int, Pose], float]:
    """The plain baseline: compass search on the fleet objective from ``start``, no screening.

    Returns the poses and the weighted expected detections there.
    """
    xy, w = _check(sensors, xy_enu_m, weights)
    problem = _Problem(sensors, xy, w, 1, None, ground, references)
    poses: list[Pose | None] = [start.get(i) for i in range(len(sensors))]
    poses, _, state = _ascent(problem, poses, None, screen=False, max_rounds=max_rounds)
    return {i: pz for i, pz in enumerate(poses) if pz is not None}, state.objective()


def expected_detections(sensors: Sequence, xy_enu_m, weights, poses: dict[int, Pose], *,
                        ground=None, references: Sequence[str] | None = None) -> float:
    """Weighted expected detections of vehicles ``poses`` (index -> pose), over ``ground``
    when given (flat otherwise)."""
    xy, w = _check(sensors, xy_enu_m, weights)
    problem = _Problem(sensors, xy, w, 1, None, ground, references)
    return _State(problem, [poses.get(i) for i in range(len(sensors))]).objective()


def detections_assignment(sensors: Sequence, targets, clusters, matrix, emd_assignment, *, workers: int = 1,
                          admissible=None, ground=None, references: Sequence[str] | None = None,
                          dask=None, starts: Sequence[dict[int, Pose]] = ()):
    """The ``detections`` stage of a plan: (Assignment, poses, DetectionResult).

    ``targets`` is the ``LocalTargets``, ``clusters`` the ``Clusters``, ``matrix`` the
    ``MatchMatrix`` and ``emd_assignment`` the earth-mover ``Assignment`` whose poses are the
    start. Every vehicle is deployed; ``cost`` totals C* of the clusters named. ``admissible``:
    where a vehicle may stand (``matrix`` then holds the constrained matches, whose poses are).
    """
    from ..types import Assignment

    start = {}
    for i, j in emd_assignment.cluster_of.items():
        m = matrix.matches[i][j]
        start[i] = (float(m.translation_enu_m[0]), float(m.translation_enu_m[1]),
                    float(m.heading_enu_rad))
    candidates = [[(float(m.translation_enu_m[0]), float(m.translation_enu_m[1]),
                    float(m.heading_enu_rad)) for m in row] for row in matrix.matches]
    res = maximise_detections(sensors, targets.xy_enu_m, targets.weight, start,
                              labels=clusters.labels, k=clusters.k,
                              centres_enu_m=clusters.centers_enu_m, candidates=candidates,
                              starts=starts, workers=workers, admissible=admissible, ground=ground,
                              references=references, dask=dask)
    total = float(sum(matrix.costs[i, j] for i, j in res.cluster_of.items()))
    assignment = Assignment(cluster_of=dict(res.cluster_of), idle=(), uncovered=res.uncovered,
                            total_cost=total)
    return assignment, res.poses, res
