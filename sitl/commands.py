"""Commands and flight modes of the simulated vehicles (a part of ``MockVehicle``, working
through ``sitl.interface``).

COMMAND_LONG and COMMAND_INT ARM_DISARM (force-disarm with param2 21196), NAV_TAKEOFF
(ArduPilot: GUIDED, param7 above home; PX4: param7 AMSL, NaN = 2.5 m), MISSION_START (PX4:
AUTO.MISSION and arm, DENIED without a valid mission, TEMPORARILY_REJECTED while not armable),
DO_SET_MODE (ArduPilot: param2 = Copter mode; PX4: param2 main, param3 sub mode), SET_MODE
(ArduPilot acks with command 11, PX4 with 176), NAV_RETURN_TO_LAUNCH, NAV_LAND, DO_REPOSITION
(COMMAND_INT; PX4 also COMMAND_LONG), CONDITION_YAW (ArduPilot), DO_GIMBAL_MANAGER_PITCHYAW
(PX4: from the one in primary control only), DO_GIMBAL_MANAGER_CONFIGURE (PX4),
DO_MOUNT_CONTROL, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT, REQUEST_MESSAGE,
REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION, SET_MESSAGE_INTERVAL; anything else is
acked UNSUPPORTED. (ArduPilot's guided go-to by MISSION_ITEM with current=2 is part of its
mission server, ``sitl.profile_ardupilot``.)

Modes: ArduCopter custom_mode STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5, RTL 6,
LAND 9; PX4 custom_mode = main << 16 | sub << 24 with main MANUAL 1, ALTCTL 2, POSCTL 3,
AUTO 4 (sub TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6), OFFBOARD 6, STABILIZED 7.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as M

from .interface import MissionStore, Streams, Vehicle

#: ArduCopter's magic param2 of a forced disarm (MAV_CMD_COMPONENT_ARM_DISARM).
FORCE_DISARM_MAGIC = 21196
#: Frames whose altitude is relative to home (terrain frames: flat ground at home).
RELATIVE_ALT_FRAMES = frozenset({
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})

# ArduCopter flight modes (custom_mode numbers).
COPTER_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5,
                "RTL": 6, "CIRCLE": 7, "LAND": 9, "BRAKE": 17, "SMART_RTL": 21}
# PX4 custom mode: main mode (bits 16-23) and sub mode (bits 24-31) of custom_mode.
PX4_MAIN_MODES = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
                  "STABILIZED": 7}
PX4_AUTO_SUB_MODES = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


_REQUESTABLE = {"AUTOPILOT_VERSION", "HOME_POSITION", "HEARTBEAT", "MISSION_CURRENT",
                "EKF_STATUS_REPORT"}


def _msg_name(msg_id: int) -> str | None:
    cls = M.mavlink_map.get(msg_id)
    return None if cls is None else cls.msgname


def mode_bits(autopilot: str, mode: str, armed: bool) -> tuple[int, int]:
    """(base_mode, custom_mode) of the HEARTBEAT for a flight mode name."""
    armed_bit = M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    if autopilot == "ardupilot":
        base = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | armed_bit)
        if mode in ("AUTO", "RTL", "LOITER", "GUIDED", "CIRCLE", "POSHOLD", "BRAKE",
                    "SMART_RTL"):
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        return base, COPTER_MODES.get(mode, 0)
    main, _, sub = mode.partition(".")
    custom = px4_custom_mode(PX4_MAIN_MODES.get(main, 0), PX4_AUTO_SUB_MODES.get(sub, 0))
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed_bit
    if main in ("AUTO", "OFFBOARD"):
        base |= (M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
                 | M.MAV_MODE_FLAG_STABILIZE_ENABLED)
    else:
        base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if main == "POSCTL":
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    return base, custom


class Commands:
    """COMMAND_LONG / COMMAND_INT / SET_MODE handling of one vehicle."""

    def __init__(self, vehicle: Vehicle, server: MissionStore, streams: Streams) -> None:
        self.v = vehicle
        self.server = server
        self.streams = streams

    def _result_failed(self) -> int:
        return M.MAV_RESULT_FAILED if self.v.autopilot == "ardupilot" else \
            M.MAV_RESULT_TEMPORARILY_REJECTED

    def _ack(self, command: int, result: int, src: tuple[int, int]) -> None:
        self.v.send(self.v.mav.command_ack_encode(command, result, 0, 0, src[0], src[1]))

    def _mode_from_numbers(self, custom_main: int, custom_sub: int) -> str | None:
        if self.v.autopilot == "ardupilot":
            for name, num in COPTER_MODES.items():
                if num == custom_main:
                    return name
            return None
        mains = {v: k for k, v in PX4_MAIN_MODES.items()}
        main = mains.get(custom_main)
        if main is None:
            return None
        if main == "AUTO":
            subs = {v: k for k, v in PX4_AUTO_SUB_MODES.items()}
            sub = subs.get(custom_sub)
            return None if sub is None or sub == "READY" else f"AUTO.{sub}"
        return main

    def _set_mode(self, mode: str | None) -> int:
        if mode is None:                      # a mode number this autopilot does not have
            return M.MAV_RESULT_FAILED if self.v.autopilot == "ardupilot" else \
                M.MAV_RESULT_UNSUPPORTED
        ok, reason = self.v.flight.set_mode(mode)
        if not ok:
            self.v.statustext(M.MAV_SEVERITY_WARNING, reason)
            return self._result_failed()
        return M.MAV_RESULT_ACCEPTED

    def on_set_mode(self, msg, src) -> None:
        """SET_MODE (ArduPilot acks with the message id, PX4 with DO_SET_MODE)."""
        custom = int(msg.custom_mode)
        if self.v.autopilot == "ardupilot":
            result = self._set_mode(self._mode_from_numbers(custom, 0)) \
                if int(msg.base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED \
                else M.MAV_RESULT_UNSUPPORTED
            self._ack(M.MAVLINK_MSG_ID_SET_MODE, result, src)   # ArduPilot acks with msg id 11
        else:
            result = self._set_mode(self._mode_from_numbers((custom >> 16) & 0xFF,
                                                            (custom >> 24) & 0xFF))
            self._ack(M.MAV_CMD_DO_SET_MODE, result, src)

    def on_command(self, msg, src) -> None:
        """COMMAND_LONG / COMMAND_INT: act, ack, and send what was asked for."""
        v = self.v
        cmd = int(msg.command)
        fm = v.flight
        ap = v.autopilot == "ardupilot"
        p1, p2, p3, p4 = (float(msg.param1), float(msg.param2), float(msg.param3),
                          float(msg.param4))
        is_int = msg.get_type() == "COMMAND_INT"
        if is_int:
            frame = int(msg.frame)
            lat = msg.x * 1e-7 if msg.x or msg.y else None
            lon = msg.y * 1e-7 if msg.x or msg.y else None
            z = float(msg.z)
            rel_alt = z if frame in RELATIVE_ALT_FRAMES else z - v.home_alt_m
        else:
            frame = None
            p5, p6, p7 = float(msg.param5), float(msg.param6), float(msg.param7)
            ok_ll = math.isfinite(p5) and math.isfinite(p6) and (p5 != 0 or p6 != 0)
            lat, lon = (p5, p6) if ok_ll else (None, None)
            z = p7
            rel_alt = p7 - v.home_alt_m if math.isfinite(p7) else None
        fail = self._result_failed()
        result = M.MAV_RESULT_UNSUPPORTED
        extra: str | None = None
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p1 >= 0.5 and ap and v.booting:
                ok, reason = False, "Arm: System not initialised"
            elif p1 >= 0.5:
                ok, reason = fm.arm(refuse=v.refuse_arm)
            else:
                ok, reason = fm.disarm(force=int(round(p2)) == FORCE_DISARM_MAGIC)
            result = M.MAV_RESULT_ACCEPTED if ok else fail
            if not ok:
                for line in reason.splitlines():      # one STATUSTEXT per failing check
                    v.statustext(M.MAV_SEVERITY_CRITICAL, line)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            # ArduCopter: param7 is metres above home; PX4: param7 is AMSL (NaN: default)
            if ap:
                alt = rel_alt if is_int else z
            else:
                alt = rel_alt + v.home_alt_m if is_int else z
            ok, reason = fm.takeoff(alt if alt is not None and math.isfinite(alt) else None)
            result = M.MAV_RESULT_ACCEPTED if ok else fail
            if not ok:
                v.statustext(M.MAV_SEVERITY_WARNING, reason)
        elif cmd == M.MAV_CMD_MISSION_START and not ap:
            # PX4: AUTO.MISSION and arm, through the arming checks (see FlightModel)
            first = int(p1) if math.isfinite(p1) and p1 > 0 else None
            outcome, texts = fm.px4_mission_start(first)
            result = {"accepted": M.MAV_RESULT_ACCEPTED, "denied": M.MAV_RESULT_DENIED,
                      "rejected": M.MAV_RESULT_TEMPORARILY_REJECTED}[outcome]
            for line in texts:
                v.statustext(M.MAV_SEVERITY_CRITICAL, line)
        elif cmd == M.MAV_CMD_MISSION_START:
            first = int(p1) if math.isfinite(p1) and p1 > 0 else None
            ok, reason = fm.mission_start(first)
            result = M.MAV_RESULT_ACCEPTED if ok else (fail if ap else M.MAV_RESULT_DENIED)
            if not ok:
                v.statustext(M.MAV_SEVERITY_WARNING, reason)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if ap and not int(p1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = M.MAV_RESULT_UNSUPPORTED
            else:
                result = self._set_mode(self._mode_from_numbers(int(p2), int(p3)))
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = self._set_mode("RTL" if ap else "AUTO.RTL")
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = self._set_mode("LAND" if ap else "AUTO.LAND")
        elif cmd == M.MAV_CMD_DO_REPOSITION:
            if (ap and not is_int) or lat is None:
                result = M.MAV_RESULT_UNSUPPORTED if ap and not is_int else M.MAV_RESULT_DENIED
            else:
                alt = rel_alt if rel_alt is not None and math.isfinite(rel_alt) else None
                ok, reason = fm.goto(lat, lon, alt)
                result = M.MAV_RESULT_ACCEPTED if ok else fail
        elif cmd == M.MAV_CMD_CONDITION_YAW:
            if ap:
                ok, reason = fm.set_yaw(p1, p2, p3, bool(p4))
                result = M.MAV_RESULT_ACCEPTED if ok else fail
        elif cmd == M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            # PX4's gimbal manager takes it only from the one in primary control
            result = M.MAV_RESULT_ACCEPTED if fm.set_gimbal(p1, p2, src) else M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE and fm.gimbal_manager is not None:
            fm.gimbal_manager.configure(p1, p2, src)
            result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_DO_MOUNT_CONTROL:
            fm.set_gimbal(p1, p3)
            result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if p2 > 0:
                fm.speed_mps = p2
            result = M.MAV_RESULT_ACCEPTED
        elif cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = int(p1) if math.isfinite(p1) else -1
            if 0 <= seq < self.server.count:
                self.server.current_seq = seq
                fm.set_current(seq)
                result = M.MAV_RESULT_ACCEPTED
                extra = "MISSION_CURRENT"
            else:
                result = fail if ap else M.MAV_RESULT_DENIED
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            name = _msg_name(int(p1)) if math.isfinite(p1) else None
            if name in _REQUESTABLE or self.streams.has_stream(name):
                result, extra = M.MAV_RESULT_ACCEPTED, name
            else:
                result = M.MAV_RESULT_UNSUPPORTED
        elif cmd == M.MAV_CMD_RUN_PREARM_CHECKS and not ap:
            # PX4 v1.16 SIH (measured): ACCEPTED, armed or not, and the legacy "Preflight: ..."
            # text of each failing check
            result = M.MAV_RESULT_ACCEPTED
            for line in fm.readiness.px4_preflight_texts():
                v.statustext(M.MAV_SEVERITY_CRITICAL, line)
        elif cmd == M.MAV_CMD_RUN_PREARM_CHECKS:
            # ArduCopter runs its pre-arm checks and reports each failing one as PreArm: text
            # (armed: refused); the checks are those of the current mode
            if fm.armed:
                result = M.MAV_RESULT_TEMPORARILY_REJECTED
            else:
                result = M.MAV_RESULT_ACCEPTED
                for reason in fm.arm_reasons():
                    v.statustext(M.MAV_SEVERITY_CRITICAL,
                                 "PreArm: " + reason.split(": ", 1)[1] if reason.startswith("Arm: ")
                                 else reason)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, extra = M.MAV_RESULT_ACCEPTED, "AUTOPILOT_VERSION"
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            result, extra = M.MAV_RESULT_ACCEPTED, "HOME_POSITION"
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = _msg_name(int(p1)) if math.isfinite(p1) else None
            if name == "HEARTBEAT" or (name is not None and self.streams.set_interval(name, p2)):
                result = M.MAV_RESULT_ACCEPTED
            else:
                result = M.MAV_RESULT_UNSUPPORTED
        self._ack(cmd, result, src)
        if extra is not None:
            self.streams.send_named(extra)
