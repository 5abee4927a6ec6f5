"""Telemetry of the simulated vehicles (a part of ``MockVehicle``, working through
``sitl.interface``).

Streams: HEARTBEAT 1 Hz of vehicle time (at most 20 Hz wall); wall clock: GLOBAL_POSITION_INT and ATTITUDE 5 Hz;
GIMBAL_DEVICE_ATTITUDE_STATUS 5 Hz; SYS_STATUS, GPS_RAW_INT, EXTENDED_SYS_STATE,
MISSION_CURRENT (and on change), EKF_STATUS_REPORT (ArduPilot) 1 Hz; HOME_POSITION every
5 s once ready; MISSION_ITEM_REACHED when an item completes; STATUSTEXT on events.
SET_MESSAGE_INTERVAL changes a stream's period; REQUEST_MESSAGE sends one now.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as M

from typing import Callable

from .commands import mode_bits
from .interface import MissionStore, Vehicle

_SENSORS_PRESENT = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_AHRS
                    | M.MAV_SYS_STATUS_SENSOR_BATTERY)

#: Every stream's default period (wall seconds).
DEFAULT_PERIODS_S = {"GLOBAL_POSITION_INT": 0.2, "ATTITUDE": 0.2, "SYS_STATUS": 1.0,
                     "GPS_RAW_INT": 1.0, "EXTENDED_SYS_STATE": 1.0, "MISSION_CURRENT": 1.0,
                     "GIMBAL_DEVICE_ATTITUDE_STATUS": 0.2, "HOME_POSITION": 5.0,
                     "EKF_STATUS_REPORT": 1.0}


class Telemetry:
    """The periodic streams and one-off messages a vehicle sends.

    Every stream's period is its default times ``period_scale`` (a swarm on one radio link
    streams less) until SET_MESSAGE_INTERVAL changes it (0 restores the unscaled default).
    """

    def __init__(self, vehicle: Vehicle, server: MissionStore, period_scale: float = 1.0) -> None:
        self.v = vehicle
        self.server = server
        self.periods_s: dict[str, float] = {k: p * float(period_scale)
                                            for k, p in DEFAULT_PERIODS_S.items()}
        self.next_due: dict[str, float] = {}
        self.defaults_s: dict[str, float] = dict(DEFAULT_PERIODS_S)
        self._extra: dict[str, Callable[[str], None]] = {}

    def add_stream(self, name: str, period_s: float, send: Callable[[str], None]) -> None:
        """A stream another part produces (``send(name)``), e.g. the terrain database's."""
        self.defaults_s[name] = self.periods_s[name] = float(period_s)
        self._extra[name] = send
        self.next_due[name] = 0.0

    def restart(self) -> None:
        """Every stream due at once (the vehicle (re)starts)."""
        self.next_due = {name: 0.0 for name in self.periods_s}

    def has_stream(self, name: str) -> bool:
        return name in self.periods_s

    def set_interval(self, name: str, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: < 0 stops, 0 restores the default; False for an unknown name."""
        if name not in self.periods_s:
            return False
        if interval_us < 0:
            self.periods_s[name] = 0.0
        elif interval_us == 0:
            self.periods_s[name] = self.defaults_s[name]
        else:
            self.periods_s[name] = max(interval_us * 1e-6, 0.01)
        self.next_due[name] = 0.0
        return True

    def send_heartbeat(self) -> None:
        v = self.v
        base_mode, custom_mode = mode_bits(v.autopilot, v.flight.state.mode, v.flight.armed)
        autopilot = (M.MAV_AUTOPILOT_ARDUPILOTMEGA if v.autopilot == "ardupilot"
                     else M.MAV_AUTOPILOT_PX4)
        status = M.MAV_STATE_ACTIVE if v.flight.armed else M.MAV_STATE_STANDBY
        v.send(v.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, autopilot, base_mode,
                                      custom_mode, status, 3))

    def send_streams(self, now_s: float, sim_s: float) -> None:
        for name, period_s in self.periods_s.items():
            if period_s <= 0 or now_s < self.next_due.get(name, 0.0):
                continue
            self.next_due[name] = now_s + period_s
            self.send_named(name, sim_s)

    def send_named(self, name: str, sim_s: float | None = None) -> bool:
        """Send one telemetry message by name now; False if we do not produce it."""
        v = self.v
        sim_s = v.sim_s() if sim_s is None else sim_s
        fm, st, mav = v.flight, v.flight.state, v.mav
        t_ms = int(sim_s * 1000) & 0xFFFFFFFF
        ready = fm.readiness
        lat, lon = round(st.lat_deg * 1e7), round(st.lon_deg * 1e7)
        amsl_mm = round((v.home_alt_m + st.alt_m) * 1000)
        # ArduCopter has no position (0, 0) before its EKF origin is set (with home); PX4 sends
        # no GLOBAL_POSITION_INT at all until it has a global position
        no_origin = v.autopilot == "ardupilot" and not ready.home_set(fm.time_s)
        if name == "HEARTBEAT":
            self.send_heartbeat()
        elif name == "GLOBAL_POSITION_INT" and v.autopilot == "px4" and not ready.home_set(fm.time_s):
            return True
        elif name == "GLOBAL_POSITION_INT":
            v.send(mav.global_position_int_encode(
                t_ms, 0 if no_origin else lat, 0 if no_origin else lon, 0 if no_origin else amsl_mm,
                round(st.alt_m * 1000), round(st.v_north_mps * 100),
                round(st.v_east_mps * 100), round(-st.v_up_mps * 100),
                round(st.yaw_deg * 100) % 36000))
        elif name == "ATTITUDE":
            yaw = math.radians(st.yaw_deg)
            if yaw > math.pi:
                yaw -= 2 * math.pi
            hdg = math.radians(st.yaw_deg)
            fwd = st.v_north_mps * math.cos(hdg) + st.v_east_mps * math.sin(hdg)
            side = -st.v_north_mps * math.sin(hdg) + st.v_east_mps * math.cos(hdg)
            v.send(mav.attitude_encode(t_ms, 0.02 * side, -0.02 * fwd, yaw, 0.0, 0.0,
                                           math.radians(st.yaw_rate_dps)))
        elif name == "SYS_STATUS":
            present = _SENSORS_PRESENT
            health = present if fm.ready else present & ~(M.MAV_SYS_STATUS_SENSOR_GPS
                                                          | M.MAV_SYS_STATUS_AHRS)
            if v.autopilot == "ardupilot":
                # ArduPilot reports its arming checks as the PREARM_CHECK "sensor"
                present |= M.MAV_SYS_STATUS_PREARM_CHECK
                health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
                if not v.booting and (st.armed or not fm.arm_reasons()):
                    health |= M.MAV_SYS_STATUS_PREARM_CHECK
            remaining = v.battery.remaining_pct(fm.flight_time_s)
            v.send(mav.sys_status_encode(present, present, health, 200,
                                             v.battery.voltage_mv(fm.flight_time_s),
                                             1500 if st.armed else 50, remaining,
                                             0, 0, 0, 0, 0, 0))
        elif name == "GPS_RAW_INT":
            fix, sats, eph = ready.gps_fix(fm.time_s)
            speed = math.hypot(st.v_east_mps, st.v_north_mps)
            cog = round(math.degrees(math.atan2(st.v_east_mps, st.v_north_mps)) * 100) % 36000
            none = fix == M.GPS_FIX_TYPE_NO_GPS
            v.send(mav.gps_raw_int_encode(int(sim_s * 1e6), fix, 0 if none else lat,
                                              0 if none else lon, 0 if none else amsl_mm,
                                              eph, 200 if eph < 9999 else 9999,
                                              round(speed * 100), cog, sats))
        elif name == "EXTENDED_SYS_STATE":
            landed = {"on_ground": M.MAV_LANDED_STATE_ON_GROUND,
                      "in_air": M.MAV_LANDED_STATE_IN_AIR,
                      "takeoff": M.MAV_LANDED_STATE_TAKEOFF,
                      "landing": M.MAV_LANDED_STATE_LANDING}[fm.landed_state]
            v.send(mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, landed))
        elif name == "MISSION_CURRENT":
            self.server.send_current()
        elif name == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            p, y = math.radians(st.gimbal_pitch_deg), math.radians(st.gimbal_yaw_deg)
            q = [math.cos(p / 2) * math.cos(y / 2), -math.sin(p / 2) * math.sin(y / 2),
                 math.sin(p / 2) * math.cos(y / 2), math.cos(p / 2) * math.sin(y / 2)]
            flags = (M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK)
            if v.autopilot == "ardupilot":
                flags |= M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
                if fm.gimbal_neutral:
                    flags |= M.GIMBAL_DEVICE_FLAGS_NEUTRAL
                nan = float("nan")                # ArduPilot's servo mount: no rates, no delta_yaw
                rates = (nan, nan, nan, 0, nan, nan)
            else:                                 # PX4's gimbal manager on AUX: zeros (measured)
                rates = (0.0, 0.0, 0.0, 0, 0.0, 0.0)
            v.send(mav.gimbal_device_attitude_status_encode(0, 0, t_ms, flags, q, *rates, 1))
        elif name == "HOME_POSITION":
            if not ready.home_set(fm.time_s):
                return True
            v.send(mav.home_position_encode(
                round(v.home_lat_deg * 1e7), round(v.home_lon_deg * 1e7),
                round(v.home_alt_m * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                0.0, 0.0, 0.0, int(sim_s * 1e6)))
        elif name == "EKF_STATUS_REPORT":
            if v.autopilot != "ardupilot":
                return False
            flags = ready.ekf_flags(fm.time_s)
            var = 0.05 if fm.ready else 1.0
            v.send(mav.ekf_status_report_encode(flags, var, var, var, var, 0.0, 0.0))
        elif name == "AUTOPILOT_VERSION":
            caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
            if v.signing_key is not None:
                caps |= getattr(M, "MAV_PROTOCOL_CAPABILITY_MAVLINK2_SIGNING", 0) or 0
            version = (4 << 24 | 7 << 16 | 0 << 8 | 0) if v.autopilot == "ardupilot" \
                else (1 << 24 | 15 << 16 | 0 << 8 | 255)
            v.send(mav.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8,
                                                    [0] * 8, 0, 0, v.sysid))
        elif name in self._extra:
            self._extra[name](name)
        else:
            return False
        return True
