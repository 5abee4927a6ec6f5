"""One select loop that runs step machines over open links.

A step machine (``upload.UploadJob``, ``upload.HeartbeatWait``, ``flight.Flyer``) owns one
vehicle, has no socket and no clock of its own, and offers::

    sysid: int                        the vehicle it talks to
    done: bool
    handle(msg_name, fields)          a frame from that vehicle
    tick()                            time passed (reads its injected now())
    deadline() -> float               the latest time tick() should next run (monotonic s)
    fail(message)                     end it: its link broke

Several machines may share a sysid (a vehicle's flight and its terrain server): each hears
every frame of that sysid. ``drive`` feeds every machine the frames of its sysid on its link, ticks them, and sleeps in
``select`` until a frame arrives or the nearest deadline (at most ``max_wait_s``), so a slow or
dead vehicle never holds the others up. A link that breaks fails the machines on it, alone.
``KeyboardInterrupt`` propagates; the caller decides what the unfinished machines report.
"""

from __future__ import annotations

import select
import time
from typing import Any, Protocol, Sequence

from ..errors import LinkError
from .link import Link

__all__ = ["Step", "drive"]


class Step(Protocol):
    sysid: int

    @property
    def done(self) -> bool: ...

    def handle(self, msg_name: str, fields: dict[str, Any]) -> None: ...

    def tick(self) -> None: ...

    def deadline(self) -> float: ...

    def fail(self, message: str) -> None: ...


def drive(groups: Sequence[tuple[Link, Sequence[Any]]], *, max_wait_s: float = 0.05) -> None:
    """Run every step machine until all are done (see the module doc)."""
    live: list[tuple[Link, dict[int, list[Any]], list[Any]]] = []
    for link, steps in groups:
        by_sysid: dict[int, list[Any]] = {}
        for s in steps:
            by_sysid.setdefault(s.sysid, []).append(s)
        for s in steps:
            # a HEARTBEAT heard before this machine existed (links are shared by phases)
            hb = link.heartbeat_fields.get(s.sysid)
            if hb is not None and not s.done:
                s.handle("HEARTBEAT", dict(hb))
        live.append((link, by_sysid, list(steps)))
    while live:
        waits = []
        for entry in list(live):
            link, _, steps = entry
            for s in steps:
                if not s.done:
                    s.tick()
            pending = [s for s in steps if not s.done]
            if not pending:
                live.remove(entry)
                continue
            waits.append(min(s.deadline() for s in pending))
        if not live:
            break
        wait = min(max(min(waits) - time.monotonic(), 0.0), max_wait_s)
        try:
            select.select([g[0] for g in live], [], [], wait)
        except (OSError, ValueError):
            pass                          # a closed socket: its recv below says why
        for entry in list(live):
            link, by_sysid, steps = entry
            try:
                for fr in link.recv(0.0):    # recv also keeps our GCS heartbeat going
                    for s in by_sysid.get(fr.sysid, ()):
                        if not s.done:
                            s.handle(fr.msg_name, fr.fields)
            except LinkError as exc:
                for s in steps:
                    if not s.done:
                        s.fail(str(exc))
                live.remove(entry)
