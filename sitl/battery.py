"""The simulated vehicle's battery: its charge as the flight draws it, and the autopilots'
battery failsafe, which a test can bring on (``MockVehicle(battery_failsafe_at_s=...)`` or
``MockVehicle.battery_failsafe()``).

The charge falls 1 % a minute of flight (SYS_STATUS ``battery_remaining``, its voltage from
12.6 V full). ``battery_failsafe()`` is a capacity failsafe: the charge drops to ``FAILSAFE_PCT``
at once. ArduPilot's voltage failsafe works from its parameters as on ArduCopter 4.7 SITL
(measured, ``tests/conformance/test_conformance_retask.py``): with ``BATT_FS_LOW_ACT`` set (1
LAND, 2 RTL) and the voltage (``SIM_BATT_VOLTAGE``) below ``BATT_LOW_VOLT`` for ``BATT_LOW_TIMER``
seconds of vehicle time, it says so and acts; ``battery_remaining`` (from the mAh used) does not
change. Either way the vehicle says so and returns as the autopilots do, in their own words:

- ArduCopter (``AP_BattMonitor::check_failsafes``, ``Copter::handle_battery_failsafe``):
  ``Battery 1 is low 10.50V used 3200 mAh``, then ``Battery Failsafe``, then RTL
  (``BATT_FS_LOW_ACT`` 2);
- PX4 (``commander/failsafe/framework.cpp``): ``Low battery level, return advised``, then
  AUTO.RTL.
"""

from __future__ import annotations

from dataclasses import dataclass

FULL_MV = 12600
LOW_MV = 10500                   # the voltage reported once in failsafe
FAILSAFE_PCT = 14
DRAIN_PCT_PER_MIN = 1.0
CAPACITY_MAH = 5000.0


@dataclass
class Battery:
    """One vehicle's battery. ``failsafe_at_s``: seconds of flight at which the failsafe comes
    (None: never on its own)."""

    failsafe_at_s: float | None = None
    failed: bool = False             # in failsafe (the charge at FAILSAFE_PCT)
    announced: bool = False          # the failsafe said and acted on
    sim_volt: float | None = None    # SIM_BATT_VOLTAGE once below BATT_LOW_VOLT (ArduPilot)

    def __post_init__(self) -> None:
        self._low_since: float | None = None

    def remaining_pct(self, flight_time_s: float) -> int:
        drained = max(0, 100 - int(flight_time_s * DRAIN_PCT_PER_MIN / 60.0))
        return min(drained, FAILSAFE_PCT) if self.failed else drained

    def voltage_mv(self, flight_time_s: float) -> int:
        if self.sim_volt is not None:
            return round(self.sim_volt * 1000)
        if self.failed:
            return LOW_MV
        return FULL_MV - 10 * (100 - self.remaining_pct(flight_time_s))

    def used_mah(self, flight_time_s: float) -> float:
        return CAPACITY_MAH * (100 - self.remaining_pct(flight_time_s)) / 100.0

    def fail_now(self) -> None:
        self.failed = True

    def voltage_failsafe(self, params, now_s: float, armed: bool) -> str | None:
        """ArduPilot's voltage failsafe from its parameters (``params(name)`` -> value or None):
        the mode to take ('LAND' | 'RTL') once the voltage has been below BATT_LOW_VOLT for
        BATT_LOW_TIMER seconds with BATT_FS_LOW_ACT set; None otherwise (and once taken)."""
        volt, low = params("SIM_BATT_VOLTAGE"), params("BATT_LOW_VOLT")
        act, timer = params("BATT_FS_LOW_ACT"), params("BATT_LOW_TIMER")
        if volt is None or low is None or not low > 0 or not volt < low:
            self._low_since = None
            return None
        self.sim_volt = float(volt)
        if self._low_since is None:
            self._low_since = now_s
        if self.announced or not armed or not act or now_s - self._low_since < float(timer or 0.0):
            return None
        self.announced = True
        return "LAND" if int(act) == 1 else "RTL"

    def failsafe_due(self, flight_time_s: float, armed: bool) -> bool:
        """True once, when the failsafe is to be said and acted on (only when armed)."""
        if self.failsafe_at_s is not None and flight_time_s >= self.failsafe_at_s:
            self.failed = True
        if self.failed and armed and not self.announced:
            self.announced = True
            return True
        return False


def failsafe_texts(autopilot: str, battery: Battery, flight_time_s: float) -> list[str]:
    if autopilot == "px4":
        return ["Low battery level, return advised"]
    return [f"Battery 1 is low {battery.voltage_mv(flight_time_s) / 1000:.2f}V used "
            f"{battery.used_mah(flight_time_s):.0f} mAh", "Battery Failsafe"]


def failsafe_mode(autopilot: str) -> str:
    return "AUTO.RTL" if autopilot == "px4" else "RTL"
