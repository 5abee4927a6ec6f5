"""Step 1 of the method: K-means over the local targets, K chosen by silhouette.

K is searched over ``k_min..k_max`` where ``k_min`` is the number of vehicles (so that every
vehicle can get a cluster; the paper's K >= N) unless the user fixes K. For large target
sets the silhouette is computed on a seeded subsample (``silhouette_sample``), which is what
keeps the search linear in the number of targets.

Swarm scale (``m * k_max >= LARGE_WORK``, e.g. a million targets and K >= 1000): the search
runs on a seeded subsample (``SEARCH_SAMPLE_PER_K`` points per cluster, at least
``SEARCH_SAMPLE_MIN``). One k-means++ run for the largest K seeds every K (k-means++ is
sequential, so its first K centres are a k-means++ start for K); each K is refined by Lloyd
iterations on the subsample with a k-d tree over the centres, and scored by the silhouette
of a seeded subset of it, computed exactly against the neighbouring clusters only (a
cluster whose sampled mean is farther than the best one found cannot be nearer on average,
by Jensen; ``SILHOUETTE_COLS_PER_K`` points per cluster are the columns, ``SILHOUETTE_ROWS_PER_K``
of them the rows). The chosen K is then refitted on every target (Lloyd, k-d tree) from the
subsample's centres. Smaller problems keep the full scikit-learn fits below.
"""

from __future__ import annotations

import numpy as np

from ..errors import InfeasibleError, InputError
from ..types import Clusters, LocalTargets

SILHOUETTE_SAMPLE = 2000
SEARCH_N_INIT = 2
DEFAULT_K_SPAN = 8


SMALL_FOR_ONE_THREAD = 50_000


def _threads(m: int):
    """K-means on a few thousand points is 10-20x faster on one thread than with OpenMP's
    start-up and contention on a shared machine; large sets get all cores."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(1 if m <= SMALL_FOR_ONE_THREAD else None)


def _kmeans(xy: np.ndarray, weight: np.ndarray, k: int, seed: int, n_init: int | None = None):
    """K-means (k-means++ starts, Lloyd); returns (labels, centres, inertia)."""
    import warnings

    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning

    if n_init is None:
        n_init = 4 if len(xy) <= 20000 else 2
    km = KMeans(n_clusters=k, n_init=n_init, random_state=seed)
    with warnings.catch_warnings():
        # Duplicate targets make K-means warn that it found fewer distinct clusters than asked;
        # we check that ourselves and say so in one line.
        warnings.simplefilter("ignore", ConvergenceWarning)
        km.fit(xy, sample_weight=weight)
    return km.labels_.astype(int), km.cluster_centers_, float(km.inertia_)


class _Silhouette:
    """Mean silhouette coefficient, with the pairwise distances computed once for every K.

    For more than ``SILHOUETTE_SAMPLE`` targets a seeded subsample is scored (rows and
    columns), as scikit-learn's ``silhouette_score(sample_size=...)`` does; the same subsample
    serves every K so the scores are comparable.
    """

    def __init__(self, xy: np.ndarray, seed: int):
        from scipy.spatial.distance import cdist

        n = len(xy)
        if n > SILHOUETTE_SAMPLE:
            self.idx = np.sort(np.random.default_rng(seed).choice(n, SILHOUETTE_SAMPLE, replace=False))
        else:
            self.idx = np.arange(n)
        pts = xy[self.idx]
        self.dist = cdist(pts, pts)

    def score(self, labels: np.ndarray) -> float:
        lab = labels[self.idx]
        k = int(lab.max()) + 1
        onehot = np.zeros((len(lab), k))
        onehot[np.arange(len(lab)), lab] = 1.0
        sums = self.dist @ onehot                      # (n, k) distance sums to each cluster
        counts = onehot.sum(axis=0)
        own = counts[lab]
        a = sums[np.arange(len(lab)), lab] / np.maximum(own - 1, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            mean_to = sums / counts
        mean_to[np.arange(len(lab)), lab] = np.inf
        mean_to[:, counts == 0] = np.inf
        b = mean_to.min(axis=1)
        denom = np.maximum(a, b)
        ok = (own > 1) & (denom > 0) & np.isfinite(b)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(ok, (b - a) / np.where(ok, denom, 1.0), 0.0)
        return float(s.mean())


def _silhouette(xy: np.ndarray, labels: np.ndarray, seed: int) -> float:
    return _Silhouette(xy, seed).score(labels)


def cluster_targets(targets: LocalTargets, *, n_vehicles: int, k: int | None = None,
                    k_max: int | None = None, seed: int = 0) -> Clusters:
    m = len(targets)
    k_top = k if k is not None else (k_max if k_max is not None else max(2, n_vehicles) + DEFAULT_K_SPAN)
    if m * max(int(k_top), 1) >= LARGE_WORK and m >= n_vehicles and (k is None or 1 <= k <= m):
        return _cluster_large(targets, n_vehicles=n_vehicles, k=k, k_max=k_max, seed=seed)
    with _threads(len(targets)):
        return _cluster(targets, n_vehicles=n_vehicles, k=k, k_max=k_max, seed=seed)


# --------------------------------------------------------------------------- swarm scale

#: Targets x largest K from which the scalable path runs (below: full scikit-learn fits).
LARGE_WORK = 10_000_000
SEARCH_SAMPLE_MIN = 20_000
SEARCH_SAMPLE_PER_K = 50
INIT_SAMPLE_PER_K = 10            # k-means++ runs on this many subsample points per cluster
SILHOUETTE_ROWS_MIN = 2000        # points of the subsample whose silhouette is averaged ...
SILHOUETTE_ROWS_PER_K = 10        # ... or this many per cluster, whichever is more
SILHOUETTE_COLS_MIN = 5000        # points of the subsample the distances are taken to ...
SILHOUETTE_COLS_PER_K = 50        # ... or this many per cluster
SILHOUETTE_NEIGHBOURS = 8         # nearest other clusters tried first for b(i)
SEARCH_MAX_ITER = 30
FULL_MAX_ITER = 10
LLOYD_RTOL = 1e-4


def _lloyd(xy: np.ndarray, w: np.ndarray, centers: np.ndarray, max_iter: int):
    """Weighted Lloyd iterations with a k-d tree over the centres; (labels, centres, inertia).

    Stops when no label changes or the inertia falls by less than ``LLOYD_RTOL``. An empty
    cluster gets the point farthest from its centre (deterministic), then Lloyd resumes.
    """
    from scipy.spatial import cKDTree

    k = len(centers)
    centers = np.array(centers, dtype=np.float64)
    labels = None
    inertia = np.inf
    relocations = 0
    it = 0
    while True:
        dist, new = cKDTree(centers).query(xy, workers=-1)
        new = new.astype(np.int64)
        value = float(w @ (dist * dist))
        mass = np.bincount(new, weights=w, minlength=k)
        empty = np.flatnonzero(mass == 0)
        if empty.size and relocations < 3 * k:
            far = np.argsort(-(w * dist * dist), kind="stable")[:empty.size]
            centers[empty] = xy[far]
            relocations += empty.size
            labels, inertia = None, np.inf
            continue
        done = labels is not None and (np.array_equal(new, labels) or value >= inertia * (1 - LLOYD_RTOL))
        labels, inertia = new, value
        if done or it >= max_iter:
            break
        it += 1
        ok = mass > 0
        sx = np.bincount(labels, weights=w * xy[:, 0], minlength=k)
        sy = np.bincount(labels, weights=w * xy[:, 1], minlength=k)
        centers[ok, 0] = sx[ok] / mass[ok]
        centers[ok, 1] = sy[ok] / mass[ok]
    return labels, centers, inertia


class _NeighbourSilhouette:
    """Mean silhouette of ``rows`` (indices into the points) against all the points.

    ``a(i)`` is the mean distance to the other points of its own cluster, ``b(i)`` the least
    mean distance to another cluster. Only the ``SILHOUETTE_NEIGHBOURS`` clusters whose means
    are nearest are tried first; a row for which a cluster not tried could still be nearer
    (its mean closer than the best ``b`` found; the mean distance to a cluster is at least
    the distance to its mean) is scored against every cluster. The result equals the full
    silhouette of these rows (``sklearn.metrics.silhouette_samples`` over all points).
    """

    def __init__(self, xy: np.ndarray, rows: np.ndarray):
        self.xy = xy
        self.rows = rows

    def score(self, labels: np.ndarray) -> float:
        from scipy.spatial import cKDTree

        xy, rows = self.xy, self.rows
        k = int(labels.max()) + 1
        order = np.argsort(labels, kind="stable")
        counts = np.bincount(labels, minlength=k)
        start = np.concatenate(([0], np.cumsum(counts)[:-1]))
        cols = xy[order]
        present = np.flatnonzero(counts > 0)
        means = np.stack([np.bincount(labels, weights=xy[:, 0], minlength=k)[present],
                          np.bincount(labels, weights=xy[:, 1], minlength=k)[present]], 1) \
            / counts[present][:, None]
        q = min(SILHOUETTE_NEIGHBOURS + 1, present.size)
        pts = xy[rows]
        own = labels[rows]
        dmean, near = cKDTree(means).query(pts, k=q)
        dmean = dmean.reshape(len(rows), q)
        cand = present[near.reshape(len(rows), q)]
        cand = np.concatenate([own[:, None], cand], axis=1)        # own cluster first
        mean_to = self._mean_dist(pts, cand, counts, start, cols)
        mean_to[:, 1:][cand[:, 1:] == own[:, None]] = np.inf
        b = mean_to[:, 1:].min(axis=1)
        # Rows whose untried clusters could be nearer: every cluster, the slow way.
        unsure = np.flatnonzero((q < present.size) & (b > dmean[:, -1]))
        for r in unsure:
            allc = present[None, :]
            d = self._mean_dist(pts[r:r + 1], allc, counts, start, cols)[0]
            d[present == own[r]] = np.inf
            b[r] = d.min()
        own_n = counts[own]
        a = mean_to[:, 0] * own_n / np.maximum(own_n - 1, 1)
        denom = np.maximum(a, b)
        ok = (own_n > 1) & (denom > 0) & np.isfinite(b)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(ok, (b - a) / np.where(ok, denom, 1.0), 0.0)
        return float(s.mean())

    @staticmethod
    def _mean_dist(pts, cand, counts, start, cols, block: int = 1024) -> np.ndarray:
        """(rows, c) mean distance of each point to every column of the candidate clusters."""
        out = np.empty(cand.shape)
        for r0 in range(0, len(pts), block):
            c = cand[r0:r0 + block]
            n = counts[c].ravel()
            total = int(n.sum())
            seg = np.repeat(np.arange(n.size), n)
            first = np.repeat(np.cumsum(n) - n, n)
            col = np.repeat(start[c].ravel(), n) + (np.arange(total) - first)
            p = np.repeat(np.arange(r0, r0 + len(c)), c.shape[1])[seg]
            d = np.hypot(cols[col, 0] - pts[p, 0], cols[col, 1] - pts[p, 1])
            sums = np.bincount(seg, weights=d, minlength=n.size)
            with np.errstate(divide="ignore", invalid="ignore"):
                out[r0:r0 + len(c)] = (sums / n).reshape(c.shape)
        return out


def _cluster_large(targets: LocalTargets, *, n_vehicles: int, k: int | None, k_max: int | None,
                   seed: int) -> Clusters:
    from sklearn.cluster import kmeans_plusplus

    xy = targets.xy_enu_m
    w = targets.weight
    m = len(xy)
    if k is not None:
        k_lo = k_hi = int(k)
    else:
        k_lo = max(2, n_vehicles)
        k_hi = min(m - 1, k_max if k_max is not None else k_lo + DEFAULT_K_SPAN)
        if k_lo > k_hi:
            k_lo = k_hi = min(max(1, n_vehicles), m)
    rng = np.random.default_rng([seed, 0x5EA])
    size = min(m, max(SEARCH_SAMPLE_MIN, SEARCH_SAMPLE_PER_K * k_hi))
    sub = np.sort(rng.choice(m, size, replace=False)) if size < m else np.arange(m)
    sxy, sw = xy[sub], w[sub]
    init_n = min(size, max(INIT_SAMPLE_PER_K * k_hi, 2 * k_hi))
    init_idx = np.sort(rng.choice(size, init_n, replace=False)) if init_n < size else np.arange(size)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        seeds, _ = kmeans_plusplus(sxy[init_idx], k_hi, sample_weight=sw[init_idx],
                                   random_state=int(rng.integers(2**31 - 1)))
    perm = rng.permutation(size)
    cols = np.sort(perm[:min(size, max(SILHOUETTE_COLS_MIN, SILHOUETTE_COLS_PER_K * k_hi))])
    n_rows = min(len(cols), max(SILHOUETTE_ROWS_MIN, SILHOUETTE_ROWS_PER_K * k_hi))
    rows = np.sort(rng.permutation(len(cols))[:n_rows])
    sil = _NeighbourSilhouette(sxy[cols], rows)
    scores: dict[int, float] = {}
    best = None
    for kk in range(k_lo, k_hi + 1):
        labels, centers, _ = _lloyd(sxy, sw, seeds[:kk], SEARCH_MAX_ITER)
        if len(np.unique(labels)) < kk:
            continue
        score = sil.score(labels[cols]) if kk > 1 else None
        if score is None:
            best = (0.0, kk, centers)
            break
        scores[kk] = score
        if best is None or score > best[0] + 1e-12:
            best = (score, kk, centers)
    if best is None:
        raise InfeasibleError(f"targets collapse to fewer than {k_lo} distinct places, one per vehicle "
                              "(duplicate coordinates?)")
    _, kk, centers = best
    labels, centers, _ = _lloyd(xy, w, centers, FULL_MAX_ITER)
    score = None
    if kk > 1:
        score = scores[kk] = sil.score(labels[sub][cols])
    if k is not None:
        scores = {kk: score} if score is not None else {}
    return _finish(labels, centers, kk, score, scores, xy, w)


def _cluster(targets: LocalTargets, *, n_vehicles: int, k: int | None, k_max: int | None,
             seed: int) -> Clusters:
    xy = targets.xy_enu_m
    m = len(xy)
    if m < n_vehicles:
        raise InfeasibleError(f"{m} target{'' if m == 1 else 's'} for {n_vehicles} vehicles: need at least one "
                              "target per vehicle")
    if k is not None:
        if k < 1:
            raise InputError(f"--clusters must be >= 1, got {k}")
        if k > m:
            raise InputError(f"--clusters {k} is more than the {m} target{'' if m == 1 else 's'}")
        labels, centers, _ = _kmeans(xy, targets.weight, k, seed)
        score = _silhouette(xy, labels, seed) if 1 < k < m else None
        return _finish(labels, centers, k, score, {k: score} if score is not None else {}, xy, targets.weight)
    k_lo = max(2, n_vehicles)
    k_hi = min(m - 1, k_max if k_max is not None else k_lo + DEFAULT_K_SPAN)
    if k_lo > k_hi:
        # Too few targets for a silhouette search: one cluster per vehicle.
        k_fixed = min(max(1, n_vehicles), m)
        labels, centers, _ = _kmeans(xy, targets.weight, k_fixed, seed)
        return _finish(labels, centers, k_fixed, None, {}, xy, targets.weight)
    best = None
    scores: dict[int, float] = {}
    sil = _Silhouette(xy, seed)
    # The search uses SEARCH_N_INIT starts per K (the scores it ranks are stable at that),
    # then the chosen K is fitted again with the full number of starts and the better of the
    # two partitions (lower inertia) is kept and re-scored.
    for kk in range(k_lo, k_hi + 1):
        labels, centers, inertia = _kmeans(xy, targets.weight, kk, seed, n_init=SEARCH_N_INIT)
        if len(np.unique(labels)) < kk:
            continue  # degenerate (duplicate points): K-means could not fill kk clusters
        score = sil.score(labels)
        scores[kk] = score
        if best is None or score > best[0] + 1e-12:
            best = (score, kk, labels, centers, inertia)
    if best is None:
        raise InfeasibleError(f"targets collapse to fewer than {k_lo} distinct places, one per vehicle "
                              "(duplicate coordinates?)")
    score, kk, labels, centers, inertia = best
    labels2, centers2, inertia2 = _kmeans(xy, targets.weight, kk, seed)
    if inertia2 < inertia * (1 - 1e-9) and len(np.unique(labels2)) == kk:
        labels, centers = labels2, centers2
        score = scores[kk] = sil.score(labels)
    return _finish(labels, centers, kk, score, scores, xy, targets.weight)


def _finish(labels, centers, k, score, scores, xy, weight) -> Clusters:
    # Relabel clusters by descending size, then by centre position, so that labels do not
    # depend on K-means' internal order (stable output for the same inputs and seed).
    sizes = np.bincount(labels, minlength=k)
    order = sorted(range(k), key=lambda j: (-sizes[j], round(float(centers[j][0]), 6),
                                            round(float(centers[j][1]), 6)))
    remap = np.empty(k, dtype=int)
    remap[order] = np.arange(k)
    labels = remap[labels]
    if sizes.min() == 0:
        raise InfeasibleError(f"targets collapse to {int((sizes > 0).sum())} distinct places, fewer than the "
                              f"{k} clusters asked for (duplicate coordinates?)")
    # Centres as the weighted means of the final labels: K-means' own centres can differ in
    # the last bit between runs (vectorised reductions), these cannot.
    if len(xy) * k < LARGE_WORK:
        centers = np.array([np.average(xy[labels == j], axis=0, weights=weight[labels == j])
                            for j in range(k)])
    else:
        # the same means, without a pass over every target per cluster
        order = np.argsort(labels, kind="stable")
        bounds = np.concatenate(([0], np.cumsum(np.bincount(labels, minlength=k))))
        centers = np.array([np.average(xy[order[bounds[j]:bounds[j + 1]]], axis=0,
                                       weights=weight[order[bounds[j]:bounds[j + 1]]]) for j in range(k)])
    return Clusters(labels=labels, centers_enu_m=centers, k=k,
                    silhouette=score, silhouette_by_k=dict(sorted(scores.items())))
