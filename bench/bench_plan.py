"""Whole-plan figures: what `missionplan plan` costs and how good its plans are.

Three tables (medians; ratios against a baseline measured in the same run):

1. The paper-like scenario (the bundled demo: 1000 targets, 5 clusters, the default fleet of
   4 cameras), seeds 0..4: the plan's total objective (sum of C* over the assignment) per
   matcher relative to the exhaustive reference, and the planning time after imports on one
   core (``workers=1``: projection, silhouette K search, matching, assignment, coverage) with
   its ratio to the paper baseline; ``objective='emd'`` (the paper's objective).
2. Scale: 1k / 10k / 100k targets (5 / 20 / 50 clusters, 4 / 10 / 20 vehicles, K fixed for
   10k and 100k) with all cores: whole-plan time and its stages with ``objective='emd'``; for
   10k and 100k the exact objective at the plan's poses on the assigned pairs against
   ``global`` solved at full size; the time of the ``detections`` plan and its expected
   detections against the earth-mover plan's.
3. CLI start-up: ``python -m missionplan.cli --help`` against ``python -c pass``.

    python3 bench/bench_plan.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.bench_matching import print_table, scale_scenario  # noqa: E402
from missionplan import geo  # noqa: E402
from missionplan.demo import DEMO_ORIGIN, bundled_targets_path  # noqa: E402
from missionplan.planning.fleet import DEFAULT_CAMERA, default_fleet, parse_fleet  # noqa: E402
from missionplan.planning.matching import exact_cost, match_pair, pair_samples  # noqa: E402
from missionplan.planning.pipeline import plan  # noqa: E402
from missionplan.planning.targets import read_targets  # noqa: E402
from missionplan.types import Targets  # noqa: E402


def median_time(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def paper_table(seeds, repeats: int) -> None:
    targets = read_targets(str(bundled_targets_path()))
    fleet = default_fleet()
    plan(targets, fleet, seed=0, workers=1, objective="emd")        # warm caches and lazy imports
    rows, rel = [], {"auto": [], "paper": []}
    times = {"auto": [], "paper": [], "exhaustive": []}
    for seed in seeds:
        res = {}
        for method in ("exhaustive", "auto", "paper"):
            reps = 1 if method == "exhaustive" else repeats
            t, r = median_time(lambda: plan(targets, fleet, seed=seed, matcher=method, workers=1,
                                            objective="emd"), reps)
            times[method].append(t)
            res[method] = r
        ref = res["exhaustive"].deployment.total_cost
        for m in ("auto", "paper"):
            rel[m].append(res[m].deployment.total_cost / ref)
        rows.append([str(seed), str(res["auto"].clusters.k), f"{ref:,.0f}",
                     f"{rel['auto'][-1]:.4f}", f"{rel['paper'][-1]:.3f}",
                     f"{times['auto'][-1]:.3f}", f"{times['paper'][-1]:.3f}",
                     f"{times['auto'][-1] / times['paper'][-1]:.2f}"])
    rows.append(["mean", "", "", f"{np.mean(rel['auto']):.4f}", f"{np.mean(rel['paper']):.3f}",
                 f"{statistics.median(times['auto']):.3f}", f"{statistics.median(times['paper']):.3f}",
                 f"{statistics.median(times['auto']) / statistics.median(times['paper']):.2f}"])
    rows.append(["worst", "", "", f"{max(rel['auto']):.4f}", f"{max(rel['paper']):.3f}", "", "", ""])
    print_table("Plan on the paper-like demo (1000 targets, 4 cameras), one core",
                ["seed", "K", "exhaustive m2", "auto / exh", "paper / exh", "auto s", "paper s",
                 "auto / paper time"], rows)


def scale_fleet(n_vehicles: int):
    """The vehicles of bench_matching.scale_scenario as a fleet (cameras, every 7th acoustic)."""
    alts = (15.0, 30.0, 45.0, 60.0)
    vehicles = []
    for i in range(n_vehicles):
        v = {"name": f"v{i + 1}", "sysid": i + 1}
        if i % 7 == 6:
            v.update(altitude_m=5.0, acoustic={"min_range_m": 5.0, "max_range_m": 40.0 + 5.0 * i})
        else:
            cam = dict(DEFAULT_CAMERA, pitch_deg=-40.0 - 10.0 * ((i // 4) % 3))
            v.update(altitude_m=alts[i % 4], camera=cam)
        vehicles.append(v)
    return parse_fleet({"vehicle": vehicles}, "<bench fleet>")


def scale_targets(seed: int, n: int, k: int) -> Targets:
    _, clusters = scale_scenario(seed, n, k, 1)
    xy = np.vstack(clusters)
    xy -= xy.mean(axis=0)
    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, xy)
    return Targets(lat_deg=lat, lon_deg=lon, weight=np.ones(len(lat)),
                   ids=tuple(str(i) for i in range(len(lat))), source=f"<{n} synthetic>")


def exactness(result, pairs: int | None):
    """Exact objective at the plan's poses vs global at full size, on the assigned pairs."""
    local, cl = result.local, result.clusters
    index_of = {v.name: i for i, v in enumerate(result.fleet.vehicles)}
    ours = best = 0.0
    poses = result.deployment.poses[:pairs] if pairs else result.deployment.poses
    t0 = time.perf_counter()
    for p in poses:
        i = index_of[p.name]
        t = local.xy_enu_m[cl.labels == p.cluster]
        s = pair_samples(result.fleet.vehicles[i].sensor.sample, len(t), result.seed, i, p.cluster)
        ours += exact_cost(s, t, None, p.heading_enu_rad, (p.x_enu_m, p.y_enu_m))
        best += match_pair(s, t, None, method="global").cost
    return ours / best, len(poses), time.perf_counter() - t0


def scale_table(quick: bool) -> None:
    cases = [(1000, None, 4), (10_000, 20, 10), (100_000, 50, 20)]
    if quick:
        cases = cases[:2]
    rows = []
    for n, k, nv in cases:
        targets = (read_targets(str(bundled_targets_path())) if n == 1000 else scale_targets(0, n, k))
        fleet = default_fleet() if n == 1000 else scale_fleet(nv)
        reps = 1 if n >= 100_000 else 3
        t, res = median_time(lambda: plan(targets, fleet, seed=0, clusters=k, objective="emd"), reps)
        t_det, det = median_time(lambda: plan(targets, fleet, seed=0, clusters=k, objective="detections"), reps)
        ts = res.timings_s
        if n >= 10_000:
            ratio, npairs, _ = exactness(res, None if not quick else 5)
            exact = f"{ratio:.4f} ({npairs} pairs)"
        else:
            exact = "(global = exact)"
        rows.append([f"{n:,}", str(res.clusters.k), str(nv), f"{t:.2f}", f"{ts['cluster']:.2f}",
                     f"{ts['match']:.2f}", f"{ts['assign_deploy']:.2f}", exact, f"{t_det:.2f}",
                     f"{det.deployment.expected_detections / res.deployment.expected_detections:.2f}"])
    print_table(f"Plan at scale, {os.cpu_count()} cores",
                ["targets", "K", "vehicles", "emd plan s", "cluster s", "match s", "assign+cover s",
                 "exact at our poses / global", "detections plan s", "E[det] detections / emd"], rows)


def startup_table(repeats: int) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))

    def run(args):
        return median_time(lambda: subprocess.run([sys.executable, *args], env=env, capture_output=True,
                                                  check=True), repeats)[0]

    base = run(["-c", "pass"])
    helpt = run(["-m", "missionplan.cli", "--help"])
    plan_help = run(["-m", "missionplan.cli", "plan", "--help"])
    numpy_t = run(["-c", "import numpy"])
    print_table("CLI start-up (median of %d runs)" % repeats, ["command", "s", "ratio to python -c pass"],
                [["python -c pass", f"{base:.3f}", "1.00"],
                 ["missionplan --help", f"{helpt:.3f}", f"{helpt / base:.2f}"],
                 ["missionplan plan --help", f"{plan_help:.3f}", f"{plan_help / base:.2f}"],
                 ["python -c 'import numpy' (for scale)", f"{numpy_t:.3f}", f"{numpy_t / base:.2f}"]])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer seeds and no 100k case")
    args = ap.parse_args(argv)
    seeds = [0, 1] if args.quick else [0, 1, 2, 3, 4]
    startup_table(5 if args.quick else 15)
    paper_table(seeds, 3 if args.quick else 5)
    scale_table(args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
