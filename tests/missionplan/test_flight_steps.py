"""The flight step machine on a fake clock: readiness, the ArduCopter sequence, arrival with the
gimbal, timeouts. No sockets: messages are handed in and commands read back from ``send``."""

import math

import pytest

from missionplan.vehicles import flight
from missionplan.vehicles.flight import FlightSettings, FlightStep, Flyer, gimbal_pitch_from_quaternion_deg
from missionplan.vehicles.mission import build_mission
from missionplan.types import VehiclePose

POSE = VehiclePose(name="uav1", sysid=1, sensor_kind="camera", cluster=0, x_enu_m=0.0, y_enu_m=0.0,
                   heading_enu_rad=0.0, lat_deg=33.66, lon_deg=-117.85, alt_m=30.0, yaw_deg=90.0,
                   gimbal_pitch_deg=-40.0, cost=1.0)


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


class Harness:
    """A flyer, its fake clock, and the vehicle side played by the test."""

    def __init__(self, autopilot="ardupilot", speedup=1.0, **settings):
        self.clock = Clock()
        self.sent = []
        self.status = []
        self.mission = build_mission(POSE, autopilot=autopilot, home_lat_deg=33.659, home_lon_deg=-117.849)
        settings.setdefault("home_tolerance_m", None)      # the hand-played vehicle sends no home
        self.fl = Flyer(POSE, self.mission, now=self.clock, send=lambda n, f: self.sent.append((n, dict(f))),
                        settings=FlightSettings(**settings), progress=lambda s, t: self.status.append(t))
        self.autopilot = autopilot
        self.speedup = speedup
        self.boot_s = 10.0
        self.custom_mode = 0
        self.armed = False

    def commands(self, command=None):
        cmds = [f["command"] for n, f in self.sent if n == "COMMAND_LONG" and f["command"] != 511]
        return cmds if command is None else [c for c in cmds if c == command]

    def last_command(self):
        return [f for n, f in self.sent if n == "COMMAND_LONG" and f["command"] != 511][-1]

    def heartbeat(self):
        ap = 3 if self.autopilot == "ardupilot" else 12
        self.fl.handle("HEARTBEAT", {"autopilot": ap, "base_mode": 1 | (128 if self.armed else 0),
                                     "custom_mode": self.custom_mode, "type": 2})

    def advance(self, wall_s, step_s=0.1, telemetry=None):
        """Let wall time pass; the vehicle clock runs at speedup; telemetry each step."""
        n = int(round(wall_s / step_s))
        for _ in range(n):
            self.clock.t += step_s
            self.boot_s += step_s * self.speedup
            self.fl.handle("SYSTEM_TIME", {"time_boot_ms": int(self.boot_s * 1000), "time_unix_usec": 0})
            if telemetry:
                telemetry()
            self.fl.tick()
            if self.fl.done:
                return

    def ack(self, command, result=0):
        self.fl.handle("COMMAND_ACK", {"command": command, "result": result})

    def at_pose(self, gimbal_deg=None, off_m=0.0):
        lat = POSE.lat_deg + off_m / 111_000.0
        self.fl.handle("GLOBAL_POSITION_INT", {"time_boot_ms": int(self.boot_s * 1000), "lat": round(lat * 1e7),
                                               "lon": round(POSE.lon_deg * 1e7), "relative_alt": 30_000,
                                               "alt": 30_000, "vx": 0, "vy": 0, "vz": 0, "hdg": 9000})
        self.fl.handle("ATTITUDE", {"time_boot_ms": int(self.boot_s * 1000), "yaw": math.radians(90.0),
                                    "roll": 0.0, "pitch": 0.0})
        self.fl.handle("MISSION_CURRENT", {"seq": len(self.mission.items) - 1})
        if gimbal_deg is not None:
            p = math.radians(gimbal_deg) / 2
            self.fl.handle("GIMBAL_DEVICE_ATTITUDE_STATUS", {"q": [math.cos(p), 0.0, math.sin(p), 0.0]})


def _to_flying(h: Harness):
    h.heartbeat()
    h.advance(h.fl.settings.arm_retry_s + 0.1)
    if h.commands()[-1] == flight.MAV_CMD_DO_SET_MODE:
        h.ack(flight.MAV_CMD_DO_SET_MODE)
        h.custom_mode = flight.COPTER_MODE_GUIDED
        h.heartbeat()
    assert h.commands()[-1] == flight.MAV_CMD_COMPONENT_ARM_DISARM
    h.ack(flight.MAV_CMD_COMPONENT_ARM_DISARM)
    h.armed = True
    assert h.commands()[-1] == flight.MAV_CMD_NAV_TAKEOFF
    assert h.last_command()["param7"] == pytest.approx(30.0)
    h.ack(flight.MAV_CMD_NAV_TAKEOFF)
    assert h.commands()[-1] == flight.MAV_CMD_DO_SET_MODE and h.last_command()["param2"] == flight.COPTER_MODE_AUTO
    h.ack(flight.MAV_CMD_DO_SET_MODE)
    assert h.fl.state is FlightStep.FLYING


def test_constants_match_the_dialect():
    from pymavlink.dialects.v20 import ardupilotmega as m

    assert flight.MAV_CMD_NAV_TAKEOFF == m.MAV_CMD_NAV_TAKEOFF
    assert flight.MAV_CMD_DO_SET_MODE == m.MAV_CMD_DO_SET_MODE
    assert flight.MAV_CMD_MISSION_START == m.MAV_CMD_MISSION_START
    assert flight.MAV_CMD_COMPONENT_ARM_DISARM == m.MAV_CMD_COMPONENT_ARM_DISARM
    assert flight.MAV_CMD_SET_MESSAGE_INTERVAL == m.MAV_CMD_SET_MESSAGE_INTERVAL
    assert flight.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW == m.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
    assert flight.MAV_SYS_STATUS_PREARM_CHECK == m.MAV_SYS_STATUS_PREARM_CHECK
    assert flight.EKF_POS_HORIZ_ABS == m.EKF_POS_HORIZ_ABS
    assert flight.EKF_PRED_POS_HORIZ_ABS == m.EKF_PRED_POS_HORIZ_ABS
    assert flight.MAV_AUTOPILOT_ARDUPILOTMEGA == m.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert flight.MAV_AUTOPILOT_PX4 == m.MAV_AUTOPILOT_PX4
    ids = {m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, m.MAVLINK_MSG_ID_ATTITUDE,
           m.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, m.MAVLINK_MSG_ID_MISSION_CURRENT,
           m.MAVLINK_MSG_ID_SYS_STATUS, m.MAVLINK_MSG_ID_GPS_RAW_INT, m.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
           m.MAVLINK_MSG_ID_HOME_POSITION}
    assert flight.MAV_CMD_REQUEST_MESSAGE == m.MAV_CMD_REQUEST_MESSAGE
    assert flight.MSG_ID_HOME_POSITION == m.MAVLINK_MSG_ID_HOME_POSITION
    assert set(flight.TELEMETRY_RATES_HZ) == ids


def test_gimbal_pitch_from_quaternion():
    for deg in (-90.0, -40.0, 0.0, 20.0):
        p = math.radians(deg) / 2
        assert gimbal_pitch_from_quaternion_deg([math.cos(p), 0.0, math.sin(p), 0.0]) == pytest.approx(deg)
    assert gimbal_pitch_from_quaternion_deg([0, 0, 0, 0]) is None


def test_waits_out_readiness_quoting_the_autopilot_then_flies_the_ardupilot_sequence():
    h = Harness(arm_retry_s=2.0)
    h.heartbeat()
    assert h.fl.state is FlightStep.READY_WAIT
    # 40 s of refusals: GUIDED refused first, then arming refused, with the autopilot's words
    h.fl.handle("STATUSTEXT", {"severity": 2, "text": "PreArm: Need Position Estimate"})
    h.fl.handle("GPS_RAW_INT", {"fix_type": 1, "satellites_visible": 4})
    h.fl.handle("EKF_STATUS_REPORT", {"flags": 0})
    for i in range(20):
        h.advance(2.0)
        cmd = h.commands()[-1]
        if cmd == flight.MAV_CMD_DO_SET_MODE and i >= 5:
            h.ack(cmd, 0)                    # GUIDED accepted after 10 s; arming still refused
            h.custom_mode = flight.COPTER_MODE_GUIDED
            h.heartbeat()
            cmd = h.commands()[-1]
            assert cmd == flight.MAV_CMD_COMPONENT_ARM_DISARM
        h.ack(cmd, 4)        # FAILED
    assert not h.fl.done
    assert any("PreArm: Need Position Estimate" in s and "GPS no fix, 4 satellites" in s for s in h.status)
    assert h.commands(flight.MAV_CMD_DO_SET_MODE), "asked for GUIDED"
    n_tries = len(h.commands())
    assert 15 <= n_tries <= 25, n_tries           # one try per arm_retry_s, not a flood
    _to_flying(h)
    assert h.fl.result is None
    h.advance(0.5, telemetry=lambda: h.at_pose(gimbal_deg=-40.0))
    h.advance(1.0, telemetry=lambda: h.at_pose(gimbal_deg=-40.0))
    r = h.fl.result
    assert r is not None and r.ok, r
    assert r.ready_after_s == pytest.approx(40.0, abs=2.5)
    assert abs(r.gimbal_error_deg) < 1e-6 and r.position_error_m < 0.01


def test_never_ready_fails_after_the_ready_timeout_in_vehicle_time_with_the_reason():
    # speed-up 10: 120 vehicle seconds pass in 12 wall seconds
    h = Harness(speedup=10.0, ready_timeout_s=120.0, arm_retry_s=1.0)
    h.heartbeat()
    h.fl.handle("STATUSTEXT", {"severity": 2, "text": "PreArm: GPS 1: Bad fix"})
    for _ in range(30):
        h.advance(1.0)
        if h.fl.done:
            break
        h.ack(h.commands()[-1], 4)
    r = h.fl.result
    assert r is not None and not r.ok
    assert "not ready to arm after 120 s" in r.error and "PreArm: GPS 1: Bad fix" in r.error
    assert 11.0 <= r.elapsed_s <= 13.5


def test_wall_clock_stands_in_when_the_vehicle_sends_no_clock():
    h = Harness(ready_timeout_s=10.0, arm_retry_s=1.0)
    h.heartbeat()
    for _ in range(15):
        h.clock.t += 1.0
        h.fl.tick()
        if h.fl.done:
            break
        h.fl.handle("HEARTBEAT", {"autopilot": 3, "base_mode": 1, "custom_mode": 0})
        h.ack(h.commands()[-1], 1)
    assert h.fl.result is not None and "not ready to arm after 10 s" in h.fl.result.error


def test_gimbal_off_pitch_is_not_arrival_and_missing_gimbal_telemetry_is_said():
    h = Harness()
    _to_flying(h)
    h.advance(3.0, telemetry=lambda: h.at_pose(gimbal_deg=0.0))     # level camera: not there yet
    assert h.fl.result is None
    assert any("gimbal off +40.0 deg" in s for s in h.status)
    h.advance(1.5, telemetry=lambda: h.at_pose(gimbal_deg=-39.0))   # within 2 deg
    assert h.fl.result is not None and h.fl.result.ok
    assert h.fl.result.gimbal_error_deg == pytest.approx(1.0, abs=1e-6)

    h2 = Harness(gimbal_grace_s=3.0)
    _to_flying(h2)
    h2.advance(2.0, telemetry=lambda: h2.at_pose(gimbal_deg=None))
    assert h2.fl.result is None                                      # waits for the gimbal a moment
    h2.advance(3.0, telemetry=lambda: h2.at_pose(gimbal_deg=None))
    r = h2.fl.result
    assert r is not None and r.ok and r.gimbal_error_deg is None and "no gimbal telemetry" in r.note


def test_hold_window_counts_vehicle_time():
    h = Harness(speedup=10.0, hold_window_s=5.0)
    _to_flying(h)
    h.advance(0.3, telemetry=lambda: h.at_pose(gimbal_deg=-40.0))    # 3 vehicle s
    assert h.fl.result is None
    h.advance(0.3, telemetry=lambda: h.at_pose(gimbal_deg=-40.0))    # 6 vehicle s
    assert h.fl.result is not None and h.fl.result.ok


def test_lost_link_and_arrival_timeout():
    h = Harness(link_timeout_s=5.0)
    h.heartbeat()
    h.clock.t += 5.5
    h.fl.tick()
    assert h.fl.result is not None and "lost link" in h.fl.result.error

    h = Harness(timeout_s=30.0)
    _to_flying(h)
    h.advance(31.0, telemetry=lambda: h.at_pose(gimbal_deg=-40.0, off_m=50.0))
    assert h.fl.result is not None and "did not hold its pose within 30 s of arming" in h.fl.result.error


def _armed(h: Harness) -> None:
    """GUIDED and arming accepted at the first attempt: the flyer is at its takeoff."""
    h.heartbeat()
    h.advance(2.1)
    h.ack(flight.MAV_CMD_DO_SET_MODE)
    h.custom_mode = flight.COPTER_MODE_GUIDED
    h.ack(flight.MAV_CMD_COMPONENT_ARM_DISARM)
    assert h.fl.state is FlightStep.TAKEOFF


def test_disarm_on_the_ground_rearms_and_unsupported_is_final():
    h = Harness()
    _armed(h)
    h.armed = False
    h.heartbeat()                          # disarmed itself before the takeoff got through
    assert h.fl.state is FlightStep.READY_WAIT
    h.advance(2.5)
    assert h.commands()[-1] == flight.MAV_CMD_COMPONENT_ARM_DISARM   # already in GUIDED

    h = Harness()
    h.heartbeat()
    h.advance(0.1)
    h.ack(flight.MAV_CMD_DO_SET_MODE, 3)   # UNSUPPORTED: never going to work
    assert h.fl.result is not None and "GUIDED mode UNSUPPORTED" in h.fl.result.error


def test_px4_starts_the_mission_which_arms_it():
    h = Harness(autopilot="px4")
    h.heartbeat()
    h.advance(0.1)
    assert h.commands() == [flight.MAV_CMD_MISSION_START]     # no separate arm: PX4 arms on it
    assert h.last_command()["param1"] == 0.0
    h.ack(flight.MAV_CMD_MISSION_START)
    assert h.fl.state is FlightStep.FLYING


def test_px4_mission_start_refused_while_not_ready_is_sent_again_with_px4s_words():
    """PX4 denies the start until its navigator holds a valid mission (home set), and rejects it
    for now while arming is refused; both are waited out, one start per arm_retry_s of
    vehicle time, and the wait shows PX4's texts (the Preflight Fail detail with the refusal)."""
    h = Harness(autopilot="px4", speedup=20.0, arm_retry_s=2.0, ready_timeout_s=1000.0)
    h.heartbeat()
    h.advance(0.1)
    h.fl.handle("STATUSTEXT", {"text": "Mission start denied! No valid mission", "severity": 2})
    h.ack(flight.MAV_CMD_MISSION_START, 2)                    # DENIED
    assert h.fl.state is FlightStep.READY_WAIT and h.fl.result is None
    h.advance(0.3)
    assert len(h.commands(flight.MAV_CMD_MISSION_START)) == 2
    assert any("Mission start denied! No valid mission" in t for t in h.status), h.status
    h.fl.handle("STATUSTEXT", {"text": "Preflight Fail: horizontal position unstable", "severity": 2})
    h.fl.handle("STATUSTEXT", {"text": "Arming denied: Resolve system health failures first", "severity": 2})
    h.ack(flight.MAV_CMD_MISSION_START, 1)                    # TEMPORARILY_REJECTED
    h.advance(0.3)
    assert len(h.commands(flight.MAV_CMD_MISSION_START)) == 3
    assert any("Arming denied: Resolve system health failures first (Preflight Fail: horizontal "
               "position unstable)" in t for t in h.status), h.status
    h.ack(flight.MAV_CMD_MISSION_START)
    assert h.fl.state is FlightStep.FLYING


def test_px4_never_ready_fails_with_px4s_reason():
    h = Harness(autopilot="px4", ready_timeout_s=6.0)
    h.heartbeat()
    for _ in range(40):
        h.advance(0.5)
        if h.fl.done:
            break
        if h.fl._pending is not None:
            h.fl.handle("STATUSTEXT", {"text": "Mission start denied! No valid mission", "severity": 2})
            h.ack(h.fl._pending, 2)
    r = h.fl.result
    assert r is not None and not r.ok
    assert r.error.startswith("uav1 sysid 1: not ready to arm after 6 s: Mission start denied! No valid "
                              "mission"), r.error


def test_unanswered_command_is_sent_again():
    h = Harness(command_timeout_s=1.5)
    _armed(h)
    n = len(h.commands(flight.MAV_CMD_NAV_TAKEOFF))
    h.advance(2.0)
    assert len(h.commands(flight.MAV_CMD_NAV_TAKEOFF)) == n + 1


def test_takeoff_refused_after_arming_is_final():
    h = Harness()
    _armed(h)
    h.ack(flight.MAV_CMD_NAV_TAKEOFF, 4)
    assert h.fl.result is not None and h.fl.result.error == "uav1 sysid 1: takeoff FAILED"


def test_arm_attempts_follow_vehicle_time_with_a_wall_clock_floor():
    # speed-up 20: 2 vehicle seconds are 0.1 wall seconds, but attempts are >= 0.2 wall s apart
    h = Harness(speedup=20.0, arm_retry_s=2.0, ready_timeout_s=1000.0)
    h.heartbeat()
    h.custom_mode = flight.COPTER_MODE_GUIDED
    h.heartbeat()
    for _ in range(50):
        h.advance(0.1)
        if h.fl._pending is not None:
            h.ack(h.fl._pending, 4)
    n = len(h.commands(flight.MAV_CMD_COMPONENT_ARM_DISARM))
    assert 20 <= n <= 26, n           # 5 wall s / 0.2 s; at speed-up 1 it would be 2 or 3


def test_a_vehicle_clock_heard_after_the_first_attempt_does_not_stall_the_retries():
    h = Harness(arm_retry_s=2.0)
    h.heartbeat()                      # first attempt timed on the wall clock (no vehicle clock yet)
    h.fl.tick()
    assert h.commands() == [flight.MAV_CMD_DO_SET_MODE]
    h.ack(flight.MAV_CMD_DO_SET_MODE, 4)
    h.advance(5.0)                     # now the vehicle's time_boot_ms arrives with every step
    assert len(h.commands()) >= 2


def test_statustext_chunks_are_put_back_together_as_px4_sends_them():
    """PX4 v1.16 (measured): "Arming denied: Resolve system health failures first\\t" arrives as
    two STATUSTEXTs of one id; its ids start at 0; a 50-character text is one full chunk."""
    j = flight.StatusTextChunks()
    first = "Arming denied: Resolve system health failures firs"
    assert len(first) == 50
    assert j.add({"text": first, "id": 0, "chunk_seq": 0}) == (first, False)
    assert j.add({"text": "t\t", "id": 0, "chunk_seq": 1}) == (
        "Arming denied: Resolve system health failures first", True)
    assert j.add({"text": "Armed by external command\t", "id": 1, "chunk_seq": 0}) == (
        "Armed by external command", False)
    assert j.add({"text": "x" * 50, "id": 2, "chunk_seq": 0})[1] is False
    assert j.add({"text": "Landed", "id": 3, "chunk_seq": 0}) == ("Landed", False)   # a new id
    assert j.add({"text": "PreArm: Need Position Estimate"}) == ("PreArm: Need Position Estimate", False)


def test_a_chunked_px4_refusal_is_shown_whole():
    h = Harness(autopilot="px4", ready_timeout_s=1000.0)
    h.heartbeat()
    h.advance(0.1)
    h.fl.handle("STATUSTEXT", {"text": "Arming denied: Resolve system health failures firs", "id": 7,
                               "chunk_seq": 0, "severity": 2})
    h.fl.handle("STATUSTEXT", {"text": "t\t", "id": 7, "chunk_seq": 1, "severity": 2})
    h.ack(flight.MAV_CMD_MISSION_START, 1)
    h.advance(2.5)
    assert any(t.endswith("Arming denied: Resolve system health failures first") for t in h.status), h.status


def test_results_and_events_carry_the_step_by_its_plain_name():
    class Sink:
        def __init__(self):
            self.events = []

        def event(self, kind, payload):
            self.events.append((kind, payload))

    h = Harness(link_timeout_s=5.0)
    sink = h.fl.sink = Sink()
    h.heartbeat()
    assert h.fl.state is FlightStep.READY_WAIT
    h.fl.say("waiting")
    h.clock.t += 5.5
    h.fl.tick()
    r = h.fl.result
    assert h.fl.state is FlightStep.FAILED and r.state == "ready_wait" and type(r.state) is str
    assert "state ready_wait)" in r.error
    states = [p["state"] for kind, p in sink.events if kind == "flight_status"]
    assert states and all(type(s) is str for s in states) and "ready_wait" in states
    assert [p["state"] for kind, p in sink.events if kind == "flight_result"] == ["ready_wait"]


def _home(h, lat_deg, lon_deg):
    h.fl.handle("HOME_POSITION", {"latitude": round(lat_deg * 1e7), "longitude": round(lon_deg * 1e7),
                                  "altitude": 10_000})


def test_a_home_beyond_the_tolerance_fails_the_vehicle_before_arming_with_both_positions():
    h = Harness(home_tolerance_m=50.0)
    h.heartbeat()
    h.advance(1.0)
    # no home yet: it is asked for, and the vehicle is not armed
    assert any(f["command"] == flight.MAV_CMD_REQUEST_MESSAGE and f["param1"] == 242.0
               for n, f in h.sent if n == "COMMAND_LONG")
    assert not h.commands(flight.MAV_CMD_COMPONENT_ARM_DISARM) and not h.commands(flight.MAV_CMD_DO_SET_MODE)
    _home(h, 33.659 + 0.018, -117.849)           # ~2 km north of the plan's home
    r = h.fl.result
    assert r is not None and not r.ok and r.state == "ready_wait"
    assert "33.6770000,-117.8490000" in r.error and "33.6590000,-117.8490000" in r.error
    assert "1,996 m from the plan's home" in r.error and "tolerance 50 m" in r.error and "not armed" in r.error
    assert not h.commands(flight.MAV_CMD_COMPONENT_ARM_DISARM)


def test_a_home_within_the_tolerance_flies_and_no_check_flies_anyway():
    h = Harness(home_tolerance_m=50.0)
    h.heartbeat()
    _home(h, 33.659 + 0.0002, -117.849)          # ~22 m off
    _to_flying(h)
    h2 = Harness(home_tolerance_m=None)          # --ignore-home
    h2.heartbeat()
    _home(h2, 33.659 + 0.018, -117.849)
    _to_flying(h2)


def test_a_vehicle_that_never_reports_its_home_is_not_ready_and_says_so():
    h = Harness(home_tolerance_m=50.0, ready_timeout_s=10.0, arm_retry_s=1.0)
    h.heartbeat()
    h.advance(12.0)
    r = h.fl.result
    assert r is not None and not r.ok and "not ready to arm" in r.error and "HOME_POSITION" in r.error


def test_a_vehicle_that_never_armed_has_no_pose_error_and_the_table_says_so():
    from missionplan.types import UploadResult
    from missionplan.vehicles.flightreport import arrival_table

    h = Harness(ready_timeout_s=5.0, arm_retry_s=1.0)
    h.heartbeat()
    # no GPS fix: the autopilot reports 0,0 (12,562 km from the pose)
    h.fl.handle("GLOBAL_POSITION_INT", {"lat": 0, "lon": 0, "relative_alt": 0, "alt": 0, "hdg": 0})
    h.fl.handle("ATTITUDE", {"yaw": 0.0, "roll": 0.0, "pitch": 0.0})
    for _ in range(10):
        h.advance(1.0)
        if h.fl.done:
            break
        h.ack(h.commands()[-1], 4)
    r = h.fl.result
    assert r is not None and not r.ok and "not ready to arm" in r.error
    assert r.position_error_m is None and r.alt_error_m is None and r.heading_error_deg is None
    table = arrival_table([h.mission], [UploadResult("uav1", 1, True, 6, 0, 0.1, True)], [r])
    row = table.splitlines()[1]
    assert "12" not in row.split("FAILED (ready_wait)")[1].split()[0] and row.count("\u2013") >= 4, table


def test_time_at_the_fleets_departure_gate_does_not_count_towards_the_ready_timeout():
    """Two flyers share a gate; one never becomes ready. The ready one waits at the gate beyond
    its own ready timeout without failing, goes once the other has failed, and still has its
    whole ready timeout to arm."""
    from missionplan.vehicles.fleetwatch import gate_fleet

    ready, late = Harness(ready_timeout_s=6.0), Harness(ready_timeout_s=6.0)
    gate_fleet([ready.fl, late.fl])
    for h in (ready, late):
        h.heartbeat()
    late.fl.handle("SYS_STATUS", {"onboard_control_sensors_present": 0x10000000,
                                  "onboard_control_sensors_health": 0})       # its checks fail
    for _ in range(40):                                    # 4 s of wall and vehicle time each
        ready.advance(0.1)
        late.advance(0.1)
    assert not ready.fl.done and not late.fl.done
    assert ready.commands() == [] and "waiting for the fleet" in ready.status[-1]
    for _ in range(30):                                    # past both ready timeouts
        ready.advance(0.1)
        late.advance(0.1)
    assert late.fl.done and not late.fl.result.ok and "not ready to arm after 6 s" in late.fl.result.error
    assert not ready.fl.done, ready.fl.result              # it was waiting for the fleet, not late
    ready.advance(0.3)
    assert ready.commands()[:1] == [flight.MAV_CMD_DO_SET_MODE]   # the fleet goes: GUIDED, then arm
