"""ArduCopter's mission rules: which items it accepts, what a download returns (AP_Mission
storage), and its mission server (GCS_MAVLink MissionItemProtocol). See
``sitl.mission_server`` for the profile table."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as M

from missionplan.types import MissionItem

from .cnum import c_int, f32, i8, i16, make_item, u8, u16
from .commands import RELATIVE_ALT_FRAMES
from .mission_server import AP_RAW_XY_CMDS, MissionServer, Stored, item_from_msg

# Commands whose x/y/z ArduPilot keeps as a location (AP_Mission::stored_in_location).
_AP_LOCATION_CMDS = frozenset({
    M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LOITER_TURNS,
    M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_CONTINUE_AND_CHANGE_ALT, M.MAV_CMD_NAV_LOITER_TO_ALT,
    M.MAV_CMD_NAV_SPLINE_WAYPOINT, M.MAV_CMD_NAV_GUIDED_ENABLE, M.MAV_CMD_DO_SET_HOME,
    M.MAV_CMD_DO_LAND_START, M.MAV_CMD_DO_GO_AROUND, M.MAV_CMD_DO_SET_ROI,
    M.MAV_CMD_NAV_VTOL_TAKEOFF, M.MAV_CMD_NAV_VTOL_LAND, M.MAV_CMD_NAV_PAYLOAD_PLACE,
})
_AP_NAN_PARAM4_OK = frozenset({
    M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_VTOL_TAKEOFF, M.MAV_CMD_NAV_VTOL_LAND,
})
LOCATION_ALT_MAX_M = 83000.0


def _ap_stored_params(it: MissionItem) -> dict[str, float] | None:
    """The params an ArduCopter download returns for an item, or None if unsupported.

    Mirrors AP_Mission::mavlink_int_to_mission_cmd followed by mission_cmd_to_mavlink_int:
    only what the compact storage keeps survives, in its integer types.
    """
    c, p1, p2, p3, p4 = it.command, it.param1, it.param2, it.param3, it.param4
    if c in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_SPLINE_WAYPOINT,
             M.MAV_CMD_NAV_CONTINUE_AND_CHANGE_ALT, M.MAV_CMD_NAV_GUIDED_ENABLE,
             M.MAV_CMD_DO_SET_HOME, M.MAV_CMD_DO_SET_ROI, M.MAV_CMD_NAV_VTOL_LAND,
             M.MAV_CMD_DO_FENCE_ENABLE, M.MAV_CMD_DO_PARACHUTE, M.MAV_CMD_DO_AUTOTUNE_ENABLE):
        return {"param1": u16(p1)}
    if c == M.MAV_CMD_NAV_LOITER_UNLIM:
        r = u16(abs(p3))
        return {"param3": -float(r) if p3 < 0 else float(r)}
    if c == M.MAV_CMD_NAV_LOITER_TURNS:
        turns = u16(min(255.0, p1)) & 0xFF
        radius = abs(p3)
        scaled = radius > 255
        radius_m = u8(min(255.0, radius * 0.1)) if scaled else u8(radius)
        out3 = float(radius_m) * (10.0 if scaled else 1.0)
        return {"param1": float(turns), "param3": -out3 if p3 < 0 else out3,
                "param4": 1.0 if p4 > 0 else 0.0}
    if c == M.MAV_CMD_NAV_LOITER_TIME:
        return {"param1": u16(p1), "param3": -1.0 if p3 < 0 else 1.0,
                "param4": 1.0 if p4 > 0 else 0.0}
    if c == M.MAV_CMD_NAV_RETURN_TO_LAUNCH or c in (M.MAV_CMD_DO_LAND_START,
                                                     M.MAV_CMD_DO_GO_AROUND,
                                                     M.MAV_CMD_NAV_VTOL_TAKEOFF):
        return {}
    if c == M.MAV_CMD_NAV_LAND:
        ccw = (not math.isnan(p4)) and p4 < 0
        return {"param1": u16(p1), "param4": -1.0 if ccw else 1.0}
    if c == M.MAV_CMD_NAV_LOITER_TO_ALT:
        r = u16(abs(p2))
        return {"param2": -float(r) if p2 < 0 else float(r), "param4": 1.0 if p4 > 0 else 0.0}
    if c == M.MAV_CMD_NAV_DELAY:
        return {"param1": f32(p1), "param2": u8(p2), "param3": u8(p3), "param4": u8(p4)}
    if c in (M.MAV_CMD_CONDITION_DELAY, M.MAV_CMD_CONDITION_DISTANCE):
        return {"param1": f32(p1)}
    if c == M.MAV_CMD_CONDITION_YAW:
        return {"param1": f32(p1), "param2": f32(p2), "param3": i8(p3), "param4": u8(p4)}
    if c == M.MAV_CMD_DO_JUMP:
        return {"param1": u16(p1), "param2": i16(p2)}
    if c == M.MAV_CMD_DO_CHANGE_SPEED:
        return {"param1": u8(p1), "param2": f32(p2), "param3": f32(p3)}
    if c == M.MAV_CMD_DO_SET_RELAY:
        return {"param1": u8(p1), "param2": u8(p2)}
    if c == M.MAV_CMD_DO_SET_SERVO:
        return {"param1": u16(p1), "param2": u16(p2)}
    if c == M.MAV_CMD_DO_MOUNT_CONTROL:
        return {"param1": f32(p1), "param2": f32(p2), "param3": f32(p3)}
    if c == M.MAV_CMD_DO_SET_CAM_TRIGG_DIST:
        return {"param1": f32(p1), "param3": u8(p3)}
    if c == M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
        return {"param1": i8(p1), "param2": i16(p2), "param3": i8(p3), "param4": i8(p4)}
    return None


def ardupilot_accept(it: MissionItem) -> tuple[int, MissionItem | None]:
    """Validate an uploaded item as ArduCopter does; return (result, item as downloaded)."""
    for i, p in enumerate((it.param1, it.param2, it.param3, it.param4), start=1):
        nan_ok = i == 4 and it.command in _AP_NAN_PARAM4_OK
        if math.isinf(p) or (math.isnan(p) and not nan_ok):
            return getattr(M, f"MAV_MISSION_INVALID_PARAM{i}"), None
    if it.command == 0:
        return M.MAV_MISSION_INVALID, None
    params = _ap_stored_params(it)
    if params is None:
        return M.MAV_MISSION_UNSUPPORTED, None
    frame, x, y, z = 0, 0, 0, 0.0
    if it.command in _AP_LOCATION_CMDS:
        if abs(it.x) > 900_000_000:
            return M.MAV_MISSION_INVALID_PARAM5_X, None
        if abs(it.y) > 1_800_000_000:
            return M.MAV_MISSION_INVALID_PARAM6_Y, None
        if math.isnan(it.z) or abs(it.z) >= LOCATION_ALT_MAX_M:
            return M.MAV_MISSION_INVALID_PARAM7, None
        if it.frame in (M.MAV_FRAME_MISSION, M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            frame = M.MAV_FRAME_GLOBAL
        elif it.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
        elif it.frame in (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            frame = M.MAV_FRAME_GLOBAL_TERRAIN_ALT
        else:
            return M.MAV_MISSION_UNSUPPORTED_FRAME, None
        alt_cm = c_int(f32(f32(it.z) * 100.0), -(2 ** 31), 2 ** 31 - 1)
        x, y, z = it.x, it.y, f32(alt_cm * f32(0.01))
    elif it.command == M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
        x, z = it.x & 0xFF, float(u8(it.z))          # flags, gimbal id
    return M.MAV_MISSION_ACCEPTED, make_item(it.seq, frame, it.command, params, x=x, y=y, z=z,
                                         autocontinue=1)



class ArduPilotMissionServer(MissionServer):
    """MissionItemProtocol (GCS_MAVLink) + AP_Mission storage, as ArduCopter behaves."""

    request_retry_s = 1.0
    give_up_s = 8.0

    def home_item(self) -> MissionItem:
        v = self.v
        fm = v.flight
        if not fm.readiness.home_set(fm.time_s):
            # before home is set, ArduCopter's seq 0 is all zeros (measured on SITL)
            return make_item(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT)
        return make_item(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT,
                     x=round(v.home_lat_deg * 1e7), y=round(v.home_lon_deg * 1e7),
                     z=f32(c_int(f32(v.home_alt_m * 100.0), -(2 ** 31), 2 ** 31 - 1) * f32(0.01)))

    def download_item(self, seq: int, int_mode: bool) -> MissionItem:
        if seq == 0:
            return self.home_item()
        _, view = ardupilot_accept(self.committed[seq].raw)
        assert view is not None  # stored items were accepted
        return view

    def flight_items(self) -> list[MissionItem]:
        """The items as ArduPilot stores them (seq 0 as uploaded), for the flight model."""
        out = []
        for s in self.committed:
            _, view = ardupilot_accept(s.raw)
            out.append(view if view is not None else s.raw)
        return out

    def guided_item(self, msg, is_int: bool, src) -> None:
        """A MISSION_ITEM with current=2 is a guided go-to, with current=3 an altitude change."""
        fm = self.v.flight
        if is_int:
            lat, lon = msg.x * 1e-7, msg.y * 1e-7
        else:
            lat, lon = float(msg.x), float(msg.y)
        z = float(msg.z)
        rel = z if int(msg.frame) in RELATIVE_ALT_FRAMES else z - self.v.home_alt_m
        if int(msg.current) == 2:
            ok, _ = fm.goto(lat, lon, rel)
        else:
            ok = fm.armed and not fm.state.landed
            if ok:
                fm.change_alt(rel)
        self.send_ack(src, M.MAV_MISSION_ACCEPTED if ok else M.MAV_MISSION_ERROR)

    def legacy_xy(self, it: MissionItem) -> tuple[float, float]:
        if it.command in AP_RAW_XY_CMDS:
            return float(it.x), float(it.y)
        return f32(it.x * f32(1.0e-7)), f32(it.y * f32(1.0e-7))

    def send_request(self) -> None:
        to = self.partner
        self.last_request_s = self.v.now_s()
        self.v.tally("requests_sent")
        self.v.send(self.v.mav.mission_request_encode(to[0], to[1], self.next_seq, 0))

    def on_count(self, msg, src, now_s):
        mt = int(msg.mission_type)
        if mt != M.MAV_MISSION_TYPE_MISSION:
            self.send_ack(src, M.MAV_MISSION_ACCEPTED if msg.count == 0 else
                          M.MAV_MISSION_UNSUPPORTED, mt)
            return
        if self.v.in_boot_no_space(now_s):
            self.v.statustext(M.MAV_SEVERITY_WARNING, "Only 0 items are supported")
            self.send_ack(src, M.MAV_MISSION_NO_SPACE)
            return
        if self.receiving:
            if src != self.partner:
                self.send_ack(src, M.MAV_MISSION_DENIED)
                return
            self.receiving = False          # same GCS restarts its upload
            self.staging = None
        count = int(msg.count)
        if count > self.v.max_items:
            self.v.statustext(M.MAV_SEVERITY_WARNING,
                               f"Only {self.v.max_items} items are supported")
            self.send_ack(src, M.MAV_MISSION_NO_SPACE)
            return
        if self.truncate_on_count:
            del self.committed[count:]
            self.mission_changed()
        self.final_ack_dropped = False
        self.partner = src
        if count == 0:
            self.commit([] if not self.truncate_on_count else None)
            self.send_ack(src, M.MAV_MISSION_ACCEPTED, final=True)
            self.v.tally("uploads_completed")
            return
        self.receiving = True
        self.staging = None if self.truncate_on_count else []
        self.next_seq, self.last_seq = 0, count - 1
        self.last_recv_s = now_s
        self.send_request()

    def on_write_partial(self, msg, src, now_s):
        start, end = int(msg.start_index), int(msg.end_index)
        if int(msg.mission_type) != M.MAV_MISSION_TYPE_MISSION:
            self.send_ack(src, M.MAV_MISSION_UNSUPPORTED, int(msg.mission_type))
            return
        if start > self.count or end > self.count or end < start or start < 0:
            self.send_ack(src, M.MAV_MISSION_ERROR)
            return
        self.receiving = True
        self.partner = src
        self.staging = None                 # partial writes always go straight to storage
        self.next_seq, self.last_seq = start, end
        self.final_ack_dropped = False
        self.last_recv_s = now_s
        self.send_request()

    def on_item(self, msg, src, is_int, now_s):
        mt = int(msg.mission_type)
        if mt != M.MAV_MISSION_TYPE_MISSION:
            self.send_ack(src, M.MAV_MISSION_UNSUPPORTED, mt)
            return
        if int(msg.current) in (2, 3):
            self.guided_item(msg, is_int, src)
            return
        if not self.receiving:
            self.send_ack(src, M.MAV_MISSION_ERROR)
            return
        if int(msg.seq) != self.next_seq:
            self.send_ack(src, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        if src != self.partner:
            self.send_ack(src, M.MAV_MISSION_DENIED)
            return
        result, raw = item_from_msg(msg, is_int, "ardupilot")
        if raw is not None:
            result, _ = ardupilot_accept(raw)
        if result == M.MAV_MISSION_ACCEPTED and raw.command == M.MAV_CMD_DO_JUMP:
            target = u16(raw.param1)
            if target == 0 or (target >= self.count and target > self.last_seq):
                result = M.MAV_MISSION_ERROR
        if result == M.MAV_MISSION_ACCEPTED and self.v.faults.nack_item(raw.seq):
            result = M.MAV_MISSION_ERROR
        if result == M.MAV_MISSION_ACCEPTED:
            target_list = self.staging if self.staging is not None else self.committed
            if not self.store(target_list, Stored(raw, is_int)):
                result = M.MAV_MISSION_ERROR
        if result != M.MAV_MISSION_ACCEPTED:
            self.send_ack(src, result)
            self.upload_failed()
            return
        self.v.tally("items_received")
        self.last_recv_s = now_s
        self.next_seq += 1
        if self.next_seq > self.last_seq:
            self.receiving = False
            self.commit(self.staging)
            self.staging = None
            self.v.statustext(M.MAV_SEVERITY_INFO, "Flight plan received")
            self.send_ack(src, M.MAV_MISSION_ACCEPTED, final=True)
            self.v.tally("uploads_completed")
            return
        self.send_request()

    def on_request_list(self, msg, src, now_s):
        mt = int(msg.mission_type)
        if self.receiving:
            self.send_ack(src, M.MAV_MISSION_DENIED, mt)
            return
        count = self.count if mt == M.MAV_MISSION_TYPE_MISSION else 0
        self.v.send(self.v.mav.mission_count_encode(src[0], src[1], count, mt))

    def on_request(self, msg, src, is_int, now_s):
        mt = int(msg.mission_type)
        if mt != M.MAV_MISSION_TYPE_MISSION:
            self.send_ack(src, M.MAV_MISSION_UNSUPPORTED, mt)
            return
        if self.receiving:
            self.send_ack(src, M.MAV_MISSION_DENIED)
            return
        seq = int(msg.seq)
        if seq != 0 and seq >= self.count:
            self.v.send(self.v.mav.mission_count_encode(src[0], src[1], self.count, 0))
            self.send_ack(src, M.MAV_MISSION_ERROR)
            return
        self.send_item(src, seq, is_int)

    def on_ack(self, msg, src, now_s):
        if int(msg.type) == M.MAV_MISSION_ACCEPTED and not self.receiving:
            self.v.tally("download_acks")

    def on_clear_all(self, msg, src, now_s):
        mt = int(msg.mission_type)
        if mt not in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
            self.send_ack(src, M.MAV_MISSION_ACCEPTED, mt)
            return
        if self.receiving or self.v.flight.mission_running:
            self.send_ack(src, M.MAV_MISSION_ERROR, mt)
            return
        self.commit([])
        self.send_ack(src, M.MAV_MISSION_ACCEPTED, mt)

    def on_set_current(self, msg, src, now_s):
        seq = int(msg.seq)
        if 0 <= seq < self.count:
            self.current_seq = seq
            self.v.flight.set_current(seq)
            self.send_current()

    def tick(self, now_s):
        if not self.receiving:
            return
        if now_s - self.last_recv_s > self.give_up_s:
            self.v.statustext(M.MAV_SEVERITY_WARNING, "Mission upload timeout")
            self.send_ack(self.partner, M.MAV_MISSION_OPERATION_CANCELLED)
            self.upload_failed()
        elif now_s - self.last_request_s > self.request_retry_s:
            self.v.tally("rerequests")
            self.send_request()

    def mission_total(self) -> int:
        return self.count - 1 if self.count > 1 else 0xFFFF

