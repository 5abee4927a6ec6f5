"""The match work on a Dask distributed cluster gives the same plan as the local pool."""

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from missionplan.planning import executor, swarm
from missionplan.errors import InputError  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as c:
        yield c


def targets_for(seed, k, n):
    from missionplan import geo
    from missionplan.demo import DEMO_ORIGIN
    from missionplan.types import Targets

    rng = np.random.default_rng(seed)
    xy = np.vstack([rng.normal(0, 1, (n, 2)) * rng.uniform(8, 25, 2) + [350.0 * (j % 5), 350.0 * (j // 5)]
                    for j in range(k)])
    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, xy)
    return Targets(lat, lon, np.ones(len(lat)), tuple(map(str, range(len(lat)))), "t.csv")


MODELS = [(15, -40), (30, -40), (45, -50), ("ear", 60)]


def comparable(plan):
    return {k: v for k, v in plan.items() if k != "timings_s"}


@pytest.mark.slow
def test_plan_on_dask_equals_local_plan(cluster, mixed_fleet):
    from missionplan.planning.pipeline import plan

    t = targets_for(0, 10, 150)
    f = mixed_fleet(MODELS, name="d")       # no duplicates: the pool path is match_matrix
    local = plan(t, f, seed=5, workers=2, objective="emd")
    remote = plan(t, f, seed=5, workers=2, objective="emd", dask=cluster.scheduler_address)
    assert remote.swarm.executor == "dask" and remote.swarm.workers == 2
    assert local.swarm.executor == "local"
    assert np.array_equal(local.matrix.costs, remote.matrix.costs)
    assert comparable(local.plan) == comparable(remote.plan)


@pytest.mark.slow
def test_screened_duplicates_on_dask_equal_the_pool(cluster, mixed_fleet):
    from distributed import Client

    f = mixed_fleet([MODELS[i % len(MODELS)] for i in range(12)], name="d")
    rng = np.random.default_rng(1)
    clusters = [rng.normal(0, 1, (int(rng.integers(750, 1000)), 2)) * rng.uniform(8, 25, 2) for _ in range(14)]
    sensors = [v.sensor for v in f.vehicles]
    pool, rp = swarm.match_fleet(sensors, clusters, seed=2, workers=2, screen=True)
    with Client(cluster.scheduler_address, set_as_default=False) as client:
        remote, rd = swarm.match_fleet(sensors, clusters, seed=2, dask=client, screen=True)
        assert client.status == "running"        # a client we were given is left open
    assert rp.executor == "pool" and rd.executor == "dask"
    assert rd.solved == rp.solved and rd.rounds == rp.rounds
    assert np.array_equal(pool.costs, remote.costs)
    assert [m.method for row in pool.matches for m in row] == [m.method for row in remote.matches for m in row]
    assert rd.task_bytes and all(b > 0 for b in rd.task_bytes)


@pytest.mark.slow
def test_detections_plan_on_dask_equals_the_pool(cluster, mixed_fleet):
    """The detections search's candidate and window tasks on Dask: the plan of the pool."""
    from missionplan.planning.pipeline import plan

    t = targets_for(3, 10, 400)
    f = mixed_fleet([MODELS[i % len(MODELS)] for i in range(12)], name="d")
    local = plan(t, f, seed=1, workers=2, objective="detections")
    remote = plan(t, f, seed=1, workers=2, objective="detections", dask=cluster.scheduler_address)
    assert local.detections.search.executor == "pool"
    assert remote.detections.search.executor == "dask"
    assert [(p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in local.deployment.poses] == \
        [(p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in remote.deployment.poses]
    drop = ("executor",)
    assert {k: v for k, v in local.plan["detections_search"].items() if k not in drop} == \
        {k: v for k, v in remote.plan["detections_search"].items() if k not in drop}


@pytest.mark.slow
def test_unreachable_scheduler_is_one_line_input_error(monkeypatch, mixed_fleet):
    import socket

    monkeypatch.setattr(executor, "DASK_CONNECT_TIMEOUT_S", 2)
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                   # nothing listens there now
    f = mixed_fleet([MODELS[i % len(MODELS)] for i in range(2)], name="d")
    with pytest.raises(InputError, match=rf"dask scheduler tcp://127.0.0.1:{port}: cannot connect") as err:
        swarm.match_fleet([v.sensor for v in f.vehicles], [np.zeros((3, 2)) + [[0, 0], [1, 0], [0, 1]]],
                          dask=f"tcp://127.0.0.1:{port}")
    # No half-made Client outlives the error (its late __del__ can block another Client's start).
    import gc

    assert err.value.__cause__ is None and err.value.__context__ is None
    assert not [o for o in gc.get_objects() if isinstance(o, distributed.Client) and o.status != "closed"]


def test_cli_start_up_imports_no_dask():
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    code = ("import sys; from missionplan import cli; p = cli.build_parser(); p.format_help(); "
            "p.parse_args(['plan', '--dask', 'tcp://127.0.0.1:8786']); "
            "import missionplan.planning.pipeline, missionplan.planning.swarm; "
            "print(','.join(m for m in ('dask', 'distributed') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(repo)), timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "", (r.stdout, r.stderr)


@pytest.mark.slow
def test_weighted_targets_screened_on_dask_equal_the_pool(cluster, mixed_fleet):
    f = mixed_fleet([MODELS[i % len(MODELS)] for i in range(8)], name="d")
    rng = np.random.default_rng(7)
    clusters = [rng.normal(0, 1, (int(rng.integers(900, 1200)), 2)) * rng.uniform(8, 25, 2) for _ in range(12)]
    weights = [rng.uniform(0.5, 3.0, len(c)) for c in clusters]
    sensors = [v.sensor for v in f.vehicles]
    pool, rp = swarm.match_fleet(sensors, clusters, weights, seed=4, workers=2, screen=True)
    remote, rd = swarm.match_fleet(sensors, clusters, weights, seed=4, dask=cluster.scheduler_address, screen=True)
    assert rp.executor == "pool" and rd.executor == "dask" and rp.solved == rd.solved
    assert np.array_equal(pool.costs, remote.costs)


def test_malformed_scheduler_address_is_one_line_input_error(mixed_fleet):
    f = mixed_fleet([MODELS[i % len(MODELS)] for i in range(2)], name="d")
    with pytest.raises(InputError, match=r"dask scheduler 'http://x:1': not a scheduler address"):
        swarm.match_fleet([v.sensor for v in f.vehicles], [np.zeros((3, 2)) + [[0, 0], [1, 0], [0, 1]]],
                          dask="http://x:1")


class _FakeLibc:
    def __init__(self):
        self.calls = []

    def mallopt(self, option, value):
        self.calls.append(("mallopt", option, value))
        return 1

    def malloc_trim(self, pad):
        self.calls.append(("malloc_trim", pad))
        return 1


def test_allocator_is_plain_while_tasks_run_and_dasks_again_when_idle(monkeypatch):
    import time

    fake = _FakeLibc()
    monkeypatch.setattr(executor, "_libc", lambda: fake)
    monkeypatch.setattr(executor, "ALLOCATOR_RESTORE_IDLE_S", 0.05)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    alloc = executor._Allocator()
    plain = [("mallopt", -3, 32 << 20), ("mallopt", -1, 64 << 20)]
    with alloc.plain():
        with alloc.plain():                      # two tasks at once: set once
            assert fake.calls == plain
    assert fake.calls == plain                   # not restored at once
    with alloc.plain():                          # the next round's task: nothing to redo
        pass
    assert fake.calls == plain
    deadline = time.monotonic() + 5
    while len(fake.calls) < 5 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert fake.calls == plain + [("mallopt", -3, 128 << 10), ("mallopt", -1, 65536), ("malloc_trim", 0)]
    with alloc.plain():                          # after the restore, set again
        pass
    assert fake.calls[5:] == plain


def test_allocator_leaves_a_process_without_the_variables_alone(monkeypatch):
    fake = _FakeLibc()
    monkeypatch.setattr(executor, "_libc", lambda: fake)
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    with executor._Allocator().plain():
        pass
    assert fake.calls == []


@pytest.mark.slow
def test_match_task_in_a_dask_worker_does_not_fault_its_arrays_in_afresh(cluster):
    if executor._libc() is None:
        pytest.skip("not glibc")
    from distributed import Client

    def faults(plain: bool) -> tuple[str | None, int]:
        import contextlib
        import os
        import resource
        import time

        import numpy

        from missionplan.planning import executor as sw

        deadline = time.monotonic() + 10        # earlier tests' tasks: wait for the restore
        while sw._ALLOCATOR._set and time.monotonic() < deadline:
            time.sleep(0.05)
        ctx = sw._ALLOCATOR.plain() if plain else contextlib.nullcontext()
        with ctx:
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            for _ in range(50):
                a = numpy.ones(1 << 17)              # 1 MiB (below a huge page), freed every turn
                del a
            after = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        return os.environ.get("MALLOC_TRIM_THRESHOLD_"), after - before

    with Client(cluster.scheduler_address, set_as_default=False) as client:
        env, bare = client.submit(faults, False, pure=False).result()
        _, plain = client.submit(faults, True, pure=False).result()
    assert env is not None                       # the premise: Dask's nanny sets it
    assert bare >= 50 * 200                      # every array faulted in again (256 pages of 4 KiB)
    assert plain < bare / 10
