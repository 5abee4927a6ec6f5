"""The vehicle side of the parameter protocol, for the parameters a ground station sets before
a flight (the fence's), with each autopilot's defaults and value encoding.

PARAM_SET of a known parameter stores the value (ArduPilot: as its type, C cast: an INT8 keeps
the whole part; PX4: integer parameters bytewise, the float's four bytes are the int32) and
answers PARAM_VALUE with what is now stored; an unknown name gets no answer (as both
autopilots do). PARAM_REQUEST_READ (by name or index) and PARAM_REQUEST_LIST are answered with
PARAM_VALUE. Setting ArduPilot's FENCE_ENABLE (PX4: GF_ACTION, non-zero) switches the fence's
pre-arm check in ``sitl.readiness`` on or off.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import ardupilotmega as M

from .cnum import c_int, f32
from .interface import Vehicle

_INT8, _INT16, _INT32, _REAL32 = (M.MAV_PARAM_TYPE_INT8, M.MAV_PARAM_TYPE_INT16, M.MAV_PARAM_TYPE_INT32,
                                  M.MAV_PARAM_TYPE_REAL32)
_INT_RANGES = {M.MAV_PARAM_TYPE_UINT8: (0, 255), _INT8: (-128, 127), M.MAV_PARAM_TYPE_UINT16: (0, 65535),
               _INT16: (-32768, 32767), M.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1), _INT32: (-2**31, 2**31 - 1)}

# ArduCopter 4.7 defaults (AC_Fence.cpp, AP_Rally.cpp, the battery's) and PX4's (geofence_params.c).
ARDUPILOT_DEFAULTS = {
    "FENCE_ENABLE": (0.0, _INT8), "FENCE_TYPE": (7.0, _INT8), "FENCE_ACTION": (1.0, _INT8),
    "FENCE_ALT_MAX": (100.0, _REAL32), "FENCE_ALT_MIN": (-10.0, _REAL32), "FENCE_RADIUS": (300.0, _REAL32),
    "FENCE_MARGIN": (2.0, _REAL32), "FENCE_TOTAL": (0.0, _INT8), "RALLY_LIMIT_KM": (0.3, _REAL32),
    "RALLY_INCL_HOME": (1.0, _INT8),
    # the battery's voltage failsafe (AP_BattMonitor_Params.cpp) and SITL's battery (SIM_BATT_VOLTAGE)
    "BATT_FS_LOW_ACT": (0.0, _INT8), "BATT_LOW_VOLT": (10.5, _REAL32), "BATT_LOW_TIMER": (10.0, _INT8),
    "SIM_BATT_VOLTAGE": (12.6, _REAL32),
}
PX4_DEFAULTS = {
    "GF_ACTION": (2.0, _INT32), "GF_MAX_HOR_DIST": (0.0, _REAL32), "GF_MAX_VER_DIST": (0.0, _REAL32),
    "GF_SOURCE": (0.0, _INT32), "GF_PREDICT": (0.0, _INT32),
}


class ParamStore:
    """One vehicle's parameters (name -> (value, MAV_PARAM_TYPE)) and its protocol side."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.v = vehicle
        self.bytewise = vehicle.autopilot == "px4"
        defaults = PX4_DEFAULTS if self.bytewise else ARDUPILOT_DEFAULTS
        self.values: dict[str, list] = {k: [v, t] for k, (v, t) in defaults.items()}
        sysid_name = "MAV_SYS_ID" if self.bytewise else "MAV_SYSID"
        self.values[sysid_name] = [float(vehicle.sysid), _INT32 if self.bytewise else _INT16]
        self.names = sorted(self.values)

    def get(self, name: str) -> float | None:
        entry = self.values.get(name)
        return None if entry is None else float(entry[0])

    def _decode(self, raw: float, ptype: int) -> float:
        if self.bytewise and ptype in _INT_RANGES:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        if ptype in _INT_RANGES:
            lo, hi = _INT_RANGES[ptype]
            return float(c_int(raw, lo, hi))
        return f32(raw)

    def _encode(self, value: float, ptype: int) -> float:
        if self.bytewise and ptype in _INT_RANGES:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def send_value(self, name: str, to=(0, 0)) -> None:
        value, ptype = self.values[name]
        self.v.send(self.v.mav.param_value_encode(name.encode("ascii"), self._encode(value, ptype), ptype,
                                                    len(self.names), self.names.index(name)))

    @staticmethod
    def _name(msg) -> str:
        pid = msg.param_id
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", "replace")
        return str(pid).rstrip("\x00")

    def on_message(self, msg, src) -> None:
        name = msg.get_type()
        if getattr(msg, "target_system", 0) not in (0, self.v.sysid):
            return
        if name == "PARAM_SET":
            pid = self._name(msg)
            entry = self.values.get(pid)
            if entry is None:
                self.v.tally("unknown_params")
                return
            entry[0] = self._decode(float(msg.param_value), entry[1])
            self.v.tally("params_set")
            self._changed(pid)
            self.send_value(pid, src)
        elif name == "PARAM_REQUEST_READ":
            idx = int(msg.param_index)
            pid = self.names[idx] if 0 <= idx < len(self.names) else self._name(msg)
            if pid in self.values:
                self.send_value(pid, src)
        elif name == "PARAM_REQUEST_LIST":
            for pid in self.names:
                self.send_value(pid, src)

    def _changed(self, name: str) -> None:
        readiness = self.v.flight.readiness
        if name == "FENCE_ENABLE":
            readiness.fence_enabled = bool(self.values[name][0])
        elif name == "GF_ACTION":
            readiness.fence_enabled = bool(self.values[name][0])
