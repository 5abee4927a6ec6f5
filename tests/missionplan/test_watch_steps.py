"""The watch and re-task step machines on a fake clock: each way a vehicle is lost (with the
autopilot's words), the mission's own return and a landing that are not losses, and a re-task
started at its new legs with DO_SET_MISSION_CURRENT (or MISSION_SET_CURRENT) then judged by the
flight's arrival check. No sockets: messages are handed in, what is sent is read back."""

import math

import pytest

from missionplan.types import VehiclePose
from missionplan.vehicles.flight import FlightSettings
from missionplan.vehicles.mission import build_mission
from missionplan.vehicles.retask import MAV_CMD_DO_SET_MISSION_CURRENT, Retasker, RetaskStep, first_leg
from missionplan.vehicles.watch import LossReason, Watcher, WatchSettings, WatchStep

POSE = VehiclePose(name="uav2", sysid=2, sensor_kind="camera", cluster=0, x_enu_m=0.0, y_enu_m=0.0,
                   heading_enu_rad=0.0, lat_deg=33.66, lon_deg=-117.85, alt_m=30.0, yaw_deg=90.0,
                   gimbal_pitch_deg=-40.0, cost=1.0)
AUTO, RTL, LAND = 3, 6, 9


class Clock:
    def __init__(self):
        self.t = 500.0

    def __call__(self):
        return self.t


def _watcher(hold_s=None, **settings):
    clock, sent = Clock(), []
    mission = build_mission(POSE, autopilot="ardupilot", home_lat_deg=33.659, home_lon_deg=-117.849, hold_s=hold_s)
    w = Watcher("uav2", 2, "ardupilot", mission, now=clock, send=lambda n, f: sent.append((n, dict(f))),
                settings=WatchSettings(**settings))
    return w, clock, sent


def _hb(w, mode=AUTO, armed=True):
    w.handle("HEARTBEAT", {"base_mode": 1 | (128 if armed else 0), "custom_mode": mode, "autopilot": 3, "type": 2})


def _at(w, alt_m=30.0, seq=None):
    w.handle("GLOBAL_POSITION_INT", {"lat": round(POSE.lat_deg * 1e7), "lon": round(POSE.lon_deg * 1e7),
                                     "relative_alt": round(alt_m * 1000), "hdg": 9000})
    if seq is not None:
        w.handle("MISSION_CURRENT", {"seq": seq})


def test_watcher_asks_for_the_battery_and_holds_while_the_vehicle_holds():
    w, clock, sent = _watcher()
    asked = {int(f["param1"]) for n, f in sent if n == "COMMAND_LONG" and f["command"] == 511}
    assert asked == {147, 1}                                   # BATTERY_STATUS, SYS_STATUS
    for _ in range(50):
        clock.t += 0.2
        _hb(w)
        _at(w, seq=len(w.mission.items) - 1)
        w.tick()
    assert w.state is WatchStep.WATCHING and w.loss is None
    assert w.position == pytest.approx((POSE.lat_deg, POSE.lon_deg, 90.0))


def test_heartbeats_stopping_for_the_set_time_is_a_loss_that_says_when():
    w, clock, _ = _watcher(lost_after_s=3.0)
    _hb(w)
    last = clock.t
    clock.t += 2.9
    w.tick()
    assert not w.done
    clock.t += 0.2
    w.tick()
    assert w.state is WatchStep.LOST and w.loss.reason == LossReason.SILENT.value
    assert w.loss.last_heartbeat_s == last and w.loss.noticed_s - last == pytest.approx(3.1)
    assert "no HEARTBEAT for 3.1 s" in w.loss.line


def test_a_pause_in_the_driving_does_not_count_as_silence():
    w, clock, _ = _watcher(lost_after_s=3.0)
    _hb(w)
    clock.t += 20.0                   # a re-plan: nothing was read meanwhile
    w.resume()
    w.tick()
    assert not w.done
    clock.t += 3.5
    w.tick()
    assert w.loss is not None and w.loss.reason == "silent"


def test_a_failsafe_rtl_is_a_loss_quoting_the_autopilot():
    w, clock, _ = _watcher()
    _hb(w)
    _at(w, seq=5)
    w.handle("STATUSTEXT", {"text": "Battery 1 is low 10.50V used 3200 mAh", "severity": 4})
    w.handle("STATUSTEXT", {"text": "Battery Failsafe", "severity": 4})
    clock.t += 0.1
    _hb(w, mode=RTL)
    assert w.loss.reason == LossReason.LEFT_MISSION.value and w.loss.mode == "RTL"
    assert w.loss.texts == ("Battery 1 is low 10.50V used 3200 mAh", "Battery Failsafe")
    assert w.loss.line == ("uav2 sysid 2 LOST: left the mission on its own: mode RTL (the autopilot: "
                           "Battery 1 is low 10.50V used 3200 mAh; Battery Failsafe)")
    assert w.loss.alt_m == pytest.approx(30.0)


def test_old_texts_are_not_quoted():
    w, clock, _ = _watcher()
    _hb(w)
    w.handle("STATUSTEXT", {"text": "PreArm: Need Position Estimate", "severity": 2})
    clock.t += 60.0
    _hb(w, mode=LAND)
    assert w.loss.texts == () and "mode LAND" in w.loss.detail


def test_the_missions_own_return_and_the_landing_after_it_are_no_loss():
    w, clock, _ = _watcher(hold_s=10)
    rtl_seq = len(w.mission.items) - 1
    assert w.mission.items[rtl_seq].command == 20
    _hb(w)
    _at(w, seq=rtl_seq)
    _hb(w, mode=RTL)                 # the mission's RTL item
    assert not w.done
    _hb(w, mode=27)                  # ArduCopter 4.x shows it as AUTO_RTL
    assert not w.done
    _at(w, alt_m=0.1)
    _hb(w, mode=RTL, armed=False)
    assert w.state is WatchStep.LANDED and w.loss is None


def test_the_missions_return_flown_in_auto_ends_in_a_landing_not_a_loss():
    w, clock, _ = _watcher(hold_s=10)
    _hb(w)
    _at(w, alt_m=30.0, seq=len(w.mission.items) - 2)      # holding (its loiter-time item)
    assert not w.returning
    _at(w, alt_m=2.4, seq=len(w.mission.items) - 1)       # its RTL item, in AUTO, going down
    assert w.returning
    _hb(w, armed=False)                                   # touched down between two positions
    assert w.state is WatchStep.LANDED and w.loss is None


def test_a_disarm_in_the_air_is_a_loss():
    w, _, _ = _watcher()
    _hb(w)
    _at(w, alt_m=25.0)
    _hb(w, armed=False)
    assert w.loss.reason == LossReason.DISARMED.value and "25.0 m" in w.loss.detail


@pytest.mark.parametrize("message", ["BATTERY_STATUS", "SYS_STATUS"])
def test_a_battery_below_the_reserve_is_a_loss(message):
    w, _, _ = _watcher(battery_reserve_pct=20.0)
    _hb(w)
    w.handle(message, {"battery_remaining": -1})      # unknown: nothing said
    w.handle(message, {"battery_remaining": 35})
    assert not w.done and w.battery_pct == 35
    w.handle(message, {"battery_remaining": 19})
    assert w.loss.reason == LossReason.BATTERY.value
    assert "battery 19 % remaining, below the reserve of 20 %" in w.loss.detail


def test_without_a_reserve_the_battery_is_only_read():
    w, _, _ = _watcher()
    w.handle("SYS_STATUS", {"battery_remaining": 3})
    assert not w.done and w.battery_pct == 3


def test_a_broken_link_is_a_loss_of_its_own():
    w, _, _ = _watcher()
    w.fail("connection reset")
    assert w.loss.reason == LossReason.LINK.value and "connection reset" in w.loss.detail


def test_ending_the_watch_is_no_loss():
    w, _, _ = _watcher()
    w.end()
    assert w.state is WatchStep.ENDED and w.loss is None and w.done


# --------------------------------------------------------------------------- the re-task

NEW = VehiclePose(name="uav2", sysid=2, sensor_kind="camera", cluster=1, x_enu_m=50.0, y_enu_m=0.0,
                  heading_enu_rad=0.0, lat_deg=33.6605, lon_deg=-117.85, alt_m=30.0, yaw_deg=200.0,
                  gimbal_pitch_deg=-40.0, cost=1.0)


def _retasker(autopilot="ardupilot", **settings):
    clock, sent = Clock(), []
    mission = build_mission(NEW, autopilot=autopilot, home_lat_deg=33.659, home_lon_deg=-117.849)
    r = Retasker(NEW, mission, autopilot, now=clock, send=lambda n, f: sent.append((n, dict(f))),
                 settings=FlightSettings(**settings))
    return r, clock, sent


def _hold_new_pose(r, clock, seq, seconds=2.0):
    boot = 100.0
    for _ in range(int(seconds / 0.1)):
        clock.t += 0.1
        boot += 0.1
        r.handle("HEARTBEAT", {"base_mode": 129, "custom_mode": AUTO})
        r.handle("GLOBAL_POSITION_INT", {"time_boot_ms": int(boot * 1000), "lat": round(NEW.lat_deg * 1e7),
                                         "lon": round(NEW.lon_deg * 1e7), "relative_alt": 30_000, "hdg": 20000})
        r.handle("ATTITUDE", {"time_boot_ms": int(boot * 1000), "yaw": math.radians(200.0 - 360.0)})
        p = math.radians(-40.0) / 2
        r.handle("GIMBAL_DEVICE_ATTITUDE_STATUS", {"q": [math.cos(p), 0.0, math.sin(p), 0.0]})
        r.handle("MISSION_CURRENT", {"seq": seq})
        r.tick()
        if r.done:
            return


def test_first_leg_is_the_navigation_item_after_the_takeoff():
    ardu = build_mission(NEW, autopilot="ardupilot", home_lat_deg=33.659, home_lon_deg=-117.849)
    px4 = build_mission(NEW, autopilot="px4", home_lat_deg=33.659, home_lon_deg=-117.849)
    assert [it.command for it in ardu.items][first_leg(ardu) - 1] == 22 and first_leg(ardu) == 2
    assert ardu.items[first_leg(ardu)].command == 16
    assert first_leg(px4) == 1 and px4.items[1].command == 16


def test_retask_starts_the_new_legs_then_arrives_by_the_flights_check():
    r, clock, sent = _retasker()
    cmd = [f for n, f in sent if n == "COMMAND_LONG"][-1]
    assert cmd["command"] == MAV_CMD_DO_SET_MISSION_CURRENT and cmd["param1"] == 2.0
    _hold_new_pose(r, clock, seq=5)                      # before the ACK: no arrival is judged
    assert not r.done and r.state is RetaskStep.SET_CURRENT
    r.handle("COMMAND_ACK", {"command": MAV_CMD_DO_SET_MISSION_CURRENT, "result": 0})
    assert r.state is RetaskStep.FLYING
    _hold_new_pose(r, clock, seq=5)
    assert r.done and r.result.ok and r.result.state == "arrived"
    assert abs(r.result.heading_error_deg) < 0.1 and abs(r.result.gimbal_error_deg) < 0.1
    # nothing that arms, takes off or changes the mode was sent to the airborne vehicle
    assert {f["command"] for n, f in sent if n == "COMMAND_LONG"} <= {MAV_CMD_DO_SET_MISSION_CURRENT, 511}


def test_retask_falls_back_to_mission_set_current_when_the_command_is_refused():
    r, clock, sent = _retasker()
    r.handle("COMMAND_ACK", {"command": MAV_CMD_DO_SET_MISSION_CURRENT, "result": 3})    # UNSUPPORTED
    assert sent[-1][0] == "MISSION_SET_CURRENT" and sent[-1][1]["seq"] == 2
    r.handle("MISSION_CURRENT", {"seq": 5})
    assert r.state is RetaskStep.SET_CURRENT
    r.handle("MISSION_CURRENT", {"seq": 2})
    assert r.state is RetaskStep.FLYING


def test_retask_without_an_answer_tries_the_message_then_gives_up():
    r, clock, sent = _retasker(command_timeout_s=1.0)
    for _ in range(80):
        clock.t += 0.1
        r.tick()
    assert r.done and not r.result.ok and "were not started" in r.result.error
    assert [n for n, _ in sent].count("MISSION_SET_CURRENT") == 3


def test_retask_puts_a_vehicle_out_of_auto_back_in_auto():
    r, clock, sent = _retasker()
    r.handle("HEARTBEAT", {"base_mode": 129, "custom_mode": 5})         # LOITER
    r.handle("COMMAND_ACK", {"command": MAV_CMD_DO_SET_MISSION_CURRENT, "result": 0})
    assert r.state is RetaskStep.MODE
    cmd = [f for n, f in sent if n == "COMMAND_LONG"][-1]
    assert cmd["command"] == 176 and cmd["param2"] == AUTO
    r.handle("COMMAND_ACK", {"command": 176, "result": 0})
    assert r.state is RetaskStep.FLYING


def test_a_disarmed_vehicle_is_never_armed_again_by_a_retask():
    r, clock, sent = _retasker()
    r.handle("COMMAND_ACK", {"command": MAV_CMD_DO_SET_MISSION_CURRENT, "result": 0})
    r.handle("HEARTBEAT", {"base_mode": 1, "custom_mode": AUTO})
    assert r.done and not r.result.ok and "disarmed" in r.result.error
    assert 400 not in {f["command"] for n, f in sent if n == "COMMAND_LONG"}


def test_retask_gives_up_after_its_timeout():
    r, clock, _ = _retasker(timeout_s=5.0)
    r.handle("COMMAND_ACK", {"command": MAV_CMD_DO_SET_MISSION_CURRENT, "result": 0})
    for _ in range(60):
        clock.t += 0.1
        r.handle("HEARTBEAT", {"base_mode": 129, "custom_mode": AUTO})
        r.tick()
    assert r.done and not r.result.ok and "within 5 s" in r.result.error


def test_constants_match_the_dialect():
    from pymavlink.dialects.v20 import ardupilotmega as m

    from missionplan.vehicles import watch

    assert MAV_CMD_DO_SET_MISSION_CURRENT == m.MAV_CMD_DO_SET_MISSION_CURRENT
    assert watch.MSG_ID_BATTERY_STATUS == m.MAVLINK_MSG_ID_BATTERY_STATUS
    assert watch.COPTER_AUTO_RTL == 27
