"""The simulated vehicles' speed and turn limits per autopilot profile, and the angle wraps."""

from __future__ import annotations

import math
from dataclasses import dataclass


def wrap360(deg: float) -> float:
    d = math.fmod(deg, 360.0)
    return d + 360.0 if d < 0 else (0.0 if d >= 360.0 else d)


def wrap180(deg: float) -> float:
    d = wrap360(deg + 180.0) - 180.0
    return d


@dataclass(frozen=True)
class KinematicLimits:
    horizontal_speed_mps: float
    climb_speed_mps: float
    descent_speed_mps: float
    land_speed_mps: float
    yaw_rate_dps: float
    acceptance_radius_m: float
    rtl_alt_m: float
    takeoff_alt_m: float = 2.5              # PX4 MIS_TAKEOFF_ALT when a takeoff gives none
    gimbal_rate_dps: float = 90.0
    disarm_after_land_s: float = 2.0
    disarm_preflight_s: float = 10.0        # PX4 COM_DISARM_PRFLT: armed on the ground, no takeoff

    land_alt_low_m: float = 10.0            # ArduCopter LAND_ALT_LOW (PX4 MPC_LAND_ALT1)

    def land_rate_mps(self, alt_m: float) -> float:
        """The landing's descent rate at ``alt_m``: the descent speed above ``land_alt_low_m``
        (ArduCopter: LAND_SPEED_HIGH 0 = WPNAV_SPEED_DN), the landing speed below."""
        return self.descent_speed_mps if alt_m > self.land_alt_low_m else self.land_speed_mps

    @classmethod
    def for_profile(cls, autopilot: str) -> "KinematicLimits":
        if autopilot == "px4":
            return cls(5.0, 3.0, 1.5, 0.7, 45.0, 2.0, 60.0)
        return cls(10.0, 2.5, 1.5, 0.5, 60.0, 2.0, 15.0)
