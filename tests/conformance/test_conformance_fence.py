"""Conformance: fence (mission_type 1), rally points (2) and the fence parameters as ArduCopter
keeps them (run on the simulated vehicle and on the real ArduCopter SITL; see conftest.py).

The layout is the one measured on ArduCopter 4.7 (../shared/ardupilot/README.md): an inclusion
polygon of 4 vertices, an exclusion polygon of 3 and an exclusion circle of 15 m; two rally
points at 20 and 25 m.
"""

from __future__ import annotations

from pymavlink import mavutil

M = mavutil.mavlink
FENCE, RALLY = M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY


def e7(deg: float) -> int:
    return round(deg * 1e7)


def the_fence(vehicle) -> list[tuple]:
    rows = []
    for n, e in ((-200, -200), (-200, 200), (200, 200), (200, -200)):
        lat, lon = vehicle.offset(n, e)
        rows.append((M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 4, 0, 0, 0,
                     e7(lat), e7(lon), 0.0))
    for n, e in ((50, 50), (50, 80), (80, 65)):
        lat, lon = vehicle.offset(n, e)
        rows.append((M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 3, 0, 0, 0,
                     e7(lat), e7(lon), 0.0))
    lat, lon = vehicle.offset(-80, 60)
    rows.append((M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 15, 0, 0, 0, e7(lat), e7(lon), 0.0))
    return rows


def the_rally(vehicle) -> list[tuple]:
    out = []
    for (n, e), alt in (((20, 20), 20.0), ((-30, 10), 25.0)):
        lat, lon = vehicle.offset(n, e)
        out.append((M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_RALLY_POINT, 0, 0, 0, 0, e7(lat), e7(lon), alt))
    return out


def _rows(got) -> list[tuple]:
    return [(m.seq, m.frame, m.command, float(m.param1), m.x, m.y, round(float(m.z), 2), m.mission_type)
            for m in got]


def _retrying(link, vehicle, items, mission_type):
    """Upload until the vehicle has room (right after boot ArduPilot answers NO_SPACE)."""
    import time

    end = time.monotonic() + vehicle.wall_s(30.0)
    ack = None
    while time.monotonic() < end:
        ack = link.upload(items, mission_type=mission_type)
        if ack not in (M.MAV_MISSION_NO_SPACE, None):
            return ack
        time.sleep(0.1)
    return ack


# ----------------------------------------------------------------------------- scenarios

def scenario_fence_and_rally_round_trip(link, vehicle):
    link.heartbeat()
    fence, rally = the_fence(vehicle), the_rally(vehicle)
    return {"sent_fence": fence, "sent_rally": rally,
            "fence_ack": _retrying(link, vehicle, fence, FENCE), "fence": _rows(link.download(mission_type=FENCE)),
            "rally_ack": _retrying(link, vehicle, rally, RALLY), "rally": _rows(link.download(mission_type=RALLY))}


def scenario_two_vertex_polygon(link, vehicle):
    link.heartbeat()
    fence = the_fence(vehicle)
    first = _retrying(link, vehicle, fence, FENCE)
    lat, lon = vehicle.offset(10, 10)
    two = [(M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 2, 0, 0, 0, e7(lat), e7(lon), 0.0),
           (M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, 2, 0, 0, 0, e7(lat) + 300,
            e7(lon), 0.0)]
    refused = link.upload(two, mission_type=FENCE)
    link.pump_for(0.5)
    return {"first": first, "refused": refused, "after": _rows(link.download(mission_type=FENCE)),
            "texts": list(link.texts)}


def scenario_clear_fence(link, vehicle):
    link.heartbeat()
    _retrying(link, vehicle, the_fence(vehicle), FENCE)
    _retrying(link, vehicle, the_rally(vehicle), RALLY)
    cleared = link.clear(mission_type=FENCE)
    return {"cleared": cleared, "fence": len(link.download(mission_type=FENCE)),
            "rally": len(link.download(mission_type=RALLY))}


def scenario_fence_enabled_holds_arming_until_position(link, vehicle):
    link.heartbeat()
    link.request_streams()
    assert _retrying(link, vehicle, the_fence(vehicle), FENCE) == M.MAV_MISSION_ACCEPTED
    values = {}
    for name, value, ptype in (("FENCE_TYPE", 5, M.MAV_PARAM_TYPE_INT8), ("FENCE_ALT_MAX", 80.0, M.MAV_PARAM_TYPE_REAL32),
                               ("FENCE_MARGIN", 3.0, M.MAV_PARAM_TYPE_REAL32), ("FENCE_ENABLE", 1, M.MAV_PARAM_TYPE_INT8)):
        got = link.set_param(name, value, ptype)
        values[name] = None if got is None else float(got.param_value)
    armed_after, texts = link.arm_until_accepted(vehicle, within_vehicle_s=120.0)
    if armed_after is not None:
        link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    return {"values": values, "armed_after": armed_after, "texts": texts}


# ----------------------------------------------------------------------------- tests

def test_fence_and_rally_upload_and_read_back_item_for_item(run_on):
    got = run_on(scenario_fence_and_rally_round_trip)
    assert got["fence_ack"] == M.MAV_MISSION_ACCEPTED
    assert got["rally_ack"] == M.MAV_MISSION_ACCEPTED
    # read back item for item: frame 0 (GLOBAL), the vertex count or radius, positions exact, z 0
    assert got["fence"] == [(k, M.MAV_FRAME_GLOBAL, r[1], float(r[2]), r[6], r[7], 0.0, FENCE)
                            for k, r in enumerate(got["sent_fence"])]
    # rally points: frame 3 (relative to home), altitudes as sent (whole metres)
    assert got["rally"] == [(k, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, r[1], 0.0, r[6], r[7], r[8], RALLY)
                            for k, r in enumerate(got["sent_rally"])]


def test_a_two_vertex_polygon_is_refused_and_the_previous_fence_stays(run_on):
    got = run_on(scenario_two_vertex_polygon)
    assert got["first"] == M.MAV_MISSION_ACCEPTED
    assert got["refused"] == M.MAV_MISSION_ERROR
    assert len(got["after"]) == 8 and [r[2] for r in got["after"]][:4] == [5001] * 4
    assert any(t.startswith("Invalid vertex count (2)") for t in got["texts"]), got["texts"]


def test_clear_by_type_empties_only_that_type(run_on):
    got = run_on(scenario_clear_fence)
    assert got == {"cleared": M.MAV_MISSION_ACCEPTED, "fence": 0, "rally": 2}


def test_an_enabled_fence_reads_back_and_says_it_waits_for_a_position(run_on):
    got = run_on(scenario_fence_enabled_holds_arming_until_position)
    assert got["values"] == {"FENCE_TYPE": 5.0, "FENCE_ALT_MAX": 80.0, "FENCE_MARGIN": 3.0, "FENCE_ENABLE": 1.0}
    assert got["armed_after"] is not None, got["texts"]
    fence_texts = [t for t in got["texts"] if "Fence" in t]
    assert any(t in ("PreArm: Fence enabled, need position estimate", "Arm: Fence requires position")
               for t in fence_texts), got["texts"]
