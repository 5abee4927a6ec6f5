"""The heading search of the matcher: screening, alternating refinement and the solvers.

Part of ``missionplan.planning.matching``, whose module doc states the problem, the facts
used here and what each method (``global``, ``fast``, ``exhaustive``, ``paper``) does; the
clouds, couplings and coresets they search over are ``missionplan.planning.transport``.
Every solver takes two centred clouds (samples, targets) and one ``MatcherSettings`` and
returns a ``Solution``: the heading, the objective per unit mass there, the exact solves it
took, whether the returned start converged, and how many start angles were screened.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .matcher_settings import DEFAULT_SETTINGS, MatcherSettings
from .transport import Cloud, Coupling, Guide, coreset, couple, guide_for, wrap

# --------------------------------------------------------------------------- refinement


def kabsch(a: Cloud, b: Cloud, plan: Coupling) -> tuple[float, float]:
    """Best proper rotation angle for a fixed coupling, and the cost per unit mass there."""
    p = a.pts if plan.all_rows else a.pts[plan.rows]
    q = b.pts[plan.cols]
    dot = float(plan.mass @ (p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1]))
    cross = float(plan.mass @ (p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]))
    return math.atan2(cross, dot), a.second + b.second - 2.0 * math.hypot(dot, cross)


@dataclass
class Refined:
    theta: float
    plan: Coupling
    solves: int
    converged: bool


def refine(a: Cloud, b: Cloud, theta: float, cfg: MatcherSettings = DEFAULT_SETTINGS, *,
           rtol: float | None = None, max_iterations: int | None = None,
           memo: dict[bytes, Refined] | None = None,
           guide: Guide | None = None, first: Coupling | None = None,
           overshoot: float = 0.0) -> Refined:
    """Alternate exact coupling and best angle from ``theta`` until no longer worth it.

    The returned angle is one where the coupling was solved exactly, so ``plan.value`` is
    the exact objective there. With ``memo``, a trajectory reaching a coupling seen before
    stops: the rest of its path is determined by that coupling. With ``overshoot`` > 1, a
    step that turns the same way as the one before is first tried ``overshoot`` times as
    long (trajectories creep along a valley of ``g``); the longer step is kept when its exact
    cost is below what the current coupling reaches at the plain step, so the cost still
    falls at every accepted step.
    """
    rtol = cfg.refine_rtol if rtol is None else rtol
    max_iterations = cfg.refine_max_iterations if max_iterations is None else max_iterations
    floor = 1e-13 * (a.second + b.second)
    plan = couple(a, b, theta, guide, cfg) if first is None else first
    solves = 1
    path: list[bytes] = []
    result: Refined | None = None
    previous_step = 0.0
    while True:
        if memo is not None:
            k = plan.key()
            if k in memo:
                hit = memo[k]
                result = Refined(hit.theta, hit.plan, solves, hit.converged)
                break
            path.append(k)
        phi, value_phi = kabsch(a, b, plan)
        if plan.value - value_phi <= rtol * plan.value + floor:
            result = Refined(theta, plan, solves, True)
            break
        if solves >= max_iterations:
            result = Refined(theta, plan, solves, False)
            break
        step = wrap(phi - theta)
        if overshoot > 1.0 and step * previous_step > 0.0:
            trial = theta + overshoot * step
            longer = couple(a, b, trial, guide, cfg)
            solves += 1
            if longer.value < value_phi:
                theta, plan, previous_step = trial, longer, step
                continue
        theta = phi
        plan = couple(a, b, theta, guide, cfg)
        solves += 1
        previous_step = step
    if memo is not None:
        for k in path:
            memo[k] = result
    return result


# --------------------------------------------------------------------------- screening


@functools.lru_cache(maxsize=8)
def _directions(directions: int) -> np.ndarray:
    """Unit vectors at angles ``2 pi k / directions`` for ``k < directions / 2`` (read-only)."""
    ang = 2.0 * math.pi * np.arange(directions // 2) / directions
    out = np.stack([np.cos(ang), np.sin(ang)], 1)
    out.flags.writeable = False
    return out


def sliced_quantiles(c: Cloud, directions: int, blocks: int) -> np.ndarray:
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


def sliced_bound(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Sliced lower bound of ``W2^2`` at every grid rotation ``2 pi h / D`` (per unit mass).

    ``R(theta) a`` projected on direction ``k`` is ``a`` projected on ``k - h``; the bound is
    ``2 mean_k W2^2_1D`` since ``mean_k (u_k . v)^2 = |v|^2 / 2`` on an even direction grid.
    """
    return _sliced_bound_spectra(_spectrum(qa), _spectrum(qb), qa.shape)


def _spectrum(q: np.ndarray) -> tuple[np.ndarray, float]:
    return np.fft.fft(q, axis=0), float(np.sum(q * q))


def _cloud_spectrum(c: Cloud, directions: int, blocks: int) -> tuple[np.ndarray, float]:
    """``_spectrum`` of the sliced quantiles of ``c``, cached on the cloud."""
    key = ("spectrum", directions, blocks)
    hit = c.cache.get(key)
    if hit is None:
        hit = c.cache[key] = _spectrum(sliced_quantiles(c, directions, blocks))
    return hit


def _sliced_bound_spectra(sa, sb, shape: tuple[int, int]) -> np.ndarray:
    directions, blocks = shape
    corr = np.fft.ifft(np.sum(sb[0] * np.conj(sa[0]), axis=1))
    total = sa[1] + sb[1] - 2.0 * corr.real
    return 2.0 * total / (directions * blocks)


def _principal_angle(c: Cloud) -> float:
    hit = c.cache.get("principal")
    if hit is None:
        hit = c.cache["principal"] = _principal_angle_of(c)
    return hit


def _principal_angle_of(c: Cloud) -> float:
    p = c.pts
    cxx = float(c.mass @ (p[:, 0] * p[:, 0]))
    cyy = float(c.mass @ (p[:, 1] * p[:, 1]))
    cxy = float(c.mass @ (p[:, 0] * p[:, 1]))
    return 0.5 * math.atan2(2.0 * cxy, cxx - cyy)


def start_angles(a: Cloud, b: Cloud, count: int, cfg: MatcherSettings = DEFAULT_SETTINGS, *,
                 directions: int | None = None, blocks: int | None = None) -> tuple[list[float], int]:
    """Best ``count`` distinct start angles by the sliced proxy, and how many were screened.

    Candidates are the local minima of the proxy over the angle grid, the grid angles
    within ``cfg.screen_plateau`` of its minimum, and the two principal-axis alignments (both
    senses); they are ranked by the proxy (interpolated on the grid for the principal-axis
    angles) and kept at least ``cfg.screen_gap_rad`` apart. The grid has
    ``cfg.screen_directions`` directions and ``cfg.screen_blocks`` quantile blocks unless given.
    """
    directions = cfg.screen_directions if directions is None else directions
    blocks = cfg.screen_blocks if blocks is None else blocks
    bound = _sliced_bound_spectra(_cloud_spectrum(a, directions, blocks),
                                  _cloud_spectrum(b, directions, blocks), (directions, blocks))
    step = 2.0 * math.pi / directions
    prev = np.concatenate((bound[-1:], bound[:-1]))          # np.roll(bound, 1)
    nxt = np.concatenate((bound[1:], bound[:1]))             # np.roll(bound, -1)
    # Local minima, and flat stretches (orientation barely matters) get starts too.
    keep = ((bound <= prev) & (bound <= nxt)) | (bound <= bound.min() * (1.0 + cfg.screen_plateau))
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
    chosen = [float(t) for t in _distinct(thetas[order], count, cfg.screen_gap_rad)]
    return chosen, directions + 2


# --------------------------------------------------------------------------- solvers


@dataclass
class Solution:
    theta: float
    value: float             # objective per unit mass (multiply by m for the cost)
    solves: int
    converged: bool
    starts: int


def _best(refined: Sequence[Refined]) -> Refined:
    return min(refined, key=lambda r: r.plan.value)


def _polish(a: Cloud, b: Cloud, best: Refined, cfg: MatcherSettings, *, rtol: float, step: float,
            guide: Guide | None) -> tuple[Refined, int]:
    """Escape the shallow fixed points of the alternating refinement.

    ``g(theta)`` is rugged at the scale of single assignment swaps: alternation can stop on
    an assignment that is self-consistent while ``g`` keeps falling a degree away. Probe
    ``theta +- step`` (one exact solve each) and refine again from a probe that is lower.
    """
    solves = 0
    for _ in range(cfg.polish_rounds):
        for sign in (1.0, -1.0):
            theta = best.theta + sign * step
            probe = couple(a, b, theta, guide, cfg)
            solves += 1
            if probe.value < best.plan.value * (1.0 - 1e-12):
                again = refine(a, b, theta, cfg, rtol=rtol, guide=guide)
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


def solve_global(a: Cloud, b: Cloud, cfg: MatcherSettings = DEFAULT_SETTINGS) -> Solution:
    """Screen, refine on the coreset, rank the basins exactly, refine and polish the best."""
    small = min(a.n, b.n) < cfg.coreset_min_points * cfg.global_coreset_cells
    starts, screened = start_angles(a, b, cfg.small_starts if small else cfg.global_starts, cfg)
    guide = None if small else guide_for(a, b, cfg.global_coreset_cells, cfg)
    solves = 0
    if guide is not None:
        coarse = sorted((refine(guide.ga, guide.gb, t, cfg, rtol=cfg.coreset_rtol) for t in starts),
                        key=lambda r: r.plan.value)
        solves += sum(r.solves for r in coarse)
        limit = coarse[0].plan.value * (1.0 + cfg.global_rank_within)
        finish = _distinct([r.theta for r in coarse if r.plan.value <= limit], cfg.global_finish,
                           cfg.distinct_rad)
        if min(a.n, b.n) >= cfg.warm_fine_min_points:
            guide = guide_for(a, b, cfg.warm_fine_cells, cfg) or guide
    else:
        finish = starts      # small problems: every start is refined at full size
    # Rank the candidate basins by the exact cost one Kabsch step from each.
    ranked = []
    for theta in finish:
        plan = couple(a, b, theta, guide, cfg)
        solves += 1
        ranked.append((kabsch(a, b, plan)[1], theta, plan))
    if small:
        # A start far above the best one Kabsch step out does not catch up in refinement.
        limit = min(r[0] for r in ranked) * (1.0 + cfg.small_refine_within)
        full = [refine(a, b, theta, cfg, rtol=cfg.global_rtol, first=plan)
                for value, theta, plan in ranked if value <= limit]
        solves += sum(r.solves - 1 for r in full)
        best = _best(full)
    else:
        _, theta, plan = min(ranked, key=lambda r: r[0])
        best = refine(a, b, theta, cfg, rtol=cfg.global_finish_rtol, guide=guide, first=plan,
                      overshoot=cfg.refine_overshoot)
        solves += best.solves - 1
    if max(a.n, b.n) <= cfg.polish_max_points:
        best, more = _polish(a, b, best, cfg, rtol=cfg.global_rtol, step=cfg.polish_step_rad,
                             guide=guide)
        solves += more
    return Solution(best.theta, best.plan.value, solves, best.converged, screened)


def solve_fast(a: Cloud, b: Cloud, cfg: MatcherSettings = DEFAULT_SETTINGS) -> Solution:
    """Coreset-only search; the cost is extrapolated from two coreset resolutions.

    The objective ``V_k`` of two ``k``-cell coresets differs from the full objective by a
    quantisation error that shrinks about as ``1/k``; with ``V_k1`` and ``V_k2`` at the same
    pose, ``V_k2 + (V_k2 - V_k1) k1 / (k2 - k1)`` cancels that term (Richardson
    extrapolation; measured against exact costs in ``bench/bench_matching.py``). When
    either cloud is no larger than the fine coreset the fine stage is exact instead.
    """
    fa, fb = coreset(a, cfg.fast_fine_cells), coreset(b, cfg.fast_fine_cells)
    sa, sb = coreset(fa, cfg.fast_screen_cells), coreset(fb, cfg.fast_screen_cells)
    starts, screened = start_angles(fa, fb, cfg.fast_starts, cfg)
    coarse = sorted((refine(sa, sb, t, cfg, rtol=cfg.fast_coreset_rtol) for t in starts),
                    key=lambda r: r.plan.value)
    solves = sum(r.solves for r in coarse)
    limit = coarse[0].plan.value * (1.0 + cfg.global_finish_within)
    finish = _distinct([r.theta for r in coarse if r.plan.value <= limit], cfg.global_finish,
                       cfg.distinct_rad)
    guide = Guide(sa, sb, cfg) if sa is not fa and sb is not fb else None
    fines = [refine(fa, fb, t, cfg, rtol=cfg.global_rtol, guide=guide) for t in finish]
    solves += sum(r.solves for r in fines)
    fine = _best(fines)
    value = fine.plan.value
    if fa is not a and fb is not b and guide is not None:
        coarse_value = couple(sa, sb, fine.theta, None, cfg).value
        solves += 1
        k1, k2 = cfg.fast_screen_cells, cfg.fast_fine_cells
        value = max(value + (value - coarse_value) * k1 / (k2 - k1), 0.5 * value)
    return Solution(fine.theta, value, solves, fine.converged, screened)


def solve_exhaustive(a: Cloud, b: Cloud, cfg: MatcherSettings = DEFAULT_SETTINGS) -> Solution:
    count = int(round(360.0 / cfg.exhaustive_step_deg))
    memo: dict[bytes, Refined] = {}
    guide = guide_for(a, b, cfg.global_coreset_cells, cfg)
    refined = [refine(a, b, 2.0 * math.pi * h / count, cfg, rtol=cfg.exhaustive_rtol,
                      max_iterations=4 * cfg.refine_max_iterations, memo=memo, guide=guide)
               for h in range(count)]
    solves = sum(r.solves for r in refined)
    best, more = _polish(a, b, _best(refined), cfg, rtol=cfg.exhaustive_rtol,
                         step=math.radians(cfg.exhaustive_step_deg) / 4, guide=guide)
    return Solution(best.theta, best.plan.value, solves + more, best.converged, count)


def _procrustes(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid fit q ~ R p + d by SVD (Arun et al.), with the det +1 correction."""
    mp, mq = p.mean(axis=0), q.mean(axis=0)
    h = (p - mp).T @ (q - mq)
    u, _, vt = np.linalg.svd(h)
    sign = 1.0 if np.linalg.det(vt.T @ u.T) >= 0.0 else -1.0
    r = vt.T @ np.diag([1.0, sign]) @ u.T
    return r, mq - r @ mp


def solve_paper(samples: np.ndarray, targets: np.ndarray, cfg: MatcherSettings = DEFAULT_SETTINGS
                ) -> tuple[float, np.ndarray, int, bool]:
    """The paper's ICP: from R = I, d = 0, nearest-neighbour correspondences + Procrustes."""
    tree = cKDTree(targets)
    r, d = np.eye(2), np.zeros(2)
    previous: np.ndarray | None = None
    converged = False
    iterations = 0
    for iterations in range(1, cfg.paper_max_iterations + 1):
        _, nearest = tree.query(samples @ r.T + d)
        if previous is not None and np.array_equal(nearest, previous):
            converged = True
            break
        r, d = _procrustes(samples, targets[nearest])
        previous = nearest
    return math.atan2(r[1, 0], r[0, 0]), d, iterations, converged
