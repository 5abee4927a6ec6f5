"""Setting a vehicle's parameters (the MAVLink parameter protocol) as a step machine.

Like ``transfer`` and ``flight``: no socket, no clock of its own; fed the vehicle's frames with
``handle(msg_name, fields)`` and time with ``tick()``, it talks through an injected ``send``, so
``driver.drive`` runs it beside the others and tests drive it with a fake clock.

For each (name, value, MAV_PARAM_TYPE), in order: PARAM_SET, then wait for the vehicle's
PARAM_VALUE of that name (the protocol's answer to a PARAM_SET is the value the vehicle now
holds: the read-back). The value must equal the one asked for (as a float32); a vehicle that
keeps another value fails the step, one that does not answer within ``timeout_s`` is asked
again, ``retries`` times, then the step fails with TIMEOUT (an unknown parameter gets no
answer). ``result`` is set exactly once: ``ParamOutcome(ok, message, values)``.

Encoding of param_value: ArduPilot casts (the float carries the number: "C cast"), PX4 sends
integer parameters bytewise (the float's four bytes are the int32), as each announces in
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST / _BYTEWISE.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

__all__ = ["ParamStep", "ParamOutcome", "ParamWrite", "encode_param", "decode_param"]

_INT_TYPES = frozenset({1, 2, 3, 4, 5, 6})      # MAV_PARAM_TYPE UINT8 .. INT32


class ParamStep(enum.Enum):
    IDLE = "idle"
    WAIT_VALUE = "wait_value"
    DONE = "done"


@dataclass(frozen=True)
class ParamOutcome:
    ok: bool
    message: str
    values: dict[str, float] = field(default_factory=dict)    # as the vehicle reported them


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", float(v)))[0]


def encode_param(value: float, param_type: int, encoding: str) -> float:
    """The float to put in PARAM_SET.param_value (``encoding``: 'cast' or 'bytewise')."""
    if encoding == "bytewise" and param_type in _INT_TYPES:
        return struct.unpack("<f", struct.pack("<i", int(round(value))))[0]
    return _f32(value)


def decode_param(param_value: float, param_type: int, encoding: str) -> float:
    """The number a PARAM_VALUE.param_value carries."""
    if encoding == "bytewise" and int(param_type) in _INT_TYPES:
        return float(struct.unpack("<i", struct.pack("<f", float(param_value)))[0])
    return float(param_value)


class ParamWrite:
    """Set ``params`` [(name, value, MAV_PARAM_TYPE)] on vehicle ``sysid`` (see the module doc)."""

    def __init__(self, params: Sequence[tuple[str, float, int]], *, sysid: int, now: Callable[[], float],
                 send: Callable[[str, dict[str, Any]], None], encoding: str = "cast",
                 timeout_s: float = 1.0, retries: int = 5, name: str | None = None, compid: int = 1):
        self.params = [(str(n), float(v), int(t)) for n, v, t in params]
        self.sysid = int(sysid)
        self.compid = int(compid)
        self.now = now
        self._send = send
        self.encoding = encoding
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.name = name or f"sysid {sysid}"
        self.step = ParamStep.IDLE
        self.index = 0
        self.tries = 0
        self._deadline = math.inf
        self.values: dict[str, float] = {}
        self.result: ParamOutcome | None = None

    @property
    def done(self) -> bool:
        return self.result is not None

    def deadline(self) -> float:
        return self._deadline if not self.done else self.now()

    def start(self) -> None:
        if self.step is not ParamStep.IDLE:
            return
        if not self.params:
            self._finish(True, f"{self.name}: no parameters to set")
            return
        self.step = ParamStep.WAIT_VALUE
        self._set_current()

    def _set_current(self) -> None:
        name, value, ptype = self.params[self.index]
        self.tries += 1
        self._send("PARAM_SET", {"target_system": self.sysid, "target_component": self.compid,
                                 "param_id": name.encode("ascii"),
                                 "param_value": encode_param(value, ptype, self.encoding),
                                 "param_type": ptype})
        self._deadline = self.now() + self.timeout_s

    def _finish(self, ok: bool, message: str) -> None:
        if self.result is None:
            self.step = ParamStep.DONE
            self.result = ParamOutcome(ok, " ".join(message.split()), dict(self.values))

    def fail(self, message: str) -> None:
        self._finish(False, f"{self.name}: {message}")

    def handle(self, msg_name: str, fields: Mapping[str, Any]) -> None:
        if self.step is ParamStep.IDLE:
            self.start()
        if self.done or msg_name != "PARAM_VALUE":
            return
        pid = fields.get("param_id", b"")
        if isinstance(pid, bytes):
            pid = pid.decode("ascii", "replace")
        pid = str(pid).rstrip("\x00")
        name, value, ptype = self.params[self.index]
        if pid != name:
            return                       # another parameter's announcement
        got = decode_param(float(fields.get("param_value", math.nan)),
                           int(fields.get("param_type", ptype)), self.encoding)
        self.values[name] = got
        if not math.isclose(_f32(got), _f32(value), rel_tol=0.0, abs_tol=1e-6 * max(1.0, abs(value))):
            self._finish(False, f"{self.name}: {name} set to {value:g} but the vehicle reports {got:g}")
            return
        self.index += 1
        self.tries = 0
        if self.index == len(self.params):
            self._finish(True, f"{self.name}: {len(self.params)} parameter(s) set and read back")
        else:
            self._set_current()

    def tick(self) -> None:
        if self.step is ParamStep.IDLE:
            self.start()
        if self.done or self.now() < self._deadline:
            return
        name = self.params[self.index][0]
        if self.tries > self.retries:
            self._finish(False, f"{self.name}: no PARAM_VALUE for {name} after {self.tries} PARAM_SET "
                                "(is it a parameter of this autopilot?)")
            return
        self._set_current()
