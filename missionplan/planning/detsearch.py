"""The detections search: greedy and swaps over candidate poses, a polish on the exact objective,
and the bound that says how far the plan can be from the best over its candidates.

Over a finite set of candidate poses, the fleet's expected detections

    E(S) = sum_t w_t (1 - prod_{(i, c) in S} (1 - P_c(t)))

is a monotone submodular function of the set S of (vehicle, pose) choices (probabilistic
coverage), and one pose per vehicle is a partition matroid; vehicles that carry the same sensor
model share their candidates, so a model with n vehicles is one part of capacity n. The search:

1. **Candidates** per sensor model: the seeds (every start's poses of its vehicles, its
   earth-mover pose on every cluster, and any further poses the caller gives), and spread
   alternatives: the correlation of the target-weight histogram with the model's QoS kernel at
   ``HEADINGS`` headings (FFT), on tiles of at most ``TILE_CELLS`` cells a side whose halo is the
   footprint's reach (windows that fit the footprints; empty tiles are skipped), then the best
   distinct positions (non-maximum suppression at a footprint radius) with their best heading and
   the best one at least a quarter turn from it, ``SPREAD_PER_VEHICLE`` per vehicle of the model
   plus ``SPREAD_MIN``. Every candidate is scored exactly on the targets its footprint reaches
   (a sparse candidates x targets matrix of detection probabilities).
2. **Lazy greedy** over the matroid (each pick the candidate with the largest marginal gain
   whose model has a vehicle left; gains only fall, so a stale gain is an upper bound and only
   the top of the heap is re-scored); the picks go to the model's vehicles by a least-distance
   assignment from their first start.
3. **The best start**: the greedy set and every start set (e.g. the earth-mover poses) are
   scored exactly; the search goes on from the best, so it never ends below any start.
4. **Rounds** of (a) swaps: each vehicle in turn moves to the candidate of its model with the
   largest marginal gain given the others, when that beats what it adds where it is (the
   assignment of vehicles to places revisited after every move), and (b) a polish: a compass
   search over (x, y, heading) on the exact objective from each vehicle's pose (the caller's
   ``polish``); until a round gains less than ``RTOL`` of E, at most ``ROUNDS``.
5. **The bound**: for the optimum S* over the candidates, E(S*) <= E(S) + sum_{e in S*}
   gain(e | S), and S* holds at most n_m distinct candidates of a model with n_m vehicles, so
   ``upper_bound = E(S) + sum_m (sum of the n_m largest gains of model m's candidates given S)``
   (the candidates include the final poses, whose gain is 0). ``gap = (upper_bound - E) /
   upper_bound``: the plan has at least ``1 - gap`` of the best plan over its candidate poses.

The candidate work (tiles, then the rows of the matrix) runs as tasks on an executor
(``planning.executor``: this process, a fork pool or Dask); every task depends only on its
inputs and results are gathered in task order, so the plan is the same on any executor. No
random choice is made: the plan depends only on the inputs (and the seed through them).

The fleet state and the exact single-vehicle search are the caller's (``planning.objective``),
passed in as objects: ``vehicles[i]`` (``sensor``, ``radius``, ``centre_body``,
``centre_enu(pose, query=True)``, ``query_radius``, ``qos_at(xy, pose)``), ``state``
(``log_miss``, ``seen[i]``, ``set(i, pose)``, ``objective()``) and ``polish(i, pose, u)``.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

HEADINGS = 24                # headings of the best-response windows ...
CANDIDATE_HEADINGS = 12      # ... and of the spread alternatives
SCREEN_CELLS = 10            # screening cells across a footprint's diameter ...
SCREEN_MIN_CELLS = 4         # ... down to this many on wide areas (the tiles grow in number)
SCREEN_MAX_SIDE = 384        # cells a side over the whole area before the cells grow coarser
TILE_CELLS = 512             # pose cells a side of one tile (its halo on top)
SPREAD_PER_VEHICLE = 16
SPREAD_MIN = 16
NMS_RADIUS = 0.25            # peaks at least this many footprint radii apart
SECOND_HEADING_WITHIN = 0.7  # a peak's second heading is a candidate when it scores this much
ROUNDS = 2
RTOL = 1e-3
PEAK_WITHIN = 0.9            # a window's peak is polished when it scores this much of the pose
LOCAL_CELLS = 40             # pose cells a side of a vehicle's best-response window
LOCAL_PEAKS = 2              # ... and the poses of it polished
BOUND_STEPS = 1              # candidates per vehicle on the bound's greedy chain
GAIN_TOL = 1e-9              # a move must gain this fraction more than the pose it leaves

Pose = tuple[float, float, float]


@dataclass
class SearchReport:
    """What the search did and how good its plan is."""

    objective: float                 # E at the plan
    upper_bound: float               # at least the best E over the candidate poses
    gap: float                       # (upper_bound - objective) / upper_bound
    greedy_objective: float          # E of the lazy-greedy set
    start_objectives: list[float]    # E of each start set
    started_from: str                # 'greedy' or 'start N'
    candidates: int                  # candidate poses over all models
    rounds: int
    swaps: int                       # vehicles moved to another candidate
    polished: int                    # polish steps that gained
    tiles: int                       # screening tiles over all models
    tasks: int
    executor: str
    history: list[float] = field(default_factory=list)    # E after each round

    def to_dict(self) -> dict:
        return {"value": self.objective, "upper_bound": self.upper_bound, "gap": self.gap,
                "greedy": self.greedy_objective, "starts": list(self.start_objectives),
                "started_from": self.started_from, "candidates": self.candidates,
                "rounds": self.rounds, "swaps": self.swaps, "polished": self.polished,
                "tiles": self.tiles, "executor": self.executor}


# --------------------------------------------------------------------------- geometry


def _rot_t(points: np.ndarray, heading: float) -> np.ndarray:
    c, s = math.cos(heading), math.sin(heading)
    return points @ np.array([[c, -s], [s, c]])


def _wrap(h: float) -> float:
    return math.atan2(math.sin(h), math.cos(h))


def screen_cell(v, span_m: float) -> float:
    """Screening cell of a model over an area of ``span_m``: ``SCREEN_CELLS`` cells per footprint
    diameter, coarser when the area would need more than ``SCREEN_MAX_SIDE`` a side, at most a
    quarter of the diameter."""
    d = 2.0 * v.radius
    return max(min(max(d / SCREEN_CELLS, span_m / SCREEN_MAX_SIDE), d / SCREEN_MIN_CELLS), 1e-3)


def _reach_cells(v, cell: float) -> int:
    return int(math.ceil((v.radius + float(np.hypot(*v.centre_body))) / cell)) + 1


# --------------------------------------------------------------------------- tasks (run on workers)


def screen_task(shared, model: int, tiles, cell: float, caps, weights=None, headings: int = 0):
    """Spread alternatives of one model on its tiles: [(score, tile, pose)] (tile order, best
    first within a tile). ``tiles``: (lo, n_cells) of each tile's pose cells; ``weights`` the
    targets' weights to screen (None: the shared ones)."""
    from scipy import fft

    vehicles, xy = shared["vehicles"], shared["xy"]
    w = shared["w"] if weights is None else np.asarray(weights, dtype=np.float64)
    v = vehicles[model]
    reach = _reach_cells(v, cell)
    side = max(n for _, n in tiles) if tiles else 0
    shape = tuple([fft.next_fast_len(side + 2 * reach + 1, real=True)] * 2)
    nh = headings or CANDIDATE_HEADINGS
    kern = _kernels(v, cell, reach, shape, nh)
    sup = max(1, int(round(NMS_RADIUS * v.radius / cell)))
    quarter = nh // 4
    out = []
    for t, ((lo, n), cap) in enumerate(zip(tiles, caps)):
        lo = np.asarray(lo, dtype=float)
        origin = lo - reach * cell
        top = origin + np.asarray(shape) * cell
        inside = np.all((xy >= origin) & (xy < top), axis=1)
        if not inside.any() or cap <= 0:
            continue
        gi = np.floor((xy[inside] - origin) / cell).astype(np.int64)
        gi = np.clip(gi, 0, np.asarray(shape) - 1)
        hist = np.bincount(gi[:, 0] * shape[1] + gi[:, 1], weights=w[inside],
                           minlength=shape[0] * shape[1]).reshape(shape)
        corr = fft.irfft2(fft.rfft2(hist)[None] * kern, shape, axes=(1, 2))
        best = np.full(shape, -np.inf)
        core = (slice(reach, reach + n), slice(reach, reach + n))
        best[core] = corr[(slice(None),) + core].max(axis=0)
        flat = best.ravel()
        for _ in range(int(cap)):
            k = int(np.argmax(flat))
            if not np.isfinite(flat[k]) or flat[k] <= 0.0:
                break
            a, b = divmod(k, shape[1])
            x, y = float(origin[0] + (a + 0.5) * cell), float(origin[1] + (b + 0.5) * cell)
            col = corr[:, a, b]
            h1 = int(np.argmax(col))
            out.append((float(col[h1]), t, (x, y, _wrap(2.0 * math.pi * h1 / nh))))
            far = np.abs((np.arange(nh) - h1 + nh // 2) % nh - nh // 2) >= quarter
            h2 = int(np.flatnonzero(far)[np.argmax(col[far])])
            if col[h2] >= SECOND_HEADING_WITHIN * col[h1] and col[h2] > 0.0:
                out.append((float(col[h2]), t, (x, y, _wrap(2.0 * math.pi * h2 / nh))))
            best[max(0, a - sup):a + sup + 1, max(0, b - sup):b + sup + 1] = -np.inf
    return out


def _kernels(v, cell: float, reach: int, shape, headings: int = HEADINGS) -> np.ndarray:
    """conj(rfft2) of the model's QoS kernel at ``headings`` headings, wrapped onto the grid."""
    from scipy import fft

    off = np.arange(-reach, reach + 1)
    dx, dy = np.meshgrid(off, off, indexing="ij")
    delta = np.column_stack([dx.ravel(), dy.ravel()]) * cell
    kern = np.zeros((headings,) + tuple(shape))
    ix, iy = dx.ravel() % shape[0], dy.ravel() % shape[1]
    turned = np.concatenate([_rot_t(delta, 2.0 * math.pi * k / headings) for k in range(headings)])
    kern[:, ix, iy] = v.sensor.qos(turned).reshape(headings, -1)
    return np.conj(fft.rfft2(kern, axes=(1, 2)))


def rows_task(shared, model: int, poses):
    """The detection probabilities of each pose of one model on the targets it reaches:
    (lengths, target indices, probabilities), concatenated in pose order."""
    vehicles, xy, tree = shared["vehicles"], shared["xy"], shared["tree"]
    v = vehicles[model]
    centres = np.array([v.centre_enu(p, query=True) for p in poses]).reshape(-1, 2)
    near = tree.query_ball_point(centres, v.query_radius, return_sorted=True) if len(poses) else []
    idx_parts = [np.asarray(idx, dtype=np.int64) for idx in near]
    if not idx_parts:
        return np.zeros(0, np.int64), np.zeros(0, np.int32), np.zeros(0)
    if getattr(v, "ground", None) is None:
        # flat ground: every pose's targets in the body frame, one call of the sensor model
        body = np.concatenate([_rot_t(xy[idx] - pose[:2], pose[2]) for pose, idx in zip(poses, idx_parts)])
        p_all = np.minimum(v.sensor.qos(body), P_MAX) if len(body) else np.zeros(0)
        cuts = np.cumsum([len(idx) for idx in idx_parts])[:-1]
        p_parts = np.split(p_all, cuts)
    else:
        p_parts = [np.minimum(v.qos_at(xy[idx], pose), P_MAX) if idx.size else np.zeros(0)
                   for pose, idx in zip(poses, idx_parts)]
    lengths, keep_idx, keep_p = [], [], []
    for idx, p in zip(idx_parts, p_parts):
        keep = p > 0.0
        keep_idx.append(idx[keep].astype(np.int32))
        keep_p.append(p[keep])
        lengths.append(int(keep.sum()))
    return np.asarray(lengths, np.int64), np.concatenate(keep_idx), np.concatenate(keep_p)


P_MAX = 1.0 - 1e-12


class LocalScreen:
    """Best responses in a window about a vehicle: the correlation of the residual weights with
    its model's kernel on ``LOCAL_CELLS`` pose cells a side (``SCREEN_CELLS`` per footprint
    diameter) about its footprint's centre, the best ``LOCAL_PEAKS`` distinct poses."""

    def __init__(self, xy: np.ndarray, tree, kernels: dict | None = None):
        self.xy, self.tree = xy, tree
        self.kernels: dict[int, tuple] = {} if kernels is None else kernels

    def peaks(self, v, pose: Pose, u: np.ndarray) -> list[Pose]:
        from scipy import fft

        cell = 2.0 * v.radius / SCREEN_CELLS
        hit = self.kernels.get(id(v))
        if hit is None:
            reach = _reach_cells(v, cell)
            shape = tuple([fft.next_fast_len(LOCAL_CELLS + 2 * reach + 1, real=True)] * 2)
            hit = self.kernels[id(v)] = (v, reach, shape, _kernels(v, cell, reach, shape))
        _, reach, shape, kern = hit
        c = v.centre_enu(pose)
        origin = c - (0.5 * LOCAL_CELLS + reach) * cell
        half = 0.5 * shape[0] * cell
        idx = np.asarray(self.tree.query_ball_point(origin + half, half * math.sqrt(2.0)), dtype=np.int64)
        if not idx.size:
            return []
        gi = np.floor((self.xy[idx] - origin) / cell).astype(np.int64)
        ok = np.all((gi >= 0) & (gi < np.asarray(shape)), axis=1)
        gi, uu = gi[ok], u[idx[ok]]
        hist = np.bincount(gi[:, 0] * shape[1] + gi[:, 1], weights=uu,
                           minlength=shape[0] * shape[1]).reshape(shape)
        corr = fft.irfft2(fft.rfft2(hist)[None] * kern, shape, axes=(1, 2))
        best = np.full(shape, -np.inf)
        core = (slice(reach, reach + LOCAL_CELLS),) * 2
        best[core] = corr[(slice(None),) + core].max(axis=0)
        sup = max(1, int(round(v.radius / cell)))
        out = []
        for _ in range(LOCAL_PEAKS):
            k = int(np.argmax(best))
            a, b = divmod(k, shape[1])
            if not np.isfinite(best[a, b]) or best[a, b] <= 0.0:
                break
            h = int(np.argmax(corr[:, a, b]))
            out.append((float(origin[0] + (a + 0.5) * cell), float(origin[1] + (b + 0.5) * cell),
                        _wrap(2.0 * math.pi * h / HEADINGS)))
            best[max(0, a - sup):a + sup + 1, max(0, b - sup):b + sup + 1] = -np.inf
        return out


# --------------------------------------------------------------------------- best responses in windows


MIN_STEP_M = 0.5
MIN_STEP_RAD = math.radians(0.5)


def compass(v, xy, u, tree, pose: Pose, step_m: float, step_rad: float, lo, hi) -> tuple[Pose, float]:
    """Compass search of one flat-ground vehicle over (x, y, heading) on ``sum u P``: the six
    moves scored at once, steps halved down to ``MIN_STEP_M`` / ``MIN_STEP_RAD``; a move whose
    footprint centre leaves the box ``lo``..``hi`` is not taken. Returns the pose and its score."""
    reach = 4.0 * step_m + 4.0 * step_rad * float(np.hypot(*v.centre_body))
    min_m = max(MIN_STEP_M, v.radius / 50.0)

    def near(p):
        c = v.centre_enu(p)
        return c, np.asarray(tree.query_ball_point(c, v.radius + reach), dtype=np.int64)

    centre, idx = near(pose)
    pts, uu = xy[idx], u[idx]
    x, y, h = pose
    best = float(uu @ v.sensor.qos(_rot_t(pts - (x, y), h))) if idx.size else 0.0
    while step_m >= min_m or step_rad >= MIN_STEP_RAD:
        moves = [(x + step_m, y, h), (x - step_m, y, h), (x, y + step_m, h),
                 (x, y - step_m, h), (x, y, h + step_rad), (x, y, h - step_rad)]
        if float(np.hypot(*(v.centre_enu((x, y, h)) - centre))) > 0.5 * reach:
            centre, idx = near((x, y, h))
            pts, uu = xy[idx], u[idx]
        if idx.size == 0:
            break
        body = np.concatenate([_rot_t(pts - (mx, my), mh) for mx, my, mh in moves])
        values = v.sensor.qos(body).reshape(len(moves), -1) @ uu
        for k, move in enumerate(moves):
            c = v.centre_enu(move)
            if np.any(c < lo) or np.any(c > hi):
                values[k] = -np.inf
        k = int(np.argmax(values))
        if values[k] > best * (1.0 + 1e-12) + 1e-12:
            best = float(values[k])
            x, y, h = moves[k]
        else:
            step_m *= 0.5
            step_rad *= 0.5
    return (x, y, _wrap(h)), best


def respond_task(shared, groups, steps):
    """Best responses of the vehicles of independent windows, each window's vehicles in turn:
    [(vehicle, new pose or None)]. ``groups``: (target indices of the window, their log-miss,
    [(vehicle, model, pose, own target positions in the window, own P)]); ``steps[m]``: the
    compass's first step for model ``m``."""
    from scipy.spatial import cKDTree

    vehicles, xy_all, w_all = shared["vehicles"], shared["xy"], shared["w"]
    out = []
    kernels: dict = {}
    for region, log_miss, members in groups:
        xy, w = xy_all[region], w_all[region]
        log_miss = np.array(log_miss, dtype=np.float64)
        tree = cKDTree(xy)
        local = LocalScreen(xy, tree, kernels)
        u = w * np.exp(log_miss)
        for i, m, pose, own, p in members:
            v = vehicles[m]
            if own.size:
                log_miss[own] -= np.log1p(-p)
                u[own] = w[own] * np.exp(log_miss[own])
            cell = 2.0 * v.radius / SCREEN_CELLS
            c0 = v.centre_enu(pose)
            lo, hi = c0 - 0.5 * LOCAL_CELLS * cell, c0 + 0.5 * LOCAL_CELLS * cell
            own_gain = float(u[own] @ p) if own.size else 0.0
            tries = [pose]
            peaks = local.peaks(v, pose, u)
            if peaks:
                scores = [compass(v, xy, u, tree, q, 0.0, 0.0, lo, hi)[1] for q in peaks]
                k = int(np.argmax(scores))
                if scores[k] >= PEAK_WITHIN * own_gain:
                    tries.append(peaks[k])
            best_pose, best_gain = None, own_gain * (1.0 + 1e-12) + 1e-12
            for q in tries:
                new, gain = compass(v, xy, u, tree, q, min(steps[m], cell), math.pi / HEADINGS, lo, hi)
                if gain > best_gain:
                    best_pose, best_gain = new, gain
            final = best_pose if best_pose is not None else pose
            idx = np.asarray(tree.query_ball_point(v.centre_enu(final), v.radius), dtype=np.int64)
            q = np.minimum(v.sensor.qos(_rot_t(xy[idx] - final[:2], final[2])), P_MAX) if idx.size else np.zeros(0)
            log_miss[idx] += np.log1p(-q)
            touched = np.union1d(own, idx)
            u[touched] = w[touched] * np.exp(log_miss[touched])
            out.append((i, best_pose))
    return out


def windowed_round(vehicles, model_of, state, runner, xy: np.ndarray, steps) -> int:
    """One round of best responses in windows: vehicles in tiles of a 2 x 2 checkerboard whose
    side holds a best-response window and the footprint twice, so the vehicles of one colour
    cannot reach each other's targets; the tiles of a colour run in parallel, the colours in
    turn. Returns the vehicles moved."""
    from .executor import chunks, task_count

    n = len(model_of)
    half = {m: 0.5 * LOCAL_CELLS * 2.0 * vehicles[m].radius / SCREEN_CELLS + vehicles[m].radius
            for m in set(model_of)}
    margin = max(half.values()) + 1.0
    side = 2.0 * margin
    centres = np.array([vehicles[model_of[i]].centre_enu(state.current(i)) if state.current(i) is not None
                        else (np.nan, np.nan) for i in range(n)])
    ok = np.isfinite(centres[:, 0])
    if not ok.any():
        return 0
    lo = np.nanmin(centres, axis=0)
    tile = np.zeros((n, 2), dtype=np.int64)
    tile[ok] = np.floor((centres[ok] - lo) / side).astype(np.int64)
    moved = 0
    order = np.argsort(xy[:, 0], kind="stable")
    xs = xy[order, 0]
    for phase in ((0, 0), (0, 1), (1, 0), (1, 1)):
        sel = [i for i in range(n) if ok[i] and tile[i, 0] % 2 == phase[0] and tile[i, 1] % 2 == phase[1]]
        if not sel:
            continue
        by_tile: dict[tuple[int, int], list[int]] = {}
        for i in sel:
            by_tile.setdefault((int(tile[i, 0]), int(tile[i, 1])), []).append(i)
        groups = []
        for (a, b), members in sorted(by_tile.items()):
            blo = lo + np.array([a, b]) * side - margin
            bhi = lo + np.array([a + 1, b + 1]) * side + margin
            cand = order[np.searchsorted(xs, blo[0], "left"):np.searchsorted(xs, bhi[0], "right")]
            inside = cand[(xy[cand, 1] >= blo[1]) & (xy[cand, 1] <= bhi[1])]
            region = np.sort(inside)
            items = []
            for i in members:
                idx, p = state.seen[i]
                pos = np.searchsorted(region, idx)
                keep = (pos < len(region)) & (region[np.minimum(pos, len(region) - 1)] == idx)
                items.append((i, int(model_of[i]), state.current(i), pos[keep], p[keep]))
            groups.append((region, state.log_miss[region], items))
        load = np.array([len(g[0]) * len(g[2]) + 1 for g in groups], dtype=np.float64)
        tasks = [([groups[q] for q in chunk], steps) for chunk in chunks(load, task_count(runner.workers))]
        for result in runner.map(respond_task, "det", tasks):
            for i, pose in result:
                if pose is not None:
                    state.set(i, pose)
                    moved += 1
    return moved


# --------------------------------------------------------------------------- the search


class Candidates:
    """Candidate poses of every model and their sparse detection probabilities (CSR rows; the
    transpose, targets x candidates, for the gain updates)."""

    def __init__(self, models: np.ndarray, poses: list[Pose], lengths, idx, p, n_targets: int):
        from scipy.sparse import csr_matrix

        self.model = np.asarray(models, dtype=np.int64)
        self.poses = poses
        indptr = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
        self.a = csr_matrix((np.asarray(p, dtype=np.float64), np.asarray(idx, dtype=np.int32), indptr),
                            shape=(len(poses), n_targets))
        self.at = self.a.T.tocsr()
        self.rows_of = {}
        for m in np.unique(self.model):
            self.rows_of[int(m)] = np.flatnonzero(self.model == m)

    def __len__(self) -> int:
        return len(self.poses)

    def merged(self, other: "Candidates") -> "Candidates":
        """These candidates and ``other``'s, in one set."""
        from scipy.sparse import vstack

        out = Candidates.__new__(Candidates)
        out.model = np.concatenate([self.model, other.model])
        out.poses = list(self.poses) + list(other.poses)
        out.a = vstack([self.a, other.a], format="csr")
        out.at = out.a.T.tocsr()
        out.rows_of = {int(m): np.flatnonzero(out.model == m) for m in np.unique(out.model)}
        return out

    def row(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.a.indptr[c], self.a.indptr[c + 1]
        return self.a.indices[a:b], self.a.data[a:b]


def build_candidates(vehicles: Sequence, counts: dict[int, int], xy: np.ndarray,
                     w: np.ndarray, seeds: dict[int, list[Pose]], *, runner, allowed=None,
                     residual: bool = False) -> tuple[Candidates, int, int]:
    """Candidates of every model (seeds first, then spread alternatives screened on the weights
    ``w``: the targets' own, or with ``residual`` what the fleet leaves undetected); returns
    them, the number of tiles screened and of tasks run. ``vehicles[m]`` is model ``m``'s
    object, ``allowed(poses) -> bool array`` drops inadmissible poses."""
    from .executor import chunks, task_count

    lo, hi = xy.min(axis=0), xy.max(axis=0)
    span = float(max(hi - lo)) + 1e-9
    models = sorted(counts)
    tasks, tile_lists = [], {}
    total_w = float(w.sum()) or 1.0
    for m in models:
        v = vehicles[m]
        cell = screen_cell(v, span)
        pad = v.radius + float(np.hypot(*v.centre_body))
        plo, phi = lo - pad, hi + pad
        n_cells = np.ceil((phi - plo) / cell).astype(int) + 1
        n_tiles = np.ceil(n_cells / TILE_CELLS).astype(int)
        side = int(min(TILE_CELLS, max(n_cells)))
        tile_span = side * cell
        # tiles whose halo holds targets, with their share of the weight
        ti = np.clip(np.floor((xy - plo) / tile_span).astype(np.int64), 0, n_tiles - 1)
        n_all = int(n_tiles.prod())
        mass = np.bincount(ti[:, 0] * n_tiles[1] + ti[:, 1], weights=w, minlength=n_all)
        # tiles with targets, and their neighbours (poses there reach targets across a border:
        # a tile is wider than the reach)
        occ = (np.bincount(ti[:, 0] * n_tiles[1] + ti[:, 1], minlength=n_all) > 0).reshape(tuple(n_tiles))
        grown = occ.copy()
        grown[1:, :] |= occ[:-1, :]
        grown[:-1, :] |= occ[1:, :]
        g2 = grown.copy()
        g2[:, 1:] |= grown[:, :-1]
        g2[:, :-1] |= grown[:, 1:]
        active = g2.ravel()
        want = (SPREAD_PER_VEHICLE * counts[m] + SPREAD_MIN) // (2 if residual else 1)
        tiles, caps = [], []
        for k in np.flatnonzero(active):
            a, b = divmod(int(k), int(n_tiles[1]))
            tiles.append(((float(plo[0] + a * tile_span), float(plo[1] + b * tile_span)), side))
            caps.append(int(math.ceil(2.0 * want * mass[k] / total_w)) + 2)
        tile_lists[m] = (tiles, want)
        # several tasks per model when it has many tiles
        for chunk in chunks(np.asarray(caps, dtype=np.float64), max(1, min(len(tiles), 4))):
            tasks.append((m, [tiles[q] for q in chunk], cell, [caps[q] for q in chunk],
                          w.astype(np.float32) if residual else None))
    found: dict[int, list] = {m: [] for m in models}
    order = 0
    for (m, *_), out in zip(tasks, runner.map(screen_task, "det", tasks)):
        for score, _t, pose in out:
            found[m].append((-score, order, pose))
            order += 1
    cand_models, cand_poses = [], []
    for m in models:
        mine = list(seeds.get(m, ()))
        want = tile_lists[m][1]
        mine += [pose for _, _, pose in sorted(found[m])[:want]]
        if allowed is not None and mine:
            ok = allowed(mine)
            mine = [p for p, good in zip(mine, ok) if good]
        cand_models += [m] * len(mine)
        cand_poses += [tuple(map(float, p)) for p in mine]
    # rows, in chunks of about equal size
    row_tasks = []
    for m in models:
        rows = [k for k, mm in enumerate(cand_models) if mm == m]
        if not rows:
            continue
        for chunk in chunks(np.ones(len(rows)), task_count(runner.workers)):
            row_tasks.append((m, [cand_poses[rows[q]] for q in chunk]))
    lengths, idx, p = [], [], []
    for ln, ix, pp in runner.map(rows_task, "det", row_tasks):
        lengths.append(ln)
        idx.append(ix)
        p.append(pp)
    ordered_poses = [pose for _, poses in row_tasks for pose in poses]
    ordered_models = [m for m, poses in row_tasks for _ in poses]
    cands = Candidates(np.asarray(ordered_models), ordered_poses,
                       np.concatenate(lengths) if lengths else np.zeros(0, np.int64),
                       np.concatenate(idx) if idx else np.zeros(0, np.int32),
                       np.concatenate(p) if p else np.zeros(0), len(xy))
    return cands, sum(len(t) for t, _ in tile_lists.values()), len(tasks) + len(row_tasks)


def lazy_greedy(cands: Candidates, w: np.ndarray, counts: dict[int, int]) -> list[int]:
    """Candidates picked by lazy greedy under the capacities ``counts`` (model -> vehicles), in
    pick order; a candidate may be picked again by another vehicle of its model."""
    miss = np.ones(len(w))
    gains = cands.a @ w
    heap = [(-float(g), c) for c, g in enumerate(gains)]
    heapq.heapify(heap)
    left = dict(counts)
    need = sum(left.values())
    picked: list[int] = []
    while heap and len(picked) < need:
        neg, c = heapq.heappop(heap)
        m = int(cands.model[c])
        if left.get(m, 0) <= 0:
            continue
        idx, p = cands.row(c)
        g = float((w[idx] * miss[idx]) @ p) if idx.size else 0.0
        if heap and g < -heap[0][0] - 1e-12 * max(1.0, abs(g)):
            heapq.heappush(heap, (-g, c))
            continue
        picked.append(c)
        left[m] -= 1
        if idx.size:
            miss[idx] *= 1.0 - p
            heapq.heappush(heap, (-float((w[idx] * miss[idx]) @ p), c))
    return picked


def place(picked: list[int], cands: Candidates, model_of: Sequence[int], anchors: Sequence[Pose | None]
          ) -> list[Pose | None]:
    """The picks of each model given to its vehicles, least total distance from each vehicle's
    anchor pose (vehicles without one: the origin)."""
    from scipy.optimize import linear_sum_assignment

    out: list[Pose | None] = [None] * len(model_of)
    by_model: dict[int, list[int]] = {}
    for c in picked:
        by_model.setdefault(int(cands.model[c]), []).append(c)
    for m, cs in by_model.items():
        vs = [i for i, mm in enumerate(model_of) if mm == m]
        a = np.array([(anchors[i] or (0.0, 0.0, 0.0))[:2] for i in vs], dtype=float)
        b = np.array([cands.poses[c][:2] for c in cs], dtype=float)
        r, k = linear_sum_assignment(np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1]))
        for ri, ki in zip(r, k):
            out[vs[ri]] = cands.poses[cs[ki]]
    return out


def swap_pass(cands: Candidates, state, model_of: Sequence[int], w: np.ndarray) -> int:
    """Each vehicle in turn to the candidate of its model with the largest gain given the others,
    when that beats what it adds at its pose; returns the moves made."""
    u = w * np.exp(state.log_miss)
    g = cands.a @ u
    moves = 0
    for i, m in enumerate(model_of):
        rows = cands.rows_of.get(int(m))
        if rows is None or not rows.size:
            continue
        idx, p = state.seen[i]
        if idx.size:
            u_out = w[idx] * np.exp(state.log_miss[idx] - np.log1p(-p))
            delta = u_out - u[idx]
            g_out = g + cands.at[idx].T @ delta
            own = float(u_out @ p)
        else:
            g_out, own = g, 0.0
        k = int(np.argmax(g_out[rows]))
        best = float(g_out[rows[k]])
        if best <= own * (1.0 + GAIN_TOL) + 1e-12:
            continue
        c = int(rows[k])
        state.set(i, cands.poses[c])
        moves += 1
        new_idx = state.seen[i][0]
        touched = np.union1d(idx, new_idx)
        if touched.size:
            fresh = w[touched] * np.exp(state.log_miss[touched])
            g += cands.at[touched].T @ (fresh - u[touched])
            u[touched] = fresh
    return moves


def upper_bound(cands: Candidates, state, counts: dict[int, int], w: np.ndarray,
                steps: int | None = None) -> float:
    """At least the best E over the candidates: for any set S' of candidates (feasible or not),
    E(S*) <= E(S*  u  S') <= E(S') + sum_{e in S*} gain(e | S') <= E(S') + sum_m (the counts[m]
    largest gains of model m given S'). Evaluated at the state's set and along a greedy chain
    of ``steps`` further candidates added to it (any model; default ``BOUND_STEPS`` per
    vehicle), the least value is returned: adding a candidate raises E(S') by its gain and
    takes the gains of the candidates that overlap it down."""
    u = w * np.exp(state.log_miss)
    g = cands.a @ u
    value = state.objective()
    models = [(rows, counts[m]) for m, rows in cands.rows_of.items() if m in counts and rows.size]

    def top() -> float:
        total = 0.0
        for rows, n in models:
            gm = np.maximum(g[rows], 0.0)
            if n < gm.size:
                gm = np.partition(gm, gm.size - n)[gm.size - n:]
            total += float(gm.sum())
        return total

    best = value + top()
    steps = BOUND_STEPS * sum(counts.values()) if steps is None else int(steps)
    for _ in range(steps):
        c = int(np.argmax(g))
        if g[c] <= 0.0:
            break
        idx, p = cands.row(c)
        gain = float(u[idx] @ p)
        fresh = u[idx] * (1.0 - p)
        g += cands.at[idx].T @ (fresh - u[idx])
        u[idx] = fresh
        value += gain
        best = min(best, value + top())
    return best


def search(vehicles: Sequence, model_of: Sequence[int], xy: np.ndarray, w: np.ndarray,
           starts: Sequence[Sequence[Pose | None]], seeds: dict[int, list[Pose]], *,
           make_state, polish, runner, allowed=None, rounds: int = ROUNDS, refresh: bool = True,
           finish=None, tree=None, score=None, windowed: bool = False, steps=None) -> tuple[list[Pose], object, SearchReport]:
    """The detections search (module doc). ``vehicles[m]``: model ``m``'s object; ``model_of[i]``:
    vehicle ``i``'s model; ``starts``: whole start sets (a pose or None per vehicle; the first is
    the anchor of the placement); ``seeds[m]``: further candidate poses of model ``m``;
    ``make_state(poses)`` the fleet state at poses; ``polish(i, pose, u) -> (pose, gain)`` the
    exact local search of vehicle ``i`` against residual weights ``u``; ``finish(poses) ->
    (poses, state)`` a last improvement (kept only when it gains); ``tree`` (a k-d tree of
    ``xy``) and ``score(i, poses, u) -> gains`` turn on the best-response windows; ``runner`` an executor
    holding ``{"det": {"vehicles", "xy", "w", "tree"}}``. Returns the poses, the final state and
    the report."""
    counts: dict[int, int] = {}
    for m in model_of:
        counts[int(m)] = counts.get(int(m), 0) + 1
    seeds = {m: list(seeds.get(m, ())) for m in counts}
    for start in starts:
        for i, pose in enumerate(start):
            if pose is not None:
                seeds[int(model_of[i])].append(tuple(map(float, pose)))
    cands, tiles, n_tasks = build_candidates(vehicles, counts, xy, w, seeds, runner=runner, allowed=allowed)
    picked = lazy_greedy(cands, w, counts)
    greedy_poses = place(picked, cands, model_of, starts[0] if starts else [None] * len(model_of))
    state = make_state(greedy_poses)
    greedy_value = state.objective()
    poses, started_from, best_value = greedy_poses, "greedy", greedy_value
    start_values = []
    for k, start in enumerate(starts):
        s = make_state(list(start))
        value = s.objective()
        start_values.append(value)
        if value > best_value:
            poses, state, started_from, best_value = list(start), s, f"start {k}", value
    poses = list(poses)
    history = [state.objective()]
    swaps = polished = done = 0
    local = LocalScreen(xy, tree) if tree is not None and score is not None else None
    for done in range(1, int(rounds) + 1):
        before = state.objective()
        moved = swap_pass(cands, state, model_of, w)
        swaps += moved
        u = w * np.exp(state.log_miss)        # kept current; vehicle i's own part divided out
        if windowed:
            polished += windowed_round(vehicles, model_of, state, runner, xy, steps)
        for i in (range(len(model_of)) if not windowed else ()):
            pose = state.current(i)
            if pose is None:
                continue
            idx, p = state.seen[i]
            if idx.size:
                u[idx] = w[idx] * np.exp(state.log_miss[idx] - np.log1p(-p))
            own = float(u[idx] @ p) if idx.size else 0.0
            tries = [pose]
            if local is not None:
                more = local.peaks(vehicles[model_of[i]], pose, u)
                if allowed is not None and more:
                    more = [q for q, ok in zip(more, allowed(more)) if ok]
                if more:
                    # polish the best peak only when it scores near what the vehicle adds now
                    scores = score(i, more, u)
                    k = int(np.argmax(scores))
                    if scores[k] >= PEAK_WITHIN * own:
                        tries.append(more[k])
            best_pose, best_gain = None, own * (1.0 + 1e-12) + 1e-12
            for q in tries:
                new, gain = polish(i, q, u)
                if gain > best_gain:
                    best_pose, best_gain = new, gain
            if best_pose is not None:
                state.set(i, best_pose)
                polished += 1
            touched = np.union1d(idx, state.seen[i][0])
            u[touched] = w[touched] * np.exp(state.log_miss[touched])
        after = state.objective()
        history.append(after)
        if refresh and finish is None and done < rounds and after - before > RTOL * max(after, 1e-12):
            # new candidates where the fleet leaves most undetected, then swaps onto them
            residual = w * np.exp(state.log_miss)
            here = {m: [] for m in counts}
            for i, m in enumerate(model_of):
                if state.current(i) is not None:
                    here[int(m)].append(state.current(i))
            more, t2, k2 = build_candidates(vehicles, counts, xy, residual, here, runner=runner,
                                            allowed=allowed, residual=True)
            cands, tiles, n_tasks = cands.merged(more), tiles + t2, n_tasks + k2
            continue
        if after - before <= RTOL * max(after, 1e-12):
            break
    final = [state.current(i) for i in range(len(model_of))]
    if finish is not None:
        before = state.objective()
        final, finished = finish(final)
        if finished.objective() > before:
            state = finished
        else:
            final = [state.current(i) for i in range(len(model_of))]
        history.append(state.objective())
    # the final poses join the candidates (their gain is 0), then the bound
    bound = upper_bound(cands, state, counts, w)
    value = state.objective()
    bound = max(bound, value)
    gap = (bound - value) / bound if bound > 0.0 else 0.0
    report = SearchReport(objective=value, upper_bound=bound, gap=gap, greedy_objective=greedy_value,
                          start_objectives=start_values, started_from=started_from,
                          candidates=len(cands) + len(final), rounds=done, swaps=swaps,
                          polished=polished, tiles=tiles, tasks=n_tasks, executor=runner.kind,
                          history=history)
    return final, state, report
