"""Live per-vehicle progress for the terminal (standard library only).

On a terminal, ``VehicleProgress`` keeps one status line per vehicle and redraws the block in
place (at most ``refresh_s`` apart); elsewhere (a pipe, a log file, CI) it prints plain lines:
a vehicle's line when its state changes, and otherwise at most every ``plain_every_s``, so a
long wait is never silent and a log is never flooded.

A line is keyed by what the progress callback hears as the vehicle: its name (the operations
API; names are unique in a run, sysids only within a link) or, for older callers, its sysid.
"""

from __future__ import annotations

import re
import sys
import time
from typing import Any, Callable, Iterable, Mapping, TextIO


def vehicle_label(name: str, sysid: int, link: str | None = None) -> str:
    """How a vehicle is named on its line: ``uav1 sysid 1``, or ``a1 north:1`` on a labelled link
    (the ``<label>:<sysid>`` that ``replay --vehicle`` takes)."""
    return f"{name} sysid {sysid}" if link is None else f"{name} {link}:{sysid}"


class VehicleProgress:
    """``names`` maps each key progress will hear to the vehicle: a vehicle name -> the text its
    line starts with (see ``for_vehicles``), or a sysid -> the vehicle's name (shown as
    ``<name> sysid <sysid>``). Lines are in the order of ``names`` (sysid keys: by sysid)."""

    def __init__(self, names: Mapping[Any, str], *, stream: TextIO | None = None, tty: bool | None = None,
                 refresh_s: float = 0.2, plain_every_s: float = 10.0, clock: Callable[[], float] = time.monotonic):
        self.names = dict(names)
        self._place = {k: i for i, k in enumerate(self.names)}
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty() if tty is None else tty
        self.refresh_s = refresh_s
        self.plain_every_s = plain_every_s
        self.clock = clock
        self.lines: dict[Any, str] = {s: "waiting" for s in names}
        self._state: dict[Any, str] = {}
        self._printed_at: dict[Any, float] = {}
        self._drawn = 0
        self._drawn_at = -1e18

    @classmethod
    def for_vehicles(cls, vehicles: Iterable[Any], links: Mapping[str, str] | None = None,
                     **kw: Any) -> "VehicleProgress":
        """One line per vehicle (VehiclePoses or Missions), keyed by vehicle name, labelled
        ``<name> sysid <sysid>`` or, for a vehicle of a labelled link (``links``: vehicle name ->
        label), ``<name> <label>:<sysid>``."""
        links = links or {}
        names = {}
        for v in vehicles:
            name = getattr(v, "name", None) or v.vehicle
            names[name] = vehicle_label(name, v.sysid, links.get(name))
        return cls(names, **kw)

    @staticmethod
    def _state_of(text: str) -> str:
        """What makes a status new for the plain display: the text without its numbers (so a
        new reason from the autopilot is shown, a new count of seconds is not), and only the
        word 'flying' while the vehicle flies (its distance changes all the time)."""
        if text.startswith("flying"):
            return "flying"
        return re.sub(r"[-+]?\d+(\.\d+)?", "#", text)

    def __call__(self, key: Any, text: str) -> None:
        self.update(key, text)

    def update(self, key: Any, text: str) -> None:
        self.lines[key] = text
        now = self.clock()
        if self.tty:
            if now - self._drawn_at >= self.refresh_s:
                self._draw(now)
            return
        state = self._state_of(text)
        if state != self._state.get(key) or now - self._printed_at.get(key, -1e18) >= self.plain_every_s:
            self._state[key] = state
            self._printed_at[key] = now
            print(f"  {self._label(key)}: {text}", file=self.stream, flush=True)

    def _label(self, key: Any) -> str:
        name = self.names.get(key)
        if isinstance(key, int):
            return f"{name} sysid {key}" if name else f"sysid {key}"
        return name or str(key)

    def _order(self, key: Any) -> tuple:
        if isinstance(key, int):
            return (0, key, "")
        return (1, self._place.get(key, len(self._place)), str(key))

    def _draw(self, now: float) -> None:
        out = []
        if self._drawn:
            out.append(f"\x1b[{self._drawn}F")          # back to the first line of the block
        width = max((len(self._label(s)) for s in self.lines), default=0)
        for s in sorted(self.lines, key=self._order):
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
