"""Tests of the rigid earth-mover matcher (problem (2) of the paper)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from missionplan.planning import executor, matching, rotation, transport
from missionplan.errors import InfeasibleError, InputError
from missionplan.planning.matching import exact_cost, match_matrix, match_pair


# --------------------------------------------------------------------------- clouds


def trapezoid(n: int, rng: np.random.Generator, altitude_m: float = 30.0) -> np.ndarray:
    """Camera-like footprint in the body frame: +x forward, near rows denser (1/range^2)."""
    x0, x1 = 0.5 * altitude_m, 2.5 * altitude_m
    out = np.empty((0, 2))
    while out.shape[0] < n:
        x = rng.uniform(x0, x1, 4 * n)
        y = rng.uniform(-1.4 * altitude_m, 1.4 * altitude_m, 4 * n)
        half = 0.3 * altitude_m + 0.45 * x
        keep = (np.abs(y) <= half) & (rng.uniform(0, 1, x.size) < (x0 / x) ** 2)
        out = np.vstack([out, np.stack([x[keep], y[keep]], 1)])
    return out[:n]


def cardioid(n: int, rng: np.random.Generator, max_range_m: float = 40.0) -> np.ndarray:
    out = np.empty((0, 2))
    while out.shape[0] < n:
        r = rng.uniform(2.0, max_range_m, 4 * n)
        a = rng.uniform(-math.pi, math.pi, 4 * n)
        keep = rng.uniform(0, 1, r.size) < 0.5 * (1.0 + np.cos(a))
        out = np.vstack([out, np.stack([r[keep] * np.cos(a[keep]), r[keep] * np.sin(a[keep])], 1)])
    return out[:n]


def elongated(n: int, rng: np.random.Generator) -> np.ndarray:
    """An elongated, slightly bent cluster in ENU around (300, -200)."""
    u = rng.normal(size=n) * 60.0
    v = rng.normal(size=n) * 12.0 + 0.004 * u * u
    a = rng.uniform(0, 2 * math.pi)
    c, s = math.cos(a), math.sin(a)
    return np.stack([c * u - s * v + 300.0, s * u + c * v - 200.0], 1)


def rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def moved(samples: np.ndarray, theta: float, d) -> np.ndarray:
    return samples @ rot(theta).T + np.asarray(d)


def angle_error_deg(a: float, b: float) -> float:
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


# --------------------------------------------------------------------------- pose recovery


ANGLES_DEG = [-170.0, -120.0, -45.0, 10.0, 60.0, 95.0, 135.0, 160.0, 178.0, 180.0]


@pytest.mark.parametrize("angle_deg", ANGLES_DEG)
def test_global_recovers_a_known_rotation_and_translation(angle_deg):
    seed = int(angle_deg) % 1000
    rng = np.random.default_rng(seed)
    s = trapezoid(120, rng)
    d = np.array([250.0, -80.0])
    theta = math.radians(angle_deg)
    t = rng.permutation(moved(s, theta, d))
    m = match_pair(s, t, method="global")
    assert angle_error_deg(m.heading_enu_rad, theta) < 1e-6, (seed, m)
    np.testing.assert_allclose(m.translation_enu_m, d, atol=1e-6, err_msg=f"seed {seed}")
    assert m.cost < 1e-6, (seed, m.cost)
    assert m.method == "global" and m.n_samples == 120 and m.n_targets == 120
    assert m.converged and m.starts > 1 and m.iterations >= 1


@pytest.mark.parametrize("angle_deg", [-150.0, 100.0, 170.0])
def test_global_recovers_the_pose_of_noisy_resampled_targets(angle_deg):
    """Targets are a different draw of the same density, moved, plus noise."""
    seed = 7 + int(abs(angle_deg))
    rng = np.random.default_rng(seed)
    s = trapezoid(200, rng, altitude_m=40.0)
    d = np.array([-120.0, 310.0])
    theta = math.radians(angle_deg)
    t = moved(trapezoid(200, rng, altitude_m=40.0), theta, d) + rng.normal(size=(200, 2)) * 0.5
    m = match_pair(s, t, method="global")
    assert angle_error_deg(m.heading_enu_rad, theta) < 4.0, (seed, math.degrees(m.heading_enu_rad))
    assert np.linalg.norm(m.translation_enu_m - d) < 4.0, (seed, m.translation_enu_m)


@pytest.mark.slow
@pytest.mark.parametrize("angle_deg", [-100.0, 35.0])
def test_global_on_a_cluster_big_enough_for_the_finer_warm_start(angle_deg):
    """From WARM_FINE_MIN_POINTS the full-size solves are warm-started by a finer coreset."""
    n = matching.DEFAULT_SETTINGS.warm_fine_min_points + 20
    seed = 9 + int(abs(angle_deg))
    rng = np.random.default_rng(seed)
    s = trapezoid(n, rng, altitude_m=40.0)
    d = np.array([80.0, -260.0])
    theta = math.radians(angle_deg)
    t = moved(trapezoid(n, rng, altitude_m=40.0), theta, d) + rng.normal(size=(n, 2)) * 0.5
    m = match_pair(s, t, method="global")
    assert m.method == "global" and m.n_targets == n
    # a fresh draw of the density: its optimum is some degrees off the generating pose
    assert angle_error_deg(m.heading_enu_rad, theta) < 10.0, (seed, math.degrees(m.heading_enu_rad))
    assert m.cost == pytest.approx(
        exact_cost(s, t, None, m.heading_enu_rad, m.translation_enu_m), rel=1e-9), seed
    ex = match_pair(s, t, method="exhaustive")
    assert m.cost <= ex.cost * (1 + 2e-3), (seed, m.cost, ex.cost)


@pytest.mark.parametrize("angle_deg", [120.0, 150.0, 170.0, 179.0])
def test_paper_baseline_fails_past_90_degrees(angle_deg):
    """The paper's single-start NN-ICP from R = I stays in the wrong basin; global does not."""
    seed = int(angle_deg)
    rng = np.random.default_rng(seed)
    s = trapezoid(150, rng)
    theta = math.radians(angle_deg)
    t = rng.permutation(moved(s, theta, [40.0, 25.0]))
    good = match_pair(s, t, method="global")
    paper = match_pair(s, t, method="paper")
    assert good.cost < 1e-6, (seed, good.cost)
    assert angle_error_deg(paper.heading_enu_rad, theta) > 30.0, (seed, paper)
    assert paper.cost > 1000.0 * max(good.cost, 1e-3), (seed, paper.cost, good.cost)
    assert paper.method == "paper" and paper.starts == 1


def test_paper_baseline_works_for_a_small_rotation():
    rng = np.random.default_rng(3)
    s = trapezoid(150, rng)
    t = moved(s, math.radians(8.0), [3.0, -2.0])
    paper = match_pair(s, t, method="paper")
    assert angle_error_deg(paper.heading_enu_rad, math.radians(8.0)) < 1e-6, paper
    assert paper.converged and paper.cost < 1e-6


@pytest.mark.parametrize("method", ["global", "exhaustive", "paper", "fast"])
def test_never_returns_a_reflection(method):
    """Targets are the mirror image of the samples: only a reflection would fit exactly."""
    rng = np.random.default_rng(11)
    s = trapezoid(100, rng)
    mirror = s * np.array([1.0, -1.0]) @ rot(0.7).T + np.array([50.0, 60.0])
    m = match_pair(s, mirror, method=method)
    r = rot(m.heading_enu_rad)
    assert np.isclose(np.linalg.det(r), 1.0)
    # The best proper rotation cannot fit a chiral footprint's mirror image.
    spread = float(np.sum((mirror - mirror.mean(0)) ** 2))
    assert m.cost > 0.01 * spread, (method, m.cost, spread)
    if method != "fast":
        assert m.cost == pytest.approx(exact_cost(s, mirror, None, m.heading_enu_rad,
                                                  m.translation_enu_m), rel=1e-9)


def test_mirror_cloud_best_rotation_equals_exhaustive():
    rng = np.random.default_rng(12)
    s = cardioid(90, rng)
    mirror = s * np.array([1.0, -1.0]) + np.array([10.0, -5.0])
    g = match_pair(s, mirror, method="global")
    ex = match_pair(s, mirror, method="exhaustive")
    assert g.cost <= ex.cost * (1 + 2e-3), (g.cost, ex.cost)
    assert ex.cost > 0.0


# --------------------------------------------------------------------------- optimality


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_global_is_as_good_as_exhaustive_on_elongated_clusters(seed):
    rng = np.random.default_rng(100 + seed)
    sampler = (trapezoid, cardioid)[seed % 2]
    t = elongated(70, rng)
    s = sampler(70, rng)
    g = match_pair(s, t, method="global")
    ex = match_pair(s, t, method="exhaustive")
    assert ex.starts == 180
    assert g.cost <= ex.cost * (1 + 2e-3), (seed, g.cost, ex.cost)
    # and the reference is a real optimum: no angle of a fine grid does better
    grid = np.linspace(-math.pi, math.pi, 361)
    mean_t, mean_s = t.mean(0), s.mean(0)
    best_grid = min(exact_cost(s, t, None, a, mean_t - rot(a) @ mean_s) for a in grid)
    assert ex.cost <= best_grid * (1 + 1e-9), (seed, ex.cost, best_grid)


def test_paper_baseline_is_worse_than_global_on_elongated_clusters():
    """Summed over a few pairs the single-start ICP is clearly worse (as DESIGN.md says)."""
    total_paper = total_global = 0.0
    for seed in range(6):
        rng = np.random.default_rng(200 + seed)
        t = elongated(120, rng)
        s = trapezoid(120, rng, altitude_m=45.0)
        total_paper += match_pair(s, t, method="paper").cost
        total_global += match_pair(s, t, method="global").cost
    assert total_paper > 1.2 * total_global, (total_paper, total_global)


@pytest.mark.parametrize("method", ["global", "exhaustive", "paper"])
def test_exact_cost_is_the_reported_cost(method):
    rng = np.random.default_rng(21)
    s, t = trapezoid(80, rng), elongated(80, rng)
    m = match_pair(s, t, method=method)
    assert m.cost == pytest.approx(exact_cost(s, t, None, m.heading_enu_rad,
                                              m.translation_enu_m), rel=1e-9)


def test_exact_cost_is_the_optimal_assignment_sum():
    rng = np.random.default_rng(22)
    s, t = rng.normal(size=(6, 2)), rng.normal(size=(6, 2)) + 3.0
    import itertools

    theta, d = 0.4, np.array([2.5, 3.5])
    p = moved(s, theta, d)
    brute = min(sum(np.sum((p[k] - t[perm[k]]) ** 2) for k in range(6))
                for perm in itertools.permutations(range(6)))
    assert exact_cost(s, t, None, theta, d) == pytest.approx(brute, rel=1e-12)


def test_translation_is_the_mean_difference():
    """For the returned angle, moving the translation off mean(t) - R mean(s) costs more."""
    rng = np.random.default_rng(23)
    s, t = cardioid(70, rng), elongated(70, rng)
    m = match_pair(s, t, method="global")
    np.testing.assert_allclose(m.translation_enu_m,
                               t.mean(0) - rot(m.heading_enu_rad) @ s.mean(0), atol=1e-9)
    for step in ([1.0, 0.0], [0.0, -1.0], [0.7, 0.7]):
        worse = exact_cost(s, t, None, m.heading_enu_rad, m.translation_enu_m + np.array(step))
        assert worse > m.cost


# --------------------------------------------------------------------------- weights, sizes


def test_equal_weights_equal_unweighted():
    rng = np.random.default_rng(31)
    s, t = trapezoid(70, rng), elongated(70, rng)
    plain = match_pair(s, t, method="global")
    weighted = match_pair(s, t, np.full(70, 2.5), method="global")
    assert weighted.cost == pytest.approx(plain.cost, rel=1e-9)
    assert angle_error_deg(weighted.heading_enu_rad, plain.heading_enu_rad) < 1e-6
    assert exact_cost(s, t, np.full(70, 0.3), 0.2, [1.0, 2.0]) == pytest.approx(
        exact_cost(s, t, None, 0.2, [1.0, 2.0]), rel=1e-9)


def test_integer_weights_equal_repeated_targets():
    """Weight k on a target is the same measure as k copies of it: same W2^2."""
    rng = np.random.default_rng(32)
    t = elongated(40, rng)
    w = rng.integers(1, 4, size=40)
    expanded = np.repeat(t, w, axis=0)
    s = trapezoid(int(w.sum()), rng)
    a = match_pair(s, t, w, method="global")
    b = match_pair(s, expanded, method="global")
    # cost = m * W2^2, with m = 40 targets on one side and sum(w) on the other
    assert a.cost / 40 == pytest.approx(b.cost / w.sum(), rel=2e-3), (a, b)
    assert exact_cost(s, t, w, b.heading_enu_rad, b.translation_enu_m) / 40 == pytest.approx(
        b.cost / w.sum(), rel=1e-9)


def test_heavy_weights_pull_the_pose():
    rng = np.random.default_rng(33)
    s = trapezoid(60, rng)
    t = np.vstack([rng.normal(size=(30, 2)) * 5 + [0, 0], rng.normal(size=(30, 2)) * 5 + [200, 0]])
    w = np.r_[np.full(30, 1.0), np.full(30, 50.0)]
    m = match_pair(s, t, w, method="global")
    assert m.translation_enu_m[0] > 100.0, m   # the heavy half wins


@pytest.mark.slow
def test_unequal_sizes_use_the_normalised_measures():
    rng = np.random.default_rng(34)
    t = elongated(60, rng)
    s = trapezoid(90, rng)
    m = match_pair(s, t, method="global")
    assert m.n_samples == 90 and m.n_targets == 60
    assert m.cost == pytest.approx(exact_cost(s, t, None, m.heading_enu_rad,
                                              m.translation_enu_m), rel=1e-9)
    ex = match_pair(s, t, method="exhaustive")
    assert m.cost <= ex.cost * (1 + 2e-3)


# --------------------------------------------------------------------------- fast, auto


@pytest.mark.slow
def test_fast_on_a_large_cluster_is_close_to_exact():
    seed = 41
    rng = np.random.default_rng(seed)
    theta = math.radians(140.0)
    d = np.array([500.0, 120.0])
    t = moved(trapezoid(1500, rng, altitude_m=50.0), theta, d) + rng.normal(size=(1500, 2))
    s = trapezoid(1500, rng, altitude_m=50.0)
    m = match_pair(s, t, method="fast")
    assert m.method == "fast" and m.n_targets == 1500
    assert angle_error_deg(m.heading_enu_rad, theta) < 3.0, (seed, m)
    exact = exact_cost(s, t, None, m.heading_enu_rad, m.translation_enu_m)
    assert abs(m.cost / exact - 1.0) < 0.1, (seed, m.cost, exact)
    truth = exact_cost(s, t, None, theta, t.mean(0) - rot(theta) @ s.mean(0))
    # well-matched clouds are the hardest case for a coreset: 1 degree is several percent
    assert exact <= truth * 1.08, (seed, exact, truth)


def test_auto_picks_by_size():
    rng = np.random.default_rng(42)
    small = match_pair(trapezoid(50, rng), elongated(50, rng))
    assert small.method == "global"
    n = matching.DEFAULT_SETTINGS.auto_fast_above + 1
    big = match_pair(trapezoid(n, rng), elongated(n, rng))
    assert big.method == "fast"


# --------------------------------------------------------------------------- internals


def test_sliced_bound_is_a_lower_bound_at_every_grid_angle():
    rng = np.random.default_rng(51)
    s, t = trapezoid(60, rng), elongated(60, rng)
    a, b = transport.cloud(s, None), transport.cloud(t, None)
    d = 24
    bound = rotation.sliced_bound(rotation.sliced_quantiles(a, d, 8),
                                   rotation.sliced_quantiles(b, d, 8))
    for h in range(d):
        theta = 2 * math.pi * h / d
        exact = exact_cost(s, t, None, theta, t.mean(0) - rot(theta) @ s.mean(0)) / 60
        assert bound[h] <= exact * (1 + 1e-9), (h, bound[h], exact)
    assert bound.max() > 0.3 * bound.min()   # and not trivially zero


def test_starts_are_spread_and_led_by_the_proxy_minimum():
    rng = np.random.default_rng(53)
    a = transport.cloud(trapezoid(150, rng), None)
    b = transport.cloud(elongated(150, rng), None)
    starts, screened = rotation.start_angles(a, b, 4)
    assert screened == matching.DEFAULT_SETTINGS.screen_directions + 2 and 1 <= len(starts) <= 4
    for i, t in enumerate(starts):
        for u in starts[:i]:
            assert angle_error_deg(t, u) > math.degrees(matching.DEFAULT_SETTINGS.screen_gap_rad), starts
    bound = rotation.sliced_bound(rotation.sliced_quantiles(a, 120, 24),
                                   rotation.sliced_quantiles(b, 120, 24))
    best_grid = 2 * math.pi * int(np.argmin(bound)) / 120
    # the proxy's grid minimum is a start, unless a principal-axis start beat it close by
    assert min(angle_error_deg(best_grid, t) for t in starts) <= 12.0, (best_grid, starts)
    assert rotation.start_angles(a, b, 4) == (starts, screened)     # cached spectra: same answer


@pytest.mark.parametrize("cells", [48, 96])
def test_warm_start_potentials_do_not_change_the_exact_coupling(cells):
    rng = np.random.default_rng(54)
    a = transport.cloud(trapezoid(260, rng), None)
    b = transport.cloud(elongated(260, rng), None)
    guide = transport.guide_for(a, b, cells)
    assert guide is not None and guide.gb.n == cells
    for theta in np.linspace(-3.0, 3.0, 5):
        cold = transport.couple(a, b, theta)
        warm = transport.couple(a, b, theta, guide)
        assert warm.value == pytest.approx(cold.value, rel=1e-12), (cells, theta)
        np.testing.assert_array_equal(np.sort(warm.cols), np.arange(260))


def test_overshooting_refinement_descends_and_stops_on_an_exact_fixed_point():
    rtol = 1e-4
    solves = {0.0: 0, 2.0: 0}
    for seed in range(3):
        rng = np.random.default_rng(55 + seed)
        s, t = trapezoid(200, rng), elongated(200, rng)
        a, b = transport.cloud(s, None), transport.cloud(t, None)
        guide = transport.guide_for(a, b, 48)
        theta0 = rotation.start_angles(a, b, 1)[0][0]
        first = transport.couple(a, b, theta0, guide)
        for overshoot in solves:
            r = rotation.refine(a, b, theta0, rtol=rtol, guide=guide, first=first,
                                 overshoot=overshoot)
            solves[overshoot] += r.solves
            assert r.converged and r.plan.value <= first.value, (seed, overshoot)
            # the reported value is the exact objective at the returned angle ...
            again = transport.couple(a, b, r.theta)
            assert r.plan.value == pytest.approx(again.value, rel=1e-12), (seed, overshoot)
            cost = exact_cost(s, t, None, r.theta, t.mean(0) - rot(r.theta) @ s.mean(0))
            assert cost == pytest.approx(200 * r.plan.value, rel=1e-9), (seed, overshoot)
            # ... and the best angle for its coupling would not lower it by more than rtol
            _, value_phi = rotation.kabsch(a, b, r.plan)
            assert r.plan.value - value_phi <= rtol * r.plan.value * (1 + 1e-9), seed
    # one of these starts creeps along a valley: the longer steps get there in fewer solves
    assert solves[2.0] < solves[0.0], solves


@pytest.mark.parametrize("weighted", [False, True])
def test_coreset_cells_have_equal_mass_and_keep_the_moments(weighted):
    rng = np.random.default_rng(52)
    x = elongated(500, rng)
    w = rng.uniform(0.1, 3.0, 500) if weighted else None
    c = transport.cloud(x, w)
    core = transport.coreset(c, 48)
    assert core.n == 48 and core.uniform
    np.testing.assert_allclose(core.pts.mean(0), 0.0, atol=1e-9)
    # variance = between-cell variance + within-cell distortion (equal cell masses)
    assert core.second + core.distortion == pytest.approx(c.second, rel=1e-9)
    assert 0.0 < core.distortion < 0.1 * c.second


# --------------------------------------------------------------------------- matrix


class Sampler:
    """A picklable sampler: (n, rng) -> (n, 2) body-frame samples."""

    def __init__(self, altitude_m: float):
        self.altitude_m = altitude_m

    def __call__(self, n, rng):
        return trapezoid(n, rng, self.altitude_m)


def clusters(seed: int, sizes=(60, 80, 70)):
    rng = np.random.default_rng(seed)
    return [elongated(n, rng) + [400.0 * j, 0.0] for j, n in enumerate(sizes)]


def test_match_matrix_solves_every_pair_with_n_equal_m():
    cl = clusters(61)
    samplers = [Sampler(20.0), Sampler(40.0)]
    mm = match_matrix(samplers, cl, method="global", seed=5, workers=1)
    assert mm.costs.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            m = mm.matches[i][j]
            assert m.n_samples == m.n_targets == cl[j].shape[0]
            assert mm.costs[i, j] == m.cost
            # the documented sample stream: L * m_j draws from default_rng([seed, i, j]),
            # stratified into m_j centroids
            per = matching.samples_per_target(cl[j].shape[0])
            draws = samplers[i](per * cl[j].shape[0], np.random.default_rng([5, i, j]))
            s = matching.stratify(draws, cl[j].shape[0])
            again = match_pair(s, cl[j], method="global")
            assert again.cost == m.cost and again.heading_enu_rad == m.heading_enu_rad


@pytest.mark.slow
def test_match_matrix_is_deterministic_and_independent_of_workers(monkeypatch):
    cl = clusters(62)
    samplers = [Sampler(20.0), Sampler(35.0), Sampler(50.0)]
    one = match_matrix(samplers, cl, method="global", seed=9, workers=1)
    again = match_matrix(samplers, cl, method="global", seed=9, workers=1)
    monkeypatch.setattr(executor, "POOL_MIN_WORK", 0)
    pooled = match_matrix(samplers, cl, method="global", seed=9, workers=2)
    np.testing.assert_array_equal(one.costs, again.costs)
    np.testing.assert_array_equal(one.costs, pooled.costs)
    for i in range(3):
        for j in range(3):
            assert one.matches[i][j].heading_enu_rad == pooled.matches[i][j].heading_enu_rad
    other = match_matrix(samplers, cl, method="global", seed=10, workers=1)
    assert not np.array_equal(one.costs, other.costs)


def test_match_matrix_weights_per_cluster():
    cl = clusters(63, sizes=(50, 50))
    samplers = [Sampler(30.0)]
    plain = match_matrix(samplers, cl, method="global", workers=1)
    equal = match_matrix(samplers, cl, [np.ones(50), None], method="global", workers=1)
    np.testing.assert_allclose(plain.costs, equal.costs, rtol=1e-9)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("samples, targets, weights, fragment", [
    (np.zeros((5, 3)), np.zeros((5, 2)), None, "samples_body_m: expected an (n, 2)"),
    (np.zeros((5, 2)), np.zeros(5), None, "targets_enu_m: expected an (n, 2)"),
    (np.zeros((0, 2)), np.zeros((5, 2)), None, "samples_body_m: no points"),
    (np.array([[0.0, 1.0], [np.nan, 2.0]]), np.zeros((2, 2)), None,
     "samples_body_m: row 1 is not finite"),
    (np.zeros((2, 2)), np.array([[0.0, 1.0], [3.0, np.inf]]), None,
     "targets_enu_m: row 1 is not finite"),
    (np.zeros((2, 2)), np.zeros((2, 2)), [1.0], "weights: expected shape (2,)"),
    (np.zeros((2, 2)), np.zeros((2, 2)), [1.0, np.nan], "weights: row 1"),
    (np.zeros((2, 2)), np.zeros((2, 2)), [1.0, -1.0], "weights: row 1"),
    (np.zeros((2, 2)), np.zeros((2, 2)), [0.0, 0.0], "weights sum to zero"),
    ([["a", "b"]], np.zeros((2, 2)), None, "samples_body_m: not an array of numbers"),
])
def test_bad_input_is_one_clear_input_error(samples, targets, weights, fragment):
    with pytest.raises(InputError) as err:
        match_pair(samples, targets, weights)
    assert fragment in str(err.value)
    assert "\n" not in str(err.value)


def test_unknown_method_and_bad_pose():
    s = np.zeros((3, 2))
    with pytest.raises(InputError, match="matcher 'icp' is unknown"):
        match_pair(s, s, method="icp")
    with pytest.raises(InputError, match="heading_enu_rad"):
        exact_cost(s, s, None, float("nan"), [0.0, 0.0])
    with pytest.raises(InputError, match="translation_enu_m"):
        exact_cost(s, s, None, 0.0, [0.0, 0.0, 1.0])


def test_match_matrix_bad_input():
    cl = clusters(64, sizes=(10, 12))
    with pytest.raises(InfeasibleError, match="no vehicles"):
        match_matrix([], cl)
    with pytest.raises(InfeasibleError, match="no clusters"):
        match_matrix([Sampler(20.0)], [])
    with pytest.raises(InputError, match="cluster 1: row 3 is not finite"):
        bad = cl[1].copy()
        bad[3, 0] = np.nan
        match_matrix([Sampler(20.0)], [cl[0], bad])
    with pytest.raises(InputError, match="vehicle 0: sampler returned 2 samples, 160 were asked"):
        match_matrix([lambda n, rng: np.zeros((2, 2))], cl, workers=1)
    with pytest.raises(InputError, match="vehicle 0 samples for cluster 0: row 0 is not finite"):
        match_matrix([lambda n, rng: np.full((n, 2), np.nan)], cl, workers=1)
    with pytest.raises(InputError, match="vehicle 1: sampler is not callable"):
        match_matrix([Sampler(20.0), 3], cl)
    with pytest.raises(InputError, match="clusters_w: 1 weight arrays for 2 clusters"):
        match_matrix([Sampler(20.0)], cl, [None])
    with pytest.raises(InputError, match="workers"):
        match_matrix([Sampler(20.0)], cl, workers=0)
    with pytest.raises(InputError, match="matcher 'best' is unknown"):
        match_matrix([Sampler(20.0)], cl, method="best")


# --------------------------------------------------------------------------- stratified samples


def test_stratify_cells_hold_equal_counts_and_keep_the_mean():
    rng = np.random.default_rng(70)
    pts = rng.normal(size=(16 * 37, 2)) * [40.0, 6.0] @ np.array([[0.8, -0.6], [0.6, 0.8]])
    s = matching.stratify(pts, 37)
    assert s.shape == (37, 2)
    np.testing.assert_allclose(s.mean(axis=0), pts.mean(axis=0), atol=1e-9)
    # every centroid is the mean of 16 distinct input points: the cells partition the input
    assert len({tuple(np.round(p, 9)) for p in s}) == 37
    # the spread is kept (a centroid quantisation only loses the within-cell variance)
    assert 0.9 < np.trace(np.cov(s.T)) / np.trace(np.cov(pts.T)) < 1.0
    assert np.array_equal(matching.stratify(pts[:37], 37), pts[:37])
    with pytest.raises(InputError, match="do not split"):
        matching.stratify(pts[:40], 37)


@pytest.mark.slow
def test_stratified_samples_fit_the_density_better_than_single_draws():
    """Scored on an independent high-resolution draw, stratified poses cost less than the
    poses fitted to one draw of n (the draw-to-draw noise moves the best pose)."""
    rng = np.random.default_rng(71)
    t = elongated(120, rng)
    sampler = Sampler(30.0)
    hires = sampler(8 * 120, np.random.default_rng(999))
    single, strat = [], []
    for seed in range(8):
        for out, s in ((single, sampler(120, np.random.default_rng([seed, 0, 0]))),
                       (strat, matching.pair_samples(sampler, 120, seed, 0, 0))):
            m = match_pair(s, t, method="global")
            out.append(exact_cost(hires, t, None, m.heading_enu_rad, m.translation_enu_m))
    assert np.mean(strat) < np.mean(single)
    assert np.std(strat) < np.std(single)


# --------------------------------------------------------------------------- settings


def test_default_settings_are_what_every_plan_uses_and_other_settings_reach_the_solvers():
    rng = np.random.default_rng(71)
    s, t = trapezoid(80, rng), elongated(80, rng)
    plain = match_pair(s, t)
    again = match_pair(s, t, settings=matching.MatcherSettings())
    assert (again.cost, again.heading_enu_rad) == (plain.cost, plain.heading_enu_rad)
    assert plain.method == "global"
    # a lower switch to the coreset path is honoured by match_pair ...
    low = matching.MatcherSettings(auto_fast_above=50)
    assert match_pair(s, t, settings=low).method == "fast"
    # ... and by match_matrix, in this process and in the pool's workers
    cl = clusters(72)
    for workers in (1, 2):
        mm = match_matrix([Sampler(30.0)], cl, seed=1, workers=workers, settings=low)
        assert {m.method for row in mm.matches for m in row} == {"fast"}, workers
    # fewer ICP steps for the paper's baseline: its iteration cap follows the settings
    one = match_pair(s, t, method="paper", settings=matching.MatcherSettings(paper_max_iterations=1))
    assert one.iterations == 1 and not one.converged


@pytest.mark.parametrize("field, value", [("global_starts", 0), ("screen_plateau", -0.1),
                                          ("refine_rtol", float("nan")), ("lsa_max_points", 2.5)])
def test_bad_settings_are_one_line_input_errors_naming_the_field(field, value):
    with pytest.raises(InputError, match=rf"matcher settings: {field} must be"):
        matching.MatcherSettings(**{field: value})


def test_executor_pool_size_workers_and_chunks():
    assert executor.pool_size(8, executor.POOL_MIN_WORK - 1) == 1
    assert executor.pool_size(8, executor.POOL_MIN_WORK) == 8
    assert executor.pool_size(8, executor.POOL_MIN_WORK, cap=3) == 3
    assert executor.pool_size(1, 10 * executor.POOL_MIN_WORK) == 1
    with pytest.raises(InputError, match="workers: must be >= 1, got 0"):
        executor.resolve_workers(0)
    assert executor.resolve_workers(None) >= 1
    parts = executor.chunks(np.array([5.0, 1.0, 1.0, 1.0, 1.0, 1.0]), 2)
    assert [i for p in parts for i in p] == list(range(6)) and len(parts) == 2
    with pytest.raises(InputError, match="workers: must be >= 1"):
        match_matrix([Sampler(30.0)], clusters(73), workers=0)
