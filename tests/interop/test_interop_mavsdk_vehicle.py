"""MAVSDK as the vehicle (autopilot component, mission_raw_server) receives our uploads."""

from __future__ import annotations

import pytest

from missionplan.vehicles.mission import build_mission
from missionplan import operations as ops
from missionplan.types import NullSink, VehiclePose

pytestmark = [pytest.mark.interop, pytest.mark.slow, pytest.mark.timeout(120)]


def _mission(sysid: int, autopilot: str, *, yaw_deg: float = 45.0):
    pose = VehiclePose(f"uav{sysid}", sysid, "camera", 0, 0.0, 0.0, 0.0,
                       47.3977 + 0.0001 * sysid, 8.5455 - 0.0001 * sysid, 30.0 + sysid,
                       yaw_deg, -60.0, 1.0)
    return build_mission(pose, autopilot=autopilot, home_lat_deg=47.397, home_lon_deg=8.545,
                         hold_s=10)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavsdk_vehicle_receives_exactly_our_items(mavsdk_vehicles, free_port, item_equal,
                                                   autopilot):
    port = free_port()
    vehicle = mavsdk_vehicles(1, f"udpout://127.0.0.1:{port}")
    mission = _mission(1, autopilot)
    events = []

    class Sink(NullSink):
        def event(self, topic, payload, time_ns=None):
            events.append((topic, payload))

    conn, options = f"udpin:127.0.0.1:{port}", ops.LinkOptions(heartbeat_timeout_s=10)
    with ops.GroundStation(conn, options=options, recorder=Sink()) as gs:
        results = gs.upload([mission])
    assert results[0].ok and results[0].verified, results[0]
    assert vehicle.got.wait(5), "MAVSDK never reported an incoming mission"
    result, received = vehicle.missions[-1]
    assert result.name == "SUCCESS"
    assert len(received) == len(mission.items)
    for ours, theirs in zip(mission.items, received):
        assert item_equal(ours, theirs), (ours, theirs)
    acks = [p for t, p in events if t == "mission_ack"]
    assert acks and acks[0]["result"] == "ACCEPTED" and acks[0]["sysid"] == 1
    (res,) = [p for t, p in events if t == "upload_result"]
    assert res["ok"] and res["verified"] and res["autopilot"] == "generic"
    # And MAVSDK serves it back to our downloader unchanged.
    back = ops.download(conn, 1, options=options).items
    assert len(back) == len(mission.items)
    assert all(item_equal(a, b) for a, b in zip(mission.items, back))


def test_two_mavsdk_vehicles_share_one_udpin_link(mavsdk_vehicles, free_port, item_equal):
    port = free_port()
    vehicles = {s: mavsdk_vehicles(s, f"udpout://127.0.0.1:{port}") for s in (2, 3)}
    missions = [_mission(2, "px4", yaw_deg=10.0), _mission(3, "px4", yaw_deg=200.0)]
    with ops.GroundStation(f"udpin:127.0.0.1:{port}", options=ops.LinkOptions(heartbeat_timeout_s=10)) as gs:
        results = gs.upload(missions)
    assert [r.ok and r.verified for r in results] == [True, True], results
    for m in missions:
        v = vehicles[m.sysid]
        assert v.got.wait(5)
        _, received = v.missions[-1]
        assert all(item_equal(a, b) for a, b in zip(m.items, received))
        assert len(received) == len(m.items)
