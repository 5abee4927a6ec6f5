"""The watch after the arrival: a fleet that holds its poses is watched until it has landed, the
time given has passed or the operator stops it; a vehicle lost on the way is answered by the
policy, re-planning the survivors and re-tasking them in flight, or leaving them as they are.

    GroundStation.upload_and_fly(..., watch=WatchOptions(...)) -> FlightReport.watch: WatchReport

One phase of the façade (``operations``), called after every vehicle has arrived or failed; it
drives step machines on the station's links like the flight does:

1. **watching**: a ``vehicles.watch.Watcher`` per arrived vehicle (heartbeats, the mission's
   modes, a disarm in the air, the battery against the operator's reserve), all on one driver
   loop until a loss, the end of the watch, or every vehicle landed;
2. **a loss** is recorded (``/run/vehicle_lost``: reason, times, where it was, the autopilot's
   words) and shown; with ``on_loss='hold'`` the survivors are left where they are and watched on;
3. **re-planning** (``on_loss='replan'``): ``planning.replan.replan`` plans the survivors from the
   plan's own inputs (:class:`ReplanInputs`: its targets, fleet, seed, clusters, airspace and
   terrain) and from where they are now; the result is recorded (``/run/replan``, its map layers
   on ``/replan/geo``);
4. **re-tasking**: the survivors' new missions, built by the station's mission policy, are
   uploaded through the station (``GroundStation.upload``: the same read-back verification, the
   missions and their acknowledgements recorded as the first upload's), then flown by a
   ``vehicles.retask.Retasker`` each (DO_SET_MISSION_CURRENT to the new legs, then the flight's
   arrival check), watched all the while; the timings (``/run/retask``) go from the lost
   vehicle's last HEARTBEAT to the missions verified and to every survivor arrived. A loss
   during a re-task starts the next re-plan with the vehicles that remain.

Ctrl-C during the watch ends it (the normal way to end a watch without ``watch_s``): the station's
``on_interrupt`` hears every vehicle's state and answers 'hold' or 'rtl' (the armed ones told to
return, ``vehicles.returning.Returner``), and the report says which.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from .errors import InputError, LinkError
from .types import Deployment, Mission, UploadResult
from .vehicles.flight import FlightResult, FlightSettings
from .vehicles.watch import Loss, Watcher, WatchSettings, WatchStep

GroundStation = Any                   # operations.GroundStation (which imports this module)

__all__ = ["WatchOptions", "ReplanInputs", "Retask", "WatchReport", "watch_fleet", "ON_LOSS"]

ON_LOSS = ("replan", "hold")


@dataclass(frozen=True)
class ReplanInputs:
    """What the survivors are planned from: the first plan's own inputs."""

    targets: Any                      # types.Targets
    fleet: Any                        # types.FleetSpec
    seed: int = 0
    clusters: int | None = None
    airspace: Any = None              # the AirspaceSpec planned in
    terrain: Any = None               # the planning.terrain.Dem planned over

    @classmethod
    def from_plan(cls, plan: Mapping[str, Any], deployment: Deployment, *, where: str = "the plan",
                  targets_path: str | None = None) -> "ReplanInputs":
        """From a plan.json document: its targets file (``targets_path``, else the one it names,
        unchanged: the same sha256), its fleet, seed and clusters, the deployment's airspace and
        the DEM it was made over. InputError naming what is missing."""
        from .planning.fleet import fleet_from_dict
        from .planning.targets import read_targets

        inputs = plan.get("inputs") or {}
        rec = inputs.get("targets") or {}
        path = targets_path or rec.get("file")
        if not path or not Path(str(path)).is_file():
            raise InputError(f"{where}: re-planning needs the plan's targets file {rec.get('file')!r}, which is "
                             "not there (give --targets CSV, or --on-loss hold)")
        targets = read_targets(path)
        if targets_path is None and rec.get("sha256") and targets.sha256 != rec["sha256"]:
            raise InputError(f"{where}: the targets file {path} changed since the plan was made (sha256 differs): "
                             "give --targets CSV to re-plan from it anyway, or --on-loss hold")
        if "fleet" not in inputs:
            raise InputError(f"{where}: no inputs.fleet to re-plan the survivors from")
        fleet = fleet_from_dict(inputs["fleet"], f"{where}, inputs.fleet")
        terrain = None
        if inputs.get("terrain"):
            from .planning.terrain import open_dem

            dem_rec = inputs["terrain"]
            if not Path(str(dem_rec.get("file", ""))).is_file():
                raise InputError(f"{where}: re-planning needs the DEM {dem_rec.get('file')!r}, which is not there")
            terrain = open_dem(dem_rec["file"])
        return cls(targets=targets, fleet=fleet, seed=int(inputs.get("seed") or 0),
                   clusters=inputs.get("clusters_requested"), airspace=deployment.airspace, terrain=terrain)


@dataclass(frozen=True)
class WatchOptions:
    on_loss: str = "replan"                       # 'replan' | 'hold'
    watch_s: float | None = None                  # None: until landed, or stopped (Ctrl-C)
    settings: WatchSettings = field(default_factory=WatchSettings)
    replan_from: ReplanInputs | None = None       # needed for 'replan'
    on_start: Callable[[Sequence[str]], None] | None = None   # hears the watched vehicles' names
    say: Callable[[str], None] | None = None      # hears the watch's lines (a loss, a re-plan)
    end_when: Callable[["WatchReport"], bool] | None = None   # asked after each loss: True ends the watch

    def __post_init__(self) -> None:
        if self.on_loss not in ON_LOSS:
            raise InputError(f"on_loss {self.on_loss!r}: expected one of {', '.join(ON_LOSS)}")
        if self.on_loss == "replan" and self.replan_from is None:
            raise InputError("on_loss 'replan': the plan's inputs to re-plan from are needed (replan_from)")


@dataclass
class Retask:
    """One re-plan and the re-task of the survivors after it."""

    replan: Any                                   # planning.replan.Replan
    uploads: list[UploadResult]
    flights: list[FlightResult]
    last_heartbeat_s: float | None                # monotonic s: the lost vehicle's last HEARTBEAT
    noticed_s: float
    verified_s: float                             # every new mission verified by read-back
    arrived_s: float | None                       # every survivor at its new pose (None: not all)

    @property
    def ok(self) -> bool:
        return all(u.ok for u in self.uploads) and all(f.ok for f in self.flights) and \
            len(self.flights) == len(self.uploads)

    def timings(self) -> dict[str, float | None]:
        start = self.last_heartbeat_s if self.last_heartbeat_s is not None else self.noticed_s
        return {"noticed_s": self.noticed_s - start, "verified_s": self.verified_s - start,
                "arrived_s": None if self.arrived_s is None else self.arrived_s - start}


@dataclass
class WatchReport:
    watched: list[str]
    losses: list[Loss] = field(default_factory=list)
    retasks: list[Retask] = field(default_factory=list)
    ended: str = ""                               # 'landed' | 'all lost' | 'time' | 'stopped: hold' | ...
    returns: list[Any] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.retasks)

    def lines(self) -> list[str]:
        out = [f"watch ended ({self.ended}): {len(self.watched)} vehicle(s) watched, {len(self.losses)} lost"]
        out += ["  " + loss.line for loss in self.losses]
        for r in self.retasks:
            t = r.timings()
            arrived = "not every survivor arrived" if t["arrived_s"] is None else \
                f"arrived {t['arrived_s']:.1f} s"
            out.append(f"  re-task after the loss of {', '.join(r.replan.lost)}: missions verified "
                       f"{t['verified_s']:.1f} s after the last heartbeat, {arrived}")
            out += ["    " + line for line in r.replan.lines()]
            for u in r.uploads:
                if not u.ok:
                    out.append(f"    {u.vehicle} sysid {u.sysid}: NEW MISSION NOT UPLOADED: {u.error}")
            for f in r.flights:
                out.append(f"    {f.vehicle} sysid {f.sysid}: " + (
                    f"holding its new pose, {f.position_error_m:.2f} m, heading {f.heading_error_deg:+.2f} deg"
                    if f.ok and f.position_error_m is not None and f.heading_error_deg is not None
                    else "holding its new pose" if f.ok else f"FAILED: {f.error}"))
        return out


def watch_fleet(gs: "GroundStation", deployment: Deployment, missions: Sequence[Mission],
                flights: Sequence[FlightResult], options: WatchOptions,
                flight_settings: FlightSettings | None = None) -> WatchReport:
    """Watch the vehicles of ``missions`` whose flight arrived (``flights``), answering losses by
    ``options`` (see the module doc). The station's links stay open."""
    from .vehicles.driver import drive

    settings = flight_settings or FlightSettings()
    arrived = {f.vehicle for f in flights if f.ok}
    watchers: dict[str, Watcher] = {}
    links: dict[str, Any] = {}
    for m in missions:
        if m.vehicle not in arrived:
            continue
        v = gs.run.find(m.vehicle) if gs.run is not None else None
        if v is None or v.connection is None:
            continue
        try:
            link = gs.pool.get(v.connection)
        except LinkError:
            continue                      # its link is gone since its flight: nothing to watch
        links[m.vehicle] = link
        watchers[m.vehicle] = Watcher(m.vehicle, m.sysid, m.autopilot, m, now=time.monotonic,
                                      send=_sender(link, m.sysid), settings=options.settings, sink=link.sink,
                                      on_position=(lambda _s, lat, lon, alt, _k=v.key:
                                                   gs.recorder.record_telemetry(_k, lat, lon, alt)))
    report = WatchReport(watched=list(watchers))
    gs.recorder.event("watch_started", {"vehicles": report.watched, "on_loss": options.on_loss,
                                        "watch_s": options.watch_s,
                                        "lost_after_s": options.settings.lost_after_s,
                                        "battery_reserve_pct": options.settings.battery_reserve_pct})
    _say(options, f"watching {len(watchers)} vehicle(s) (on a loss: {options.on_loss}"
             + (f", for {options.watch_s:g} s" if options.watch_s else ", until landed or Ctrl-C") + ")")
    end_at = time.monotonic() + options.watch_s if options.watch_s else math.inf
    current = deployment
    seen: set[str] = set()
    try:
        if options.on_loss == "replan":
            from .planning.replan import warm_up

            # the planner's first plan in a process is slow (its libraries start): not at the loss
            inputs = options.replan_from
            gs.recorder.event("replan_warm_up", {"s": warm_up(inputs.targets, inputs.fleet, seed=inputs.seed)})
        if options.on_start is not None:
            options.on_start(list(watchers))
        while True:
            live = [w for w in watchers.values() if not w.done]
            if live:
                for w in live:
                    w.resume()
                drive(_groups(live, links), replay_heartbeats=False,
                      until=lambda: time.monotonic() >= end_at or any(w.state == WatchStep.LOST for w in live))
            new = [w.loss for w in watchers.values() if w.loss is not None and w.vehicle not in seen]
            seen.update(loss.vehicle for loss in new)
            for loss in new:
                report.losses.append(loss)
                _say(options, loss.line)
            if not any(not w.done for w in watchers.values()):
                report.ended = "landed" if any(w.state == WatchStep.LANDED for w in watchers.values()) \
                    else "all lost"
                break
            if new and options.on_loss == "replan":
                current = _retask(gs, current, watchers, links, new, options, settings, report, end_at)
            if new and options.end_when is not None and options.end_when(report):
                report.ended = "asked"
                break
            if not new and time.monotonic() >= end_at:
                report.ended = "time"
                break
    except KeyboardInterrupt:
        report.ended = "stopped: " + _stopped(gs, watchers, links, report)
    finally:
        for w in watchers.values():
            w.end()
        gs.recorder.event("watch_ended", {"ended": report.ended, "lost": [x.vehicle for x in report.losses]})
        gs.recorder.flush()
    return report


def _sender(link: Any, sysid: int):
    return lambda n, f: link.send(sysid, n, **f)


def _groups(machines: Sequence[Any], links: Mapping[str, Any]) -> list[tuple[Any, list[Any]]]:
    """The machines (each names its ``vehicle``) by link."""
    out: dict[int, tuple[Any, list[Any]]] = {}
    for s in machines:
        link = links[s.vehicle]
        out.setdefault(id(link), (link, []))[1].append(s)
    return list(out.values())


def _say(options: WatchOptions, text: str) -> None:
    if options.say is not None:
        try:
            options.say(text)
        except Exception:  # noqa: BLE001 - a display must never stop the watch
            pass


def _retask(gs: "GroundStation", current: Deployment, watchers: dict[str, Watcher], links: dict[str, Any],
            new: list[Loss], options: WatchOptions, settings: FlightSettings, report: WatchReport,
            end_at: float) -> Deployment:
    """Re-plan the survivors, upload their new missions (verified), fly them there (watched);
    returns the deployment flown from now on."""
    from .planning.pipeline import plan_geojson
    from .planning.replan import replan
    from .vehicles.driver import drive
    from .vehicles.retask import Retasker

    inputs = options.replan_from
    # those on the mission's own way home (their hold is over) are not sent out again
    survivors = [w for w in watchers.values() if not w.done and not w.returning]
    if not survivors:
        _say(options, "no survivor holds its pose (the others are returning as planned): no re-plan")
        return current
    names = {w.vehicle for w in survivors}
    lost = [v.name for v in inputs.fleet.vehicles if v.name not in names]
    rp = replan(inputs.targets, inputs.fleet, lost, {w.vehicle: w.position for w in survivors if w.position},
                current=current, seed=inputs.seed, clusters=inputs.clusters, airspace=inputs.airspace,
                terrain=inputs.terrain)
    gs.recorder.event("replan", rp.to_dict())
    gs.recorder.record_geo(plan_geojson(rp.plan), topic="/replan/geo")
    for line in rp.lines():
        _say(options, line)
    missions = gs.build_missions(rp.deployment, {w.vehicle: w.autopilot for w in survivors})
    uploads = gs.upload(missions)
    verified = time.monotonic()
    first = min(new, key=lambda x: x.last_heartbeat_s or x.noticed_s)
    retask = Retask(rp, uploads, [], first.last_heartbeat_s, first.noticed_s, verified, None)
    report.retasks.append(retask)
    pose_of = {p.name: p for p in rp.deployment.poses}
    flyers = []
    for m, u in zip(missions, uploads):
        if not u.ok:
            continue
        w = watchers[m.vehicle]
        w.retasked(m)
        v = gs.run.find(m.vehicle)
        link = links[m.vehicle]
        flyers.append(Retasker(pose_of[m.vehicle], m, w.autopilot, now=time.monotonic, send=_sender(link, m.sysid),
                               settings=settings, sink=link.sink, progress=gs.progress, progress_key=v))
    _say(options, f"{len(flyers)} of {len(missions)} new mission(s) verified; flying the survivors to their new poses")
    machines = [w for w in survivors] + flyers
    for w in survivors:
        w.resume()
    drive(_groups(machines, links), replay_heartbeats=False,
          until=lambda: all(f.done for f in flyers) or time.monotonic() >= end_at
          or any(w.state == WatchStep.LOST for w in survivors))
    retask.flights = [f.result for f in flyers if f.result is not None]
    if flyers and all(f.done and f.result.ok for f in flyers):
        retask.arrived_s = time.monotonic()
    gs.recorder.event("retask", {"lost": list(rp.lost), "timings": retask.timings(), "ok": retask.ok,
                                 "uploads": [u.vehicle for u in uploads if u.ok],
                                 "flights": [f.to_dict() for f in retask.flights]})
    return rp.deployment


def _stopped(gs: "GroundStation", watchers: dict[str, Watcher], links: dict[str, Any], report: WatchReport) -> str:
    """Ctrl-C during the watch: the operator's choice (``on_interrupt``), the returns if so chosen."""
    from .vehicles.driver import drive
    from .vehicles.returning import Returner

    live = [w for w in watchers.values() if not w.done]
    now = [w.now_state() for w in live]
    choice = gs.on_interrupt(now) if gs.on_interrupt is not None else "hold"
    if choice == "rtl":
        returns = [Returner(w.vehicle, w.sysid, w.autopilot, now=time.monotonic, send=_sender(links[w.vehicle], w.sysid),
                            sink=links[w.vehicle].sink) for w in live if w.armed]
        drive(_groups(returns, links))
        report.returns = returns
    return choice
