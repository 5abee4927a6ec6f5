"""Read-back comparison: is a downloaded mission the one that was sent, as the autopilot keeps it?"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .mission import (FRAME_ALIASES, MAV_CMD_CONDITION_YAW, MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, MAV_CMD_NAV_LAND,
                      MAV_CMD_NAV_LOITER_TIME, MAV_CMD_NAV_LOITER_UNLIM, MAV_CMD_NAV_RETURN_TO_LAUNCH,
                      MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL, MAV_FRAME_MISSION,
                      YAW_PARAM4_COMMANDS, check_autopilot, command_name, format_value, has_location)
from ..types import MissionItem


# Parameters an autopilot keeps, per command (1..4 = param1..4); x/z for commands whose x/z
# are plain parameters. Anything else may come back as 0 and is not compared.
_ARDUPILOT_PARAMS = {
    MAV_CMD_NAV_WAYPOINT: (1,),                # hold time, whole seconds; yaw param4 is dropped
    MAV_CMD_NAV_LOITER_UNLIM: (3,),            # radius
    MAV_CMD_NAV_LOITER_TIME: (1,),             # time, whole seconds
    MAV_CMD_NAV_RETURN_TO_LAUNCH: (),
    MAV_CMD_NAV_LAND: (1,),                    # abort altitude; param4 comes back as a turn flag
    MAV_CMD_NAV_TAKEOFF: (1,),                 # minimum pitch (planes)
    MAV_CMD_CONDITION_YAW: (1, 2, 3, 4),
    MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: (1, 2, 3, 4),
}
_PX4_PARAMS = {
    MAV_CMD_NAV_WAYPOINT: (1, 2, 4),
    MAV_CMD_NAV_LOITER_UNLIM: (3, 4),
    MAV_CMD_NAV_LOITER_TIME: (1, 3),          # param4 yaw is read, but comes back as the xtrack flag
    MAV_CMD_NAV_RETURN_TO_LAUNCH: (),
    MAV_CMD_NAV_LAND: (),                      # the pad's position only (yaw NaN: keep heading)
    MAV_CMD_NAV_TAKEOFF: (4,),
    MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: (1, 2, 3, 4),
}
_PLAIN_XZ = {MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: ("x", "z")}   # flags, gimbal device id
_PARAM_TOL = 1e-3
_ALT_TOL_M = 0.01


def _yaw_param(command: int, k: int, autopilot: str) -> bool:
    if autopilot == "px4":
        return k == 4 and command in YAW_PARAM4_COMMANDS
    return command == MAV_CMD_CONDITION_YAW and k == 1


def _param_equal(a: float, b: float, yaw: bool) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    if yaw and math.isfinite(a) and math.isfinite(b):
        diff = abs(a - b) % 360.0
        return min(diff, 360.0 - diff) <= _PARAM_TOL
    return abs(a - b) <= _PARAM_TOL


def _norm_frame(frame: int, command: int, frame_sent: int) -> int:
    if not has_location(command, frame_sent) and frame in (MAV_FRAME_GLOBAL, MAV_FRAME_MISSION):
        return MAV_FRAME_MISSION           # DO/CONDITION items come back as frame 0 or 2
    return FRAME_ALIASES.get(int(frame), int(frame))


def compare_readback(sent: Sequence[MissionItem], received: Sequence[MissionItem],
                     autopilot: str) -> str | None:
    """None when ``received`` (a download) is the mission ``sent`` as the autopilot keeps it.

    Otherwise one line naming the first differing seq and field. Accepted differences:
    seq 0 on ArduPilot (home: the vehicle reports its own); frames 3 <-> 6 and 0 <-> 2 for
    DO/CONDITION items; parameters the autopilot does not keep (only those listed per command
    are compared, NaN equals only NaN); yaw equal modulo 360 (PX4 wraps it to [0, 360));
    autocontinue raised to 1; ``current`` (vehicle state, not mission content). Compared
    exactly: count, seq, command, mission_type, lat/lon integers; altitude within 1 cm;
    parameters within 1e-3.
    """
    check_autopilot(autopilot, "read-back")
    table = _ARDUPILOT_PARAMS if autopilot == "ardupilot" else _PX4_PARAMS
    for i in range(max(len(sent), len(received))):
        if i >= len(received):
            return (f"seq {i} {command_name(sent[i].command)} missing: sent {len(sent)} items, "
                    f"received {len(received)}")
        if i >= len(sent):
            return (f"seq {i} {command_name(received[i].command)} not sent: sent {len(sent)} items, "
                    f"received {len(received)}")
        s, r = sent[i], received[i]
        if int(r.seq) != i:
            return f"seq {i} seq: received seq {r.seq} at position {i}"
        if autopilot == "ardupilot" and i == 0:
            continue
        name = command_name(s.command)
        if int(r.command) != int(s.command):
            return f"seq {i} command: sent {name} ({s.command}), received {command_name(r.command)} ({r.command})"
        if int(getattr(r, "mission_type", 0)) != int(s.mission_type):
            return f"seq {i} {name} mission_type: sent {s.mission_type}, received {r.mission_type}"
        if _norm_frame(r.frame, s.command, s.frame) != _norm_frame(s.frame, s.command, s.frame):
            return f"seq {i} {name} frame: sent {s.frame}, received {r.frame}"
        if int(r.autocontinue) != int(s.autocontinue) and int(r.autocontinue) != 1:
            return f"seq {i} {name} autocontinue: sent {s.autocontinue}, received {r.autocontinue}"
        location = has_location(s.command, s.frame)
        if location:
            if int(r.x) != int(s.x):
                return f"seq {i} {name} x (lat degE7): sent {s.x}, received {r.x}"
            if int(r.y) != int(s.y):
                return f"seq {i} {name} y (lon degE7): sent {s.y}, received {r.y}"
            sz, rz = float(s.z), float(r.z)
            if not (abs(sz - rz) <= _ALT_TOL_M or (math.isnan(sz) and math.isnan(rz))):
                return f"seq {i} {name} z (alt m): sent {format_value(sz)}, received {format_value(rz)}"
        compared = table.get(int(s.command), (1, 2, 3, 4))
        for k in compared:
            a, b = float(getattr(s, f"param{k}")), float(getattr(r, f"param{k}"))
            if not _param_equal(a, b, _yaw_param(int(s.command), k, autopilot)):
                return f"seq {i} {name} param{k}: sent {format_value(a)}, received {format_value(b)}"
        if not location:
            plain = _PLAIN_XZ.get(int(s.command))
            if plain is None and int(s.command) not in table:
                plain = ("x", "y", "z")
            for f in plain or ():
                a, b = float(getattr(s, f)), float(getattr(r, f))
                if not _param_equal(a, b, False):
                    return f"seq {i} {name} {f}: sent {format_value(a)}, received {format_value(b)}"
    return None
