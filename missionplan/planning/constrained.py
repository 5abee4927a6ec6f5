"""Earth-mover matches constrained to the airspace: the best rigid pose whose position is
admissible, for every (vehicle, cluster) pair whose free optimum is not.

The fact it rests on (the same one the matcher uses): for a fixed heading ``theta`` and any
coupling with fixed marginals, the cross terms of the centred clouds vanish, so

    cost(theta, d) = m * (g(theta) + |d - d*(theta)|^2),   d*(theta) = mean(t) - R(theta) mean(s)

with ``g`` the centred optimal-transport cost. The best admissible translation for a heading
is therefore the admissible point nearest ``d*(theta)`` (``ZoneAirspace.project``: exact for
any closed region, convex or not), and the constrained problem is again a search over the
heading alone. It is searched here, not patched: the exact cost (``matching.exact_cost``) at
the projected translation for the free optimum's heading and a grid of ``GRID_HEADINGS``,
then a pattern search (steps halving from half the grid step to ``MIN_STEP_DEG``) from the
best ``REFINE_STARTS``. As ``theta`` turns, ``d*`` runs round a circle of radius
``|mean(s)|`` (the footprint's centre lies ahead of the vehicle), so a heading may well put
the vehicle outside the zone while its camera still looks into it.

Screened pairs of a swarm (``Match.method == 'screened'``: an estimate, no solve) get the same
identity applied to their estimate at their heading: the projected translation and the
estimate plus ``m |d - d*|^2``.

Only the matcher's public functions are used (``exact_cost``, ``pair_samples``), with the
samples the matcher drew for the pair (``swarm.distinct_models``: a model's first vehicle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Sequence

import numpy as np

from ..types import Match, MatchMatrix

GRID_HEADINGS = 24
REFINE_STARTS = 2
MIN_STEP_DEG = 0.25


@dataclass(frozen=True)
class ConstrainedPair:
    """What the constraint did to one (model, cluster) match."""

    model: int
    cluster: int
    free_cost: float
    cost: float
    moved_m: float                  # from the free optimum's translation to the constrained one
    evaluations: int


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _wrap(theta: float) -> float:
    return math.atan2(math.sin(theta), math.cos(theta))


def constrained_match(match: Match, samples: np.ndarray, targets: np.ndarray, weights, project) -> tuple[Match, int]:
    """The best admissible pose of one pair (see the module doc); (Match, cost evaluations)."""
    from .matching import exact_cost

    s = np.asarray(samples, dtype=float)
    t = np.asarray(targets, dtype=float)
    w = None if weights is None else np.asarray(weights, dtype=float)
    a_mean = s.mean(axis=0)
    b_mean = t.mean(axis=0) if w is None else (w[:, None] * t).sum(axis=0) / w.sum()
    seen: dict[float, tuple[float, np.ndarray]] = {}

    def cost(theta: float) -> tuple[float, np.ndarray]:
        key = round(_wrap(theta), 12)
        if key not in seen:
            d = project((b_mean - _rot(theta) @ a_mean)[None, :])[0]
            seen[key] = (exact_cost(s, t, w, theta, d), d)
        return seen[key]

    grid = [match.heading_enu_rad] + [2.0 * math.pi * k / GRID_HEADINGS for k in range(GRID_HEADINGS)]
    scored = sorted(grid, key=lambda th: cost(th)[0])
    starts = []
    for th in scored:
        if all(abs(_wrap(th - o)) >= math.pi / GRID_HEADINGS for o in starts):
            starts.append(th)
        if len(starts) == REFINE_STARTS:
            break
    best_theta = scored[0]
    for th in starts:
        step = math.pi / GRID_HEADINGS
        value = cost(th)[0]
        while step >= math.radians(MIN_STEP_DEG):
            moved = False
            for cand in (th + step, th - step):
                v = cost(cand)[0]
                if v < value * (1.0 - 1e-12):
                    th, value, moved = cand, v, True
                    break
            if not moved:
                step *= 0.5
        if value < cost(best_theta)[0]:
            best_theta = th
    value, d = cost(best_theta)
    out = replace(match, cost=float(value), heading_enu_rad=_wrap(best_theta),
                  translation_enu_m=np.asarray(d, dtype=float))
    return out, len(seen)


def constrain_matrix(matrix: MatchMatrix, sensors: Sequence, clusters_xy: Sequence, clusters_w, airspace: Any,
                     *, seed: int) -> tuple[MatchMatrix, list[ConstrainedPair]]:
    """``matrix`` with every inadmissible match replaced by its constrained optimum.

    ``airspace`` gives ``admissible_xy`` and ``project`` (``planning.airspace.ZoneAirspace``);
    ``sensors``/``clusters_xy``/``clusters_w``/``seed`` as given to the matcher. Vehicles of one
    sensor model keep sharing their row's matches.
    """
    from .matching import pair_samples
    from .swarm import distinct_models

    models = distinct_models(list(sensors))
    n_clu = len(clusters_xy)
    report: list[ConstrainedPair] = []
    rows: dict[int, tuple[Match, ...]] = {}
    for p, rep in enumerate(models.reps):
        row = list(matrix.matches[rep])
        for j in range(n_clu):
            m = row[j]
            d = np.asarray(m.translation_enu_m, dtype=float)
            if airspace.admissible_xy(d[None, :])[0]:
                continue
            t = np.asarray(clusters_xy[j], dtype=float)
            w = None if clusters_w is None else clusters_w[j]
            if m.method == "screened":
                dd = airspace.project(d[None, :])[0]
                new = replace(m, cost=float(m.cost + t.shape[0] * float(np.sum((dd - d) ** 2))),
                              translation_enu_m=dd)
                evaluations = 0
            else:
                s = pair_samples(sensors[rep].sample, t.shape[0], seed, rep, j)
                new, evaluations = constrained_match(m, s, t, w, airspace.project)
            report.append(ConstrainedPair(p, j, float(m.cost), float(new.cost),
                                          float(np.hypot(*(np.asarray(new.translation_enu_m) - d))),
                                          evaluations))
            row[j] = new
        rows[p] = tuple(row)
    matches = tuple(rows[p] for p in models.model_of)
    costs = np.array([[mt.cost for mt in row] for row in matches])
    return MatchMatrix(costs, matches), report
