"""Clouds, exact couplings and equal-mass coresets: the transport half of the matcher.

Part of ``missionplan.planning.matching`` (its module doc states the problem and the facts the
solvers use); the heading search over these is ``missionplan.planning.rotation``. A ``Cloud``
is a point set centred on its (weighted) mean with unit mass; ``couple`` solves the optimal
coupling of a rotated cloud onto another exactly (scipy's assignment for one-to-one problems,
POT's network simplex otherwise), optionally warm-started by the dual potentials of coresets
(``Guide``); ``coreset`` quantises a cloud into equal-mass cells. Tuning comes in as one
``MatcherSettings`` value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from ..errors import MissionPlanError
from .matcher_settings import DEFAULT_SETTINGS, MatcherSettings

# --------------------------------------------------------------------------- geometry


def rotation_matrix(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def wrap(theta: float) -> float:
    """Angle in [-pi, pi)."""
    return float((theta + math.pi) % (2.0 * math.pi) - math.pi)


@dataclass(frozen=True)
class Cloud:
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


def cloud(points: np.ndarray, weights: np.ndarray | None) -> Cloud:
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
    return Cloud(pts, mass, uniform, mean, float(mass @ np.einsum("ij,ij->i", pts, pts)))


@dataclass(frozen=True)
class Coupling:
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


def emd(a_mass: np.ndarray, b_mass: np.ndarray, cost: np.ndarray, potentials=None, *,
        max_iterations: int = DEFAULT_SETTINGS.emd_max_iterations):
    """POT's exact network simplex; returns (plan, u, v). A non-optimal exit raises."""
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    if potentials is None and np.all(a_mass > 0.0) and np.all(b_mass > 0.0):
        try:
            from ot.lp.emd_wrap import emd_c  # the solver itself, without POT's dispatch
            b_scaled = np.ascontiguousarray(b_mass * (a_mass.sum() / b_mass.sum()))
            plan, _, u, v, code = emd_c(np.ascontiguousarray(a_mass), b_scaled, cost,
                                        max_iterations, 1, None, None)
        except (ImportError, TypeError):  # another POT version: use its public entry point
            code = None
        if code is not None:
            if int(code) != 1:
                raise MissionPlanError(
                    f"optimal transport stopped before optimality (code {code}) for "
                    f"{a_mass.size} samples x {b_mass.size} targets")
            return plan, u, v
    import ot

    plan, log = ot.emd(a_mass, b_mass, cost, numItermax=max_iterations, log=True,
                       potentials_init=potentials)
    if int(log.get("result_code", 1)) != 1:
        raise MissionPlanError(
            f"optimal transport stopped before optimality ({log.get('warning')}) "
            f"for {a_mass.size} samples x {b_mass.size} targets")
    return plan, log["u"], log["v"]


class Guide:
    """Coresets of both clouds whose dual potentials warm-start the exact solver.

    The coreset duals are solved once per ``cfg.guide_bucket_rad`` of heading and reused for
    nearby angles: any potentials are valid for the reduction (it is exact whatever they
    are), nearby ones are merely almost as good at shortening the solver's paths.
    """

    def __init__(self, ga: Cloud, gb: Cloud, cfg: MatcherSettings = DEFAULT_SETTINGS):
        self.ga, self.gb = ga, gb
        self.cfg = cfg
        self._duals: dict[int, np.ndarray] = {}

    def cell_duals(self, theta: float) -> np.ndarray:
        bucket_rad = self.cfg.guide_bucket_rad
        bucket = int(round(theta / bucket_rad))
        v = self._duals.get(bucket)
        if v is None:
            centre = bucket * bucket_rad
            cost = cdist(self.ga.pts @ rotation_matrix(centre).T, self.gb.pts, "sqeuclidean")
            _, _, v = emd(self.ga.mass, self.gb.mass, cost,
                          max_iterations=self.cfg.emd_max_iterations)
            self._duals[bucket] = v
        return v


def guide_for(a: Cloud, b: Cloud, cells: int, cfg: MatcherSettings = DEFAULT_SETTINGS) -> Guide | None:
    """A ``Guide`` of ``cells``-cell coresets, or None when a cloud is no larger than that."""
    ga, gb = coreset(a, cells), coreset(b, cells)
    return None if ga is a or gb is b else Guide(ga, gb, cfg)


def couple(a: Cloud, b: Cloud, theta: float, guide: Guide | None = None,
           cfg: MatcherSettings = DEFAULT_SETTINGS) -> Coupling:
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
    one_to_one = a.uniform and b.uniform and a.n == b.n and a.n <= cfg.lsa_max_points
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
        mass = uniform_mass(a)
    else:
        plan, _, _ = emd(a.mass, b.mass, cost, potentials, max_iterations=cfg.emd_max_iterations)
        rows, cols = np.nonzero(plan > 0.0)
        mass = plan[rows, cols]
    return Coupling(rows, cols, mass, float(mass @ cost[rows, cols]), one_to_one)


def uniform_mass(c: Cloud) -> np.ndarray:
    """``1/n`` per point, shared by every one-to-one plan of ``c`` (never written to)."""
    mass = c.cache.get("uniform_mass")
    if mass is None:
        mass = np.full(c.n, 1.0 / c.n)
        mass.flags.writeable = False
        c.cache["uniform_mass"] = mass
    return mass


# --------------------------------------------------------------------------- coresets


def equal_mass_split(key: np.ndarray, group: np.ndarray, groups: int, mass: np.ndarray,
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


def coreset(c: Cloud, cells: int) -> Cloud:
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
    src1, strip, m1 = equal_mass_split(major, np.zeros(c.n, dtype=np.int64), 1, w, k1)
    src2, cell, m2 = equal_mass_split(minor[src1], strip, k1, m1, k2)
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
    core = Cloud(centroids, np.full(cells, 1.0 / cells), True, c.mean, second, distortion)
    c.cache[("coreset", cells)] = core
    return core
