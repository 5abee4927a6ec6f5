"""Importing only what a command uses: the start-up of a CLI process.

Two tools, for the CLI process (a library user's process keeps Python's ordinary imports):

* ``defer("scipy.stats")`` puts a module in place that runs its code on the first attribute
  anybody reads that it does not have (``import scipy.stats`` alone reads none):
  scikit-learn imports ``scipy.stats`` at start-up and never uses it for K-means.
* ``import_leaf("sklearn.cluster._kmeans")`` imports that module with the packages above it
  deferred (``sklearn.cluster``'s ``__init__`` imports every clustering algorithm,
  ``sklearn.metrics``'s every metric): a package's ``__init__`` runs the first time somebody
  reads a name it lacks, e.g. ``from sklearn.cluster import DBSCAN``; its submodules are its
  attributes from the start, as after an ordinary import.

Both change when code runs, never what it computes: a deferred module is the real module once
touched (the same object, its code run in it), and a leaf is the module an ordinary import
would give.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import threading
import types

__all__ = ["import_leaf", "defer", "is_deferred", "limit_threads"]

_LOCK = threading.RLock()


class _Deferred(types.ModuleType):
    """A module whose code runs on the first read of an attribute it does not have yet."""

    def __getattr__(self, attr: str):
        with _LOCK:
            if type(self) is _Deferred:
                self.__class__ = types.ModuleType
                try:
                    self.__spec__.loader.exec_module(self)
                except BaseException:
                    sys.modules.pop(self.__name__, None)
                    raise
        return getattr(self, attr)


def defer(name: str, **ready: object) -> None:
    """Make ``name`` load on first use (nothing happens when it is already imported or absent).
    ``ready`` are attributes it has from the start, without loading: names that the module
    itself takes from one of its submodules, imported with ``import_leaf`` (its code, once it
    runs, binds the same objects). ``ready`` is added to a module deferred earlier."""
    with _LOCK:
        if name in sys.modules:
            mod = sys.modules[name]
            if type(mod) is _Deferred:
                mod.__dict__.update(ready)
            return
        parent, _, child = name.rpartition(".")
        if parent and parent not in sys.modules:
            importlib.import_module(parent)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return
        mod = _Deferred(name)
        mod.__spec__ = spec
        mod.__loader__ = spec.loader
        mod.__file__ = spec.origin
        if spec.submodule_search_locations is not None:
            mod.__path__ = list(spec.submodule_search_locations)
            mod.__package__ = name
        else:
            mod.__package__ = parent
        mod.__dict__.update(ready)
        sys.modules[name] = mod
        if parent:
            setattr(sys.modules[parent], child, mod)


def is_deferred(name: str) -> bool:
    """``name`` is in place but its code has not run yet."""
    return type(sys.modules.get(name)) is _Deferred


def import_leaf(name: str, *, skip: tuple[str, ...] = ()) -> types.ModuleType:
    """Import ``name`` with its parent package, and the packages in ``skip`` (packages its
    import chain goes through), deferred where they are not imported yet: their ``__init__``
    runs only when something reads a name the package does not have (see the module doc)."""
    with _LOCK:
        parent = name.rpartition(".")[0]
        # outermost first: a package's spec is found through its parent
        for pkg in sorted({parent, *skip} - {""}, key=lambda p: p.count(".")):
            defer(pkg)
        return importlib.import_module(name)


_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                     "BLIS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


def limit_threads(environ=None) -> int:
    """Size the numeric libraries' thread pools to the cores nobody else is using, before numpy
    loads: the cores this process may run on minus the 1-minute load average, at least one.
    Variables the user has set are left alone. Returns the size chosen.

    The pools spin while they wait for work: on a machine whose cores are busy, their threads
    take the CPU from the one thread that has the work (a plan then takes 2-3x the time of one
    thread). Where the work is parallel it runs in processes (the match pool), not in threads.
    """
    import os

    env = os.environ if environ is None else environ
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    try:
        busy = os.getloadavg()[0]
    except (AttributeError, OSError):
        busy = 0.0
    n = max(1, min(cores, int(cores - busy + 0.5)))
    for var in _THREAD_VARIABLES:
        env.setdefault(var, str(n))
    return n

def lean_plan_imports() -> None:
    """Import what a plan uses and skip what it does not (this module's ``defer`` and ``import_leaf``): K-means
    without the rest of sklearn.cluster, sklearn.metrics and sklearn.preprocessing, POT's exact
    solver without the rest of POT (which imports all of sklearn.cluster and scipy.stats),
    scipy.optimize's assignment solver without the rest of scipy.optimize, scipy.stats left
    unloaded unless something reads it. Halves the imports of a demo plan; a package skipped
    here runs its ``__init__`` as soon as anything needs a name of it. The libraries' private
    modules are named here only, by string: a step that does not fit the installed version
    (ImportError) is skipped, and its modules then import as usual."""
    def step(fn) -> None:
        try:
            fn()
        except ImportError:
            pass

    def optimize() -> None:
        lsap = import_leaf("scipy.optimize._lsap")
        defer("scipy.optimize", linear_sum_assignment=lsap.linear_sum_assignment)

    def preprocessing() -> None:
        # sklearn.metrics.pairwise takes only ``normalize`` from sklearn.preprocessing
        data = import_leaf("sklearn.preprocessing._data")
        defer("sklearn.preprocessing", normalize=data.normalize)

    step(optimize)
    step(lambda: defer("scipy.stats"))
    step(preprocessing)
    def kmeans() -> None:
        km = import_leaf("sklearn.cluster._kmeans", skip=("sklearn.metrics",))
        defer("sklearn.cluster", KMeans=km.KMeans, kmeans_plusplus=km.kmeans_plusplus)

    step(kmeans)
    step(lambda: import_leaf("ot.lp.emd_wrap", skip=("ot",)))
