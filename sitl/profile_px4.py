"""PX4's mission rules: which items it accepts (parse_mavlink_mission_item), what a download
returns (format_mavlink_mission_item), and its mission server (MavlinkMissionManager). See
``sitl.mission_server`` for the profile table. Also who may point PX4's gimbal
(:class:`PX4GimbalManager`)."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as M

from missionplan.types import MissionItem

from .cnum import f32, make_item, u16
from .mission_server import MissionServer, Stored, item_from_msg

_PX4_GLOBAL_CMDS = frozenset({
    M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME,
    M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LOITER_TO_ALT, M.MAV_CMD_NAV_ROI,
    M.MAV_CMD_DO_SET_ROI, M.MAV_CMD_DO_SET_ROI_LOCATION, M.MAV_CMD_NAV_VTOL_TAKEOFF,
    M.MAV_CMD_NAV_VTOL_LAND, M.MAV_CMD_CONDITION_GATE, M.MAV_CMD_NAV_FENCE_RETURN_POINT,
    M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    M.MAV_CMD_NAV_RALLY_POINT, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_AUTOTUNE_ENABLE,
})
_PX4_MISSION_FRAME_CMDS = frozenset({
    M.MAV_CMD_DO_JUMP, M.MAV_CMD_NAV_ROI, M.MAV_CMD_DO_SET_ROI, M.MAV_CMD_DO_WINCH,
    M.MAV_CMD_DO_GRIPPER, M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_DO_SET_HOME,
    M.MAV_CMD_DO_LAND_START, M.MAV_CMD_DO_TRIGGER_CONTROL, M.MAV_CMD_DO_DIGICAM_CONTROL,
    M.MAV_CMD_DO_MOUNT_CONFIGURE, M.MAV_CMD_DO_MOUNT_CONTROL,
    M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, M.MAV_CMD_SET_CAMERA_FOCUS,
    M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, M.MAV_CMD_IMAGE_START_CAPTURE,
    M.MAV_CMD_IMAGE_STOP_CAPTURE, M.MAV_CMD_VIDEO_START_CAPTURE, M.MAV_CMD_VIDEO_STOP_CAPTURE,
    M.MAV_CMD_DO_CONTROL_VIDEO, M.MAV_CMD_DO_SET_CAM_TRIGG_DIST, M.MAV_CMD_OBLIQUE_SURVEY,
    M.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL, M.MAV_CMD_SET_CAMERA_MODE,
    M.MAV_CMD_SET_CAMERA_SOURCE, M.MAV_CMD_DO_VTOL_TRANSITION, M.MAV_CMD_NAV_DELAY,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET,
    M.MAV_CMD_DO_SET_ROI_NONE, M.MAV_CMD_CONDITION_DELAY, M.MAV_CMD_CONDITION_DISTANCE,
    M.MAV_CMD_DO_SET_ACTUATOR, M.MAV_CMD_DO_AUTOTUNE_ENABLE, M.MAV_CMD_COMPONENT_ARM_DISARM,
})
_PX4_FENCE_RALLY_CMDS = frozenset({
    M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    M.MAV_CMD_NAV_RALLY_POINT,
})
_PX4_YAW_CMDS = frozenset({
    M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TIME,
    M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_VTOL_TAKEOFF,
    M.MAV_CMD_NAV_VTOL_LAND,
})


def px4_wrap_yaw_deg(param4: float) -> float:
    """What PX4 gives back for a yaw it stored: wrap_2pi(radians(p4)) in degrees (float32)."""
    rad = f32(f32(param4) * f32(math.pi / 180.0))
    two_pi = f32(2.0 * math.pi)
    if not math.isnan(rad) and not (0.0 <= rad < two_pi):
        rad = f32(rad - two_pi * math.floor(rad / two_pi))
    return f32(rad * f32(180.0 / math.pi))


def px4_accept(it: MissionItem, int_mode: bool) -> int:
    """Validate an uploaded item as PX4's parse_mavlink_mission_item does."""
    c = it.command
    if it.frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT) or (
            int_mode and it.frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)):
        if c not in _PX4_GLOBAL_CMDS:
            return M.MAV_MISSION_UNSUPPORTED
        if c in (M.MAV_CMD_NAV_ROI, M.MAV_CMD_DO_SET_ROI) and \
                int(it.param1) not in (M.MAV_ROI_LOCATION, M.MAV_ROI_NONE):
            return M.MAV_MISSION_INVALID_PARAM1
    elif it.frame == M.MAV_FRAME_MISSION:
        if c not in _PX4_MISSION_FRAME_CMDS:
            return M.MAV_MISSION_UNSUPPORTED
        if c in (M.MAV_CMD_NAV_ROI, M.MAV_CMD_DO_SET_ROI) and \
                int(it.param1) not in (M.MAV_ROI_NONE, M.MAV_ROI_WPNEXT, M.MAV_ROI_WPINDEX):
            return M.MAV_MISSION_INVALID_PARAM1
    else:
        return M.MAV_MISSION_UNSUPPORTED_FRAME
    if c in _PX4_FENCE_RALLY_CMDS and it.mission_type == M.MAV_MISSION_TYPE_MISSION:
        return M.MAV_MISSION_ERROR
    return M.MAV_MISSION_ACCEPTED


def px4_download_view(raw: MissionItem, int_mode: bool) -> MissionItem:
    """The item PX4 sends back for a stored item (format_mavlink_mission_item)."""
    c = raw.command
    if raw.frame == M.MAV_FRAME_MISSION:
        params = {"param1": f32(raw.param1), "param2": f32(raw.param2),
                  "param3": f32(raw.param3), "param4": f32(raw.param4)}
        if c == M.MAV_CMD_DO_JUMP:
            params["param1"], params["param2"] = u16(raw.param1), u16(raw.param2)
        return make_item(raw.seq, M.MAV_FRAME_MISSION, c, params, x=raw.x, y=raw.y,
                     z=f32(raw.z), autocontinue=raw.autocontinue)
    relative = raw.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    if int_mode:
        frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if relative else M.MAV_FRAME_GLOBAL_INT
    else:
        frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT if relative else M.MAV_FRAME_GLOBAL
    p: dict[str, float] = {}
    flag = (lambda v: 1.0 if v > 0 else 0.0)
    if c == M.MAV_CMD_NAV_WAYPOINT:
        p = {"param1": f32(raw.param1), "param2": f32(raw.param2),
             "param4": px4_wrap_yaw_deg(raw.param4)}
    elif c == M.MAV_CMD_NAV_LOITER_UNLIM:
        p = {"param3": f32(raw.param3), "param4": px4_wrap_yaw_deg(raw.param4)}
    elif c == M.MAV_CMD_NAV_LOITER_TIME:
        p = {"param1": f32(raw.param1), "param2": flag(raw.param2), "param3": f32(raw.param3),
             "param4": flag(raw.param4)}
    elif c == M.MAV_CMD_NAV_LAND:
        p = {"param2": f32(raw.param2), "param4": px4_wrap_yaw_deg(raw.param4)}
    elif c in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_VTOL_TAKEOFF, M.MAV_CMD_NAV_VTOL_LAND):
        p = {"param4": px4_wrap_yaw_deg(raw.param4)}
    elif c == M.MAV_CMD_NAV_LOITER_TO_ALT:
        p = {"param1": flag(raw.param1), "param2": f32(raw.param2), "param4": flag(raw.param4)}
    elif c in (M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
               M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
        p = {"param1": float(u16(raw.param1 + 0.5))}
    elif c in (M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION):
        p = {"param1": f32(raw.param1)}
    return make_item(raw.seq, frame, c, p, x=raw.x, y=raw.y, z=f32(raw.z),
                 autocontinue=raw.autocontinue)



class PX4MissionServer(MissionServer):
    """MavlinkMissionManager (mavlink_mission.cpp), as PX4 behaves."""

    request_retry_s = 0.25        # MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT (vehicle seconds)
    give_up_s = 5.0               # MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT (vehicle seconds)

    def __init__(self, vehicle):
        super().__init__(vehicle)
        self.state = "idle"       # idle | getlist | sendlist
        self.transfer_seq = 0
        self.transfer_count = 0
        self.mission_type = 0
        self.last_sent_s = 0.0
        self.transfer_current = -1
        # _int_mode{false}: a first upload's item 0 is asked for with MISSION_REQUEST; the mode
        # then follows what the ground station last sent (ITEM_INT / REQUEST_INT: int mode)
        self.int_mode = False

    def download_item(self, seq: int, int_mode: bool) -> MissionItem:
        return px4_download_view(self.committed[seq].raw, int_mode)

    def legacy_xy(self, it: MissionItem) -> tuple[float, float]:
        if it.frame == M.MAV_FRAME_MISSION:
            return float(it.x), float(it.y)
        return float(it.x) * 1e-7, float(it.y) * 1e-7

    def send_request(self) -> None:
        to, mav = self.partner, self.v.mav
        self.last_sent_s = self.v.now_s()
        self.v.tally("requests_sent")
        if self.int_mode:
            msg = mav.mission_request_int_encode(to[0], to[1], self.transfer_seq,
                                                 self.mission_type)
        else:
            msg = mav.mission_request_encode(to[0], to[1], self.transfer_seq, self.mission_type)
        self.v.send(msg)

    def idle(self) -> None:
        self.state = "idle"

    def on_count(self, msg, src, now_s):
        count, mt = int(msg.count), int(msg.mission_type)
        if self.state == "idle":
            if self.v.in_boot_no_space(now_s):
                self.send_ack(src, M.MAV_MISSION_NO_SPACE, mt)
                return
            self.last_recv_s = now_s
            self.partner, self.mission_type = src, mt
            self.final_ack_dropped = False
            if count > self.v.max_items:
                self.send_ack(src, M.MAV_MISSION_NO_SPACE, mt)
                return
            if count == 0:
                if mt in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
                    self.commit([])
                self.send_ack(src, M.MAV_MISSION_ACCEPTED, mt)
                return
            if mt != M.MAV_MISSION_TYPE_MISSION:
                self.send_ack(src, M.MAV_MISSION_UNSUPPORTED, mt)
                return
            if self.truncate_on_count:
                del self.committed[count:]
                self.mission_changed()
            self.state = "getlist"
            self.transfer_seq, self.transfer_count = 0, count
            self.transfer_current = -1
            self.staging = None if self.truncate_on_count else []
        elif self.state == "getlist":
            self.last_recv_s = now_s
            if src != self.partner:
                self.send_ack(src, M.MAV_MISSION_ERROR, mt)
                return
            if self.transfer_seq != 0:
                self.v.statustext(M.MAV_SEVERITY_CRITICAL, "WPM: REJ. CMD: Busy")
                self.send_ack(src, M.MAV_MISSION_ERROR, mt)
                return
        else:
            self.v.statustext(M.MAV_SEVERITY_CRITICAL, "WPM: IGN MISSION_COUNT: Busy")
            self.send_ack(src, M.MAV_MISSION_ERROR, mt)
            return
        self.send_request()

    def on_item(self, msg, src, is_int, now_s):
        self.int_mode = bool(is_int)
        if src != self.partner:
            self.v.statustext(M.MAV_SEVERITY_CRITICAL, "REJ. MIS ITEM: partner id mismatch")
            return
        if int(msg.mission_type) != self.mission_type:
            self.send_ack(src, M.MAV_MISSION_ERROR, self.mission_type)
            return
        seq = int(msg.seq)
        if self.state == "getlist":
            self.last_recv_s = now_s
            if seq != self.transfer_seq:
                self.v.tally("items_ignored")
                return
        elif self.state == "idle":
            if self.transfer_seq == seq + 1:
                # a duplicate of the last item: the GCS did not get our final ACK
                self.send_ack(src, M.MAV_MISSION_ACCEPTED, self.mission_type)
            else:
                self.v.statustext(M.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: No transfer")
                self.send_ack(src, M.MAV_MISSION_ERROR, self.mission_type)
            return
        else:
            self.send_ack(src, M.MAV_MISSION_ERROR, self.mission_type)
            return
        result, raw = item_from_msg(msg, is_int, "px4")
        if raw is not None:
            result = px4_accept(raw, self.int_mode)
        if result == M.MAV_MISSION_ACCEPTED and self.v.faults.nack_item(seq):
            result = M.MAV_MISSION_ERROR
        if result == M.MAV_MISSION_ACCEPTED:
            target_list = self.staging if self.staging is not None else self.committed
            if not self.store(target_list, Stored(raw, self.int_mode)):
                result = M.MAV_MISSION_ERROR
        if result != M.MAV_MISSION_ACCEPTED:
            self.v.statustext(M.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: Invalid item")
            self.send_ack(src, result, self.mission_type)
            self.idle()
            self.upload_failed()
            return
        if raw.current:
            self.transfer_current = seq
        self.v.tally("items_received")
        self.transfer_seq = seq + 1
        if self.transfer_seq == self.transfer_count:
            self.idle()
            self.commit(self.staging)
            self.staging = None
            self.current_seq = max(self.transfer_current, 0)
            self.send_ack(src, M.MAV_MISSION_ACCEPTED, self.mission_type, final=True)
            self.v.tally("uploads_completed")
            return
        self.send_request()

    def on_request_list(self, msg, src, now_s):
        mt = int(msg.mission_type)
        if self.state == "sendlist" and self.transfer_seq == self.transfer_count:
            self.idle()
        if self.state == "idle" or (self.state == "sendlist" and mt == self.mission_type
                                    and src == self.partner):
            self.last_recv_s = now_s
            self.state = "sendlist"
            self.mission_type = mt
            self.transfer_seq = 0
            self.transfer_count = self.count if mt == M.MAV_MISSION_TYPE_MISSION else 0
            self.partner = src
            self.last_sent_s = now_s
            self.v.send(self.v.mav.mission_count_encode(src[0], src[1], self.transfer_count,
                                                          mt))
        else:
            self.v.statustext(M.MAV_SEVERITY_INFO,
                               "Mission download request ignored, already active")

    def on_request(self, msg, src, is_int, now_s):
        self.int_mode = bool(is_int)
        if src != self.partner:
            self.v.statustext(M.MAV_SEVERITY_CRITICAL, "WPM: REJ. CMD: partner id mismatch")
            return
        if self.state == "sendlist":
            if int(msg.mission_type) != self.mission_type:
                return
            self.last_recv_s = now_s
            seq = int(msg.seq)
            if seq == self.transfer_seq and self.transfer_seq < self.transfer_count:
                self.transfer_seq += 1
            elif seq == self.transfer_seq - 1:
                pass                         # asked again
            else:
                self.idle()
                self.send_ack(src, M.MAV_MISSION_ERROR, self.mission_type)
                return
            if seq < self.count:
                self.last_sent_s = now_s
                self.send_item(src, seq, self.int_mode)
            else:
                self.idle()
                self.send_ack(src, M.MAV_MISSION_ERROR, self.mission_type)
        elif self.state == "getlist":
            self.v.statustext(M.MAV_SEVERITY_CRITICAL, "WPM: REJ. CMD: Busy")
        # idle: silently ignored, as PX4 does

    def on_ack(self, msg, src, now_s):
        if src != self.partner:
            return
        if self.state == "sendlist" and int(msg.mission_type) == self.mission_type:
            if int(msg.type) == M.MAV_MISSION_ACCEPTED and self.transfer_seq == self.transfer_count:
                self.v.tally("download_acks")
            self.idle()
        elif self.state == "getlist":
            if int(msg.type) == M.MAV_MISSION_UNSUPPORTED:
                # the ground station wants the other request: int <-> float, ask again (MAVSDK
                # answers PX4's first MISSION_REQUEST so)
                self.int_mode = not self.int_mode
                self.send_request()
            elif int(msg.type) == M.MAV_MISSION_OPERATION_CANCELLED:
                self.idle()

    def on_clear_all(self, msg, src, now_s):
        mt = int(msg.mission_type)
        if self.state != "idle":
            self.v.statustext(M.MAV_SEVERITY_CRITICAL, "WPM: IGN CLEAR CMD: Busy")
            return
        self.last_recv_s = now_s
        if mt in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
            self.commit([])
        self.send_ack(src, M.MAV_MISSION_ACCEPTED, mt)

    def on_set_current(self, msg, src, now_s):
        seq = int(msg.seq)
        if self.state == "idle" and 0 <= seq < self.count:
            self.current_seq = seq
            self.v.flight.set_current(seq)
            self.send_current()
        else:
            self.v.statustext(M.MAV_SEVERITY_CRITICAL, "WPM: WP CURR CMD: Not in list")

    def on_write_partial(self, msg, src, now_s):
        self.v.tally("ignored_messages")    # PX4 does not implement partial writes

    def tick(self, now_s):
        # PX4's timers run on its own clock (hrt, the simulation's time in SITL): at speed-up 20
        # its 5 s are 0.25 s of wall time
        retry_s, give_up_s = self.request_retry_s / self.v.speedup, self.give_up_s / self.v.speedup
        if self.state == "getlist" and now_s - self.last_sent_s > retry_s:
            if now_s - self.last_recv_s > give_up_s:
                self.v.statustext(M.MAV_SEVERITY_CRITICAL, "Operation timeout")
                self.idle()
                self.upload_failed()
                return
            self.v.tally("rerequests")
            self.send_request()
        elif self.state != "idle" and now_s - self.last_recv_s > give_up_s:
            self.v.statustext(M.MAV_SEVERITY_CRITICAL, "Operation timeout")
            self.idle()
