"""Rigid earth-mover matching of one sensor's QoS samples onto one cluster (problem (2)).

Problem (2) of the paper: move the ``n`` body-frame QoS samples ``s`` of a sensor by a
rotation ``R`` and a translation ``d`` onto the ``m`` targets ``t`` of a cluster so that
the one-to-one assignment of moved samples to targets has the least sum of squared
distances (m^2). Pose convention (``missionplan.types``)::

    p_enu = R(heading_enu_rad) @ p_body + translation_enu_m,   det R = +1

``R`` is always a proper rotation: the paper's constraint ``R^T R = I`` also admits mirror
images, which no rigid sensor can take, so every method here searches rotations only.

Facts the solvers use:

* For a fixed ``R`` and any coupling the best translation is ``mean(t) - R mean(s)``, so
  with both clouds centred the only search variable is the heading angle.
* For a fixed coupling the best angle is closed-form in 2-D (Kabsch without SVD):
  ``atan2(sum a x b, sum a . b)`` over the coupled centred pairs, never a reflection.
* ``g(theta)``, the optimal-assignment cost at a given angle, is the lower envelope of
  sinusoids ``S_a + S_b - 2 r_pi cos(theta - phi_pi)``; alternating "optimal assignment at
  ``theta``" and "best angle for that assignment" decreases it monotonically to a local
  minimum, so the global answer needs good starts, not more iterations.
* ``2 * mean_k W2^2`` of the 1-D projections onto evenly spaced directions is a lower bound
  of ``W2^2`` (sliced bound). With sorted projections precomputed for both clouds it is
  evaluated for every angle of a grid at once with one FFT: the cheap screening proxy.

Weighted targets and unequal sizes: the objective is ``m * W2^2`` between the uniform
sample measure and the normalised target measure (POT's network simplex), which equals
the unweighted sum when ``n == m`` and the weights are equal.

Methods (``METHODS``):

``global``
    Screen a 3-degree grid of angles (its local minima and flat stretches) plus the two
    principal-axis alignments (both senses) with the sliced proxy; refine the best six
    distinct starts on equal-mass coresets of both clouds (48 cells; exact assignment +
    Kabsch to convergence); rank the coreset optima within 2% of the best (at most two, 15
    degrees apart) by one exact full-size solve each, and refine the winner at full size
    (a step that turns the same way as the one before is tried twice as long first, kept if
    it does better). Full-size solves are warm-started: the dual potentials of coresets (48
    cells; 96 from 280 points), c-transformed to every point, reduce the cost matrix (exact,
    and several times faster for scipy's assignment). Clouds below 120 points skip the
    coreset: of six starts, those within 2% of the best one Kabsch step out are refined at
    full size, and the best gets a final probe +-1 degree, since their landscape is rugged
    at the scale of single swaps. Reported cost: the exact objective at the returned pose.
``fast``
    The same scheme on coresets only (160 cells, screened on 48): the scalable path for
    clusters of thousands of targets. The cost is Richardson-extrapolated from the two
    coreset levels at the returned pose (an estimate, not an exact solve); the bench
    measures it and the pose against ``global`` at full size.
``auto``
    ``global`` while ``max(n, m) <= auto_fast_above``, else ``fast``.
``paper``
    The paper's matcher as a baseline: start at ``R = I, d = 0``, nearest-neighbour
    correspondences (k-d tree), SVD Procrustes, at most ``paper_max_iterations`` steps,
    stop when the correspondences stop changing. Its Procrustes step keeps det +1 (the
    Kabsch/Umeyama sign correction): the paper's ``R^T R = I`` also admits mirrors, but a
    mirror cannot be flown and has no heading, so the baseline searches what can be
    deployed. Target weights are not used by its correspondences (the paper has none);
    its cost is the exact (weighted) objective at its final pose, so it compares.
``exhaustive``
    The trusted reference: a start every ``exhaustive_step_deg`` degrees, each refined by
    exact assignment + Kabsch to convergence, the best probed at +-0.5 degree; the best is
    kept. Trajectories that reach an assignment already seen are cut short (the rest of
    their path is determined by it).

Where it lives: this module is the matcher's public API (validation, ``match_pair``,
``exact_cost``, ``match_matrix`` and the pair samples, and what the swarm layer needs:
``check_method``, ``check_clusters``, ``solve_task``, ``sample_core``, ``coreset_estimates``);
``missionplan.planning.transport`` holds the clouds, exact couplings and coresets,
``missionplan.planning.rotation`` the screening, refinement and solvers, and
``missionplan.planning.matcher_settings`` every tuning value (``MatcherSettings``; the names
above are its fields), passed down from here. The work of many pairs runs on
``missionplan.planning.executor``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from ..errors import InfeasibleError, InputError
from ..types import Match, MatchMatrix
from .executor import open_executor, pool_size, resolve_workers, task_count
from .matcher_settings import DEFAULT_SETTINGS, MatcherSettings
from .rotation import refine, solve_exhaustive, solve_fast, solve_global, solve_paper, start_angles
from .transport import Cloud, cloud, coreset, couple, guide_for, rotation_matrix, wrap

__all__ = ["METHODS", "MatcherSettings", "DEFAULT_SETTINGS", "exact_cost", "match_pair",
           "match_matrix", "pair_samples", "samples_per_target", "stratify", "check_method",
           "check_clusters", "solve_task", "sample_core", "coreset_estimates"]

METHODS = ("auto", "global", "fast", "paper", "exhaustive")


def _cfg(settings: MatcherSettings | None) -> MatcherSettings:
    if settings is None:
        return DEFAULT_SETTINGS
    if not isinstance(settings, MatcherSettings):
        raise InputError(f"settings: expected a MatcherSettings, got {type(settings).__name__}")
    return settings


# --------------------------------------------------------------------------- validation


def _points(x, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not an array of numbers ({exc})") from exc
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"{name}: expected an (n, 2) array of x, y metres, got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise InputError(f"{name}: no points")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(f"{name}: row {row} is not finite ({arr[row, 0]}, {arr[row, 1]})")
    return arr


def _weights(w, m: int, name: str) -> np.ndarray | None:
    if w is None:
        return None
    try:
        arr = np.asarray(w, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not an array of numbers ({exc})") from exc
    if arr.shape != (m,):
        raise InputError(f"{name}: expected shape ({m},) to match the targets, got {arr.shape}")
    bad = ~np.isfinite(arr) | (arr < 0.0)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(f"{name}: row {row} must be a finite weight >= 0, got {arr[row]}")
    if not arr.sum() > 0.0:
        raise InputError(f"{name}: the weights sum to zero")
    return arr



def check_method(method: str) -> None:
    """An ``InputError`` naming the choices unless ``method`` is one of ``METHODS``."""
    if method not in METHODS:
        raise InputError(f"matcher '{method}' is unknown; choose one of {', '.join(METHODS)}")


def _method(method: str, n: int, m: int, cfg: MatcherSettings) -> str:
    check_method(method)
    if method == "auto":
        return "fast" if max(n, m) > cfg.auto_fast_above else "global"
    return method


def check_clusters(clusters_xy: Sequence, clusters_w=None) -> tuple[list[np.ndarray], list]:
    """The clusters as ``(m_j, 2)`` float arrays and their weights (None where not given),
    checked: an ``InputError`` naming the cluster and row, ``InfeasibleError`` for none."""
    clusters = [_points(c, f"cluster {j}") for j, c in enumerate(clusters_xy)]
    if not clusters:
        raise InfeasibleError("no clusters to match")
    if clusters_w is None:
        return clusters, [None] * len(clusters)
    clusters_w = list(clusters_w)
    if len(clusters_w) != len(clusters):
        raise InputError(f"clusters_w: {len(clusters_w)} weight arrays for {len(clusters)} clusters")
    return clusters, [_weights(w, c.shape[0], f"cluster {j} weights")
                      for j, (c, w) in enumerate(zip(clusters, clusters_w))]


# --------------------------------------------------------------------------- one pair


def exact_cost(samples_body_m, targets_enu_m, weights, heading_enu_rad: float,
               translation_enu_m, *, settings: MatcherSettings | None = None) -> float:
    """The objective of problem (2) at a given pose, with the optimal assignment (m^2).

    ``m * W2^2`` between the moved samples (uniform) and the targets (``weights``
    normalised, or uniform when None); with ``n == m`` and equal weights this is the sum of
    squared distances over the optimal one-to-one assignment.
    """
    cfg = _cfg(settings)
    s = _points(samples_body_m, "samples_body_m")
    t = _points(targets_enu_m, "targets_enu_m")
    w = _weights(weights, t.shape[0], "weights")
    theta = float(heading_enu_rad)
    d = np.asarray(translation_enu_m, dtype=np.float64).reshape(-1)
    if not math.isfinite(theta):
        raise InputError(f"heading_enu_rad: must be finite, got {heading_enu_rad}")
    if d.shape != (2,) or not np.isfinite(d).all():
        raise InputError(f"translation_enu_m: expected two finite metres, got {translation_enu_m}")
    # With the marginals fixed, the offset of the means adds |offset|^2 to every coupling
    # alike, so the centred problem has the same optimal assignment.
    a, b = cloud(s, None), cloud(t, w)
    offset = rotation_matrix(theta) @ a.mean + d - b.mean
    small = min(a.n, b.n) < cfg.coreset_min_points * cfg.global_coreset_cells
    guide = None if small else guide_for(a, b, cfg.global_coreset_cells, cfg)
    value = couple(a, b, theta, guide, cfg).value + float(offset @ offset)
    return float(t.shape[0] * value)


def match_pair(samples_body_m, targets_enu_m, weights=None, *, method: str = "auto",
               seed: int = 0, settings: MatcherSettings | None = None) -> Match:
    """Best rigid placement (proper rotation + translation) of samples on targets.

    ``samples_body_m`` (n, 2) are QoS samples in the sensor body frame, ``targets_enu_m``
    (m, 2) the cluster in ENU metres, ``weights`` (m,) optional target weights. The pose
    maps body to ENU as ``R(heading) p + translation``. ``seed`` seeds any random choice a
    method makes (all current methods are deterministic given the points).
    ``iterations`` counts the exact assignment / transport solves (all starts, coreset and
    full size; for ``paper`` its ICP steps), ``starts`` the start angles screened and
    ``converged`` whether the returned start stopped on the tolerance, not the iteration cap.
    ``settings``: the matcher's tuning (None: ``DEFAULT_SETTINGS``).
    """
    del seed  # every method is deterministic; kept so callers need not change
    cfg = _cfg(settings)
    s = _points(samples_body_m, "samples_body_m")
    t = _points(targets_enu_m, "targets_enu_m")
    w = _weights(weights, t.shape[0], "weights")
    return _match(s, cloud(t, w), t, w, _method(method, s.shape[0], t.shape[0], cfg), cfg)


def _match(s: np.ndarray, b: Cloud, t: np.ndarray, w: np.ndarray | None, method: str,
           cfg: MatcherSettings) -> Match:
    n, m = s.shape[0], t.shape[0]
    if method == "paper":
        theta, d, iterations, converged = solve_paper(s, t, cfg)
        cost = exact_cost(s, t, w, theta, d, settings=cfg)
        return Match(cost, wrap(theta), d, "paper", n, m, iterations, converged, 1)
    a = cloud(s, None)
    solver = {"global": solve_global, "fast": solve_fast, "exhaustive": solve_exhaustive}
    sol = solver[method](a, b, cfg)
    theta = wrap(sol.theta)
    translation = b.mean - rotation_matrix(theta) @ a.mean
    return Match(float(m * sol.value), theta, translation, method, n, m, sol.solves,
                 sol.converged, sol.starts)


# --------------------------------------------------------------------------- pair samples


def stratify(points: np.ndarray, n: int) -> np.ndarray:
    """``n`` equal-mass cell centroids of ``L * n`` equally weighted points (``L`` whole).

    The points are cut, in their principal axes, into strips along the major axis and each
    strip into cells along the minor axis, every cell holding exactly ``L`` points (strips
    hold ``L`` times their number of cells; the strip count follows the aspect ratio). The
    centroids are a quantisation of the sampled density: ``n`` points of mass ``1/n`` whose
    optimal-transport cost to the targets changes with the pose much as the density's does,
    where ``n`` independent draws add a draw-to-draw noise that moves the best pose.
    """
    pts = np.asarray(points, dtype=np.float64)
    total = pts.shape[0]
    if n < 1 or total % n:
        raise InputError(f"stratify: {total} points do not split into {n} equal cells")
    per = total // n
    if per == 1:
        return pts.copy()
    c = pts - pts.mean(axis=0)
    evals, evecs = np.linalg.eigh(c.T @ c)
    major, minor = c @ evecs[:, 1], c @ evecs[:, 0]
    aspect = math.sqrt(max(evals[1], 1e-300) / max(evals[0], 1e-300))
    strips = max(1, min(n, int(round(math.sqrt(n * aspect)))))
    counts = np.full(strips, n // strips)
    counts[: n % strips] += 1
    order = np.argsort(major)
    # one sort for all strips along the minor axis: key = strip index + minor scaled to [0, 1/2]
    strip_of = np.repeat(np.arange(strips, dtype=np.float64), counts * per)
    lo, span = float(minor.min()), float(np.ptp(minor))
    key = strip_of + (minor[order] - lo) / (2.0 * span + 1e-300)
    ranked = order[np.argsort(key)]
    return pts[ranked].reshape(n, per, 2).mean(axis=1)



def samples_per_target(n: int, *, settings: MatcherSettings | None = None) -> int:
    """How many QoS draws each of the ``n`` pair samples is the centroid of."""
    cfg = _cfg(settings)
    return max(1, min(cfg.sample_strata, cfg.sample_strata_max_points // max(n, 1)))


def pair_samples(sampler: Callable, n: int, seed: int, i: int, j: int, *,
                 settings: MatcherSettings | None = None) -> np.ndarray:
    """The ``n`` body-frame samples of vehicle ``i`` for cluster ``j``.

    ``L = samples_per_target(n)`` times ``n`` draws from ``sampler`` with
    ``numpy.random.default_rng([seed, i, j])``, stratified into ``n`` equal-mass centroids
    (``stratify``); ``L = 1`` is the paper's single draw of ``n``.
    """
    per = samples_per_target(n, settings=settings)
    rng = np.random.default_rng([seed, i, j])
    out = sampler(per * n, rng)
    s = _points(out, f"vehicle {i} samples for cluster {j}")
    if s.shape[0] != per * n:
        raise InputError(f"vehicle {i}: sampler returned {s.shape[0]} samples, {per * n} were asked")
    return stratify(s, n)


# --------------------------------------------------------------------------- many pairs


def solve_task(samplers: Sequence[Callable], items, method: str, seed: int,
               settings: MatcherSettings | None = None) -> tuple[list[tuple[int, int, Match]], float]:
    """The matcher on a task's pairs (an executor task; the shared value is ``samplers``).

    ``items`` are ``(j, targets (m, 2), weights or None, [(p, rep), ...])``: sampler ``p`` on
    cluster ``j`` with the sample stream of vehicle ``rep`` (``pair_samples(samplers[p], m,
    seed, rep, j)``). Returns ``[(p, j, Match)]`` and the seconds spent.
    """
    cfg = _cfg(settings)
    t0 = time.perf_counter()
    out = []
    for j, t, w, wanted in items:
        b = cloud(t, w)
        m = t.shape[0]
        for p, rep in wanted:
            s = pair_samples(samplers[p], m, seed, rep, j, settings=cfg)
            out.append((p, j, _match(s, b, t, w, _method(method, m, m, cfg), cfg)))
    return out, time.perf_counter() - t0


def match_matrix(samplers: Sequence[Callable], clusters_xy: Sequence, clusters_w=None, *,
                 method: str = "auto", seed: int = 0, workers: int | None = None,
                 settings: MatcherSettings | None = None) -> MatchMatrix:
    """Solve problem (2) for every (vehicle, cluster) pair.

    ``samplers[i](n, rng)`` returns ``(n, 2)`` body-frame QoS samples of vehicle ``i``;
    ``clusters_xy[j]`` is the ``(m_j, 2)`` ENU targets of cluster ``j`` and ``clusters_w[j]``
    its weights or None. Each pair gets ``n = m_j`` samples (the paper's ``n_i = m_j``) from
    ``pair_samples``: ``L * m_j`` draws with ``rng = numpy.random.default_rng([seed, i, j])``
    stratified into ``m_j`` centroids, so results depend only on the seed,
    never on the worker count or the order pairs are solved in. With ``workers`` > 1
    (None: ``os.cpu_count()``) the pairs run in a process pool when the problem is big
    enough to pay for it (``executor.pool_size``).
    """
    check_method(method)
    cfg = _cfg(settings)
    samplers = list(samplers)
    if not samplers:
        raise InfeasibleError("no vehicles to match")
    for i, f in enumerate(samplers):
        if not callable(f):
            raise InputError(f"vehicle {i}: sampler is not callable ({type(f).__name__})")
    clusters, weights = check_clusters(clusters_xy, clusters_w)
    n_veh, n_clu = len(samplers), len(clusters)
    workers = resolve_workers(workers)
    pool_workers = pool_size(workers, n_veh * sum(c.shape[0] for c in clusters), n_veh * n_clu)
    # Tasks: one cluster and a run of vehicles, cluster-major (a task prepares its cluster once).
    chunk = max(1, math.ceil(n_veh * n_clu / task_count(pool_workers) / n_clu)) \
        if pool_workers > 1 else n_veh
    chunk = min(chunk, n_veh)
    task_cfg = None if cfg == DEFAULT_SETTINGS else cfg
    tasks = [([(j, clusters[j], weights[j], [(i, i) for i in range(i0, min(n_veh, i0 + chunk))])],
              method, int(seed), task_cfg)
             for j in range(n_clu) for i0 in range(0, n_veh, chunk)]
    grid: list[list[Match | None]] = [[None] * n_clu for _ in range(n_veh)]
    with open_executor({"samplers": samplers}, workers=pool_workers) as ex:
        for out, _ in ex.map(solve_task, "samplers", tasks):
            for i, j, match in out:
                grid[i][j] = match
    costs = np.array([[grid[i][j].cost for j in range(n_clu)] for i in range(n_veh)])
    return MatchMatrix(costs, tuple(tuple(row) for row in grid))


# --------------------------------------------------------------------------- screening estimates


def sample_core(samples_body_m, cells: int) -> Cloud:
    """The ``cells``-cell equal-mass coreset of a sensor's body-frame samples (for
    ``coreset_estimates``; picklable, to be shared with the workers)."""
    return coreset(cloud(np.asarray(samples_body_m, dtype=np.float64), None), cells)


def coreset_estimates(cores: Sequence[Cloud], targets_enu_m: np.ndarray, weights, *, cells: int,
                      starts: int, rtol: float, settings: MatcherSettings | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each sensor's match on one cluster estimated on coresets: ``(cost (P,), heading (P,),
    translation (P, 2))`` for the ``P`` ``cores`` (``sample_core``), the cluster quantised
    into ``cells`` cells, the best of ``starts`` screened starts refined to ``rtol``."""
    cfg = _cfg(settings)
    b = cloud(targets_enu_m, weights)
    cb = coreset(b, cells)
    m = targets_enu_m.shape[0]
    cost = np.empty(len(cores))
    heading = np.empty(len(cores))
    shift = np.empty((len(cores), 2))
    for p, ca in enumerate(cores):
        angles, _ = start_angles(ca, cb, starts, cfg)
        best = min((refine(ca, cb, th, cfg, rtol=rtol) for th in angles),
                   key=lambda r: r.plan.value)
        cost[p] = m * best.plan.value
        heading[p] = wrap(best.theta)
        shift[p] = b.mean - rotation_matrix(best.theta) @ ca.mean
    return cost, heading, shift
