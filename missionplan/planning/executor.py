"""Where the match work runs: this process, a local fork process pool, or a Dask cluster.

One executor for every caller of the matcher (``matching.match_matrix`` and the swarm layer,
``swarm.match_fleet``). An executor holds *shared* values (the samplers of the sensor models,
their screening coresets: sent to each worker once) and maps a task function over tasks::

    with open_executor({"samplers": samplers}, workers=pool_size(workers, work)) as ex:
        results = ex.map(fn, "samplers", [(args...), ...])   # fn(shared["samplers"], *args)

``fn`` must be a module-level function (it is pickled by reference); results come back in the
order of the tasks. The pool starts only when the work pays for it (``pool_size``: from
``POOL_MIN_WORK`` vehicles x targets, smaller runs are faster in one process than a pool costs
to start) and uses fork where the platform has it. With ``dask`` (an address such as
``tcp://host:8786``, or a ``distributed.Client``) the shared values are scattered to every
worker once and each task is submitted on its own; ``distributed`` is imported only then.
Results depend only on the tasks' inputs, so the plan is the same on any executor and any
number of workers.
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading
from typing import Any, Callable

import numpy as np

from ..errors import InputError, MissionPlanError

#: Use a process pool only when vehicles x targets reaches this.
POOL_MIN_WORK = 40_000
#: Tasks made per worker, so that uneven tasks still keep every worker busy.
TASKS_PER_WORKER = 4
DASK_CONNECT_TIMEOUT_S = 10


def resolve_workers(workers: int | None) -> int:
    """``workers`` as a count: None is every core; below 1 is an input error."""
    n = (os.cpu_count() or 1) if workers is None else int(workers)
    if n < 1:
        raise InputError(f"workers: must be >= 1, got {n}")
    return n


def pool_size(workers: int, work: int, cap: int | None = None) -> int:
    """Processes for ``work`` (vehicles x targets): 1 (this process) below ``POOL_MIN_WORK``,
    else ``workers``, at most ``cap`` (e.g. the number of pairs) when given."""
    if work < POOL_MIN_WORK or workers < 2:
        return 1
    return workers if cap is None else max(1, min(workers, cap))


def task_count(workers: int) -> int:
    """How many tasks to cut the work into for ``workers`` workers."""
    return 1 if workers == 1 else TASKS_PER_WORKER * workers


def chunks(sizes: np.ndarray, n_tasks: int) -> list[list[int]]:
    """Contiguous runs of indices with about equal total ``sizes``."""
    n_tasks = max(1, min(n_tasks, len(sizes)))
    if n_tasks == 1:
        return [list(range(len(sizes)))]
    cum = np.cumsum(sizes, dtype=np.float64)
    cuts = np.searchsorted(cum, cum[-1] * np.arange(1, n_tasks) / n_tasks, side="left") + 1
    bounds = np.unique(np.concatenate(([0], np.clip(cuts, 1, len(sizes)), [len(sizes)])))
    return [list(range(a, b)) for a, b in zip(bounds[:-1], bounds[1:])]


def open_executor(shared: dict[str, Any], *, workers: int = 1, dask=None) -> "Local | Dask":
    """A Dask executor when ``dask`` is given, else a local one with ``workers`` processes
    (1: this process)."""
    return Dask(shared, dask) if dask is not None else Local(shared, workers)


# --------------------------------------------------------------------------- local


_SHARED: dict = {}


def _init_shared(shared: dict) -> None:
    _SHARED.clear()
    _SHARED.update(shared)


def _pool_call(job):
    fn, name, args = job
    return fn(_SHARED[name], *args)


class Local:
    """Runs tasks in this process (``workers`` 1), or in a fork process pool holding the
    shared values (started at the first ``map``)."""

    def __init__(self, shared: dict[str, Any], workers: int = 1):
        self.shared = shared
        self.workers = max(1, int(workers))
        self.kind = "pool" if self.workers > 1 else "single"
        self._pool = None

    def map(self, fn: Callable, name: str, tasks: list) -> list:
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

    def __enter__(self) -> "Local":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- dask


def _dask_call(fn, shared_value, args):
    with _ALLOCATOR.plain():
        return fn(shared_value, *args)


class Dask:
    """Runs tasks on a Dask distributed cluster; shared values are scattered once."""

    def __init__(self, shared: dict[str, Any], address):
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

    def map(self, fn: Callable, name: str, tasks: list) -> list:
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

    def __enter__(self) -> "Dask":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- Dask workers' allocator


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
