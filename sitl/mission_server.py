"""The vehicle side of the MAVLink mission protocol: storage, replies and bookkeeping shared
by the two autopilot profiles (``sitl.profile_ardupilot``, ``sitl.profile_px4``), and the
conversion of received MISSION_ITEM / MISSION_ITEM_INT messages into items.

Profiles — the behaviours below follow the autopilots' own mission code (ArduPilot
``GCS_MAVLink/MissionItemProtocol*.cpp`` and ``AP_Mission.cpp``; PX4
``mavlink/mavlink_mission.cpp``) and the facts measured on ArduCopter SITL in DESIGN.md.

=====================  =====================================  ====================================
behaviour              ArduPilot                              PX4
=====================  =====================================  ====================================
re-request / give up   1.0 s / 8 s without an item ->          0.25 s / 5 s without a message
                       ACK OPERATION_CANCELLED                 (of vehicle time; gives up silently)
out-of-order item      ACK INVALID_SEQUENCE, carries on        ignored silently
item after the upload  ACK ERROR                               ACK ACCEPTED again if it is the
(lost final ACK)                                               last item, else ACK ERROR
storage                truncate on COUNT, items written as     kept until the whole upload is
(``truncate_on_count``) they arrive: a failed upload is not     accepted (staging copy)
                       atomic
seq 0                  home: stored, but a download returns    first real item
                       the current home (frame 0, AMSL)
download rewrites      frames 6->3, 5->0, non-location items   frames 3->6 and 0->5 when answered
                       -> 0; only the fields ArduPilot stores  with MISSION_ITEM_INT; yaw wrapped to
                       survive (WAYPOINT: param1 as whole      [0, 360); only the fields PX4 stores
                       seconds; yaw dropped; LOITER_TIME:      survive (WAYPOINT: 1, 2, 4;
                       param3 -> +-1; altitude to cm)          LOITER_UNLIM: 3, 4; TAKEOFF: 4)
                       autocontinue always 1                   autocontinue as uploaded
validation             NaN/inf params (NaN param4 allowed on   frame 0/3/5/6 for navigation items,
                       WAYPOINT/TAKEOFF/LAND) -> INVALID_      2 (MISSION) for DO/CONDITION
                       PARAMn; bad lat/lon/alt -> INVALID_     items (and RTL); others ->
                       PARAM5_X/6_Y/7; unknown command ->      UNSUPPORTED_FRAME; unknown command
                       UNSUPPORTED; location frame not         (incl. CONDITION_YAW 115) ->
                       0/2/3/5/6/10/11 -> UNSUPPORTED_FRAME    UNSUPPORTED (3); NaN accepted
target_system          0 (broadcast) or its sysid              its sysid only (mission messages)
MISSION_REQUEST        answered any time (seq 0 always)        only inside a download
                                                               (after MISSION_REQUEST_LIST)
partial write          supported                               ignored (not implemented by PX4)
=====================  =====================================  ====================================

What both profiles share (MISSION_REQUEST answered with MISSION_ITEM, NO_SPACE above
``max_items`` and at boot, COUNT 0 as a clear) and the clocks are described in
``sitl.mock_vehicle``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

from missionplan.types import MissionItem

from .cnum import c_int, f32
from .interface import Vehicle

# Commands whose x/y are not lat/lon in ArduPilot (AP_Mission::convert_MISSION_ITEM_*).
AP_RAW_XY_CMDS = frozenset({
    M.MAV_CMD_DO_DIGICAM_CONTROL, M.MAV_CMD_DO_DIGICAM_CONFIGURE, M.MAV_CMD_NAV_ATTITUDE_TIME,
    M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
})


def deg_to_e7(v: float) -> int:
    return c_int(f32(f32(v) * f32(1.0e7)), -(2 ** 31), 2 ** 31 - 1)


def item_from_msg(msg: Any, is_int: bool, autopilot: str) -> tuple[int, MissionItem | None]:
    """A received MISSION_ITEM_INT as it is, or a legacy MISSION_ITEM as the autopilot converts
    it (x/y degrees -> degE7): (MAV_MISSION_RESULT, the item or None when refused)."""
    if is_int:
        x, y = int(msg.x), int(msg.y)
    else:
        x_deg, y_deg = float(msg.x), float(msg.y)
        raw_xy = (autopilot == "ardupilot" and int(msg.command) in AP_RAW_XY_CMDS) or \
                 (autopilot == "px4" and int(msg.frame) == M.MAV_FRAME_MISSION)
        if raw_xy:
            x, y = c_int(x_deg, -(2 ** 31), 2 ** 31 - 1), c_int(y_deg, -(2 ** 31), 2 ** 31 - 1)
        elif autopilot == "ardupilot":
            if not abs(x_deg) <= 90.0:
                return M.MAV_MISSION_INVALID_PARAM5_X, None
            if not abs(y_deg) <= 180.0:
                return M.MAV_MISSION_INVALID_PARAM6_Y, None
            x, y = deg_to_e7(x_deg), deg_to_e7(y_deg)
        else:
            x = c_int(round(x_deg * 1e7), -(2 ** 31), 2 ** 31 - 1) if math.isfinite(x_deg) else 0
            y = c_int(round(y_deg * 1e7), -(2 ** 31), 2 ** 31 - 1) if math.isfinite(y_deg) else 0
    return M.MAV_MISSION_ACCEPTED, MissionItem(
        seq=int(msg.seq), frame=int(msg.frame), command=int(msg.command),
        current=int(msg.current), autocontinue=int(msg.autocontinue), param1=float(msg.param1),
        param2=float(msg.param2), param3=float(msg.param3), param4=float(msg.param4), x=x, y=y,
        z=float(msg.z), mission_type=int(msg.mission_type))


@dataclasses.dataclass
class Stored:
    raw: MissionItem           # as received (degE7)
    int_mode: bool = True      # received as MISSION_ITEM_INT (PX4 keeps lat/lon accordingly)


class MissionServer:
    """Vehicle side of the mission protocol (base: storage, replies, bookkeeping)."""

    request_retry_s = 1.0
    give_up_s = 8.0

    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.committed: list[Stored] = []
        self.current_seq = 0
        self.truncate_on_count = bool(vehicle.truncate_on_count)
        # upload state
        self.receiving = False
        self.partner: tuple[int, int] = (0, 0)
        self.next_seq = 0
        self.last_seq = -1
        self.staging: list[Stored] | None = None
        self.last_request_s = 0.0
        self.last_recv_s = 0.0
        self.final_ack_dropped = False
        self.int_mode = True

    # --- helpers
    @property
    def count(self) -> int:
        return len(self.committed)

    def send_ack(self, to: tuple[int, int], result: int, mission_type: int = 0,
                 *, final: bool = False) -> None:
        v = self.v
        if result != M.MAV_MISSION_ACCEPTED:
            v.tally("nacks_sent")
        if final and v.faults.lose_final_ack and not self.final_ack_dropped:
            self.final_ack_dropped = True
            v.faults.counts["final_acks_lost"] += 1
            v.tally("final_acks_lost")
            return
        v.send(v.mav.mission_ack_encode(to[0], to[1], result, mission_type))

    def send_current(self) -> None:
        self.v.send(self.v.mav.mission_current_encode(
            self.current_seq, self.mission_total(), self.mission_state(), 0))

    def mission_state(self) -> int:
        """MISSION_CURRENT's mission_state, from the storage and the flight model."""
        fm = self.v.flight
        if self.count == 0:
            return M.MISSION_STATE_NO_MISSION
        if fm.mission_complete:
            return M.MISSION_STATE_COMPLETE
        if fm.mission_running:
            return M.MISSION_STATE_ACTIVE
        if fm.mission_active:
            return M.MISSION_STATE_PAUSED
        return M.MISSION_STATE_NOT_STARTED

    def flight_items(self) -> list[MissionItem]:
        """The mission as the autopilot stores it: what it will fly."""
        return [s.raw for s in self.committed]

    def mission_changed(self) -> None:
        """The stored mission changed: the flight model flies the new one."""
        fm = self.v.flight
        fm.set_mission(self.flight_items())
        self.current_seq = fm.current_seq

    def mission_total(self) -> int:
        return self.count if self.count > 0 else 0xFFFF

    def store(self, target: list[Stored], stored: Stored) -> bool:
        seq = stored.raw.seq
        if seq < len(target):
            target[seq] = stored
        elif seq == len(target):
            target.append(stored)
        else:
            return False
        return True

    def commit(self, items: list[Stored] | None) -> None:
        if items is not None:
            self.committed = items
        self.current_seq = 0
        self.mission_changed()

    def upload_failed(self) -> None:
        self.receiving = False
        self.staging = None
        self.v.tally("uploads_failed")
        if self.truncate_on_count:
            self.mission_changed()

    def download_item(self, seq: int, int_mode: bool) -> MissionItem:
        raise NotImplementedError

    def send_item(self, to: tuple[int, int], seq: int, int_mode: bool) -> None:
        it = self.download_item(seq, int_mode)
        it = dataclasses.replace(it, current=1 if seq == self.current_seq else 0)
        mav = self.v.mav
        if int_mode:
            msg = mav.mission_item_int_encode(to[0], to[1], it.seq, it.frame, it.command,
                                              it.current, it.autocontinue, it.param1, it.param2,
                                              it.param3, it.param4, it.x, it.y, it.z, 0)
        else:
            x, y = self.legacy_xy(it)
            msg = mav.mission_item_encode(to[0], to[1], it.seq, it.frame, it.command, it.current,
                                          it.autocontinue, it.param1, it.param2, it.param3,
                                          it.param4, x, y, it.z, 0)
        self.v.tally("items_sent")
        self.v.send(msg)

    def legacy_xy(self, it: MissionItem) -> tuple[float, float]:
        raise NotImplementedError

    def tick(self, now_s: float) -> None:
        raise NotImplementedError

    # --- handlers (overridden)
    def on_count(self, msg, src, now_s): ...
    def on_item(self, msg, src, is_int, now_s): ...
    def on_request_list(self, msg, src, now_s): ...
    def on_request(self, msg, src, is_int, now_s): ...
    def on_ack(self, msg, src, now_s): ...
    def on_clear_all(self, msg, src, now_s): ...
    def on_set_current(self, msg, src, now_s): ...
    def on_write_partial(self, msg, src, now_s): ...

