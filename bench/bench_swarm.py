"""Swarm scale: whole plans from 1k targets / 4 drones to 1M targets / 1,000 drones.

Every measurement runs in a fresh child process (so its peak memory is its own): the plan's
wall time after imports and target generation, its stages, the peak resident memory of the
planning process and of its largest pool worker, and the earth-mover objective (sum of C*
over the assignment) against the unscreened computation (every model x cluster pair solved)
on the same clusters. Fleets: the default fleet on the bundled demo targets, else ``N``
drones of 10 sensor models (cameras at 15-60 m and three pitches, one acoustic), 250 per
link; targets of ``N`` mixed-shape clusters on a 400 m grid; K by silhouette over N..N+8.

Then the match stage on a Dask ``LocalCluster`` (2 worker processes, 1 thread each) against
the local pool (2 processes) on the 100k / 100-drone case (default worker settings): same
plan, time ratio; and a
projection for 64 workers from the measured per-task times and bytes per task.

    python bench/bench_swarm.py [--quick] [--no-reference] [--case TARGETS DRONES]
                                [--objective emd|detections] [--dask-only]
                                [--dask-case TARGETS DRONES] [--dask-repeats N]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CASES = [(1_000, 4), (10_000, 20), (100_000, 100), (1_000_000, 1_000)]
DASK_CASE = (100_000, 100)
#: Whole plan() (deployment coverage and plan.json) up to this many targets (every case: the
#: coverage figures look at each vehicle's own targets through a k-d tree).
FULL_PLAN_MAX = 1_000_000
DASK_REPEATS = 3
LINK_SIZE = 250
#: For the projection: bandwidth from the client to the workers, and the scheduler's cost per task.
PROJECT_BANDWIDTH_B_S = 125e6        # 1 Gbit/s
PROJECT_TASK_OVERHEAD_S = 0.002


def swarm_fleet(n: int, n_models: int = 10):
    from bench.bench_plan import scale_fleet
    from missionplan.planning.fleet import fleet_to_dict, parse_fleet

    models = fleet_to_dict(scale_fleet(n_models))["vehicle"]
    vehicles = []
    for i in range(n):
        v = {k: val for k, val in models[i % n_models].items() if k != "autopilot"}
        v.update(name=f"d{i + 1}", sysid=i % LINK_SIZE + 1, link=f"link{i // LINK_SIZE + 1}")
        vehicles.append(v)
    return parse_fleet({"vehicle": vehicles}, f"<{n} drones, {n_models} models>")


def case_inputs(n_targets: int, n_drones: int):
    from bench.bench_plan import scale_targets
    from missionplan.demo import bundled_targets_path
    from missionplan.planning.fleet import default_fleet
    from missionplan.planning.targets import read_targets

    if n_drones == 4:
        return read_targets(str(bundled_targets_path())), default_fleet()
    return scale_targets(0, n_targets, n_drones), swarm_fleet(n_drones)


def child(spec: dict) -> dict:
    """The planning stages up to the assignment in this process (what ``plan()`` runs before
    deployment and plan.json: projection, clustering, match stage, assignment), and with
    ``full`` the whole ``plan()`` after it; returns the figures as a dict."""
    import numpy as np

    from missionplan.planning import swarm
    from missionplan.planning.assignment import assign
    from missionplan.planning.clustering import cluster_targets
    from missionplan.planning.pipeline import localise, plan

    import ot  # noqa: F401  - imports outside the timed part
    import scipy.optimize  # noqa: F401
    import sklearn.cluster  # noqa: F401

    targets, fleet = case_inputs(spec["targets"], spec["drones"])
    mode = spec["mode"]
    if mode == "unscreened":
        swarm.SCREEN_MIN_PAIRS = float("inf")
    cluster = None
    dask = None
    if mode == "dask":
        from distributed import LocalCluster


        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None)
        dask = cluster.scheduler_address
    first_match_s = None
    expected = None
    try:
        # With "repeat": 2 the figures are those of the second run in this process (on Dask:
        # workers that have imported the solvers, as on a cluster that has planned before).
        for _ in range(0 if spec.get("skip_stages") else int(spec.get("repeat", 1))):
            timings = {}
            t0 = time.perf_counter()
            local, _, _ = localise(targets, fleet)
            cl = cluster_targets(local, n_vehicles=len(fleet.vehicles), seed=0)
            timings["cluster"] = time.perf_counter() - t0
            t = time.perf_counter()
            order = np.argsort(cl.labels, kind="stable")
            bounds = np.concatenate(([0], np.cumsum(np.bincount(cl.labels, minlength=cl.k))))
            clusters_xy = [local.xy_enu_m[order[bounds[j]:bounds[j + 1]]] for j in range(cl.k)]
            matrix, rep = swarm.match_fleet([v.sensor for v in fleet.vehicles], clusters_xy, None,
                                            seed=0, workers=2, dask=dask)
            timings["match"] = time.perf_counter() - t
            t = time.perf_counter()
            assignment = assign(matrix.costs)
            timings["assign"] = time.perf_counter() - t
            wall = time.perf_counter() - t0
            if first_match_s is None:
                first_match_s = timings["match"]
        full_s = None
        if spec.get("full"):
            t = time.perf_counter()
            res = plan(targets, fleet, seed=0, objective=spec.get("objective", "emd"), workers=2, dask=dask)
            full_s = time.perf_counter() - t
            expected = res.deployment.expected_detections
            if res.objective == "emd" and not spec.get("skip_stages"):
                assert res.deployment.total_cost == assignment.total_cost
    finally:
        if cluster is not None:
            cluster.close()
    extra = {}
    if spec.get("full"):
        ph = hashlib.sha256()
        for p in res.deployment.poses:
            ph.update(np.array([p.x_enu_m, p.y_enu_m, p.heading_enu_rad]).tobytes())
        extra["plan_digest"] = ph.hexdigest()[:16]
        search = getattr(res.detections, "search", None)
        if search is not None:
            extra["search"] = {"upper_bound": search.upper_bound, "gap": search.gap,
                               "gap_text": f"{search.upper_bound:,.0f}, {100 * search.gap:.1f} %"}
        extra["timings_full"] = res.timings_s
    if spec.get("skip_stages"):
        return {"full_s": full_s, "expected_detections": expected, **extra,
                "self_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "child_mib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}
    h = hashlib.sha256(matrix.costs.tobytes())
    for i, j in sorted(assignment.cluster_of.items()):
        m = matrix.matches[i][j]
        h.update(np.array([i, j, m.heading_enu_rad, *m.translation_enu_m]).tobytes())
    used = [matrix.matches[i][j].method for i, j in assignment.cluster_of.items()]
    self_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {
        "wall_s": wall, "full_s": full_s, "expected_detections": expected, "timings": timings, "first_match_s": first_match_s,
        "k": cl.k, "models": rep.models,
        "assigned_screened": used.count("screened"),
        "pairs": rep.pairs, "solved": rep.solved, "screened": rep.screened, "rounds": rep.rounds,
        "executor": rep.executor, "tasks": rep.tasks, "task_s": rep.task_s,
        "screen_task_s": rep.screen_task_s, "task_bytes": rep.task_bytes,
        "screen_task_bytes": rep.screen_task_bytes,
        "screen_s": rep.screen_s, "solve_s": rep.solve_s,
        "total_cost": assignment.total_cost, "digest": h.hexdigest()[:16],
        "self_mib": self_kib / 1024, "child_mib": kids_kib / 1024, **extra,
    }


def run_child(spec: dict) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(spec)],
                         env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"child {spec} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def print_table(title, header, rows):
    from bench.bench_matching import print_table as pt

    pt(title, header, rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the cases up to 100k targets")
    ap.add_argument("--no-reference", action="store_true", help="skip the unscreened 1M reference")
    ap.add_argument("--dask-only", action="store_true", help="only the Dask against pool table")
    ap.add_argument("--case", type=int, nargs=2, metavar=("TARGETS", "DRONES"),
                    help="only this case (with its unscreened reference unless --no-reference), no Dask table")
    ap.add_argument("--objective", choices=("emd", "detections"), default="emd",
                    help="objective of the whole plan() column (the columns before it are the emd stages)")
    ap.add_argument("--dask-case", type=int, nargs=2, metavar=("TARGETS", "DRONES"),
                    help=f"the case of the Dask table (default {DASK_CASE[0]} {DASK_CASE[1]})")
    ap.add_argument("--dask-repeats", type=int, default=DASK_REPEATS, metavar="N",
                    help=f"processes per executor in the Dask table (default {DASK_REPEATS})")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0
    cases = [] if args.dask_only else CASES[:3] if args.quick else CASES
    if args.case:
        cases = [tuple(args.case)]
    rows, results = [], {}
    for n_t, n_d in cases:
        r = run_child({"targets": n_t, "drones": n_d, "mode": "pool", "full": n_t <= FULL_PLAN_MAX,
                       "objective": args.objective})
        results[(n_t, n_d)] = r
        ref = None
        if r["screened"] and not (args.no_reference and n_t >= 1_000_000):
            ref = run_child({"targets": n_t, "drones": n_d, "mode": "unscreened"})
        if ref is not None:
            obj = f"{r['total_cost'] / ref['total_cost']:.4f} (ref {ref['wall_s']:.0f} s)"
        else:
            obj = "1 (nothing screened)" if not r["screened"] else "(reference not run)"
        ts = r["timings"]
        rows.append([f"{n_t:,}", f"{n_d:,}", str(r["models"]), str(r["k"]),
                     f"{r['solved']:,} / {r['pairs']:,}", f"{r['wall_s']:.1f}", f"{ts['cluster']:.1f}",
                     f"{ts['match']:.1f}", f"{ts['assign']:.2f}",
                     f"{r['self_mib']:.0f} / {r['child_mib']:.0f}", obj,
                     f"{r['full_s']:.1f}" if r["full_s"] is not None else "not run",
                     f"{r['expected_detections']:.1f}" if r["expected_detections"] is not None else "-"])
        print(f"  done {n_t} x {n_d}: {r['wall_s']:.1f} s", file=sys.stderr)
    if rows:
        print_table(f"Swarm plans up to the assignment (objective emd), {os.cpu_count()} cores, local pool of 2",
                    ["targets", "drones", "models", "K", "pairs solved / models x K", "to assignment s",
                     "cluster s", "match s", "assign s", "peak MiB (plan / worker)", "objective / unscreened",
                     f"whole plan() s ({args.objective})", "E[det] of that plan"], rows)
    if args.case:
        return 0

    # Dask against the pool on the same case.
    n_t, n_d = tuple(args.dask_case) if args.dask_case else DASK_CASE
    repeats = args.dask_repeats
    pools, dasks = [], []
    for _ in range(repeats):               # interleaved, so a busy spell hits both
        pools.append(run_child({"targets": n_t, "drones": n_d, "mode": "pool", "repeat": 2}))
        dasks.append(run_child({"targets": n_t, "drones": n_d, "mode": "dask", "repeat": 2}))
    pool = pools[0]
    pm = statistics.median(p["timings"]["match"] for p in pools)
    dm = statistics.median(d["timings"]["match"] for d in dasks)
    same = all(d["digest"] == pool["digest"] for d in dasks + pools)
    pf = statistics.median(p["first_match_s"] for p in pools)
    df = statistics.median(d["first_match_s"] for d in dasks)
    print_table(f"Match stage on {n_t:,} targets / {n_d} drones: Dask LocalCluster (2 worker processes) "
                f"vs local pool (2 processes); second plan in a process, median of {repeats} processes each",
                ["executor", "match s", "to assignment s", "tasks", "match ratio to pool", "same plan",
                 "first plan: match s (fresh workers)"],
                [["pool", f"{pm:.2f}", f"{statistics.median(p['wall_s'] for p in pools):.2f}",
                  str(pool["tasks"]), "1.00", "-", f"{pf:.2f}"],
                 ["dask", f"{dm:.2f}", f"{statistics.median(d['wall_s'] for d in dasks):.2f}",
                  str(dasks[0]["tasks"]), f"{dm / pm:.2f}", "yes" if same else "NO", f"{df:.2f}"]])

    big = results.get(CASES[-1]) or pool
    projection(big, (dm - pm) / max(dasks[0]["tasks"], 1))
    return 0


def projection(r: dict, overhead_measured: float) -> None:
    """Time on 64 workers from the measured task times and bytes (printed as a note)."""
    work_screen = sum(r["screen_task_s"])
    work_solve = sum(r["task_s"])
    n_tasks = len(r["task_s"]) + len(r["screen_task_s"])
    shipped = sum(r["task_bytes"]) + sum(r["screen_task_bytes"])
    serial = r["wall_s"] - r["screen_s"] - r["solve_s"]
    per_task = max(PROJECT_TASK_OVERHEAD_S, overhead_measured)
    w = 64
    # 64 workers want more tasks: 4 per worker, so the per-task figure is for that many.
    t64 = (serial + (work_screen + work_solve) / w + shipped / PROJECT_BANDWIDTH_B_S
           + per_task * (4 * w) * (1 + r["rounds"]) / w)
    print(f"\nProjection for {w} workers ({r['pairs']:,} pairs, {r['solved']:,} solved): measured work "
          f"{work_screen:.1f} s screening + {work_solve:.1f} s solving in {n_tasks} tasks "
          f"(median solve task {statistics.median(r['task_s']):.2f} s, "
          f"{shipped / max(n_tasks, 1) / 1e3:.0f} kB shipped per task, {shipped / 1e6:.1f} MB in all); "
          f"serial part (targets to clusters, screening inputs, assignment rounds) {serial:.1f} s; "
          f"Dask overhead {per_task * 1e3:.1f} ms per task (median Dask minus pool match time per task, "
          f"connection and scatter included, at least "
          f"{PROJECT_TASK_OVERHEAD_S * 1e3:.0f} ms); at {PROJECT_BANDWIDTH_B_S * 8 / 1e9:.0f} Gbit/s: "
          f"{4 * w} tasks per round over {1 + r['rounds']} rounds: about {t64:.0f} s, of which "
          f"{serial:.0f} s serial.")


if __name__ == "__main__":
    sys.exit(main())
