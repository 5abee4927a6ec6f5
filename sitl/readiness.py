"""How a simulated vehicle becomes ready to arm: GPS, EKF, home and the autopilot's own words.

ArduPilot's timeline is the one measured on ArduCopter 4.7 SITL (``--speedup 10``, GUIDED,
vehicle seconds after boot): the GPS is detected at 9.7 s (GPS_RAW_INT fix 0 -> 6, 10
satellites), the EKF is aligned at 6.1 s (EKF_STATUS_REPORT flags 0x400 -> 0xa7, constant
position mode), home is set at 19.8 s (HOME_POSITION), the IMUs agree at 23.3 s, and the EKF
uses the GPS at ~42 s (flags 0x33f): only then does GUIDED arm. Until then an arm command is
answered FAILED with one ``Arm: ...`` STATUSTEXT per failing check, and every 30 s a
``PreArm: ...`` one. Non-position modes (STABILIZE, ALT_HOLD) need only the IMUs. With the GPS
disabled (SITL ``SIM_GPS1_ENABLE 0``) the GPS reports fix 1 with 3 satellites, home is never
set, and position modes are refused with ``Arm: GPS 1: Bad fix`` for ever.

The fence (``fence_enabled``, set through the parameter protocol, ``sitl.params``): ArduCopter
refuses to arm with ``Arm: Fence requires position`` until its position is good (its periodic
pre-arm text: ``PreArm: Fence enabled, need position estimate``, measured on 4.7 SITL), then
with ``fence_check``'s reason while the vehicle stands outside its fence.

``ready_after_s`` stretches or shrinks the whole timeline (every event at the same fraction of
it), so a test can make a vehicle ready in a fraction of a second of vehicle time, and the
speed-up scales it further in wall time. PX4 (measured on PX4 v1.16 SIH at speed factors 1, 2
and 5, vehicle seconds after boot): home is set at ~2.3 s (HOME_POSITION; GLOBAL_POSITION_INT is
sent only from then on), arming is refused until ~4 s ("Arming denied: Resolve system health
failures first"), then accepted; GPS_RAW_INT has a 3D fix with 10 satellites from boot. With the
simulated GPS on fewer than 4 satellites
(``SIM_GPS_USED 0``) GPS_RAW_INT says fix 0 for ever and home is never set.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as M

#: Vehicle seconds from boot until ArduCopter 4.7 SITL arms in GUIDED (measured: 41.6-43.3 s).
ARDUPILOT_READY_S = 42.0
#: Vehicle seconds from boot until PX4 v1.16 SIH arms (measured: refused at 3.4-3.5 s, accepted
#: at 3.9-4.5 s).
PX4_READY_S = 4.0
#: Home (and a global position) at this fraction of PX4's timeline (measured 2.28 s of 4).
_PX4_HOME_SET = 2.3 / 4.0
#: Vehicle seconds of ArduPilot's start-up before "ArduPilot Ready" (NO_SPACE to uploads,
#: mode changes lost): about 1.5 s measured at --speedup 10, ~3 s at --speedup 1.
ARDUPILOT_BOOT_S = 2.0

# Fractions of the ArduPilot timeline (measured seconds / 42 s).
_GPS_DETECT = 9.7 / 42.0
_EKF_ALIGNED = 6.1 / 42.0
_ACCELS_OK = 12.6 / 42.0
_HOME_SET = 19.8 / 42.0
_GYROS_OK = 23.3 / 42.0
_PREARM_PERIOD = 30.3 / 42.0

EKF_UNINITIALIZED = M.EKF_UNINITIALIZED
EKF_ALIGNED_FLAGS = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT
                     | M.EKF_POS_VERT_ABS | M.EKF_CONST_POS_MODE)                 # 0xa7
EKF_OK_FLAGS = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT
                | M.EKF_POS_HORIZ_REL | M.EKF_POS_HORIZ_ABS | M.EKF_POS_VERT_ABS
                | M.EKF_PRED_POS_HORIZ_REL | M.EKF_PRED_POS_HORIZ_ABS)           # 0x33f

#: ArduCopter modes that need a position estimate to arm or fly.
AP_POSITION_MODES = frozenset({"GUIDED", "AUTO", "LOITER", "RTL", "LAND", "CIRCLE", "POSHOLD",
                               "BRAKE", "SMART_RTL", "DRIFT", "THROW"})


class Readiness:
    """The readiness state at a vehicle time ``t_s`` (seconds since boot)."""

    def __init__(self, autopilot: str, ready_after_s: float | None = None,
                 gps_enabled: bool = True) -> None:
        self.autopilot = autopilot
        if ready_after_s is None:
            ready_after_s = ARDUPILOT_READY_S if autopilot == "ardupilot" else PX4_READY_S
        self.ready_after_s = max(0.0, float(ready_after_s))
        self.gps_enabled = bool(gps_enabled)
        self._next_prearm_s = self._at(_PREARM_PERIOD)
        self.fence_enabled = False
        self.fence_check = None      # () -> the fence's pre-arm reason ("Vehicle breaching ..."), or None

    def _at(self, fraction: float) -> float:
        return fraction * self.ready_after_s

    # --- state
    def position_ok(self, t_s: float) -> bool:
        return self.gps_enabled and t_s >= self.ready_after_s

    def gps_detected(self, t_s: float) -> bool:
        if self.autopilot != "ardupilot":
            return t_s >= self.ready_after_s or not self.gps_enabled
        return t_s >= self._at(_GPS_DETECT)

    def home_set(self, t_s: float) -> bool:
        if self.autopilot != "ardupilot":
            return self.gps_enabled and t_s >= self._at(_PX4_HOME_SET)
        return self.gps_enabled and t_s >= self._at(_HOME_SET)

    def px4_preflight_texts(self) -> list[str]:
        """PX4's answer to MAV_CMD_RUN_PREARM_CHECKS besides its ACCEPTED: the legacy text of
        each failing check (measured on PX4 v1.16 SIH: "Preflight: GPS fix too low" every time
        without a GPS fix; nothing with one, even before it is ready at ~4 s)."""
        return [] if self.gps_enabled else ["Preflight: GPS fix too low"]

    def gps_fix(self, t_s: float) -> tuple[int, int, int]:
        """(fix_type, satellites, eph cm) as GPS_RAW_INT reports them."""
        if not self.gps_detected(t_s) and self.autopilot == "ardupilot":
            return M.GPS_FIX_TYPE_NO_GPS, 0, 65535
        if not self.gps_enabled and self.autopilot != "ardupilot":
            return M.GPS_FIX_TYPE_NO_GPS, 0, 9999     # PX4 SIH: fix_type 0, no satellites used
        if not self.gps_enabled:
            return M.GPS_FIX_TYPE_NO_FIX, 3, 121
        if self.autopilot == "ardupilot":
            return M.GPS_FIX_TYPE_RTK_FIXED, 10, 121        # what SITL's u-blox reports
        return M.GPS_FIX_TYPE_3D_FIX, 10, 90     # PX4 SIH: a fix from boot (SIM_GPS_USED 10)

    def ekf_flags(self, t_s: float) -> int:
        if self.position_ok(t_s):
            return EKF_OK_FLAGS
        if self.autopilot == "ardupilot" and t_s >= self._at(_EKF_ALIGNED):
            return EKF_ALIGNED_FLAGS
        return EKF_UNINITIALIZED if self.autopilot == "ardupilot" else 0

    def arm_reasons(self, t_s: float, mode: str) -> list[str]:
        """The ``Arm: ...`` texts ArduCopter sends when refusing to arm now (empty: it arms)."""
        if self.autopilot != "ardupilot":
            return [] if self.position_ok(t_s) else ["Arming denied: Resolve system health failures first"]
        out = []
        if t_s < self._at(_ACCELS_OK):
            out.append("Arm: Accels inconsistent")
        elif t_s < self._at(_GYROS_OK):
            out.append("Arm: Gyros inconsistent")
        if mode in AP_POSITION_MODES:
            if not self.gps_enabled:
                out.append("Arm: GPS 1: Bad fix" if self.gps_detected(t_s)
                           else "Arm: AHRS: waiting for home")
            elif not self.home_set(t_s):
                out.append("Arm: AHRS: waiting for home")
            elif not self.position_ok(t_s):
                out.append("Arm: Need Position Estimate")
        if self.fence_enabled:
            if not self.position_ok(t_s):
                out.append("Arm: Fence requires position")
            elif self.fence_check is not None and (why := self.fence_check()):
                out.append("Arm: " + why)
        return out

    def prearm_due(self, t_s: float, mode: str, armed: bool) -> str | None:
        """The periodic ``PreArm: ...`` text, when one is due at ``t_s`` (ArduPilot, disarmed)."""
        if self.autopilot != "ardupilot" or self.ready_after_s <= 0 or t_s < self._next_prearm_s:
            return None
        self._next_prearm_s = t_s + self._at(_PREARM_PERIOD)
        reasons = [] if armed else self.arm_reasons(t_s, mode)
        if reasons and reasons[-1] == "Arm: Fence requires position":
            return "PreArm: Fence enabled, need position estimate"
        return "PreArm: " + reasons[-1][len("Arm: "):] if reasons else None
