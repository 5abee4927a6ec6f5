"""Conformance: the mission protocol as ArduCopter behaves (run on the simulated vehicle and
on the real ArduCopter SITL; see conftest.py)."""

from __future__ import annotations

from typing import Any

from pymavlink import mavutil

M = mavutil.mavlink


def e7(deg: float) -> int:
    return round(deg * 1e7)


def small_mission(vehicle) -> list[tuple]:
    rows = vehicle.deployment_mission(hold_s=3)
    return rows


# ----------------------------------------------------------------------------- scenarios

def scenario_upload_right_after_boot(link, vehicle):
    link.heartbeat()                      # the first thing it says; upload at once
    items = small_mission(vehicle)
    acks = link.upload_retrying(items, vehicle, within_vehicle_s=30.0)
    return {"acks": acks, "texts": list(link.texts)}


def scenario_download_after_upload(link, vehicle):
    link.heartbeat()
    items = small_mission(vehicle)
    acks = link.upload_retrying(items, vehicle)
    assert acks[-1] == M.MAV_MISSION_ACCEPTED, acks
    early = link.download()
    home_known_early = "HOME_POSITION" in link.last
    home_msg = link.wait("HOME_POSITION", vehicle.wall_s(60.0))
    late = link.download()
    summary = lambda got: [(m.seq, m.frame, m.command, m.param1, m.param4, m.x, m.y,  # noqa: E731
                            round(m.z, 2), m.autocontinue) for m in got]
    return {"early": summary(early), "late": summary(late), "home_known_early": home_known_early,
            "home": None if home_msg is None else (home_msg.latitude, home_msg.longitude,
                                                   home_msg.altitude)}


def scenario_clear(link, vehicle):
    link.heartbeat()
    acks = link.upload_retrying(small_mission(vehicle), vehicle)
    assert acks[-1] == M.MAV_MISSION_ACCEPTED, acks
    before = len(link.download())
    cleared = link.clear()
    after = link.download()
    return {"before": before, "cleared": cleared, "after": len(after)}


def scenario_requests_in_flight(link, vehicle):
    """A read-back with four item requests sent at once (our ArduPilot read-back window):
    each is answered on its own, the same items as one by one."""
    link.heartbeat()
    acks = link.upload_retrying(small_mission(vehicle), vehicle)
    assert acks[-1] == M.MAV_MISSION_ACCEPTED, acks
    one_by_one = link.download()
    link.flush()
    link.m.mav.mission_request_list_send(link.sysid, 1, 0)
    cnt = link.wait("MISSION_COUNT", 3.0)
    got: dict[int, Any] = {}
    for seq in range(4):
        link.m.mav.mission_request_int_send(link.sysid, 1, seq, 0)
    for _ in range(8):
        m = link.wait("MISSION_ITEM_INT", 2.0)
        if m is None:
            break
        got[m.seq] = m
    acks_after = [m.type for m in [link.wait("MISSION_ACK", 0.3)] if m is not None]
    link.m.mav.mission_ack_send(link.sysid, 1, M.MAV_MISSION_ACCEPTED, 0)
    fields = lambda m: (m.seq, m.frame, m.command, m.param1, m.x, m.y, round(m.z, 2))  # noqa: E731
    return {"count": None if cnt is None else cnt.count, "seqs": sorted(got),
            "same": [fields(got[q]) == fields(one_by_one[q]) for q in sorted(got)],
            "acks": acks_after}


# ----------------------------------------------------------------------------- tests

def test_upload_right_after_boot_is_refused_no_space_then_accepted(run_on):
    got = run_on(scenario_upload_right_after_boot)
    acks = got["acks"]
    assert acks[0] == M.MAV_MISSION_NO_SPACE, f"first upload right after boot: {acks}"
    assert acks[-1] == M.MAV_MISSION_ACCEPTED, acks
    assert all(a == M.MAV_MISSION_NO_SPACE for a in acks[:-1]), acks
    assert "Only 0 items are supported" in got["texts"], got["texts"]


def test_download_gives_home_at_seq0_and_stored_fields(run_on):
    got = run_on(scenario_download_after_upload)
    assert got["home"] is not None, "no HOME_POSITION within 60 s of vehicle time"
    lat, lon, alt_mm = got["home"]
    home = (33.6405, -117.8443, 12.5)
    assert abs(lat - e7(home[0])) <= 2 and abs(lon - e7(home[1])) <= 2, got["home"]
    assert abs(alt_mm / 1000.0 - home[2]) < 0.5, got["home"]
    late = got["late"]
    assert len(late) == 6
    seq0 = late[0]
    assert seq0[1] == M.MAV_FRAME_GLOBAL and seq0[2] == M.MAV_CMD_NAV_WAYPOINT, seq0
    assert abs(seq0[5] - lat) <= 2 and abs(seq0[6] - lon) <= 2, (seq0, got["home"])
    assert abs(seq0[7] - alt_mm / 1000.0) < 0.5, (seq0, got["home"])
    # frames come back rewritten: relative-alt INT -> GLOBAL_RELATIVE_ALT, DO items -> 0
    assert [r[1] for r in late[1:]] == [M.MAV_FRAME_GLOBAL_RELATIVE_ALT] * 2 + [0, 0] + \
        [M.MAV_FRAME_GLOBAL_RELATIVE_ALT], late
    assert [r[2] for r in late] == [16, 22, 16, 115, 1000, 17]
    wp = late[2]
    assert wp[3] == 3 and wp[4] == 0, f"waypoint keeps its hold time and drops param4 yaw: {wp}"
    assert late[3][3] == 120 and late[4][3] == -50
    assert all(r[8] == 1 for r in late)
    # before home is set, seq 0 is all zeros (never the uploaded placeholder)
    assert len(got["early"]) == 6 and got["early"][1:] == late[1:]
    if not got["home_known_early"]:
        assert got["early"][0][5:8] == (0, 0, 0.0), got["early"][0]


def test_clear_empties_the_mission(run_on):
    got = run_on(scenario_clear)
    assert got["before"] == 6
    assert got["cleared"] == M.MAV_MISSION_ACCEPTED
    assert got["after"] == 0, got


def test_item_requests_in_flight_are_each_answered(run_on):
    """What our ArduPilot read-back relies on (DownloadTransfer window 4)."""
    got = run_on(scenario_requests_in_flight)
    assert got["count"] == 6, got
    assert got["seqs"] == [0, 1, 2, 3] and all(got["same"]), got
    assert got["acks"] == [], got
