"""Re-tasking a vehicle in flight: its new mission (uploaded and verified) started at its first
leg after the takeoff, then the same arrival check as the first flight, as a step machine.

Measured on ArduCopter 4.7 SITL (``tests/conformance/test_conformance_retask.py``): a mission
uploaded while the vehicle flies in AUTO is accepted; the vehicle stays in AUTO on the same item
*number* and runs that item of the new mission (on the loiter item, a loiter at the new pose:
it heads straight there, skipping the yaw and gimbal items before it). So the new legs are
started explicitly: MAV_CMD_DO_SET_MISSION_CURRENT (224) with the first navigation item after
the takeoff (the transit's first via point, else the waypoint at the pose) is ACCEPTED and the
mission runs from there, CONDITION_YAW and the gimbal item included. An autopilot that does not
take the command (UNSUPPORTED / DENIED / no answer after ``SET_CURRENT_TRIES``) is sent the
MISSION_SET_CURRENT message instead, confirmed by its MISSION_CURRENT. A vehicle not in AUTO is
put back in AUTO (ArduPilot); PX4 is sent MISSION_START.

The way through::

    set_current -> (mode) -> flying (flight.Flyer's arrival check) -> arrived | failed
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from ..types import EventSink, Mission, NullSink, VehiclePose
from .flight import (COPTER_MODE_AUTO, MAV_CMD_DO_SET_MODE, MAV_CMD_MISSION_START, MAV_CMD_NAV_TAKEOFF,
                     MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED, FlightResult, FlightSettings, FlightStep, Flyer, Now, command_long,
                     Send)
from .mavlink_names import MAV_RESULT

__all__ = ["Retasker", "RetaskStep", "first_leg", "MAV_CMD_DO_SET_MISSION_CURRENT"]

MAV_CMD_DO_SET_MISSION_CURRENT = 224
SET_CURRENT_TRIES = 3
_NAV_MAX = 95                     # MAV_CMD ids below this are navigation items


def first_leg(mission: Mission) -> int:
    """The seq of the first navigation item after the takeoff (the new legs start there)."""
    items = mission.items
    start = next((i for i, it in enumerate(items) if it.command == MAV_CMD_NAV_TAKEOFF), -1)
    for it in items[start + 1:]:
        if it.command < _NAV_MAX:
            return it.seq
    return items[-1].seq if items else 0


class RetaskStep(enum.Enum):
    SET_CURRENT = "set_current"
    MODE = "mode"
    FLYING = "flying"
    ARRIVED = "arrived"
    FAILED = "failed"


@dataclass
class Retasker:
    """Fly one airborne vehicle its new, verified mission (see the module doc)."""

    pose: VehiclePose
    mission: Mission
    autopilot: str
    now: Now
    send: Send
    settings: FlightSettings = field(default_factory=FlightSettings)
    sink: EventSink = field(default_factory=NullSink)
    progress: Callable[[Any, str], None] | None = None
    progress_key: Any = None
    on_position: Callable[[int, float, float, float], None] | None = None
    state: RetaskStep = RetaskStep.SET_CURRENT
    result: FlightResult | None = None

    def __post_init__(self) -> None:
        self.start_seq = first_leg(self.mission)
        self._started = self.now()
        self._sent_at = -math.inf
        self._tries = 0
        self._by_message = False           # MISSION_SET_CURRENT instead of the command
        self._custom_mode: int | None = None
        self._flyer: Flyer | None = None     # the arrival check, made once the new legs run
        self._last_status = ""
        self._set_current()

    @property
    def sysid(self) -> int:
        return self.pose.sysid

    @property
    def vehicle(self) -> str:
        return self.pose.name

    @property
    def done(self) -> bool:
        return self.result is not None

    def deadline(self) -> float:
        return self.now() + 0.05

    def fail(self, message: str) -> None:
        self._finish_failed(f"{self.pose.name} sysid {self.sysid}: {message}")

    def _say(self, text: str) -> None:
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
        self._sent_at = self.now()

    def _set_current(self) -> None:
        self._tries += 1
        if self._by_message:
            self.send("MISSION_SET_CURRENT", dict(target_system=self.sysid, target_component=1,
                                                  seq=self.start_seq))
            self._sent_at = self.now()
        else:
            self._command(MAV_CMD_DO_SET_MISSION_CURRENT, float(self.start_seq), 0.0)
        self._say(f"re-tasked: starting the new legs at item {self.start_seq}")

    def _after_current(self) -> None:
        if self.autopilot == "px4" or self._custom_mode in (None, COPTER_MODE_AUTO):
            self._fly()
            return
        self.state = RetaskStep.MODE
        self._command(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODE_AUTO)

    def _fly(self) -> None:
        """The new legs run: ``flight.Flyer``'s arrival check from here, in its FLYING step (it is
        never fed a frame before, so it never takes the vehicle for one on the ground)."""
        self.state = RetaskStep.FLYING
        self._flyer = Flyer(self.pose, self.mission, now=self.now, send=self.send, settings=self.settings,
                            sink=self.sink, progress=self.progress, progress_key=self.progress_key,
                            on_position=self.on_position, state=FlightStep.FLYING, autopilot=self.autopilot)
        self._say(f"flying the new legs from item {self.start_seq}")

    def _finish_failed(self, error: str) -> None:
        if self.result is None:
            self.result = FlightResult(self.pose.name, self.sysid, False, f"retask_{self.state.value}",
                                       elapsed_s=self.now() - self._started, error=" ".join(error.split()))
            self.state = RetaskStep.FAILED
            self.sink.event("retask_result", self.result.to_dict())

    # ------------------------------------------------------------------ messages and clock
    def handle(self, msg_name: str, f: Mapping[str, Any]) -> None:
        if self.done:
            return
        if msg_name == "HEARTBEAT":
            self._custom_mode = f.get("custom_mode")
            if not int(f.get("base_mode", 0)) & MAV_MODE_FLAG_SAFETY_ARMED:
                self._finish_failed(f"{self.pose.name} sysid {self.sysid}: disarmed during the re-task")
                return
        if self.state == RetaskStep.SET_CURRENT:
            if msg_name == "COMMAND_ACK" and int(f.get("command", -1)) == MAV_CMD_DO_SET_MISSION_CURRENT:
                result = int(f.get("result", -1))
                if result == 0:
                    self._after_current()
                elif result != 5:                           # IN_PROGRESS: wait
                    self._say(f"DO_SET_MISSION_CURRENT {MAV_RESULT.get(result, result)}: "
                              "sending MISSION_SET_CURRENT")
                    self._by_message, self._tries = True, 0
                    self._set_current()
            elif msg_name == "MISSION_CURRENT" and self._by_message and f.get("seq") == self.start_seq:
                self._after_current()
        elif self.state == RetaskStep.MODE and msg_name == "COMMAND_ACK" and \
                int(f.get("command", -1)) in (MAV_CMD_DO_SET_MODE, MAV_CMD_MISSION_START):
            result = int(f.get("result", -1))
            if result == 0:
                self._fly()
            else:
                self._finish_failed(f"{self.pose.name} sysid {self.sysid}: AUTO mode "
                                    f"{MAV_RESULT.get(result, result)} for the new mission")
        if self._flyer is not None:
            self._flyer.handle(msg_name, f)
            self._take_result()

    def tick(self) -> None:
        if self.done:
            return
        now = self.now()
        if now - self._started > self.settings.timeout_s:
            self._finish_failed(f"{self.pose.name} sysid {self.sysid}: did not hold its new pose within "
                                f"{self.settings.timeout_s:g} s of the re-task (state {self.state.value})")
            return
        if self.state in (RetaskStep.SET_CURRENT, RetaskStep.MODE) and \
                now - self._sent_at > self.settings.command_timeout_s:
            if self.state == RetaskStep.MODE:
                self._command(MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODE_AUTO)
            elif self._tries >= SET_CURRENT_TRIES and not self._by_message:
                self._by_message, self._tries = True, 0
                self._set_current()
            elif self._tries >= SET_CURRENT_TRIES:
                self._finish_failed(f"{self.pose.name} sysid {self.sysid}: the new legs were not started "
                                    f"(no answer to DO_SET_MISSION_CURRENT or MISSION_SET_CURRENT "
                                    f"{self.start_seq})")
                return
            else:
                self._set_current()
        if self._flyer is not None:
            self._flyer.tick()
            self._take_result()

    def _take_result(self) -> None:
        r = self._flyer.result if self._flyer is not None else None
        if r is None or self.result is not None:
            return
        self.result = r
        self.state = RetaskStep.ARRIVED if r.ok else RetaskStep.FAILED
        self.sink.event("retask_result", r.to_dict())
