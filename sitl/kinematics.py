"""The flight model of the simulated vehicles: a point-mass quadrotor that flies a mission
the way its autopilot profile would.

(Over 600 lines on purpose: mission sequencing, modes, arming, takeoff, RTL, gimbal and the
motion integrator act on one vehicle state, and each mission item's effect is read in one place;
split, each part would reach into the others. The readiness timeline is ``sitl.readiness``, the
speed limits ``sitl.limits``, PX4's gimbal manager ``sitl.gimbal``.)

No MAVLink here: ``sitl.mock_vehicle`` turns commands into calls on :class:`FlightModel`
and its state into telemetry. Everything runs on the simulation clock (``step(dt_s)``).

Kinematics (deliberately simple): the vehicle moves straight towards its target at the
horizontal speed limit and, independently, climbs or descends at the vertical limits; it
turns at the yaw-rate limit along the shorter way; the gimbal slews at ``gimbal_rate_dps``.
It ends exactly on its target, so a right mission ends on the commanded pose and a wrong
one shows up as a wrong final position or heading.

Local frame: east/north metres on the tangent plane at home (equirectangular, R = 6378137
m); altitudes are metres above home. ``yaw_deg`` is the compass heading, clockwise from
north, [0, 360).

Profile behaviours that differ (the ones a mission can get wrong):

=========================  =================================  =================================
                           ardupilot (ArduCopter)              px4
=========================  =================================  =================================
first item flown           seq 1 (seq 0 is home)               seq 0
no TAKEOFF item, landed    stays on the ground                 climbs to the item altitude
yaw on a leg > 2 m         faces the next waypoint             faces the next waypoint
                           (WP_YAW_BEHAVIOR 2)                  (MPC_YAW_MODE 0)
yaw at a WAYPOINT/LOITER   unchanged: param4 is not stored;    param4 if finite (waypoint
                           only CONDITION_YAW sets a heading   accepted once within 12 deg,
                           (kept while the next navigation      MIS_YAW_ERR)
                           item flies; a trailing one with no
                           navigation item after it is never
                           started)
CONDITION_YAW              absolute or relative (param4),      rejected at upload
                           at param2 deg/s (0: default rate)
acceptance radius          WPNAV_RADIUS 2 m                    param2 if > 0, else NAV_ACC_RAD 2 m
speeds (h / up / down)     10 / 2.5 / 1.5 m/s, land 0.5 m/s    5 / 3 / 1.5 m/s, land 0.7 m/s
yaw rate                   60 deg/s                            45 deg/s
RTL altitude               15 m (RTL_ALT)                      60 m (RTL_RETURN_ALT)
arming                     not in AUTO/RTL/LAND; refused       any mode; refused
                           (FAILED) until GPS/EKF ready        (TEMPORARILY_REJECTED) until ready
=========================  =================================  =================================

Hold times (WAYPOINT param1, ArduPilot in whole seconds; LOITER_TIME param1) run on the
simulation clock. A mission that ends holds at its last navigation target (LOITER_UNLIM
holds there for ever); RTL and LAND land and disarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

from pymavlink.dialects.v20 import ardupilotmega as M

from .gimbal import PX4GimbalManager
from .limits import KinematicLimits, wrap180, wrap360
from .readiness import Readiness

EARTH_RADIUS_M = 6378137.0

# MAV_CMD and MAV_FRAME numbers from pymavlink's dialect (common.xml)
NAV_WAYPOINT, NAV_LOITER_UNLIM = M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_UNLIM
NAV_LOITER_TURNS, NAV_LOITER_TIME = M.MAV_CMD_NAV_LOITER_TURNS, M.MAV_CMD_NAV_LOITER_TIME
NAV_RETURN_TO_LAUNCH, NAV_LAND = M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LAND
NAV_TAKEOFF, NAV_LOITER_TO_ALT = M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LOITER_TO_ALT
NAV_SPLINE_WAYPOINT, NAV_DELAY = M.MAV_CMD_NAV_SPLINE_WAYPOINT, M.MAV_CMD_NAV_DELAY
CONDITION_DELAY, CONDITION_DISTANCE = M.MAV_CMD_CONDITION_DELAY, M.MAV_CMD_CONDITION_DISTANCE
CONDITION_YAW = M.MAV_CMD_CONDITION_YAW
DO_JUMP, DO_CHANGE_SPEED = M.MAV_CMD_DO_JUMP, M.MAV_CMD_DO_CHANGE_SPEED
DO_MOUNT_CONTROL, DO_GIMBAL_MANAGER_PITCHYAW = (M.MAV_CMD_DO_MOUNT_CONTROL,
                                               M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW)
DO_GIMBAL_MANAGER_CONFIGURE = M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE

_NAV_CMDS = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME,
             NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, NAV_LOITER_TO_ALT, NAV_SPLINE_WAYPOINT,
             NAV_DELAY, M.MAV_CMD_NAV_VTOL_TAKEOFF, M.MAV_CMD_NAV_VTOL_LAND,
             M.MAV_CMD_NAV_PAYLOAD_PLACE}
# relative to home (terrain: flat ground at home, unless the vehicle has terrain_alt)
_RELATIVE_FRAMES = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
_TERRAIN_FRAMES = {M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}

PX4_YAW_ACCEPT_DEG = 12.0                   # MIS_YAW_ERR
TRACK_YAW_MIN_M = 2.0                       # legs shorter than this do not turn the nose
LANDED_ALT_M = 0.05


@dataclass
class VehicleState:
    """Where the vehicle is (local metres about home), how it points, what it does."""

    east_m: float = 0.0
    north_m: float = 0.0
    alt_m: float = 0.0                      # above home
    yaw_deg: float = 0.0                    # compass
    v_east_mps: float = 0.0
    v_north_mps: float = 0.0
    v_up_mps: float = 0.0
    yaw_rate_dps: float = 0.0
    gimbal_pitch_deg: float = 0.0
    gimbal_yaw_deg: float = 0.0             # relative to the vehicle
    armed: bool = False
    landed: bool = True
    mode: str = ""
    lat_deg: float = 0.0
    lon_deg: float = 0.0


@dataclass
class _Nav:
    kind: str                               # hold | goto | takeoff | land | rtl | ground
    east_m: float = 0.0
    north_m: float = 0.0
    alt_m: float = 0.0
    seq: int | None = None                  # mission item it executes
    radius_m: float = 2.0
    hold_s: float | None = 0.0              # after reaching; None = for ever
    yaw_deg: float | None = None            # heading to take at the target (PX4 param4)
    reached: bool = False
    held_s: float = 0.0
    phase: str = ""                         # rtl: climb | return | descend


@dataclass
class _Yaw:
    mode: str = "hold"                      # hold | track | fixed
    target_deg: float | None = None
    rate_dps: float | None = None
    condition_pending: bool = False         # ArduPilot CONDITION_YAW not yet reached
    condition_seq: int | None = None        # its mission item


class FlightModel:
    """A quadrotor flying per its autopilot profile. Drive it with :meth:`step`.

    Commands return ``(ok, reason)``; events for the link (``MISSION_CURRENT``,
    ``MISSION_ITEM_REACHED``, ``STATUSTEXT``) accumulate in :attr:`events`.
    """

    def __init__(self, autopilot: str, home_lat_deg: float, home_lon_deg: float,
                 home_alt_m: float, *, limits: KinematicLimits | None = None,
                 ready_after_s: float | None = None, gps_enabled: bool = True) -> None:
        self.autopilot = autopilot
        self.home_lat_deg, self.home_lon_deg, self.home_alt_m = home_lat_deg, home_lon_deg, home_alt_m
        self.limits = limits or KinematicLimits.for_profile(autopilot)
        self.readiness = Readiness(autopilot, ready_after_s, gps_enabled)
        self.ready_after_s = self.readiness.ready_after_s
        self.gimbal_neutral = True           # mount at its default (neutral) target
        # PX4: who may point the gimbal (None on ArduPilot: its mount takes any PITCHYAW)
        self.gimbal_manager = PX4GimbalManager() if autopilot == "px4" else None
        self._after_condition: list[tuple[int, int]] = []   # DO items held by a CONDITION
        self.time_s = 0.0
        self.state = VehicleState(mode="STABILIZE" if autopilot == "ardupilot" else "AUTO.LOITER")
        self.state.lat_deg, self.state.lon_deg = home_lat_deg, home_lon_deg
        self.items: list[Any] = []
        self.current_seq = 0
        self.mission_active, self.mission_complete = False, False   # executing (AUTO / AUTO.MISSION)
        self.events: list[tuple[str, Any]] = []
        self.speed_mps = self.limits.horizontal_speed_mps
        self._nav, self._yaw = _Nav("ground"), _Yaw()
        self._gimbal_target = (0.0, 0.0)
        self._jump_counts: dict[int, int] = {}
        self._disarm_at: float | None = None
        self._disarm_by = "external command"   # PX4: "Disarmed by <this>" when _disarm_at comes
        self.flight_time_s = 0.0
        # terrain (sitl.terrain_client): the ground's height AMSL at (lat, lon) the vehicle flies
        # terrain-relative items above (None: not known), and more reasons to refuse arming
        self.terrain_alt: Any = None
        self.arm_checks: list[Any] = []
        self._m_per_deg_lat = EARTH_RADIUS_M * math.pi / 180.0
        self._m_per_deg_lon = self._m_per_deg_lat * math.cos(math.radians(home_lat_deg))

    # ------------------------------------------------------------------ geometry
    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        return ((lon_deg - self.home_lon_deg) * self._m_per_deg_lon,
                (lat_deg - self.home_lat_deg) * self._m_per_deg_lat)

    def to_global(self, east_m: float, north_m: float) -> tuple[float, float]:
        return (self.home_lat_deg + north_m / self._m_per_deg_lat,
                self.home_lon_deg + east_m / self._m_per_deg_lon)

    def _item_target(self, it: Any) -> tuple[float, float, float]:
        """Local (east, north, alt above home) of an item; lat/lon 0 and alt 0 = current."""
        s = self.state
        if it.x == 0 and it.y == 0:
            e, n = s.east_m, s.north_m
        else:
            e, n = self.to_local(it.x * 1e-7, it.y * 1e-7)
        if it.frame in _TERRAIN_FRAMES and self.terrain_alt is not None:
            ground = self.terrain_alt(*self.to_global(e, n))
            if ground is None:
                self._say("Terrain: no data at the target; holding altitude")
                alt = s.alt_m
            else:
                alt = float(it.z) + ground - self.home_alt_m
        elif it.frame in _RELATIVE_FRAMES:
            alt = float(it.z)
        else:
            alt = float(it.z) - self.home_alt_m
        if alt == 0.0 and it.command in (NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_LOITER_TURNS):
            alt = s.alt_m
        return e, n, alt

    # ------------------------------------------------------------------ status
    @property
    def ready(self) -> bool:
        """GPS fix and EKF position estimate (see ``sitl.readiness``)."""
        return self.readiness.position_ok(self.time_s)

    def arm_reasons(self) -> list[str]:
        """What the autopilot says when refusing to arm now (empty: it would arm)."""
        return self.readiness.arm_reasons(self.time_s, self.state.mode) + [
            r for check in self.arm_checks if (r := check())]

    @property
    def armed(self) -> bool:
        return self.state.armed

    @property
    def mission_running(self) -> bool:
        return self.state.armed and self.mission_active and not self.mission_complete

    @property
    def landed_state(self) -> str:
        s = self.state
        if s.landed:
            return "on_ground"
        if self._nav.kind == "takeoff":
            return "takeoff"
        if self._nav.kind == "land" or (self._nav.kind == "rtl" and self._nav.phase == "descend"):
            return "landing"
        return "in_air"

    def _emit(self, kind: str, value: Any) -> None:
        self.events.append((kind, value))

    def _say(self, text: str) -> None:
        self._emit("STATUSTEXT", text)

    # ------------------------------------------------------------------ mission
    def set_mission(self, items: Sequence[Any]) -> None:
        """Replace the stored mission (as the autopilot stores it)."""
        self.items = list(items)
        self._jump_counts.clear()
        if self.current_seq >= len(self.items):
            self.current_seq = 0
        if self.mission_active and not self.mission_complete and self.state.armed:
            self._start_item(self.current_seq if self.current_seq else self._first_seq())
        elif not self.mission_active:
            self.current_seq = 0
            self.mission_complete = False

    def _first_seq(self) -> int:
        return 1 if self.autopilot == "ardupilot" else 0

    def set_current(self, seq: int) -> None:
        if not 0 <= seq < len(self.items):
            return
        self.current_seq = seq
        self.mission_complete = False
        if self.mission_active and self.state.armed:
            self._start_item(max(seq, self._first_seq()))

    def _has_mission(self) -> bool:
        return len(self.items) > (1 if self.autopilot == "ardupilot" else 0)

    def _start_mission(self, first: int | None = None) -> None:
        self.mission_active = True
        if self.mission_complete or first is not None:
            self.mission_complete = False
            self.current_seq = first if first is not None else self._first_seq()
        self._jump_counts.clear()
        if self.state.armed:
            self._start_item(max(self.current_seq, self._first_seq()))

    def _next_nav_exists(self, seq: int) -> bool:
        for it in self.items[seq:]:
            if it.command in _NAV_CMDS or it.command == DO_JUMP:
                return True
        return False

    def _start_item(self, seq: int) -> None:
        """Run DO items from seq up to the next navigation item, and start that one."""
        for _ in range(64):
            if seq >= len(self.items):
                self._complete()
                return
            it = self.items[seq]
            if it.command in _NAV_CMDS:
                self._set_current(seq)
                self._start_nav(it, seq)
                return
            if self.autopilot == "ardupilot" and not self._next_nav_exists(seq + 1) \
                    and it.command != DO_JUMP:
                # No navigation item left: ArduCopter still runs the DO items (measured: a
                # trailing DO_GIMBAL_MANAGER_PITCHYAW moves the mount) but the mission then
                # completes, so a trailing CONDITION_YAW never turns the vehicle.
                for rest in range(seq, len(self.items)):
                    if self.items[rest].command not in (CONDITION_YAW, DO_JUMP):
                        self._do_item(self.items[rest], rest)
                self._complete()
                return
            if self.autopilot == "ardupilot" and it.command == CONDITION_YAW:
                # AP_Mission starts the next navigation item at once but holds the DO items
                # after a CONDITION until it is verified (measured: the gimbal item after
                # CONDITION_YAW runs when the yaw is reached).
                self._do_item(it, seq)
                nav = seq + 1
                while nav < len(self.items) and self.items[nav].command not in _NAV_CMDS:
                    nav += 1
                self._after_condition = [(seq, i) for i in range(seq + 1, nav)
                                         if self.items[i].command != DO_JUMP]
                seq = nav
                continue
            jump = self._do_item(it, seq)
            if self.autopilot == "px4" and it.command != DO_JUMP:
                self._emit("MISSION_ITEM_REACHED", seq)   # PX4 reports DO items done as well
            seq = jump if jump is not None else seq + 1
        self._complete()

    def _condition_verified(self) -> None:
        """The CONDITION_YAW was reached: report it and run the DO items held behind it."""
        waiting, self._after_condition = self._after_condition, []
        if self._yaw.condition_seq is not None:
            self._emit("MISSION_ITEM_REACHED", self._yaw.condition_seq)
        for _, i in waiting:
            if i < len(self.items):
                self._do_item(self.items[i], i)

    def _set_current(self, seq: int) -> None:
        if seq != self.current_seq:
            self.current_seq = seq
            self._emit("MISSION_CURRENT", seq)

    def _complete(self) -> None:
        if self.mission_complete:
            return
        self.mission_complete = True
        s = self.state
        if self._nav.kind in ("goto", "takeoff", "hold") and not s.landed:
            # hold at the last navigation target (PX4 keeps that item's yaw setpoint)
            self._nav = _Nav("hold", self._nav.east_m, self._nav.north_m, self._nav.alt_m,
                             hold_s=None, reached=True,
                             yaw_deg=self._nav.yaw_deg if self.autopilot == "px4" else None)
        self._yaw.condition_pending = False
        self._after_condition = []
        if self.autopilot == "ardupilot" and self._yaw.mode != "fixed":
            self._yaw = _Yaw("hold")
        self._say("Mission complete" if self.autopilot == "ardupilot" else "Mission finished")

    def _do_item(self, it: Any, seq: int) -> int | None:
        c = it.command
        if c == CONDITION_YAW and self.autopilot == "ardupilot":
            angle, rate, direction, relative = it.param1, it.param2, it.param3, it.param4
            if relative:
                sign = -1.0 if direction < 0 else 1.0
                target = wrap360(self.state.yaw_deg + sign * angle)
            else:
                target = wrap360(angle)
            self._yaw = _Yaw("fixed", target, rate if rate > 0 else None, condition_pending=True,
                             condition_seq=seq)
        elif c == DO_GIMBAL_MANAGER_CONFIGURE and self.gimbal_manager is not None:
            self.gimbal_manager.configure(it.param1, it.param2, PX4GimbalManager.AUTOPILOT)
        elif c == DO_GIMBAL_MANAGER_PITCHYAW and self.gimbal_manager is not None and \
                not self.gimbal_manager.may_point(PX4GimbalManager.AUTOPILOT):
            pass                                 # PX4: "GIMBAL_MANAGER_PITCHYAW ... denied"
        elif c == DO_GIMBAL_MANAGER_PITCHYAW:
            pitch = it.param1 if math.isfinite(it.param1) else self._gimbal_target[0]
            yaw = it.param2 if math.isfinite(it.param2) else self._gimbal_target[1]
            self._gimbal_target = (max(-90.0, min(30.0, pitch)), wrap180(yaw))
            self.gimbal_neutral = False
        elif c == DO_MOUNT_CONTROL:
            if self.gimbal_manager is not None:      # PX4's navigator takes control for it
                self.gimbal_manager.configure(-2, -2, PX4GimbalManager.AUTOPILOT)
            self._gimbal_target = (max(-90.0, min(30.0, it.param1)), wrap180(it.param3))
            self.gimbal_neutral = False
        elif c == DO_CHANGE_SPEED:
            if it.param2 > 0:
                self.speed_mps = float(it.param2)
        elif c == DO_JUMP:
            target, repeat = int(it.param1), int(it.param2)
            done = self._jump_counts.get(seq, 0)
            if 0 <= target < len(self.items) and (repeat < 0 or done < repeat):
                self._jump_counts[seq] = done + 1
                return target
        return None

    def _start_nav(self, it: Any, seq: int) -> None:
        c = it.command
        lim = self.limits
        e, n, alt = self._item_target(it)
        px4 = self.autopilot == "px4"
        yaw_p4 = None
        if px4 and c in (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_TAKEOFF, NAV_LAND) \
                and math.isfinite(it.param4):
            yaw_p4 = wrap360(it.param4)
        if not px4:
            # wp_start: yaw back to the default behaviour; a CONDITION_YAW still being
            # verified re-asserts its fixed heading every step (ModeAuto::verify_yaw).
            if not self._yaw.condition_pending:
                self._yaw = _Yaw("track" if c not in (NAV_TAKEOFF, NAV_LAND) else "hold")
        else:
            self._yaw = _Yaw("track" if c not in (NAV_TAKEOFF, NAV_LAND) else "hold")
        if c == NAV_TAKEOFF:
            if not self.state.landed and self.state.alt_m >= alt - 0.1:
                self._nav = _Nav("goto", self.state.east_m, self.state.north_m, self.state.alt_m,
                                 seq=seq, radius_m=lim.acceptance_radius_m, hold_s=0.0)
            else:
                s = self.state
                self._nav = _Nav("takeoff", s.east_m, s.north_m, max(alt, 1.0), seq=seq,
                                 hold_s=0.0, yaw_deg=yaw_p4)
                s.landed = False
            if yaw_p4 is not None:
                self._yaw = _Yaw("fixed", yaw_p4)
            return
        if c == NAV_RETURN_TO_LAUNCH:
            self._begin_rtl(seq)
            return
        if c == NAV_LAND:
            self._nav = _Nav("land", e, n, 0.0, seq=seq, yaw_deg=yaw_p4)
            return
        radius = lim.acceptance_radius_m
        if px4 and c == NAV_WAYPOINT and it.param2 > 0:
            radius = float(it.param2)
        hold: float | None = 0.0
        if c == NAV_WAYPOINT:
            hold = max(0.0, float(it.param1)) if math.isfinite(it.param1) else 0.0
        elif c == NAV_LOITER_UNLIM:
            hold = None
        elif c in (NAV_LOITER_TIME,):
            hold = max(0.0, float(it.param1))
        if c == NAV_DELAY:
            hold = max(0.0, float(it.param1))
            e, n, alt = self.state.east_m, self.state.north_m, self.state.alt_m
        if self.state.landed and not px4:
            # ArduCopter's AUTO does not leave the ground without a TAKEOFF item (wp_run
            # keeps a landed vehicle on the ground): the mission sits on this item.
            s = self.state
            self._nav = _Nav("ground", s.east_m, s.north_m, 0.0, seq=seq)
            return
        self._nav = _Nav("goto", e, n, alt, seq=seq, radius_m=radius, hold_s=hold,
                         yaw_deg=yaw_p4)
        if self.state.landed:
            # PX4 takes off on its own (to the item altitude) when a mission starts on the
            # ground without a takeoff item.
            self.state.landed = False

    def _begin_rtl(self, seq: int | None) -> None:
        s = self.state
        self._nav = _Nav("rtl", 0.0, 0.0, max(s.alt_m, self.limits.rtl_alt_m), seq=seq,
                         phase="climb")
        self._yaw = _Yaw("hold")

    def _nav_done(self) -> None:
        seq = self._nav.seq
        if seq is not None:
            self._emit("MISSION_ITEM_REACHED", seq)
        if self.mission_active and seq is not None and not self.mission_complete:
            self._start_item(seq + 1)

    # ------------------------------------------------------------------ commands
    _AP_ARMABLE = {"STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "POSHOLD", "BRAKE"}

    def arm(self, refuse: bool = False, by: str = "external command") -> tuple[bool, str]:
        """Arm (``by``: PX4's words for who did, "Armed by <by>")."""
        s = self.state
        if s.armed:
            return True, ""
        if refuse:
            return False, ("PreArm: Hardware safety switch" if self.autopilot == "ardupilot"
                           else "Arming denied: Resolve system health failures first")
        if self.autopilot == "ardupilot" and s.mode not in self._AP_ARMABLE:
            return False, "Arm: Mode not armable"
        reasons = self.arm_reasons()
        if reasons:
            return False, "\n".join(reasons)      # one STATUSTEXT per line
        s.armed = True
        s.landed = s.alt_m <= LANDED_ALT_M
        self._disarm_at = None
        if s.landed:
            self._nav = _Nav("ground", s.east_m, s.north_m, 0.0)
            if self.autopilot == "px4":      # PX4 disarms itself unless it takes off meanwhile
                self._disarm_at = self.time_s + self.limits.disarm_preflight_s
                self._disarm_by = "auto preflight disarming"
        self._say("Arming motors" if self.autopilot == "ardupilot" else f"Armed by {by}")
        if self.mission_active and not self.mission_complete and self.autopilot == "px4":
            self._start_item(max(self.current_seq, self._first_seq()))
        return True, ""

    def disarm(self, force: bool = False) -> tuple[bool, str]:
        s = self.state
        if not s.armed:
            return True, ""
        if not s.landed and not force:
            return False, "Disarm: vehicle is flying"
        self._disarm()
        return True, ""

    def _disarm(self, by: str = "external command") -> None:
        s = self.state
        s.armed = False
        self._disarm_at = None
        self._nav = _Nav("ground", s.east_m, s.north_m, s.alt_m)
        if s.alt_m <= LANDED_ALT_M:
            s.landed = True
        self._say("Disarming motors" if self.autopilot == "ardupilot" else f"Disarmed by {by}")

    def takeoff(self, alt_m: float | None) -> tuple[bool, str]:
        s = self.state
        if not s.armed:
            return False, "Takeoff: not armed"
        if self.autopilot == "ardupilot":
            if s.mode not in ("GUIDED",):
                return False, f"Takeoff: not supported in {s.mode}"
            if not s.landed:
                return False, "Takeoff: already flying"
            target = float(alt_m) if alt_m is not None and math.isfinite(alt_m) else 0.0
            if target <= 0:
                return False, "Takeoff: bad altitude"
        else:
            target = (float(alt_m) - self.home_alt_m if alt_m is not None and
                      math.isfinite(alt_m) else self.limits.takeoff_alt_m)
            target = max(target, 1.0)
            s.mode = "AUTO.TAKEOFF"
            self.mission_active = False
        self._nav = _Nav("takeoff", s.east_m, s.north_m, target)
        self._yaw = _Yaw("hold")
        s.landed = False
        return True, ""

    def mission_start(self, first: int | None = None) -> tuple[bool, str]:
        if not self._has_mission():
            return False, "Mission: no mission"
        auto = "AUTO" if self.autopilot == "ardupilot" else "AUTO.MISSION"
        if self.mission_running and self.state.mode == auto and first is None:
            return True, ""                      # already flying it (a repeated command)
        if not self.ready:
            return False, "Mode change failed: requires position"
        self.state.mode = auto
        start = first if first is not None and 0 < first < len(self.items) else None
        self._start_mission(start)
        return True, ""

    def px4_mission_start(self, first: int | None = None) -> tuple[str, list[str]]:
        """PX4's MAV_CMD_MISSION_START (Commander.cpp): AUTO.MISSION *and arm*. Returns
        ('accepted' | 'denied' | 'rejected', the STATUSTEXTs it sends): denied while there is no
        valid mission (the navigator checks one only once home is set), rejected for now while
        the mode or arming is refused."""
        if not self._has_mission() or not self.readiness.home_set(self.time_s):
            return "denied", ["Mission start denied! No valid mission"]
        if first is not None and not -1 <= first < len(self.items):
            return "denied", []
        if not self.ready:
            # measured: the mode is taken as the intention, arming is refused, then the mode
            return "rejected", ["Arming denied: Resolve system health failures first",
                                "Switching to Mission is currently not available"]
        if self.state.mode != "AUTO.MISSION":
            ok, _ = self.set_mode("AUTO.MISSION")
            if not ok:
                return "rejected", ["Switching to Mission is currently not available"]
        if first is not None and first >= 0:
            self.set_current(first)
        ok, reason = self.arm(by="mission start")
        if not ok:
            return "rejected", reason.splitlines()
        if not self.mission_running:
            self._start_mission()
        return "accepted", []

    def set_mode(self, mode: str) -> tuple[bool, str]:
        """Switch to a profile mode name ('GUIDED', 'AUTO', ... or 'AUTO.MISSION', ...)."""
        s = self.state
        if mode == s.mode:
            return True, ""
        self._after_condition = []
        needs_position = {"GUIDED", "AUTO", "LOITER", "RTL", "LAND", "POSHOLD", "BRAKE",
                          "AUTO.MISSION", "AUTO.LOITER", "AUTO.RTL", "AUTO.TAKEOFF", "POSCTL"}
        # ArduCopter lets a disarmed vehicle enter any mode (the arming checks catch a
        # missing position); armed, a position mode needs one.
        disarmed_ok = self.autopilot == "ardupilot" and not s.armed
        if mode in needs_position and not self.ready and not disarmed_ok:
            return False, f"Mode change to {mode} failed: requires position"
        if self.autopilot == "ardupilot":
            self._mount_to_default()            # ArduCopter: a mode change resets the mount
        elif s.mode == "AUTO.MISSION" and self.gimbal_manager is not None:
            # PX4 MissionBase::on_inactivation: gimbal to neutral, the navigator's control released
            if self.gimbal_manager.may_point(PX4GimbalManager.AUTOPILOT):
                self._mount_to_default()
            self.gimbal_manager.configure(-3, -3, PX4GimbalManager.AUTOPILOT)
        if mode in ("AUTO", "AUTO.MISSION"):
            if not self._has_mission():
                return False, f"Mode change to {mode} failed: no mission"
            s.mode = mode
            self._start_mission()
            return True, ""
        if mode == "OFFBOARD":
            return False, "Offboard: no setpoints"
        s.mode = mode
        if mode in ("RTL", "AUTO.RTL"):
            self.mission_active = False
            if s.armed and not s.landed:
                self._begin_rtl(None)
        elif mode in ("LAND", "AUTO.LAND"):
            self.mission_active = False
            if s.armed and not s.landed:
                self._nav = _Nav("land", s.east_m, s.north_m, 0.0)
        elif mode == "AUTO.TAKEOFF":
            self.mission_active = False
            if s.armed:
                return self.takeoff(None)
        else:                                   # GUIDED, LOITER, STABILIZE, AUTO.LOITER, ...
            self.mission_active = False
            if s.armed and not s.landed:
                self._nav = _Nav("hold", s.east_m, s.north_m, s.alt_m, hold_s=None, reached=True)
                self._yaw = _Yaw("hold")
        return True, ""

    def goto(self, lat_deg: float, lon_deg: float, alt_m: float | None,
             yaw_deg: float | None = None) -> tuple[bool, str]:
        """Guided go-to (DO_REPOSITION / guided MISSION_ITEM); alt above home."""
        s = self.state
        if not s.armed or s.landed:
            return False, "Guided: not flying"
        if self.autopilot == "ardupilot" and s.mode != "GUIDED":
            return False, "Guided: not in GUIDED"
        e, n = self.to_local(lat_deg, lon_deg)
        self.mission_active = False
        self._nav = _Nav("goto", e, n, s.alt_m if alt_m is None else alt_m, hold_s=None,
                         yaw_deg=yaw_deg)
        self._yaw = _Yaw("track")
        if self.autopilot == "px4":
            s.mode = "AUTO.LOITER"
        return True, ""

    def change_alt(self, alt_m: float) -> None:
        """Guided altitude change (ArduPilot's MISSION_ITEM current=3): same target, new altitude
        above home (the caller checks that the vehicle is flying)."""
        self._nav.alt_m = alt_m

    def set_yaw(self, angle_deg: float, rate_dps: float, direction: float, relative: bool
                ) -> tuple[bool, str]:
        """CONDITION_YAW as a command (ArduPilot GUIDED/AUTO)."""
        if self.autopilot != "ardupilot":
            return False, "unsupported"
        if not self.state.armed or self.state.landed:
            return False, "Yaw: not flying"
        target = wrap360(self.state.yaw_deg + (-1 if direction < 0 else 1) * angle_deg) \
            if relative else wrap360(angle_deg)
        self._yaw = _Yaw("fixed", target, rate_dps if rate_dps > 0 else None)
        return True, ""

    def _mount_to_default(self) -> None:
        self._gimbal_target = (0.0, 0.0)
        self.gimbal_neutral = True

    def set_gimbal(self, pitch_deg: float, yaw_deg: float,
                   source: tuple[int, int] | None = None) -> bool:
        """Point the gimbal (a command); PX4 takes it only from the one in primary control of its
        gimbal manager (``source``: the sender's (sysid, compid)). False when refused."""
        if self.gimbal_manager is not None and source is not None and \
                not self.gimbal_manager.may_point(source):
            return False
        pitch = pitch_deg if math.isfinite(pitch_deg) else self._gimbal_target[0]
        yaw = yaw_deg if math.isfinite(yaw_deg) else self._gimbal_target[1]
        self._gimbal_target = (max(-90.0, min(30.0, pitch)), wrap180(yaw))
        self.gimbal_neutral = False
        return True

    # ------------------------------------------------------------------ physics
    def step(self, dt_s: float) -> None:
        """Advance the simulation by dt_s seconds."""
        self.time_s += dt_s
        s = self.state
        if s.armed and not s.landed:
            self.flight_time_s += dt_s
            self._disarm_at = None               # airborne: no auto-disarm pending
        self._step_gimbal(dt_s)
        nav = self._nav
        if not s.armed:
            s.v_east_mps = s.v_north_mps = s.v_up_mps = 0.0
            s.yaw_rate_dps = 0.0
            self._update_globals()
            return
        if nav.kind == "ground":
            s.v_east_mps = s.v_north_mps = s.v_up_mps = 0.0
            self._maybe_auto_disarm()
        elif nav.kind == "takeoff":
            self._move(nav.east_m, nav.north_m, nav.alt_m, dt_s)
            self._turn(dt_s, nav)
            if abs(s.alt_m - nav.alt_m) < 1e-6:
                if self.autopilot == "px4" and s.mode == "AUTO.TAKEOFF":
                    s.mode = "AUTO.LOITER"
                done_seq = nav.seq
                self._nav = _Nav("hold", s.east_m, s.north_m, s.alt_m, seq=done_seq,
                                 hold_s=None, reached=True)
                if done_seq is not None:
                    self._nav_done()
        elif nav.kind in ("goto", "hold"):
            self._move(nav.east_m, nav.north_m, nav.alt_m, dt_s)
            self._turn(dt_s, nav)
            if nav.kind == "goto":
                self._check_reached(nav, dt_s)
        elif nav.kind == "land":
            self._move(nav.east_m, nav.north_m, s.alt_m, dt_s)
            if math.hypot(nav.east_m - s.east_m, nav.north_m - s.north_m) < 0.5:
                self._descend(dt_s)
            self._turn(dt_s, nav)
        elif nav.kind == "rtl":
            self._step_rtl(nav, dt_s)
        self._update_globals()

    def _maybe_auto_disarm(self) -> None:
        if self._disarm_at is not None and self.time_s >= self._disarm_at:
            self._disarm_at = None
            if self.state.landed:
                self._disarm(self._disarm_by)

    def _descend(self, dt_s: float) -> None:
        s = self.state
        s.v_up_mps = -self.limits.land_rate_mps(s.alt_m)
        s.alt_m = max(0.0, s.alt_m - self.limits.land_rate_mps(s.alt_m) * dt_s)
        if s.alt_m <= LANDED_ALT_M:
            s.alt_m = 0.0
            s.v_up_mps = 0.0
            self._touchdown()

    def _touchdown(self) -> None:
        s = self.state
        s.landed = True
        s.v_east_mps = s.v_north_mps = s.v_up_mps = 0.0
        seq = self._nav.seq
        self._nav = _Nav("ground", s.east_m, s.north_m, 0.0)
        if seq is not None:
            self._emit("MISSION_ITEM_REACHED", seq)
        if self.mission_active:
            self.mission_complete = True
        self._say("Landed")
        if self.autopilot == "ardupilot":
            self._disarm()                       # LAND/RTL disarm on touchdown
        else:
            self._disarm_at = self.time_s + self.limits.disarm_after_land_s   # COM_DISARM_LAND
            self._disarm_by = "landing"

    def _step_rtl(self, nav: _Nav, dt_s: float) -> None:
        s = self.state
        if nav.phase == "climb":
            self._move(s.east_m, s.north_m, nav.alt_m, dt_s)
            if abs(s.alt_m - nav.alt_m) < 1e-6:
                nav.phase = "return"
        elif nav.phase == "return":
            self._move(0.0, 0.0, nav.alt_m, dt_s)
            if math.hypot(s.east_m, s.north_m) < 1e-6:
                nav.phase = "descend"
        else:
            s.v_east_mps = s.v_north_mps = 0.0
            self._descend(dt_s)
        self._turn(dt_s, nav)

    def _check_reached(self, nav: _Nav, dt_s: float) -> None:
        s = self.state
        dist = math.hypot(nav.east_m - s.east_m, nav.north_m - s.north_m)
        if not nav.reached:
            if dist <= nav.radius_m and abs(nav.alt_m - s.alt_m) <= 0.5:
                if nav.yaw_deg is not None and self.autopilot == "px4" and \
                        abs(wrap180(nav.yaw_deg - s.yaw_deg)) > PX4_YAW_ACCEPT_DEG:
                    return                         # PX4 waits for the heading
                nav.reached = True
                nav.held_s = 0.0
            return
        nav.held_s += dt_s
        if nav.hold_s is not None and nav.held_s >= nav.hold_s:
            if nav.seq is not None and self.mission_active:
                self._nav_done()
            else:
                nav.kind = "hold"

    def _move(self, te: float, tn: float, talt: float, dt_s: float) -> None:
        s = self.state
        de, dn = te - s.east_m, tn - s.north_m
        d = math.hypot(de, dn)
        step = self.speed_mps * dt_s
        if d <= step:
            s.v_east_mps, s.v_north_mps = de / dt_s, dn / dt_s
            s.east_m, s.north_m = te, tn
        else:
            s.v_east_mps, s.v_north_mps = de / d * self.speed_mps, dn / d * self.speed_mps
            s.east_m += de / d * step
            s.north_m += dn / d * step
        dz = talt - s.alt_m
        rate = self.limits.climb_speed_mps if dz > 0 else self.limits.descent_speed_mps
        zstep = rate * dt_s
        if abs(dz) <= zstep:
            s.v_up_mps = dz / dt_s
            s.alt_m = talt
        else:
            s.v_up_mps = math.copysign(rate, dz)
            s.alt_m += math.copysign(zstep, dz)
        s.alt_m = max(0.0, s.alt_m)

    def _yaw_target(self, nav: _Nav) -> tuple[float | None, float]:
        s, y = self.state, self._yaw
        rate = self.limits.yaw_rate_dps
        remaining = math.hypot(nav.east_m - s.east_m, nav.north_m - s.north_m)
        if y.mode == "fixed" and y.target_deg is not None:
            return y.target_deg, (y.rate_dps or rate)
        if self.autopilot == "px4" and nav.yaw_deg is not None and \
                (remaining < TRACK_YAW_MIN_M or nav.kind in ("takeoff", "land")):
            return nav.yaw_deg, rate
        if y.mode == "track" and remaining >= TRACK_YAW_MIN_M and nav.kind == "goto":
            return wrap360(math.degrees(math.atan2(nav.east_m - s.east_m,
                                                   nav.north_m - s.north_m))), rate
        return None, rate

    def _turn(self, dt_s: float, nav: _Nav) -> None:
        s = self.state
        target, rate = self._yaw_target(nav)
        if target is None:
            s.yaw_rate_dps = 0.0
            return
        diff = wrap180(target - s.yaw_deg)
        step = rate * dt_s
        if abs(diff) <= step:
            s.yaw_rate_dps = diff / dt_s
            s.yaw_deg = wrap360(target)
            if self._yaw.condition_pending and self._yaw.mode == "fixed":
                self._yaw.condition_pending = False    # CONDITION_YAW verified
                self._condition_verified()
        else:
            s.yaw_rate_dps = math.copysign(rate, diff)
            s.yaw_deg = wrap360(s.yaw_deg + math.copysign(step, diff))

    def _step_gimbal(self, dt_s: float) -> None:
        s = self.state
        step = self.limits.gimbal_rate_dps * dt_s
        tp, ty = self._gimbal_target
        dp = tp - s.gimbal_pitch_deg
        s.gimbal_pitch_deg = tp if abs(dp) <= step else s.gimbal_pitch_deg + math.copysign(step, dp)
        dy = wrap180(ty - s.gimbal_yaw_deg)
        s.gimbal_yaw_deg = ty if abs(dy) <= step else wrap180(s.gimbal_yaw_deg +
                                                              math.copysign(step, dy))

    def _update_globals(self) -> None:
        s = self.state
        s.lat_deg, s.lon_deg = self.to_global(s.east_m, s.north_m)
