"""Deployment poses -> MAVLink mission items per autopilot profile.

Pure: no I/O. The mission files (WPL 110, QGroundControl .plan, the export) are in
``missionfiles``; comparing a downloaded mission with the one sent is in ``readback``.

One mission per vehicle: take off to the planned altitude, fly to the pose, turn to the planned
heading, point the gimbal, and stay there (loiter without limit, or for ``hold_s`` seconds and
then return to launch). Items are MISSION_ITEM_INT as sent on the wire (``types.MissionItem``):
lat/lon in degE7 integers (``round(deg * 1e7)``), altitude in metres above home.

Profiles (the ArduPilot facts were measured on ArduCopter SITL, see DESIGN.md):

ArduPilot                                         PX4
seq 0  NAV_WAYPOINT home placeholder, frame 0     --
       (GLOBAL, z = home AMSL), current 1
       -- ArduPilot keeps seq 0 for home and
       discards what is uploaded there
       NAV_TAKEOFF frame 3, lat/lon 0 (takes off  NAV_TAKEOFF frame 3 at home lat/lon,
       where it stands), z = takeoff alt          param4 NaN (keep heading), current 1
       NAV_WAYPOINT at the pose, frame 3,         NAV_WAYPOINT at the pose, frame 3,
       param1 0 s hold (param4 yaw is dropped)    param4 = yaw_deg
       CONDITION_YAW frame 2: param1 yaw_deg,     -- (PX4 rejects CONDITION_YAW in missions)
       param2 0 (default rate), param3 0
       (shortest turn), param4 0 (absolute)
       --                                         DO_GIMBAL_MANAGER_CONFIGURE frame 2 (with
                                                  a gimbal pitch): param1/2 -2/-2 (the
                                                  autopilot itself in primary control),
                                                  param3/4 -1/-1 (secondary unchanged)
       DO_GIMBAL_MANAGER_PITCHYAW frame 2 (only   DO_GIMBAL_MANAGER_PITCHYAW frame 2: param1
       with a gimbal pitch): param1 pitch whole   pitch deg, param2 0, param3/param4 NaN
       degrees, param2 0, param3/4 0 (rates 0 =   (rates ignored), x = flags 12, z = 0
       angle control), x = flags 12, z = 0
       NAV_LOITER_UNLIM at the pose, frame 3      NAV_LOITER_UNLIM at the pose, param4 yaw
   or  NAV_LOITER_TIME param1 hold_s (whole s)    NAV_LOITER_TIME param1 hold_s, param4 yaw
       + NAV_RETURN_TO_LAUNCH frame 2             + NAV_RETURN_TO_LAUNCH frame 2 (PX4 accepts
                                                    RTL only in frame 2, it has no position)
       or, with a pad (``land_at``): the via       the same, NAV_LAND param4 NaN
       points back, NAV_LAND at the pad, frame 3,
       z 0 (flown to at its altitude, then down)

* CONDITION_YAW only acts when a navigation item follows it (ArduPilot runs DO/CONDITION items
  after the next navigation item starts), hence waypoint -> yaw -> gimbal -> loiter at the pose.
* PX4's gimbal manager starts with no one in primary control and refuses a PITCHYAW from anyone
  else, the mission (the autopilot itself) included (``src/modules/gimbal/input_mavlink.cpp``):
  the PX4 mission first takes control with DO_GIMBAL_MANAGER_CONFIGURE, "-2: set itself in
  control (for missions where the own sysid is still unknown)" in MAVLink's words.
* Gimbal flags are ROLL_LOCK | PITCH_LOCK (4 | 8 = 12): pitch relative to the horizon, yaw
  relative to the vehicle (no YAW_LOCK), gimbal yaw 0 = look along the vehicle heading.
  ArduPilot stores pitch and yaw of this command as whole degrees (int8/int16) and reads only
  YAW_LOCK/RETRACT/NEUTRAL from the flags, so its profile rounds the pitch to a whole degree and
  sends rates 0 (its angle mode); PX4 keeps floats and takes NaN as "ignore this rate".
* ArduPilot: every unused parameter is 0, never NaN. PX4: NaN only where PX4 reads it as "unset"
  (takeoff yaw, gimbal rates).
* Exactly one item has ``current = 1``: seq 0. ``autocontinue`` is 1 everywhere. mission_type 0.
* Transit (``via_out`` / ``via_in``, from the transit stage): a NAV_WAYPOINT per via point
  (frame 3, at the point's altitude; PX4: param4 NaN, keep the heading) between the take-off and the waypoint at the pose, and,
  with ``hold_s``, between the loiter and the return to launch, so neither leg crosses a zone.

Altitude frames (``altitude_frame``): "relative" (frame 3, ``alt_m`` above home: flat ground,
as above); over a DEM, "terrain" on ArduPilot (MAV_FRAME_GLOBAL_TERRAIN_ALT, 10, as frame 3 is
sent for 6 and ArduPilot returns 10 on download: the waypoint and the loiter at ``terrain_alt_m``,
by default the pose's ``agl_m``; the autopilot flies them above its own terrain data, which the
ground station serves) and "amsl" (MAV_FRAME_GLOBAL, 0, ``home_alt_m + alt_m``: every located
item, takeoff and via points included; PX4 answers MAV_MISSION_UNSUPPORTED_FRAME for terrain
frames, so its missions over a DEM are AMSL). Via points of a terrain-frame mission stay relative
to home, at the transit's altitude (which clears the ground). The takeoff goes to
``takeoff_alt_m`` above home, by default the pose's ``transit_alt_m`` (a climb before the
transit, see ``planning.terrain``) or its ``alt_m``.
"""

from __future__ import annotations

import math
import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from pymavlink.dialects.v20.ardupilotmega import (
    GIMBAL_MANAGER_FLAGS_PITCH_LOCK, GIMBAL_MANAGER_FLAGS_ROLL_LOCK, MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4, MAV_CMD_CONDITION_YAW, MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, MAV_CMD_NAV_LAND, MAV_CMD_NAV_LOITER_TIME,
    MAV_CMD_NAV_LOITER_TO_ALT, MAV_CMD_NAV_LOITER_TURNS, MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT, MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, MAV_FRAME_MISSION,
    MAV_MISSION_TYPE_MISSION, MAV_TYPE_QUADROTOR)

from ..errors import InputError
from ..types import AUTOPILOTS, NAN, Mission, MissionItem, VehiclePose


# MAVLink numbers and names come from pymavlink's generated dialect. ardupilotmega includes
# common.xml and is the dialect the link loads, so a command that talks to a vehicle pays for it
# once; ``missionplan --help`` never imports this module.
GIMBAL_FLAGS = GIMBAL_MANAGER_FLAGS_ROLL_LOCK | GIMBAL_MANAGER_FLAGS_PITCH_LOCK
#: DO_GIMBAL_MANAGER_CONFIGURE params 1-4: primary control to the autopilot itself (-2/-2),
#: secondary control left unchanged (-1/-1).
GIMBAL_TAKE_CONTROL = (-2.0, -2.0, -1.0, -1.0)

# The commands our missions use; their names as the dialect spells them, without "MAV_CMD_".
COMMAND_NAMES = {command: mavlink.enums["MAV_CMD"][command].name.removeprefix("MAV_CMD_") for command in (
    MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LOITER_UNLIM, MAV_CMD_NAV_LOITER_TURNS, MAV_CMD_NAV_LOITER_TIME,
    MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LOITER_TO_ALT,
    MAV_CMD_CONDITION_YAW, MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE)}

# Frames that mean the same thing for comparison (the _INT variants are deprecated aliases).
FRAME_ALIASES = {
    MAV_FRAME_GLOBAL_INT: MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: MAV_FRAME_GLOBAL_TERRAIN_ALT,
}

YAW_PARAM4_COMMANDS = frozenset({MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LOITER_UNLIM,
                                 MAV_CMD_NAV_LOITER_TIME, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_LAND})
_ARDUPILOT_HOLD_MAX_S = 65535          # AP_Mission keeps hold/loiter times in a uint16


# --------------------------------------------------------------------------- helpers


def command_name(command: int) -> str:
    """Short name of a MAV_CMD ("NAV_WAYPOINT"), or "MAV_CMD 183" for ones we do not use."""
    return COMMAND_NAMES.get(int(command), f"MAV_CMD {int(command)}")


def has_location(command: int, frame: int | None = None) -> bool:
    """True when x/y of this command are a latitude/longitude (MAVLink's hasLocation, from the
    dialect); for a command the dialect does not know, when its frame is not MAV_FRAME_MISSION."""
    entry = mavlink.enums["MAV_CMD"].get(int(command))
    if entry is not None and getattr(entry, "has_location", None) is not None:
        return bool(entry.has_location)
    return frame is not None and int(frame) != MAV_FRAME_MISSION


def wrap_yaw_deg(yaw_deg: float) -> float:
    """Compass yaw wrapped to [0, 360), also after the float32 rounding of a MAVLink param.

    ``-1e-17 % 360`` is 360.0 in floating point and 359.99999999 becomes 360.0 as a float32;
    both come back as 0.0, which is what an autopilot wrapping to [0, 360) reports.
    """
    yaw = float(yaw_deg)
    if not math.isfinite(yaw):
        raise ValueError(f"yaw {yaw_deg!r} is not finite")
    yaw = yaw % 360.0
    if yaw >= 360.0 or _f32(yaw) >= 360.0:
        yaw = 0.0
    return yaw + 0.0  # no -0.0


def _f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def deg_e7(value_deg: float) -> int:
    return int(round(float(value_deg) * 1e7))


def check_autopilot(autopilot: str | None, where: str) -> str:
    if autopilot not in AUTOPILOTS:
        raise InputError(f"{where}: unknown autopilot {autopilot!r} (use one of {', '.join(AUTOPILOTS)})")
    return autopilot


def _finite(value: Any, what: str, where: str, *, lo: float | None = None, hi: float | None = None,
            positive: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: {what} {value!r} is not a number") from exc
    if not math.isfinite(v):
        raise InputError(f"{where}: {what} {value!r} is not finite")
    if positive and v <= 0:
        raise InputError(f"{where}: {what} {v:g} must be > 0")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise InputError(f"{where}: {what} {v:g} outside [{lo:g}, {hi:g}]")
    return v


def make_item(seq: int, frame: int, command: int, params=(0.0, 0.0, 0.0, 0.0), x: int = 0, y: int = 0,
          z: float = 0.0) -> MissionItem:
    p1, p2, p3, p4 = (float(p) for p in params)
    return MissionItem(seq=seq, frame=frame, command=command, current=1 if seq == 0 else 0,
                       autocontinue=1, param1=p1, param2=p2, param3=p3, param4=p4,
                       x=int(x), y=int(y), z=float(z), mission_type=MAV_MISSION_TYPE_MISSION)


# --------------------------------------------------------------------------- build


ALTITUDE_FRAMES = ("relative", "terrain", "amsl")


def build_mission(pose: VehiclePose, *, autopilot: str, home_lat_deg: float, home_lon_deg: float,
                  home_alt_m: float = 0.0, hold_s: float | None = None,
                  takeoff_alt_m: float | None = None, via_out=(), via_in=(),
                  altitude_frame: str = "relative", terrain_alt_m: float | None = None,
                  land_at=None) -> Mission:
    """The deployment mission of one vehicle in the given autopilot profile (see module doc).

    ``hold_s`` None: loiter at the pose until told otherwise; else loiter ``hold_s`` seconds
    (whole seconds on ArduPilot, >= 1) and return to launch. ``takeoff_alt_m`` defaults to the
    pose altitude. ``via_out``/``via_in``: the transit's via points (``types.Waypoint``, anything
    with ``lat_deg``, ``lon_deg``, ``alt_m``) on the way out and, with ``hold_s``, back.
    ``altitude_frame`` and ``terrain_alt_m``: see the module doc. ``land_at`` ((lat, lon) degrees:
    the vehicle's pad), with ``hold_s``: the return ends with a
    NAV_LAND there (flown to at the altitude of the last via point) instead of the autopilot's
    RTL. A via point's ``hold_s`` is its NAV_WAYPOINT's hold time (param1, whole seconds on
    ArduPilot). Raises InputError naming the vehicle for an unusable pose or argument.
    """
    where = f"vehicle '{pose.name}'"
    check_autopilot(autopilot, where)
    if not isinstance(pose.sysid, int) or not 1 <= pose.sysid <= 255:
        raise InputError(f"{where}: sysid {pose.sysid!r} outside 1..255")
    lat = _finite(pose.lat_deg, "lat_deg", where, lo=-90.0, hi=90.0)
    lon = _finite(pose.lon_deg, "lon_deg", where, lo=-180.0, hi=180.0)
    alt_m = _finite(pose.alt_m, "alt_m", where, positive=True)
    yaw_deg = wrap_yaw_deg(_finite(pose.yaw_deg, "yaw_deg", where))
    pitch_deg = None
    if pose.gimbal_pitch_deg is not None:
        pitch_deg = _finite(pose.gimbal_pitch_deg, "gimbal_pitch_deg", where, lo=-90.0, hi=90.0)
    h_lat = _finite(home_lat_deg, "home_lat_deg", where, lo=-90.0, hi=90.0)
    h_lon = _finite(home_lon_deg, "home_lon_deg", where, lo=-180.0, hi=180.0)
    h_alt = _finite(home_alt_m, "home_alt_m", where)
    if takeoff_alt_m is None and pose.transit_alt_m is not None:
        takeoff_alt_m = max(float(pose.transit_alt_m), alt_m)
    to_alt_m = alt_m if takeoff_alt_m is None else _finite(takeoff_alt_m, "takeoff_alt_m", where,
                                                           positive=True)
    if altitude_frame not in ALTITUDE_FRAMES:
        raise InputError(f"{where}: altitude frame {altitude_frame!r} is unknown (use one of "
                         f"{', '.join(ALTITUDE_FRAMES)})")
    if altitude_frame == "terrain":
        if autopilot != "ardupilot":
            raise InputError(f"{where}: PX4 refuses terrain-relative mission items "
                             "(MAV_MISSION_UNSUPPORTED_FRAME): use the amsl altitude frame")
        if terrain_alt_m is None:
            if pose.agl_m is None:
                raise InputError(f"{where}: a terrain-relative mission needs a plan made over a DEM "
                                 "(the pose has no height above the ground)")
            terrain_alt_m = pose.agl_m
        terrain_alt_m = _finite(terrain_alt_m, "terrain_alt_m", where, positive=True)
    hold = None
    if hold_s is not None:
        hold = _finite(hold_s, "hold_s", where, positive=True)
        if autopilot == "ardupilot":
            hold = float(round(hold))
            if not 1 <= hold <= _ARDUPILOT_HOLD_MAX_S:
                raise InputError(f"{where}: hold_s {hold_s:g} must round to 1..{_ARDUPILOT_HOLD_MAX_S} "
                                 "whole seconds on ArduPilot")

    x, y = deg_e7(lat), deg_e7(lon)
    hx, hy = deg_e7(h_lat), deg_e7(h_lon)
    rel = MAV_FRAME_GLOBAL_RELATIVE_ALT
    to_frame, to_z = rel, to_alt_m                    # the takeoff
    pos, z = rel, alt_m                               # the waypoint and the loiter at the pose
    via_frame, via_base = rel, 0.0                    # the transit's via points
    if altitude_frame == "terrain":
        pos, z = MAV_FRAME_GLOBAL_TERRAIN_ALT, terrain_alt_m
    elif altitude_frame == "amsl":
        to_frame, to_z = MAV_FRAME_GLOBAL, h_alt + to_alt_m
        pos, z = MAV_FRAME_GLOBAL, h_alt + alt_m
        via_frame, via_base = MAV_FRAME_GLOBAL, h_alt
    items: list[MissionItem] = []

    def add(frame, command, params=(0.0, 0.0, 0.0, 0.0), x=0, y=0, z=0.0):
        items.append(make_item(len(items), frame, command, params, x, y, z))

    def via(points, what):
        for k, w in enumerate(points):
            vw = f"{where} {what}[{k}]"
            wait = max(0.0, float(getattr(w, "hold_s", 0.0) or 0.0))
            wait = float(round(wait)) if autopilot == "ardupilot" else wait
            add(via_frame, MAV_CMD_NAV_WAYPOINT, (wait, 0.0, 0.0, NAN if autopilot == "px4" else 0.0),
                x=deg_e7(_finite(w.lat_deg, "lat_deg", vw, lo=-90.0, hi=90.0)),
                y=deg_e7(_finite(w.lon_deg, "lon_deg", vw, lo=-180.0, hi=180.0)),
                z=via_base + _finite(w.alt_m, "alt_m", vw, positive=True))

    def back():
        if land_at is None:
            add(MAV_FRAME_MISSION, MAV_CMD_NAV_RETURN_TO_LAUNCH)
            return
        lw = f"{where} landing pad"
        add(rel, MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, NAN if autopilot == "px4" else 0.0),
            x=deg_e7(_finite(land_at[0], "lat_deg", lw, lo=-90.0, hi=90.0)),
            y=deg_e7(_finite(land_at[1], "lon_deg", lw, lo=-180.0, hi=180.0)), z=0.0)

    if autopilot == "ardupilot":
        add(MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, x=hx, y=hy, z=h_alt)       # home placeholder
        add(to_frame, MAV_CMD_NAV_TAKEOFF, z=to_z)
        via(via_out, "via_out")
        add(pos, MAV_CMD_NAV_WAYPOINT, x=x, y=y, z=z)
        add(MAV_FRAME_MISSION, MAV_CMD_CONDITION_YAW, (yaw_deg, 0.0, 0.0, 0.0))
        if pitch_deg is not None:
            add(MAV_FRAME_MISSION, MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                (float(round(pitch_deg)), 0.0, 0.0, 0.0), x=GIMBAL_FLAGS)
        if hold is None:
            add(pos, MAV_CMD_NAV_LOITER_UNLIM, x=x, y=y, z=z)
        else:
            add(pos, MAV_CMD_NAV_LOITER_TIME, (hold, 0.0, 0.0, 0.0), x=x, y=y, z=z)
            via(via_in, "via_in")
            back()
    else:
        add(to_frame, MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, NAN), x=hx, y=hy, z=to_z)
        via(via_out, "via_out")
        add(pos, MAV_CMD_NAV_WAYPOINT, (0.0, 0.0, 0.0, yaw_deg), x=x, y=y, z=z)
        if pitch_deg is not None:
            add(MAV_FRAME_MISSION, MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, GIMBAL_TAKE_CONTROL)
            add(MAV_FRAME_MISSION, MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                (pitch_deg, 0.0, NAN, NAN), x=GIMBAL_FLAGS)
        if hold is None:
            add(pos, MAV_CMD_NAV_LOITER_UNLIM, (0.0, 0.0, 0.0, yaw_deg), x=x, y=y, z=z)
        else:
            add(pos, MAV_CMD_NAV_LOITER_TIME, (hold, 0.0, 0.0, yaw_deg), x=x, y=y, z=z)
            via(via_in, "via_in")
            back()

    return Mission(vehicle=pose.name, sysid=pose.sysid, autopilot=autopilot, items=tuple(items),
                   home_lat_deg=h_lat, home_lon_deg=h_lon, home_alt_m=h_alt)



# --------------------------------------------------------------------------- text


def format_value(v: float) -> str:
    """A parameter for messages: 6 significant digits, 'NaN' for NaN."""
    return "NaN" if math.isnan(v) else f"{v:.6g}"


def describe_item(item: Any) -> str:
    """One line for progress and errors, e.g. 'seq 2 NAV_WAYPOINT lat 33.6405000 lon
    -117.8443000 alt 30.0 m'. Works on MissionItem and on pymavlink MISSION_ITEM(_INT) messages."""
    seq, command = int(item.seq), int(item.command)
    frame = int(getattr(item, "frame", MAV_FRAME_GLOBAL_RELATIVE_ALT))
    head = f"seq {seq} {command_name(command)}"
    p = [float(getattr(item, f"param{k}", 0.0)) for k in (1, 2, 3, 4)]
    if command == MAV_CMD_CONDITION_YAW:
        return f"{head} yaw {format_value(p[0])} deg"
    if command == MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
        return f"{head} pitch {format_value(p[0])} deg yaw {format_value(p[1])} deg"
    if command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return head
    if has_location(command, frame):
        x, y = item.x, item.y
        if isinstance(x, float) or isinstance(y, float):     # MISSION_ITEM: degrees
            lat, lon = float(x), float(y)
        else:
            lat, lon = x / 1e7, y / 1e7
        text = f"{head} lat {lat:.7f} lon {lon:.7f} alt {float(item.z):.1f} m"
        if command == MAV_CMD_NAV_LOITER_TIME:
            text += f" for {format_value(p[0])} s"
        return text
    return f"{head} params {' '.join(format_value(v) for v in p)}"
