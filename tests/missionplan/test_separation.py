"""The separation stage: launch pads, the predicted flight, and the resolution of conflicts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from missionplan import geo
from missionplan.errors import FleetError
from missionplan.planning import separation as S
from missionplan.planning.fleet import parse_fleet
from missionplan.planning.transit import plan_transit, transit_from_dict, transit_to_dict
from missionplan.types import Deployment, GeoOrigin, LaunchSpec, VehiclePose

ORIGIN = GeoOrigin(33.6590, -117.8495, 0.0)


def _pose(name: str, sysid: int, x: float, y: float, alt: float) -> VehiclePose:
    lat, lon = geo.from_enu_ground(ORIGIN, np.array([[x, y]]))
    return VehiclePose(name=name, sysid=sysid, sensor_kind="camera", cluster=sysid - 1, x_enu_m=x, y_enu_m=y,
                       heading_enu_rad=0.0, lat_deg=float(lat[0]), lon_deg=float(lon[0]), alt_m=alt, yaw_deg=0.0,
                       gimbal_pitch_deg=-40.0, cost=0.0)


def deployment(poses) -> Deployment:
    return Deployment(origin=ORIGIN, home_lat_deg=ORIGIN.lat_deg, home_lon_deg=ORIGIN.lon_deg,
                      poses=tuple(poses), idle=(), coverage_fraction=1.0, expected_detections=0.0, total_cost=0.0)


def closest(dep, transit, hold_s):
    names, times, tracks = S.predicted_tracks(dep, transit, hold_s=hold_s)
    return S.min_separation(tracks, names, times, 3.0)


def test_the_grid_is_centred_on_home_with_its_spacing_and_heading():
    off = S.grid_offsets_m(8, 8.0, 0.0)
    assert off.mean(axis=0) == pytest.approx([0.0, 0.0], abs=8.0 / 3)     # 3 x 3 less one
    d = np.hypot(*(off[:, None] - off[None]).T)
    assert d[~np.eye(8, dtype=bool)].min() == pytest.approx(8.0)
    assert S.grid_offsets_m(1, 8.0, 0.0).tolist() == [[0.0, 0.0]]         # alone: on home
    # rows along the compass heading: a heading of 90 deg turns north into east
    a, b = S.grid_offsets_m(2, 10.0, 0.0), S.grid_offsets_m(2, 10.0, 90.0)
    assert np.diff(a[:, 1])[0] == pytest.approx(10.0) and np.diff(b[:, 0])[0] == pytest.approx(10.0)


def _fleet(extra: str = "", pad: dict | None = None, launch: dict | None = None):
    cam = {"image_width_px": 4000, "image_height_px": 3000, "focal_length_mm": 4.5, "sensor_width_mm": 6.17,
           "sensor_height_mm": 4.55, "pitch_deg": -40}
    vs = [{"name": "a", "altitude_m": 30, "camera": cam}, {"name": "b", "altitude_m": 30, "camera": cam}]
    if pad:
        vs[1]["pad"] = pad
    data = {"vehicle": vs}
    if launch is not None:
        data["launch"] = launch
    return parse_fleet(data, "fleet.toml")


def test_fleet_pads_explicit_or_on_the_grid():
    lat, lon = geo.from_enu_ground(ORIGIN, np.array([[30.0, -20.0]]))
    fleet = _fleet(pad={"lat": float(lat[0]), "lon": float(lon[0])}, launch={"spacing_m": 12, "heading_deg": 90})
    assert fleet.launch.spacing_m == 12 and fleet.vehicles[1].pad_lat_deg == pytest.approx(float(lat[0]))
    dep = deployment([_pose("a", 1, 100, 0, 30), _pose("b", 2, -100, 0, 30)])
    pads = S.launch_pads(dep, fleet)
    assert pads["b"] == pytest.approx((30.0, -20.0), abs=1e-6)
    assert pads["a"] == pytest.approx((0.0, 0.0), abs=1e-9)                 # alone on the grid: home


@pytest.mark.parametrize("launch, key", [({"spacing_m": 4}, "launch.spacing_m"),
                                         ({"spacing_m": 8, "separation_h_m": 9}, "launch.spacing_m"),
                                         ({"speed": 3}, "launch.speed"),
                                         ({"climb_mps": 0}, "launch.climb_mps")])
def test_fleet_launch_errors_name_the_key(launch, key):
    with pytest.raises(FleetError) as exc:
        _fleet(launch=launch)
    assert key in str(exc.value)


def test_a_bad_pad_names_the_vehicle_key():
    with pytest.raises(FleetError, match=r"vehicle\[2\]\.pad"):
        _fleet(pad={"lat": 33.0})


def test_the_motion_model_times_take_off_legs_hold_and_landing():
    dep = deployment([_pose("a", 1, 100.0, 0.0, 30.0)])
    tr = plan_transit(dep, pads_enu_m={"a": (0.0, 0.0)})
    f = S.keyframes(S.variant(tr.vehicles[0], dep.poses[0], ORIGIN, None, 0, 0, 10.0), dep.poses[0],
                    S.Speeds.defaults("ardupilot"), 10.0)
    climb = 30 / 2.5
    leg = 100 / 10 + 10 / 2.5                     # cruise + accelerating and braking
    land = 20 / 1.5 + 10 / 0.5                    # fast above LAND_ALT_LOW, slow below
    assert f[-1, 0] == pytest.approx(climb + leg + 10 + leg + land)
    assert f[-1, 1:].tolist() == pytest.approx([0.0, 0.0, 0.0])


def test_separated_straight_legs_stay_as_they_are():
    dep = deployment([_pose("a", 1, -100, 0, 30), _pose("b", 2, 100, 0, 30)])
    tr = plan_transit(dep, pads_enu_m={"a": (-5.0, 0.0), "b": (5.0, 0.0)})
    out = S.deconflict(dep, tr, LaunchSpec(), hold_s=20)
    rec = out.separation
    assert rec["resolution"] == ["none: the straight legs are separated"]
    assert rec["extra_flight_time_s"] == 0.0
    assert out.predicted_min_separation_m == pytest.approx(10.0, abs=0.01)       # the pads
    assert all(v.land for v in out.vehicles)


def test_crossing_legs_are_resolved_and_the_prediction_says_how():
    # the poses swapped across the field: the two straight legs overlap head-on at one altitude
    dep = deployment([_pose("a", 1, 150, 0, 30), _pose("b", 2, -150, 0, 30)])
    tr = plan_transit(dep, pads_enu_m={"a": (-5.0, 0.0), "b": (5.0, 0.0)})
    straight = closest(dep, S.deconflict(dep, tr, LaunchSpec(separation_h_m=0.0), hold_s=20), 20)
    assert straight.distance_m < 1.0                                  # they would meet
    out = S.deconflict(dep, tr, LaunchSpec(), hold_s=20)
    rec = out.separation
    assert rec["straight_min_separation_m"] < 1.0
    assert rec["separated"] and out.predicted_min_separation_m >= 5.0
    assert set(rec["resolution"]) & {"transit altitudes", "ordered departures", "ordered returns"}
    assert rec["extra_flight_time_s"] > 0
    # the prediction of the resolved legs, made again from them, agrees
    again = closest(dep, out, 20)
    assert again is None or again.distance_m == pytest.approx(out.predicted_min_separation_m)
    # and the legs carry it: b flies higher, or one of them waits
    b = out.for_vehicle("b")
    waits = [w for v in out.vehicles for w in (*v.outbound, *v.inbound) if w.hold_s > 0]
    assert b.alt_m > 30.0 or out.for_vehicle("a").alt_m > 30.0 or waits
    for v in out.vehicles:                           # every point located
        assert all(math.isfinite(w.lat_deg) for w in (*v.outbound, *v.inbound))
    # plan.json round trip keeps the waits and the record
    back = transit_from_dict(transit_to_dict(out))
    assert back.vehicles == out.vehicles and back.separation == rec


def test_missions_carry_the_resolution_and_land_on_the_pad():
    from missionplan.operations import MissionPolicy, build_missions

    dep = deployment([_pose("a", 1, 150, 0, 30), _pose("b", 2, -150, 0, 30)])
    tr = S.deconflict(dep, plan_transit(dep, pads_enu_m={"a": (-5.0, 0.0), "b": (5.0, 0.0)}), LaunchSpec(), hold_s=20)
    from dataclasses import replace

    missions = build_missions(replace(dep, transit=tr), MissionPolicy(hold_s=20, autopilot="ardupilot"))
    for m, v in zip(missions, tr.vehicles):
        assert (m.home_lat_deg, m.home_lon_deg) == (v.pad_lat_deg, v.pad_lon_deg)   # home = pad
        last = m.items[-1]
        assert last.command == 21 and (last.x, last.y) == (round(v.pad_lat_deg * 1e7), round(v.pad_lon_deg * 1e7))
        takeoff = next(it for it in m.items if it.command == 22)
        assert takeoff.z == pytest.approx(v.alt_m)
        holds = sorted(it.param1 for it in m.items if it.command == 16 and it.param1 > 0)
        assert holds == sorted(round(w.hold_s) for w in (*v.outbound, *v.inbound) if w.hold_s > 0)
