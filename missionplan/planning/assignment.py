"""Step 2b of the method: linear assignment of vehicles to clusters (problem (3)).

``costs`` is the rectangular N x K matrix of C*. With K >= N every vehicle gets its own
cluster and the clusters left over are reported as uncovered. With N > K the paper's
remark applies: pick the K vehicles whose assignment costs least and report the others
idle. Both cases are one call to ``scipy.optimize.linear_sum_assignment``, which solves the
rectangular problem exactly.
"""

from __future__ import annotations

import numpy as np

from ..errors import InfeasibleError
from ..types import Assignment


def assign(costs: np.ndarray) -> Assignment:
    from scipy.optimize import linear_sum_assignment

    c = np.asarray(costs, dtype=float)
    if c.ndim != 2 or c.shape[0] == 0 or c.shape[1] == 0:
        raise InfeasibleError(f"cost matrix must be N x K with N, K >= 1, got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        bad = np.argwhere(~np.isfinite(c))[0]
        raise InfeasibleError(f"cost of vehicle {bad[0]} on cluster {bad[1]} is not finite")
    rows, cols = linear_sum_assignment(c)
    cluster_of = {int(i): int(j) for i, j in zip(rows, cols)}
    idle = tuple(i for i in range(c.shape[0]) if i not in cluster_of)
    taken = set(cluster_of.values())
    uncovered = tuple(j for j in range(c.shape[1]) if j not in taken)
    total = float(c[rows, cols].sum())
    return Assignment(cluster_of=cluster_of, idle=idle, uncovered=uncovered, total_cost=total)
