"""The simulated vehicle's fence (mission_type 1), rally points (2) and parameters, with
ArduPilot's and PX4's rules, driven from the independent test ground station."""

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from missionplan.types import MissionItem
from sitl.mock_vehicle import MockVehicle

HOME = (33.6405, -117.8443)


def _at(north_m, east_m):
    return (HOME[0] + north_m / 111_320.0, HOME[1] + east_m / (111_320.0 * math.cos(math.radians(HOME[0]))))


def vertex(seq, cmd, count, north_m, east_m, frame=0):
    lat, lon = _at(north_m, east_m)
    return MissionItem(seq, frame, cmd, 0, 1, float(count), 0, 0, 0, round(lat * 1e7), round(lon * 1e7), 0.0, 1)


def square(seq0, cmd, n0, e0, size):
    corners = [(n0, e0), (n0, e0 + size), (n0 + size, e0 + size), (n0 + size, e0)]
    return [vertex(seq0 + k, cmd, 4, n, e) for k, (n, e) in enumerate(corners)]


def the_fence():
    """An inclusion square round home, an exclusion square and an exclusion circle (the layout
    ArduCopter 4.7 SITL accepted and read back)."""
    inc = square(0, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, -200, -200, 400)
    exc = square(4, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 50, 50, 30)[:3]
    exc = [MissionItem(**{**it.__dict__, "param1": 3.0}) for it in exc]
    lat, lon = _at(-80, 60)
    circle = MissionItem(7, 0, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 0, 1, 15.0, 0, 0, 0,
                         round(lat * 1e7), round(lon * 1e7), 0.0, 1)
    return inc + exc + [circle]


def rally(seq, north_m, east_m, alt_m):
    lat, lon = _at(north_m, east_m)
    return MissionItem(seq, 3, M.MAV_CMD_NAV_RALLY_POINT, 0, 1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7),
                       alt_m, 2)


@pytest.fixture(params=["ardupilot", "px4"])
def vehicle(request):
    with MockVehicle(1, autopilot=request.param, home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                     speedup=20.0, ready_after_s=1.0) as v:
        yield v


def test_fence_and_rally_upload_and_read_back(vehicle, gcs_factory):
    g = gcs_factory(vehicle.address)
    fence = the_fence()
    assert g.upload(fence, mission_type=1)["ack"] == M.MAV_MISSION_ACCEPTED
    points = [rally(0, 20, 20, 20.0), rally(1, -30, 10, 25.0)]
    assert g.upload(points, mission_type=2)["ack"] == M.MAV_MISSION_ACCEPTED
    got = g.download(mission_type=1)
    assert [(m.command, m.x, m.y, m.param1) for m in got] == [(it.command, it.x, it.y, it.param1) for it in fence]
    assert all(m.mission_type == 1 for m in got)
    if vehicle.autopilot == "ardupilot":
        assert {m.frame for m in got} == {0}                       # read back in frame 0, z 0
    back = g.download(mission_type=2)
    assert [(m.x, m.y, m.z) for m in back] == [(p.x, p.y, p.z) for p in points]
    assert [it.command for it in vehicle.fence] == [it.command for it in fence] and len(vehicle.rally) == 2
    # the mission is untouched by the other types
    assert g.download(mission_type=0) == [] or vehicle.mission == []


def test_two_vertex_polygon_refused_and_old_fence_kept(vehicle, gcs_factory):
    g = gcs_factory(vehicle.address)
    fence = the_fence()
    assert g.upload(fence, mission_type=1)["ack"] == M.MAV_MISSION_ACCEPTED
    two = [vertex(0, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 2, 10, 10),
           vertex(1, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 2, 10, 20)]
    result = g.upload(two, mission_type=1)["ack"]
    if vehicle.autopilot == "ardupilot":
        assert result == M.MAV_MISSION_ERROR
        texts = [m.text for m in g.drain(0.2) + g.received if m.get_type() == "STATUSTEXT"]
        assert "Invalid vertex count (2)" in texts
        assert len(vehicle.fence) == len(fence)                   # the previous fence stays
    else:
        assert result == M.MAV_MISSION_ACCEPTED                   # PX4 stores it as sent


@pytest.mark.parametrize("broken, why", [
    ("split", "Received incorrect type"), ("count", "Unexpected vertex count want=4 got=3"),
    ("radius", "Non-positive circle radius"), ("short", "Incorrect item count")])
def test_ardupilot_fence_rules(broken, why, gcs_factory):
    with MockVehicle(1, autopilot="ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1]) as v:
        g = gcs_factory(v.address)
        fence = the_fence()
        if broken == "split":              # a circle in the middle of the inclusion polygon
            fence = fence[:2] + [MissionItem(**{**fence[7].__dict__, "seq": 2})] + \
                [MissionItem(**{**it.__dict__, "seq": it.seq + 1}) for it in fence[2:7]]
        elif broken == "count":
            fence[1] = MissionItem(**{**fence[1].__dict__, "param1": 3.0})
        elif broken == "radius":
            fence[7] = MissionItem(**{**fence[7].__dict__, "param1": 0.0})
        else:
            fence = fence[:3]
        assert g.upload(fence, mission_type=1)["ack"] == M.MAV_MISSION_ERROR
        assert any(m.get_type() == "STATUSTEXT" and m.text.startswith(why) for m in g.received + g.drain(0.2))
        assert v.fence == []


def test_px4_leaves_out_a_zone_that_does_not_contain_home(gcs_factory):
    with MockVehicle(1, autopilot="px4", home_lat_deg=HOME[0], home_lon_deg=HOME[1]) as v:
        g = gcs_factory(v.address)
        far = square(0, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 500, 500, 100)
        assert g.upload(far, mission_type=1)["ack"] == M.MAV_MISSION_ACCEPTED
        texts = [m.text for m in g.received + g.drain(0.2) if m.get_type() == "STATUSTEXT"]
        assert "Geofence invalid, doesn't contain Home position" in texts
        assert len(v.fence) == 4 and v._typed[1].active == []


def test_clear_by_type(vehicle, gcs_factory):
    g = gcs_factory(vehicle.address)
    assert g.upload(the_fence(), mission_type=1)["ack"] == M.MAV_MISSION_ACCEPTED
    assert g.upload([rally(0, 20, 20, 20.0)], mission_type=2)["ack"] == M.MAV_MISSION_ACCEPTED
    assert g.clear(mission_type=2) == M.MAV_MISSION_ACCEPTED
    assert vehicle.rally == [] and len(vehicle.fence) == 8
    assert g.clear(mission_type=M.MAV_MISSION_TYPE_ALL) == M.MAV_MISSION_ACCEPTED
    assert vehicle.fence == []


def test_parameters_set_and_read_back(vehicle, gcs_factory):
    g = gcs_factory(vehicle.address)
    name = b"FENCE_ENABLE" if vehicle.autopilot == "ardupilot" else b"GF_ACTION"
    ptype = M.MAV_PARAM_TYPE_INT8 if vehicle.autopilot == "ardupilot" else M.MAV_PARAM_TYPE_INT32
    import struct

    value = 1.0 if vehicle.autopilot == "ardupilot" else struct.unpack("<f", struct.pack("<i", 3))[0]
    g.send(g.mav.param_set_encode(1, 1, name, value, ptype))
    got = g.wait("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == name.decode())
    assert got is not None and got.param_value == value
    assert vehicle.params[name.decode()] == (1.0 if vehicle.autopilot == "ardupilot" else 3.0)
    g.send(g.mav.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32))
    assert g.wait("PARAM_VALUE", 0.5, cond=lambda m: m.param_id == "NO_SUCH_PARAM") is None
    g.send(g.mav.param_request_read_encode(1, 1, name, -1))
    assert g.wait("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == name.decode()) is not None


def test_an_enabled_fence_holds_arming_until_position_then_checks_the_breach(gcs_factory):
    with MockVehicle(1, autopilot="ardupilot", home_lat_deg=HOME[0], home_lon_deg=HOME[1],
                     speedup=1.0, ready_after_s=1000.0) as v:
        g = gcs_factory(v.address)
        g.send(g.mav.param_set_encode(1, 1, b"FENCE_ENABLE", 1.0, M.MAV_PARAM_TYPE_INT8))
        assert g.wait("PARAM_VALUE", 2.0) is not None
        fm = v.flight
        reasons = fm.readiness.arm_reasons(fm.readiness.ready_after_s - 1.0, "GUIDED")
        assert "Arm: Fence requires position" in reasons
        fm.readiness._next_prearm_s = 0.0
        assert fm.readiness.prearm_due(fm.readiness.ready_after_s - 1.0, "GUIDED", False) == \
            "PreArm: Fence enabled, need position estimate"
        # with a position, a fence that leaves the vehicle outside says so
        far = square(0, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 500, 500, 100)
        assert g.upload(far, mission_type=1)["ack"] == M.MAV_MISSION_ACCEPTED
        assert "Arm: Vehicle breaching Polygon fence" in fm.readiness.arm_reasons(
            fm.readiness.ready_after_s + 1.0, "GUIDED")
        assert g.upload(the_fence(), mission_type=1)["ack"] == M.MAV_MISSION_ACCEPTED
        assert fm.readiness.arm_reasons(fm.readiness.ready_after_s + 1.0, "GUIDED") == []
