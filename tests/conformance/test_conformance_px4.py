"""Conformance: PX4's mission protocol, readiness, mission start, flight, gimbal and RTL as PX4
v1.16 SIH behaves (run on the simulated PX4 and on the real PX4 SIH; see conftest.py). Every
check reads the vehicle's own telemetry; every wait runs on the vehicle's own clock."""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil

M = mavutil.mavlink
NAN = float("nan")
AUTO, MISSION, RTL = 4, 4, 5                 # PX4 main mode AUTO, sub modes MISSION / RTL
REFUSED = (M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED)
NORTH_M, EAST_M, ALT_M, YAW_DEG, PITCH_DEG = 30.0, 40.0, 20.0, 120.0, -50.0


def px4_mode(main: int, sub: int = 0) -> int:
    return main << 16 | sub << 24


def armed(hb) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def gimbal_pitch_deg(msg) -> float:
    w, x, y, z = msg.q
    return math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))


def px4_mission(vehicle, *, gimbal_control: bool = True, hold_alt_m: float = ALT_M,
                north_m: float = NORTH_M, east_m: float = EAST_M) -> list[tuple]:
    """PX4 deployment mission rows (frame, command, p1..p4, x, y, z): takeoff at home, waypoint
    at the pose with its yaw, gimbal control to the autopilot (``gimbal_control``), gimbal
    pitch, loiter at the pose with its yaw."""
    lat, lon = vehicle.offset(north_m, east_m)
    x, y = round(lat * 1e7), round(lon * 1e7)
    hx, hy = round(vehicle.home[0] * 1e7), round(vehicle.home[1] * 1e7)
    rel, mis = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_MISSION
    rows = [(rel, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, hx, hy, hold_alt_m),
            (rel, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, YAW_DEG, x, y, hold_alt_m)]
    if gimbal_control:
        rows.append((mis, M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1, 0, 0, 0.0))
    rows.append((mis, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, PITCH_DEG, 0, NAN, NAN, 12, 0, 0.0))
    rows.append((rel, M.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, YAW_DEG, x, y, hold_alt_m))
    return rows


def start_mission_until_accepted(link, vehicle, within_vehicle_s: float = 90.0):
    """MISSION_START (PX4 arms on it) once a vehicle second until accepted; (vehicle s of the
    acceptance or None, every result, the texts meanwhile)."""
    results: list[int | None] = []
    first_text = len(link.texts)
    start = link.vehicle_time_s() or 0.0

    def accepted() -> bool:
        results.append(link.command(M.MAV_CMD_MISSION_START, 0, 0, timeout_s=2.0))
        return results[-1] == M.MAV_RESULT_ACCEPTED

    ok = False
    for _ in range(int(within_vehicle_s) + 1):
        if accepted():
            ok = True
            break
        link.pump_vehicle_s(1.0)
        if (link.vehicle_time_s() or 0.0) - start > within_vehicle_s:
            break
    return (link.vehicle_time_s() if ok else None), results, link.texts[first_text:]


def pose(link, vehicle, north_m: float = NORTH_M, east_m: float = EAST_M) -> dict | None:
    gpi, gim = link.last.get("GLOBAL_POSITION_INT"), link.last.get("GIMBAL_DEVICE_ATTITUDE_STATUS")
    if gpi is None:
        return None
    n, e = vehicle.local_ne_m(gpi.lat, gpi.lon)
    return {"dist_m": math.hypot(n - north_m, e - east_m), "alt_m": gpi.relative_alt / 1000.0,
            "hdg_deg": gpi.hdg / 100.0, "home_dist_m": math.hypot(n, e),
            "gimbal_deg": None if gim is None else gimbal_pitch_deg(gim)}


def median_pose(samples: list[dict]) -> dict | None:
    """The median of each field over a hold window (SIH's GPS noise moves one sample by ~1 m)."""
    if not samples:
        return None
    out = {}
    for key in samples[0]:
        vals = sorted(p[key] for p in samples if p[key] is not None)
        out[key] = vals[len(vals) // 2] if vals else None
    return out


def within(p, pitch_deg: float | None = PITCH_DEG, dist_m: float = 1.0) -> bool:
    return (p is not None and p["dist_m"] <= dist_m and abs(p["alt_m"] - ALT_M) <= 1.0
            and abs(wrap180(p["hdg_deg"] - YAW_DEG)) <= 2.0
            and (pitch_deg is None or (p["gimbal_deg"] is not None
                                       and abs(p["gimbal_deg"] - pitch_deg) <= 2.0)))


def _requests(link) -> list[tuple[str, int]]:
    return [(m.get_type(), m.seq) for _, m in link.log
            if m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT")]


# ----------------------------------------------------------------------------- scenarios

def scenario_upload_download(link, vehicle):
    hb = link.heartbeat()
    rows = px4_mission(vehicle)
    acks = link.upload_retrying(rows, vehicle, within_vehicle_s=30.0)
    got = link.download() or []
    return {"autopilot": hb.autopilot, "type": hb.type, "acks": acks, "requests": _requests(link),
            "items": [(m.seq, m.frame, m.command, m.param1, m.param2, m.param3, m.param4, m.x, m.y,
                       round(m.z, 2), m.autocontinue) for m in got], "sent": rows}


def scenario_clear(link, vehicle):
    link.heartbeat()
    acks = link.upload_retrying(px4_mission(vehicle), vehicle)
    assert acks[-1] == M.MAV_MISSION_ACCEPTED, acks
    before = len(link.download() or [])
    cleared = link.clear()
    after = link.download()
    return {"before": before, "cleared": cleared, "after": None if after is None else len(after)}


def scenario_arming_refused_until_ready(link, vehicle):
    link.heartbeat()
    link.request_streams(5.0)
    link.pump_for(0.05)
    first = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)         # at once, right after boot
    at_first_s = link.vehicle_time_s()
    prearm_boot = link.command(M.MAV_CMD_RUN_PREARM_CHECKS)
    # PX4 counts us as its ground station (and sends us STATUSTEXT) once it has checked its
    # heartbeats, every 1.25 s of its clock; its texts wait for that, 5 s at most
    link.pump_vehicle_s(3.0, cond=lambda: any(t.startswith("Arming denied") for t in link.texts))
    first_texts = list(link.texts)
    ready_s = None
    results = [first]
    for _ in range(120):
        if results[-1] == M.MAV_RESULT_ACCEPTED:
            ready_s = link.vehicle_time_s()
            break
        link.pump_vehicle_s(1.0)
        results.append(link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    gps_first = next((m.fix_type for _, m in link.log if m.get_type() == "GPS_RAW_INT"), None)
    link.flush()
    gps = link.wait("GPS_RAW_INT", vehicle.wall_s(3.0))             # one sent since it armed
    home = link.wait("HOME_POSITION", 3.0) is not None or "HOME_POSITION" in link.last
    prearm_armed = link.command(M.MAV_CMD_RUN_PREARM_CHECKS)        # armed, on the ground
    disarm = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    return {"first": first, "at_first_s": at_first_s, "first_texts": first_texts,
            "prearm_boot": prearm_boot, "prearm_armed": prearm_armed,
            "results": results, "ready_s": ready_s, "texts": list(link.texts),
            "gps_first": gps_first, "gps_ready": None if gps is None else gps.fix_type,
            "home": home, "disarm": disarm}


def scenario_never_ready(link, vehicle):
    link.heartbeat()
    link.request_streams(5.0)
    acks = link.upload_retrying(px4_mission(vehicle), vehicle)
    assert acks[-1] == M.MAV_MISSION_ACCEPTED, acks
    accepted_s, results, texts = start_mission_until_accepted(link, vehicle, within_vehicle_s=40.0)
    gps = link.last.get("GPS_RAW_INT")
    hb = link.last.get("HEARTBEAT")
    first_text = len(link.texts)
    prearm = link.command(M.MAV_CMD_RUN_PREARM_CHECKS)
    link.pump_vehicle_s(2.0, cond=lambda: any(t.startswith("Preflight") for t in link.texts[first_text:]))
    return {"accepted_s": accepted_s, "results": results, "texts": texts,
            "prearm": prearm, "prearm_texts": link.texts[first_text:],
            "gps_fix": None if gps is None else gps.fix_type, "home": "HOME_POSITION" in link.last,
            "armed": hb is not None and armed(hb)}


def scenario_flight_hold_then_rtl(link, vehicle):
    link.heartbeat()
    link.request_streams(10.0)
    rows = px4_mission(vehicle)
    acks = link.upload_retrying(rows, vehicle)
    assert acks[-1] == M.MAV_MISSION_ACCEPTED, f"upload: {acks}"
    accepted_s, results, texts = start_mission_until_accepted(link, vehicle)
    assert accepted_s is not None, f"mission start never accepted: {results[-3:]} {texts[-3:]}"
    link.pump_vehicle_s(2.0, cond=lambda: "HEARTBEAT" in link.last and armed(link.last["HEARTBEAT"]))
    hb = link.last["HEARTBEAT"]
    started = {"armed": armed(hb), "custom_mode": hb.custom_mode, "first_result": results[0]}
    took_off = link.pump_vehicle_s(30.0, cond=lambda: (pose(link, vehicle) or {"alt_m": 0})["alt_m"] > 2.0)
    arrived = link.pump_vehicle_s(120.0, cond=lambda: within(pose(link, vehicle)))
    arrived_s = link.vehicle_time_s()
    at_arrival = pose(link, vehicle)
    samples: list[dict] = []
    link.pump_vehicle_s(5.0, cond=lambda: bool(samples.append(pose(link, vehicle))))
    held = median_pose([p for p in samples if p is not None])
    mission = link.last.get("MISSION_CURRENT")
    reached = sorted({m.seq for _, m in link.log if m.get_type() == "MISSION_ITEM_REACHED"})
    rtl = link.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    rtl_mode = link.pump_vehicle_s(5.0, cond=lambda: link.last["HEARTBEAT"].custom_mode ==
                                   px4_mode(AUTO, RTL))
    disarmed = link.pump_vehicle_s(200.0, cond=lambda: not armed(link.last["HEARTBEAT"]))
    link.pump_vehicle_s(1.0)
    return {"started": started, "took_off": took_off, "arrived": arrived,
            "arrived_after_s": None if arrived_s is None else arrived_s - accepted_s,
            "at_arrival": at_arrival, "held": held, "mission_seq": None if mission is None else mission.seq,
            "reached": reached, "n_items": len(rows), "rtl": rtl, "rtl_mode": rtl_mode,
            "disarmed": disarmed, "landed": pose(link, vehicle)}


def scenario_gimbal_needs_primary_control(link, vehicle):
    """A mission PITCHYAW without DO_GIMBAL_MANAGER_CONFIGURE first, and a ground station's
    PITCHYAW without control: neither moves PX4's gimbal."""
    link.heartbeat()
    link.request_streams(10.0)
    rows = px4_mission(vehicle, gimbal_control=False, north_m=0.0, east_m=0.0, hold_alt_m=5.0)
    acks = link.upload_retrying(rows, vehicle)
    assert acks[-1] == M.MAV_MISSION_ACCEPTED, f"upload: {acks}"
    accepted_s, results, texts = start_mission_until_accepted(link, vehicle)
    assert accepted_s is not None, f"mission start never accepted: {results[-3:]} {texts[-3:]}"
    last = len(rows) - 1
    on_loiter = link.pump_vehicle_s(60.0, cond=lambda: "MISSION_CURRENT" in link.last and
                                    link.last["MISSION_CURRENT"].seq == last)
    link.pump_vehicle_s(4.0)
    mission_pitch = pose(link, vehicle, 0.0, 0.0)["gimbal_deg"]
    gcs = link.command(M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -30, 0, NAN, NAN, 12, 0, 0)
    link.pump_vehicle_s(3.0)
    gcs_pitch = pose(link, vehicle, 0.0, 0.0)["gimbal_deg"]
    gim = link.last.get("GIMBAL_DEVICE_ATTITUDE_STATUS")
    land = link.command(M.MAV_CMD_NAV_LAND)
    return {"on_loiter": on_loiter, "mission_pitch": mission_pitch, "gcs_ack": gcs,
            "gcs_pitch": gcs_pitch, "gimbal_reported": gim is not None, "land": land}


# ----------------------------------------------------------------------------- tests

def test_px4_upload_asks_item_0_with_mission_request_and_download_gives_what_it_stored(run_on_px4):
    got = run_on_px4(scenario_upload_download)
    assert (got["autopilot"], got["type"]) == (M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR), got
    assert got["acks"][-1] == M.MAV_MISSION_ACCEPTED, got["acks"]
    reqs = got["requests"]
    assert reqs and reqs[0] == ("MISSION_REQUEST", 0), reqs[:3]
    later = [r for r in reqs if r[1] > 0]
    assert later and all(t == "MISSION_REQUEST_INT" for t, _ in later), reqs
    assert sorted({s for _, s in reqs}) == list(range(len(got["sent"]))), reqs
    items = got["items"]
    assert [i[2] for i in items] == [r[1] for r in got["sent"]], items      # seq 0: the takeoff
    rel_int, mis = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_MISSION
    assert [i[1] for i in items] == [rel_int, rel_int, mis, mis, rel_int], items
    takeoff, wp, control, gimbal, loiter = items
    assert math.isnan(takeoff[6]) or takeoff[6] == 0.0, takeoff         # NaN yaw: keep the heading
    assert abs(wp[6] - YAW_DEG) < 1e-3 and abs(loiter[6] - YAW_DEG) < 1e-3, (wp, loiter)
    assert control[3:7] == (-2.0, -2.0, -1.0, -1.0), control
    assert gimbal[3] == PITCH_DEG and gimbal[7] == 12, gimbal
    for sent, back in zip(got["sent"], items):
        if sent[0] == rel_int:
            assert (back[7], back[8], back[9]) == (sent[6], sent[7], round(sent[8], 2)), (sent, back)
    assert all(i[10] == 1 for i in items)


def test_px4_clear_empties_the_mission(run_on_px4):
    got = run_on_px4(scenario_clear)
    assert got == {"before": 5, "cleared": M.MAV_MISSION_ACCEPTED, "after": 0}, got


@pytest.mark.slow                              # waits and flights at speed-up
def test_px4_arming_refused_with_its_reason_until_ready(run_on_px4):
    got = run_on_px4(scenario_arming_refused_until_ready)
    assert got["first"] in REFUSED, got
    assert any(t.startswith("Arming denied") for t in got["first_texts"]), got["first_texts"]
    assert got["ready_s"] is not None, f"never armable: {got['results'][-3:]} {got['texts'][-3:]}"
    assert got["ready_s"] <= 60.0, got["ready_s"]
    assert all(r in REFUSED for r in got["results"][:-1]) and got["results"][-1] == M.MAV_RESULT_ACCEPTED
    assert got["gps_ready"] is not None and got["gps_ready"] >= 3, got
    assert got["home"], "no HOME_POSITION once ready"
    # PX4 runs its checks on MAV_CMD_RUN_PREARM_CHECKS and accepts it, armed or not
    assert (got["prearm_boot"], got["prearm_armed"]) == (M.MAV_RESULT_ACCEPTED,) * 2, got
    assert got["disarm"] == M.MAV_RESULT_ACCEPTED, got


@pytest.mark.slow                              # waits and flights at speed-up
def test_px4_without_gps_never_starts_and_says_why(run_on_px4):
    got = run_on_px4(scenario_never_ready, never_ready=True)
    assert got["accepted_s"] is None and not got["armed"], got
    assert all(r in REFUSED for r in got["results"]), got["results"]
    assert "Mission start denied! No valid mission" in got["texts"], got["texts"][-5:]
    # asked to run its checks, it accepts and says what fails in its legacy words
    assert got["prearm"] == M.MAV_RESULT_ACCEPTED, got
    assert "Preflight: GPS fix too low" in got["prearm_texts"], got["prearm_texts"]
    assert got["gps_fix"] is not None and got["gps_fix"] < 3, got
    assert not got["home"], got


@pytest.mark.slow                              # waits and flights at speed-up
def test_px4_mission_start_arms_flies_to_the_pose_holds_then_rtl_lands_home(run_on_px4):
    got = run_on_px4(scenario_flight_hold_then_rtl)
    st = got["started"]
    assert st["armed"] and st["custom_mode"] == px4_mode(AUTO, MISSION), st
    assert got["took_off"], got["at_arrival"]
    assert got["arrived"], f"never at the pose: {got['at_arrival']}"
    assert got["arrived_after_s"] < 90.0, got
    # arrived within 1 m; held within 1.5 m: PX4 SIH's estimate wanders around a held pose (its
    # median over the 5 s measured 1.07 and 1.14 m in 2 runs of 8)
    assert within(got["held"], dist_m=1.5), f"did not hold the pose: {got['held']}"
    last = got["n_items"] - 1
    assert got["mission_seq"] == last, f"holding on the loiter item: {got['mission_seq']}"
    assert last not in got["reached"] and last - 1 in got["reached"], \
        f"PX4 reports the gimbal item done, never the LOITER_UNLIM: {got['reached']}"
    assert got["rtl"] == M.MAV_RESULT_ACCEPTED and got["rtl_mode"], got
    assert got["disarmed"], f"RTL did not land and disarm: {got['landed']}"
    landed = got["landed"]
    # landed at home: its altitude as PX4 estimates it after landing (measured up to 0.8 m off)
    assert landed["home_dist_m"] < 2.0 and abs(landed["alt_m"]) < 1.0, landed
    assert abs(landed["gimbal_deg"]) < 2.0, f"the gimbal goes back to neutral when the mission ends: {landed}"


@pytest.mark.slow                              # waits and flights at speed-up
def test_px4_gimbal_moves_only_for_the_one_in_primary_control(run_on_px4):
    got = run_on_px4(scenario_gimbal_needs_primary_control)
    assert got["on_loiter"] and got["gimbal_reported"], got
    assert abs(got["mission_pitch"]) < 2.0, f"a PITCHYAW without control moved it: {got}"
    assert got["gcs_ack"] == M.MAV_RESULT_DENIED, got
    assert abs(got["gcs_pitch"]) < 2.0, got
