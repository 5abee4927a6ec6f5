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

import math
import select
import time
from typing import Any, Callable, Protocol, Sequence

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


def drive(groups: Sequence[tuple[Link, Sequence[Any]]], *, max_wait_s: float = 0.05,
          until: Callable[[], bool] | None = None, replay_heartbeats: bool = True) -> None:
    """Run every step machine until all are done (see the module doc), or until ``until()``
    holds (asked after each pass: the machines not done are left as they are, to be driven
    again). ``replay_heartbeats`` False: a machine is not first handed the HEARTBEAT its link
    heard before it existed (a watcher must not take an old HEARTBEAT for a live one).

    One pass of the loop: tick the machines whose deadline has come or that were just handed
    frames, send the GCS heartbeats that are due, sleep in one ``select`` over every link until
    a frame or the nearest deadline, then read each link that has something: one datagram for
    a link of one vehicle (a syscall fewer per pass than reading until a read finds nothing),
    up to one per vehicle on a shared link.
    """
    live: list[tuple[Link, dict[int, list[Any]], list[Any]]] = []
    for link, steps in groups:
        by_sysid: dict[int, list[Any]] = {}
        for s in steps:
            by_sysid.setdefault(s.sysid, []).append(s)
        for s in steps:
            # a HEARTBEAT heard before this machine existed (links are shared by phases)
            hb = link.heartbeat_fields.get(s.sysid) if replay_heartbeats else None
            if hb is not None and not s.done:
                s.handle("HEARTBEAT", dict(hb))
        live.append((link, by_sysid, list(steps)))
    touched: set[int] = set()                 # id() of machines handed frames since their tick
    due: dict[int, float] = {}                # id() -> the deadline it gave after its last tick
    while live:
        now = time.monotonic()
        nearest = math.inf
        for entry in list(live):
            pending = False
            for s in entry[2]:
                if s.done:
                    continue
                k = id(s)
                d = due.get(k, -math.inf)
                if d <= now or k in touched:
                    s.tick()
                    if s.done:
                        continue
                    due[k] = d = s.deadline()
                pending = True
                if d < nearest:
                    nearest = d
            if not pending:
                live.remove(entry)
        touched.clear()
        if not live or (until is not None and until()):
            break
        wait = min(max(nearest - time.monotonic(), 0.0), max_wait_s)
        for entry in list(live):
            try:
                # our GCS heartbeat before sleeping: a vehicle behind udpout learns our address
                # from it, so the first pass must not wait for an answer before sending it
                entry[0].keepalive()
            except LinkError as exc:
                _fail(entry, live, exc)
            if entry[0].pending:
                wait = 0.0
        if not live:
            break
        try:
            readable = set(select.select([g[0] for g in live], [], [], wait)[0])
        except (OSError, ValueError):
            readable = {g[0] for g in live}   # a closed socket: its recv below says why
        for entry in list(live):
            link, by_sysid, steps = entry
            try:
                if link not in readable and not link.pending:
                    continue
                for fr in link.recv_ready(len(by_sysid)):
                    for s in by_sysid.get(fr.sysid, ()):
                        if not s.done:
                            s.handle(fr.msg_name, fr.fields)
                            touched.add(id(s))
            except LinkError as exc:
                _fail(entry, live, exc)


def _fail(entry: tuple, live: list, exc: LinkError) -> None:
    """A link broke: the machines on it fail, the others go on."""
    for s in entry[2]:
        if not s.done:
            s.fail(str(exc))
    if entry in live:
        live.remove(entry)
