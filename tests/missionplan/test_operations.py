"""The operations API: the one mission policy, connection parsing, and the façade from Python."""

import pytest

from missionplan import operations as ops
from missionplan.errors import InputError
from missionplan.vehicles.mission import MAV_CMD_CONDITION_YAW
from missionplan.types import Deployment, GeoOrigin, VehiclePose
from sitl.mock_vehicle import MockVehicle


def _pose(sysid, autopilot=None, name=None):
    return VehiclePose(name=name or f"uav{sysid}", sysid=sysid, sensor_kind="camera", cluster=0, x_enu_m=0.0,
                       y_enu_m=0.0, heading_enu_rad=0.0, lat_deg=33.66 + sysid * 1e-4, lon_deg=-117.85,
                       alt_m=20.0, yaw_deg=90.0, gimbal_pitch_deg=-40.0, cost=1.0, autopilot=autopilot)


def _dep(*poses, alt_m=12.5):
    return Deployment(origin=GeoOrigin(33.66, -117.85, alt_m), home_lat_deg=33.659, home_lon_deg=-117.849,
                      poses=tuple(poses), idle=(), coverage_fraction=1.0, expected_detections=1.0, total_cost=1.0)


def test_which_profile_wins():
    dep = _dep(_pose(1), _pose(2, autopilot="px4"), _pose(3))
    # nothing forced: the fleet entry, else the HEARTBEAT, else ArduPilot
    ms = ops.build_missions(dep, ops.MissionPolicy(), detected={"uav1": "px4", "uav2": "ardupilot",
                                                                "uav3": "generic"})
    assert [m.autopilot for m in ms] == ["px4", "px4", "ardupilot"]
    # forced for the run: it wins over the fleet entry and the HEARTBEAT
    ms = ops.build_missions(dep, ops.MissionPolicy(autopilot="ardupilot"), detected={"uav1": "px4"})
    assert [m.autopilot for m in ms] == ["ardupilot"] * 3
    assert all(any(it.command == MAV_CMD_CONDITION_YAW for it in m.items) for m in ms)


def test_policy_from_plan_keeps_what_plan_was_told_unless_overridden():
    plan = {"missions": {"autopilot": "px4", "hold_s": 7.0}}
    assert ops.MissionPolicy.from_plan(plan) == ops.MissionPolicy(autopilot="px4", hold_s=7.0)
    assert ops.MissionPolicy.from_plan(plan, autopilot="ardupilot", hold_s=3.0) == \
        ops.MissionPolicy(autopilot="ardupilot", hold_s=3.0)
    assert ops.MissionPolicy.from_plan({}) == ops.MissionPolicy()
    with pytest.raises(InputError):
        ops.MissionPolicy(autopilot="inav")


def test_home_is_the_deployment_home_at_the_origin_altitude():
    (m,) = ops.build_missions(_dep(_pose(1), alt_m=12.5), ops.MissionPolicy(autopilot="ardupilot"))
    assert (m.home_lat_deg, m.home_lon_deg, m.home_alt_m) == (33.659, -117.849, 12.5)
    assert m.items[0].z == 12.5                       # ArduPilot's seq-0 home placeholder


def test_parse_connections():
    dep = _dep(_pose(1), _pose(2))
    assert ops.parse_connections(["udpout:127.0.0.1:14550"], dep) == "udpout:127.0.0.1:14550"
    assert ops.parse_connections(["uav1=tcp:127.0.0.1:5760", "2=tcp:127.0.0.1:5770"], dep) == \
        {"uav1": "tcp:127.0.0.1:5760", "uav2": "tcp:127.0.0.1:5770"}
    for bad, why in ((["uav1=tcp:127.0.0.1:5760"], r"no connection given for vehicle\(s\) uav2"),
                     (["uav9=tcp:127.0.0.1:1", "uav2=tcp:127.0.0.1:2"], "no vehicle, link or sysid"),
                     (["uav1=tcp:h:1", "1=tcp:h:2", "uav2=tcp:h:3"], "already has a connection"),
                     (["foo:bar"], "bad connection string")):
        with pytest.raises(InputError, match=why):
            ops.parse_connections(bad, dep)


def test_upload_and_fly_from_python_on_simulated_vehicles():
    """The README's few lines: a plan's deployment uploaded and flown through the API."""
    dep = _dep(_pose(1), _pose(2, autopilot="px4"))
    vs = [MockVehicle(1, autopilot="ardupilot", speedup=40, home_lat_deg=33.659, home_lon_deg=-117.849).start(),
          MockVehicle(2, autopilot="px4", speedup=40, home_lat_deg=33.659, home_lon_deg=-117.849).start()]
    try:
        conns = {v.sysid: v.connection_string for v in vs}
        rep = ops.upload(dep, conns)
        assert rep.ok and [m.autopilot for m in rep.missions] == ["ardupilot", "px4"]   # HEARTBEAT, fleet
        got = ops.download(conns[2], 2)
        assert got.autopilot == "px4" and len(got.items) == len(rep.missions[1].items)
        flown = ops.fly(dep, conns, settings=ops.FlightSettings(timeout_s=60))
        assert flown.ok, flown
        for f in flown.flights:
            assert f.position_error_m < 1.0 and abs(f.heading_error_deg) < 2.0
            assert f.gimbal_error_deg is not None and abs(f.gimbal_error_deg) < 2.0
        with pytest.raises(Exception, match="MISSION_ACK ERROR"):
            ops.clear(conns[1], 1)           # ArduPilot refuses to clear the mission it is flying
    finally:
        for v in vs:
            v.stop()


def _linked(name, sysid, link):
    from dataclasses import replace
    return replace(_pose(sysid, name=name), link=link)


def test_links_name_groups_of_vehicles_and_sysids_repeat_across_links():
    dep = _dep(_linked("a1", 1, "north"), _linked("a2", 2, "north"), _linked("b1", 1, "south"))
    assert ops.parse_connections(["north=udpin:0.0.0.0:14550", "south=udpin:0.0.0.0:14560"], dep) == \
        {"a1": "udpin:0.0.0.0:14550", "a2": "udpin:0.0.0.0:14550", "b1": "udpin:0.0.0.0:14560"}
    # a vehicle named on its own beside its link: refused, one connection per vehicle
    with pytest.raises(InputError, match="already has a connection"):
        ops.parse_connections(["north=udpin:0.0.0.0:1", "a1=udpin:0.0.0.0:2", "south=udpin:0.0.0.0:3"], dep)
    with pytest.raises(InputError, match="repeat across its links"):
        ops.parse_connections(["udpin:0.0.0.0:14550"], dep)
    with pytest.raises(InputError, match="sysid 1 is used on several links"):
        ops.parse_connections(["1=udpin:0.0.0.0:1", "a2=udpin:0.0.0.0:1", "b1=udpin:0.0.0.0:2"], dep)
    with pytest.raises(InputError, match="both have sysid 1 on udpin:0.0.0.0:1"):
        ops.parse_connections(["north=udpin:0.0.0.0:1", "south=udpin:0.0.0.0:1"], dep)


def test_two_links_with_the_same_sysids_upload_and_verify():
    dep = _dep(_linked("a1", 1, "north"), _linked("a2", 2, "north"), _linked("b1", 1, "south"),
               _linked("b2", 2, "south"))
    from sitl.fleet import MockFleet

    north, south = MockFleet(2, autopilot="px4").start(), MockFleet(2, autopilot="px4").start()
    try:
        n_conn, s_conn = north.connection_strings()[1], south.connection_strings()[1]
        conns = ops.parse_connections([f"north={n_conn}", f"south={s_conn}"], dep)
        rep = ops.upload(dep, conns, policy=ops.MissionPolicy(autopilot="px4"))
        assert rep.ok, rep.results
        assert [r.vehicle for r in rep.results] == ["a1", "a2", "b1", "b2"]
        # each fleet holds its own vehicles' missions: same sysids, different poses
        got_n = ops.download(n_conn, 1).items
        got_s = ops.download(s_conn, 1).items
        assert got_n != got_s
    finally:
        north.stop()
        south.stop()


def test_a_run_on_sitl_gives_each_transfer_step_more_re_requests_unless_told_otherwise():
    from missionplan.vehicles.upload import TransferSettings

    plain = ops.LinkOptions(heartbeat_timeout_s=7.0)
    sitl = ops.sitl_link_options(plain)
    assert sitl.transfer.retries == ops.SITL_TRANSFER_RETRIES > TransferSettings().retries
    assert sitl.transfer.attempts == ops.SITL_TRANSFER_ATTEMPTS > TransferSettings().attempts
    assert sitl.transfer.item_timeout_s == TransferSettings().item_timeout_s      # answers as fast
    assert sitl.heartbeat_timeout_s == 7.0 and plain.transfer is None
    mine = ops.LinkOptions(transfer=TransferSettings(retries=2))
    assert ops.sitl_link_options(mine) is mine
