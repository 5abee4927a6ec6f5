"""Live per-vehicle progress for the terminal (standard library only).

On a terminal, ``VehicleProgress`` keeps one status line per vehicle and redraws the block in
place (at most ``refresh_s`` apart); elsewhere (a pipe, a log file, CI) it prints plain lines:
a vehicle's line when its state changes, and otherwise at most every ``plain_every_s``, so a
long wait is never silent and a log is never flooded.
"""

from __future__ import annotations

import re
import sys
import time
from typing import Callable, TextIO


class VehicleProgress:
    def __init__(self, names: dict[int, str], *, stream: TextIO | None = None, tty: bool | None = None,
                 refresh_s: float = 0.2, plain_every_s: float = 10.0, clock: Callable[[], float] = time.monotonic):
        self.names = dict(names)
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty() if tty is None else tty
        self.refresh_s = refresh_s
        self.plain_every_s = plain_every_s
        self.clock = clock
        self.lines: dict[int, str] = {s: "waiting" for s in names}
        self._state: dict[int, str] = {}
        self._printed_at: dict[int, float] = {}
        self._drawn = 0
        self._drawn_at = -1e18

    @staticmethod
    def _state_of(text: str) -> str:
        """What makes a status new for the plain display: the text without its numbers (so a
        new reason from the autopilot is shown, a new count of seconds is not), and only the
        word 'flying' while the vehicle flies (its distance changes all the time)."""
        if text.startswith("flying"):
            return "flying"
        return re.sub(r"[-+]?\d+(\.\d+)?", "#", text)

    def __call__(self, sysid: int, text: str) -> None:
        self.update(sysid, text)

    def update(self, sysid: int, text: str) -> None:
        self.lines[sysid] = text
        now = self.clock()
        if self.tty:
            if now - self._drawn_at >= self.refresh_s:
                self._draw(now)
            return
        state = self._state_of(text)
        if state != self._state.get(sysid) or now - self._printed_at.get(sysid, -1e18) >= self.plain_every_s:
            self._state[sysid] = state
            self._printed_at[sysid] = now
            print(f"  {self._label(sysid)}: {text}", file=self.stream, flush=True)

    def _label(self, sysid: int) -> str:
        name = self.names.get(sysid)
        return f"{name} sysid {sysid}" if name else f"sysid {sysid}"

    def _draw(self, now: float) -> None:
        out = []
        if self._drawn:
            out.append(f"\x1b[{self._drawn}F")          # back to the first line of the block
        width = max((len(self._label(s)) for s in self.lines), default=0)
        for s in sorted(self.lines):
            out.append(f"\x1b[2K  {self._label(s).ljust(width)}  {self.lines[s]}\n")
        self.stream.write("".join(out))
        self.stream.flush()
        self._drawn = len(self.lines)
        self._drawn_at = now

    def finish(self) -> None:
        """Draw the last state of every vehicle (terminal) so the block ends complete."""
        if self.tty and self.lines:
            self._draw(self.clock())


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
