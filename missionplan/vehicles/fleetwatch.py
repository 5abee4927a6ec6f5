"""Watching the fleet in the air: each vehicle back on its pad, and the separation between them.

Two parts on the flight's driver loop (``vehicles.driver``), fed the vehicles' own telemetry:

* ``Tracker`` -- one step machine per vehicle, beside its ``Flyer`` for the whole flight: it
  hears every position and HEARTBEAT of its sysid (the flyer stops listening once the pose is
  held), feeds them to the monitor and, for a mission that ends with a landing (NAV_LAND at the
  pad, or the autopilot's RTL), watches after the arrival until the vehicle is on the ground and
  disarmed: its ``landing`` says where it stopped against its pad (the mission's home).
* ``DepartureGate`` -- the fleet takes off together, as the plan's separation was predicted: a
  vehicle that is ready (its home reported, its pre-arm checks passing where SYS_STATUS says)
  waits until every vehicle still flying is ready too.
* ``SeparationMonitor`` -- the live minimum pairwise separation of the fleet from the latest
  position of each vehicle (not older than ``stale_s``): two vehicles are separated when they
  are ``horizontal_m`` apart horizontally or ``vertical_m`` vertically, checked while one of the
  two is airborne (``planning.separation``'s rule). Every ``report_every_s`` the closest pair goes
  to the log (event ``separation``) and to progress (the line ``separation``); below the
  minimum both vehicles are told to hold (ArduCopter LOITER, PX4 AUTO.LOITER: the autopilot
  brakes and holds its position) and the operator is told why, once per vehicle (event
  ``separation_hold``). Two vehicles seen on the ground closer than the minimum are not on the
  plan's launch pads (a fleet sharing one home): the operator is told so (event
  ``separation_not_on_pads``) and that pair is not held for each other.

Altitudes are the vehicles' own heights above their homes (GLOBAL_POSITION_INT.relative_alt):
pads on level ground, as the plan assumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from ..geo import horizontal_distance_m
from ..types import EventSink, NullSink
from .flight import MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED, Now, Send

__all__ = ["gate_fleet", "DepartureGate", "Landing", "SeparationMonitor", "Tracker", "FleetLine", "hold_command", "lands", "monitor_for",
           "tracker_for", "watch_lines"]

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
COPTER_MODE_LOITER = 5
PX4_AUTO, PX4_AUTO_LOITER = 4, 3
AIRBORNE_M = 0.5              # above its home by more: airborne (the plan's rule)
LANDED_M = 0.5                # at most this high, disarmed: landed


@dataclass(frozen=True)
class FleetLine:
    """The progress line of the fleet as a whole (the console keys lines by ``name``)."""

    name: str = "separation"
    label: str = "separation"
    sysid: int = 0


def hold_command(autopilot: str | None, sysid: int) -> dict[str, Any]:
    """COMMAND_LONG fields of DO_SET_MODE to the autopilot's position hold."""
    if autopilot == "px4":
        p2, p3 = float(PX4_AUTO), float(PX4_AUTO_LOITER)
    else:
        p2, p3 = float(COPTER_MODE_LOITER), 0.0
    return dict(target_system=sysid, target_component=1, command=MAV_CMD_DO_SET_MODE, confirmation=0,
                param1=float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), param2=p2, param3=p3, param4=0.0,
                param5=0.0, param6=0.0, param7=0.0)


MAV_CMD_NAV_LOITER_UNLIM = 17


def lands(mission: Any) -> bool:
    """The mission ends with a landing (NAV_LAND, or the autopilot's RTL) that it reaches: a
    LOITER_UNLIM before it never ends (a plan without a hold time keeps its way back after the
    loiter, never flown)."""
    return (bool(mission.items) and int(mission.items[-1].command) in (MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH)
            and not any(int(it.command) == MAV_CMD_NAV_LOITER_UNLIM for it in mission.items))


@dataclass
class _Seen:
    lat_deg: float
    lon_deg: float
    alt_m: float
    at: float
    armed: bool


class SeparationMonitor:
    """The fleet's live separation (see the module doc). ``hold[name]()`` tells that vehicle to
    hold; ``min_seen`` is the least separation seen over the run (the ``Closest``-like tuple
    (distance m, (a, b))), None until two vehicles were within the vertical minimum in the air."""

    def __init__(self, horizontal_m: float, vertical_m: float, *, now: Now, sink: EventSink | None = None,
                 progress: Callable[[Any, str], None] | None = None, report_every_s: float = 1.0,
                 stale_s: float = 2.0):
        self.horizontal_m, self.vertical_m = float(horizontal_m), float(vertical_m)
        self.now, self.sink, self.progress = now, sink or NullSink(), progress
        self.report_every_s, self.stale_s = report_every_s, stale_s
        self.seen: dict[str, _Seen] = {}
        self.hold: dict[str, Callable[[], None]] = {}
        self.held: dict[str, str] = {}             # vehicle -> why it was told to hold
        self.min_seen: tuple[float, tuple[str, str]] | None = None
        self.together: set[tuple[str, str]] = set()   # pairs that stood closer than the minimum
        self._reported_at = -math.inf
        self._line = FleetLine()

    def _say(self, key: Any, text: str) -> None:
        if self.progress is not None:
            try:
                self.progress(key, text)
            except Exception:  # noqa: BLE001 - a display must never stop a flight
                pass

    def pair(self, a: str, b: str) -> tuple[float, float] | None:
        """(horizontal m, vertical m) between two vehicles' latest positions, or None."""
        p, q = self.seen.get(a), self.seen.get(b)
        if p is None or q is None:
            return None
        return (horizontal_distance_m(p.lat_deg, p.lon_deg, q.lat_deg, q.lon_deg), abs(p.alt_m - q.alt_m))

    def update(self, name: str, lat_deg: float, lon_deg: float, alt_m: float, armed: bool = True) -> None:
        now = self.now()
        self.seen[name] = _Seen(float(lat_deg), float(lon_deg), float(alt_m), now, bool(armed))
        me = self.seen[name]
        for other, q in list(self.seen.items()):
            if other == name or now - q.at > self.stale_s:
                continue
            key = tuple(sorted((name, other)))
            if not ((me.armed and me.alt_m > AIRBORNE_M) or (q.armed and q.alt_m > AIRBORNE_M)):
                if key not in self.together and self.pair(name, other)[0] < self.horizontal_m:
                    self._stood_together(key)
                continue
            h, v = self.pair(name, other)
            if v >= self.vertical_m:
                continue
            if self.min_seen is None or h < self.min_seen[0]:
                self.min_seen = (h, tuple(sorted((name, other))))
            if h < self.horizontal_m and key not in self.together:
                self._too_close(name, other, h, v)
        if now - self._reported_at >= self.report_every_s:
            self._report(now)

    def closest_now(self) -> tuple[float, tuple[str, str]] | None:
        now = self.now()
        best = None
        names = [n for n, s in self.seen.items() if now - s.at <= self.stale_s]
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                p, q = self.seen[a], self.seen[b]
                if not ((p.armed and p.alt_m > AIRBORNE_M) or (q.armed and q.alt_m > AIRBORNE_M)):
                    continue
                h, v = self.pair(a, b)
                if v < self.vertical_m and (best is None or h < best[0]):
                    best = (h, (a, b))
        return best

    def _report(self, now: float) -> None:
        self._reported_at = now
        c = self.closest_now()
        if c is None:
            return
        self.sink.event("separation", {"min_m": c[0], "vehicles": list(c[1]),
                                       "min_seen_m": None if self.min_seen is None else self.min_seen[0],
                                       "horizontal_m": self.horizontal_m, "vertical_m": self.vertical_m})
        self._say(self._line, f"closest {c[0]:.1f} m ({c[1][0]} and {c[1][1]}); least so far "
                              f"{self.min_seen[0]:.1f} m; minimum {self.horizontal_m:g} m")

    def _stood_together(self, key: tuple[str, str]) -> None:
        """Two vehicles on the ground closer than the minimum are not on launch pads of the
        plan: their flights were never separated, and holding them would not separate them."""
        self.together.add(key)
        text = (f"{key[0]} and {key[1]} stand {self.pair(*key)[0]:.1f} m apart on the ground, under the "
                f"separation minimum: not on their launch pads; not held for each other")
        self.sink.event("separation_not_on_pads", {"vehicles": list(key), "text": text})
        self._say(self._line, text)

    def _too_close(self, a: str, b: str, h: float, v: float) -> None:
        for me, other in ((a, b), (b, a)):
            if me in self.held:
                continue
            why = (f"holding: {h:.1f} m from {other} horizontally and {v:.1f} m vertically, under the "
                   f"separation minimum ({self.horizontal_m:g} m horizontal or {self.vertical_m:g} m vertical)")
            self.held[me] = why
            hold = self.hold.get(me)
            if hold is not None:
                hold()
            self.sink.event("separation_hold", {"vehicle": me, "other": other, "horizontal_m": h,
                                                "vertical_m": v, "text": why})
            self._say(self._line, f"{me} told to hold: {why}")

    def summary(self) -> dict[str, Any]:
        return {"horizontal_m": self.horizontal_m, "vertical_m": self.vertical_m,
                "min_seen_m": None if self.min_seen is None else self.min_seen[0],
                "min_pair": None if self.min_seen is None else list(self.min_seen[1]),
                "held": dict(self.held)}


class DepartureGate:
    """Open once every flyer that has not ended is ready to arm (then open for good)."""

    def __init__(self, flyers: list[Any] | None = None):
        self.flyers: list[Any] = list(flyers or [])
        self.ready: set[int] = set()
        self.open = False

    def may_go(self, flyer: Any) -> bool:
        if self.open:
            return True
        if flyer.t.prearm_ok is False:
            return False
        self.ready.add(id(flyer))
        self.open = all(f.done or id(f) in self.ready for f in self.flyers)
        return self.open


@dataclass(frozen=True)
class Landing:
    """Where a vehicle stopped after its return: ``ok`` landed and disarmed (within the watch)."""

    vehicle: str
    ok: bool
    pad_distance_m: float | None
    text: str


@dataclass
class Tracker:
    """One vehicle's positions for the monitor, and its landing watched after the arrival (see
    the module doc). ``flyer`` is its ``Flyer`` (done once the pose is held or failed)."""

    vehicle: str
    sysid: int
    flyer: Any
    lands: bool
    pad: tuple[float, float]                 # (lat, lon): the mission's home
    now: Now
    send: Send
    monitor: SeparationMonitor | None = None
    autopilot: str | None = None
    sink: EventSink = field(default_factory=NullSink)
    progress: Callable[[Any, str], None] | None = None
    progress_key: Any = None
    timeout_s: float = 600.0                 # wall s after the arrival to be down and disarmed
    landing: Landing | None = None

    def __post_init__(self) -> None:
        self.armed = False
        self.was_armed = False
        self.pos: tuple[float, float, float] | None = None
        self._arrived_at: float | None = None
        self._ended = False
        if self.monitor is not None:
            self.monitor.hold[self.vehicle] = self.hold

    @property
    def done(self) -> bool:
        return self._ended

    def deadline(self) -> float:
        return self.now() + 0.1

    def hold(self) -> None:
        self.send("COMMAND_LONG", hold_command(self.autopilot or getattr(self.flyer, "autopilot", None), self.sysid))

    def handle(self, msg_name: str, f: dict[str, Any]) -> None:
        if self._ended:
            return
        if msg_name == "HEARTBEAT":
            self.armed = bool(int(f.get("base_mode", 0)) & MAV_MODE_FLAG_SAFETY_ARMED)
            self.was_armed = self.was_armed or self.armed
        elif msg_name == "GLOBAL_POSITION_INT" and (f["lat"] or f["lon"]):     # 0, 0: no fix yet
            self.pos = (f["lat"] / 1e7, f["lon"] / 1e7, f["relative_alt"] / 1000.0)
            if self.monitor is not None:
                self.monitor.update(self.vehicle, *self.pos, armed=self.armed)

    def _say(self, text: str) -> None:
        if self.progress is not None:
            try:
                self.progress(self.progress_key, text)
            except Exception:  # noqa: BLE001
                pass

    def _end(self, ok: bool, text: str) -> None:
        d = None
        if self.pos is not None:
            d = horizontal_distance_m(self.pos[0], self.pos[1], self.pad[0], self.pad[1])
        self.landing = Landing(self.vehicle, ok, d, text if d is None else f"{text}, {d:.2f} m from its pad")
        self._ended = True
        self.sink.event("landing", {"vehicle": self.vehicle, "sysid": self.sysid, "ok": ok,
                                    "pad_distance_m": d, "text": self.landing.text})
        self._say(self.landing.text)

    def tick(self) -> None:
        if self._ended or not self.flyer.done:
            return
        result = self.flyer.result
        if not self.lands or result is None or not result.ok:
            self._ended = True               # nothing more to watch: held forever, or failed
            return
        now = self.now()
        if self._arrived_at is None:
            self._arrived_at = now
            self._say("holding its pose, then back to its pad")
        if self.was_armed and not self.armed and self.pos is not None and self.pos[2] <= LANDED_M:
            self._end(True, "landed and disarmed")
        elif now - self._arrived_at > self.timeout_s:
            self._end(False, f"not landed and disarmed {self.timeout_s:g} s after its arrival")

    def fail(self, message: str) -> None:
        if not self._ended:
            self._end(False, message)


def gate_fleet(flyers: list[Any]) -> DepartureGate | None:
    """Give a fleet of more than one flyer its departure gate."""
    if len(flyers) < 2:
        return None
    gate = DepartureGate(flyers)
    for fl in flyers:
        fl.gate = gate
    return gate


def monitor_for(deployment: Any, sink: EventSink, progress: Any) -> SeparationMonitor:
    """The separation monitor of a flight, at the plan's minimum (fleet.toml ``[launch]``, else
    the default 5 m horizontal or 3 m vertical)."""
    import time

    rec = getattr(getattr(deployment, "transit", None), "separation", None) or {}
    m = rec.get("minimum") or {}
    return SeparationMonitor(m.get("horizontal_m", 5.0), m.get("vertical_m", 3.0), now=time.monotonic,
                             sink=sink, progress=progress)


def tracker_for(flyer: Any, mission: Any, link: Any, monitor: SeparationMonitor | None, progress: Any,
                key: Any, landing: bool = True) -> Tracker:
    """A vehicle's tracker on its link: its pad is the mission's home; ``landing`` False: it
    ends with the flight (another watch follows the vehicle down)."""
    import time

    return Tracker(mission.vehicle, mission.sysid, flyer, landing and lands(mission),
                   (mission.home_lat_deg, mission.home_lon_deg),
                   now=time.monotonic, send=(lambda n, f, _l=link, _s=mission.sysid: _l.send(_s, n, **f)),
                   monitor=monitor, autopilot=mission.autopilot, sink=link.sink, progress=progress,
                   progress_key=key)


def watch_lines(landings: Any, separation: Any) -> list[str]:
    """One line per landing watched, and the least separation the monitor saw."""
    out = [f"{name}: {'' if ld.ok else 'NOT '}{ld.text}" for name, ld in landings.items()]
    s = separation
    if s and s.get("min_seen_m") is not None:
        out.append(f"separation: least {s['min_seen_m']:.1f} m ({' and '.join(s['min_pair'])}), "
                   f"minimum {s['horizontal_m']:g} m horizontal or {s['vertical_m']:g} m vertical"
                   + (f"; told to hold: {', '.join(s['held'])}" if s["held"] else ""))
    return out
