"""Bringing vehicles back: the Ctrl-C outcome of a flight and the autopilot-RTL step machine.

``Returner`` tells one vehicle to return to launch (the autopilot's RTL) and watches until its
HEARTBEAT shows the mode; ``FlightInterrupted`` carries what a Ctrl-C left behind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from ..types import EventSink, NullSink
from .flight import (MAV_CMD_NAV_RETURN_TO_LAUNCH, FlightResult, Now, Send, VehicleNow, command_long,
                     is_rtl_mode, mode_name)
from .mavlink_names import MAV_RESULT


class FlightInterrupted(KeyboardInterrupt):
    """Ctrl-C during a flight: ``now`` says where each vehicle was, ``choice`` what was done
    ('hold': left as they were; 'rtl': told to return), ``returns`` each return's outcome."""

    def __init__(self, results: list[FlightResult], now: list[VehicleNow], choice: str,
                 returns: list["Returner"] | None = None):
        super().__init__("interrupted")
        self.results, self.now, self.choice, self.returns = results, now, choice, list(returns or [])


@dataclass
class Returner:
    """Tell one vehicle to return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH: the autopilot's RTL),
    re-sent until acknowledged; done once its HEARTBEAT shows the RTL mode (or ``confirm_s``
    after an accepting ACK), failed after ``timeout_s``. A step machine like ``Flyer``."""

    vehicle: str
    sysid: int
    autopilot: str
    now: Now
    send: Send
    sink: EventSink = field(default_factory=NullSink)
    timeout_s: float = 5.0
    resend_s: float = 1.0
    confirm_s: float = 2.0
    ok: bool | None = None
    text: str = ""

    def __post_init__(self) -> None:
        self._started = self.now()
        self._accepted_at: float | None = None
        self._sent_at = -math.inf
        self._send()

    @property
    def done(self) -> bool:
        return self.ok is not None

    def deadline(self) -> float:
        return self.now() + 0.05

    def _send(self) -> None:
        self._sent_at = self.now()
        self.send("COMMAND_LONG", command_long(self.sysid, MAV_CMD_NAV_RETURN_TO_LAUNCH))

    def _end(self, ok: bool, text: str) -> None:
        if self.ok is None:
            self.ok, self.text = ok, text
            self.sink.event("flight_return", {"vehicle": self.vehicle, "sysid": self.sysid, "ok": ok,
                                              "text": text})

    def handle(self, msg_name: str, f: Mapping[str, Any]) -> None:
        if self.done:
            return
        if msg_name == "COMMAND_ACK" and int(f.get("command", -1)) == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = int(f.get("result", -1))
            if result == 0:
                self._accepted_at = self._accepted_at or self.now()
            elif result not in (5,):                       # IN_PROGRESS: wait
                self._end(False, f"return refused: {MAV_RESULT.get(result, result)}")
        elif msg_name == "HEARTBEAT" and is_rtl_mode(self.autopilot, f.get("custom_mode")):
            self._end(True, f"returning (mode {mode_name(self.autopilot, f.get('custom_mode'))})")

    def tick(self) -> None:
        if self.done:
            return
        now = self.now()
        if self._accepted_at is not None:
            if now - self._accepted_at > self.confirm_s:
                self._end(True, "return accepted")
        elif now - self._started > self.timeout_s:
            self._end(False, f"no answer to the return command within {self.timeout_s:g} s")
        elif now - self._sent_at > self.resend_s:
            self._send()

    def fail(self, message: str) -> None:
        self._end(False, message)
