"""C number casts of the autopilots' mission storage (float32, saturating integer casts).

ArduPilot and PX4 store mission fields in C types; a download returns what survived the
cast. These helpers reproduce the casts so the simulated vehicle gives back the same values.
"""

from __future__ import annotations

import math
import struct

from missionplan.types import MissionItem


def f32(x: float) -> float:
    """Round to IEEE single precision (what the autopilots store their floats as)."""
    try:
        return struct.unpack("<f", struct.pack("<f", float(x)))[0]
    except (OverflowError, struct.error):
        return math.copysign(math.inf, x)


def c_int(x: float, lo: int, hi: int) -> int:
    """C float -> integer conversion: truncate toward zero; saturate out of range."""
    if math.isnan(x):
        return 0
    if math.isinf(x):
        return hi if x > 0 else lo
    return max(lo, min(hi, int(x)))


def u8(x: float) -> int:
    return c_int(x, 0, 0xFF)


def i8(x: float) -> int:
    return c_int(x, -0x80, 0x7F)


def u16(x: float) -> int:
    return c_int(x, 0, 0xFFFF)


def i16(x: float) -> int:
    return c_int(x, -0x8000, 0x7FFF)


def make_item(seq: int, frame: int, command: int, params: dict[str, float] | None = None, *,
          x: int = 0, y: int = 0, z: float = 0.0, current: int = 0, autocontinue: int = 1,
          mission_type: int = 0) -> MissionItem:
    p = params or {}
    return MissionItem(seq=seq, frame=frame, command=command, current=current,
                       autocontinue=autocontinue, param1=float(p.get("param1", 0.0)),
                       param2=float(p.get("param2", 0.0)), param3=float(p.get("param3", 0.0)),
                       param4=float(p.get("param4", 0.0)), x=int(x), y=int(y), z=float(z),
                       mission_type=mission_type)

