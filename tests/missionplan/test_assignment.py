import itertools

import numpy as np
import pytest

from missionplan.planning.assignment import assign
from missionplan.errors import InfeasibleError


def brute_force(c):
    n, k = c.shape
    best = None
    if n <= k:
        for cols in itertools.permutations(range(k), n):
            total = sum(c[i, j] for i, j in enumerate(cols))
            if best is None or total < best[0] - 1e-12:
                best = (total, dict(enumerate(cols)))
    else:
        for rows in itertools.permutations(range(n), k):
            total = sum(c[i, j] for j, i in enumerate(rows))
            if best is None or total < best[0] - 1e-12:
                best = (total, {i: j for j, i in enumerate(rows)})
    return best


@pytest.mark.parametrize("shape", [(1, 1), (2, 3), (3, 3), (3, 5), (4, 6), (5, 3), (6, 2)])
@pytest.mark.parametrize("seed", range(5))
def test_equals_brute_force(shape, seed):
    c = np.random.default_rng(seed).uniform(0, 100, shape)
    a = assign(c)
    total, _ = brute_force(c)
    assert a.total_cost == pytest.approx(total)
    n, k = shape
    assert len(a.cluster_of) == min(n, k)
    assert len(set(a.cluster_of.values())) == len(a.cluster_of)
    assert len(a.idle) == max(0, n - k) and len(a.uncovered) == max(0, k - n)
    assert set(a.idle).isdisjoint(a.cluster_of)


def test_more_vehicles_picks_best():
    c = np.array([[5.0, 5.0], [1.0, 9.0], [9.0, 1.0]])
    a = assign(c)
    assert a.cluster_of == {1: 0, 2: 1} and a.idle == (0,)


def test_non_finite_rejected():
    with pytest.raises(InfeasibleError, match="vehicle 0 on cluster 1"):
        assign(np.array([[1.0, np.nan]]))
