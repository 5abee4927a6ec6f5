"""Telemetry of the simulated vehicles (a mixin of ``MockVehicle``).

Streams: HEARTBEAT 1 Hz of vehicle time (at most 20 Hz wall); wall clock: GLOBAL_POSITION_INT and ATTITUDE 5 Hz;
GIMBAL_DEVICE_ATTITUDE_STATUS 5 Hz; SYS_STATUS, GPS_RAW_INT, EXTENDED_SYS_STATE,
MISSION_CURRENT (and on change), EKF_STATUS_REPORT (ArduPilot) 1 Hz; HOME_POSITION every
5 s once ready; MISSION_ITEM_REACHED when an item completes; STATUSTEXT on events.
SET_MESSAGE_INTERVAL changes a stream's period; REQUEST_MESSAGE sends one now.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as M

_SENSORS_PRESENT = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_AHRS
                    | M.MAV_SYS_STATUS_SENSOR_BATTERY)

class TelemetryMixin:
    """The periodic streams and one-off messages a vehicle sends."""

    def _send_heartbeat(self) -> None:
        base_mode, custom_mode = self._mode_bits()
        autopilot = (M.MAV_AUTOPILOT_ARDUPILOTMEGA if self.autopilot == "ardupilot"
                     else M.MAV_AUTOPILOT_PX4)
        status = M.MAV_STATE_ACTIVE if self._armed() else M.MAV_STATE_STANDBY
        self._send(self._mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, autopilot, base_mode,
                                              custom_mode, status, 3))

    _intervals_default = {"GLOBAL_POSITION_INT": 0.2, "ATTITUDE": 0.2, "SYS_STATUS": 1.0,
                          "GPS_RAW_INT": 1.0, "EXTENDED_SYS_STATE": 1.0, "MISSION_CURRENT": 1.0,
                          "GIMBAL_DEVICE_ATTITUDE_STATUS": 0.2, "HOME_POSITION": 5.0,
                          "EKF_STATUS_REPORT": 1.0}

    def _send_streams(self, now_s: float, sim_s: float) -> None:
        for name, period_s in self._intervals.items():
            if period_s <= 0 or now_s < self._next_due.get(name, 0.0):
                continue
            self._next_due[name] = now_s + period_s
            self._send_named(name, sim_s)

    def _send_named(self, name: str, sim_s: float | None = None) -> bool:
        """Send one telemetry message by name now; False if we do not produce it."""
        sim_s = self._sim_s() if sim_s is None else sim_s
        fm, st, mav = self._flight, self._flight.state, self._mav
        t_ms = int(sim_s * 1000) & 0xFFFFFFFF
        ready = fm.readiness
        lat, lon = round(st.lat_deg * 1e7), round(st.lon_deg * 1e7)
        amsl_mm = round((self.home_alt_m + st.alt_m) * 1000)
        # ArduCopter has no position (0, 0) before its EKF origin is set (with home); PX4 sends
        # no GLOBAL_POSITION_INT at all until it has a global position
        no_origin = self.autopilot == "ardupilot" and not ready.home_set(fm.time_s)
        if name == "HEARTBEAT":
            self._send_heartbeat()
        elif name == "GLOBAL_POSITION_INT" and self.autopilot == "px4" and not ready.home_set(fm.time_s):
            return True
        elif name == "GLOBAL_POSITION_INT":
            self._send(mav.global_position_int_encode(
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
            self._send(mav.attitude_encode(t_ms, 0.02 * side, -0.02 * fwd, yaw, 0.0, 0.0,
                                           math.radians(st.yaw_rate_dps)))
        elif name == "SYS_STATUS":
            present = _SENSORS_PRESENT
            health = present if fm.ready else present & ~(M.MAV_SYS_STATUS_SENSOR_GPS
                                                          | M.MAV_SYS_STATUS_AHRS)
            if self.autopilot == "ardupilot":
                # ArduPilot reports its arming checks as the PREARM_CHECK "sensor"
                present |= M.MAV_SYS_STATUS_PREARM_CHECK
                health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
                if not self._booting and (st.armed or not fm.arm_reasons()):
                    health |= M.MAV_SYS_STATUS_PREARM_CHECK
            remaining = max(0, 100 - int(fm.flight_time_s / 60.0))
            self._send(mav.sys_status_encode(present, present, health, 200,
                                             12600 - 10 * (100 - remaining),
                                             1500 if st.armed else 50, remaining,
                                             0, 0, 0, 0, 0, 0))
        elif name == "GPS_RAW_INT":
            fix, sats, eph = ready.gps_fix(fm.time_s)
            speed = math.hypot(st.v_east_mps, st.v_north_mps)
            cog = round(math.degrees(math.atan2(st.v_east_mps, st.v_north_mps)) * 100) % 36000
            none = fix == M.GPS_FIX_TYPE_NO_GPS
            self._send(mav.gps_raw_int_encode(int(sim_s * 1e6), fix, 0 if none else lat,
                                              0 if none else lon, 0 if none else amsl_mm,
                                              eph, 200 if eph < 9999 else 9999,
                                              round(speed * 100), cog, sats))
        elif name == "EXTENDED_SYS_STATE":
            landed = {"on_ground": M.MAV_LANDED_STATE_ON_GROUND,
                      "in_air": M.MAV_LANDED_STATE_IN_AIR,
                      "takeoff": M.MAV_LANDED_STATE_TAKEOFF,
                      "landing": M.MAV_LANDED_STATE_LANDING}[fm.landed_state]
            self._send(mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, landed))
        elif name == "MISSION_CURRENT":
            self._server.send_current()
        elif name == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            p, y = math.radians(st.gimbal_pitch_deg), math.radians(st.gimbal_yaw_deg)
            q = [math.cos(p / 2) * math.cos(y / 2), -math.sin(p / 2) * math.sin(y / 2),
                 math.sin(p / 2) * math.cos(y / 2), math.cos(p / 2) * math.sin(y / 2)]
            flags = (M.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | M.GIMBAL_DEVICE_FLAGS_PITCH_LOCK)
            if self.autopilot == "ardupilot":
                flags |= M.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
                if fm.gimbal_neutral:
                    flags |= M.GIMBAL_DEVICE_FLAGS_NEUTRAL
                nan = float("nan")                # ArduPilot's servo mount: no rates, no delta_yaw
                rates = (nan, nan, nan, 0, nan, nan)
            else:                                 # PX4's gimbal manager on AUX: zeros (measured)
                rates = (0.0, 0.0, 0.0, 0, 0.0, 0.0)
            self._send(mav.gimbal_device_attitude_status_encode(0, 0, t_ms, flags, q, *rates, 1))
        elif name == "HOME_POSITION":
            if not ready.home_set(fm.time_s):
                return True
            self._send(mav.home_position_encode(
                round(self.home_lat_deg * 1e7), round(self.home_lon_deg * 1e7),
                round(self.home_alt_m * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                0.0, 0.0, 0.0, int(sim_s * 1e6)))
        elif name == "EKF_STATUS_REPORT":
            if self.autopilot != "ardupilot":
                return False
            flags = ready.ekf_flags(fm.time_s)
            v = 0.05 if fm.ready else 1.0
            self._send(mav.ekf_status_report_encode(flags, v, v, v, v, 0.0, 0.0))
        elif name == "AUTOPILOT_VERSION":
            caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
            if self.signing_key is not None:
                caps |= getattr(M, "MAV_PROTOCOL_CAPABILITY_MAVLINK2_SIGNING", 0) or 0
            version = (4 << 24 | 7 << 16 | 0 << 8 | 0) if self.autopilot == "ardupilot"                 else (1 << 24 | 15 << 16 | 0 << 8 | 255)
            self._send(mav.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8,
                                                    [0] * 8, 0, 0, self.sysid))
        else:
            return False
        return True

