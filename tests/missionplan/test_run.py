"""The run model: a vehicle of a run and the run, made once from the vehicles and the
connections, and what the operations, the progress display and the log take from it."""

from __future__ import annotations

from dataclasses import replace

import pytest

from missionplan.errors import InputError, LinkError
from missionplan.run import (MissionPolicy, Run, RunVehicle, VehicleKey, VehicleRow, check_connection_string,
                             parse_connection, vehicle_rows)
from missionplan.types import Deployment, GeoOrigin, Mission, VehiclePose


def _pose(name, sysid, link=None, autopilot=None):
    return VehiclePose(name=name, sysid=sysid, sensor_kind="camera", cluster=0, x_enu_m=0.0, y_enu_m=0.0,
                       heading_enu_rad=0.0, lat_deg=33.66, lon_deg=-117.85, alt_m=20.0, yaw_deg=90.0,
                       gimbal_pitch_deg=-40.0, cost=1.0, autopilot=autopilot, link=link)


def _dep(*poses):
    return Deployment(origin=GeoOrigin(33.66, -117.85, 0.0), home_lat_deg=33.659, home_lon_deg=-117.849,
                      poses=tuple(poses), idle=(), coverage_fraction=1.0, expected_detections=1.0, total_cost=1.0)


def test_a_run_over_two_links_gives_each_vehicle_its_label_connection_and_profile():
    dep = _dep(_pose("a1", 1, "north"), _pose("a2", 2, "north", autopilot="px4"), _pose("b1", 1, "south"))
    run = Run.connect(["north=udpin:0.0.0.0:14550", "south=udpin:0.0.0.0:14560"], dep)
    assert run.vehicles == (RunVehicle("a1", 1, "north", "udpin:0.0.0.0:14550", None),
                            RunVehicle("a2", 2, "north", "udpin:0.0.0.0:14550", "px4"),
                            RunVehicle("b1", 1, "south", "udpin:0.0.0.0:14560", None))
    assert [v.key for v in run.vehicles] == [VehicleKey(1, "north"), VehicleKey(2, "north"), VehicleKey(1, "south")]
    assert [v.label for v in run.vehicles] == ["a1 north:1", "a2 north:2", "b1 south:1"]
    assert run.labels == {"a1": "north", "a2": "north", "b1": "south"}
    assert run.key_of("b1", 1) == VehicleKey(1, "south") and run.key_of("zz", 7) == VehicleKey(7)
    # a profile forced for the run is every vehicle's; unique sysids: no labels at all
    run = Run.of(_dep(_pose("u1", 1), _pose("u2", 2, autopilot="px4")), "udpout:127.0.0.1:14550",
                 policy=MissionPolicy(autopilot="ardupilot"))
    assert [(v.link, v.connection, v.autopilot, v.label) for v in run.vehicles] == [
        (None, "udpout:127.0.0.1:14550", "ardupilot", "u1 sysid 1"),
        (None, "udpout:127.0.0.1:14550", "ardupilot", "u2 sysid 2")]


def test_a_run_not_connected_is_labelled_by_the_fleet_links_and_a_simulated_one_keeps_its_labels():
    dep = _dep(_pose("a1", 1, "north"), _pose("b1", 1, "south"))
    planned = Run.of(dep)
    assert [(v.link, v.connection) for v in planned.vehicles] == [("north", None), ("south", None)]
    sim = Run.one_link_each(_dep(_pose("uav1", 1), _pose("uav2", 1)))
    assert sim.labels == {"uav1": "uav1", "uav2": "uav2"} and sim.connections is None
    flying = sim.connected({"uav1": "udpout:127.0.0.1:5001", "uav2": "udpout:127.0.0.1:5002"})
    assert [(v.link, v.connection) for v in flying.vehicles] == [("uav1", "udpout:127.0.0.1:5001"),
                                                                 ("uav2", "udpout:127.0.0.1:5002")]
    assert Run.of(flying.vehicles, flying.connections).labels == flying.labels     # the same labels


def test_the_vehicles_a_run_is_made_from():
    m = Mission("m1", 3, "px4", (), 0.0, 0.0)
    assert vehicle_rows([_pose("a", 1, "n", "px4"), m, ("t", 4), ("u", 5, "s"), RunVehicle("r", 6, "w"),
                         VehicleRow("v", 7)]) == [
        VehicleRow("a", 1, "n", "px4"), VehicleRow("m1", 3, None, "px4"), VehicleRow("t", 4),
        VehicleRow("u", 5, "s"), VehicleRow("r", 6, "w"), VehicleRow("v", 7)]
    assert vehicle_rows(_dep(_pose("a", 1))) == [VehicleRow("a", 1)]
    with pytest.raises(TypeError, match="not a vehicle of a run: dict"):
        vehicle_rows([{"name": "a", "sysid": 1}])


def test_connection_strings():
    assert parse_connection("udpin:0.0.0.0:0") == ("udpin", "0.0.0.0", 0)
    assert parse_connection("tcp:127.0.0.1:5760") == ("tcp", "127.0.0.1", 5760)
    for bad, why in (("ftp:host:21", "expected udpin:HOST:PORT"), ("udpout:127.0.0.1:0", "outside 1..65535"),
                     ("tcp:host:x", "port 'x' is not a number"), ("udpin::14550", "expected udpin:HOST:PORT")):
        with pytest.raises(LinkError, match=why):
            parse_connection(bad)
        with pytest.raises(InputError, match=f"--to: bad connection string '{bad}'"):
            check_connection_string(bad, "--to")


def test_the_policy_block_reads_back_as_the_policy():
    ms = [Mission("a", 1, "px4", (), 0.0, 0.0), Mission("b", 2, "ardupilot", (), 0.0, 0.0)]
    for policy in (MissionPolicy(), MissionPolicy(autopilot="px4", hold_s=5.0), MissionPolicy(hold_s=30)):
        block = policy.plan_block(ms)
        assert block["autopilot_by_vehicle"] == {"a": "px4", "b": "ardupilot"}
        assert MissionPolicy.from_plan({"missions": block}) == policy
    assert MissionPolicy().forcing("px4") == MissionPolicy(autopilot="px4")
    assert MissionPolicy(autopilot="ardupilot").forcing("px4").autopilot == "ardupilot"
    assert replace(MissionPolicy(hold_s=3.0).forcing("px4"), autopilot=None) == MissionPolicy(hold_s=3.0)


def test_the_codec_mission_type_is_the_dialects():
    from pymavlink.dialects.v20 import ardupilotmega as m

    from missionplan import codec

    assert codec.MAV_MISSION_TYPE_MISSION == m.MAV_MISSION_TYPE_MISSION
