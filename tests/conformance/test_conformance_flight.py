"""Conformance: readiness, arming, modes and a deployment flight as ArduCopter behaves (run on
the simulated vehicle and on the real ArduCopter SITL; see conftest.py). Every check reads the
vehicle's own telemetry."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil

pytestmark = pytest.mark.slow                 # flights at speed-up, on either target

M = mavutil.mavlink
GUIDED, AUTO, RTL = 4, 3, 6                   # ArduCopter custom_mode numbers
PREARM = M.MAV_SYS_STATUS_PREARM_CHECK
POS_OK = M.EKF_POS_HORIZ_ABS | M.EKF_PRED_POS_HORIZ_ABS


def wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def gimbal_pitch_deg(msg) -> float:
    w, x, y, z = msg.q
    return math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))


def armed(hb) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def status(link, first: bool = False) -> dict:
    """The readiness the vehicle reports now (latest of each message), or in the first of
    each message it sent (``first``)."""
    if first:
        seen: dict = {}
        for _, m in link.log:
            seen.setdefault(m.get_type(), m)
        gps, ekf, sys_ = (seen.get(n) for n in ("GPS_RAW_INT", "EKF_STATUS_REPORT", "SYS_STATUS"))
    else:
        gps, ekf, sys_ = (link.last.get(n) for n in ("GPS_RAW_INT", "EKF_STATUS_REPORT",
                                                     "SYS_STATUS"))
    return {"gps_fix": None if gps is None else gps.fix_type,
            "ekf_flags": None if ekf is None else ekf.flags,
            "prearm_healthy": None if sys_ is None or not sys_.onboard_control_sensors_present & PREARM
            else bool(sys_.onboard_control_sensors_health & PREARM)}


# ----------------------------------------------------------------------------- scenarios

def refusals(texts):
    return [t for t in texts if t.startswith(("Arm: ", "PreArm: "))]


def scenario_mode_during_boot(link, vehicle):
    link.heartbeat()
    set_early = link.set_mode(GUIDED, vehicle)
    booted = link.wait_booted(vehicle)
    link.pump_for(vehicle.wall_s(1.0) - 2.0)
    link.flush()
    after = link.wait("HEARTBEAT", vehicle.wall_s(3.0), cond=lambda m: m.type != M.MAV_TYPE_GCS)
    later = link.set_mode(GUIDED, vehicle)
    return {"set_early": set_early, "booted": booted, "mode_after_boot": after.custom_mode,
            "set_later": later}


def scenario_readiness(link, vehicle):
    link.heartbeat()
    assert link.wait_booted(vehicle), "no 'ArduPilot Ready'"
    link.request_streams(5.0)
    guided_ok = link.set_mode(GUIDED, vehicle)
    n = len(link.texts)
    first = link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)    # at once: home is not set yet
    link.pump_for(0.2)
    first_texts = refusals(link.texts[n:])
    at_boot = status(link, first=True)
    wall_s, texts = link.arm_until_accepted(vehicle, within_vehicle_s=150.0)
    ready_vehicle_s = link.vehicle_time_s() if wall_s is not None else None
    link.pump_for(vehicle.wall_s(2.0) - 1.5)
    at_ready = status(link)
    home = link.last.get("HOME_POSITION")
    link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    return {"guided_ok": guided_ok, "first": first, "first_texts": first_texts,
            "ready_vehicle_s": ready_vehicle_s, "texts": refusals(texts), "at_boot": at_boot,
            "at_ready": at_ready, "home": home is not None}


def scenario_never_ready(link, vehicle):
    link.heartbeat()
    assert link.wait_booted(vehicle), "no 'ArduPilot Ready'"
    link.request_streams(5.0)
    assert link.set_mode(GUIDED, vehicle)
    wall_s, texts = link.arm_until_accepted(vehicle, within_vehicle_s=70.0)
    return {"armed_after_s": wall_s, "texts": refusals(texts), "status": status(link),
            "home": "HOME_POSITION" in link.last}


def _fly_to_pose(link, vehicle, rows):
    link.heartbeat()
    link.request_streams(10.0)
    acks = link.upload_retrying(rows, vehicle)
    assert acks[-1] == M.MAV_MISSION_ACCEPTED, f"upload: {acks}"
    assert link.wait_booted(vehicle), "no 'ArduPilot Ready'"
    assert link.set_mode(GUIDED, vehicle), "GUIDED not shown in HEARTBEAT"
    wall_s, texts = link.arm_until_accepted(vehicle, within_vehicle_s=150.0)
    assert wall_s is not None, f"never armed: {texts[-3:]}"
    takeoff = link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20.0)
    assert takeoff == M.MAV_RESULT_ACCEPTED, f"takeoff: {takeoff}"
    assert link.set_mode(AUTO, vehicle), "AUTO not shown in HEARTBEAT"


def _pose(link, vehicle, north_m, east_m):
    gpi, gim = link.last.get("GLOBAL_POSITION_INT"), link.last.get("GIMBAL_DEVICE_ATTITUDE_STATUS")
    if gpi is None:
        return None
    n, e = vehicle.local_ne_m(gpi.lat, gpi.lon)
    return {"dist_m": math.hypot(n - north_m, e - east_m), "alt_m": gpi.relative_alt / 1000.0,
            "hdg_deg": gpi.hdg / 100.0, "gimbal_deg": None if gim is None else gimbal_pitch_deg(gim),
            "home_dist_m": math.hypot(n, e)}


def _within(p, yaw_deg, pitch_deg) -> bool:
    return (p is not None and p["dist_m"] <= 1.0 and abs(p["alt_m"] - 20.0) <= 1.0
            and abs(wrap180(p["hdg_deg"] - yaw_deg)) <= 2.0 and p["gimbal_deg"] is not None
            and abs(p["gimbal_deg"] - pitch_deg) <= 2.0)


def scenario_deployment_flight_then_rtl(link, vehicle):
    rows = vehicle.deployment_mission(north_m=30, east_m=40, yaw_deg=120, pitch_deg=-50)
    _fly_to_pose(link, vehicle, rows)
    start = time.monotonic()
    end = start + vehicle.wall_s(120.0)
    arrived = None
    while time.monotonic() < end:
        link.pump_for(0.05)
        if _within(_pose(link, vehicle, 30, 40), 120, -50):
            arrived = (time.monotonic() - start) * vehicle.speedup
            break
    at_arrival = _pose(link, vehicle, 30, 40)
    link.pump_for(vehicle.wall_s(5.0) - 2.0)
    held = _pose(link, vehicle, 30, 40)
    mission = link.last.get("MISSION_CURRENT")
    rtl = link.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    rtl_mode = link.wait("HEARTBEAT", vehicle.wall_s(5.0), cond=lambda m: m.custom_mode == RTL) is not None
    disarmed = link.wait("HEARTBEAT", vehicle.wall_s(150.0),
                         cond=lambda m: m.type != M.MAV_TYPE_GCS and not armed(m)) is not None
    link.pump_for(0.5)
    return {"arrived_vehicle_s": arrived, "at_arrival": at_arrival, "held": held,
            "mission_seq": None if mission is None else mission.seq, "rtl": rtl,
            "rtl_mode": rtl_mode, "disarmed": disarmed, "landed": _pose(link, vehicle, 30, 40)}


def scenario_yaw_as_last_item(link, vehicle):
    rows = vehicle.deployment_mission(north_m=30, east_m=40, yaw_deg=120, pitch_deg=-50,
                                      yaw_last=True)
    _fly_to_pose(link, vehicle, rows)
    end = time.monotonic() + vehicle.wall_s(120.0)
    while time.monotonic() < end:
        link.pump_for(0.05)
        p = _pose(link, vehicle, 30, 40)
        if p is not None and p["dist_m"] < 0.5 and abs(p["alt_m"] - 20) < 0.5:
            break
    link.pump_for(vehicle.wall_s(8.0) - 2.0)
    return {"final": _pose(link, vehicle, 30, 40)}


# ----------------------------------------------------------------------------- tests

def test_a_mode_set_during_start_up_is_lost(run_on):
    got = run_on(scenario_mode_during_boot)
    assert got["set_early"] and got["booted"], got
    assert got["mode_after_boot"] == 0, f"back to STABILIZE after 'ArduPilot Ready': {got}"
    assert got["set_later"], got


def test_arming_refused_with_the_autopilots_reason_until_ready(run_on):
    got = run_on(scenario_readiness)
    assert got["guided_ok"], "GUIDED is accepted while disarmed, before the position is known"
    assert got["first"] == M.MAV_RESULT_FAILED, got
    assert got["first_texts"], got
    assert "Arm: AHRS: waiting for home" in got["texts"], got["texts"]
    assert "Arm: Need Position Estimate" in got["texts"], got["texts"]
    assert "PreArm: Need Position Estimate" in got["texts"], got["texts"]
    assert got["ready_vehicle_s"] is not None, f"never armable: {got['texts'][-3:]}"
    assert 25.0 <= got["ready_vehicle_s"] <= 75.0, got["ready_vehicle_s"]
    boot, ready = got["at_boot"], got["at_ready"]
    assert boot["gps_fix"] is not None and boot["gps_fix"] < 3, boot
    assert boot["ekf_flags"] is not None and boot["ekf_flags"] & POS_OK != POS_OK, boot
    assert boot["prearm_healthy"] is False, boot
    assert ready["gps_fix"] >= 3 and ready["ekf_flags"] & POS_OK == POS_OK, ready
    assert ready["prearm_healthy"] is True, ready
    assert got["home"], "HOME_POSITION before it is ready to arm"


def test_vehicle_without_gps_never_becomes_ready_and_says_why(run_on):
    got = run_on(scenario_never_ready, never_ready=True)
    assert got["armed_after_s"] is None, got
    arm_texts = [t for t in got["texts"] if t.startswith("Arm: ")]
    assert arm_texts and arm_texts[-1] == "Arm: GPS 1: Bad fix", got["texts"][-5:]
    assert "PreArm: GPS 1: Bad fix" in got["texts"], got["texts"]
    assert got["status"]["gps_fix"] < 3 and got["status"]["prearm_healthy"] is False, got
    assert not got["home"]


def test_deployment_flight_arrives_with_heading_and_gimbal_then_rtl_lands_home(run_on):
    got = run_on(scenario_deployment_flight_then_rtl)
    assert got["arrived_vehicle_s"] is not None, f"never at the pose: {got['at_arrival']}"
    assert got["arrived_vehicle_s"] < 90.0, got
    held = got["held"]
    assert _within(held, 120, -50), f"did not hold the pose: {held}"
    assert got["mission_seq"] == 5, f"holding on the loiter item: {got['mission_seq']}"
    assert got["rtl"] == M.MAV_RESULT_ACCEPTED and got["rtl_mode"], got
    assert got["disarmed"], f"RTL did not land and disarm: {got['landed']}"
    landed = got["landed"]
    assert landed["home_dist_m"] < 2.0 and abs(landed["alt_m"]) < 0.5, landed
    assert abs(landed["gimbal_deg"]) < 2.0, f"the mount goes back to neutral on a mode change: {landed}"


def test_condition_yaw_as_the_last_item_has_no_effect(run_on):
    got = run_on(scenario_yaw_as_last_item)
    final = got["final"]
    assert final["dist_m"] < 1.0, final
    assert abs(wrap180(final["hdg_deg"] - 120.0)) > 20.0, f"the trailing yaw turned it: {final}"
    assert abs(final["gimbal_deg"] + 50.0) < 2.0, f"a trailing DO item still runs: {final}"
