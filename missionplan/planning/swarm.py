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

Executors. Pairs run in tasks of whole clusters (a cluster's targets are shipped once with
the models that need them). Locally a fork process pool (``workers``; the pool starts only
when the work pays for it), or with ``dask="tcp://host:8786"`` (or a ``distributed.Client``)
on a Dask cluster: the sensor models are scattered to every worker once; each task carries
its clusters' target arrays (16 bytes per target, plus weights when given), the method and
the seed, and returns the ``Match`` records. Results depend only on the task's inputs, so
the plan is the same on any executor and any number of workers.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import pickle
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InfeasibleError, InputError, MissionPlanError
from ..types import Match, MatchMatrix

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
TASKS_PER_WORKER = 4
#: Run in a process pool only from this much work (pairs x targets), as ``match_matrix`` does.
POOL_MIN_WORK = 40_000
DASK_CONNECT_TIMEOUT_S = 10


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


# --------------------------------------------------------------------------- tasks (run on workers)


def _screen_task(cores, items):
    """Coreset estimate of every model on each cluster: [(j, cost (P,), heading (P,),
    translation (P, 2))], and the seconds spent."""
    from .matching import _cloud, _coreset, _refine, _rotation, _starts, _wrap

    t0 = time.perf_counter()
    out = []
    for j, t, w in items:
        b = _cloud(t, w)
        cb = _coreset(b, SCREEN_CELLS)
        m = t.shape[0]
        cost = np.empty(len(cores))
        heading = np.empty(len(cores))
        shift = np.empty((len(cores), 2))
        for p, ca in enumerate(cores):
            starts, _ = _starts(ca, cb, SCREEN_STARTS)
            best = min((_refine(ca, cb, th, rtol=SCREEN_RTOL) for th in starts),
                       key=lambda r: r.plan.value)
            cost[p] = m * best.plan.value
            heading[p] = _wrap(best.theta)
            shift[p] = b.mean - _rotation(best.theta) @ ca.mean
        out.append((j, cost, heading, shift))
    return out, time.perf_counter() - t0


def _solve_task(samplers, items, method, seed):
    """Matcher solves: items are (j, targets, weights, [(model, rep), ...]); returns
    [(model, j, Match)] and the seconds spent. The same calls as ``match_matrix`` makes."""
    from .matching import _cloud, _match, _method, _pair_samples

    t0 = time.perf_counter()
    out = []
    for j, t, w, wanted in items:
        b = _cloud(t, w)
        m = t.shape[0]
        for p, rep in wanted:
            s = _pair_samples(samplers[p], m, seed, rep, j)
            out.append((p, j, _match(s, b, t, w, _method(method, m, m))))
    return out, time.perf_counter() - t0


_SHARED: dict = {}


def _init_shared(shared: dict) -> None:
    _SHARED.clear()
    _SHARED.update(shared)


def _pool_call(job):
    fn, name, args = job
    return fn(_SHARED[name], *args)


def _dask_call(fn, shared_value, args):
    with _ALLOCATOR.plain():
        return fn(shared_value, *args)


#: glibc's own ceiling of its dynamic mmap threshold on 64-bit (``DEFAULT_MMAP_THRESHOLD_MAX``).
_GLIBC_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024
_GLIBC_MMAP_THRESHOLD_DEFAULT = 128 * 1024     # glibc's defaults (DEFAULT_MMAP_THRESHOLD_MIN,
_GLIBC_TRIM_THRESHOLD_DEFAULT = 128 * 1024     # DEFAULT_TRIM_THRESHOLD)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: A worker idle this long after its last match task gets its environment's allocator back.
ALLOCATOR_RESTORE_IDLE_S = 1.0


class _Allocator:
    """glibc's default allocator behaviour while match tasks run in a Dask worker.

    Dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536`` so that they give memory
    back to the system. Setting that variable also turns off glibc's dynamic mmap threshold,
    so every array above 128 KiB is mapped and unmapped afresh and its pages faulted in again:
    the solvers, which allocate such arrays in their inner loops, ran 29-37 % slower per task.
    While tasks run, the thresholds are those a plain process reaches (mmap from 32 MiB, trim
    from 64 MiB). Once the worker has run no match task for ``ALLOCATOR_RESTORE_IDLE_S``
    (between the rounds of one plan it stays set: restoring after every task made the next
    one fault its pages in again), the values of the environment come back and the heap is
    trimmed, so the worker's memory between plans is what Dask configured. A process without
    those variables, or without glibc, is left alone.
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._users = 0
        self._set = False
        self._timer: threading.Timer | None = None

    @contextlib.contextmanager
    def plain(self):
        trim_env = os.environ.get("MALLOC_TRIM_THRESHOLD_")
        mmap_env = os.environ.get("MALLOC_MMAP_THRESHOLD_")
        if (trim_env is None and mmap_env is None) or _libc() is None:
            yield
            return
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            if not self._set:
                _libc().mallopt(_M_MMAP_THRESHOLD, _GLIBC_MMAP_THRESHOLD_MAX)
                _libc().mallopt(_M_TRIM_THRESHOLD, 2 * _GLIBC_MMAP_THRESHOLD_MAX)
                self._set = True
            self._users += 1
        try:
            yield
        finally:
            with self._lock:
                self._users -= 1
                if self._users == 0:
                    self._timer = threading.Timer(ALLOCATOR_RESTORE_IDLE_S, self._restore,
                                                  (trim_env, mmap_env))
                    self._timer.daemon = True
                    self._timer.start()

    def _restore(self, trim_env: str | None, mmap_env: str | None) -> None:
        with self._lock:
            if self._users or not self._set:
                return
            libc = _libc()
            libc.mallopt(_M_MMAP_THRESHOLD, _int_or(mmap_env, _GLIBC_MMAP_THRESHOLD_DEFAULT))
            libc.mallopt(_M_TRIM_THRESHOLD, _int_or(trim_env, _GLIBC_TRIM_THRESHOLD_DEFAULT))
            libc.malloc_trim(0)
            self._set = False
            self._timer = None


_ALLOCATOR = _Allocator()


def _int_or(text: str | None, default: int) -> int:
    try:
        return int(text) if text is not None else default
    except ValueError:
        return default


@functools.lru_cache(maxsize=1)
def _libc():
    """glibc through ctypes, or None (another C library, or no ctypes)."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.malloc_trim.argtypes = (ctypes.c_size_t,)
        return libc
    except (ImportError, OSError, AttributeError):
        return None


# --------------------------------------------------------------------------- executors


class _Local:
    """Runs tasks in this process, or in a fork process pool holding the shared values."""

    def __init__(self, shared: dict, workers: int, pool: bool):
        self.shared = shared
        self.workers = workers if pool else 1
        self.kind = "pool" if pool and workers > 1 else "single"
        self._pool = None

    def map(self, fn, name: str, tasks: list) -> list:
        if self.kind == "single":
            return [fn(self.shared[name], *args) for args in tasks]
        if self._pool is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            methods = mp.get_all_start_methods()
            ctx = mp.get_context("fork" if "fork" in methods else None)
            self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_shared,
                                             initargs=(self.shared,))
        return list(self._pool.map(_pool_call, [(fn, name, args) for args in tasks]))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


class _Dask:
    """Runs tasks on a Dask distributed cluster; shared values are scattered once."""

    def __init__(self, shared: dict, address):
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - the extra is not installed
            raise InputError("--dask needs the 'distributed' package (pip install 'missionplan[dask]')") from exc
        self.kind = "dask"
        if isinstance(address, str):
            failure = None
            try:
                self.client = Client(address, timeout=DASK_CONNECT_TIMEOUT_S, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                failure = f"dask scheduler {address}: cannot connect ({exc})"
            except ValueError as exc:     # not an address distributed understands
                failure = (f"dask scheduler {address!r}: not a scheduler address, e.g. "
                           f"tcp://scheduler.example:8786 ({exc})")
            if failure is not None:
                # The half-made Client lives on in the exception's frames; finalise it now.
                # Collected later, at a random moment, its __del__ can block on distributed's
                # process-wide event-loop lock while another Client starts.
                import gc

                gc.collect()
                raise InputError(failure)
            self._own = True
        else:
            self.client, self._own = address, False
        self.workers = max(1, sum(self.client.nthreads().values()))
        self.shared = shared
        self._scattered: dict[str, Any] = {}

    def map(self, fn, name: str, tasks: list) -> list:
        if not self._scattered:
            # Every shared value in one round trip, each as one future (a list scattered bare
            # becomes a future per item, and every task would depend on each of them).
            names = list(self.shared)
            futures = self.client.scatter([self.shared[n] for n in names], broadcast=True)
            self._scattered = dict(zip(names, futures))
        futures = [self.client.submit(_dask_call, fn, self._scattered[name], args, pure=False)
                   for args in tasks]
        try:
            return self.client.gather(futures)
        except MissionPlanError:
            raise
        except Exception as exc:
            raise MissionPlanError(f"dask: a match task failed ({type(exc).__name__}: {exc})") from exc

    def close(self) -> None:
        if self._own:
            self.client.close()


def _chunks(sizes: np.ndarray, n_tasks: int) -> list[list[int]]:
    """Contiguous runs of indices with about equal total ``sizes``."""
    n_tasks = max(1, min(n_tasks, len(sizes)))
    if n_tasks == 1:
        return [list(range(len(sizes)))]
    cum = np.cumsum(sizes, dtype=np.float64)
    cuts = np.searchsorted(cum, cum[-1] * np.arange(1, n_tasks) / n_tasks, side="left") + 1
    bounds = np.unique(np.concatenate(([0], np.clip(cuts, 1, len(sizes)), [len(sizes)])))
    return [list(range(a, b)) for a, b in zip(bounds[:-1], bounds[1:])]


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


def _validate(clusters_xy, clusters_w):
    from .matching import _points, _weights

    clusters = [_points(c, f"cluster {j}") for j, c in enumerate(clusters_xy)]
    if not clusters:
        raise InfeasibleError("no clusters to match")
    if clusters_w is None:
        return clusters, [None] * len(clusters)
    clusters_w = list(clusters_w)
    if len(clusters_w) != len(clusters):
        raise InputError(f"clusters_w: {len(clusters_w)} weight arrays for {len(clusters)} clusters")
    return clusters, [_weights(w, c.shape[0], f"cluster {j} weights")
                      for j, (c, w) in enumerate(zip(clusters, clusters_w))]


def match_fleet(sensors: Sequence, clusters_xy: Sequence, clusters_w=None, *, method: str = "auto",
                seed: int = 0, workers: int | None = None, dask=None,
                screen: bool | None = None) -> tuple[MatchMatrix, SwarmReport]:
    """The N x K match matrix of a fleet, solving each distinct sensor model once per cluster.

    ``sensors[i]`` is vehicle ``i``'s ``sensors.SensorModel``; ``clusters_xy``/``clusters_w``
    as for ``matching.match_matrix``. ``screen`` None: screen from ``SCREEN_MIN_PAIRS``
    pairs. ``dask``: a scheduler address or a ``distributed.Client`` (None: local pool).
    Vehicles of one model share the row objects of the matrix.
    """
    from .matching import METHODS, match_matrix

    if method not in METHODS:
        raise InputError(f"matcher '{method}' is unknown; choose one of {', '.join(METHODS)}")
    sensors = list(sensors)
    if not sensors:
        raise InfeasibleError("no vehicles to match")
    models = distinct_models(sensors)
    n_models, n_clu = len(models.reps), len(clusters_xy)
    do_screen = (n_models * n_clu >= SCREEN_MIN_PAIRS) if screen is None else bool(screen)
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise InputError(f"workers: must be >= 1, got {workers}")
    if dask is None and not do_screen and n_models == len(sensors):
        # No duplicates, nothing to screen: the plain matrix (the same plan as ever).
        t0 = time.perf_counter()
        mm = match_matrix([s.sample for s in sensors], clusters_xy, clusters_w, method=method,
                          seed=seed, workers=workers)
        report = SwarmReport(len(sensors), n_models, n_clu, n_models * n_clu, n_models * n_clu,
                             False, "local", workers, solve_s=time.perf_counter() - t0)
        return mm, report
    clusters, weights = _validate(clusters_xy, clusters_w)
    sizes = np.array([c.shape[0] for c in clusters])
    samplers = [sensors[r].sample for r in models.reps]
    shared: dict[str, Any] = {"samplers": samplers}
    cores = None
    if do_screen:
        from .matching import _cloud, _coreset

        cores = []
        for r in models.reps:
            s = sensors[r].sample(SCREEN_SAMPLES, np.random.default_rng([int(seed), r, SCREEN_STREAM]))
            cores.append(_coreset(_cloud(np.asarray(s, dtype=np.float64), None), SCREEN_CELLS))
        shared["cores"] = cores
    work_all = n_models * int(sizes.sum())
    runner = (_Dask(shared, dask) if dask is not None
              else _Local(shared, workers, pool=work_all >= POOL_MIN_WORK and workers > 1))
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
        n_tasks = 1 if runner.workers == 1 else TASKS_PER_WORKER * runner.workers
        tasks = [([(j, clusters[j], weights[j], by_cluster[j]) for j in (js[q] for q in chunk)],
                  method, int(seed)) for chunk in _chunks(load, n_tasks)]
        report.task_bytes += [len(pickle.dumps(t, protocol=pickle.HIGHEST_PROTOCOL)) for t in tasks]
        t0 = time.perf_counter()
        for out, secs in runner.map(_solve_task, "samplers", tasks):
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
            n_tasks = 1 if runner.workers == 1 else TASKS_PER_WORKER * runner.workers
            tasks = [([(j, clusters[j], weights[j]) for j in chunk],)
                     for chunk in _chunks(sizes.astype(np.float64), n_tasks)]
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
