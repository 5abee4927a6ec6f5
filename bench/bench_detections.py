"""The detections search against plain local searches, its bound and gap, and its cost.

One run prints every table:

1. Quality, per seeded scenario: the expected detections E = sum_t w_t (1 - prod_i (1 - P_i(t)))
   of the ``detections`` plan against a plain local search on E -- scipy's Powell over every
   vehicle's (x, y, heading), on the same exact E -- started from the earth-mover plan's poses
   and from the paper matcher's poses (its ICP with the earth-mover assignment); the plan's
   reported upper bound and gap (the bound holds over the search's candidate poses); whether
   the plan is at least both local searches.
2. Time at the demo's size: the whole ``plan()`` with ``--objective detections`` against
   ``--objective emd`` (one core, interleaved, median of ``--repeats``; wall and CPU time).
3. With ``--big``: the detections plan of 1,000 drones over 10^6 targets (a fresh child process
   of ``bench_swarm``: 2 workers, the whole ``plan()``; its time and peak memory, plan process
   and largest pool worker). With ``--dask``: the detections plan of ``--dask-case`` on a Dask
   ``LocalCluster`` (2 workers) against the local pool: the same poses, the time ratio.

    python bench/bench_detections.py [--quick] [--repeats N] [--big] [--dask]
                                     [--dask-case TARGETS DRONES]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.bench_matching import print_table  # noqa: E402
from bench.bench_plan import scale_fleet, scale_targets  # noqa: E402
from missionplan.demo import bundled_targets_path  # noqa: E402
from missionplan.planning import objective  # noqa: E402
from missionplan.planning.fleet import default_fleet  # noqa: E402
from missionplan.planning.pipeline import plan  # noqa: E402
from missionplan.planning.targets import read_targets  # noqa: E402

HEADING_SCALE_M = 50.0        # Powell's variable for a heading: metres of arc at this radius
POWELL_MAXFEV = 6000


def scenarios(quick: bool):
    from bench.bench_swarm import case_inputs

    out = [("demo 1k, 4 cameras", lambda: (read_targets(str(bundled_targets_path())), default_fleet()), None),
           ("3k, K = 8, 6 vehicles", lambda: (scale_targets(1, 3_000, 8), scale_fleet(6)), 8)]
    if not quick:
        out.append(("10k, K = 20, 10 vehicles", lambda: (scale_targets(0, 10_000, 20), scale_fleet(10)), 20))
        out.append(("10k swarm mix, 20 drones", lambda: case_inputs(10_000, 20), None))
    return out


def poses_of(result) -> dict[int, tuple[float, float, float]]:
    index_of = {v.name: i for i, v in enumerate(result.fleet.vehicles)}
    return {index_of[p.name]: (p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in result.deployment.poses}


def powell(sensors, xy, w, start: dict[int, tuple[float, float, float]]):
    """scipy Powell on -E over every deployed vehicle's (x, y, heading): (E, evaluations)."""
    from scipy.optimize import minimize

    keys = sorted(start)
    x0 = np.array([[start[i][0], start[i][1], start[i][2] * HEADING_SCALE_M] for i in keys]).ravel()

    def poses(x):
        x = x.reshape(-1, 3)
        return {i: (float(a), float(b), float(c) / HEADING_SCALE_M) for i, (a, b, c) in zip(keys, x)}

    def f(x):
        return -objective.expected_detections(sensors, xy, w, poses(x))

    res = minimize(f, x0, method="Powell", options={"maxfev": POWELL_MAXFEV, "xtol": 1e-2, "ftol": 1e-7})
    return max(-float(res.fun), -f(x0)), int(res.nfev)


def quality_table(quick: bool) -> list[list[str]]:
    rows = []
    for name, make, k in scenarios(quick):
        targets, fleet = make()
        sensors = [v.sensor for v in fleet.vehicles]
        det = plan(targets, fleet, seed=0, clusters=k, objective="detections", workers=1)
        emd = plan(targets, fleet, seed=0, clusters=k, objective="emd", workers=1)
        paper = plan(targets, fleet, seed=0, clusters=k, objective="emd", matcher="paper", workers=1)
        xy, w = det.local.xy_enu_m, det.local.weight
        e_det = objective.expected_detections(sensors, xy, w, poses_of(det))
        e_emd = objective.expected_detections(sensors, xy, w, poses_of(emd))
        t0 = time.perf_counter()
        ls_emd, n1 = powell(sensors, xy, w, poses_of(emd))
        ls_paper, n2 = powell(sensors, xy, w, poses_of(paper))
        t_ls = time.perf_counter() - t0
        s = det.detections.search
        ok = e_det >= ls_emd and e_det >= ls_paper
        rows.append([name, f"{e_emd:.1f}", f"{ls_emd:.1f}", f"{ls_paper:.1f}", f"**{e_det:.1f}**",
                     f"{e_det / max(ls_emd, ls_paper):.3f}", "yes" if ok else "NO",
                     f"{s.upper_bound:.1f}", f"{100 * s.gap:.1f} %", f"{s.candidates:,}",
                     f"{n1 + n2:,} / {t_ls:.0f} s"])
        print(f"  done {name}", file=sys.stderr, flush=True)
    return rows


def timing_table(repeats: int) -> list[list[str]]:
    targets, fleet = read_targets(str(bundled_targets_path())), default_fleet()
    for obj in ("emd", "detections"):
        plan(targets, fleet, seed=0, objective=obj, workers=1)        # imports and caches warm
    wall = {"emd": [], "detections": []}
    cpu = {"emd": [], "detections": []}
    for r in range(repeats):
        for obj in ("emd", "detections"):
            t0, c0 = time.perf_counter(), time.process_time()
            plan(targets, fleet, seed=r, objective=obj, workers=1)
            wall[obj].append(time.perf_counter() - t0)
            cpu[obj].append(time.process_time() - c0)
    med = {k: (statistics.median(wall[k]), statistics.median(cpu[k])) for k in wall}
    return [[obj, f"{med[obj][0]:.3f}", f"{med[obj][1]:.3f}", f"{med[obj][0] / med['emd'][0]:.2f}",
             f"**{med[obj][1] / med['emd'][1]:.2f}**"] for obj in ("emd", "detections")]


def big_row() -> list[str]:
    from bench.bench_swarm import run_child

    r = run_child({"targets": 1_000_000, "drones": 1_000, "mode": "pool", "full": True,
                   "objective": "detections"})
    return ["10^6 targets, 1,000 drones", f"**{r['full_s']:.1f}**", f"{r['self_mib'] / 1024:.2f} / "
            f"{r['child_mib'] / 1024:.2f}", f"{r['expected_detections']:,.0f}",
            r.get("search", {}).get("gap_text", "-")]


def dask_rows(n_targets: int, n_drones: int) -> list[list[str]]:
    from bench.bench_swarm import run_child

    pool = run_child({"targets": n_targets, "drones": n_drones, "mode": "pool", "full": True,
                      "objective": "detections", "skip_stages": True})
    dask = run_child({"targets": n_targets, "drones": n_drones, "mode": "dask", "full": True,
                      "objective": "detections", "skip_stages": True})
    same = pool["plan_digest"] == dask["plan_digest"]
    return [["pool (2 processes)", f"{pool['full_s']:.1f}", "1.00", "-"],
            ["dask LocalCluster (2 workers)", f"{dask['full_s']:.1f}", f"{dask['full_s'] / pool['full_s']:.2f}",
             "yes" if same else "NO"]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the demo and the 3k scenario only")
    ap.add_argument("--repeats", type=int, default=7, help="plans per objective in the timing table")
    ap.add_argument("--big", action="store_true", help="also the 10^6 targets / 1,000 drones plan (minutes)")
    ap.add_argument("--dask", action="store_true", help="also the pool against Dask table")
    ap.add_argument("--dask-case", type=int, nargs=2, default=(100_000, 100), metavar=("TARGETS", "DRONES"))
    args = ap.parse_args(argv)
    print_table("Expected detections, seed 0: the detections plan against Powell local searches on the "
                "same E (from the earth-mover and from the paper poses)",
                ["scenario", "emd plan", "Powell from emd", "Powell from paper", "detections plan",
                 "plan / best Powell", "plan >= both", "upper bound", "gap", "candidates",
                 "Powell evaluations / time"], quality_table(args.quick))
    print_table(f"Demo plan time (1,000 targets, 4 cameras, one core), median of {args.repeats}, interleaved",
                ["objective", "wall s", "CPU s", "wall / emd", "CPU / emd"], timing_table(args.repeats))
    if args.dask:
        n_t, n_d = args.dask_case
        print_table(f"Detections plan of {n_t:,} targets / {n_d} drones: pool against Dask",
                    ["executor", "whole plan() s", "ratio to pool", "same poses"], dask_rows(n_t, n_d))
    if args.big:
        print_table("Swarm: the detections plan at 10^6 targets / 1,000 drones (2 workers, whole plan())",
                    ["case", "whole plan() s", "peak GiB (plan / worker)", "E[det]", "bound, gap"],
                    [big_row()])
    return 0


if __name__ == "__main__":
    sys.exit(main())
