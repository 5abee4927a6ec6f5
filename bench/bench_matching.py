"""Matcher quality and speed: problem (2) of the paper, per (vehicle, cluster) pair.

Three tables:

1. Paper-like scenario (1000 targets in 5 differently shaped clusters over 700 m x 600 m,
   4 cameras at 15/30/45/60 m, pitch -45 deg; ``sensors.camera.CameraModel`` when present,
   else a camera-like trapezoid with near-weighted density), several seeds: per method the
   summed exact objective at the returned poses of all 20 pairs relative to
   ``exhaustive`` (mean and worst seed), the
   median wall time of ``match_matrix`` on one core and its ratio to ``paper`` measured
   in the same run.
2. Scale: 1k / 10k / 100k targets (5 / 10 / 50 clusters, 4 / 5 / 20 vehicles): median wall
   time of ``match_matrix(method='auto')`` with all cores, and the method it picked.
3. Exactness on the assigned pairs (``linear_sum_assignment`` on each cost matrix):
   - 10k: every pair also solved by ``global`` at full size; the assignment from the
     cheap costs ('auto' = fast here, and 'paper') against the one from exact costs, the
     objective lost, and how often the cheap costs pick another assignment over random
     sub-problems (subsets of the clusters and vehicles);
   - 100k: on auto's assigned pairs (all 20 with ``--full``, else a few), the exact
     objective at auto's poses against ``global`` at full size.

    python3 -m bench.bench_matching [--quick] [--full] [--seeds 5] [--workers N]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from missionplan.planning import executor  # noqa: E402
from missionplan.planning.matching import exact_cost, match_matrix, match_pair  # noqa: E402


# --------------------------------------------------------------------------- scenarios


class Trapezoid:
    """Camera-like footprint (body +x forward), density falling as 1 / (x^2 + h^2)."""

    def __init__(self, altitude_m: float, pitch_deg: float = -45.0, vfov_deg: float = 40.0,
                 hfov_deg: float = 60.0):
        h = altitude_m
        dep = math.radians(-pitch_deg)
        self.h = h
        self.x0 = h / math.tan(dep + math.radians(vfov_deg) / 2)
        self.x1 = h / math.tan(dep - math.radians(vfov_deg) / 2)
        self.k = math.tan(math.radians(hfov_deg) / 2)

    def __call__(self, n: int, rng: np.random.Generator) -> np.ndarray:
        out = np.empty((0, 2))
        wmax = math.hypot(self.x1, self.h) * self.k
        while out.shape[0] < n:
            m = 2 * (n - out.shape[0]) + 16
            x = rng.uniform(self.x0, self.x1, m)
            y = rng.uniform(-wmax, wmax, m)
            dens = (self.x0 ** 2 + self.h ** 2) / (x * x + self.h ** 2)
            keep = (np.abs(y) <= np.hypot(x, self.h) * self.k) & (rng.uniform(0, 1, m) < dens)
            out = np.vstack([out, np.stack([x[keep], y[keep]], 1)])
        return out[:n]


class Cardioid:
    """Acoustic-like footprint: cardioid gain, range between min and max."""

    def __init__(self, min_range_m: float, max_range_m: float):
        self.rmin, self.rmax = min_range_m, max_range_m

    def __call__(self, n: int, rng: np.random.Generator) -> np.ndarray:
        out = np.empty((0, 2))
        while out.shape[0] < n:
            m = 3 * (n - out.shape[0]) + 16
            r = rng.uniform(self.rmin, self.rmax, m)
            a = rng.uniform(-math.pi, math.pi, m)
            keep = rng.uniform(0, 1, m) < 0.5 * (1 + np.cos(a))
            out = np.vstack([out, np.stack([r[keep] * np.cos(a[keep]),
                                            r[keep] * np.sin(a[keep])], 1)])
        return out[:n]


def camera(altitude_m: float, pitch_deg: float = -45.0):
    """A sampler for a camera drone: the project's camera model if it is there."""
    try:
        from sensors.camera import CameraModel
    except ImportError:
        return Trapezoid(altitude_m, pitch_deg)
    return CameraModel(image_width_px=640, image_height_px=480, fx_px=500.0, fy_px=500.0,
                       altitude_m=altitude_m, pitch_deg=pitch_deg).sample


def acoustic(min_range_m: float, max_range_m: float):
    try:
        from sensors.acoustic import AcousticModel
    except ImportError:
        return Cardioid(min_range_m, max_range_m)
    return AcousticModel(min_range_m=min_range_m, max_range_m=max_range_m).sample


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def blob(kind: str, n: int, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    if kind == "gauss":          # elongated Gaussian
        p = rng.normal(size=(n, 2)) * [70, 15]
    elif kind == "arc":          # banana
        a = rng.uniform(-1.2, 1.2, n)
        r = rng.uniform(80, 120, n)
        p = np.stack([r * np.cos(a) - 100, r * np.sin(a)], 1)
    elif kind == "tri":          # uniform triangle
        u = rng.uniform(size=(n, 2))
        f = u.sum(1) > 1
        u[f] = 1 - u[f]
        p = u @ np.array([[160.0, 0], [40, 120]])
        p -= p.mean(0)
    elif kind == "two":          # two unequal blobs
        k = rng.integers(0, 2, n)
        c = np.array([[-50, 0], [50, 20]])[k]
        p = c + rng.normal(size=(n, 2)) * np.where(k[:, None] == 0, [25, 25], [15, 35])
    elif kind == "rect":         # uniform rectangle
        p = rng.uniform(-1, 1, size=(n, 2)) * [90, 35]
    else:                        # ring
        a = rng.uniform(0, 2 * math.pi, n)
        r = 60 + rng.normal(size=n) * 8
        p = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    return p * scale @ _rot(rng.uniform(0, 2 * math.pi)).T


def paper_scenario(seed: int):
    """1000 targets in 5 differently shaped clusters over [-350, 350] x [-300, 300] m."""
    rng = np.random.default_rng(seed)
    sizes = [250, 200, 150, 200, 200]
    centres = np.array([[-220, 160], [180, 170], [-200, -150], [200, -160], [0, 0]])
    centres = centres + rng.uniform(-30, 30, (5, 2))
    kinds = ("gauss", "arc", "tri", "two", "rect")
    clusters = [blob(k, n, rng) + c for k, n, c in zip(kinds, sizes, centres)]
    clusters = [np.clip(c, [-350, -300], [350, 300]) for c in clusters]
    return [camera(h) for h in (15.0, 30.0, 45.0, 60.0)], clusters


def scale_scenario(seed: int, n_targets: int, n_clusters: int, n_vehicles: int):
    """Clusters of mixed shapes on a 400 m grid; cameras (4 altitudes, 3 pitches) and
    every seventh vehicle acoustic."""
    rng = np.random.default_rng(seed)
    kinds = ("gauss", "arc", "tri", "two", "rect", "ring")
    base = n_targets // n_clusters
    sizes = rng.multinomial(n_targets - n_clusters * (base // 2),
                            np.full(n_clusters, 1.0 / n_clusters)) + base // 2
    side = int(math.ceil(math.sqrt(n_clusters)))
    clusters = [blob(kinds[j % len(kinds)], int(sizes[j]), rng, scale=rng.uniform(0.6, 1.3))
                + [(j % side) * 400.0, (j // side) * 400.0] for j in range(n_clusters)]
    alts = (15.0, 30.0, 45.0, 60.0)
    samplers = [acoustic(5.0, 40.0 + 5.0 * i) if i % 7 == 6
                else camera(alts[i % 4], -40.0 - 10.0 * ((i // 4) % 3))
                for i in range(n_vehicles)]
    return samplers, clusters


# --------------------------------------------------------------------------- helpers


def timed(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def exact_total(mm, samplers, clusters, seed) -> float:
    """Sum over all pairs of the exact objective at the returned poses (the reported cost
    for the exact methods; recomputed for 'fast', whose cost is an estimate)."""
    total = 0.0
    for i, row in enumerate(mm.matches):
        for j, m in enumerate(row):
            if m.method == "fast":
                s = pair_samples(samplers, clusters, seed, i, j)
                total += exact_cost(s, clusters[j], None, m.heading_enu_rad, m.translation_enu_m)
            else:
                total += m.cost
    return total


def assign(costs: np.ndarray) -> list[tuple[int, int]]:
    rows, cols = linear_sum_assignment(costs)
    return list(zip(rows.tolist(), cols.tolist()))


def pair_samples(samplers, clusters, seed, i, j):
    return samplers[i](clusters[j].shape[0], np.random.default_rng([seed, i, j]))


def print_table(title: str, header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(h), *(len(r[k]) for r in rows)) for k, h in enumerate(header)]
    print(f"\n{title}")
    print("  ".join(h.rjust(w) for h, w in zip(header, widths)))
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths)))
    sys.stdout.flush()


# --------------------------------------------------------------------------- tables


def paper_table(seeds: list[int], repeats: int, workers: int) -> None:
    methods = ("paper", "global", "auto", "fast")
    ratio = {m: [] for m in methods}
    times = {m: [] for m in methods + ("exhaustive",)}
    for seed in seeds:
        samplers, clusters = paper_scenario(seed)
        t_ex0 = time.perf_counter()
        saved, executor.POOL_MIN_WORK = executor.POOL_MIN_WORK, 0   # the reference: all cores
        try:
            ref = match_matrix(samplers, clusters, method="exhaustive", seed=seed,
                               workers=workers)
        finally:
            executor.POOL_MIN_WORK = saved
        times["exhaustive"].append(time.perf_counter() - t_ex0)
        for m in methods:
            dt, mm = timed(lambda: match_matrix(samplers, clusters, method=m, seed=seed,
                                                workers=1), repeats)
            times[m].append(dt)
            ratio[m].append(exact_total(mm, samplers, clusters, seed) / ref.costs.sum())
        print(f"  seed {seed}: " + ", ".join(f"{m} {ratio[m][-1]:.4f}" for m in methods),
              flush=True)
    t_paper = statistics.median(times["paper"])
    rows = []
    for m in ("exhaustive",) + methods:
        r = ratio.get(m, [1.0])
        t = statistics.median(times[m])
        rows.append([m, f"{statistics.mean(r):.4f}", f"{max(r):.4f}",
                     f"{t * 1e3:.0f}" + (f" ({workers} workers)" if m == "exhaustive" else ""),
                     f"{t / t_paper:.2f}"])
    print_table(f"Paper-like scenario: 1000 targets, 5 clusters, 4 cameras; {len(seeds)} seeds "
                f"(summed exact objective at the returned poses / exhaustive; "
                f"time = median wall ms of "
                f"match_matrix on one core, exhaustive on all workers)",
                ["method", "cost mean", "cost worst", "time ms", "x paper"], rows)


SCALES = ((1_000, 5, 4), (10_000, 10, 5), (100_000, 50, 20))


def scale_table(repeats: int, workers: int, quick: bool):
    rows, results = [], {}
    for n_targets, k, n in SCALES:
        samplers, clusters = scale_scenario(1, n_targets, k, n)
        reps = 1 if n_targets >= 100_000 else repeats
        dt, mm = timed(lambda: match_matrix(samplers, clusters, method="auto", seed=1,
                                            workers=workers), reps)
        used = sorted({x.method for row in mm.matches for x in row})
        results[n_targets] = (samplers, clusters, mm)
        rows.append([f"{n_targets:,}", str(k), str(n), str(k * n), "/".join(used),
                     f"{dt:.2f}", f"{dt / (k * n) * 1e3:.1f}"])
    print_table(f"Scale: match_matrix(method='auto'), {workers} workers, median wall time",
                ["targets", "clusters", "vehicles", "pairs", "method", "time s", "ms/pair"],
                rows)
    return results


def exactness_tables(results, workers: int, full: bool, quick: bool) -> None:
    # ---- 10k: exact costs for every pair
    samplers, clusters, auto = results[10_000]
    exact = match_matrix(samplers, clusters, method="global", seed=1, workers=workers)
    paper = match_matrix(samplers, clusters, method="paper", seed=1, workers=workers)
    a_exact = assign(exact.costs)
    best = sum(exact.costs[i, j] for i, j in a_exact)
    rows = []
    rng = np.random.default_rng(0)
    n_veh, n_clu = exact.costs.shape
    subsets = []
    for _ in range(300):
        nv = int(rng.integers(2, n_veh + 1))
        nc = int(rng.integers(nv, n_clu + 1))
        subsets.append((rng.choice(n_veh, nv, replace=False), rng.choice(n_clu, nc, replace=False)))
    for name, mm in (("auto (fast)", auto), ("paper", paper)):
        a = assign(mm.costs)
        got = sum(exact.costs[i, j] for i, j in a)
        pose = []
        for i, j in a:
            m = mm.matches[i][j]
            s = pair_samples(samplers, clusters, 1, i, j)
            pose.append(exact_cost(s, clusters[j], None, m.heading_enu_rad, m.translation_enu_m))
        pose_loss = sum(pose) / sum(exact.costs[i, j] for i, j in a) - 1
        differ, losses = 0, []
        for rv, rc in subsets:
            sub_e = exact.costs[np.ix_(rv, rc)]
            ae = assign(sub_e)
            ac = assign(mm.costs[np.ix_(rv, rc)])
            if sorted(ae) != sorted(ac):
                differ += 1
            losses.append(sum(sub_e[i, j] for i, j in ac) / sum(sub_e[i, j] for i, j in ae) - 1)
        rel = mm.costs / exact.costs
        rows.append([name, "yes" if sorted(a) == sorted(a_exact) else "no",
                     f"{(got / best - 1) * 100:.2f}", f"{pose_loss * 100:.2f}",
                     f"{differ / len(subsets) * 100:.0f}", f"{statistics.mean(losses) * 100:.2f}",
                     f"{max(losses) * 100:.2f}", f"{np.median(np.abs(rel - 1)) * 100:.1f}"])
    print_table("10k targets, 10 clusters, 5 vehicles: cheap costs vs exact ('global') costs on "
                "every pair (loss in %; sub-problems: 300 random vehicle/cluster subsets)",
                ["screen", "same assign", "assign loss", "pose loss", "differ %",
                 "sub loss mean", "sub loss max", "|cost err| med"], rows)

    # ---- 100k: exact on auto's assigned pairs
    samplers, clusters, auto = results[100_000]
    a = assign(auto.costs)
    if not full:
        a = a[:2 if quick else 4]
    tasks = [(i, j) for i, j in a]
    t0 = time.perf_counter()
    sub_samplers = [samplers[i] for i, _ in tasks]
    sub_clusters = [clusters[j] for _, j in tasks]
    glob = []
    for k, (i, j) in enumerate(tasks):
        s = pair_samples(samplers, clusters, 1, i, j)
        g = match_pair(s, clusters[j], method="global")
        m = auto.matches[i][j]
        at_auto = exact_cost(s, clusters[j], None, m.heading_enu_rad, m.translation_enu_m)
        glob.append((g.cost, at_auto, m.cost))
    del sub_samplers, sub_clusters
    g_sum = sum(x[0] for x in glob)
    rows = [[f"{len(tasks)} of {len(assign(auto.costs))}",
             f"{(sum(x[1] for x in glob) / g_sum - 1) * 100:.2f}",
             f"{max(x[1] / x[0] - 1 for x in glob) * 100:.2f}",
             f"{(sum(x[2] for x in glob) / sum(x[1] for x in glob) - 1) * 100:+.2f}",
             f"{time.perf_counter() - t0:.0f}"]]
    print_table("100k targets, 50 clusters, 20 vehicles: auto's assigned pairs against "
                "'global' at full size (loss in %)",
                ["pairs", "pose loss sum", "pose loss worst", "reported vs exact",
                 "exact s"], rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, fewer repeats")
    ap.add_argument("--full", action="store_true", help="exact check of all 100k pairs")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)
    seeds = list(range(2 if args.quick else args.seeds))
    repeats = 1 if args.quick else args.repeats
    import ot  # noqa: F401  (imports before timing: POT pulls in scikit-learn)

    t0 = time.perf_counter()
    print(f"bench_matching: {len(seeds)} seeds, {repeats} repeats, {args.workers} workers, "
          f"cpu_count {os.cpu_count()}", flush=True)
    paper_table(seeds, repeats, args.workers)
    results = scale_table(repeats, args.workers, args.quick)
    exactness_tables(results, args.workers, args.full, args.quick)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
