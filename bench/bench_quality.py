"""Planner quality: the pose under the sensor's density, and the plan under expected detections.

Two tables (medians over planner seeds; ratios against baselines measured in the same run):

1. Pose quality under the QoS density (``objective='emd'``). For every assigned pair of a
   plan, the high-resolution cost: ``6 m_j`` QoS samples of mass 1/6 (targets repeated six
   times, exact assignment; the same scale as the paper's cost), drawn with
   ``default_rng([REFERENCE_SEED, i, j])``, independent of the planner's seed. The reference
   is the best pose found for that cost: ``global`` run on the high-resolution problem, exact
   refinement from 24 evenly spaced headings (8 above 400 targets) and from the best planned
   pose, whichever is lowest. The plan's score
   is the sum over its assigned pairs of the high-resolution cost at its poses over the sum of
   the references. Compared: today's pair samples (each of the ``m_j`` samples the centroid of
   ``L`` QoS draws, ``L = SAMPLE_STRATA``) against the paper's single draw of ``m_j``
   (``L = 1``), with the plan time of each, and the draw-to-draw spread of the planned pose
   over the planner seeds (RMS distance of a vehicle's position from its mean over the seeds
   that sent it to the same cluster, and the circular standard deviation of its heading).
   A floor row (the demo; 10k with ``--floor-10k``): the best pose of an independent draw of
   ``6 m_j`` samples, scored on the reference draw. The reference is one random draw too, so
   a pose that is optimal for the density itself scores about this much above it.
2. Expected detections: ``E = sum_t w_t (1 - prod_i (1 - P_i(t)))`` and the fraction of
   targets inside a footprint for the earth-mover plan (``emd``), the ``detections`` plan,
   the paper baseline (its ICP matcher with the earth-mover assignment), and a plain local
   search on E (``objective.local_search``) started from the paper's poses; plan times.

Scenarios: the bundled demo (1000 targets, the default fleet of 4 cameras, K by silhouette,
one core) and the 10k scale scenario of ``bench_plan`` (K = 20, 10 vehicles, all cores).

    python3 bench/bench_quality.py [--quick] [--seeds N] [--only poses|detections]
                                   [--scenarios demo,10k] [--floor-10k]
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
from missionplan import matching, objective  # noqa: E402
from missionplan.demo import bundled_targets_path  # noqa: E402
from missionplan.fleet import default_fleet  # noqa: E402
from missionplan.matching import _cloud, _guide, _refine, exact_cost, match_pair  # noqa: E402
from missionplan.pipeline import plan  # noqa: E402
from missionplan.targets import read_targets  # noqa: E402

REFERENCE_SEED = 0x5EED_0F_DE
REFERENCE_L = 6
REFERENCE_STARTS = 24
REFERENCE_STARTS_LARGE = 8        # clusters above 400 targets (each start costs seconds)


SCENARIOS = ("demo", "10k")


def scenarios(quick: bool, only=SCENARIOS):
    out = []
    if "demo" in only:
        out.append(("demo 1k", lambda: read_targets(str(bundled_targets_path())), default_fleet, None, 1))
    if "10k" in only:
        out.append(("10k", lambda: scale_targets(0, 10_000, 20), lambda: scale_fleet(10), 20, None))
    return out


# --------------------------------------------------------------------------- table 1


class Reference:
    """High-resolution cost of a pair and the best pose found for it, cached per cluster."""

    def __init__(self):
        self.cache: dict = {}

    def key(self, i, members):
        return (i, members.tobytes())

    def samples(self, result, i, j):
        members = result.clusters.members(j)
        k = self.key(i, members)
        hit = self.cache.get(k)
        if hit is None:
            t = result.local.xy_enu_m[members]
            w = None if np.all(result.local.weight == 1.0) else result.local.weight[members]
            s = result.fleet.vehicles[i].sensor.sample(
                REFERENCE_L * len(t), np.random.default_rng([REFERENCE_SEED, i, j]))
            hit = self.cache[k] = {"s": s, "t": t, "w": w, "best": None, "poses": []}
        return k, hit

    def cost(self, entry, heading, d):
        return exact_cost(entry["s"], entry["t"], entry["w"], heading, d)

    def best(self, entry):
        """Least high-resolution cost found: ``global`` on the high-resolution problem, exact
        refinement from ``REFERENCE_STARTS`` evenly spaced headings and from the best planned
        pose, and the planned poses themselves."""
        if entry["best"] is None:
            s, t, w = entry["s"], entry["t"], entry["w"]
            values = [match_pair(s, t, w, method="global").cost]
            a, b = _cloud(s, None), _cloud(t, w)
            guide = _guide(a, b, 48)
            heading, _ = min(entry["poses"], key=lambda p: p[1])
            count = REFERENCE_STARTS if len(t) <= 400 else REFERENCE_STARTS_LARGE
            starts = [heading] + [2.0 * math.pi * h / count for h in range(count)]
            values += [len(t) * _refine(a, b, th, rtol=1e-6, guide=guide).plan.value for th in starts]
            values += [c for _, c in entry["poses"]]
            entry["best"] = min(values)
        return entry["best"]


    def floor(self, entry, sensor, i, j):
        """High-resolution cost at the best pose of an independent draw of the same size: how
        far the density-optimal pose can be from the optimum of the reference's own draw."""
        if "floor" not in entry:
            s2 = sensor.sample(len(entry["s"]), np.random.default_rng([REFERENCE_SEED + 1, i, j]))
            t, w = entry["t"], entry["w"]
            a, b = _cloud(s2, None), _cloud(t, w)
            guide = _guide(a, b, 48)
            rs = [_refine(a, b, 2.0 * math.pi * h / REFERENCE_STARTS, rtol=1e-6, guide=guide)
                  for h in range(REFERENCE_STARTS)]
            g = match_pair(s2, t, w, method="global")
            best = min(rs, key=lambda r: r.plan.value)
            theta = g.heading_enu_rad if g.cost < len(t) * best.plan.value else best.theta
            d = b.mean - np.array([[math.cos(theta), -math.sin(theta)],
                                   [math.sin(theta), math.cos(theta)]]) @ a.mean
            c = self.cost(entry, theta, d)
            entry["poses"].append((theta, c))
            entry["floor"] = c
        return entry["floor"]


def pose_table(quick: bool, seeds: list[int], floor_scenarios: tuple[str, ...], only=SCENARIOS) -> None:
    rows = []
    for name, targets_fn, fleet_fn, k, workers in scenarios(quick, only):
        targets, fleet = targets_fn(), fleet_fn()
        plan(targets, fleet, seed=0, clusters=k, objective="emd", workers=workers)   # warm up
        ref = Reference()
        modes = (("single draw (L=1)", 1), (f"stratified (L={matching.SAMPLE_STRATA})",
                                             matching.SAMPLE_STRATA))
        runs = {mode: [] for mode, _ in modes}
        saved = matching.SAMPLE_STRATA
        try:
            for seed in seeds:                   # the two modes back to back, alternating order
                for mode, strata in (modes if seed % 2 == 0 else modes[::-1]):
                    matching.SAMPLE_STRATA = strata
                    t0 = time.perf_counter()
                    r = plan(targets, fleet, seed=seed, clusters=k, objective="emd", workers=workers)
                    runs[mode].append((time.perf_counter() - t0, r))
        finally:
            matching.SAMPLE_STRATA = saved
        per_mode = {}
        for mode, _ in modes:
            scored = []
            for dt, r in runs[mode]:
                index_of = {v.name: i for i, v in enumerate(r.fleet.vehicles)}
                pairs = []
                for p in r.deployment.poses:
                    i = index_of[p.name]
                    key, entry = ref.samples(r, i, p.cluster)
                    c = ref.cost(entry, p.heading_enu_rad, (p.x_enu_m, p.y_enu_m))
                    entry["poses"].append((p.heading_enu_rad, c))
                    pairs.append((key, c, i, p))
                scored.append((dt, pairs))
            per_mode[mode] = scored
        floors = []
        if name in floor_scenarios:
            for _, pairs in per_mode[modes[-1][0]]:
                for key, _, i, p in pairs:
                    ref.floor(ref.cache[key], fleet.vehicles[i].sensor, i, p.cluster)
            for _, pairs in per_mode[modes[-1][0]]:
                floors.append(sum(ref.cache[key]["floor"] for key, _, _, _ in pairs)
                              / sum(ref.best(ref.cache[key]) for key, _, _, _ in pairs))
        for mode, scored in per_mode.items():
            ratios, times, spread_m, spread_deg = [], [], {}, {}
            for dt, pairs in scored:
                times.append(dt)
                ours = sum(c for _, c, _, _ in pairs)
                best = sum(ref.best(ref.cache[key]) for key, _, _, _ in pairs)
                ratios.append(ours / best)
                for key, _, i, p in pairs:
                    spread_m.setdefault(key, []).append((p.x_enu_m, p.y_enu_m))
                    spread_deg.setdefault(key, []).append(p.heading_enu_rad)
            pos = [float(np.sqrt(np.mean(np.sum((np.array(v) - np.mean(v, axis=0)) ** 2, axis=1))))
                   for v in spread_m.values() if len(v) >= 3]
            hd = [math.degrees(math.sqrt(-2.0 * math.log(max(abs(np.mean(np.exp(1j * np.array(v)))), 1e-12))))
                  for v in spread_deg.values() if len(v) >= 3]
            rows.append([name, mode, f"{statistics.median(ratios):.4f}", f"{max(ratios):.4f}",
                         f"{statistics.median(times):.3f}",
                         f"{statistics.median(pos):.1f} / {max(pos):.1f}" if pos else "-",
                         f"{statistics.median(hd):.1f} / {max(hd):.1f}" if hd else "-"])
        base = statistics.median(t for t, _ in per_mode["single draw (L=1)"])
        rows[-1].append(f"{statistics.median(t for t, _ in scored) / base:.2f}")
        rows[-2].append("1.00")
        if floors:
            rows.append([name, "floor: best pose of another 6 m_j draw", f"{statistics.median(floors):.4f}",
                         f"{max(floors):.4f}", "-", "-", "-", "-"])
    print_table(f"Pose quality under the QoS density (high-resolution cost, {REFERENCE_L} m_j samples "
                f"of mass 1/{REFERENCE_L}; objective emd; planner seeds {seeds[0]}..{seeds[-1]})",
                ["scenario", "pair samples", "plan / reference, median", "worst seed", "plan s",
                 "position spread m, median / max", "heading spread deg, median / max",
                 "time ratio"], rows)


# --------------------------------------------------------------------------- table 2


def _poses(result):
    index_of = {v.name: i for i, v in enumerate(result.fleet.vehicles)}
    return {index_of[p.name]: (p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in result.deployment.poses}


def detections_table(quick: bool, seeds: list[int], only=SCENARIOS) -> None:
    rows = []
    for name, targets_fn, fleet_fn, k, workers in scenarios(quick, only):
        targets, fleet = targets_fn(), fleet_fn()
        plan(targets, fleet, seed=0, clusters=k, objective="emd", workers=workers)   # warm up
        sensors = [v.sensor for v in fleet.vehicles]
        figures = {m: {"E": [], "cov": [], "t": []} for m in
                   ("emd", "detections", "paper", "local search from paper", "local search from emd")}
        for seed in seeds:
            for label, kw in (("emd", {"objective": "emd"}), ("detections", {"objective": "detections"}),
                              ("paper", {"objective": "emd", "matcher": "paper"})):
                t0 = time.perf_counter()
                r = plan(targets, fleet, seed=seed, clusters=k, workers=workers, **kw)
                dt = time.perf_counter() - t0
                f = figures[label]
                f["E"].append(r.plan["coverage"]["weighted_expected_detections"])
                f["cov"].append(r.deployment.coverage_fraction)
                f["t"].append(dt)
                if label in ("paper", "emd"):
                    t1 = time.perf_counter()
                    poses, value = objective.local_search(sensors, r.local.xy_enu_m, r.local.weight, _poses(r))
                    ls = figures[f"local search from {label}"]
                    ls["E"].append(value)
                    ls["t"].append(dt + time.perf_counter() - t1)
                    inside = np.zeros(len(r.local), dtype=bool)
                    for i, pose in poses.items():
                        from missionplan.deployment import enu_to_body

                        inside |= sensors[i].contains(enu_to_body(r.local.xy_enu_m, pose[2], pose[:2]))
                    ls["cov"].append(float(inside.mean()))
        e_emd = statistics.median(figures["emd"]["E"])
        t_emd = statistics.median(figures["emd"]["t"])
        for label, f in figures.items():
            e = statistics.median(f["E"])
            ratio_det = [d / x for d, x in zip(figures["detections"]["E"], f["E"])]
            rows.append([name, label, f"{e:.1f}", f"{e / e_emd:.3f}",
                         f"{statistics.median(ratio_det):.3f} / {min(ratio_det):.3f}",
                         f"{100 * statistics.median(f['cov']):.1f}%",
                         f"{statistics.median(f['t']):.3f}", f"{statistics.median(f['t']) / t_emd:.2f}"])
    print_table(f"Expected detections (seeds {seeds[0]}..{seeds[-1]}, medians)",
                ["scenario", "plan", "E[det]", "/ emd", "detections / this, median / worst seed",
                 "inside a footprint", "plan s", "time / emd"], rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 seeds")
    ap.add_argument("--seeds", type=int, default=None, help="planner seeds 0..N-1 (default 10, detections 5)")
    ap.add_argument("--only", choices=("poses", "detections"), default=None)
    ap.add_argument("--scenarios", type=lambda v: tuple(v.split(",")), default=SCENARIOS,
                    help="comma-separated: demo,10k (default both)")
    ap.add_argument("--floor-10k", action="store_true",
                    help="also the noise-floor row on the 10k scenario (slow: minutes per pair)")
    args = ap.parse_args(argv)
    n_pose = args.seeds or (3 if args.quick else 10)
    n_det = args.seeds or (3 if args.quick else 5)
    if args.only in (None, "detections"):
        detections_table(args.quick, list(range(n_det)), args.scenarios)
    if args.only in (None, "poses"):
        pose_table(args.quick, list(range(n_pose)), ("demo 1k",) + (("10k",) if args.floor_10k else ()),
                   args.scenarios)
    return 0


if __name__ == "__main__":
    sys.exit(main())
