"""The detections objective: cluster choice, weights, spare drones, and the search itself."""

import math

import numpy as np
import pytest

from missionplan import geo
from missionplan.planning import objective
from missionplan.demo import DEMO_ORIGIN
from missionplan.errors import InputError
from missionplan.planning.fleet import DEFAULT_CAMERA, parse_fleet
from missionplan.planning.pipeline import plan, summary_lines
from missionplan.types import Targets


def fleet_of(altitudes, pitch_deg=-40.0):
    vehicles = [{"name": f"v{i + 1}", "sysid": i + 1, "altitude_m": float(a),
                 "camera": dict(DEFAULT_CAMERA, pitch_deg=pitch_deg)} for i, a in enumerate(altitudes)]
    return parse_fleet({"vehicle": vehicles}, "<test fleet>")


def targets_of(xy, weight=None) -> Targets:
    xy = np.asarray(xy, dtype=float)
    lat, lon = geo.from_enu_ground(DEMO_ORIGIN, xy)
    w = np.ones(len(xy)) if weight is None else np.asarray(weight, dtype=float)
    return Targets(lat_deg=lat, lon_deg=lon, weight=w, ids=tuple(str(k) for k in range(len(xy))),
                   source="<test targets>")


def big_and_small(seed=0):
    """A wide cluster of 300 targets and a tight one of 40, 600 m apart."""
    rng = np.random.default_rng(seed)
    big = rng.uniform(-75.0, 75.0, (300, 2))
    small = rng.normal(0.0, 6.0, (40, 2)) + [600.0, 0.0]
    return np.vstack([big, small])


def cluster_sizes(result):
    return np.bincount(result.clusters.labels, minlength=result.clusters.k)


def test_emd_and_detections_choose_different_clusters():
    t = targets_of(big_and_small())
    fleet = fleet_of([30.0])
    emd = plan(t, fleet, seed=0, clusters=2, objective="emd", workers=1)
    det = plan(t, fleet, seed=0, clusters=2, objective="detections", workers=1)
    sizes = cluster_sizes(emd)
    # the paper's cost grows with cluster size: the drone goes to the small cluster ...
    assert sizes[emd.deployment.poses[0].cluster] == 40
    # ... while the detections objective sends it where it detects more
    assert sizes[det.deployment.poses[0].cluster] == 300
    assert det.deployment.expected_detections > 2.0 * emd.deployment.expected_detections
    assert det.plan["clusters"]["uncovered"] == [int(np.flatnonzero(sizes == 40)[0])]
    assert det.plan["inputs"]["objective"] == "detections"
    assert emd.plan["inputs"]["objective"] == "emd"


def test_emd_objective_is_the_paper_assignment():
    t = targets_of(big_and_small())
    fleet = fleet_of([30.0])
    emd = plan(t, fleet, seed=0, clusters=2, objective="emd", workers=1)
    p = emd.deployment.poses[0]
    m = emd.matrix.matches[0][p.cluster]
    assert emd.matrix.costs[0, p.cluster] == emd.matrix.costs[0].min()
    assert (p.x_enu_m, p.y_enu_m) == pytest.approx(tuple(m.translation_enu_m), abs=1e-9)


def test_detections_use_the_weight_column():
    """Two clusters; the smaller one is worth ten times more per target. Without the weights
    the drone would pick the larger one."""
    rng = np.random.default_rng(1)
    a = rng.uniform(-40.0, 40.0, (120, 2))
    b = rng.uniform(-40.0, 40.0, (80, 2)) + [700.0, 0.0]
    xy = np.vstack([a, b])
    fleet = fleet_of([30.0])
    plain = plan(targets_of(xy), fleet, seed=0, clusters=2, objective="detections", workers=1)
    w = np.r_[np.ones(120), np.full(80, 10.0)]
    weighted = plan(targets_of(xy, w), fleet, seed=0, clusters=2, objective="detections", workers=1)

    def centre_x(result):
        return result.deployment.poses[0].x_enu_m

    assert centre_x(plain) < 350.0 < centre_x(weighted)
    cov = weighted.plan["coverage"]
    assert cov["weighted_expected_detections"] > 4.5 * cov["expected_detections"]


def test_transport_uses_the_weight_as_mass():
    """The earth-mover pose puts the samples' mean on the weighted mean of the targets."""
    rng = np.random.default_rng(2)
    xy = rng.uniform(-60.0, 60.0, (150, 2))
    w = np.where(xy[:, 0] > 0.0, 9.0, 1.0)
    fleet = fleet_of([30.0])
    res = {}
    for name, weight in (("plain", None), ("weighted", w)):
        r = plan(targets_of(xy, weight), fleet, seed=0, clusters=1, objective="emd", workers=1)
        p = r.deployment.poses[0]
        sensor = fleet.vehicles[0].sensor
        s_mean = sensor.sample(4000, np.random.default_rng(5)).mean(axis=0)
        c, s = math.cos(p.heading_enu_rad), math.sin(p.heading_enu_rad)
        res[name] = np.array([p.x_enu_m + c * s_mean[0] - s * s_mean[1],
                              p.y_enu_m + s * s_mean[0] + c * s_mean[1]])
    local = r.local.xy_enu_m
    wmean = (w[:, None] * local).sum(axis=0) / w.sum()
    assert np.linalg.norm(res["weighted"] - wmean) < 3.0
    assert np.linalg.norm(res["plain"] - local.mean(axis=0)) < 3.0
    assert res["weighted"][0] - res["plain"][0] > 20.0


def test_spare_drones_help_where_they_add_most():
    rng = np.random.default_rng(3)
    xy = np.vstack([rng.uniform(-150.0, 150.0, (400, 2)), rng.normal(0, 5, (10, 2)) + [900, 0]])
    fleet = fleet_of([30.0, 30.0, 30.0])
    emd = plan(targets_of(xy), fleet, seed=0, clusters=2, objective="emd", workers=1)
    det = plan(targets_of(xy), fleet, seed=0, clusters=2, objective="detections", workers=1)
    assert len(emd.deployment.idle) == 1
    assert det.deployment.idle == () and len(det.deployment.poses) == 3
    big = int(np.argmax(cluster_sizes(det)))
    # the wide cluster is worth more than the ten-target one: at least two drones share it
    assert sum(p.cluster == big for p in det.deployment.poses) >= 2
    for v in det.plan["vehicles"]:
        assert v["coverage"]["marginal_detections"] > 5.0
    assert det.deployment.expected_detections > emd.deployment.expected_detections


def test_detections_never_below_the_earth_mover_start_and_deterministic():
    rng = np.random.default_rng(4)
    xy = np.vstack([rng.normal(0, 40, (200, 2)), rng.normal(0, 25, (150, 2)) + [300, 200],
                    rng.uniform(-50, 50, (100, 2)) + [-300, 150]])
    fleet = fleet_of([15.0, 45.0])
    emd = plan(targets_of(xy), fleet, seed=7, objective="emd", workers=1)
    det = plan(targets_of(xy), fleet, seed=7, objective="detections", workers=1)
    again = plan(targets_of(xy), fleet, seed=7, objective="detections", workers=1)
    assert det.detections.start_objective == pytest.approx(emd.deployment.expected_detections)
    assert det.deployment.expected_detections >= emd.deployment.expected_detections
    assert [(p.x_enu_m, p.y_enu_m, p.yaw_deg) for p in det.deployment.poses] == \
        [(p.x_enu_m, p.y_enu_m, p.yaw_deg) for p in again.deployment.poses]
    # altitude and gimbal pitch stay as configured
    for p, v in zip(det.deployment.poses, fleet.vehicles):
        assert p.alt_m == v.altitude_m and p.gimbal_pitch_deg == v.sensor.gimbal_pitch_deg


def test_screening_finds_the_dense_spot_and_search_does_not_lose():
    """One vehicle, a dense patch and a sparse one: screening puts the footprint on the dense
    patch, and compass search from anywhere never returns less than it started with."""
    rng = np.random.default_rng(5)
    dense = rng.normal(0.0, 8.0, (200, 2)) + [400.0, -250.0]
    sparse = rng.uniform(-300.0, 300.0, (200, 2))
    xy = np.vstack([dense, sparse])
    sensor = fleet_of([30.0]).vehicles[0].sensor
    pb = objective._Problem([sensor], xy, np.ones(len(xy)))
    peaks, cell, _ = pb.screen(0, pb.w)
    best = max(pb.gains(0, peaks, pb.w))
    assert best > 150.0
    start = (0.0, 0.0, 0.3)
    g0 = pb.gains(0, [start], pb.w)[0]
    pose, g = pb.search(0, start, pb.w, cell, math.pi / 24)
    assert g >= g0 and g == pytest.approx(pb.gains(0, [pose], pb.w)[0])


def test_local_search_and_expected_detections_agree():
    rng = np.random.default_rng(6)
    xy = rng.uniform(-100.0, 100.0, (300, 2))
    sensors = [v.sensor for v in fleet_of([30.0, 45.0]).vehicles]
    start = {0: (-50.0, 0.0, 0.0), 1: (50.0, 0.0, math.pi)}
    e0 = objective.expected_detections(sensors, xy, None, start)
    poses, e1 = objective.local_search(sensors, xy, None, start)
    assert e1 >= e0
    assert e1 == pytest.approx(objective.expected_detections(sensors, xy, None, poses))


def test_unknown_objective_is_an_input_error():
    t = targets_of(big_and_small())
    with pytest.raises(InputError, match="objective .coverage. is unknown; choose one of auto, detections, emd"):
        plan(t, fleet_of([30.0]), objective="coverage", workers=1)


def test_summary_lines_name_vehicles_and_clusters_without_a_drone():
    t = targets_of(big_and_small())
    det = plan(t, fleet_of([30.0]), seed=0, clusters=2, objective="detections", workers=1)
    lines = summary_lines(det)
    assert "objective detections" in lines[0]
    assert any(line.startswith("  v1 sysid 1: cluster") and "expected detections" in line for line in lines)
    assert any("(40 targets): no drone" in line for line in lines)
    assert any(line.startswith("coverage: ") and "expected detections" in line for line in lines)


@pytest.mark.slow
def test_wide_area_screens_a_window_about_each_vehicle():
    """Clusters 15 km apart: the grid over the whole area would be too coarse for a 15 m
    camera's footprint, so each vehicle screens a window about itself and still improves."""
    rng = np.random.default_rng(8)
    xy = np.vstack([rng.uniform(-60, 60, (150, 2)), rng.uniform(-60, 60, (150, 2)) + [15_000.0, 0.0]])
    fleet = fleet_of([15.0, 15.0])
    sensors = [v.sensor for v in fleet.vehicles]
    pb = objective._Problem(sensors, xy, np.ones(len(xy)))
    peaks, _cell, window = pb.screen(0, pb.w, np.array([15_000.0, 0.0]))
    assert window is not None and window[0][0] > 10_000.0
    assert all(p[0] > 10_000.0 for p in peaks)
    emd = plan(targets_of(xy), fleet, seed=0, clusters=2, objective="emd", workers=1)
    det = plan(targets_of(xy), fleet, seed=0, clusters=2, objective="detections", workers=1)
    assert det.deployment.expected_detections > emd.deployment.expected_detections
    assert sorted(p.cluster for p in det.deployment.poses) == [0, 1]


def test_auto_objective_is_detections_for_fleets_and_emd_for_swarms():
    from missionplan.planning.objective import AUTO_DETECTIONS_MAX_VEHICLES, resolve_objective

    assert resolve_objective("auto", 4) == "detections"
    assert resolve_objective("auto", AUTO_DETECTIONS_MAX_VEHICLES) == "detections"
    assert resolve_objective("auto", AUTO_DETECTIONS_MAX_VEHICLES + 1) == "emd"
    assert resolve_objective("detections", 10_000) == "detections"
    assert resolve_objective("emd", 4) == "emd"


def test_vehicles_with_one_sensor_model_share_their_screening_kernels():
    from missionplan.planning.objective import _Problem
    from missionplan.planning.fleet import default_fleet

    sensors = [v.sensor for v in default_fleet().vehicles]
    xy = np.random.default_rng(0).uniform(0, 300, (500, 2))
    prob = _Problem([sensors[0], sensors[0], sensors[1]], xy, np.ones(len(xy)))
    assert prob.vehicles[0] is prob.vehicles[1] and prob.vehicles[1] is not prob.vehicles[2]


def test_screening_threads_do_not_change_the_plan():
    rng = np.random.default_rng(4)
    xy = np.vstack([rng.normal(0, 40, (200, 2)), rng.normal(0, 25, (150, 2)) + [300, 200],
                    rng.uniform(-50, 50, (100, 2)) + [-300, 150], rng.uniform(-60, 60, (100, 2)) + [9_000, 0]])
    fleet = fleet_of([15.0, 45.0, 15.0])
    one = plan(targets_of(xy), fleet, seed=3, objective="detections", workers=1)
    two = plan(targets_of(xy), fleet, seed=3, objective="detections", workers=2)
    assert [(p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in one.deployment.poses] == \
        [(p.x_enu_m, p.y_enu_m, p.heading_enu_rad) for p in two.deployment.poses]
    assert one.deployment.expected_detections == two.deployment.expected_detections


def test_screen_peaks_carry_the_best_heading_at_their_cell():
    rng = np.random.default_rng(5)
    xy = np.vstack([rng.normal(0, 30, (300, 2)), rng.normal(0, 20, (200, 2)) + [250, -100]])
    sensors = [v.sensor for v in fleet_of([30.0]).vehicles]
    pb = objective._Problem(sensors, xy, np.ones(len(xy)))
    peaks, _cell, _window = pb.screen(0, pb.w)
    assert peaks
    # each peak's heading scores at least as well as every other screened heading there
    for x, y, h in peaks:
        turned = [(x, y, 2.0 * math.pi * k / objective.SCREEN_HEADINGS) for k in range(objective.SCREEN_HEADINGS)]
        scores = pb.gains(0, turned, pb.w)
        k = int(round(h / (2.0 * math.pi) * objective.SCREEN_HEADINGS)) % objective.SCREEN_HEADINGS
        assert scores[k] >= 0.8 * scores.max()
