"""Swarm-scale matching: shared matches per sensor model, screening, sparse assignment."""

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from missionplan.planning import swarm
from missionplan.planning.matching import match_matrix


def clusters_of(seed, k, n=60):
    rng = np.random.default_rng(seed)
    out = []
    for j in range(k):
        sx, sy = rng.uniform(5, 25, 2)
        out.append(rng.normal(0, 1, (n + int(rng.integers(0, 30)), 2)) * [sx, sy] + [300.0 * j, 0.0])
    return out


def test_sensor_key_same_model_same_key(mixed_fleet):
    f = mixed_fleet([(30, -40), (30, -40), (45, -40), (30, -50), ("ear", 60), ("ear", 60), ("ear", 70)])
    keys = [swarm.sensor_key(v.sensor) for v in f.vehicles]
    assert keys[0] == keys[1] and keys[4] == keys[5]
    assert len(set(keys)) == 5
    m = swarm.distinct_models([v.sensor for v in f.vehicles])
    assert m.reps == (0, 2, 3, 4, 6) and m.model_of == (0, 0, 1, 2, 3, 3, 4) and m.counts == (2, 1, 1, 2, 1)


def test_duplicates_share_the_first_vehicles_match_and_others_are_unchanged(mixed_fleet):
    distinct = mixed_fleet([(30, -40), (15, -40), ("ear", 60)])
    dup = mixed_fleet([(30, -40), (15, -40), ("ear", 60), (15, -40), (30, -40)])
    cl = clusters_of(0, 4)
    ref = match_matrix([v.sensor.sample for v in distinct.vehicles], cl, seed=3, workers=1)
    mm, rep = swarm.match_fleet([v.sensor for v in dup.vehicles], cl, seed=3, workers=1)
    assert rep.models == 3 and rep.solved == 12 and not rep.screened
    for i in range(3):
        assert np.array_equal(mm.costs[i], ref.costs[i])
        for j in range(4):
            a, b = mm.matches[i][j], ref.matches[i][j]
            assert a.heading_enu_rad == b.heading_enu_rad and np.array_equal(a.translation_enu_m, b.translation_enu_m)
    assert mm.matches[3] is mm.matches[1] and mm.matches[4] is mm.matches[0]
    assert np.array_equal(mm.costs[3], mm.costs[1])
    again, _ = swarm.match_fleet([v.sensor for v in dup.vehicles], cl, seed=3, workers=1)
    assert np.array_equal(again.costs, mm.costs)


@pytest.mark.slow
def test_pool_and_single_process_agree(mixed_fleet):
    f = mixed_fleet([(30, -40), (15, -40), (30, -40), ("ear", 60)])
    cl = clusters_of(1, 8, n=1700)
    a, ra = swarm.match_fleet([v.sensor for v in f.vehicles], cl, seed=0, workers=1)
    b, rb = swarm.match_fleet([v.sensor for v in f.vehicles], cl, seed=0, workers=2)
    assert ra.executor == "single" and rb.executor == "pool"
    assert np.array_equal(a.costs, b.costs)


@pytest.mark.slow
def test_screening_assigns_only_solved_pairs_at_their_exact_cost(mixed_fleet):
    models = [(15, -40), (30, -40), (45, -40), (60, -40), (15, -60), (30, -60), ("ear", 50), ("ear", 90)]
    f = mixed_fleet([models[i % len(models)] for i in range(24)])
    cl = clusters_of(2, 26, n=80)
    sensors = [v.sensor for v in f.vehicles]
    full, _ = swarm.match_fleet(sensors, cl, seed=1, workers=1, screen=False)
    scr, rep = swarm.match_fleet(sensors, cl, seed=1, workers=1, screen=True)
    assert rep.screened and 0 < rep.solved < rep.pairs
    r, c = linear_sum_assignment(scr.costs)
    for i, j in zip(r, c):
        assert scr.matches[i][j].method != "screened"
        assert scr.costs[i, j] == full.costs[i, j]          # the same solve as unscreened
    r2, c2 = linear_sum_assignment(full.costs)
    loss = scr.costs[r, c].sum() / full.costs[r2, c2].sum()
    assert 1.0 <= loss <= 1.02
    unsolved = [m for row in scr.matches for m in row if m.method == "screened"]
    assert unsolved and all(np.isfinite(m.cost) and m.cost > 0 for m in unsolved)


def test_transport_duals_price_the_assignment():
    rng = np.random.default_rng(0)
    costs = rng.uniform(1, 10, (4, 11))
    counts = [3, 1, 2, 2]
    u, v = swarm.transport_duals(costs, counts)
    reduced = costs - u[:, None] - v[None, :]
    assert reduced.min() >= -1e-9
    expanded = np.repeat(costs, counts, axis=0)
    r, c = linear_sum_assignment(expanded)
    # LP duality: optimum = sum of supplies x prices (+ the dummy's, which is v-only)
    rows = np.repeat(np.arange(4), counts)
    assert np.allclose(reduced[rows[r], c], 0.0, atol=1e-9)


@pytest.mark.parametrize("shape", [(5, 9), (7, 7), (9, 4)])
def test_sparse_assignment_equals_dense(shape):
    rng = np.random.default_rng(sum(shape))
    dense = rng.uniform(-3, 10, shape)
    rows, cols = np.nonzero(np.ones(shape, dtype=bool))
    r, c = swarm.assign_sparse(rows, cols, dense[rows, cols], shape)
    r2, c2 = linear_sum_assignment(dense)
    assert dense[r, c].sum() == pytest.approx(dense[r2, c2].sum(), rel=1e-12)
    assert len(set(r.tolist())) == len(r) == min(shape) and len(set(c.tolist())) == len(c)


def test_sparse_assignment_never_uses_absent_pairs():
    dense = np.array([[1.0, 50.0, 2.0], [1.0, 3.0, 50.0]])
    allowed = np.array([[False, True, True], [True, True, False]])
    rows, cols = np.nonzero(allowed)
    r, c = swarm.assign_sparse(rows, cols, dense[rows, cols], dense.shape)
    assert list(zip(r.tolist(), c.tolist())) == [(0, 2), (1, 0)]


def test_plan_with_duplicate_vehicles_deploys_every_one(mixed_fleet):
    from missionplan import geo
    from missionplan.demo import DEMO_ORIGIN
    from missionplan.planning.pipeline import plan
    from missionplan.types import Targets

    f = mixed_fleet([(30, -40), (30, -40), (15, -40), (30, -40)])
    xy = np.vstack(clusters_of(4, 5))
    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, xy)
    t = Targets(lat, lon, np.ones(len(lat)), tuple(map(str, range(len(lat)))), "t.csv")
    a = plan(t, f, seed=2, workers=1, objective="emd")
    b = plan(t, f, seed=2, workers=1, objective="emd")
    assert a.swarm.models == 2 and len(a.deployment.poses) == 4
    assert len({p.cluster for p in a.deployment.poses}) == 4
    assert [(p.name, p.cluster, p.x_enu_m) for p in a.deployment.poses] == \
        [(p.name, p.cluster, p.x_enu_m) for p in b.deployment.poses]


def test_transport_pairs_solve_the_vehicle_assignment():
    rng = np.random.default_rng(5)
    for counts, k in (([3, 1, 2, 2], 11), ([4, 4], 6)):
        costs = rng.uniform(1, 10, (len(counts), k))
        pairs = swarm.transport_pairs(costs, counts)
        r, c = linear_sum_assignment(np.repeat(costs, counts, axis=0))
        assert sum(costs[p, j] for p, j in pairs) == pytest.approx(np.repeat(costs, counts, axis=0)[r, c].sum())
        per_model = np.bincount([p for p, _ in pairs], minlength=len(counts))
        assert np.all(per_model == (np.array(counts) if sum(counts) <= k else per_model))


@pytest.mark.slow
def test_sparse_rounds_assign_solved_pairs_only(monkeypatch, mixed_fleet):
    models = [(15, -40), (30, -40), (45, -40), (60, -40), (15, -60), ("ear", 50)]
    f = mixed_fleet([models[i % len(models)] for i in range(18)])
    cl = clusters_of(3, 20, n=70)
    sensors = [v.sensor for v in f.vehicles]
    dense, rd = swarm.match_fleet(sensors, cl, seed=0, workers=1, screen=True)
    monkeypatch.setattr(swarm, "DENSE_MAX_ENTRIES", 0)
    sparse, rs = swarm.match_fleet(sensors, cl, seed=0, workers=1, screen=True)
    assert rs.rounds == 1 and rs.solved <= rd.solved
    assert all(sparse.matches[rs_p][j].method != "screened"
               for rs_p, j in ((swarm.distinct_models(sensors).reps[p], j) for p, j in rs.pairs_assigned))
    counts = swarm.distinct_models(sensors).counts
    total = lambda mm, rep: sum(mm.costs[swarm.distinct_models(sensors).reps[p], j] for p, j in rep.pairs_assigned)
    assert len(rs.pairs_assigned) == sum(counts)
    assert total(dense, rd) <= total(sparse, rs) * (1 + 1e-12) <= total(dense, rd) * 1.02
