"""The simulated vehicle flies: commands, modes, the kinematic model, telemetry, link loss."""

from __future__ import annotations

import dataclasses
import math
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl.kinematics import FlightModel
from sitl.limits import KinematicLimits, wrap180
from sitl.mock_vehicle import COPTER_MODES, MockVehicle, px4_custom_mode

pytestmark = pytest.mark.timeout(90)

HOME = (33.6405, -117.8443, 10.0)


def run_until(fm: FlightModel, cond, max_s: float = 300.0, dt_s: float = 0.05) -> float:
    t = 0.0
    while t < max_s:
        if cond():
            return t
        fm.step(dt_s)
        t += dt_s
    raise AssertionError(f"condition not met within {max_s} simulated s")


def fly(fm: FlightModel, items, *, settle_s: float = 60.0) -> None:
    fm.set_mission(items)
    run_until(fm, lambda: fm.ready)
    if fm.autopilot == "ardupilot":
        assert fm.set_mode("GUIDED") == (True, "")
    assert fm.arm() == (True, "")
    assert fm.mission_start() == (True, "")
    t = 0.0
    while t < settle_s:
        fm.step(0.05)
        t += 0.05


# ----------------------------------------------------------------------------- flight model


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_model_flies_the_deployment_mission_to_pose_and_heading(autopilot, helpers):
    fm = FlightModel(autopilot, *HOME)
    items = helpers.deployment_mission(autopilot, yaw_deg=250.0, north_m=-35.0, east_m=12.0)
    fly(fm, items)
    s = fm.state
    target = items[-1]
    e, n = fm.to_local(target.x * 1e-7, target.y * 1e-7)
    assert math.hypot(s.east_m - e, s.north_m - n) < 1e-6
    assert s.alt_m == pytest.approx(20.0, abs=1e-6)
    assert abs(wrap180(s.yaw_deg - 250.0)) < 1e-6
    assert s.gimbal_pitch_deg == pytest.approx(-45.0)
    assert s.armed and not s.landed and fm.current_seq == len(items) - 1
    reached = [v for k, v in fm.events if k == "MISSION_ITEM_REACHED"]
    if autopilot == "px4":      # as PX4 SIH: every item up to the gimbal, never the LOITER_UNLIM
        assert reached == list(range(len(items) - 1))
    else:   # as ArduCopter SITL: takeoff, waypoint, then the CONDITION_YAW once the heading is
        assert reached == [1, 2, 3]          # reached; a LOITER_UNLIM is never "reached"


def test_model_ardupilot_ignores_waypoint_yaw_and_faces_the_track(helpers):
    h = helpers
    lat, lon = 33.6405 + 30 / 111_320.0, -117.8443 + 40 / (111_320.0 * math.cos(math.radians(33.64)))
    items = [h.wp(0, *HOME[:2], 0.0), h.wp(1, *HOME[:2], 20.0, command=22),
             h.wp(2, lat, lon, 20.0, p4=200.0), h.wp(3, lat, lon, 20.0, command=17, p4=200.0)]
    fm = FlightModel("ardupilot", *HOME)
    fly(fm, items)
    track = math.degrees(math.atan2(40.0, 30.0))
    assert abs(wrap180(fm.state.yaw_deg - track)) < 1.0, fm.state.yaw_deg
    px4 = FlightModel("px4", *HOME)
    fly(px4, [dataclasses.replace(i, seq=i.seq - 1) for i in items[1:]])
    assert abs(wrap180(px4.state.yaw_deg - 200.0)) < 1e-6


def test_model_ardupilot_condition_yaw_last_does_nothing_relative_works(helpers):
    h = helpers
    lat = 33.6405 + 50 / 111_320.0
    base = [h.wp(0, *HOME[:2], 0.0), h.wp(1, *HOME[:2], 15.0, command=22),
            h.wp(2, lat, HOME[1], 15.0)]                       # due north
    last = base + [h.do(3, 115, p1=90.0)]
    fm = FlightModel("ardupilot", *HOME)
    fly(fm, last)
    assert abs(wrap180(fm.state.yaw_deg - 0.0)) < 1.0          # still facing north
    rel = base + [h.do(3, 115, p1=30.0, p3=-1.0, p4=1.0),      # 30 deg counter-clockwise
                  h.wp(4, lat, HOME[1], 15.0, command=17)]
    fm = FlightModel("ardupilot", *HOME)
    fly(fm, rel)
    assert abs(wrap180(fm.state.yaw_deg - 330.0)) < 1e-6


def test_model_px4_nan_yaw_keeps_heading_and_hold_times(helpers):
    h = helpers
    lat = 33.6405 + 20 / 111_320.0
    items = [h.wp(0, *HOME[:2], 10.0, command=22, p4=float("nan")),
             h.wp(1, lat, HOME[1], 10.0, p1=8.0, p4=float("nan")),    # hold 8 s
             h.wp(2, HOME[0], HOME[1], 10.0, p4=45.0)]
    fm = FlightModel("px4", *HOME)
    fm.set_mission(items)
    run_until(fm, lambda: fm.ready)
    fm.arm()
    fm.mission_start()
    e1, n1 = fm.to_local(items[1].x * 1e-7, items[1].y * 1e-7)
    run_until(fm, lambda: fm.current_seq == 1 and
              math.hypot(fm.state.east_m - e1, fm.state.north_m - n1) <= 2.0)
    t_next = run_until(fm, lambda: fm.current_seq == 2)
    assert 7.9 <= t_next <= 8.5, t_next                        # held 8 s inside the radius
    assert ("MISSION_ITEM_REACHED", 1) in fm.events             # reported after the hold
    run_until(fm, lambda: ("MISSION_ITEM_REACHED", 2) in fm.events)
    assert abs(wrap180(fm.state.yaw_deg - 45.0)) <= 12.0      # accepted within MIS_YAW_ERR
    run_until(fm, lambda: abs(wrap180(fm.state.yaw_deg - 45.0)) < 1e-6, max_s=5)


def test_model_mission_without_home_placeholder_never_leaves_the_ground(helpers):
    """A PX4-shaped mission on ArduPilot: seq 0 (the takeoff) is taken as home and lost."""
    items = helpers.deployment_mission("px4")
    fm = FlightModel("ardupilot", *HOME)
    fly(fm, items, settle_s=120.0)
    assert fm.state.landed and fm.state.alt_m == 0.0 and fm.current_seq == 1
    px4 = FlightModel("px4", *HOME)
    fly(px4, [dataclasses.replace(i, seq=i.seq - 1) for i in items[1:]])   # no takeoff item
    assert px4.state.alt_m == pytest.approx(items[-1].z) and not px4.state.landed


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_model_rtl_lands_at_home_and_disarms(autopilot, helpers):
    h = helpers
    lat = 33.6405 + 60 / 111_320.0
    rtl = h.do(0, 20)                                          # RTL in frame 2
    if autopilot == "ardupilot":
        items = [h.wp(0, *HOME[:2], 0.0), h.wp(1, *HOME[:2], 12.0, command=22),
                 h.wp(2, lat, HOME[1], 12.0), dataclasses.replace(rtl, seq=3)]
    else:
        items = [h.wp(0, *HOME[:2], 12.0, command=22), h.wp(1, lat, HOME[1], 12.0),
                 dataclasses.replace(rtl, seq=2)]
    fm = FlightModel(autopilot, *HOME)
    fly(fm, items, settle_s=5.0)
    run_until(fm, lambda: not fm.armed, max_s=400)
    s = fm.state
    assert s.landed and s.alt_m == 0.0 and math.hypot(s.east_m, s.north_m) < 1e-6
    assert fm.mission_complete
    climbs = KinematicLimits.for_profile(autopilot).rtl_alt_m
    assert climbs in (15.0, 60.0)


def test_model_arming_rules():
    fm = FlightModel("ardupilot", *HOME, ready_after_s=3.0)
    ok, why = fm.arm()
    assert not ok and why.startswith("Arm: ")
    run_until(fm, lambda: fm.ready)
    fm.set_mission([])
    assert fm.set_mode("AUTO")[0] is False                       # no mission
    ok, why = fm.arm(refuse=True)
    assert not ok
    assert fm.arm() == (True, "")
    assert fm.takeoff(10.0)[0] is False                          # not in GUIDED
    assert fm.set_mode("GUIDED")[0] and fm.takeoff(10.0)[0]
    run_until(fm, lambda: fm.state.alt_m >= 10.0)
    assert fm.disarm()[0] is False and fm.disarm(force=True)[0]
    px4 = FlightModel("px4", *HOME, ready_after_s=0.0)
    assert px4.arm() == (True, "") and px4.takeoff(float("nan"))[0]
    run_until(px4, lambda: px4.state.mode == "AUTO.LOITER")
    assert px4.state.alt_m == pytest.approx(2.5)


# ----------------------------------------------------------------------------- over UDP


def start_flight(g, v, autopilot: str, target: int) -> None:
    if autopilot == "ardupilot":
        ack = g.command(target, M.MAV_CMD_DO_SET_MODE, 1, COPTER_MODES["GUIDED"])
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    for _ in range(50):
        ack = g.command(target, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None
        if ack.result == M.MAV_RESULT_ACCEPTED:
            break
        time.sleep(0.05)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    ack = g.command(target, M.MAV_CMD_MISSION_START, 0, 0)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


def last_of(msgs, name):
    found = [m for m in msgs if m.get_type() == name]
    return found[-1] if found else None


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_mission_flown_at_speedup_ends_on_pose_and_heading(autopilot, gcs_factory, helpers):
    yaw = 287.5
    items = helpers.deployment_mission(autopilot, yaw_deg=yaw, pitch_deg=-30.0,
                                       north_m=45.0, east_m=-25.0, alt_m=18.0)
    with MockVehicle(3, autopilot=autopilot, speedup=40.0) as v:
        g = gcs_factory(v.address)
        assert g.upload(items, target=3)["ack"] == M.MAV_MISSION_ACCEPTED
        start_flight(g, v, autopilot, 3)
        deadline = time.monotonic() + 20
        done = False
        # neither reports a LOITER_UNLIM reached: PX4 its gimbal item before it, ArduCopter the
        # CONDITION_YAW (seq 3) once the heading is reached
        last = len(items) - 2 if autopilot == "px4" else 3
        while time.monotonic() < deadline and not done:
            g.drain(0.3)
            done = any(m.get_type() == "MISSION_ITEM_REACHED" and m.seq == last
                       for m in g.received)
        assert done, "the vehicle never reached its last item"
        g.drain(0.6)                                   # fresh telemetry after arrival
        pos = last_of(g.received, "GLOBAL_POSITION_INT")
        att = last_of(g.received, "ATTITUDE")
        gim = last_of(g.received, "GIMBAL_DEVICE_ATTITUDE_STATUS")
        hb = last_of([m for m in g.received if m.get_srcSystem() == 3], "HEARTBEAT")
        cur = last_of(g.received, "MISSION_CURRENT")
        # position within the acceptance radius of the commanded pose, heading within 1 deg
        target = items[-1]
        dn = (pos.lat - target.x) * 1e-7 * 111_320.0
        de = (pos.lon - target.y) * 1e-7 * 111_320.0 * math.cos(math.radians(33.64))
        assert math.hypot(dn, de) < 2.0
        assert pos.relative_alt / 1000.0 == pytest.approx(18.0, abs=0.5)
        assert abs(wrap180(math.degrees(att.yaw) - yaw)) < 1.0
        assert abs(wrap180(pos.hdg / 100.0 - yaw)) < 1.0
        w, x, y, z = gim.q
        pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
        assert pitch == pytest.approx(-30.0, abs=0.5)
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        if autopilot == "ardupilot":
            assert hb.custom_mode == COPTER_MODES["AUTO"]
        else:
            assert hb.custom_mode == px4_custom_mode(4, 4)
        assert cur.seq == len(items) - 1
        reached = [m.seq for m in g.received if m.get_type() == "MISSION_ITEM_REACHED"]
        first = 1 if autopilot == "ardupilot" else 0
        assert reached[0] == first
        sys_status = last_of(g.received, "SYS_STATUS")
        assert sys_status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
        assert v.stats["handler_errors"] == 0, v.last_error


@pytest.mark.slow
def test_ardupilot_ignores_waypoint_param4_over_the_wire(gcs_factory, helpers):
    """The same PX4-style mission (yaw in param4) on ArduPilot ends facing the track."""
    h = helpers
    lat, lon = 33.6405 + 30 / 111_320.0, -117.8443 + 40 / (111_320.0 * math.cos(math.radians(33.64)))
    items = [h.wp(0, *HOME[:2], 0.0), h.wp(1, *HOME[:2], 20.0, command=22, p4=200.0),
             h.wp(2, lat, lon, 20.0, p4=200.0), h.wp(3, lat, lon, 20.0, command=17, p4=200.0)]
    with MockVehicle(1, autopilot="ardupilot", speedup=40.0) as v:
        g = gcs_factory(v.address)
        assert g.upload(items)["ack"] == M.MAV_MISSION_ACCEPTED
        start_flight(g, v, "ardupilot", 1)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            g.drain(0.3)
            if any(m.get_type() == "MISSION_ITEM_REACHED" and m.seq == 3 for m in g.received):
                break
        g.drain(0.5)
        att = last_of(g.received, "ATTITUDE")
        heading = math.degrees(att.yaw) % 360.0
        assert abs(wrap180(heading - math.degrees(math.atan2(40, 30)))) < 1.0, heading
        assert abs(wrap180(heading - 200.0)) > 90.0


@pytest.mark.parametrize("autopilot,code", [("ardupilot", M.MAV_RESULT_FAILED),
                                            ("px4", M.MAV_RESULT_TEMPORARILY_REJECTED)])
def test_refuse_arm(autopilot, code, gcs_factory):
    with MockVehicle(1, autopilot=autopilot, refuse_arm=True, speedup=20.0) as v:
        g = gcs_factory(v.address)
        time.sleep(0.3)                                # well past the ready delay
        if autopilot == "ardupilot":
            g.command(1, M.MAV_CMD_DO_SET_MODE, 1, COPTER_MODES["GUIDED"])
        for _ in range(3):
            ack = g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert ack is not None and ack.result == code
        text = g.wait("STATUSTEXT", 1.0, cond=lambda m: "rm" in m.text)
        assert text is not None
        hb = g.wait("HEARTBEAT", 2.0)
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert not v.state.armed


@pytest.mark.slow
def test_arming_waits_for_gps_and_ekf(gcs_factory):
    with MockVehicle(1, autopilot="ardupilot", ready_after_s=30.0, speedup=20.0) as v:
        g = gcs_factory(v.address)
        g.command(1, M.MAV_CMD_DO_SET_MODE, 1, COPTER_MODES["GUIDED"])
        ack = g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == M.MAV_RESULT_FAILED
        ekf = g.wait("EKF_STATUS_REPORT", 2.0)
        assert ekf is not None and not ekf.flags & M.EKF_POS_HORIZ_ABS
        time.sleep(1.6)                                 # 30 s of simulated time
        ekf = g.wait("EKF_STATUS_REPORT", 2.0, cond=lambda m: m.flags & M.EKF_POS_HORIZ_ABS)
        assert ekf is not None
        assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED


@pytest.mark.slow
def test_link_loss_at_a_given_time_and_restore(gcs_factory, helpers):
    items = helpers.deployment_mission("px4", north_m=800.0, east_m=0.0)
    with MockVehicle(1, autopilot="px4", speedup=20.0, link_loss_at_s=20.0) as v:
        g = gcs_factory(v.address)
        assert g.upload(items)["ack"] == M.MAV_MISSION_ACCEPTED
        start_flight(g, v, "px4", 1)
        deadline = time.monotonic() + 5
        while not v.silent and time.monotonic() < deadline:
            time.sleep(0.05)
        assert v.silent, "link loss did not happen"
        # the vehicle keeps flying its mission without us
        d0 = v.state.north_m
        time.sleep(0.3)
        assert v.state.north_m > d0 + 10.0
        g.drain(0.2)
        before = v.stats["frames_tx"]
        g.send(g.mav.mission_clear_all_encode(1, 1, 0))  # ignored while the link is down
        heard = g.drain(1.2)
        assert heard == [] and v.stats["frames_tx"] == before
        v.restore_link()
        hb = g.wait("HEARTBEAT", 2.0)
        assert hb is not None and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert v.mission == items


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_modes_by_command_and_set_mode_message(autopilot, gcs_factory, helpers):
    with MockVehicle(1, autopilot=autopilot, speedup=20.0, ready_after_s=2.0) as v:
        g = gcs_factory(v.address)
        time.sleep(0.2)
        if autopilot == "ardupilot":
            ack = g.command(1, M.MAV_CMD_DO_SET_MODE, 1, COPTER_MODES["LOITER"])
            assert ack.result == M.MAV_RESULT_ACCEPTED
            hb = g.wait("HEARTBEAT", 2.0, cond=lambda m: m.custom_mode == 5)
            assert hb is not None and hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
            g.send(g.mav.set_mode_encode(1, 1, COPTER_MODES["GUIDED"]))
            ack = g.wait("COMMAND_ACK", 1.0)
            assert (ack.command, ack.result) == (M.MAVLINK_MSG_ID_SET_MODE, 0)
            assert g.command(1, M.MAV_CMD_DO_SET_MODE, 1, 99).result == M.MAV_RESULT_FAILED
            assert g.command(1, M.MAV_CMD_DO_SET_MODE, 1, 3).result == M.MAV_RESULT_FAILED
            # GUIDED takeoff by command, then RTL: lands at home and disarms
            assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
            assert g.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8.0).result == 0
        else:
            ack = g.command(1, M.MAV_CMD_DO_SET_MODE, 1, 3)          # POSCTL
            assert ack.result == M.MAV_RESULT_ACCEPTED
            hb = g.wait("HEARTBEAT", 2.0, cond=lambda m: m.custom_mode == px4_custom_mode(3))
            assert hb is not None
            g.send(g.mav.set_mode_encode(1, 1, px4_custom_mode(4, 3)))  # AUTO.LOITER
            ack = g.wait("COMMAND_ACK", 1.0)
            assert (ack.command, ack.result) == (M.MAV_CMD_DO_SET_MODE, 0)
            assert g.command(1, M.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == \
                M.MAV_RESULT_TEMPORARILY_REJECTED                       # no mission
            assert g.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
            assert g.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 18.0).result == 0
        deadline = time.monotonic() + 5
        while v.state.alt_m < 7.9 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert v.state.alt_m >= 7.9
        assert g.command(1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 15
        while v.state.armed and time.monotonic() < deadline:
            time.sleep(0.1)
        s = v.state
        assert not s.armed and s.landed and math.hypot(s.east_m, s.north_m) < 1e-6


def test_requests_and_unknown_commands(gcs_factory):
    with MockVehicle(1, autopilot="px4", speedup=20.0) as v:
        g = gcs_factory(v.address)
        time.sleep(0.2)
        assert g.command(1, 31000).result == M.MAV_RESULT_UNSUPPORTED
        assert g.command(1, M.MAV_CMD_REQUEST_MESSAGE,
                         M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
        ver = g.wait("AUTOPILOT_VERSION", 1.0)
        assert ver is not None and ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert g.command(1, M.MAV_CMD_GET_HOME_POSITION).result == 0
        home = g.wait("HOME_POSITION", 1.0)
        assert home.latitude == round(HOME[0] * 1e7) and home.altitude == 10_000
        ack = g.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)
        assert ack.result == 0
        g.drain(0.4)
        assert g.wait("ATTITUDE", 1.0) is None
        assert g.command(1, M.MAV_CMD_CONDITION_YAW, 90).result == M.MAV_RESULT_UNSUPPORTED
        assert v.stats["commands_received"] == 5
