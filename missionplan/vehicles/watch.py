"""Watching a vehicle in the air for its loss, as a step machine fed messages and a clock.

Like ``flight.Flyer``, a ``Watcher`` has no socket and no clock of its own: the driver
(``vehicles.driver``) feeds it the frames of its sysid and ticks it; it reads time from an
injected ``now()`` (wall seconds). It watches one vehicle that holds its pose (or flies a new
leg) and ends in one of three ways::

    watching -> lost      its link broke (the driver's ``fail``: a TCP peer gone);
                          heartbeats stopped for ``lost_after_s`` (wall seconds, of
                          the watch: a pause in the driving, ``resume()``, starts it again);
                          it left the mission on its own: a mode other than the mission's (an
                          RTL, LAND or SmartRTL failsafe, a pilot's mode), not the mission's own
                          return at its end;
                          disarmed in the air (above ``AIRBORNE_M``);
                          its battery (BATTERY_STATUS, else SYS_STATUS ``battery_remaining``)
                          below the operator's ``battery_reserve_pct``
             -> landed    disarmed on the ground (after the mission's own return)
             -> ended     ``end()``: the watch was stopped (the operator, the time given)

A loss (``Loss``) names its reason, when the last HEARTBEAT came, where the vehicle was last
seen, and the autopilot's own words: the STATUSTEXTs it sent in the ``TEXT_WINDOW_S`` before it
was noticed (ArduCopter's battery failsafe says ``Battery 1 is low 10.50V used 3200 mAh`` and
``Battery Failsafe`` before it switches to RTL).

The modes of a mission: ArduPilot AUTO, and AUTO_RTL (27: the mission's own RTL item); PX4
every AUTO sub-mode but RTL and LAND. An RTL while the mission's current item is its own return
item (``MAV_CMD_NAV_RETURN_TO_LAUNCH``) is the mission's, not a loss.
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Mapping

from ..types import EventSink, Mission, NullSink
from .flight import (AIRBORNE_M, MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_SET_MESSAGE_INTERVAL,
                     MAV_MODE_FLAG_SAFETY_ARMED, Now, Send, StatusTextChunks, VehicleNow, mode_name)

__all__ = ["WatchSettings", "WatchStep", "Loss", "LossReason", "Watcher", "TEXT_WINDOW_S"]

COPTER_AUTO, COPTER_AUTO_RTL = 3, 27
PX4_MAIN_AUTO, PX4_SUB_RTL, PX4_SUB_LAND = 4, 5, 6
MSG_ID_BATTERY_STATUS, MSG_ID_SYS_STATUS = 147, 1
TEXT_WINDOW_S = 10.0              # wall s of STATUSTEXTs before a loss quoted with it
_TEXTS_KEPT = 20


class LossReason(str, enum.Enum):
    SILENT = "silent"                    # no HEARTBEAT for lost_after_s
    LINK = "link_broke"                  # its link broke (a TCP peer gone, a serial port unplugged)
    LEFT_MISSION = "left_mission"        # a mode other than the mission's, on its own
    DISARMED = "disarmed_in_air"
    BATTERY = "battery"                  # below the operator's reserve


class WatchStep(enum.Enum):
    WATCHING = "watching"
    LOST = "lost"
    LANDED = "landed"
    ENDED = "ended"


@dataclass(frozen=True)
class WatchSettings:
    lost_after_s: float = 3.0                     # wall s without a HEARTBEAT: lost
    battery_reserve_pct: float | None = None      # below this remaining charge: lost (None: not checked)
    battery_rate_hz: float = 1.0                  # BATTERY_STATUS / SYS_STATUS asked at this rate


@dataclass(frozen=True)
class Loss:
    vehicle: str
    sysid: int
    reason: str                          # a LossReason value
    detail: str                          # one line: what was seen
    texts: tuple[str, ...]               # the autopilot's STATUSTEXTs just before
    noticed_s: float                     # monotonic wall s when noticed
    last_heartbeat_s: float | None       # monotonic wall s of its last HEARTBEAT
    lat_deg: float | None = None         # where it was last seen
    lon_deg: float | None = None
    alt_m: float | None = None
    mode: str | None = None

    @property
    def line(self) -> str:
        words = f" (the autopilot: {'; '.join(self.texts)})" if self.texts else ""
        return f"{self.vehicle} sysid {self.sysid} LOST: {self.detail}{words}"

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "texts": list(self.texts), "line": self.line}


@dataclass
class Watcher:
    """One vehicle watched for its loss (see the module doc). ``done`` once not watching."""

    vehicle: str
    sysid: int
    autopilot: str
    mission: Mission
    now: Now
    send: Send
    settings: WatchSettings = field(default_factory=WatchSettings)
    sink: EventSink = field(default_factory=NullSink)
    on_position: Callable[[int, float, float, float], None] | None = None
    state: WatchStep = WatchStep.WATCHING
    loss: Loss | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    rel_alt_m: float | None = None
    yaw_deg: float | None = None
    custom_mode: int | None = None
    armed: bool = True
    battery_pct: float | None = None
    mission_seq: int | None = None

    def __post_init__(self) -> None:
        t0 = self.now()
        self._started = t0
        self._last_hb: float | None = None
        self._resumed = t0                                  # silence is counted from here at the earliest
        self._texts = StatusTextChunks()
        self._heard: list[tuple[float, str]] = []          # (wall s, STATUSTEXT)
        self._battery_from_status = False                  # BATTERY_STATUS seen: SYS_STATUS ignored
        self._planned_return = False                       # the mission's own return seen under way
        self._ask_streams()

    # ------------------------------------------------------------------ step machine
    @property
    def done(self) -> bool:
        return self.state != WatchStep.WATCHING

    def deadline(self) -> float:
        return self.now() + 0.1

    def end(self) -> None:
        """Stop watching (the operator stopped the watch, or its time ran out)."""
        if self.state == WatchStep.WATCHING:
            self.state = WatchStep.ENDED

    def fail(self, message: str) -> None:
        """The driver's link broke: the vehicle is lost (nothing more can be heard)."""
        self._lost(LossReason.LINK, f"its link broke: {message}")

    def resume(self) -> None:
        """Driven again after a pause (a re-plan, an upload: nothing was read meanwhile): its
        silence is counted from now, not from before the pause."""
        self._resumed = self.now()

    def retasked(self, mission: Mission) -> None:
        """The vehicle flies ``mission`` from now on (its own return item is that one's)."""
        self.mission = mission

    def now_state(self) -> VehicleNow:
        return VehicleNow(self.vehicle, self.sysid, self.state.value, self.armed, self.rel_alt_m,
                          mode_name(self.autopilot, self.custom_mode), self.autopilot)

    @property
    def returning(self) -> bool:
        """The mission's own return is under way (its hold is over): not to be re-tasked."""
        return self._planned_return

    @property
    def position(self) -> tuple[float, float, float] | None:
        """(lat_deg, lon_deg, yaw_deg) as last heard (yaw 0 when none was)."""
        if self.lat_deg is None:
            return None
        return self.lat_deg, self.lon_deg, self.yaw_deg or 0.0

    def _ask_streams(self) -> None:
        interval_us = 1e6 / self.settings.battery_rate_hz
        for msg_id in (MSG_ID_BATTERY_STATUS, MSG_ID_SYS_STATUS):
            self.send("COMMAND_LONG", dict(target_system=self.sysid, target_component=1,
                                           command=MAV_CMD_SET_MESSAGE_INTERVAL, confirmation=0,
                                           param1=float(msg_id), param2=interval_us, param3=0.0, param4=0.0,
                                           param5=0.0, param6=0.0, param7=0.0))

    # ------------------------------------------------------------------ clock
    def tick(self) -> None:
        if self.done:
            return
        now = self.now()
        since = max(self._last_hb if self._last_hb is not None else self._started, self._resumed)
        if now - since > self.settings.lost_after_s:
            heard = "since the watch began" if self._last_hb is None else ""
            self._lost(LossReason.SILENT, f"no HEARTBEAT for {now - since:.1f} s "
                                          f"(lost after {self.settings.lost_after_s:g} s){heard and ' ' + heard}")

    # ------------------------------------------------------------------ messages
    def handle(self, msg_name: str, f: Mapping[str, Any]) -> None:
        if self.done:
            return
        now = self.now()
        if msg_name == "HEARTBEAT":
            self._last_hb = now
            self.armed = bool(int(f.get("base_mode", 0)) & MAV_MODE_FLAG_SAFETY_ARMED)
            mode = f.get("custom_mode")
            self.custom_mode = None if mode is None else int(mode)
            self._check_heartbeat()
        elif msg_name == "GLOBAL_POSITION_INT":
            self.lat_deg, self.lon_deg = f["lat"] / 1e7, f["lon"] / 1e7
            self.rel_alt_m = f["relative_alt"] / 1000.0
            if f.get("hdg", 65535) != 65535:
                self.yaw_deg = f["hdg"] / 100.0
            if self.on_position is not None:
                self.on_position(self.sysid, self.lat_deg, self.lon_deg, self.rel_alt_m)
        elif msg_name == "ATTITUDE":
            self.yaw_deg = math.degrees(f["yaw"]) % 360.0
        elif msg_name == "MISSION_CURRENT":
            self.mission_seq = f.get("seq")
            self._at_return_item()
        elif msg_name == "STATUSTEXT":
            text, more = self._texts.add(f)
            if more and self._heard:
                self._heard[-1] = (now, text)
            else:
                self._heard = (self._heard + [(now, text)])[-_TEXTS_KEPT:]
        elif msg_name == "BATTERY_STATUS":
            self._battery_from_status = True
            self._battery(f.get("battery_remaining"))
        elif msg_name == "SYS_STATUS" and not self._battery_from_status:
            self._battery(f.get("battery_remaining"))

    def _battery(self, remaining: Any) -> None:
        if remaining is None or int(remaining) < 0:          # -1: the autopilot does not know
            return
        self.battery_pct = float(remaining)
        reserve = self.settings.battery_reserve_pct
        if reserve is not None and self.battery_pct < reserve:
            self._lost(LossReason.BATTERY, f"battery {self.battery_pct:.0f} % remaining, below the reserve "
                                           f"of {reserve:g} %")

    def _check_heartbeat(self) -> None:
        airborne = self.rel_alt_m is None or self.rel_alt_m > AIRBORNE_M
        if not self.armed:
            # at the end of the mission's own return a disarm is its landing (the last altitude
            # heard may be from before the touchdown)
            if airborne and self.rel_alt_m is not None and not self._planned_return:
                self._lost(LossReason.DISARMED, f"disarmed in the air at {self.rel_alt_m:.1f} m")
            else:
                self.state = WatchStep.LANDED
                self.sink.event("watch_landed", {"vehicle": self.vehicle, "sysid": self.sysid})
            return
        if not self._mission_mode():
            self._lost(LossReason.LEFT_MISSION, f"left the mission on its own: mode "
                                                f"{mode_name(self.autopilot, self.custom_mode)}")

    def _mission_mode(self) -> bool:
        """The mode is the mission's (or the mission's own return at its end)."""
        m = self.custom_mode
        returning = self._at_return_item()
        if m is None:
            return True
        if self.autopilot == "px4":
            main, sub = (m >> 16) & 0xFF, (m >> 24) & 0xFF
            if main != PX4_MAIN_AUTO:
                return False
            if sub in (PX4_SUB_RTL, PX4_SUB_LAND):
                self._planned_return = bool(returning)
                return self._planned_return
            return True
        if m == COPTER_AUTO_RTL or (bool(returning) and mode_name(self.autopilot, m) == "RTL"):
            self._planned_return = True
            return True
        return m == COPTER_AUTO

    def _at_return_item(self) -> bool:
        """The mission's current item is its own RTL (flown in AUTO, RTL or AUTO_RTL)."""
        returning = bool(self.mission.items and self.mission_seq is not None
                         and 0 <= self.mission_seq < len(self.mission.items)
                         and self.mission.items[self.mission_seq].command == MAV_CMD_NAV_RETURN_TO_LAUNCH)
        if returning:
            self._planned_return = True
        return returning

    def _lost(self, reason: LossReason, detail: str) -> None:
        if self.done:
            return
        now = self.now()
        texts = tuple(t for at, t in self._heard if now - at <= TEXT_WINDOW_S)
        self.loss = Loss(self.vehicle, self.sysid, reason.value, detail, texts, now, self._last_hb,
                         self.lat_deg, self.lon_deg, self.rel_alt_m, mode_name(self.autopilot, self.custom_mode))
        self.state = WatchStep.LOST
        self.sink.event("vehicle_lost", self.loss.to_dict())
