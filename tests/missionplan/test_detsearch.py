"""The detections search: greedy over candidates, the bound, the starts, determinism, plan.json."""

import itertools
import json
import math

import numpy as np
import pytest

from missionplan import geo
from missionplan.demo import DEMO_ORIGIN
from missionplan.planning import detsearch, objective
from missionplan.planning.executor import Local
from missionplan.planning.fleet import DEFAULT_CAMERA, parse_fleet
from missionplan.planning.pipeline import plan, summary_lines
from missionplan.types import Targets


def fleet_of(altitudes, pitch_deg=-40.0):
    vehicles = [{"name": f"v{i + 1}", "sysid": i + 1, "altitude_m": float(a),
                 "camera": dict(DEFAULT_CAMERA, pitch_deg=pitch_deg)} for i, a in enumerate(altitudes)]
    return parse_fleet({"vehicle": vehicles}, "<test fleet>")


def targets_of(xy) -> Targets:
    xy = np.asarray(xy, dtype=float)
    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, xy)
    return Targets(lat_deg=lat, lon_deg=lon, weight=np.ones(len(xy)), ids=tuple(str(k) for k in range(len(xy))),
                   source="<test targets>")


def scene(seed=4):
    rng = np.random.default_rng(seed)
    return np.vstack([rng.normal(0, 40, (200, 2)), rng.normal(0, 25, (150, 2)) + [300, 200],
                      rng.uniform(-50, 50, (100, 2)) + [-300, 150]])


def random_candidates(seed, n_targets=40, n_cands=9, models=(0, 0, 1)):
    rng = np.random.default_rng(seed)
    model = np.array([models[k % len(models)] for k in range(n_cands)])
    lengths, idx, p = [], [], []
    for _ in range(n_cands):
        k = int(rng.integers(3, 12))
        cols = np.sort(rng.choice(n_targets, k, replace=False))
        lengths.append(k)
        idx.append(cols)
        p.append(rng.uniform(0.05, 0.95, k))
    return detsearch.Candidates(model, [(float(c), 0.0, 0.0) for c in range(n_cands)], np.array(lengths),
                                np.concatenate(idx), np.concatenate(p), n_targets)


class _State:
    """The fleet state over a candidate matrix (rows as poses)."""

    def __init__(self, cands, w, chosen):
        self.cands, self.w = cands, w
        self.log_miss = np.zeros(len(w))
        for c in chosen:
            idx, p = cands.row(c)
            self.log_miss[idx] += np.log1p(-p)

    def objective(self):
        return float(self.w @ -np.expm1(self.log_miss))


def coverage(cands, w, chosen):
    return _State(cands, w, chosen).objective()


@pytest.mark.parametrize("seed", range(6))
def test_the_bound_is_at_least_the_best_set_over_the_candidates(seed):
    """Brute force over every choice of one candidate per vehicle (the partition matroid):
    the bound at the greedy set is at least the optimum, and greedy is at least half of it."""
    cands = random_candidates(seed)
    w = np.random.default_rng(seed + 100).uniform(0.5, 2.0, 40)
    counts = {0: 2, 1: 1}
    picked = detsearch.lazy_greedy(cands, w, counts)
    assert sorted(int(cands.model[c]) for c in picked) == [0, 0, 1]
    rows0, rows1 = cands.rows_of[0], cands.rows_of[1]
    best = max(coverage(cands, w, [a, b, c]) for a, b in itertools.combinations_with_replacement(rows0, 2)
               for c in rows1)
    value = coverage(cands, w, picked)
    bound = detsearch.upper_bound(cands, _State(cands, w, picked), counts, w)
    assert value <= best + 1e-9
    assert bound >= best - 1e-9
    assert value >= 0.5 * best


@pytest.mark.parametrize("seed", range(4))
def test_lazy_greedy_is_greedy(seed):
    """The lazy picks are the plain greedy picks (each the largest marginal gain)."""
    cands = random_candidates(seed, n_cands=12)
    w = np.ones(40)
    counts = {0: 2, 1: 2}
    picked = detsearch.lazy_greedy(cands, w, counts)
    chosen, left = [], dict(counts)
    for _ in range(4):
        base = coverage(cands, w, chosen)
        gains = [(coverage(cands, w, chosen + [c]) - base, -c) for c in range(len(cands))
                 if left[int(cands.model[c])] > 0]
        g, c = max(gains)
        chosen.append(-c)
        left[int(cands.model[-c])] -= 1
    assert coverage(cands, w, picked) == pytest.approx(coverage(cands, w, chosen), rel=1e-12)


def inputs():
    xy = scene()
    fleet = fleet_of([15.0, 45.0, 30.0])
    emd = plan(targets_of(xy), fleet, seed=7, objective="emd", workers=1)
    sensors = [v.sensor for v in fleet.vehicles]
    index_of = {v.name: i for i, v in enumerate(fleet.vehicles)}
    start = {index_of[p.name]: (p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in emd.deployment.poses}
    return emd, sensors, start


def test_the_search_is_never_below_its_starts():
    emd, sensors, start = inputs()
    xy, cl = emd.local.xy_enu_m, emd.clusters
    rng = np.random.default_rng(3)
    # a second start: every vehicle moved and turned at random
    other = {i: (x + rng.normal(0, 30), y + rng.normal(0, 30), h + rng.normal(0, 1)) for i, (x, y, h) in start.items()}
    res = objective.maximise_detections(sensors, xy, None, start, starts=[other], labels=cl.labels, k=cl.k,
                                        centres_enu_m=cl.centers_enu_m, max_rounds=1)
    s = res.search
    e0 = objective.expected_detections(sensors, xy, None, start)
    e1 = objective.expected_detections(sensors, xy, None, other)
    assert s.start_objectives == pytest.approx([e0, e1])
    assert res.objective >= max(e0, e1, s.greedy_objective)
    assert res.objective == pytest.approx(objective.expected_detections(sensors, xy, None, res.poses))
    assert s.history == sorted(s.history)           # every round keeps or gains
    assert s.upper_bound >= res.objective and 0.0 <= s.gap < 1.0


def test_a_start_better_than_greedy_is_where_the_search_goes_on():
    """Given the search's own plan as a start, the search begins there and ends no lower."""
    emd, sensors, start = inputs()
    xy, cl = emd.local.xy_enu_m, emd.clusters
    first = objective.maximise_detections(sensors, xy, None, start, labels=cl.labels, k=cl.k,
                                          centres_enu_m=cl.centers_enu_m)
    again = objective.maximise_detections(sensors, xy, None, start, starts=[first.poses], labels=cl.labels,
                                          k=cl.k, centres_enu_m=cl.centers_enu_m)
    assert again.objective >= first.objective - 1e-9
    assert again.search.started_from == "start 1" or again.search.greedy_objective >= first.objective


def test_plan_json_and_summary_carry_the_bound_and_deterministic():
    xy = scene()
    fleet = fleet_of([15.0, 45.0])
    one = plan(targets_of(xy), fleet, seed=7, objective="detections", workers=1)
    two = plan(targets_of(xy), fleet, seed=7, objective="detections", workers=1)
    assert [(p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in one.deployment.poses] == \
        [(p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in two.deployment.poses]
    block = json.loads(json.dumps(one.plan))["detections_search"]
    assert block == {k: v for k, v in two.plan["detections_search"].items()}
    assert block["upper_bound"] >= block["value"] > 0.0
    assert block["gap"] == pytest.approx((block["upper_bound"] - block["value"]) / block["upper_bound"])
    assert block["value"] == pytest.approx(one.plan["coverage"]["weighted_expected_detections"], rel=1e-9)
    assert block["starts"][0] == pytest.approx(
        plan(targets_of(xy), fleet, seed=7, objective="emd", workers=1).deployment.expected_detections)
    line = [ln for ln in summary_lines(one) if ln.startswith("coverage: ")][0]
    assert f"at most {block['upper_bound']:.1f}" in line and f"gap {100 * block['gap']:.1f}%" in line
    emd = plan(targets_of(xy), fleet, seed=7, objective="emd", workers=1)
    assert "detections_search" not in emd.plan


def test_the_pool_gives_the_plan_of_one_process():
    """The candidate tasks and the windows on a 2-process pool: the same poses as in-process."""
    rng = np.random.default_rng(9)
    xy = np.vstack([rng.normal(0, 30, (6000, 2)) + [400 * (j % 4), 400 * (j // 4)] for j in range(8)])
    fleet = fleet_of([15.0, 30.0, 15.0, 45.0, 30.0, 15.0, 60.0, 30.0])
    sensors = [v.sensor for v in fleet.vehicles]
    start = {i: (400.0 * (i % 4), 400.0 * (i // 4) - 40.0, math.pi / 2) for i in range(len(sensors))}
    labels = np.repeat(np.arange(8), 6000)
    centres = np.array([[400.0 * (j % 4), 400.0 * (j // 4)] for j in range(8)])
    single = objective.maximise_detections(sensors, xy, None, start, labels=labels, k=8, centres_enu_m=centres,
                                           workers=1, max_rounds=1)
    pooled = objective.maximise_detections(sensors, xy, None, start, labels=labels, k=8, centres_enu_m=centres,
                                           workers=2, max_rounds=1)
    assert single.search.executor == "single" and pooled.search.executor == "pool"
    assert single.poses == pooled.poses
    assert single.objective == pooled.objective


def test_local_executor_runs_the_tasks_in_order():
    shared = {"det": {"vehicles": [], "xy": np.zeros((1, 2)), "w": np.ones(1)}}
    with Local(shared, 1) as ex:
        assert ex.map(detsearch.respond_task, "det", [([], {})]) == [[]]
