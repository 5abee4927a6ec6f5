"""Rigid earth-mover matching of one sensor's QoS samples onto one cluster (problem (2)).

Why it is over 600 lines, kept whole: the solvers (global multi-start, coreset fast path,
exhaustive reference, the paper's ICP) share the cloud, coreset, screening and refinement
helpers; apart they would import each other's internals.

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
    ``global`` while ``max(n, m) <= AUTO_FAST_ABOVE``, else ``fast``.
``paper``
    The paper's matcher as a baseline: start at ``R = I, d = 0``, nearest-neighbour
    correspondences (k-d tree), SVD Procrustes, at most ``PAPER_MAX_ITERATIONS`` steps,
    stop when the correspondences stop changing. Its Procrustes step keeps det +1 (the
    Kabsch/Umeyama sign correction): the paper's ``R^T R = I`` also admits mirrors, but a
    mirror cannot be flown and has no heading, so the baseline searches what can be
    deployed. Target weights are not used by its correspondences (the paper has none);
    its cost is the exact (weighted) objective at its final pose, so it compares.
``exhaustive``
    The trusted reference: a start every ``EXHAUSTIVE_STEP_DEG`` degrees, each refined by
    exact assignment + Kabsch to convergence, the best probed at +-0.5 degree; the best is
    kept. Trajectories that reach an assignment already seen are cut short (the rest of
    their path is determined by it).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from missionplan.errors import InfeasibleError, InputError, MissionPlanError
from missionplan.types import Match, MatchMatrix

METHODS = ("auto", "global", "fast", "paper", "exhaustive")

# --------------------------------------------------------------------------- tuning
#: ``auto`` switches from ``global`` to ``fast`` above this many points (max of n, m).
AUTO_FAST_ABOVE = 400
#: Screening grid: directions (and rotation shifts) over the full circle, and quantile blocks.
SCREEN_DIRECTIONS = 120
SCREEN_BLOCKS = 24
SCREEN_PLATEAU = 0.03
SCREEN_GAP_RAD = math.radians(12.0)
#: Starts refined on the coreset, and the finishing passes at full size.
GLOBAL_CORESET_CELLS = 48
CORESET_MIN_POINTS = 2.5          # per cell: below this the clouds are refined at full size
GLOBAL_STARTS = 6                 # 4 missed the best basin of stratified samples (bench_quality)
SMALL_STARTS = 6                  # starts refined at full size when there is no coreset ...
SMALL_REFINE_WITHIN = 0.02        # ... when one Kabsch step from each is this close to the best
GLOBAL_FINISH = 2                 # distinct coreset optima ranked by an exact solve ...
GLOBAL_RANK_WITHIN = 0.02         # ... when their coreset costs are this close to the best
GLOBAL_FINISH_WITHIN = 0.02       # fast: finish a second start if its coreset cost is this close
DISTINCT_RAD = math.radians(15.0)
GUIDE_BUCKET_RAD = math.radians(3.0)
WARM_FINE_CELLS = 96              # coreset whose duals warm-start the full-size solves ...
WARM_FINE_MIN_POINTS = 280        # ... from this many points (below: the 48-cell coreset)
FAST_SCREEN_CELLS = 48
FAST_FINE_CELLS = 160
FAST_STARTS = 3
FAST_CORESET_RTOL = 1e-3
#: Convergence: stop when the best angle for the current assignment would lower the cost by
#: less than this fraction.
REFINE_RTOL = 1e-5
GLOBAL_RTOL = 5e-4
GLOBAL_FINISH_RTOL = 7e-4         # global: the full-size refinement of the winning basin
REFINE_OVERSHOOT = 2.0            # ... tries steps this much longer while they turn one way
CORESET_RTOL = 1e-4
REFINE_MAX_ITERATIONS = 60
POLISH_ROUNDS = 2
POLISH_MAX_POINTS = 120           # smaller problems are rugged enough to pay for the probes
POLISH_STEP_RAD = math.radians(1.0)
EXHAUSTIVE_STEP_DEG = 2.0
EXHAUSTIVE_RTOL = 1e-5
PAPER_MAX_ITERATIONS = 50
#: Exact solver: scipy's assignment below this size (one-to-one, equal weights), else POT.
LSA_MAX_POINTS = 400
EMD_MAX_ITERATIONS = 50_000_000
#: Pair samples: each of the n = m_j samples is the centroid of this many QoS draws ...
SAMPLE_STRATA = 16
#: ... fewer when n is large (the draw stays below this many points; at least one per sample).
SAMPLE_STRATA_MAX_POINTS = 16_000


# --------------------------------------------------------------------------- geometry


def _rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _wrap(theta: float) -> float:
    """Angle in [-pi, pi)."""
    return float((theta + math.pi) % (2.0 * math.pi) - math.pi)


@dataclass(frozen=True)
class _Cloud:
    """A point cloud centred on its (weighted) mean; ``mass`` sums to 1."""

    pts: np.ndarray          # (n, 2) centred
    mass: np.ndarray         # (n,)
    uniform: bool
    mean: np.ndarray         # (2,) mean of the original points
    second: float            # sum mass |p|^2 (about the mean)
    distortion: float = 0.0  # for a coreset: W2^2 bound of the quantisation (per unit mass)
    cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def n(self) -> int:
        return int(self.pts.shape[0])


def _cloud(points: np.ndarray, weights: np.ndarray | None) -> _Cloud:
    n = points.shape[0]
    if weights is None:
        mass = np.full(n, 1.0 / n)
        uniform = True
    else:
        mass = weights / weights.sum()
        uniform = bool(np.all(weights == weights[0]))
        if uniform:
            mass = np.full(n, 1.0 / n)
    mean = mass @ points
    pts = points - mean
    return _Cloud(pts, mass, uniform, mean, float(mass @ np.einsum("ij,ij->i", pts, pts)))


@dataclass(frozen=True)
class _Plan:
    """A coupling at one angle: nonzero entries (rows, cols, mass) and its cost per unit mass."""

    rows: np.ndarray
    cols: np.ndarray
    mass: np.ndarray
    value: float
    all_rows: bool = False   # one-to-one: rows is 0 .. n-1 and every mass is 1/n

    def key(self) -> bytes:
        if self.all_rows:
            return self.cols.tobytes()
        return self.rows.tobytes() + self.cols.tobytes() + np.round(self.mass, 12).tobytes()


def _emd(a_mass: np.ndarray, b_mass: np.ndarray, cost: np.ndarray, potentials=None):
    """POT's exact network simplex; returns (plan, u, v). A non-optimal exit raises."""
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    if potentials is None and np.all(a_mass > 0.0) and np.all(b_mass > 0.0):
        try:
            from ot.lp.emd_wrap import emd_c  # the solver itself, without POT's dispatch
            b_scaled = np.ascontiguousarray(b_mass * (a_mass.sum() / b_mass.sum()))
            plan, _, u, v, code = emd_c(np.ascontiguousarray(a_mass), b_scaled, cost,
                                        EMD_MAX_ITERATIONS, 1, None, None)
        except (ImportError, TypeError):  # another POT version: use its public entry point
            code = None
        if code is not None:
            if int(code) != 1:
                raise MissionPlanError(
                    f"optimal transport stopped before optimality (code {code}) for "
                    f"{a_mass.size} samples x {b_mass.size} targets")
            return plan, u, v
    import ot

    plan, log = ot.emd(a_mass, b_mass, cost, numItermax=EMD_MAX_ITERATIONS, log=True,
                       potentials_init=potentials)
    if int(log.get("result_code", 1)) != 1:
        raise MissionPlanError(
            f"optimal transport stopped before optimality ({log.get('warning')}) "
            f"for {a_mass.size} samples x {b_mass.size} targets")
    return plan, log["u"], log["v"]


class _Guide:
    """Coresets of both clouds whose dual potentials warm-start the exact solver.

    The coreset duals are solved once per ``GUIDE_BUCKET_RAD`` of heading and reused for
    nearby angles: any potentials are valid for the reduction (it is exact whatever they
    are), nearby ones are merely almost as good at shortening the solver's paths.
    """

    def __init__(self, ga: _Cloud, gb: _Cloud):
        self.ga, self.gb = ga, gb
        self._duals: dict[int, np.ndarray] = {}

    def cell_duals(self, theta: float) -> np.ndarray:
        bucket = int(round(theta / GUIDE_BUCKET_RAD))
        v = self._duals.get(bucket)
        if v is None:
            centre = bucket * GUIDE_BUCKET_RAD
            cost = cdist(self.ga.pts @ _rotation(centre).T, self.gb.pts, "sqeuclidean")
            _, _, v = _emd(self.ga.mass, self.gb.mass, cost)
            self._duals[bucket] = v
        return v


def _guide(a: _Cloud, b: _Cloud, cells: int) -> _Guide | None:
    ga, gb = _coreset(a, cells), _coreset(b, cells)
    return None if ga is a or gb is b else _Guide(ga, gb)


def _couple(a: _Cloud, b: _Cloud, theta: float, guide: _Guide | None = None) -> _Plan:
    """The optimal coupling of ``R(theta) a`` and ``b`` (exact).

    ``guide`` holds coresets of ``a`` and ``b``: their optimal dual potentials near
    ``theta``, extended to every point by c-transforms, reduce the cost matrix before the
    exact solver runs. Reduction by feasible potentials leaves the optimal assignment
    unchanged (it shifts every assignment's cost by the same constant) but makes the
    shortest augmenting paths short: several times faster on these geometric problems.
    """
    c, s = math.cos(theta), math.sin(theta)
    moved = a.pts @ np.array([[c, s], [-s, c]])          # a.pts @ R(theta).T
    cost = cdist(moved, b.pts, "sqeuclidean")
    one_to_one = a.uniform and b.uniform and a.n == b.n and a.n <= LSA_MAX_POINTS
    reduced = cost
    potentials = None
    if guide is not None:
        v_cell = guide.cell_duals(theta)
        u = np.min(cdist(moved, guide.gb.pts, "sqeuclidean") - v_cell[None, :], axis=1)
        reduced = cost - u[:, None]
        v = np.min(reduced, axis=0)
        potentials = (u, v)
    if one_to_one:
        if potentials is not None:
            reduced -= potentials[1]
        rows, cols = linear_sum_assignment(reduced)
        mass = _uniform_mass(a)
    else:
        plan, _, _ = _emd(a.mass, b.mass, cost, potentials)
        rows, cols = np.nonzero(plan > 0.0)
        mass = plan[rows, cols]
    return _Plan(rows, cols, mass, float(mass @ cost[rows, cols]), one_to_one)


def _uniform_mass(c: _Cloud) -> np.ndarray:
    """``1/n`` per point, shared by every one-to-one plan of ``c`` (never written to)."""
    mass = c.cache.get("uniform_mass")
    if mass is None:
        mass = np.full(c.n, 1.0 / c.n)
        mass.flags.writeable = False
        c.cache["uniform_mass"] = mass
    return mass


def _kabsch(a: _Cloud, b: _Cloud, plan: _Plan) -> tuple[float, float]:
    """Best proper rotation angle for a fixed coupling, and the cost per unit mass there."""
    p = a.pts if plan.all_rows else a.pts[plan.rows]
    q = b.pts[plan.cols]
    dot = float(plan.mass @ (p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1]))
    cross = float(plan.mass @ (p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]))
    return math.atan2(cross, dot), a.second + b.second - 2.0 * math.hypot(dot, cross)


@dataclass
class _Refined:
    theta: float
    plan: _Plan
    solves: int
    converged: bool


def _refine(a: _Cloud, b: _Cloud, theta: float, *, rtol: float = REFINE_RTOL,
            max_iterations: int = REFINE_MAX_ITERATIONS,
            memo: dict[bytes, _Refined] | None = None,
            guide: _Guide | None = None, first: _Plan | None = None,
            overshoot: float = 0.0) -> _Refined:
    """Alternate exact coupling and best angle from ``theta`` until no longer worth it.

    The returned angle is one where the coupling was solved exactly, so ``plan.value`` is
    the exact objective there. With ``memo``, a trajectory reaching a coupling seen before
    stops: the rest of its path is determined by that coupling. With ``overshoot`` > 1, a
    step that turns the same way as the one before is first tried ``overshoot`` times as
    long (trajectories creep along a valley of ``g``); the longer step is kept when its exact
    cost is below what the current coupling reaches at the plain step, so the cost still
    falls at every accepted step.
    """
    floor = 1e-13 * (a.second + b.second)
    plan = _couple(a, b, theta, guide) if first is None else first
    solves = 1
    path: list[bytes] = []
    result: _Refined | None = None
    previous_step = 0.0
    while True:
        if memo is not None:
            k = plan.key()
            if k in memo:
                hit = memo[k]
                result = _Refined(hit.theta, hit.plan, solves, hit.converged)
                break
            path.append(k)
        phi, value_phi = _kabsch(a, b, plan)
        if plan.value - value_phi <= rtol * plan.value + floor:
            result = _Refined(theta, plan, solves, True)
            break
        if solves >= max_iterations:
            result = _Refined(theta, plan, solves, False)
            break
        step = _wrap(phi - theta)
        if overshoot > 1.0 and step * previous_step > 0.0:
            trial = theta + overshoot * step
            longer = _couple(a, b, trial, guide)
            solves += 1
            if longer.value < value_phi:
                theta, plan, previous_step = trial, longer, step
                continue
        theta = phi
        plan = _couple(a, b, theta, guide)
        solves += 1
        previous_step = step
    if memo is not None:
        for k in path:
            memo[k] = result
    return result


def _equal_mass_split(key: np.ndarray, group: np.ndarray, groups: int, mass: np.ndarray,
                      parts: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split every group into ``parts`` runs of equal mass along ``key``.

    Returns ``(source, part, mass)`` for the pieces: ``source`` indexes the input rows, and
    a row whose mass straddles a boundary appears once per part it falls in, with its mass
    divided. ``group`` labels rows with ``0 .. groups - 1``, every group non-empty.
    """
    if groups == 1:
        order = np.argsort(key, kind="stable")
    else:
        order = np.lexsort((key, group))
    m = mass[order]
    cum = np.cumsum(m)
    if groups == 1:
        offset = 0.0
        size = cum[-1] / parts
    else:
        g = group[order]
        counts = np.bincount(g, minlength=groups)
        starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
        gmass = np.bincount(g, weights=m, minlength=groups)
        offset = (cum[starts] - m[starts])[g]
        size = (gmass / parts)[g]
    before = (cum - m - offset) / size
    after = before + m / size
    # np.minimum / np.maximum rather than np.clip: the same values, less call overhead
    p0 = np.minimum(np.maximum(np.floor(before + 1e-9), 0), parts - 1).astype(np.int64)
    p1 = np.minimum(np.maximum(np.ceil(after - 1e-9) - 1, p0), parts - 1).astype(np.int64)
    rep = p1 - p0 + 1
    src = np.repeat(order, rep)
    first = np.repeat(np.cumsum(rep) - rep, rep)
    part = np.repeat(p0, rep) + (np.arange(src.size) - first)
    lo = np.maximum(np.repeat(before, rep), part)
    hi = np.minimum(np.repeat(after, rep), part + 1)
    piece = (hi - lo) * (size if groups == 1 else np.repeat(size, rep))
    keep = piece > 0.0
    return src[keep], part[keep], piece[keep]


def _coreset(c: _Cloud, cells: int) -> _Cloud:
    """Equal-mass quantisation of ``c`` into exactly ``cells`` cells of mass ``1/cells``.

    In the cloud's principal axes, the cloud is cut into ``k1`` strips of equal mass along
    the major axis and each strip into ``k2`` cells of equal mass along the minor axis
    (``k1 * k2 == cells``, the factor pair closest to the cloud's aspect ratio). A point on
    a cut is shared between both sides with its mass divided, so every cell has the same
    mass and two coresets of the same size are solved by a one-to-one assignment.
    ``distortion`` is the mass-weighted squared distance of the points to their cell
    centroid: the cost of moving the cloud onto its coreset (an upper bound of ``W2^2``).
    """
    if c.n <= cells:
        return c
    hit = c.cache.get(("coreset", cells))
    if hit is not None:
        return hit
    pts = c.pts
    w = c.mass
    cov = (pts * w[:, None]).T @ pts
    evals, evecs = np.linalg.eigh(cov)                  # ascending
    major, minor = pts @ evecs[:, 1], pts @ evecs[:, 0]
    aspect = math.sqrt(max(evals[1], 1e-300) / max(evals[0], 1e-300))
    pairs = [(k, cells // k) for k in range(1, cells + 1) if cells % k == 0]
    k1, k2 = min(pairs, key=lambda kk: abs(math.log(kk[0] / kk[1]) - math.log(aspect)))
    src1, strip, m1 = _equal_mass_split(major, np.zeros(c.n, dtype=np.int64), 1, w, k1)
    src2, cell, m2 = _equal_mass_split(minor[src1], strip, k1, m1, k2)
    idx = src1[src2]
    node = strip[src2] * k2 + cell
    mass = m2
    cell_mass = np.bincount(node, weights=mass, minlength=cells)
    cx = np.bincount(node, weights=mass * pts[idx, 0], minlength=cells) / cell_mass
    cy = np.bincount(node, weights=mass * pts[idx, 1], minlength=cells) / cell_mass
    centroids = np.stack([cx, cy], 1)
    distortion = float(mass @ np.sum((pts[idx] - centroids[node]) ** 2, axis=1))
    centroids -= centroids.mean(axis=0)
    second = float(np.mean(np.einsum("ij,ij->i", centroids, centroids)))
    core = _Cloud(centroids, np.full(cells, 1.0 / cells), True, c.mean, second, distortion)
    c.cache[("coreset", cells)] = core
    return core


# --------------------------------------------------------------------------- screening


@functools.lru_cache(maxsize=8)
def _directions(directions: int) -> np.ndarray:
    """Unit vectors at angles ``2 pi k / directions`` for ``k < directions / 2`` (read-only)."""
    ang = 2.0 * math.pi * np.arange(directions // 2) / directions
    out = np.stack([np.cos(ang), np.sin(ang)], 1)
    out.flags.writeable = False
    return out


def _sliced_quantiles(c: _Cloud, directions: int, blocks: int) -> np.ndarray:
    """Block means of the quantile function of ``c`` projected on each direction.

    Direction ``k`` is the unit vector at angle ``2 pi k / directions``; row ``k`` holds the
    means of the projected quantile function over ``blocks`` equal-mass blocks (so the
    1-D ``W2^2`` between two rows is a lower bound of the true 1-D ``W2^2``, by Jensen).
    """
    hit = c.cache.get(("sliced", directions, blocks))
    if hit is not None:
        return hit
    half = directions // 2
    proj = _directions(directions) @ c.pts.T       # (half, n)
    levels = np.arange(blocks + 1) / blocks
    if c.uniform:
        sproj = np.sort(proj, axis=1)
        n = c.n
        cs = np.zeros((half, n + 1))
        np.cumsum(sproj, axis=1, out=cs[:, 1:])
        cs /= n
        pos = levels * n
        i0 = np.minimum(np.floor(pos).astype(np.int64), n - 1)
        frac = pos - i0
        at = cs[:, i0] + frac * (cs[:, i0 + 1] - cs[:, i0])
    else:
        order = np.argsort(proj, axis=1)
        sproj = np.take_along_axis(proj, order, axis=1)
        m = c.mass[order]
        cm = np.concatenate([np.zeros((half, 1)), np.cumsum(m, axis=1)], axis=1)
        cv = np.concatenate([np.zeros((half, 1)), np.cumsum(m * sproj, axis=1)], axis=1)
        cm /= cm[:, -1:]
        at = np.stack([np.interp(levels, cm[r], cv[r]) for r in range(half)])
    q = np.diff(at, axis=1) * blocks
    out = np.concatenate([q, -q[:, ::-1]], axis=0)
    c.cache[("sliced", directions, blocks)] = out
    return out


def _sliced_bound(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Sliced lower bound of ``W2^2`` at every grid rotation ``2 pi h / D`` (per unit mass).

    ``R(theta) a`` projected on direction ``k`` is ``a`` projected on ``k - h``; the bound is
    ``2 mean_k W2^2_1D`` since ``mean_k (u_k . v)^2 = |v|^2 / 2`` on an even direction grid.
    """
    return _sliced_bound_spectra(_spectrum(qa), _spectrum(qb), qa.shape)


def _spectrum(q: np.ndarray) -> tuple[np.ndarray, float]:
    return np.fft.fft(q, axis=0), float(np.sum(q * q))


def _cloud_spectrum(c: _Cloud, directions: int, blocks: int) -> tuple[np.ndarray, float]:
    """``_spectrum`` of the sliced quantiles of ``c``, cached on the cloud."""
    key = ("spectrum", directions, blocks)
    hit = c.cache.get(key)
    if hit is None:
        hit = c.cache[key] = _spectrum(_sliced_quantiles(c, directions, blocks))
    return hit


def _sliced_bound_spectra(sa, sb, shape: tuple[int, int]) -> np.ndarray:
    directions, blocks = shape
    corr = np.fft.ifft(np.sum(sb[0] * np.conj(sa[0]), axis=1))
    total = sa[1] + sb[1] - 2.0 * corr.real
    return 2.0 * total / (directions * blocks)


def _principal_angle(c: _Cloud) -> float:
    hit = c.cache.get("principal")
    if hit is None:
        hit = c.cache["principal"] = _principal_angle_of(c)
    return hit


def _principal_angle_of(c: _Cloud) -> float:
    p = c.pts
    cxx = float(c.mass @ (p[:, 0] * p[:, 0]))
    cyy = float(c.mass @ (p[:, 1] * p[:, 1]))
    cxy = float(c.mass @ (p[:, 0] * p[:, 1]))
    return 0.5 * math.atan2(2.0 * cxy, cxx - cyy)


def _starts(a: _Cloud, b: _Cloud, count: int, *, directions: int = SCREEN_DIRECTIONS,
            blocks: int = SCREEN_BLOCKS) -> tuple[list[float], int]:
    """Best ``count`` distinct start angles by the sliced proxy, and how many were screened.

    Candidates are the local minima of the proxy over the angle grid, the grid angles
    within ``SCREEN_PLATEAU`` of its minimum, and the two principal-axis alignments (both
    senses); they are ranked by the proxy (interpolated on the grid for the principal-axis
    angles) and kept at least ``SCREEN_GAP_RAD`` apart.
    """
    bound = _sliced_bound_spectra(_cloud_spectrum(a, directions, blocks),
                                  _cloud_spectrum(b, directions, blocks), (directions, blocks))
    step = 2.0 * math.pi / directions
    prev = np.concatenate((bound[-1:], bound[:-1]))          # np.roll(bound, 1)
    nxt = np.concatenate((bound[1:], bound[:1]))             # np.roll(bound, -1)
    # Local minima, and flat stretches (orientation barely matters) get starts too.
    keep = ((bound <= prev) & (bound <= nxt)) | (bound <= bound.min() * (1.0 + SCREEN_PLATEAU))
    grid = np.flatnonzero(keep)
    values = np.empty(grid.size + 2)
    thetas = np.empty(grid.size + 2)
    values[:grid.size] = bound[grid]
    thetas[:grid.size] = grid * step
    pa = _principal_angle(b) - _principal_angle(a)
    for k, theta in enumerate((pa, pa + math.pi), start=grid.size):
        u = (theta % (2.0 * math.pi)) / step
        h0 = int(math.floor(u)) % directions
        f = u - math.floor(u)
        values[k] = (1 - f) * bound[h0] + f * bound[(h0 + 1) % directions]
        thetas[k] = theta
    order = np.argsort(values, kind="stable")
    chosen = [float(t) for t in _distinct(thetas[order], count, SCREEN_GAP_RAD)]
    return chosen, directions + 2


# --------------------------------------------------------------------------- solvers


@dataclass
class _Solution:
    theta: float
    value: float             # objective per unit mass (multiply by m for the cost)
    solves: int
    converged: bool
    starts: int


def _best(refined: Sequence[_Refined]) -> _Refined:
    return min(refined, key=lambda r: r.plan.value)


def _polish(a: _Cloud, b: _Cloud, best: _Refined, *, rtol: float, step: float,
            guide: _Guide | None) -> tuple[_Refined, int]:
    """Escape the shallow fixed points of the alternating refinement.

    ``g(theta)`` is rugged at the scale of single assignment swaps: alternation can stop on
    an assignment that is self-consistent while ``g`` keeps falling a degree away. Probe
    ``theta +- step`` (one exact solve each) and refine again from a probe that is lower.
    """
    solves = 0
    for _ in range(POLISH_ROUNDS):
        for sign in (1.0, -1.0):
            theta = best.theta + sign * step
            probe = _couple(a, b, theta, guide)
            solves += 1
            if probe.value < best.plan.value * (1.0 - 1e-12):
                again = _refine(a, b, theta, rtol=rtol, guide=guide)
                solves += again.solves
                if again.plan.value < best.plan.value:
                    best = again
                break
        else:
            break
    return best, solves


def _distinct(thetas: Sequence[float], count: int, gap: float) -> list[float]:
    """The first ``count`` of ``thetas`` (in order) each more than ``gap`` from those before."""
    t = np.asarray(thetas, dtype=np.float64)
    alive = np.ones(t.size, dtype=bool)
    out: list[float] = []
    while len(out) < count:
        left = np.flatnonzero(alive)
        if left.size == 0:
            break
        u = t[left[0]]
        out.append(thetas[left[0]])
        alive &= np.abs((t - u + math.pi) % (2.0 * math.pi) - math.pi) > gap
    return out


def _solve_global(a: _Cloud, b: _Cloud) -> _Solution:
    """Screen, refine on the coreset, rank the basins exactly, refine and polish the best."""
    small = min(a.n, b.n) < CORESET_MIN_POINTS * GLOBAL_CORESET_CELLS
    starts, screened = _starts(a, b, SMALL_STARTS if small else GLOBAL_STARTS)
    guide = None if small else _guide(a, b, GLOBAL_CORESET_CELLS)
    solves = 0
    if guide is not None:
        coarse = sorted((_refine(guide.ga, guide.gb, t, rtol=CORESET_RTOL) for t in starts),
                        key=lambda r: r.plan.value)
        solves += sum(r.solves for r in coarse)
        limit = coarse[0].plan.value * (1.0 + GLOBAL_RANK_WITHIN)
        finish = _distinct([r.theta for r in coarse if r.plan.value <= limit], GLOBAL_FINISH,
                           DISTINCT_RAD)
        if min(a.n, b.n) >= WARM_FINE_MIN_POINTS:
            guide = _guide(a, b, WARM_FINE_CELLS) or guide
    else:
        finish = starts      # small problems: every start is refined at full size
    # Rank the candidate basins by the exact cost one Kabsch step from each.
    ranked = []
    for theta in finish:
        plan = _couple(a, b, theta, guide)
        solves += 1
        ranked.append((_kabsch(a, b, plan)[1], theta, plan))
    if small:
        # A start far above the best one Kabsch step out does not catch up in refinement.
        limit = min(r[0] for r in ranked) * (1.0 + SMALL_REFINE_WITHIN)
        full = [_refine(a, b, theta, rtol=GLOBAL_RTOL, first=plan)
                for value, theta, plan in ranked if value <= limit]
        solves += sum(r.solves - 1 for r in full)
        best = _best(full)
    else:
        _, theta, plan = min(ranked, key=lambda r: r[0])
        best = _refine(a, b, theta, rtol=GLOBAL_FINISH_RTOL, guide=guide, first=plan,
                       overshoot=REFINE_OVERSHOOT)
        solves += best.solves - 1
    if max(a.n, b.n) <= POLISH_MAX_POINTS:
        best, more = _polish(a, b, best, rtol=GLOBAL_RTOL, step=POLISH_STEP_RAD, guide=guide)
        solves += more
    return _Solution(best.theta, best.plan.value, solves, best.converged, screened)


def _solve_fast(a: _Cloud, b: _Cloud) -> _Solution:
    """Coreset-only search; the cost is extrapolated from two coreset resolutions.

    The objective ``V_k`` of two ``k``-cell coresets differs from the full objective by a
    quantisation error that shrinks about as ``1/k``; with ``V_k1`` and ``V_k2`` at the same
    pose, ``V_k2 + (V_k2 - V_k1) k1 / (k2 - k1)`` cancels that term (Richardson
    extrapolation; measured against exact costs in ``bench/bench_matching.py``). When
    either cloud is no larger than the fine coreset the fine stage is exact instead.
    """
    fa, fb = _coreset(a, FAST_FINE_CELLS), _coreset(b, FAST_FINE_CELLS)
    sa, sb = _coreset(fa, FAST_SCREEN_CELLS), _coreset(fb, FAST_SCREEN_CELLS)
    starts, screened = _starts(fa, fb, FAST_STARTS)
    coarse = sorted((_refine(sa, sb, t, rtol=FAST_CORESET_RTOL) for t in starts),
                    key=lambda r: r.plan.value)
    solves = sum(r.solves for r in coarse)
    limit = coarse[0].plan.value * (1.0 + GLOBAL_FINISH_WITHIN)
    finish = _distinct([r.theta for r in coarse if r.plan.value <= limit], GLOBAL_FINISH,
                       DISTINCT_RAD)
    guide = _Guide(sa, sb) if sa is not fa and sb is not fb else None
    fines = [_refine(fa, fb, t, rtol=GLOBAL_RTOL, guide=guide) for t in finish]
    solves += sum(r.solves for r in fines)
    fine = _best(fines)
    value = fine.plan.value
    if fa is not a and fb is not b and guide is not None:
        coarse_value = _couple(sa, sb, fine.theta).value
        solves += 1
        k1, k2 = FAST_SCREEN_CELLS, FAST_FINE_CELLS
        value = max(value + (value - coarse_value) * k1 / (k2 - k1), 0.5 * value)
    return _Solution(fine.theta, value, solves, fine.converged, screened)


def _solve_exhaustive(a: _Cloud, b: _Cloud) -> _Solution:
    count = int(round(360.0 / EXHAUSTIVE_STEP_DEG))
    memo: dict[bytes, _Refined] = {}
    guide = _guide(a, b, GLOBAL_CORESET_CELLS)
    refined = [_refine(a, b, 2.0 * math.pi * h / count, rtol=EXHAUSTIVE_RTOL,
                       max_iterations=4 * REFINE_MAX_ITERATIONS, memo=memo, guide=guide)
               for h in range(count)]
    solves = sum(r.solves for r in refined)
    best, more = _polish(a, b, _best(refined), rtol=EXHAUSTIVE_RTOL,
                         step=math.radians(EXHAUSTIVE_STEP_DEG) / 4, guide=guide)
    return _Solution(best.theta, best.plan.value, solves + more, best.converged, count)


def _procrustes(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid fit q ~ R p + d by SVD (Arun et al.), with the det +1 correction."""
    mp, mq = p.mean(axis=0), q.mean(axis=0)
    h = (p - mp).T @ (q - mq)
    u, _, vt = np.linalg.svd(h)
    sign = 1.0 if np.linalg.det(vt.T @ u.T) >= 0.0 else -1.0
    r = vt.T @ np.diag([1.0, sign]) @ u.T
    return r, mq - r @ mp


def _solve_paper(samples: np.ndarray, targets: np.ndarray) -> tuple[float, np.ndarray, int, bool]:
    """The paper's ICP: from R = I, d = 0, nearest-neighbour correspondences + Procrustes."""
    tree = cKDTree(targets)
    r, d = np.eye(2), np.zeros(2)
    previous: np.ndarray | None = None
    converged = False
    iterations = 0
    for iterations in range(1, PAPER_MAX_ITERATIONS + 1):
        _, nearest = tree.query(samples @ r.T + d)
        if previous is not None and np.array_equal(nearest, previous):
            converged = True
            break
        r, d = _procrustes(samples, targets[nearest])
        previous = nearest
    return math.atan2(r[1, 0], r[0, 0]), d, iterations, converged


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


def _method(method: str, n: int, m: int) -> str:
    if method not in METHODS:
        raise InputError(f"matcher '{method}' is unknown; choose one of {', '.join(METHODS)}")
    if method == "auto":
        return "fast" if max(n, m) > AUTO_FAST_ABOVE else "global"
    return method


# --------------------------------------------------------------------------- public API


def exact_cost(samples_body_m, targets_enu_m, weights, heading_enu_rad: float,
               translation_enu_m) -> float:
    """The objective of problem (2) at a given pose, with the optimal assignment (m^2).

    ``m * W2^2`` between the moved samples (uniform) and the targets (``weights``
    normalised, or uniform when None); with ``n == m`` and equal weights this is the sum of
    squared distances over the optimal one-to-one assignment.
    """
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
    a, b = _cloud(s, None), _cloud(t, w)
    offset = _rotation(theta) @ a.mean + d - b.mean
    small = min(a.n, b.n) < CORESET_MIN_POINTS * GLOBAL_CORESET_CELLS
    guide = None if small else _guide(a, b, GLOBAL_CORESET_CELLS)
    value = _couple(a, b, theta, guide).value + float(offset @ offset)
    return float(t.shape[0] * value)


def match_pair(samples_body_m, targets_enu_m, weights=None, *, method: str = "auto",
               seed: int = 0) -> Match:
    """Best rigid placement (proper rotation + translation) of samples on targets.

    ``samples_body_m`` (n, 2) are QoS samples in the sensor body frame, ``targets_enu_m``
    (m, 2) the cluster in ENU metres, ``weights`` (m,) optional target weights. The pose
    maps body to ENU as ``R(heading) p + translation``. ``seed`` seeds any random choice a
    method makes (all current methods are deterministic given the points).
    ``iterations`` counts the exact assignment / transport solves (all starts, coreset and
    full size; for ``paper`` its ICP steps), ``starts`` the start angles screened and
    ``converged`` whether the returned start stopped on the tolerance, not the iteration cap.
    """
    del seed  # every method is deterministic; kept so callers need not change
    s = _points(samples_body_m, "samples_body_m")
    t = _points(targets_enu_m, "targets_enu_m")
    w = _weights(weights, t.shape[0], "weights")
    return _match(s, _cloud(t, w), t, w, _method(method, s.shape[0], t.shape[0]))


def _match(s: np.ndarray, b: _Cloud, t: np.ndarray, w: np.ndarray | None, method: str) -> Match:
    n, m = s.shape[0], t.shape[0]
    if method == "paper":
        theta, d, iterations, converged = _solve_paper(s, t)
        cost = exact_cost(s, t, w, theta, d)
        return Match(cost, _wrap(theta), d, "paper", n, m, iterations, converged, 1)
    a = _cloud(s, None)
    solver = {"global": _solve_global, "fast": _solve_fast, "exhaustive": _solve_exhaustive}
    sol = solver[method](a, b)
    theta = _wrap(sol.theta)
    translation = b.mean - _rotation(theta) @ a.mean
    return Match(float(m * sol.value), theta, translation, method, n, m, sol.solves,
                 sol.converged, sol.starts)


# --------------------------------------------------------------------------- all pairs

#: Use a process pool only when vehicles x targets reaches this (smaller runs are faster
#: in one process than the pool costs to start).
POOL_MIN_WORK = 40_000

_STATE: dict = {}


def _init_worker(samplers, clusters, weights, method, seed) -> None:
    _STATE.clear()
    _STATE.update(samplers=samplers, clusters=clusters, weights=weights, method=method,
                  seed=seed, prepared={})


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


def samples_per_target(n: int) -> int:
    """How many QoS draws each of the ``n`` pair samples is the centroid of."""
    return max(1, min(SAMPLE_STRATA, SAMPLE_STRATA_MAX_POINTS // max(n, 1)))


def pair_samples(sampler: Callable, n: int, seed: int, i: int, j: int) -> np.ndarray:
    """The ``n`` body-frame samples of vehicle ``i`` for cluster ``j``.

    ``L = samples_per_target(n)`` times ``n`` draws from ``sampler`` with
    ``numpy.random.default_rng([seed, i, j])``, stratified into ``n`` equal-mass centroids
    (``stratify``); ``L = 1`` is the paper's single draw of ``n``.
    """
    per = samples_per_target(n)
    rng = np.random.default_rng([seed, i, j])
    out = sampler(per * n, rng)
    s = _points(out, f"vehicle {i} samples for cluster {j}")
    if s.shape[0] != per * n:
        raise InputError(f"vehicle {i}: sampler returned {s.shape[0]} samples, {per * n} were asked")
    return stratify(s, n)


_pair_samples = pair_samples


def _run_task(task: tuple[int, int, int]) -> tuple[int, int, list[Match]]:
    j, i0, i1 = task
    st = _STATE
    t = st["clusters"][j]
    w = st["weights"][j]
    prepared = st["prepared"]
    if j not in prepared:
        prepared.clear()          # tasks come grouped by cluster: keep one cluster's cache
        prepared[j] = _cloud(t, w)
    b = prepared[j]
    m = t.shape[0]
    out = []
    for i in range(i0, i1):
        s = _pair_samples(st["samplers"][i], m, st["seed"], i, j)
        out.append(_match(s, b, t, w, _method(st["method"], m, m)))
    return j, i0, out


def match_matrix(samplers: Sequence[Callable], clusters_xy: Sequence, clusters_w=None, *,
                 method: str = "auto", seed: int = 0, workers: int | None = None) -> MatchMatrix:
    """Solve problem (2) for every (vehicle, cluster) pair.

    ``samplers[i](n, rng)`` returns ``(n, 2)`` body-frame QoS samples of vehicle ``i``;
    ``clusters_xy[j]`` is the ``(m_j, 2)`` ENU targets of cluster ``j`` and ``clusters_w[j]``
    its weights or None. Each pair gets ``n = m_j`` samples (the paper's ``n_i = m_j``) from
    ``pair_samples``: ``L * m_j`` draws with ``rng = numpy.random.default_rng([seed, i, j])``
    stratified into ``m_j`` centroids, so results depend only on the seed,
    never on the worker count or the order pairs are solved in. With ``workers`` > 1
    (None: ``os.cpu_count()``) the pairs run in a process pool when the problem is big
    enough to pay for it (``vehicles * targets >= POOL_MIN_WORK``).
    """
    if method not in METHODS:
        raise InputError(f"matcher '{method}' is unknown; choose one of {', '.join(METHODS)}")
    samplers = list(samplers)
    clusters = [_points(c, f"cluster {j}") for j, c in enumerate(clusters_xy)]
    if not samplers:
        raise InfeasibleError("no vehicles to match")
    if not clusters:
        raise InfeasibleError("no clusters to match")
    for i, f in enumerate(samplers):
        if not callable(f):
            raise InputError(f"vehicle {i}: sampler is not callable ({type(f).__name__})")
    if clusters_w is None:
        weights = [None] * len(clusters)
    else:
        clusters_w = list(clusters_w)
        if len(clusters_w) != len(clusters):
            raise InputError(f"clusters_w: {len(clusters_w)} weight arrays for "
                             f"{len(clusters)} clusters")
        weights = [_weights(w, c.shape[0], f"cluster {j} weights")
                   for j, (c, w) in enumerate(zip(clusters, clusters_w))]
    n_veh, n_clu = len(samplers), len(clusters)
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise InputError(f"workers: must be >= 1, got {workers}")
    work = n_veh * sum(c.shape[0] for c in clusters)
    pool_workers = min(workers, n_veh * n_clu) if work >= POOL_MIN_WORK else 1
    # Tasks: one cluster and a run of vehicles, cluster-major so a worker prepares a cluster once.
    chunk = max(1, math.ceil(n_veh * n_clu / (4 * pool_workers) / n_clu)) if pool_workers > 1 \
        else n_veh
    chunk = min(chunk, n_veh)
    tasks = [(j, i0, min(n_veh, i0 + chunk)) for j in range(n_clu) for i0 in range(0, n_veh, chunk)]
    args = (samplers, clusters, weights, method, int(seed))
    grid: list[list[Match | None]] = [[None] * n_clu for _ in range(n_veh)]
    if pool_workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        methods = mp.get_all_start_methods()
        ctx = mp.get_context("fork" if "fork" in methods else None)
        with ProcessPoolExecutor(pool_workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=args) as pool:
            results = list(pool.map(_run_task, tasks))
    else:
        saved = dict(_STATE)
        try:
            _init_worker(*args)
            results = [_run_task(task) for task in tasks]
        finally:
            _STATE.clear()
            _STATE.update(saved)
    for j, i0, matches in results:
        for k, match in enumerate(matches):
            grid[i0 + k][j] = match
    costs = np.array([[grid[i][j].cost for j in range(n_clu)] for i in range(n_veh)])
    return MatchMatrix(costs, tuple(tuple(row) for row in grid))
