"""Flying one vehicle to its planned pose, as a step machine fed messages and a clock.

Like ``missionplan.vehicles.transfer``, a ``Flyer`` has no socket and no clock of its own: the driver
(``missionplan.vehicles.driver``) feeds it the frames of its sysid with ``handle(msg_name, fields)``
and the passing of time with ``tick()``; it reads time from an injected ``now()`` (wall
seconds) and talks through an injected ``send(msg_name, fields)``. Tests drive it with a fake
clock and hand-made messages.

The way through, per vehicle::

    wait_heartbeat -> ready_wait -> (ArduPilot) GUIDED -> arm -> takeoff (GUIDED) -> AUTO
                                    (PX4)       MISSION_START (arms)
                   -> flying -> arrived

* **Readiness.** A real autopilot refuses to arm until its EKF has a GPS position (ArduCopter
  SITL: about 45 s of vehicle time after boot). The flyer tries GUIDED / arming every
  ``arm_retry_s`` while the autopilot refuses, and shows what it is waiting for in the
  autopilot's own words: the latest ``PreArm:`` / ``Arm:`` STATUSTEXT (PX4: ``Arming denied``
  / ``Mission start denied`` with the ``Preflight Fail`` text sent with it), the GPS fix from
  GPS_RAW_INT, the EKF state from EKF_STATUS_REPORT and the pre-arm health bit of SYS_STATUS,
  where sent, and, for a mission in a terrain-relative frame, the vehicle's TERRAIN_REPORT: it
  arms only once nothing is pending (the terrain server, ``missionplan.vehicles.terrain_server``,
  fills it). Before a home is reported no arm is tried: the autopilot is asked to run its pre-arm
  checks (MAV_CMD_RUN_PREARM_CHECKS) and the texts of its latest answer are the reason. It gives
  up after ``ready_timeout_s`` of
  *vehicle* time (from the ``time_boot_ms`` of its telemetry; wall time where none is sent)
  and the error quotes the autopilot's last reason.
* **Home check.** Before arming, the vehicle's own home (HOME_POSITION, asked for with
  REQUEST_MESSAGE while it has not come) must be within ``home_tolerance_m`` of the plan's home
  (altitudes are relative to home, and the poses were planned from it): a vehicle beyond it
  fails alone, unarmed, with both positions and the distance; one that never reports a home
  is not ready. ``home_tolerance_m`` None: not checked. For a mission over a DEM (terrain-relative
  or AMSL items) its home altitude must also be within ``home_alt_tolerance_m`` of the plan's
  (the ground's at home): measured on ArduCopter, a home 604 m below the served terrain made the
  vehicle believe itself 604 m under the ground.
* **ArduCopter sequence** (measured on ArduCopter 4.7 SITL): GUIDED, arm, NAV_TAKEOFF in
  GUIDED straight after the arm is accepted (an armed copter left on the ground disarms
  itself), then AUTO, which runs the mission from its takeoff item. A vehicle that disarms
  before it is airborne goes back to waiting for readiness.
* **PX4 sequence** (PX4 v1.16 ``Commander.cpp``): MAV_CMD_MISSION_START switches to
  AUTO.MISSION *and arms*, through the same arming checks as an arm command. It is DENIED while
  the navigator has no valid mission (it checks an uploaded mission only once home is set:
  "Mission start denied! No valid mission") and TEMPORARILY_REJECTED while arming is refused;
  both mean "not yet" and the start is sent again every ``arm_retry_s`` of vehicle time, as an
  arm is while ArduCopter refuses. One command that arms and starts leaves no armed-on-the-
  ground gap for PX4's own disarm (COM_DISARM_PRFLT, 10 s of *its* clock: half a second of wall
  time at speed-up 20).
* **Arrival** is the pose held: within ``arrive_radius_m`` horizontally, ``arrive_alt_m``
  vertically, ``arrive_heading_deg`` of heading and, when the vehicle reports its gimbal
  (GIMBAL_DEVICE_ATTITUDE_STATUS), ``arrive_gimbal_deg`` of the planned pitch, for
  ``hold_window_s`` of vehicle time. A vehicle that reports no gimbal within
  ``gimbal_grace_s`` of holding its pose arrives with the note "no gimbal telemetry": the
  pitch is not claimed.
* **Failures** (one line naming the vehicle): refused to become ready (with the reason), mode
  or arm refused for good, disarmed in flight, nothing heard for ``link_timeout_s``, or the
  pose not held within ``timeout_s`` of arming.

Conventions: yaw in degrees clockwise from north, [0, 360) (ATTITUDE.yaw is radians, -pi..pi);
gimbal pitch in degrees, negative down (the quaternion of GIMBAL_DEVICE_ATTITUDE_STATUS,
ZYX Euler angles); altitude relative to home (GLOBAL_POSITION_INT.relative_alt, mm).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from ..geo import horizontal_distance_m
from ..types import EventSink, Mission, NullSink, VehiclePose
from .mavlink_names import MAV_RESULT

__all__ = ["FlightSettings", "FlightResult", "FlightStep", "Flyer", "VehicleNow", "StatusTextChunks",
           "format_vehicle_now", "angle_error_deg", "command_long", "gimbal_pitch_from_quaternion_deg",
           "mode_name", "is_rtl_mode"]

# MAVLink numbers (common.xml / ardupilotmega.xml). This module needs no pymavlink: it is a
# pure state machine, and a test checks these against the dialect.
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_RUN_PREARM_CHECKS = 401
MSG_ID_HOME_POSITION = 242
MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
TERRAIN_FRAMES = (10, 11)           # MAV_FRAME_GLOBAL_TERRAIN_ALT(_INT)
AMSL_FRAMES = (0, 5)                # MAV_FRAME_GLOBAL(_INT)
MAV_CMD_NAV_LOITER_UNLIM = 17
_LOITER_COMMANDS = (MAV_CMD_NAV_LOITER_UNLIM, 19)          # and NAV_LOITER_TIME
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
GPS_FIX_TYPE_3D_FIX = 3
EKF_POS_HORIZ_ABS = 16
EKF_PRED_POS_HORIZ_ABS = 512
RESULT_NOT_NOW = (1, 2, 4)          # the autopilot may accept later: keep waiting
COPTER_MODE_AUTO = 3
COPTER_MODE_GUIDED = 4
COPTER_MODES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND"}
COPTER_MODE_RTL = 6
PX4_MAIN_MODE_AUTO, PX4_AUTO_RTL = 4, 5          # PX4 custom_mode: main mode byte 2, sub mode byte 3
AIRBORNE_M = 1.0                                  # above home by more: in the air


class FlightStep(enum.Enum):
    """Where a ``Flyer`` is on its way (``FlightResult.state`` is the value it ended in)."""

    WAIT_HEARTBEAT = "wait_heartbeat"      # nothing heard from the vehicle yet
    READY_WAIT = "ready_wait"              # asking to arm every arm_retry_s while it refuses
    GUIDED = "guided"                      # ArduPilot: GUIDED asked, waiting for the ACK
    ARMING = "arming"                      # arm asked, waiting for the ACK
    TAKEOFF = "takeoff"                    # ArduPilot: NAV_TAKEOFF in GUIDED asked
    AUTO = "auto"                          # ArduPilot: AUTO asked (runs the mission)
    STARTING = "starting"                  # PX4: MISSION_START asked
    FLYING = "flying"                      # the mission runs: checking arrival
    ARRIVED = "arrived"                    # the pose held (done, ok)
    FAILED = "failed"                      # done, not ok


# the steps of a vehicle armed and taking off or flying
_AIRBORNE_STEPS = (FlightStep.TAKEOFF, FlightStep.AUTO, FlightStep.STARTING, FlightStep.FLYING, FlightStep.ARRIVED)

# after arming, a refusal of these is final: (command, state) -> what was refused
_AFTER_ARMING = {(MAV_CMD_NAV_TAKEOFF, FlightStep.TAKEOFF): "takeoff",
                 (MAV_CMD_DO_SET_MODE, FlightStep.AUTO): "AUTO mode",
                 (MAV_CMD_MISSION_START, FlightStep.STARTING): "mission start"}


# message ids asked for with SET_MESSAGE_INTERVAL, and at what rate (Hz of the vehicle's clock:
# a SITL sped up 20 times sends 20 times as many a wall second). Ten samples within the 1 s
# hold window judge an arrival; more only loads a ground station that must answer PX4's
# mission requests within 5 s of PX4's clock.
TELEMETRY_RATES_HZ = {
    33: 10.0,    # GLOBAL_POSITION_INT
    30: 10.0,    # ATTITUDE
    285: 5.0,    # GIMBAL_DEVICE_ATTITUDE_STATUS
    42: 1.0,     # MISSION_CURRENT
    1: 1.0,      # SYS_STATUS
    24: 1.0,     # GPS_RAW_INT
    193: 1.0,    # EKF_STATUS_REPORT (ArduPilot)
    242: 0.5,    # HOME_POSITION (the home check before arming)
}
MIN_RETRY_WALL_S = 0.2
_READY_PREFIXES = ("PreArm:", "Arm:", "Preflight Fail", "Arming denied", "Preflight", "Mode change",
                   "Mission start denied", "Switching to")
_DETAIL_PREFIX = "Preflight Fail"   # PX4 sends these before the one-line refusal


class StatusTextChunks:
    """One vehicle's STATUSTEXTs put back together. A text longer than the 50 characters of one
    message comes in chunks that share an ``id``, ``chunk_seq`` 0, 1, ... (MAVLink 2; PX4:
    "Arming denied: Resolve system health failures firs" + "t"); a chunk shorter than 50 ends it.
    ``add(fields)`` returns (the whole text so far, True when it continues the previous chunk).
    PX4's trailing tab (its events marker) and runs of blanks are dropped."""

    _CHUNK = 50

    def __init__(self) -> None:
        self._id: Any = None
        self._seq = -1
        self._open = False
        self._text = ""

    def add(self, fields: Mapping[str, Any]) -> tuple[str, bool]:
        chunk = str(fields.get("text", "")).split("\x00")[0]
        mid, seq = fields.get("id"), fields.get("chunk_seq")
        more = (self._open and mid is not None and mid == self._id and seq is not None
                and int(seq) == self._seq + 1)
        self._text = self._text + chunk if more else chunk
        self._id, self._seq = mid, int(seq or 0)
        self._open = len(chunk) >= self._CHUNK
        return " ".join(self._text.split()), more


def command_long(sysid: int, command: int, *params: float) -> dict[str, Any]:
    """COMMAND_LONG fields for the vehicle's autopilot (component 1), the params given first
    and 0 after them."""
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    return dict(target_system=sysid, target_component=1, command=command, confirmation=0,
                param1=p[0], param2=p[1], param3=p[2], param4=p[3], param5=p[4], param6=p[5], param7=p[6])


def angle_error_deg(a_deg: float, b_deg: float) -> float:
    """Signed smallest difference a - b in (-180, 180]."""
    d = (a_deg - b_deg + 180.0) % 360.0 - 180.0
    return 180.0 if d == -180.0 else d


def gimbal_pitch_from_quaternion_deg(q: tuple[float, float, float, float] | list[float]) -> float | None:
    """Pitch (deg, negative down) of a [w, x, y, z] attitude quaternion; None if it is not a rotation."""
    try:
        w, x, y, z = (float(v) for v in q)
    except (TypeError, ValueError):
        return None
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-6:
        return None
    w, x, y, z = w / n, x / n, y / n, z / n
    return math.degrees(math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x)))))


@dataclass(frozen=True)
class FlightSettings:
    timeout_s: float = 300.0          # wall s from arming to holding the pose
    ready_timeout_s: float = 120.0    # vehicle s to wait for the autopilot to accept arming
    arrive_radius_m: float = 1.0
    arrive_alt_m: float = 1.0
    arrive_heading_deg: float = 2.0
    arrive_gimbal_deg: float = 2.0
    hold_window_s: float = 1.0        # vehicle s within tolerance
    gimbal_grace_s: float = 3.0       # vehicle s to wait for gimbal telemetry once the pose holds
    arm_retry_s: float = 2.0          # vehicle s between GUIDED / arm attempts while refused
    command_timeout_s: float = 1.5    # wall s without a COMMAND_ACK before a command is re-sent
    link_timeout_s: float = 5.0       # wall s of silence = lost link
    rearm_attempts: int = 3           # times a vehicle may disarm on the ground and be re-armed
    home_tolerance_m: float | None = 50.0   # reported home vs the plan's home; None: not checked
    home_alt_tolerance_m: float | None = 10.0   # ... its altitude, for missions over a DEM


@dataclass(frozen=True)
class FlightResult:
    vehicle: str
    sysid: int
    ok: bool
    state: str                        # 'arrived' or the state it failed in
    position_error_m: float | None = None
    alt_error_m: float | None = None
    heading_error_deg: float | None = None
    gimbal_pitch_deg: float | None = None     # as the vehicle reported it
    gimbal_error_deg: float | None = None     # reported - planned
    elapsed_s: float = 0.0
    ready_after_s: float | None = None        # vehicle s waited for readiness
    error: str | None = None
    note: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class _Telemetry:
    armed: bool = False
    custom_mode: int | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    rel_alt_m: float | None = None
    yaw_deg: float | None = None
    gimbal_pitch_deg: float | None = None
    mission_seq: int | None = None
    ground_speed_mps: float | None = None
    boot_s: float | None = None               # vehicle clock, from time_boot_ms
    prearm_text: str | None = None            # the latest PreArm:/Arm: STATUSTEXT
    prearm_burst: list[str] = field(default_factory=list)   # the texts since the last check request
    prearm_last_burst: list[str] = field(default_factory=list)  # those of the request before
    detail_text: str | None = None            # the latest PX4 "Preflight Fail: ..." STATUSTEXT
    gps: str | None = None
    ekf: str | None = None
    prearm_ok: bool | None = None             # SYS_STATUS pre-arm health bit, where sent
    terrain: tuple[int, int] | None = None    # TERRAIN_REPORT (pending, loaded)
    home_lat_deg: float | None = None         # HOME_POSITION, as the vehicle reported it
    home_lon_deg: float | None = None
    home_alt_m: float | None = None           # its altitude, AMSL


Send = Callable[[str, dict[str, Any]], None]
Now = Callable[[], float]


@dataclass
class Flyer:
    """One vehicle's flight to its pose (see the module doc). ``done`` once ``result`` is set."""

    pose: VehiclePose
    mission: Mission
    now: Now
    send: Send
    settings: FlightSettings = field(default_factory=FlightSettings)
    sink: EventSink = field(default_factory=NullSink)
    progress: Callable[[Any, str], None] | None = None
    progress_key: Any = None          # what progress hears as the vehicle: its sysid when None
    on_position: Callable[[int, float, float, float], None] | None = None
    #: the fleet's take-off together (``vehicles.fleetwatch.DepartureGate``): a ready vehicle arms
    #: only once ``gate.may_go(self)`` says so; None: as soon as it is ready
    gate: Any = None
    state: FlightStep = FlightStep.WAIT_HEARTBEAT
    autopilot: str | None = None
    result: FlightResult | None = None
    t: _Telemetry = field(default_factory=_Telemetry)

    def __post_init__(self) -> None:
        t0 = self.now()
        self._started = t0
        self._last_heard = t0
        self._sent_at = -math.inf          # when the pending command was sent
        self._pending: int | None = None   # command waiting for its COMMAND_ACK
        self._pending_params: tuple = ()
        self._last_try = -math.inf         # last GUIDED/arm attempt (ready_wait), wall s
        self._last_try_vehicle = -math.inf # the same, vehicle s
        self._ready_since_wall = None
        self._ready_since_boot = None
        self._ready_after_s = None
        self._armed_at = None
        self._rearms = 0
        self._hold_since = None            # vehicle/wall time the pose started to hold
        self._pose_held_at = None          # errors when the hold window was first met
        self._held_errors = None
        self._last_status = ""
        self._last_ready_reason = None
        self._prearm_asked = False                   # MAV_CMD_RUN_PREARM_CHECKS sent
        self._gate_passed = False                    # the fleet's departure gate let it go
        self._gate_reached_s: float | None = None     # ready wait when it reached the gate
        self._gate_held_s = 0.0                      # ready wait spent at the gate
        self._gimbal_planned = self._planned_gimbal_pitch()
        self._texts = StatusTextChunks()

    # ------------------------------------------------------------------ basics
    @property
    def sysid(self) -> int:
        return self.pose.sysid

    @property
    def done(self) -> bool:
        return self.result is not None

    def deadline(self) -> float:
        """The next time ``tick`` has work to do (the driver never sleeps past it)."""
        return self.now() + 0.05

    def _planned_gimbal_pitch(self) -> float | None:
        for it in self.mission.items:
            if it.command == MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
                return float(it.param1)
        return None

    def _vehicle_now(self) -> float:
        """Vehicle seconds where the vehicle sends its clock, else wall seconds."""
        return self.t.boot_s if self.t.boot_s is not None else self.now()

    def say(self, text: str) -> None:
        if text == self._last_status:
            return
        self._last_status = text
        self.sink.event("flight_status", {"vehicle": self.pose.name, "sysid": self.sysid,
                                          "state": self.state.value, "text": text})
        if self.progress is not None:
            try:
                self.progress(self.sysid if self.progress_key is None else self.progress_key, text)
            except Exception:  # noqa: BLE001 - a display must never stop a flight
                pass

    def _command(self, command: int, *params: float) -> None:
        self.send("COMMAND_LONG", command_long(self.sysid, command, *params))
        self._pending = command
        self._pending_params = tuple(params)
        self._sent_at = self.now()

    def _request_telemetry(self) -> None:
        for msg_id, hz in TELEMETRY_RATES_HZ.items():
            self.send("COMMAND_LONG", command_long(self.sysid, MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz))

    def errors(self) -> tuple[float | None, float | None, float | None, float | None]:
        """(horizontal m, altitude m, heading deg, gimbal pitch deg) off the plan, now."""
        pos = alt = hdg = gim = None
        if self.t.lat_deg is not None:
            pos = horizontal_distance_m(self.t.lat_deg, self.t.lon_deg, self.pose.lat_deg, self.pose.lon_deg)
            alt = (self.t.rel_alt_m or 0.0) - self.pose.alt_m
        if self.t.yaw_deg is not None:
            hdg = angle_error_deg(self.t.yaw_deg, self.pose.yaw_deg)
        if self.t.gimbal_pitch_deg is not None and self._gimbal_planned is not None:
            gim = self.t.gimbal_pitch_deg - self._gimbal_planned
        return pos, alt, hdg, gim

    def _finish(self, ok: bool, error: str | None = None, *, at=None, note: str | None = None) -> None:
        if self.result is not None:
            return
        pos, alt, hdg, gim = at if at is not None else self.errors()
        if not ok and self._armed_at is None:
            pos = alt = hdg = gim = None        # never armed: it has no pose error (nor a fix, maybe)
        state = (FlightStep.ARRIVED if ok else self.state).value
        self.result = FlightResult(
            vehicle=self.pose.name, sysid=self.sysid, ok=ok, state=state, position_error_m=pos,
            alt_error_m=alt, heading_error_deg=hdg,
            gimbal_pitch_deg=(self._gimbal_planned + gim) if gim is not None else None,
            gimbal_error_deg=gim, elapsed_s=self.now() - self._started, ready_after_s=self._ready_after_s,
            error=None if ok else " ".join(str(error).split()), note=note)
        self.state = FlightStep.ARRIVED if ok else FlightStep.FAILED
        self.sink.event("flight_result", self.result.to_dict())

    def now_state(self) -> "VehicleNow":
        """Where this vehicle is now, as far as its telemetry says (for an interrupted run)."""
        t = self.t
        # armed as its HEARTBEAT said, or as its ACK said since (a HEARTBEAT may not have come yet)
        armed = t.armed or (self._armed_at is not None and self.state in _AIRBORNE_STEPS)
        return VehicleNow(self.pose.name, self.sysid, self.state.value, armed, t.rel_alt_m,
                          mode_name(self.autopilot, t.custom_mode), self.autopilot or self.mission.autopilot)

    def fail(self, message: str) -> None:
        """End this flight as failed (the driver's link broke, or the run was interrupted)."""
        self._finish(False, f"{self.pose.name} sysid {self.sysid}: {message}")

    # ------------------------------------------------------------------ messages
    def handle(self, msg_name: str, f: Mapping[str, Any]) -> None:
        if self.done:
            return
        self._last_heard = self.now()
        t = self.t
        if "time_boot_ms" in f:
            try:
                boot_s = float(f["time_boot_ms"]) / 1000.0
            except (KeyError, TypeError, ValueError):
                boot_s = None
            if boot_s is not None and t.boot_s is None:
                # vehicle time from now on: what was timed on the wall clock starts again
                self._last_try_vehicle = -math.inf
                self._hold_since = None
            if boot_s is not None and (t.boot_s is None or boot_s >= t.boot_s):
                t.boot_s = boot_s
        if msg_name == "HEARTBEAT":
            t.armed = bool(int(f.get("base_mode", 0)) & MAV_MODE_FLAG_SAFETY_ARMED)
            t.custom_mode = f.get("custom_mode")
            if self.state == FlightStep.WAIT_HEARTBEAT:
                ap = {MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", MAV_AUTOPILOT_PX4: "px4"}.get(f.get("autopilot"))
                self.autopilot = ap or self.mission.autopilot
                self._request_telemetry()
                self._enter_ready_wait()
            elif self.state in (FlightStep.TAKEOFF, FlightStep.AUTO, FlightStep.FLYING) and not t.armed:
                self._disarmed()
        elif msg_name == "GLOBAL_POSITION_INT":
            t.lat_deg, t.lon_deg = f["lat"] / 1e7, f["lon"] / 1e7
            t.rel_alt_m = f["relative_alt"] / 1000.0
            if "vx" in f and "vy" in f:
                t.ground_speed_mps = math.hypot(f["vx"], f["vy"]) / 100.0
            if f.get("hdg", 65535) != 65535 and t.yaw_deg is None:
                t.yaw_deg = f["hdg"] / 100.0
            if self.on_position is not None:
                self.on_position(self.sysid, t.lat_deg, t.lon_deg, t.rel_alt_m)
        elif msg_name == "ATTITUDE":
            t.yaw_deg = math.degrees(f["yaw"]) % 360.0
        elif msg_name == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            pitch = gimbal_pitch_from_quaternion_deg(f.get("q", ()))
            if pitch is not None:
                t.gimbal_pitch_deg = pitch
        elif msg_name == "MISSION_CURRENT":
            t.mission_seq = f.get("seq")
        elif msg_name == "STATUSTEXT":
            text, _ = self._texts.add(f)
            if text.startswith(_READY_PREFIXES):
                t.prearm_text = text
                if text not in t.prearm_burst:
                    t.prearm_burst.append(text)
                if text.startswith(_DETAIL_PREFIX):
                    t.detail_text = text
        elif msg_name == "GPS_RAW_INT":
            fix, sats = int(f.get("fix_type", 0)), int(f.get("satellites_visible", 255))
            names = {0: "no GPS", 1: "no fix", 2: "2D fix", 3: "3D fix", 4: "DGPS", 5: "RTK float",
                     6: "RTK fixed"}
            t.gps = f"GPS {names.get(fix, f'fix type {fix}')}" + (f", {sats} satellites" if sats != 255 else "")
        elif msg_name == "EKF_STATUS_REPORT":
            flags = int(f.get("flags", 0))
            t.ekf = ("EKF has a position" if flags & (EKF_POS_HORIZ_ABS | EKF_PRED_POS_HORIZ_ABS)
                     else "EKF has no absolute position yet")
        elif msg_name == "SYS_STATUS":
            bit = MAV_SYS_STATUS_PREARM_CHECK
            if int(f.get("onboard_control_sensors_present", 0)) & bit:
                t.prearm_ok = bool(int(f.get("onboard_control_sensors_health", 0)) & bit)
        elif msg_name == "HOME_POSITION":
            try:
                t.home_lat_deg, t.home_lon_deg = float(f["latitude"]) / 1e7, float(f["longitude"]) / 1e7
                t.home_alt_m = float(f["altitude"]) / 1000.0 if "altitude" in f else None
            except (KeyError, TypeError, ValueError):
                return
            if self.state in (FlightStep.WAIT_HEARTBEAT, FlightStep.READY_WAIT, FlightStep.GUIDED,
                              FlightStep.ARMING):
                self._check_home()
        elif msg_name == "COMMAND_ACK":
            self._on_ack(int(f.get("command", -1)), int(f.get("result", -1)))
        elif msg_name == "TERRAIN_REPORT":
            t.terrain = (int(f.get("pending", 0)), int(f.get("loaded", 0)))

    def _home_checked(self) -> bool:
        return self.settings.home_tolerance_m is None or self.t.home_lat_deg is not None

    def _check_home(self) -> None:
        """Refuse a vehicle whose reported home is beyond the tolerance from the plan's home
        (altitudes are relative to home, and the poses were planned from the plan's home)."""
        tol = self.settings.home_tolerance_m
        if tol is None or self.t.home_lat_deg is None:
            return
        m = self.mission
        d = horizontal_distance_m(self.t.home_lat_deg, self.t.home_lon_deg, m.home_lat_deg, m.home_lon_deg)
        if d > tol:
            self._finish(False, f"{self.pose.name} sysid {self.sysid}: its home "
                                f"{self.t.home_lat_deg:.7f},{self.t.home_lon_deg:.7f} is {d:,.0f} m from the "
                                f"plan's home {m.home_lat_deg:.7f},{m.home_lon_deg:.7f} (tolerance {tol:g} m): "
                                "not armed")
            return
        # over a DEM (terrain-relative or AMSL items) the home's altitude must be the ground's too
        atol = self.settings.home_alt_tolerance_m
        if atol is not None and self.t.home_alt_m is not None and any(
                it.frame in TERRAIN_FRAMES + AMSL_FRAMES and it.seq > 0 for it in m.items):
            dz = self.t.home_alt_m - m.home_alt_m
            if abs(dz) > atol:
                self._finish(False, f"{self.pose.name} sysid {self.sysid}: its home altitude "
                                    f"{self.t.home_alt_m:.1f} m AMSL is {dz:+.1f} m off the plan's home ground "
                                    f"{m.home_alt_m:.1f} m AMSL (tolerance {atol:g} m): its terrain-relative and "
                                    "AMSL altitudes would be off by that much; not armed")

    def _ready_reason(self) -> str:
        """What the vehicle is waiting for, in its own words where it said any."""
        parts = []
        if not self._home_checked():
            parts.append("no home position reported yet (HOME_POSITION)")
        if self._prearm_asked:
            parts.extend(self.t.prearm_burst or self.t.prearm_last_burst)
        elif self.t.prearm_text:
            detail = self.t.detail_text
            parts.append(self.t.prearm_text if detail in (None, self.t.prearm_text)
                         else f"{self.t.prearm_text} ({detail})")
        elif self.t.prearm_ok is False:
            parts.append("pre-arm checks failing")
        for extra in (self.t.gps, self.t.ekf):
            if extra:
                parts.append(extra)
        if self._needs_terrain() and not self._terrain_ready():
            parts.append("terrain: no TERRAIN_REPORT yet" if self.t.terrain is None else
                         f"terrain: {self.t.terrain[0]} blocks pending, {self.t.terrain[1]} loaded")
        if not parts:
            return ("asking to arm" if self._last_ready_reason is None
                    else f"{self._last_ready_reason}, no reason given by the autopilot")
        return "; ".join(parts)

    def _needs_terrain(self) -> bool:
        """The mission flies terrain-relative items: the vehicle must hold its terrain first."""
        return self.autopilot == "ardupilot" and any(it.frame in TERRAIN_FRAMES for it in self.mission.items)

    def _terrain_ready(self) -> bool:
        return self.t.terrain is not None and self.t.terrain[0] == 0 and self.t.terrain[1] > 0

    def _enter_ready_wait(self) -> None:
        self.state = FlightStep.READY_WAIT
        self._pending = None
        self._last_try = -math.inf
        self._last_try_vehicle = -math.inf
        if self._ready_since_wall is None:
            self._ready_since_wall = self.now()

    def _ready_elapsed_s(self) -> float:
        """Vehicle seconds spent waiting for readiness (wall seconds without a vehicle clock)."""
        if self.t.boot_s is not None:
            if self._ready_since_boot is None:
                self._ready_since_boot = self.t.boot_s
            return self.t.boot_s - self._ready_since_boot
        return self.now() - self._ready_since_wall

    def _refused(self, what: str, result: int) -> None:
        text = MAV_RESULT.get(result, str(result))
        self._pending = None
        if result in RESULT_NOT_NOW:
            self.state = FlightStep.READY_WAIT
            self._last_ready_reason = f"{what} {text}"
            return
        self._finish(False, f"{self.pose.name} sysid {self.sysid}: {what} {text} ({self._ready_reason()})")

    def _on_ack(self, command: int, result: int) -> None:
        if command != self._pending:
            return
        if command == MAV_CMD_DO_SET_MODE and self.state == FlightStep.GUIDED:
            if result == 0:
                self._arm()
            else:
                self._refused("GUIDED mode", result)
        elif command in (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_MISSION_START) and self.state == FlightStep.ARMING:
            if result == 0:
                self._on_armed()
            else:
                self._refused("arming" if command == MAV_CMD_COMPONENT_ARM_DISARM else "mission start",
                              result)
        elif result != 0 and (command, self.state) in _AFTER_ARMING:
            self._finish(False, f"{self.pose.name} sysid {self.sysid}: {_AFTER_ARMING[command, self.state]} "
                                f"{MAV_RESULT.get(result, result)}")
        elif command == MAV_CMD_NAV_TAKEOFF and self.state == FlightStep.TAKEOFF:
            self.state = FlightStep.AUTO
            self.say("taking off; starting the mission (AUTO)")
            self._command(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODE_AUTO)
        elif (command, self.state) in ((MAV_CMD_DO_SET_MODE, FlightStep.AUTO),
                                       (MAV_CMD_MISSION_START, FlightStep.STARTING)):
            self._start_flying()

    def _arm(self) -> None:
        self.state = FlightStep.ARMING
        if self.autopilot == "px4":
            self._command(MAV_CMD_MISSION_START, 0.0, 0.0)      # arms too (see the module doc)
        else:
            self._command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def _on_armed(self) -> None:
        if self._ready_after_s is None:
            self._ready_after_s = self._ready_elapsed_s()
        self._armed_at = self.now() if self._armed_at is None else self._armed_at
        if self.autopilot == "ardupilot":
            self.state = FlightStep.TAKEOFF
            self.say(f"armed after {self._ready_after_s:.0f} s; taking off (GUIDED)")
            self._command(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, self._takeoff_alt_m())
        elif self.autopilot == "px4":
            self.say(f"armed after {self._ready_after_s:.0f} s by the mission start")
            self._start_flying()
        else:
            self.state = FlightStep.STARTING
            self.say(f"armed after {self._ready_after_s:.0f} s; starting the mission")
            self._command(MAV_CMD_MISSION_START, 0.0, 0.0)

    def _takeoff_alt_m(self) -> float:
        for it in self.mission.items:
            if it.command == MAV_CMD_NAV_TAKEOFF:
                return float(it.z)
        return float(self.pose.alt_m)

    def _start_flying(self) -> None:
        self.state = FlightStep.FLYING
        self._pending = None
        self.say("mission started")

    def _disarmed(self) -> None:
        airborne = (self.t.rel_alt_m or 0.0) > 1.0
        if self.state == FlightStep.FLYING and airborne:
            self._finish(False, f"{self.pose.name} sysid {self.sysid}: disarmed in flight "
                                f"({self._ready_reason()})")
        elif self._rearms < self.settings.rearm_attempts:
            self._rearms += 1
            self.say("disarmed on the ground before taking off; arming again")
            self._enter_ready_wait()
        else:
            self._finish(False, f"{self.pose.name} sysid {self.sysid}: disarmed on the ground "
                                f"{self._rearms} times before taking off")

    # ------------------------------------------------------------------ clock
    def tick(self) -> None:
        if self.done:
            return
        now = self.now()
        s = self.settings
        if now - self._last_heard > s.link_timeout_s:
            self._finish(False, f"{self.pose.name} sysid {self.sysid}: lost link (nothing heard for "
                                f"{s.link_timeout_s:g} s, state {self.state.value})")
            return
        if self.state == FlightStep.WAIT_HEARTBEAT:
            return
        if self.state in (FlightStep.READY_WAIT, FlightStep.GUIDED, FlightStep.ARMING):
            self._tick_ready(now)
            return
        if self._pending is not None and now - self._sent_at > s.command_timeout_s:
            self._command(self._pending, *self._pending_params)     # no COMMAND_ACK: again
        if self._armed_at is not None and now - self._armed_at > s.timeout_s:
            self._finish(False, f"{self.pose.name} sysid {self.sysid}: did not hold its pose within "
                                f"{s.timeout_s:g} s of arming (state {self.state.value})")
            return
        if self.state == FlightStep.FLYING:
            self._check_arrival()

    def _tick_ready(self, now: float) -> None:
        s = self.settings
        waited = self._ready_elapsed_s()
        # a vehicle ready and waiting for the fleet's departure is not itself late: the time at
        # the gate does not count towards its ready timeout (the others' own timeouts bound it)
        at_gate = (self.gate is not None and not self._gate_passed and self._home_checked()
                   and self.t.prearm_ok is not False)
        if at_gate and self._gate_reached_s is None:
            self._gate_reached_s = waited
        if waited - self._gate_held_s > s.ready_timeout_s and not at_gate:
            self._finish(False, f"{self.pose.name} sysid {self.sysid}: not ready to arm after "
                                f"{s.ready_timeout_s:g} s: {self._ready_reason()}")
            return
        if self._pending is not None and now - self._sent_at <= s.command_timeout_s:
            return                                   # waiting for an ACK
        if at_gate:
            if not self.gate.may_go(self):
                self.say("ready; waiting for the fleet to take off together")
                return
            self._gate_passed = True                 # the fleet goes: try at once
            self._gate_held_s = waited - (waited if self._gate_reached_s is None else self._gate_reached_s)
            self._last_try = self._last_try_vehicle = -math.inf
        # one attempt per arm_retry_s of vehicle time (a sped-up vehicle is asked as often in its
        # own time as a real one), never more than every MIN_RETRY_WALL_S of wall time
        vnow = self._vehicle_now()
        if vnow - self._last_try_vehicle < s.arm_retry_s or now - self._last_try < MIN_RETRY_WALL_S:
            return
        self._last_try, self._last_try_vehicle = now, vnow
        if waited > 0 or self._last_ready_reason:
            self.say(f"waiting to be ready ({waited:.0f} s): {self._ready_reason()}")
        if not self._home_checked():
            # the home is checked before arming: ask for it (no ACK awaited; it comes, or not)
            self.send("COMMAND_LONG", command_long(self.sysid, MAV_CMD_REQUEST_MESSAGE, MSG_ID_HOME_POSITION))
            # no arm attempt before a home: ask the autopilot to run its pre-arm checks instead,
            # so its reasons arrive now rather than only every 30 s (each request starts a new burst)
            self.t.prearm_last_burst, self.t.prearm_burst = self.t.prearm_burst, []
            self._prearm_asked = True
            self.send("COMMAND_LONG", command_long(self.sysid, MAV_CMD_RUN_PREARM_CHECKS))
            return
        if self._needs_terrain() and not self._terrain_ready():
            return                                   # the terrain server fills it (the reason says so)
        if self.autopilot == "ardupilot" and self.t.custom_mode != COPTER_MODE_GUIDED:
            self.state = FlightStep.GUIDED
            self._command(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODE_GUIDED)
        else:
            self._arm()

    def _check_arrival(self) -> None:
        t, s = self.t, self.settings
        if t.lat_deg is None or t.yaw_deg is None:
            return
        pos, alt, hdg, gim = self.errors()
        last_seq = len(self.mission.items) - 1
        # the loiter at the pose: transit via points may follow it (the way back, before the RTL)
        loiter = max((i for i, it in enumerate(self.mission.items) if it.command in _LOITER_COMMANDS),
                     default=last_seq)
        unlimited = self.mission.items[loiter].command == MAV_CMD_NAV_LOITER_UNLIM if self.mission.items else True
        at_end = t.mission_seq is None or t.mission_seq >= max(0, loiter - 1 if unlimited else loiter)
        pose_ok = (pos <= s.arrive_radius_m and abs(alt) <= s.arrive_alt_m
                   and abs(hdg) <= s.arrive_heading_deg and at_end)
        gimbal_ok = self._gimbal_planned is None or gim is None or abs(gim) <= s.arrive_gimbal_deg
        vnow = self._vehicle_now()
        if pose_ok and gimbal_ok:
            if self._hold_since is None:
                self._hold_since = vnow
                self._held_errors = (pos, alt, hdg, gim)
            held_s = vnow - self._hold_since
            if held_s >= s.hold_window_s:
                if self._gimbal_planned is not None and gim is None:
                    # the pose holds, the gimbal has not reported: give it a moment, then say so
                    if held_s >= s.hold_window_s + s.gimbal_grace_s:
                        self._finish(True, note="no gimbal telemetry (GIMBAL_DEVICE_ATTITUDE_STATUS): "
                                                "the camera pitch is not confirmed")
                    return
                self._finish(True)
            return
        returning = (self.mission.items[-1].command == MAV_CMD_NAV_RETURN_TO_LAUNCH
                     and t.mission_seq is not None and t.mission_seq > loiter)
        if returning and self._held_errors is not None:
            # A hold shorter than the window: it held its pose, then went home as planned.
            self._finish(True, at=self._held_errors, note="held its pose, then returned as planned")
            return
        self._hold_since = None
        self._held_errors = None
        gim_text = f", gimbal off {gim:+.1f} deg" if gim is not None and not gimbal_ok else ""
        speed = t.ground_speed_mps or 0.0
        eta = f", ETA {pos / speed:.0f} s" if speed > 0.5 and pos > s.arrive_radius_m else ""
        self.say(f"flying: item {t.mission_seq}, {pos:.1f} m from the pose, alt {t.rel_alt_m or 0:.1f} m, "
                 f"heading off {abs(hdg):.1f} deg{gim_text}{eta}")


# --------------------------------------------------------------------------- interrupted


def mode_name(autopilot: str | None, custom_mode: int | None) -> str | None:
    if custom_mode is None:
        return None
    if autopilot == "px4":
        main, sub = (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF
        if main == PX4_MAIN_MODE_AUTO:
            return {2: "AUTO.TAKEOFF", 3: "AUTO.LOITER", 4: "AUTO.MISSION", 5: "AUTO.RTL",
                    6: "AUTO.LAND"}.get(sub, f"AUTO.{sub}")
        return {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 6: "OFFBOARD", 7: "STABILIZED"}.get(main, f"mode {main}")
    return COPTER_MODES.get(int(custom_mode), f"mode {custom_mode}")


def is_rtl_mode(autopilot: str | None, custom_mode: int | None) -> bool:
    return mode_name(autopilot, custom_mode) in ("RTL", "AUTO.RTL")


@dataclass(frozen=True)
class VehicleNow:
    """A vehicle's state when the run was interrupted: its step, armed, altitude, mode."""

    vehicle: str
    sysid: int
    state: str
    armed: bool
    alt_m: float | None
    mode: str | None
    autopilot: str

    @property
    def in_air(self) -> bool:
        """Armed and above home, taking off or flying, or with no altitude heard (it may be flying)."""
        return self.armed and (self.alt_m is None or self.alt_m > AIRBORNE_M
                               or self.state in {s.value for s in _AIRBORNE_STEPS})


def format_vehicle_now(v: VehicleNow) -> str:
    where = ("in the air" if v.in_air else "armed on the ground" if v.armed else "not armed")
    alt = f", altitude {v.alt_m:.1f} m" if v.alt_m is not None else ""
    mode = f", mode {v.mode}" if v.mode else ""
    return f"{v.vehicle} sysid {v.sysid}: {v.state}, {where}{alt}{mode}"
