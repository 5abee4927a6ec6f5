"""Planner quality: the pose under the sensor's density, and the plan under expected detections.

Two tables (medians over planner seeds; ratios against baselines measured in the same run):

1. Pose quality under the QoS density (``objective='emd'``). For every assigned pair of a
   plan, two high-resolution costs on the same scale as the paper's cost, each from a draw
   independent of the planner's seed: ``L m_j`` QoS samples of mass ``1/L`` against the
   ``m_j`` targets, with ``L = 6`` (the issue's reference, ``default_rng([REFERENCE_SEED, i,
   j])``) and ``L = FINE_L = 128``, 24 above 400 targets (``default_rng([REFERENCE_SEED + 2,
   i, j])``). Both are
   solved in transport form (targets of mass 1 against samples of mass ``1/L``, POT's network
   simplex), which has the same optimum as the assignment of the samples to the targets
   repeated ``L`` times (checked on a small case at every run, ``check_transport_form``).
   Each reference is the best pose found for its cost. ``L = 6``: ``global`` run on the
   problem, exact refinement from 24 evenly spaced headings (8 above 400 targets) and from
   the best planned pose. The fine one: secant refinement over the heading
   (``Transport.refine``) from the distinct ``L = 6`` optima within 3 % of the best (at most
   four; above 400 targets only the best) and from the planned heading that is best at the
   high resolution. Planned and floor poses count too: the
   reference is the least cost found. The plan's score is the sum over its assigned pairs of
   the high-resolution cost at its poses over the sum of the references. Compared: today's
   pair samples (each of the ``m_j`` samples the centroid of ``L`` QoS draws, ``L =
   MatcherSettings.sample_strata``) against the paper's single draw of ``m_j`` (``L = 1``), with the plan
   time of each, and the draw-to-draw spread of the planned pose over the planner seeds (RMS
   distance of a vehicle's position from its mean over the seeds that sent it to the same
   cluster, and the circular standard deviation of its heading).
   Floor rows (``--no-floors`` skips them): per reference, the best pose of an independent
   draw of the same size (found by the same secant refinement from the same starts), scored
   on the reference draw. A reference is one random draw too, so a pose that is optimal for
   the density itself scores about this much above it; a plan/reference ratio below the
   floor cannot be told from the density's optimum.
2. Expected detections: ``E = sum_t w_t (1 - prod_i (1 - P_i(t)))`` and the fraction of
   targets inside a footprint for the earth-mover plan (``emd``), the ``detections`` plan,
   the paper baseline (its ICP matcher with the earth-mover assignment), and a plain local
   search on E (``objective.local_search``) started from the paper's poses; plan times.

Scenarios: the bundled demo (1000 targets, the default fleet of 4 cameras, K by silhouette,
one core) and the 10k scale scenario of ``bench_plan`` (K = 20, 10 vehicles, all cores).

    python3 bench/bench_quality.py [--quick] [--seeds N] [--only poses|detections]
                                   [--scenarios demo,10k] [--no-floors] [--fine-l L]
                                   [--fine-l-large L]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.distance import cdist

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.bench_matching import print_table  # noqa: E402
from bench.bench_plan import scale_fleet, scale_targets  # noqa: E402
from missionplan.planning import matching, objective
from missionplan.demo import bundled_targets_path  # noqa: E402
from missionplan.planning.fleet import default_fleet  # noqa: E402
from missionplan.planning.matching import exact_cost, match_pair  # noqa: E402
from missionplan.planning.rotation import refine  # noqa: E402
from missionplan.planning.transport import cloud, emd, guide_for, rotation_matrix, wrap  # noqa: E402
from missionplan.planning.pipeline import plan  # noqa: E402
from missionplan.planning.targets import read_targets  # noqa: E402

REFERENCE_SEED = 0x5EED_0F_DE
REFERENCE_L = 6
FINE_L = 128                      # the high-resolution reference (mass 1/FINE_L per sample) ...
FINE_L_LARGE = 24                 # ... above 400 targets (a solve of 48 m_j x m_j takes seconds there)
REFERENCE_STARTS = 24
REFERENCE_STARTS_LARGE = 8        # clusters above 400 targets (each start costs seconds)
CANDIDATES_WITHIN = 0.03          # fine starts: the L=6 optima this close to the L=6 best ...
CANDIDATES_GAP_RAD = math.radians(5.0)   # ... this far apart ...
CANDIDATES_MAX = 4                # ... at most this many, with the best planned heading
CANDIDATES_MAX_LARGE = 1          # ... above 400 targets
SECANT_TOL_RAD = 1e-5
SECANT_MAX_SOLVES = 16
SECANT_PROBE_RAD = math.radians(0.25)

SCENARIOS = ("demo", "10k")


def scenarios(quick: bool, only=SCENARIOS):
    out = []
    if "demo" in only:
        out.append(("demo 1k", lambda: read_targets(str(bundled_targets_path())), default_fleet, None, 1))
    if "10k" in only:
        out.append(("10k", lambda: scale_targets(0, 10_000, 20), lambda: scale_fleet(10), 20, None))
    return out


# --------------------------------------------------------------------------- table 1


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


class Transport:
    """One draw's high-resolution cost in transport form.

    The ``m_j`` targets (mass ``w_j``, 1 each when unweighted) against ``L m_j`` samples of
    mass ``1/L``, solved exactly by POT's network simplex: the same optimum as the
    assignment of the samples to the targets repeated ``L`` times (``check_transport_form``)
    on a problem ``L`` times smaller, and the same scale as the paper's cost
    (``m * W2^2``, as ``exact_cost``). Only the heading is searched: for any coupling the
    best translation aligns the means. Each solve is warm-started with the c-transform of
    the target duals of the nearest heading solved before (exact whatever they are).
    """

    def __init__(self, s, t, w):
        self.a, self.b = cloud(s, None), cloud(t, w)
        self.m = len(t)
        self.solved: dict[float, tuple[float, float, float]] = {}
        self.duals: list[tuple[float, np.ndarray]] = []

    def centred(self, theta: float) -> tuple[float, float, float]:
        """Cost per unit mass of the centred clouds at ``theta``, and the coupling's Kabsch sums."""
        theta = wrap(theta)
        hit = self.solved.get(theta)
        if hit is not None:
            return hit
        cost = cdist(self.a.pts @ rotation_matrix(theta).T, self.b.pts, "sqeuclidean")
        potentials = None
        if self.duals:
            _, v = min(self.duals, key=lambda e: abs(wrap(e[0] - theta)))
            potentials = (np.min(cost - v[None, :], axis=1), v)
        plan, _, v = emd(self.a.mass, self.b.mass, cost, potentials)
        rows, cols = np.nonzero(plan > 0.0)
        mass = plan[rows, cols]
        p, q = self.a.pts[rows], self.b.pts[cols]
        dot = float(mass @ (p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1]))
        cross = float(mass @ (p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]))
        hit = self.solved[theta] = (float(mass @ cost[rows, cols]), dot, cross)
        self.duals = (self.duals + [(theta, np.asarray(v, dtype=np.float64))])[-6:]
        return hit

    def cost(self, theta: float, d) -> float:
        value, _, _ = self.centred(theta)
        offset = rotation_matrix(theta) @ self.a.mean + np.asarray(d, dtype=np.float64) - self.b.mean
        return float(self.m * (value + offset @ offset))

    def translation(self, theta: float) -> np.ndarray:
        return self.b.mean - rotation_matrix(theta) @ self.a.mean

    def refine(self, theta: float) -> tuple[float, float]:
        """A local minimum of the cost over the heading from ``theta``: ``descend``, then
        probes ``SECANT_PROBE_RAD`` either side of the result, descending again from a probe
        that is lower (at most three times). Returns (heading, cost) of the least exact solve."""
        th, v = self.descend(theta)
        for _ in range(3):
            vb, tb = min((self.centred(th + s)[0], th + s) for s in (SECANT_PROBE_RAD, -SECANT_PROBE_RAD))
            if vb >= v:
                break
            th, v = self.descend(tb)
        return wrap(th), self.m * v

    def descend(self, theta: float) -> tuple[float, float]:
        """Secant steps on the derivative of the exact cost (the optimal coupling's sinusoid,
        by the envelope theorem) from ``theta``, a Kabsch step whenever the secant step is not
        downhill or not safely bounded. Returns (heading, cost per unit mass) of the least
        exact solve."""
        def slope(th):
            value, dot, cross = self.centred(th)
            return value, 2.0 * (dot * math.sin(th) - cross * math.cos(th)), math.atan2(cross, dot)

        th0 = theta
        v0, g0, phi = slope(th0)
        best = (v0, th0)
        th1 = th0 + wrap(phi - th0)
        for _ in range(SECANT_MAX_SOLVES):
            if abs(th1 - th0) < SECANT_TOL_RAD:
                break
            v1, g1, phi = slope(th1)
            best = min(best, (v1, th1))
            kabsch = wrap(phi - th1)
            step = kabsch
            if g1 != g0:
                secant = -g1 * (th1 - th0) / (g1 - g0)
                if secant * kabsch > 0.0 and abs(secant) <= 10.0 * abs(kabsch) + 1e-3:
                    step = secant
            th0, g0 = th1, g1
            th1 = th1 + step
        return best[1], best[0]


def check_transport_form() -> float:
    """The transport form against the assignment form on a small case: ``L m`` samples of
    mass ``1/L`` assigned one-to-one to the targets repeated ``L`` times. Returns the
    relative difference of the two optima (should be round-off)."""
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(7)
    m, L = 30, 8
    t = rng.normal(size=(m, 2)) * 20.0
    s = default_fleet().vehicles[0].sensor.sample(L * m, rng)
    worst = 0.0
    for theta, d in ((0.3, (1.0, -2.0)), (2.0, (0.0, 0.0))):
        moved = s @ rotation_matrix(theta).T + np.asarray(d)
        cost = cdist(moved, np.repeat(t, L, axis=0), "sqeuclidean")
        rows, cols = linear_sum_assignment(cost)
        assignment = float(cost[rows, cols].sum()) / L
        transport = Transport(s, t, None).cost(theta, d)
        worst = max(worst, abs(transport - assignment) / assignment,
                    abs(exact_cost(s, t, None, theta, d) - assignment) / assignment)
    if worst > 1e-9:
        raise AssertionError(f"transport form differs from the assignment form by {worst:.2e}")
    return worst


class Reference:
    """High-resolution costs of a pair and the best poses found for them, cached per pair.

    ``L = 6`` (the issue's reference): ``global`` on the problem, exact refinement from
    ``REFERENCE_STARTS`` headings and from the best planned pose. ``L = fine_l``: secant
    refinement (``Transport.refine``) from the distinct ``L = 6`` optima within
    ``CANDIDATES_WITHIN`` of the best and from the best planned heading. Either reference is
    the least cost found, planned and floor poses included.
    """

    def __init__(self, fine_l: int = FINE_L, fine_l_large: int = FINE_L_LARGE):
        self.fine_l, self.fine_l_large = fine_l, fine_l_large
        self.cache: dict = {}

    def key(self, i, members):
        return (i, members.tobytes())

    def fine_size(self, m: int) -> int:
        return (self.fine_l if m <= 400 else self.fine_l_large) * m

    def samples(self, result, i, j):
        members = result.clusters.members(j)
        k = self.key(i, members)
        hit = self.cache.get(k)
        if hit is None:
            t = result.local.xy_enu_m[members]
            w = None if np.all(result.local.weight == 1.0) else result.local.weight[members]
            sensor = result.fleet.vehicles[i].sensor
            s = sensor.sample(REFERENCE_L * len(t), np.random.default_rng([REFERENCE_SEED, i, j]))
            fine = sensor.sample(self.fine_size(len(t)), np.random.default_rng([REFERENCE_SEED + 2, i, j]))
            hit = self.cache[k] = {"s": s, "t": t, "w": w, "i": i, "j": j, "sensor": sensor,
                                   "search": None, "optima": [], "poses": [],
                                   "fine": Transport(fine, t, w), "fine_search": None, "fine_poses": []}
        return k, hit

    def cost(self, entry, heading, d):
        return exact_cost(entry["s"], entry["t"], entry["w"], heading, d)

    def score(self, entry, heading, d) -> tuple[float, float]:
        c6, cf = self.cost(entry, heading, d), entry["fine"].cost(heading, d)
        entry["poses"].append((heading, c6))
        entry["fine_poses"].append((heading, cf))
        return c6, cf

    def search(self, entry) -> None:
        """The ``L = 6`` search: ``global`` on the problem, exact refinement from
        ``REFERENCE_STARTS`` evenly spaced headings and from the best planned pose."""
        if entry["search"] is not None:
            return
        s, t, w = entry["s"], entry["t"], entry["w"]
        g = match_pair(s, t, w, method="global")
        optima = [(g.cost, g.heading_enu_rad)]
        a, b = cloud(s, None), cloud(t, w)
        guide = guide_for(a, b, 48)
        heading, _ = min(entry["poses"], key=lambda p: p[1])
        count = REFERENCE_STARTS if len(t) <= 400 else REFERENCE_STARTS_LARGE
        starts = [heading] + [2.0 * math.pi * h / count for h in range(count)]
        for th in starts:
            r = refine(a, b, th, rtol=1e-6, guide=guide)
            optima.append((len(t) * r.plan.value, r.theta))
        entry["optima"] = sorted(optima)
        entry["search"] = entry["optima"][0][0]

    def candidates(self, entry) -> list[float]:
        """Start headings of the fine searches: distinct ``L = 6`` optima near the best, and
        the planned heading that is best at high resolution."""
        self.search(entry)
        top = entry["optima"][0][0]
        out: list[float] = []
        for c, th in entry["optima"]:
            if c > (1.0 + CANDIDATES_WITHIN) * top or len(out) >= (
                    CANDIDATES_MAX if len(entry["t"]) <= 400 else CANDIDATES_MAX_LARGE):
                break
            if all(abs(wrap(th - o)) >= CANDIDATES_GAP_RAD for o in out):
                out.append(th)
        planned, _ = min(entry["fine_poses"], key=lambda p: p[1])
        if all(abs(wrap(planned - o)) >= math.radians(0.5) for o in out):
            out.append(planned)
        return out

    def fine_search(self, entry) -> None:
        if entry["fine_search"] is None:
            fine = entry["fine"]
            entry["fine_search"] = min((fine.refine(th) for th in self.candidates(entry)), key=lambda r: r[1])

    def best(self, entry) -> float:
        self.search(entry)
        return min([entry["search"]] + [c for _, c in entry["poses"]])

    def fine_best(self, entry) -> float:
        self.fine_search(entry)
        return min([entry["fine_search"][1]] + [c for _, c in entry["fine_poses"]])

    def floors(self, entry) -> tuple[float, float]:
        """Cost on each reference draw at the best pose of an independent draw of the same
        size (found by ``Transport.refine`` from the same candidate headings): how far the
        density-optimal pose can be from the optimum of the reference's own draw."""
        if "floor" not in entry:
            i, j, t, w, sensor = entry["i"], entry["j"], entry["t"], entry["w"], entry["sensor"]
            starts = self.candidates(entry)
            other = Transport(sensor.sample(len(entry["s"]), np.random.default_rng([REFERENCE_SEED + 1, i, j])),
                              t, w)
            th, _ = min((other.refine(x) for x in starts), key=lambda r: r[1])
            d = other.translation(th)
            c6 = self.cost(entry, th, d)
            entry["poses"].append((th, c6))
            self.fine_search(entry)
            other = Transport(sensor.sample(self.fine_size(len(t)),
                                            np.random.default_rng([REFERENCE_SEED + 3, i, j])), t, w)
            th, _ = min((other.refine(x) for x in starts + [entry["fine_search"][0]]), key=lambda r: r[1])
            cf = entry["fine"].cost(th, other.translation(th))
            entry["fine_poses"].append((th, cf))
            entry["floor"] = (c6, cf)
        return entry["floor"]


def _spreads(pairs_by_run):
    spread_m, spread_deg = {}, {}
    for pairs in pairs_by_run:
        for key, _, _, _, p in pairs:
            spread_m.setdefault(key, []).append((p.x_enu_m, p.y_enu_m))
            spread_deg.setdefault(key, []).append(p.heading_enu_rad)
    pos = [float(np.sqrt(np.mean(np.sum((np.array(v) - np.mean(v, axis=0)) ** 2, axis=1))))
           for v in spread_m.values() if len(v) >= 3]
    hd = [math.degrees(math.sqrt(-2.0 * math.log(max(abs(np.mean(np.exp(1j * np.array(v)))), 1e-12))))
          for v in spread_deg.values() if len(v) >= 3]
    return (f"{statistics.median(pos):.1f} / {max(pos):.1f}" if pos else "-",
            f"{statistics.median(hd):.1f} / {max(hd):.1f}" if hd else "-")


def pose_table(quick: bool, seeds: list[int], floor_scenarios: tuple[str, ...], only=SCENARIOS,
               fine_l: int = FINE_L, fine_l_large: int = FINE_L_LARGE) -> None:
    _log(f"transport form = assignment form on a small case (relative difference {check_transport_form():.1e})")
    rows = []
    for name, targets_fn, fleet_fn, k, workers in scenarios(quick, only):
        targets, fleet = targets_fn(), fleet_fn()
        plan(targets, fleet, seed=0, clusters=k, objective="emd", workers=workers)   # warm up
        ref = Reference(fine_l, fine_l_large)
        saved = matching.DEFAULT_SETTINGS
        modes = (("single draw (L=1)", 1), (f"stratified (L={saved.sample_strata})",
                                             saved.sample_strata))
        runs = {mode: [] for mode, _ in modes}
        try:
            for seed in seeds:                   # the two modes back to back, alternating order
                for mode, strata in (modes if seed % 2 == 0 else modes[::-1]):
                    # plan() matches with the module's default settings (in the pool too: forked)
                    matching.DEFAULT_SETTINGS = dataclasses.replace(saved, sample_strata=strata)
                    t0 = time.perf_counter()
                    r = plan(targets, fleet, seed=seed, clusters=k, objective="emd", workers=workers)
                    runs[mode].append((time.perf_counter() - t0, r))
        finally:
            matching.DEFAULT_SETTINGS = saved
        _log(f"{name}: planned")
        per_mode = {}
        for mode, _ in modes:
            scored = []
            for dt, r in runs[mode]:
                index_of = {v.name: i for i, v in enumerate(r.fleet.vehicles)}
                pairs = []
                for p in r.deployment.poses:
                    i = index_of[p.name]
                    key, entry = ref.samples(r, i, p.cluster)
                    c6, cf = ref.score(entry, p.heading_enu_rad, (p.x_enu_m, p.y_enu_m))
                    pairs.append((key, c6, cf, i, p))
                scored.append((dt, pairs))
            per_mode[mode] = scored
        _log(f"{name}: {len(ref.cache)} pairs scored")
        for n_done, entry in enumerate(ref.cache.values()):
            ref.fine_search(entry)
            _log(f"{name}: reference {n_done + 1}/{len(ref.cache)} ({len(entry['t'])} targets)")
        floors6, floors_fine = [], []
        if name in floor_scenarios:
            for n_done, entry in enumerate({key: None for _, pairs in per_mode[modes[-1][0]]
                                            for key, *_ in pairs}):
                ref.floors(ref.cache[entry])
                _log(f"{name}: floor {n_done + 1}")
            for _, pairs in per_mode[modes[-1][0]]:
                entries = [ref.cache[key] for key, *_ in pairs]
                floors6.append(sum(e["floor"][0] for e in entries) / sum(ref.best(e) for e in entries))
                floors_fine.append(sum(e["floor"][1] for e in entries) / sum(ref.fine_best(e) for e in entries))
        base = statistics.median(t for t, _ in per_mode[modes[0][0]])
        for mode, scored in per_mode.items():
            r6, rf, times = [], [], []
            for dt, pairs in scored:
                times.append(dt)
                entries = [ref.cache[key] for key, *_ in pairs]
                r6.append(sum(c for _, c, _, _, _ in pairs) / sum(ref.best(e) for e in entries))
                rf.append(sum(c for _, _, c, _, _ in pairs) / sum(ref.fine_best(e) for e in entries))
            pos, hd = _spreads(pairs for _, pairs in scored)
            rows.append([name, mode, f"{statistics.median(r6):.4f}", f"{max(r6):.4f}",
                         f"{statistics.median(rf):.4f}", f"{max(rf):.4f}",
                         f"{statistics.median(times):.3f}", pos, hd,
                         f"{statistics.median(times) / base:.2f}"])
        if floors6:
            rows.append([name, "floor: best pose of another draw of the same L",
                         f"{statistics.median(floors6):.4f}", f"{max(floors6):.4f}",
                         f"{statistics.median(floors_fine):.4f}", f"{max(floors_fine):.4f}",
                         "-", "-", "-", "-"])
    print_table(f"Pose quality under the QoS density (high-resolution costs: L m_j samples of mass 1/L, "
                f"L = {REFERENCE_L} and L = {fine_l} ({fine_l_large} above 400 targets); objective emd; "
                f"planner seeds {seeds[0]}..{seeds[-1]})",
                ["scenario", "pair samples", f"plan / ref L={REFERENCE_L}, median", "worst seed",
                 f"plan / ref L={fine_l}|{fine_l_large}, median", "worst seed", "plan s",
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
                        from missionplan.planning.deployment import enu_to_body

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
    ap.add_argument("--no-floors", action="store_true", help="skip the noise-floor rows")
    ap.add_argument("--fine-l", type=int, default=FINE_L,
                    help=f"samples per target of the high-resolution reference (default {FINE_L})")
    ap.add_argument("--fine-l-large", type=int, default=FINE_L_LARGE,
                    help=f"... above 400 targets (default {FINE_L_LARGE})")
    args = ap.parse_args(argv)
    n_pose = args.seeds or (3 if args.quick else 10)
    n_det = args.seeds or (3 if args.quick else 5)
    if args.only in (None, "detections"):
        detections_table(args.quick, list(range(n_det)), args.scenarios)
    if args.only in (None, "poses"):
        pose_table(args.quick, list(range(n_pose)), () if args.no_floors else ("demo 1k", "10k"),
                   args.scenarios, args.fine_l, args.fine_l_large)
    return 0


if __name__ == "__main__":
    sys.exit(main())
