"""Re-planning the survivors: the lost removed, the pipeline's detections plan and the ascent
from where they are as candidates, the choice (within the tolerance of the best detections,
the shortest flight), seeded."""

import numpy as np
import pytest

from missionplan.errors import InfeasibleError
from missionplan.planning.fleet import default_fleet, fleet_from_dict, fleet_to_dict
from missionplan.planning.pipeline import plan
from missionplan.planning.replan import replan
from missionplan.planning.targets import parse_targets


@pytest.fixture(scope="module")
def scene():
    """400 targets in four blobs, the default fleet (four cameras) and its plan."""
    rng = np.random.default_rng(7)
    centres = [(33.6600, -117.8520), (33.6572, -117.8462), (33.6606, -117.8488), (33.6585, -117.8500)]
    rows = ["lat,lon"]
    for lat, lon in centres:
        for d in rng.normal(0.0, 0.00018, size=(100, 2)):
            rows.append(f"{lat + d[0]:.8f},{lon + d[1]:.8f}")
    targets = parse_targets("\n".join(rows), "blobs.csv")
    fleet = default_fleet()
    first = plan(targets, fleet, seed=0, objective="detections", workers=1)
    return targets, fleet, first


def test_the_fleet_record_of_a_plan_gives_the_same_fleet_back():
    fleet = default_fleet()
    back = fleet_from_dict(fleet_to_dict(fleet))
    assert [(v.name, v.sysid, v.altitude_m, v.sensor.describe()) for v in back.vehicles] == \
        [(v.name, v.sysid, v.altitude_m, v.sensor.describe()) for v in fleet.vehicles]


def test_the_survivors_are_replanned_deterministically_within_the_tolerance(scene):
    targets, fleet, first = scene
    dep = first.deployment
    a = replan(targets, fleet, ["uav3"], {}, current=dep, seed=0, workers=1)
    b = replan(targets, fleet, ["uav3"], {}, current=dep, seed=0, workers=1)
    assert [p.name for p in a.deployment.poses] == ["uav1", "uav2", "uav4"]
    assert [(p.lat_deg, p.lon_deg, p.yaw_deg) for p in a.deployment.poses] == \
        [(p.lat_deg, p.lon_deg, p.yaw_deg) for p in b.deployment.poses]
    best = max(c.detections for c in a.candidates)
    assert a.detections >= 0.99 * best
    within = [c for c in a.candidates if c.detections >= 0.99 * best]
    assert sum(a.flight_m.values()) == pytest.approx(min(c.flight_m for c in within))
    assert a.detections >= 0.99 * a.fresh_detections
    # the lost vehicle's share is partly made up: better than leaving the survivors where they are
    assert a.hold_detections < a.detections < a.before_detections
    assert a.lost == ("uav3",) and {c.label for c in a.candidates} == {"fresh plan, seed 0", "from where they are"}


@pytest.mark.slow
def test_tolerance_trades_detections_for_flight(scene):
    targets, fleet, first = scene
    dep = first.deployment
    strict = replan(targets, fleet, ["uav1"], {}, current=dep, seed=0, tolerance=0.0, workers=1)
    loose = replan(targets, fleet, ["uav1"], {}, current=dep, seed=0, tolerance=1.0, workers=1)
    assert strict.detections == pytest.approx(max(c.detections for c in strict.candidates))
    assert sum(loose.flight_m.values()) == pytest.approx(min(c.flight_m for c in loose.candidates))
    assert sum(loose.flight_m.values()) <= sum(strict.flight_m.values())


@pytest.mark.slow
def test_current_positions_are_where_the_flight_is_measured_from(scene):
    targets, fleet, first = scene
    dep = first.deployment
    p2 = next(p for p in dep.poses if p.name == "uav2")
    moved = {"uav2": (p2.lat_deg + 0.001, p2.lon_deg, p2.yaw_deg)}          # 111 m north of its pose
    r = replan(targets, fleet, ["uav3"], moved, current=dep, seed=0, tolerance=0.0, workers=1)
    same = replan(targets, fleet, ["uav3"], {}, current=dep, seed=0, tolerance=0.0, workers=1)
    if r.chosen == same.chosen:
        assert r.flight_m["uav2"] != pytest.approx(same.flight_m["uav2"])


def test_nobody_left_is_infeasible(scene):
    targets, fleet, first = scene
    with pytest.raises(InfeasibleError, match="every vehicle"):
        replan(targets, fleet, [v.name for v in fleet.vehicles], {}, current=first.deployment)
