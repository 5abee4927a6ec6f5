"""Conformance: a new mission uploaded to a vehicle flying in AUTO, and the new legs started with
DO_SET_MISSION_CURRENT, and the battery's voltage failsafe in flight, as ArduCopter behaves (run on the simulated vehicle and on the real
ArduCopter SITL; see conftest.py). This is how the ground station re-tasks the survivors when
a vehicle is lost (``missionplan.vehicles.retask``). Every check reads the vehicle's own
telemetry."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil

pytestmark = pytest.mark.slow                 # flights at speed-up, on either target

M = mavutil.mavlink
POSE_A = (30.0, 40.0, 120.0, -50.0)           # north m, east m, yaw deg, gimbal pitch deg
POSE_B = (-20.0, 10.0, 250.0, -30.0)
GUIDED, AUTO = 4, 3                           # ArduCopter custom_mode numbers


def wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def _gimbal_pitch_deg(msg) -> float:
    w, x, y, z = msg.q
    return math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))


def _fly_to_pose(link, vehicle, rows) -> None:
    """Upload, GUIDED, arm, take off, AUTO (as test_conformance_flight.py flies)."""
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


def _at(link, vehicle, pose) -> dict | None:
    gpi, gim = link.last.get("GLOBAL_POSITION_INT"), link.last.get("GIMBAL_DEVICE_ATTITUDE_STATUS")
    if gpi is None:
        return None
    n, e = vehicle.local_ne_m(gpi.lat, gpi.lon)
    return {"dist_m": math.hypot(n - pose[0], e - pose[1]), "alt_m": gpi.relative_alt / 1000.0,
            "hdg_deg": gpi.hdg / 100.0, "gimbal_deg": None if gim is None else _gimbal_pitch_deg(gim)}


def _holds(p, pose) -> bool:
    return (p is not None and p["dist_m"] <= 1.0 and abs(p["alt_m"] - 20.0) <= 1.0
            and abs(wrap180(p["hdg_deg"] - pose[2])) <= 2.0 and p["gimbal_deg"] is not None
            and abs(p["gimbal_deg"] - pose[3]) <= 2.0)


def _wait_holding(link, vehicle, pose, vehicle_s: float) -> float | None:
    """Vehicle seconds until the pose holds (position, altitude, heading, gimbal), or None."""
    start = time.monotonic()
    end = start + vehicle.wall_s(vehicle_s)
    while time.monotonic() < end:
        link.pump_for(0.05)
        if _holds(_at(link, vehicle, pose), pose):
            return (time.monotonic() - start) * vehicle.speedup
    return None


def scenario_upload_in_auto_then_set_current(link, vehicle):
    rows_a = vehicle.deployment_mission(north_m=POSE_A[0], east_m=POSE_A[1], yaw_deg=POSE_A[2],
                                        pitch_deg=POSE_A[3])
    _fly_to_pose(link, vehicle, rows_a)
    assert _wait_holding(link, vehicle, POSE_A, 120.0) is not None, _at(link, vehicle, POSE_A)
    link.pump_for(vehicle.wall_s(2.0) - 2.0)
    seq_before = link.last["MISSION_CURRENT"].seq
    # a new mission, same shape, another pose, uploaded while the vehicle loiters in AUTO
    rows_b = vehicle.deployment_mission(north_m=POSE_B[0], east_m=POSE_B[1], yaw_deg=POSE_B[2],
                                        pitch_deg=POSE_B[3])
    t_up = time.monotonic()
    ack = link.upload(rows_b)
    upload_wall_s = time.monotonic() - t_up
    # what it does with the new mission on its own, for 5 s of vehicle time
    link.pump_for(vehicle.wall_s(5.0) - 2.0)
    hb = link.last["HEARTBEAT"]
    after_upload = {"mode": hb.custom_mode, "armed": bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED),
                    "seq": link.last["MISSION_CURRENT"].seq,
                    "moved_from_a_m": _at(link, vehicle, POSE_A)["dist_m"],
                    "to_b_m": _at(link, vehicle, POSE_B)["dist_m"],
                    "a_to_b_m": math.hypot(POSE_A[0] - POSE_B[0], POSE_A[1] - POSE_B[1])}
    stored = link.download()
    # the new legs: DO_SET_MISSION_CURRENT to the waypoint after the takeoff (seq 2)
    result = link.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 2, 0)
    cur = link.wait("MISSION_CURRENT", vehicle.wall_s(3.0), cond=lambda m: m.seq == 2)
    arrived_s = _wait_holding(link, vehicle, POSE_B, 120.0)
    link.pump_for(vehicle.wall_s(3.0) - 2.0)
    hb = link.last["HEARTBEAT"]
    return {"seq_before": seq_before, "ack": ack, "upload_wall_s": upload_wall_s,
            "after_upload": after_upload, "stored": None if stored is None else len(stored),
            "stored_x": None if stored is None else stored[2].x,
            "set_current": result, "seq_2_seen": cur is not None, "arrived_vehicle_s": arrived_s,
            "held": _at(link, vehicle, POSE_B), "mode_end": hb.custom_mode,
            "seq_end": link.last["MISSION_CURRENT"].seq, "rows_b_x": rows_b[2][6]}


def test_a_mission_uploaded_in_auto_is_taken_and_flown_from_the_leg_set_current(run_on):
    got = run_on(scenario_upload_in_auto_then_set_current)
    assert got["seq_before"] == 5, got                      # loitering on the last item
    assert got["ack"] == M.MAV_MISSION_ACCEPTED, got        # accepted in flight, in AUTO
    assert got["stored"] == 6 and got["stored_x"] == got["rows_b_x"], got
    after = got["after_upload"]
    # on its own it stays in AUTO, armed, on the same item number, and runs that item of the new
    # mission: the loiter at the new pose, where it heads straight (its yaw and gimbal items,
    # before it, are not run): the new legs need DO_SET_MISSION_CURRENT
    assert after["mode"] == AUTO and after["armed"], after
    assert after["seq"] == 5 and after["moved_from_a_m"] > 3.0, after
    assert after["to_b_m"] < after["a_to_b_m"] - 3.0, after
    assert got["set_current"] == M.MAV_RESULT_ACCEPTED and got["seq_2_seen"], got
    assert got["arrived_vehicle_s"] is not None, f"never at the new pose: {got['held']}"
    assert _holds(got["held"], POSE_B), got["held"]
    assert got["mode_end"] == AUTO and got["seq_end"] == 5, got
    assert math.isfinite(got["upload_wall_s"])


def scenario_battery_failsafe_in_flight(link, vehicle):
    rows = vehicle.deployment_mission(north_m=POSE_A[0], east_m=POSE_A[1], yaw_deg=POSE_A[2],
                                      pitch_deg=POSE_A[3])
    _fly_to_pose(link, vehicle, rows)
    assert _wait_holding(link, vehicle, POSE_A, 120.0) is not None, _at(link, vehicle, POSE_A)
    sys_before = link.last.get("SYS_STATUS")
    n = len(link.texts)
    set_ = {name: link.set_param(name, value, ptype) for name, value, ptype in (
        ("BATT_FS_LOW_ACT", 2, M.MAV_PARAM_TYPE_INT8), ("BATT_LOW_VOLT", 11.5, M.MAV_PARAM_TYPE_REAL32),
        ("SIM_BATT_VOLTAGE", 11.0, M.MAV_PARAM_TYPE_REAL32))}
    t0 = time.monotonic()
    rtl = link.wait("HEARTBEAT", vehicle.wall_s(40.0), cond=lambda m: m.type != M.MAV_TYPE_GCS and m.custom_mode == 6)
    after_s = (time.monotonic() - t0) * vehicle.speedup
    link.pump_for(0.5)
    sys_after = link.last.get("SYS_STATUS")
    return {"set": {k: (None if v is None else round(float(v.param_value), 2)) for k, v in set_.items()},
            "rtl": rtl is not None, "after_vehicle_s": after_s, "texts": link.texts[n:],
            "remaining_before": None if sys_before is None else sys_before.battery_remaining,
            "remaining_after": None if sys_after is None else sys_after.battery_remaining,
            "mv_after": None if sys_after is None else sys_after.voltage_battery}


def test_a_low_battery_in_flight_says_so_then_returns(run_on):
    got = run_on(scenario_battery_failsafe_in_flight)
    assert got["set"] == {"BATT_FS_LOW_ACT": 2.0, "BATT_LOW_VOLT": 11.5, "SIM_BATT_VOLTAGE": 11.0}, got
    assert got["rtl"], got
    low = [t for t in got["texts"] if t.startswith("Battery 1 is low")]
    assert low and low[0].endswith("mAh") and "Battery Failsafe" in got["texts"], got["texts"]
    assert got["texts"].index(low[0]) < got["texts"].index("Battery Failsafe"), got["texts"]
    assert low[0].startswith("Battery 1 is low 11.00V used "), low
    # after BATT_LOW_TIMER (10 s) of vehicle time below BATT_LOW_VOLT; the charge, counted from the
    # mAh used, does not fall with the voltage (a reserve on battery_remaining does not see it)
    assert 9.0 <= got["after_vehicle_s"] <= 16.0, got
    assert got["mv_after"] == 11000 and got["remaining_after"] >= got["remaining_before"] - 10, got
