"""Swarm-scale matching: one match per distinct sensor model and cluster, screened pairs, and
the match work on a local process pool or a Dask distributed cluster.

Drones that carry the same sensor at the same altitude and pitch have the same QoS density,
so they share their matches. ``sensor_key`` is the equality key (the model's class and its
``describe()`` record); model ``p`` is represented by the first vehicle ``rep[p]`` that
carries it, and its samples for cluster ``j`` are drawn with
``numpy.random.default_rng([seed, rep[p], j])``: a fleet without duplicates gets exactly the
samples, matches and plan of ``matching.match_matrix``, and a duplicate shares the match of
the first vehicle of its model, whatever its position in the fleet.

Screening (``SCREEN_MIN_PAIRS`` or more model x cluster pairs): every pair is first solved
on ``SCREEN_CELLS``-cell equal-mass coresets of the model's density (``SCREEN_SAMPLES``
seeded samples, stream ``[seed, rep[p], SCREEN_STREAM]``) and of the cluster: about 0.3 ms
against 10 ms for a full solve of a thousand targets, and within -9 % / +14 % of the
matcher's cost for 90 % of the pairs (median 0.998; measured at 1M targets). The assignment
of this estimate is solved as a transportation problem (models with as many vehicles as
carry them, clusters of one) whose dual prices give each pair's reduced cost; only pairs
whose reduced cost is within ``SCREEN_MARGIN`` of their estimate can enter the assignment
when the estimates err, and only those are solved with the matcher. The matrix then holds
exact (matcher) costs for solved pairs and estimates for the others; while the assignment
of that matrix uses an unsolved pair, the pair is solved and the assignment repeated, so
the plan's assignment uses matcher costs only. ``bench/bench_swarm.py`` measures the loss
against solving every pair.

Executors (``missionplan.planning.executor``, the one ``matching.match_matrix`` uses too).
Pairs run in tasks of whole clusters (a cluster's targets are shipped once with the models
that need them): ``matching.solve_task`` for the matcher, ``_screen_task`` (over
``matching.coreset_estimates``) for the screen. Locally a fork process pool (``workers``; the
pool starts only when the work pays for it), or with ``dask="tcp://host:8786"`` (or a
``distributed.Client``) on a Dask cluster: the sensor models are scattered to every worker
once; each task carries its clusters' target arrays (16 bytes per target, plus weights when
given), the method and the seed, and returns the ``Match`` records. Results depend only on
the task's inputs, so the plan is the same on any executor and any number of workers.
"""

from __future__ import annotations

import json
import pickle
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InfeasibleError, MissionPlanError
from ..types import Match, MatchMatrix
from .executor import chunks, open_executor, pool_size, resolve_workers, task_count
from .matching import (DEFAULT_SETTINGS, MatcherSettings, check_clusters, check_method,
                       coreset_estimates, match_matrix, sample_core, solve_task)

#: Screen when distinct models x clusters reaches this many pairs (below: solve every pair).
SCREEN_MIN_PAIRS = 1000
SCREEN_CELLS = 32
SCREEN_STARTS = 2
SCREEN_RTOL = 1e-3
SCREEN_SAMPLES = 4096
#: rng stream of the screening samples: ``[seed, rep, SCREEN_STREAM]`` (never a cluster index).
SCREEN_STREAM = 2**40
#: A pair is solved when its reduced cost is at most this fraction of its estimate.
SCREEN_MARGIN = 0.05
#: The assignment of the screened matrix switches to a sparse solve above this many entries.
DENSE_MAX_ENTRIES = 4_000_000


def sensor_key(sensor) -> str:
    """Equality key of a sensor model: same key, same QoS density (class + ``describe()``)."""
    cls = type(sensor)
    record = json.dumps(sensor.describe(), sort_keys=True, separators=(",", ":"), default=repr)
    return f"{cls.__module__}.{cls.__qualname__}:{record}"


@dataclass(frozen=True)
class Models:
    """Distinct sensor models of a fleet."""

    reps: tuple[int, ...]        # model -> first vehicle carrying it (its rng stream)
    model_of: tuple[int, ...]    # vehicle -> model
    counts: tuple[int, ...]      # model -> vehicles carrying it


def distinct_models(sensors: Sequence) -> Models:
    index: dict[str, int] = {}
    reps: list[int] = []
    model_of: list[int] = []
    for i, s in enumerate(sensors):
        key = sensor_key(s)
        if key not in index:
            index[key] = len(reps)
            reps.append(i)
        model_of.append(index[key])
    counts = np.bincount(model_of, minlength=len(reps))
    return Models(tuple(reps), tuple(model_of), tuple(int(c) for c in counts))


@dataclass
class SwarmReport:
    """What the match stage did (recorded in the plan and printed by the bench)."""

    vehicles: int
    models: int
    clusters: int
    pairs: int                   # models x clusters
    solved: int                  # pairs solved with the matcher
    screened: bool
    executor: str                # 'single' | 'pool' | 'dask'
    workers: int
    rounds: int = 0              # assignment rounds of the screened path
    tasks: int = 0
    task_bytes: list[int] = field(default_factory=list)     # pickled arguments per task
    task_s: list[float] = field(default_factory=list)       # time inside each solve task
    screen_task_s: list[float] = field(default_factory=list)
    screen_task_bytes: list[int] = field(default_factory=list)
    screen_s: float = 0.0
    solve_s: float = 0.0
    estimates: np.ndarray | None = field(default=None, repr=False)   # (models, clusters) screen costs
    pairs_assigned: list[tuple[int, int]] = field(default_factory=list)  # screened: (model, cluster) used

    def to_dict(self) -> dict[str, Any]:
        return {"vehicles": self.vehicles, "sensor_models": self.models, "clusters": self.clusters,
                "pairs": self.pairs, "solved": self.solved, "screened": self.screened,
                "executor": self.executor, "workers": self.workers, "rounds": self.rounds}


# --------------------------------------------------------------------------- screening task (run on workers)


def _screen_task(cores, items, settings=None):
    """Coreset estimate of every model on each cluster: [(j, cost (P,), heading (P,),
    translation (P, 2))], and the seconds spent."""
    t0 = time.perf_counter()
    out = []
    for j, t, w in items:
        cost, heading, shift = coreset_estimates(cores, t, w, cells=SCREEN_CELLS, starts=SCREEN_STARTS,
                                                 rtol=SCREEN_RTOL, settings=settings)
        out.append((j, cost, heading, shift))
    return out, time.perf_counter() - t0


# --------------------------------------------------------------------------- assignment


def transport_duals(costs: np.ndarray, counts: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Dual prices (u per model, v per cluster) of the model-level assignment of ``costs``.

    Models ``p`` supply ``counts[p]`` vehicles, clusters take one each; unequal totals are
    balanced by a zero-cost dummy. ``costs - u - v >= 0`` is each pair's reduced cost.
    """
    import ot

    p, k = costs.shape
    a = np.asarray(counts, dtype=np.float64)
    b = np.ones(k)
    c = costs
    n = a.sum()
    scale = float(np.abs(costs).max()) or 1.0
    if n < k:
        a = np.append(a, k - n)
        c = np.vstack([costs, np.zeros((1, k))])
    elif n > k:
        b = np.append(b, n - k)
        c = np.hstack([costs, np.zeros((p, 1))])
    _, log = ot.emd(a, b, np.ascontiguousarray(c / scale), numItermax=10_000_000, log=True)
    if int(log.get("result_code", 1)) != 1:
        raise MissionPlanError(f"screening assignment did not reach optimality ({log.get('warning')})")
    return log["u"][:p] * scale, log["v"][:k] * scale


def transport_pairs(costs: np.ndarray, counts: Sequence[int]) -> set[tuple[int, int]]:
    """(model, cluster) pairs of the optimal model-level assignment (as ``transport_duals``)."""
    import ot

    p, k = costs.shape
    a = np.asarray(counts, dtype=np.float64)
    b = np.ones(k)
    c = costs
    n = a.sum()
    if n < k:
        a, c = np.append(a, k - n), np.vstack([costs, np.zeros((1, k))])
    elif n > k:
        b, c = np.append(b, n - k), np.hstack([costs, np.zeros((p, 1))])
    scale = float(np.abs(costs).max()) or 1.0
    plan = ot.emd(a, b, np.ascontiguousarray(c / scale), numItermax=10_000_000)
    rows, cols = np.nonzero(plan[:p, :k] > 0.5)
    return {(int(r), int(q)) for r, q in zip(rows, cols)}


def assign_sparse(rows: np.ndarray, cols: np.ndarray, costs: np.ndarray,
                  shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Min-cost assignment over the given (row, col, cost) entries only (absent = forbidden).

    Every row (when rows <= cols) or every column is matched, as ``linear_sum_assignment``
    does on a dense matrix; returns (rows, cols) of the chosen entries, sorted by row.
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import min_weight_full_bipartite_matching

    # A constant shift keeps every entry > 0 (zeros would read as absent) and does not
    # change the optimum: every full matching has the same number of edges.
    shift = 1.0 - min(0.0, float(np.min(costs))) if costs.size else 1.0
    graph = csr_matrix((np.asarray(costs, dtype=np.float64) + shift, (rows, cols)), shape=shape)
    try:
        r, c = min_weight_full_bipartite_matching(graph)
    except ValueError as exc:
        raise InfeasibleError(f"no assignment over the {len(rows)} candidate pairs ({exc})") from exc
    r, c = np.asarray(r), np.asarray(c)
    order = np.argsort(r, kind="stable")
    return r[order], c[order]


def _assign_pairs(costs: np.ndarray, models: Models, allowed: np.ndarray | None) -> set[tuple[int, int]]:
    """(model, cluster) pairs used by the vehicle-level assignment of ``costs[model_of]``."""
    from scipy.optimize import linear_sum_assignment

    model_of = np.asarray(models.model_of)
    n, k = len(model_of), costs.shape[1]
    if allowed is None and n * k <= DENSE_MAX_ENTRIES:
        r, c = linear_sum_assignment(costs[model_of])
    else:
        mask = allowed[model_of]
        vr, vc = np.nonzero(mask)
        r, c = assign_sparse(vr, vc, costs[model_of[vr], vc], (n, k))
    return {(int(model_of[i]), int(j)) for i, j in zip(r, c)}


# --------------------------------------------------------------------------- the match stage


def match_fleet(sensors: Sequence, clusters_xy: Sequence, clusters_w=None, *, method: str = "auto",
                seed: int = 0, workers: int | None = None, dask=None, screen: bool | None = None,
                settings: MatcherSettings | None = None) -> tuple[MatchMatrix, SwarmReport]:
    """The N x K match matrix of a fleet, solving each distinct sensor model once per cluster.

    ``sensors[i]`` is vehicle ``i``'s ``sensors.SensorModel``; ``clusters_xy``/``clusters_w``
    as for ``matching.match_matrix``. ``screen`` None: screen from ``SCREEN_MIN_PAIRS``
    pairs. ``dask``: a scheduler address or a ``distributed.Client`` (None: local pool).
    ``settings``: the matcher's tuning (None: ``matching.DEFAULT_SETTINGS``).
    Vehicles of one model share the row objects of the matrix.
    """
    check_method(method)
    sensors = list(sensors)
    if not sensors:
        raise InfeasibleError("no vehicles to match")
    models = distinct_models(sensors)
    n_models, n_clu = len(models.reps), len(clusters_xy)
    do_screen = (n_models * n_clu >= SCREEN_MIN_PAIRS) if screen is None else bool(screen)
    workers = resolve_workers(workers)
    if dask is None and not do_screen and n_models == len(sensors):
        # No duplicates, nothing to screen: the plain matrix (the same plan as ever).
        t0 = time.perf_counter()
        mm = match_matrix([s.sample for s in sensors], clusters_xy, clusters_w, method=method,
                          seed=seed, workers=workers, settings=settings)
        report = SwarmReport(len(sensors), n_models, n_clu, n_models * n_clu, n_models * n_clu,
                             False, "local", workers, solve_s=time.perf_counter() - t0)
        return mm, report
    clusters, weights = check_clusters(clusters_xy, clusters_w)
    task_cfg = None if settings is None or settings == DEFAULT_SETTINGS else settings
    sizes = np.array([c.shape[0] for c in clusters])
    samplers = [sensors[r].sample for r in models.reps]
    shared: dict[str, Any] = {"samplers": samplers}
    cores = None
    if do_screen:
        cores = [sample_core(sensors[r].sample(SCREEN_SAMPLES,
                                               np.random.default_rng([int(seed), r, SCREEN_STREAM])),
                             SCREEN_CELLS)
                 for r in models.reps]
        shared["cores"] = cores
    runner = open_executor(shared, workers=pool_size(workers, n_models * int(sizes.sum())), dask=dask)
    report = SwarmReport(len(sensors), n_models, n_clu, n_models * n_clu, 0, do_screen,
                         runner.kind, runner.workers)
    solved: dict[tuple[int, int], Match] = {}

    def solve(pairs: set[tuple[int, int]]) -> None:
        by_cluster: dict[int, list[tuple[int, int]]] = {}
        for p, j in sorted(pairs):
            by_cluster.setdefault(j, []).append((p, models.reps[p]))
        js = sorted(by_cluster)
        if not js:
            return
        load = np.array([sizes[j] * len(by_cluster[j]) for j in js], dtype=np.float64)
        tasks = [([(j, clusters[j], weights[j], by_cluster[j]) for j in (js[q] for q in chunk)],
                  method, int(seed), task_cfg) for chunk in chunks(load, task_count(runner.workers))]
        report.task_bytes += [len(pickle.dumps(t, protocol=pickle.HIGHEST_PROTOCOL)) for t in tasks]
        t0 = time.perf_counter()
        for out, secs in runner.map(solve_task, "samplers", tasks):
            report.task_s.append(secs)
            for p, j, match in out:
                solved[(p, j)] = match
        report.solve_s += time.perf_counter() - t0
        report.tasks += len(tasks)

    try:
        if not do_screen:
            solve({(p, j) for p in range(n_models) for j in range(n_clu)})
            est = None
        else:
            t0 = time.perf_counter()
            tasks = [([(j, clusters[j], weights[j]) for j in chunk], task_cfg)
                     for chunk in chunks(sizes.astype(np.float64), task_count(runner.workers))]
            report.screen_task_bytes = [len(pickle.dumps(t, protocol=pickle.HIGHEST_PROTOCOL)) for t in tasks]
            est = np.empty((n_models, n_clu))
            heading = np.empty((n_models, n_clu))
            shift = np.empty((n_models, n_clu, 2))
            for out, secs in runner.map(_screen_task, "cores", tasks):
                report.screen_task_s.append(secs)
                for j, c, h, d in out:
                    est[:, j], heading[:, j], shift[:, j] = c, h, d
            report.screen_s = time.perf_counter() - t0
            report.estimates = est
            u, v = transport_duals(est, models.counts)
            reduced = est - u[:, None] - v[None, :]
            wanted = reduced <= SCREEN_MARGIN * np.abs(est) + 1e-9 * np.abs(est).max()
            solve({(int(p), int(j)) for p, j in zip(*np.nonzero(wanted))})
            # Repeat the assignment until it uses solved pairs only: the model-level
            # transportation problem while it finds unsolved pairs, then the vehicle-level
            # assignment the plan runs (dense), or the sparse one over solved pairs only.
            sparse = len(sensors) * n_clu > DENSE_MAX_ENTRIES
            while True:
                report.rounds += 1
                mixed = est.copy()
                allowed = np.zeros(est.shape, dtype=bool)
                for (p, j), match in solved.items():
                    mixed[p, j] = match.cost
                    allowed[p, j] = True
                if sparse:
                    report.pairs_assigned = sorted(_assign_pairs(mixed, models, allowed))
                    break
                missing = transport_pairs(mixed, models.counts) - solved.keys()
                if not missing:
                    used = _assign_pairs(mixed, models, None)
                    missing = used - solved.keys()
                    if not missing:
                        report.pairs_assigned = sorted(used)
                        break
                solve(missing)
    finally:
        runner.close()
    report.solved = len(solved)
    rows = []
    for p in range(n_models):
        row = []
        for j in range(n_clu):
            match = solved.get((p, j))
            if match is None:
                m = int(sizes[j])
                match = Match(float(est[p, j]), float(heading[p, j]), shift[p, j].copy(), "screened",
                              m, m, 0, False, SCREEN_STARTS)
            row.append(match)
        rows.append(tuple(row))
    model_costs = np.array([[mt.cost for mt in row] for row in rows])
    costs = model_costs[np.asarray(models.model_of)]
    matrix = MatchMatrix(costs, tuple(rows[p] for p in models.model_of))
    return matrix, report
