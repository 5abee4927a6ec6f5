"""PX4's gimbal manager as the simulated PX4 keeps it: who may point the gimbal."""

from __future__ import annotations

import math


class PX4GimbalManager:
    """Who may point the gimbal: PX4's gimbal manager (``src/modules/gimbal/input_mavlink.cpp``,
    MNT_MODE_IN 4). It starts with no one in primary control and takes DO_GIMBAL_MANAGER_PITCHYAW
    only from the (sysid, compid) in control, the autopilot's own mission included;
    DO_GIMBAL_MANAGER_CONFIGURE sets it (param1/param2: 0..255 an id, -1 unchanged, -2 the
    autopilot itself, -3 release if the sender holds it). The navigator takes control for a
    mission's DO_MOUNT_CONTROL and releases it when the mission ends (mode change)."""

    AUTOPILOT = (-2, -2)            # the autopilot itself (its navigator)

    def __init__(self) -> None:
        self.primary: tuple[int, int] = (0, 0)       # (0, 0): no one

    def configure(self, param1: float, param2: float, source: tuple[int, int]) -> None:
        new = []
        for value, held, mine, own in ((param1, self.primary[0], source[0], self.AUTOPILOT[0]),
                                       (param2, self.primary[1], source[1], self.AUTOPILOT[1])):
            v = round(value) if math.isfinite(value) else -1
            if 0 <= v <= 255:
                new.append(v)
            elif v == -2:
                new.append(own)
            elif v == -3:
                new.append(0 if held == mine else held)
            else:                                    # -1 and anything else: unchanged
                new.append(held)
        self.primary = (new[0], new[1])

    def may_point(self, source: tuple[int, int]) -> bool:
        return self.primary == tuple(source)
