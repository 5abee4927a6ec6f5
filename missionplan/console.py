"""Live per-vehicle progress for the terminal (standard library only).

On a terminal, ``VehicleProgress`` keeps one status line per vehicle and redraws the block in
place (at most ``refresh_s`` apart); elsewhere (a pipe, a log file, CI) it prints plain lines:
a vehicle's line when its state changes, and otherwise at most every ``plain_every_s``, so a
long wait is never silent and a log is never flooded.

A line is a vehicle of the run (``run.RunVehicle``: progress hears the vehicle value), named
as ``RunVehicle.label`` gives it (``uav1 sysid 1``, ``a1 north:1`` on a labelled link); names are
unique in a run, so the vehicle's name keys its line.
"""

from __future__ import annotations

import re
import sys
import time
from typing import Callable, Iterable, TextIO

from .run import RunVehicle


class VehicleProgress:
    """One line per vehicle of ``vehicles`` (the run's, in its order); call it with
    ``(vehicle, text)``."""

    def __init__(self, vehicles: Iterable[RunVehicle], *, stream: TextIO | None = None, tty: bool | None = None,
                 refresh_s: float = 0.2, plain_every_s: float = 10.0, clock: Callable[[], float] = time.monotonic):
        self.names = {v.name: v.label for v in vehicles}      # vehicle name -> its line's label
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty() if tty is None else tty
        self.refresh_s = refresh_s
        self.plain_every_s = plain_every_s
        self.clock = clock
        self.lines: dict[str, str] = {name: "waiting" for name in self.names}
        self._state: dict[str, str] = {}
        self._printed_at: dict[str, float] = {}
        self._drawn = 0
        self._drawn_at = -1e18
        self._dirty = False              # updated since the block was last drawn

    @staticmethod
    def _state_of(text: str) -> str:
        """What makes a status new for the plain display: the text without its numbers (so a
        new reason from the autopilot is shown, a new count of seconds is not), and only the
        word 'flying' while the vehicle flies (its distance changes all the time)."""
        if text.startswith("flying"):
            return "flying"
        return re.sub(r"[-+]?\d+(\.\d+)?", "#", text)

    def __call__(self, vehicle: RunVehicle, text: str) -> None:
        self.update(vehicle, text)

    def update(self, vehicle: RunVehicle, text: str) -> None:
        key = vehicle.name
        self.names.setdefault(key, vehicle.label)
        self.lines[key] = text
        self._dirty = True
        now = self.clock()
        if self.tty:
            if now - self._drawn_at >= self.refresh_s:
                self._draw(now)
            return
        state = self._state_of(text)
        if state != self._state.get(key) or now - self._printed_at.get(key, -1e18) >= self.plain_every_s:
            self._state[key] = state
            self._printed_at[key] = now
            print(f"  {self.names[key]}: {text}", file=self.stream, flush=True)

    def _draw(self, now: float) -> None:
        out = []
        if self._drawn:
            out.append(f"\x1b[{self._drawn}F")          # back to the first line of the block
        width = max((len(self.names[k]) for k in self.lines), default=0)
        for k, text in self.lines.items():                # in the run's order
            out.append(f"\x1b[2K  {self.names[k].ljust(width)}  {text}\n")
        self.stream.write("".join(out))
        self.stream.flush()
        self._drawn = len(self.lines)
        self._drawn_at = now
        self._dirty = False

    def finish(self) -> None:
        """Draw the last state of every vehicle (terminal) so the block ends complete, and
        leave it there: what is printed after it stays, and later updates start a new block
        below (they never move up over the lines printed in between)."""
        if self.tty and self.lines and (self._dirty or self._drawn):
            self._draw(self.clock())
        self._drawn = 0


class StageProgress:
    """One status line, rewritten in place, for the stages of a long computation (terminal only:
    ``for_terminal`` returns None elsewhere, so pipes and logs keep just the results)."""

    def __init__(self, stream: TextIO, clock: Callable[[], float] = time.monotonic):
        self.stream = stream
        self.clock = clock
        self.t0 = clock()

    @classmethod
    def for_terminal(cls, stream: TextIO | None = None) -> "StageProgress | None":
        stream = stream or sys.stdout
        return cls(stream) if stream.isatty() else None

    def __call__(self, text: str) -> None:
        self.stream.write(f"\r\x1b[2K  {text} ... ({self.clock() - self.t0:.1f} s)")
        self.stream.flush()

    def done(self) -> None:
        self.stream.write("\r\x1b[2K")
        self.stream.flush()
