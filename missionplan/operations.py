"""The façade: one way into a run after planning, for the CLI, ``demo``, ``replay --reupload``
and Python alike. Write a plan with its mission policy, build missions, upload, download, clear
and fly.

In the manner of MAVSDK-Python's ``System``: a :class:`GroundStation` is one run -- its vehicles
and links (the run model, ``run.Run``), its mission policy and its record (it opens and closes
the MCAP log when given a path) -- and offers the operations; each takes frozen options and
returns result objects, never a command line. ``cli.py`` only parses arguments, calls this
module and prints. The README's "From Python" shows the few lines; the names are re-exported
from ``missionplan`` itself::

    import missionplan as mp

    result = mp.plan(mp.read_targets("geo.csv"), mp.default_fleet())
    policy = mp.MissionPolicy(hold_s=30)
    mp.write_plan(result, "plans", policy=policy)          # plan.json carries the policy
    report = mp.fly(result.deployment, "udpout:127.0.0.1:14550", policy=policy)

**Mission policy** (``run.MissionPolicy``, decided here only): a vehicle's autopilot profile is,
in this order, the one forced for the run, the one its fleet entry names, the one its HEARTBEAT
reports, else ArduPilot; home is the deployment's home at the origin's altitude; ``hold_s`` as
given, else as planned. Every plan written through here (:func:`write_plan`) carries its policy
in plan.json's ``missions`` block, so a plan flown later builds the same missions
(``MissionPolicy.from_plan``). Over a DEM (poses with ``agl_m``) the altitude frame is
terrain-relative on ArduPilot and AMSL on PX4 unless ``altitude_frame`` says otherwise; with
``terrain`` (the DEM's heights: :func:`terrain_source`, :func:`plan_terrain`) an ArduPilot item's
terrain-relative altitude is computed against the grid the ground station serves
(``vehicles.terrain_server.ardupilot_terrain_alt_m``), and ``fly`` answers the vehicles'
TERRAIN_REQUEST from it, reporting each vehicle's TERRAIN_REPORT in progress, the log
(``/vehicle/<sysid>/terrain``) and ``FlightReport.terrain``; the simulated fleet then stands at
home's ground altitude and keeps a terrain database.

A vehicle that fails (silent, refuses, breaks its link) fails alone: every result list has
one entry per vehicle, in the order of the deployment.

**Identity.** A vehicle of the run is a ``run.RunVehicle``; where the run's sysids repeat its link
has a label and the record files it under ``/link/<label>/vehicle/<sysid>/``. ``progress``
hears ``(vehicle, text)``.

**Simulated fleets.** :class:`SimulatedFleet` starts our simulated vehicles or real SITL
instances for a deployment; it is the one place this module imports ``sitl``.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from .errors import InputError, LinkError
from .run import (MissionPolicy, Progress, Run, RunSink, RunVehicle, VehicleKey, connection_for,
                  link_labels, parse_connections)
from .types import AUTOPILOTS, Deployment, Mission, MissionItem, NullSink, UploadResult
from .vehicles.flight import FlightResult, FlightSettings, Flyer, VehicleNow
from .vehicles.returning import FlightInterrupted, Returner

__all__ = ["MissionPolicy", "LinkOptions", "FlightSettings", "UploadReport", "FlightReport", "DownloadResult",
           "GroundStation", "Run", "RunVehicle", "SimulatedFleet", "build_missions", "write_plan", "upload",
           "download", "clear", "fly", "fly_simulated", "fly_sitl", "link_labels", "parse_connections",
           "terrain_source", "plan_terrain", "sitl_link_options", "SITL_LINK_TIMEOUT_S", "SITL_TRANSFER_RETRIES",
           "SITL_TRANSFER_ATTEMPTS"]

Connections = str | Mapping[Any, str]


# --------------------------------------------------------------------------- options and results


@dataclass(frozen=True)
class LinkOptions:
    signing_key: bytes | None = None
    heartbeat_timeout_s: float = 10.0
    verify: bool = True
    transfer: Any = None                  # upload.TransferSettings, default when None


@dataclass(frozen=True)
class UploadReport:
    missions: tuple[Mission, ...]
    results: tuple[UploadResult, ...]

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.results)


@dataclass(frozen=True)
class FlightReport:
    missions: tuple[Mission, ...]
    uploads: tuple[UploadResult, ...]
    flights: tuple[FlightResult, ...]
    #: vehicle name -> its terrain server's ``TerrainStatus`` (what it reported and was sent,
    #: and where it stood at the end: ``agl_m`` above the DEM), for vehicles served terrain
    terrain: Mapping[str, Any] = field(default_factory=dict)
    watch: Any = None                     # watching.WatchReport, when the fleet was watched after
    landings: Mapping[str, Any] = field(default_factory=dict)     # name -> fleetwatch.Landing
    separation: Mapping[str, Any] | None = None   # the separation monitor's summary (least seen)

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.uploads) and all(r.ok for r in self.flights) and \
            (self.watch is None or self.watch.ok)

    def watch_lines(self) -> list[str]:     # one line per landing watched, the least separation seen
        from .vehicles.fleetwatch import watch_lines
        return watch_lines(self.landings, self.separation)

    def terrain_lines(self, deployment: Deployment) -> list[str]:
        """One line per vehicle served terrain: what it reported and its height above the DEM."""
        from .vehicles.terrain_server import terrain_lines
        return terrain_lines(self.terrain, {p.name: p.agl_m for p in deployment.poses})


@dataclass(frozen=True)
class DownloadResult:
    sysid: int
    autopilot: str
    items: tuple[MissionItem, ...]

    def as_mission(self) -> Mission:
        """The items as a Mission (home from ArduPilot's seq 0, else the first located item)."""
        from .vehicles.mission import has_location

        autopilot = self.autopilot if self.autopilot in AUTOPILOTS else "px4"
        if autopilot == "ardupilot" and self.items:
            home = self.items[0]                 # ArduPilot returns its home at seq 0
        else:
            home = next((it for it in self.items if has_location(it.command, it.frame) and (it.x or it.y)), None)
        return Mission(vehicle=f"sysid{self.sysid}", sysid=self.sysid, autopilot=autopilot,
                       items=self.items, home_lat_deg=(home.x / 1e7) if home else 0.0,
                       home_lon_deg=(home.y / 1e7) if home else 0.0)


# --------------------------------------------------------------------------- missions and plans


def build_missions(deployment: Deployment, policy: MissionPolicy,
                   detected: Mapping[str, str] | None = None) -> list[Mission]:
    """One mission per deployed vehicle, by the one mission policy. ``detected`` maps vehicle
    name to the autopilot its HEARTBEAT named (used where the policy leaves the profile open)."""
    from .vehicles.mission import build_mission

    detected = detected or {}
    out = []
    for pose in deployment.poses:
        profile = policy.profile_for(pose)
        if profile is None:
            seen = detected.get(pose.name)
            profile = seen if seen in AUTOPILOTS else policy.fallback_autopilot
        frame = policy.frame_for(pose, profile)
        terrain_alt = None
        if frame == "terrain" and policy.terrain is not None and profile == "ardupilot":
            from .vehicles.terrain_server import ardupilot_terrain_alt_m

            terrain_alt = ardupilot_terrain_alt_m(policy.terrain, pose, deployment.home_lat_deg,
                                                  deployment.home_lon_deg, policy.terrain_spacing_m)
            if terrain_alt is None:
                raise InputError(f"vehicle '{pose.name}': the DEM ({policy.terrain.label}) does not cover "
                                 "the terrain grid around its pose or home")
        legs = deployment.transit.for_vehicle(pose.name) if deployment.transit is not None else None
        # a vehicle's home is its launch pad (the transit's); it takes off to its transit altitude
        home = (legs.pad_lat_deg, legs.pad_lon_deg) if legs is not None else (deployment.home_lat_deg,
                                                                                deployment.home_lon_deg)
        m = build_mission(pose, autopilot=profile, home_lat_deg=home[0], home_lon_deg=home[1],
                          home_alt_m=float(deployment.origin.alt_m), hold_s=policy.hold_s,
                          takeoff_alt_m=max(legs.alt_m, pose.alt_m) if legs is not None else None,
                          via_out=legs.outbound if legs is not None else (),
                          via_in=legs.inbound if legs is not None else (),
                          altitude_frame=frame, terrain_alt_m=terrain_alt,
                          land_at=(legs.pad_lat_deg, legs.pad_lon_deg) if legs is not None and legs.land else None)
        out.append(_with_airspace(m, deployment))
    return out


def _with_airspace(m: Mission, deployment: Deployment) -> Mission:
    """The mission with the deployment's fence and rally points, checked against the rules of
    its autopilot before anything is sent (InputError naming the vehicle); as it is without."""
    if deployment.airspace is None:
        return m
    from .vehicles.fence import check_fence, fence_items, rally_items

    fence, rally = fence_items(deployment.airspace), rally_items(deployment.airspace, m.autopilot)
    check_fence(fence, rally, m.autopilot, home_lat_deg=deployment.home_lat_deg,
                home_lon_deg=deployment.home_lon_deg, margin_m=deployment.airspace.margin_m,
                where=f"vehicle '{m.vehicle}' ({m.autopilot}) fence")
    return replace(m, fence=fence, rally=rally)


def terrain_source(dem: Any):
    """The DEM's heights for the vehicles (a ``vehicles.terrain_server.TerrainSource``) from a
    ``planning.terrain.Dem`` or a DEM's path."""
    from .vehicles.terrain_server import TerrainSource

    if isinstance(dem, (str, bytes)) or hasattr(dem, "__fspath__"):
        from .planning.terrain import open_dem

        dem = open_dem(dem)
    return TerrainSource(dem.height_amsl_m, label=dem.source, dem=dem)


def plan_terrain(plan: Mapping[str, Any], dem_path: Any = None, *, where: str = "the plan",
                 required: bool = False):
    """The TerrainSource for a plan's missions: ``dem_path`` (``--terrain``), else the DEM the
    plan was made over (``inputs.terrain`` of plan.json) when it is still there unchanged; None
    for a flat plan. ``required``: a plan made over a DEM whose DEM is gone is an InputError (it is
    needed to serve the vehicles and to compute terrain-relative altitudes)."""
    if dem_path:
        return terrain_source(dem_path)
    rec = (plan.get("inputs") or {}).get("terrain") if isinstance(plan, Mapping) else None
    if not rec:
        return None
    path = Path(str(rec.get("file", "")))
    if path.is_file():
        from .planning.terrain import open_dem

        dem = open_dem(path)
        if dem.info.sha256 == rec.get("sha256"):
            return terrain_source(dem)
    if required:
        raise InputError(f"{where}: the plan was made over the DEM {rec.get('file')!r}, which is not there "
                         "unchanged: give --terrain DEM (or --altitude-frame relative)")
    return None


def write_plan(result: Any, out_dir: str | os.PathLike, *, policy: MissionPolicy | None = None,
               missions: Sequence[Mission] | None = None, picture: bool = True,
               render: Callable[[Any, Path], object] | None = None) -> Any:
    """Write a plan (a ``pipeline.PlanResult``) into ``out_dir`` with its mission policy:
    plan.json (its ``missions`` block: ``MissionPolicy.plan_block``), plan.geojson, plan.png and
    each vehicle's mission as ``<vehicle>.waypoints`` and ``<vehicle>.plan``, all or nothing
    (``pipeline.write_outputs``). ``missions``: the missions to export (default: built by the
    policy without asking any vehicle). ``render``: who draws plan.png (``pipeline.write_outputs``).
    Returns the written paths (``.removed``: the files of the previous plan in that folder that
    this one did not write again)."""
    from .planning.pipeline import write_outputs
    from .vehicles.missionfiles import write_exports

    policy = policy or MissionPolicy()
    missions = list(missions) if missions is not None else build_missions(result.deployment, policy)
    result.plan["missions"] = policy.plan_block(missions, result.deployment)
    return write_outputs(result, out_dir, picture=picture, render=render,
                         exports=(lambda folder: write_exports(missions, folder)) if missions else None)


# --------------------------------------------------------------------------- the façade


class GroundStation:
    """One run and the operations over it. Use as a context manager.

    ``connections``: one connection string for every vehicle (routed by sysid), a mapping vehicle
    name (or sysid) -> connection string, a ``run.Run`` made already (its connections and policy),
    or None: not connected (a plan is written and recorded, missions built without asking). The
    run's vehicles are ``vehicles`` (poses, missions, ...: ``run.vehicle_rows``), else those of the
    first call that names them; ``run`` is the run model then, made once.

    ``on_interrupt``: on Ctrl-C during a flight, hears where every vehicle is (``VehicleNow``)
    and answers 'rtl' (those armed are told to return to launch) or 'hold' (left as they are,
    the default); ``fly`` then raises ``FlightInterrupted``, the links still open.

    The record: ``log`` (a path: the station opens the MCAP log there, with ``command_line``, and
    closes it when it closes), or a ``recorder`` the caller keeps (a ``run.RunSink``), else none.
    """

    def __init__(self, connections: Connections | Run | None = None, *, vehicles: Any = None,
                 policy: MissionPolicy | None = None, options: LinkOptions | None = None,
                 recorder: RunSink | None = None, log: str | os.PathLike | None = None,
                 command_line: Sequence[str] = (), progress: Progress | None = None,
                 on_interrupt: Callable[[list[VehicleNow]], str] | None = None):
        from .vehicles.link import LinkPool

        self.on_interrupt = on_interrupt

        self.run: Run | None = None
        if isinstance(connections, Run):
            self.run, self._connections = connections, connections.connections
            self.policy = policy or connections.policy
        else:
            self._connections = connections
            self.policy = policy or MissionPolicy()
        self.options = options or LinkOptions()
        self.progress = progress
        self.recorder: RunSink = recorder if recorder is not None else NullSink()
        self._log: Any = None                  # the Recorder this station opened, and closes
        self.pool = LinkPool(signing_key=self.options.signing_key, sink=self.recorder)
        self._silent_for_s: dict[str, float] = {}     # vehicle -> how long its HEARTBEAT was awaited
        self.terrain_status: dict[str, Any] = {}      # vehicle name -> TerrainStatus (fly)
        if self.run is not None:
            self._label_links()
        elif vehicles is not None:
            self.run_of(vehicles)
        if log is not None:
            self.open_log(log, command_line)

    # ---------------------------------------------------------------- the run and its record
    def run_of(self, vehicles: Any) -> Run:
        """The run, made from ``vehicles`` the first time (later calls return it as it is)."""
        if self.run is None:
            self.run = Run.of(vehicles, self._connections, policy=self.policy)
            self._label_links()
        return self.run

    def connect(self, connections: Connections) -> Run:
        """Connect a run made before its vehicles were started (``Run.one_link_each``), keeping
        its vehicles' link labels."""
        if self.run is None:
            raise ValueError("GroundStation.connect: the station has no run yet (give it vehicles)")
        self.run, self._connections = self.run.connected(connections), connections
        self._label_links()
        return self.run

    def _label_links(self) -> None:
        for v in self.run.vehicles:
            if v.link is not None and v.connection is not None:
                self.pool.label(v.connection, v.link)

    @property
    def labels(self) -> dict[str, str]:
        """Vehicle name -> link label (``{}`` when the run's sysids are unique, or no run yet)."""
        return self.run.labels if self.run is not None else {}

    def open_log(self, path: str | os.PathLike, command_line: Sequence[str] = ()) -> Any:
        """Record from now on (frames of the open links included) to a new MCAP log at ``path``,
        closed when the station closes. Returns the ``log.writer.Recorder``."""
        from .log.writer import Recorder

        rec = Recorder(path, command_line=[str(a) for a in command_line])
        self._log = rec
        self.attach_recorder(rec)
        return rec

    @property
    def log_path(self) -> Path | None:
        """The log this station opened (None: it records to a caller's recorder, or nothing)."""
        return None if self._log is None else self._log.path

    def attach_recorder(self, recorder: RunSink | None) -> None:
        """Record from now on (frames of the open links included) to ``recorder``."""
        self.recorder = recorder if recorder is not None else NullSink()
        self.pool.set_sink(self.recorder)

    def record_plan(self, result: Any) -> None:
        """A fresh plan (``pipeline.PlanResult``) to the record: its inputs, the plan, its map
        layers (targets included) and the planned pose of each vehicle."""
        from .planning.pipeline import plan_geojson

        run = self.run_of(result.deployment.poses)
        self.recorder.record_inputs(result.plan["inputs"])
        self.recorder.record_plan(result.plan)
        self.recorder.record_geo(plan_geojson(result))
        for p in result.deployment.poses:
            self.recorder.record_pose(run.key_of(p.name, p.sysid), p.lat_deg, p.lon_deg, p.alt_m)

    def record_plan_document(self, plan: dict[str, Any]) -> None:
        """A plan.json document to the record, for runs that start from one (upload, fly): the
        plan, its map layers (plan.json holds no targets) and a planned pose per vehicle; flushed."""
        from .planning.planfile import plan_document_geojson, planned_positions

        self.recorder.record_plan(plan)
        self.recorder.record_geo(plan_document_geojson(plan))
        for name, sysid, lat, lon, alt in planned_positions(plan):
            key = self.run.key_of(name, sysid) if self.run is not None else VehicleKey(sysid)
            self.recorder.record_pose(key, lat, lon, alt)
        self.recorder.flush()

    def _vehicle(self, m: Mission) -> RunVehicle:
        """The run's vehicle of a mission (one the run does not know: on the connections as given)."""
        v = self.run.find(m.vehicle) if self.run is not None else None
        if v is not None:
            return v
        conn = None if self._connections is None else connection_for(self._connections, m.vehicle, m.sysid)
        return RunVehicle(m.vehicle, m.sysid, None, conn, m.autopilot)

    def _sink(self, v: RunVehicle) -> Any:
        """Where a vehicle's events go outside its link: the record, under its link's label."""
        return self.recorder if v.link is None else self.recorder.for_link(v.link)

    def __enter__(self) -> "GroundStation":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the links, then the log this station opened (idempotent)."""
        try:
            self.pool.close()
        finally:
            if self._log is not None:
                self._log.close()

    # ---------------------------------------------------------------- missions
    def detect_autopilots(self, vehicles: Sequence[RunVehicle] | None = None) -> dict[str, str | LinkError]:
        """For the run's vehicles (or these): name -> autopilot name, or the LinkError of a
        vehicle that stayed silent; all at once."""
        from .vehicles.upload import detect_autopilots

        if vehicles is None:
            vehicles = self.run.vehicles if self.run is not None else ()
        return detect_autopilots(self.pool, vehicles, heartbeat_timeout_s=self.options.heartbeat_timeout_s)

    def missions_for(self, deployment: Deployment, policy: MissionPolicy | None = None
                     ) -> tuple[list[Mission], dict[str, str]]:
        """Missions by the policy (the station's, unless given), asking the HEARTBEAT of the
        vehicles whose profile it leaves open (concurrently; not when the run is not connected).
        Returns (missions, {name: why no heartbeat}) for silent vehicles, whose missions use the
        fallback profile and which ``upload`` reports as failed."""
        policy = policy or self.policy
        run = self.run_of(deployment.poses)
        detected: dict[str, str] = {}
        silent: dict[str, str] = {}
        open_ = [run.find(p.name) for p in deployment.poses if policy.profile_for(p) is None]
        if open_ and run.connections is not None:
            t0 = time.monotonic()
            for name, ap in self.detect_autopilots([v for v in open_ if v is not None]).items():
                if isinstance(ap, LinkError):
                    silent[name] = str(ap)
                    self._silent_for_s[name] = time.monotonic() - t0
                else:
                    detected[name] = ap
        return build_missions(deployment, policy, detected), silent

    def build_missions(self, deployment: Deployment, detected: Mapping[str, str] | None = None) -> list[Mission]:
        """:func:`build_missions` with the station's policy (``detected``: name -> autopilot)."""
        return build_missions(deployment, self.policy, detected)

    def write_plan(self, result: Any, out_dir: str | os.PathLike, *,
                   missions: Sequence[Mission] | None = None, picture: bool = True,
                   render: Callable[[Any, Path], object] | None = None) -> Any:
        """:func:`write_plan` with the station's policy."""
        return write_plan(result, out_dir, policy=self.policy, missions=missions, picture=picture,
                          render=render)

    # ---------------------------------------------------------------- upload
    def upload(self, missions: Sequence[Mission], *, failed: Mapping[str, str] | None = None
               ) -> list[UploadResult]:
        """Record and upload every mission at once, verified; ``failed`` maps the names of
        vehicles already known to be unreachable to the reason (reported as it is, not tried
        again). Ctrl-C raises ``upload.UploadInterrupted`` with every vehicle's result."""
        from .vehicles.upload import UploadInterrupted, upload_missions

        failed = dict(failed or {})
        self.run_of(missions)
        pairs = [(self._vehicle(m), m) for m in missions]
        self.recorder.record_missions([(v.key, m) for v, m in pairs])
        todo = [(v, m) for v, m in pairs if m.vehicle not in failed]
        kw = {} if self.options.transfer is None else {"settings": self.options.transfer}
        try:
            done = upload_missions(self.pool, todo, heartbeat_timeout_s=self.options.heartbeat_timeout_s,
                                   verify=self.options.verify, progress=self.progress, **kw)
        except UploadInterrupted as exc:
            by_name = {r.vehicle: r for r in exc.results}
            exc.results = [by_name.get(m.vehicle) or _not_tried(m, failed.get(m.vehicle, "not uploaded"),
                                                                self._silent_for_s.get(m.vehicle, 0.0))
                           for m in missions]
            raise
        by_name = {r.vehicle: r for r in done}
        results = []
        for v, m in pairs:
            r = by_name.get(m.vehicle)
            if r is None:
                r = _not_tried(m, failed[m.vehicle], self._silent_for_s.get(m.vehicle, 0.0))
                self._sink(v).event("upload_result", {**asdict(r), "autopilot": None, "connection": v.connection})
            results.append(r)
        return results

    # ---------------------------------------------------------------- parameters
    def enable_fences(self, deployment: Deployment, missions: Sequence[Mission]) -> dict[str, Any]:
        """Switch on each vehicle's uploaded fence (``fence.fence_parameters`` of the deployment's
        airspace) through the parameter protocol, all at once, each read back from PARAM_VALUE.
        Returns vehicle name -> ``params.ParamOutcome``."""
        from .vehicles.driver import drive
        from .vehicles.fence import fence_parameters
        from .vehicles.params import ParamOutcome, ParamWrite

        self.run_of(deployment.poses)
        out: dict[str, Any] = {}
        groups: dict[int, tuple[Any, list]] = {}
        for m in missions:
            v = self._vehicle(m)
            try:
                link = self._link_of(v, m)
            except LinkError as exc:
                out[m.vehicle] = ParamOutcome(False, f"{m.vehicle}: {exc}")
                continue
            w = ParamWrite(fence_parameters(deployment.airspace, m.autopilot), sysid=m.sysid, now=time.monotonic,
                           send=(lambda n, f, _l=link, _s=m.sysid: _l.send(_s, n, **f)),
                           encoding="bytewise" if m.autopilot == "px4" else "cast",
                           name=f"{m.vehicle} sysid {m.sysid} fence parameters")
            groups.setdefault(id(link), (link, []))[1].append((v, m, w))
        drive([(link, [w for _, _, w in rows]) for link, rows in groups.values()])
        for link, rows in groups.values():
            for v, m, w in rows:
                out[m.vehicle] = w.result
                self._sink(v).event("fence_parameters", {"vehicle": m.vehicle, "sysid": m.sysid, "ok": w.result.ok,
                                                         "message": w.result.message, "values": w.result.values})
                if self.progress is not None:
                    self.progress(v, w.result.message if not w.result.ok else "fence enabled")
        return out

    def _link_of(self, v: Any, m: Mission) -> Any:   # LinkError: no connection given, or it cannot open
        if v.connection is None:
            raise LinkError(f"no connection given for sysid {m.sysid}")
        return self.pool.get(v.connection)

    # ---------------------------------------------------------------- flight
    def fly(self, deployment: Deployment, missions: Sequence[Mission],
            settings: FlightSettings | None = None) -> list[FlightResult]:
        """Arm, take off and follow every vehicle (missions already uploaded) until it holds
        its pose or fails; vehicles that are ready fly while others still wait. With the
        policy's ``terrain`` every ArduPilot vehicle is served terrain on the same loop until its
        flight ends (``terrain_status``: what each reported)."""
        from .vehicles.driver import drive
        from .vehicles.fleetwatch import gate_fleet, monitor_for, tracker_for

        settings = settings or FlightSettings()
        self.run_of(deployment.poses)
        self.monitor, self.trackers = monitor_for(deployment, self.recorder, self.progress), {}
        pose_of = {p.name: p for p in deployment.poses}
        results: dict[str, FlightResult] = {}
        groups: dict[int, tuple[Any, list[Flyer]]] = {}
        flyers: list[Flyer] = []
        for m in missions:
            v = self._vehicle(m)
            try:
                link = self._link_of(v, m)
            except LinkError as exc:
                results[m.vehicle] = FlightResult(m.vehicle, m.sysid, False, "link", error=str(exc))
                continue
            # the link's sink: the record under the link's label; positions to the record by vehicle
            fl = Flyer(pose_of[m.vehicle], m, now=time.monotonic,
                       send=(lambda n, f, _l=link, _s=m.sysid: _l.send(_s, n, **f)),
                       settings=settings, sink=link.sink, progress=self.progress, progress_key=v,
                       on_position=(lambda _s, lat, lon, alt, _k=v.key:
                                    self.recorder.record_telemetry(_k, lat, lon, alt)))
            groups.setdefault(id(link), (link, []))[1].append(fl)
            flyers.append(fl)
            self.trackers[m.vehicle] = tracker_for(fl, m, link, self.monitor, self.progress, v,  # a loss watch
                                                   landing=not getattr(self, "watch_after", False))  # lands them
            groups[id(link)][1].append(self.trackers[m.vehicle])
            if self.policy.terrain is not None and m.autopilot == "ardupilot":
                from .vehicles.terrain_server import TerrainServer

                srv = TerrainServer(m.sysid, self.policy.terrain, now=time.monotonic,
                                    send=(lambda n, f, _l=link, _s=m.sysid: _l.send(_s, n, **f)),
                                    done_when=(lambda _f=fl: _f.done), vehicle=m.vehicle, sink=link.sink,
                                    progress=self.progress, progress_key=v)
                groups[id(link)][1].append(srv)
                self.terrain_status[m.vehicle] = srv.status
        gate_fleet(flyers)                      # the fleet takes off together
        try:
            drive(list(groups.values()))
        except KeyboardInterrupt:
            self._interrupted(flyers, results, missions, {id(fl): link for link, fls in groups.values()
                                                          for fl in fls})
        for fl in flyers:
            results[fl.pose.name] = fl.result
        return [results[m.vehicle] for m in missions]

    def _interrupted(self, flyers: list[Flyer], results: dict[str, FlightResult],
                     missions: Sequence[Mission], link_of: dict[int, Any]) -> None:
        """Ctrl-C during ``fly``: every vehicle's state, the operator's choice (``on_interrupt``),
        the return of those armed if so chosen; raises ``FlightInterrupted``."""
        from .vehicles.driver import drive

        now = [fl.now_state() for fl in flyers]
        for fl in flyers:
            if not fl.done:
                fl.fail("interrupted: the vehicle is left as it is (it may be flying)")
            results[fl.pose.name] = fl.result
        choice = "hold"
        if self.on_interrupt is not None:
            choice = self.on_interrupt(now)
            if choice not in ("hold", "rtl"):
                raise ValueError(f"on_interrupt answered {choice!r}: expected 'hold' or 'rtl'")
        self.recorder.event("flight_interrupted", {"choice": choice, "vehicles": [asdict(v) for v in now]})
        returns: list[Returner] = []
        if choice == "rtl":
            groups: dict[int, tuple[Any, list[Returner]]] = {}
            for fl, v in zip(flyers, now):
                if not v.armed:
                    continue
                link = link_of[id(fl)]
                r = Returner(v.vehicle, v.sysid, v.autopilot, now=time.monotonic,
                             send=(lambda n, f, _l=link, _s=v.sysid: _l.send(_s, n, **f)), sink=link.sink)
                groups.setdefault(id(link), (link, []))[1].append(r)
                returns.append(r)
            drive(list(groups.values()))
        raise FlightInterrupted([results[m.vehicle] for m in missions if m.vehicle in results], now, choice,
                                returns)

    def upload_and_fly(self, deployment: Deployment, settings: FlightSettings | None = None, *,
                       on_uploaded: Callable[[UploadReport], None] | None = None,
                       watch: Any = None) -> FlightReport:
        """Missions by the policy, uploaded (verified), then every vehicle whose upload
        succeeded flown to its pose (with the policy's ``fence``, its fence switched on first:
        :meth:`enable_fences`; a vehicle that refuses fails alone, in state 'fence'). ``watch``
        (a ``watching.WatchOptions``): the arrived fleet is then watched, its losses answered
        (``watching.watch_fleet``; ``FlightReport.watch``)."""
        if self.policy.fence and deployment.airspace is None:
            raise InputError("fence: the plan has no airspace to fence (plan it with --airspace)")
        missions, silent = self.missions_for(deployment)
        uploads = self.upload(missions, failed=silent)
        if on_uploaded is not None:
            on_uploaded(UploadReport(tuple(missions), tuple(uploads)))
        flyable = [m for m, r in zip(missions, uploads) if r.ok]
        refused: list[FlightResult] = []
        if self.policy.fence and flyable:
            outcomes = self.enable_fences(deployment, flyable)
            refused = [FlightResult(m.vehicle, m.sysid, False, "fence", error=outcomes[m.vehicle].message)
                       for m in flyable if not outcomes[m.vehicle].ok]
            flyable = [m for m in flyable if outcomes[m.vehicle].ok]
        self.watch_after, watched = watch is not None, None
        flights = (self.fly(deployment, flyable, settings) if flyable else []) + refused
        if watch is not None and any(f.ok for f in flights):
            from .watching import watch_fleet

            watched = watch_fleet(self, deployment, flyable, flights, watch, settings)
        from .vehicles.terrain_server import with_agl
        terrain = {name: with_agl(st, self.policy.terrain) for name, st in self.terrain_status.items()}
        mon, trk = getattr(self, "monitor", None), getattr(self, "trackers", {})
        return FlightReport(tuple(missions), tuple(uploads), tuple(flights), terrain, watched,
                            {n: t.landing for n, t in trk.items() if t.landing}, mon and mon.summary())

    def fly_simulated(self, deployment: Deployment, settings: FlightSettings | None = None, *,
                      speedup: float | None = 20.0, sitl: str | None = None, binary: str | None = None,
                      say: Callable[[str], None] | None = None,
                      on_uploaded: Callable[[UploadReport], None] | None = None, watch: Any = None,
                      **sitl_options: Any) -> FlightReport:
        """Start a :class:`SimulatedFleet` for the deployment, connect the run to it (a run made
        with ``Run.one_link_each`` keeps its labels), upload and fly, then stop the fleet."""
        if self.run is None:
            self.run = Run.one_link_each(deployment, policy=self.policy)
        given = self.options
        if sitl is not None:
            self.options = sitl_link_options(given)
        try:
            with SimulatedFleet(deployment, sitl=sitl, binary=binary, speedup=speedup, policy=self.policy,
                                signing_key=self.options.signing_key, say=say or (lambda _text: None),
                                sitl_options=sitl_options) as fleet:
                self.connect(fleet.connections)
                report = self.upload_and_fly(deployment, settings, on_uploaded=on_uploaded,
                                             watch=watch)
                fleet.keep_logs_of(report)
                return report
        finally:
            self.options = given


def _not_tried(m: Mission, why: str, elapsed_s: float = 0.0) -> UploadResult:
    """The result of a vehicle never uploaded to; ``elapsed_s``: how long it was waited for."""
    return UploadResult(m.vehicle, m.sysid, False, len(m.items), 0, elapsed_s, False, " ".join(str(why).split()))


# --------------------------------------------------------------------------- simulated fleets


@dataclass
class SimulatedFleet:
    """Vehicles started on this machine for a deployment, one per pose (its sysid and profile):
    our simulated vehicles on loopback (``sitl`` None: ``sitl.mock_vehicle``), or real SITL
    instances (``sitl`` 'ardupilot' | 'px4': ``sitl.bridge.launch_sitl``, which takes ``binary``
    and ``sitl_options`` such as ``run_dir``, ``params``, ``instance_params``; for our vehicles
    ``vehicle_options``: sysid -> ``MockVehicle`` keywords). A context manager:
    started on entering (``connections``: vehicle name, or sysid for SITL, -> connection string;
    every vehicle on a link of its own, as ``Run.one_link_each`` lays out), stopped on leaving.
    ``keep_logs_of(report)`` marks the SITL instances whose vehicle failed, so that their logs are
    kept and reported."""

    deployment: Deployment
    sitl: str | None = None
    binary: str | None = None
    speedup: float | None = 20.0          # None for SITL: the bridge's default for the kind
    policy: MissionPolicy = field(default_factory=MissionPolicy)
    signing_key: bytes | None = None
    say: Callable[[str], None] = lambda _text: None
    sitl_options: dict[str, Any] = field(default_factory=dict)
    connections: dict[Any, str] = field(default_factory=dict, init=False)
    _stoppable: list[Any] = field(default_factory=list, init=False)
    _failed: dict[int, str] = field(default_factory=dict, init=False)

    def start(self) -> "SimulatedFleet":
        """Start the vehicles (the one function of this module that imports ``sitl``)."""
        dep = self.deployment
        if self.sitl is not None:
            from sitl.bridge import launch_sitl
            from sitl.errors import SitlError

            from .errors import VehicleError

            try:
                fleets, self.connections = launch_sitl(dep, kind=self.sitl, binary=self.binary,
                                                       speedup=self.speedup, progress=self.say,
                                                       **self.sitl_options)
            except SitlError as exc:
                raise (InputError if exc.exit_code == 2 else VehicleError)(str(exc)) from exc
            self._stoppable = list(fleets)
            return self
        from sitl.mock_vehicle import MockVehicle

        # over a DEM the vehicles stand at home's ground altitude and keep a terrain database
        over = {"home_alt_m": float(dep.origin.alt_m), "terrain": True} if self.policy.terrain is not None else {}
        try:
            for p in dep.poses:
                legs = dep.transit.for_vehicle(p.name) if dep.transit is not None else None
                pad = (legs.pad_lat_deg, legs.pad_lon_deg) if legs else (dep.home_lat_deg, dep.home_lon_deg)
                v = MockVehicle(p.sysid, autopilot=self.policy.profile_for(p) or self.policy.fallback_autopilot,
                                speedup=self.speedup, home_lat_deg=pad[0], home_lon_deg=pad[1],
                                signing_key=self.signing_key, **over,
                                **self.sitl_options.get("vehicle_options", {}).get(p.sysid, {}))
                v.start()
                self._stoppable.append(v)
                self.connections[p.name] = v.connection_string
        except BaseException:
            self.stop()
            raise
        self.say(f"simulated fleet: {len(self._stoppable)} vehicles on loopback at {self.speedup:g}x speed")
        return self

    @property
    def vehicles(self) -> list[Any]:
        """What was started: our ``MockVehicle`` per pose, or the ``SitlFleet`` of the instances."""
        return list(self._stoppable)

    def keep_logs_of(self, report: FlightReport) -> None:
        """Remember the vehicles that failed (their SITL instances' logs are kept on stopping)."""
        self._failed = {r.sysid: r.error for r in (*report.uploads, *report.flights) if not r.ok}

    def stop(self) -> None:
        for thing in self._stoppable:
            if self.sitl is not None:
                for sysid, why in self._failed.items():
                    thing.mark_failed(sysid, f"failed ({why})")
            thing.stop()
        self._stoppable = []

    def __enter__(self) -> "SimulatedFleet":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


# --------------------------------------------------------------------------- one-call API


def upload(deployment: Deployment, connections: Connections, *,
           policy: MissionPolicy | None = None, options: LinkOptions | None = None,
           recorder: RunSink | None = None, progress: Progress | None = None) -> UploadReport:
    """Build the missions by the policy (asking HEARTBEATs where needed) and upload them all."""
    with GroundStation(connections, vehicles=deployment.poses, policy=policy, options=options,
                       recorder=recorder, progress=progress) as gs:
        missions, silent = gs.missions_for(deployment)
        results = gs.upload(missions, failed=silent)
    return UploadReport(tuple(missions), tuple(results))


def fly(deployment: Deployment, connections: Connections, *,
        policy: MissionPolicy | None = None, options: LinkOptions | None = None,
        settings: FlightSettings | None = None, recorder: RunSink | None = None,
        progress: Progress | None = None, on_uploaded: Callable[[UploadReport], None] | None = None
        ) -> FlightReport:
    """Upload (verified), then fly every vehicle whose upload succeeded to its pose."""
    with GroundStation(connections, vehicles=deployment.poses, policy=policy, options=options,
                       recorder=recorder, progress=progress) as gs:
        return gs.upload_and_fly(deployment, settings, on_uploaded=on_uploaded)


def fly_simulated(deployment: Deployment, *, policy: MissionPolicy | None = None, speedup: float = 20.0,
                  options: LinkOptions | None = None, settings: FlightSettings | None = None,
                  recorder: RunSink | None = None, progress: Progress | None = None,
                  on_started: Callable[[str], None] | None = None,
                  on_uploaded: Callable[[UploadReport], None] | None = None) -> FlightReport:
    """``fly`` on simulated vehicles (one per pose, its sysid and profile) on loopback."""
    with GroundStation(Run.one_link_each(deployment, policy=policy), options=options, recorder=recorder,
                       progress=progress) as gs:
        return gs.fly_simulated(deployment, settings, speedup=speedup, say=on_started, on_uploaded=on_uploaded)


#: Wall seconds of silence before a SITL vehicle counts as lost (a real one: FlightSettings'
#: 5 s): see fly_sitl.
SITL_LINK_TIMEOUT_S = 30.0
#: Re-requests of one mission-protocol step before a transfer with a SITL gives up (a real
#: vehicle: the spec's 5). A SITL starved of CPU answers late, its clock stopped with it
#: (measured: PX4 SIH at speed-up 20, 4 instances on 2 cores at load 15-18, a read-back's first
#: item answered 1 s after its request; five 0.25 s re-requests spent, 3 of 4 uploads failed).
SITL_TRANSFER_RETRIES = 20
#: Whole-transfer tries with a SITL (a real vehicle: 3): at a load of 18 a starved PX4 SIH refused
#: three MISSION_COUNTs in a row with ERROR, its earlier transfer still waiting on its clock.
SITL_TRANSFER_ATTEMPTS = 6


def sitl_link_options(options: LinkOptions) -> LinkOptions:
    """The link options of a run on SITL: the caller's transfer settings if given, else the
    default ones with ``SITL_TRANSFER_RETRIES`` and ``SITL_TRANSFER_ATTEMPTS``."""
    if options.transfer is not None:
        return options
    from .vehicles.upload import TransferSettings

    return replace(options, transfer=TransferSettings(retries=SITL_TRANSFER_RETRIES,
                                                      attempts=SITL_TRANSFER_ATTEMPTS))


def fly_sitl(deployment: Deployment, *, kind: str, binary: str | None = None, speedup: float | None = None,
             policy: MissionPolicy | None = None, options: LinkOptions | None = None,
             settings: FlightSettings | None = None, recorder: RunSink | None = None,
             progress: Progress | None = None, on_started: Callable[[str], None] | None = None,
             on_uploaded: Callable[[UploadReport], None] | None = None, **sitl_options: Any) -> FlightReport:
    """``fly`` on real SITL instances of ``kind`` launched for the deployment (the run's profile
    unless one is forced; options such as ``run_dir``, ``params``, ``instance_params`` go to
    ``launch_sitl``) at ``speedup`` (None: ``sitl.bridge.DEFAULT_SPEEDUP`` of the kind). The
    logs of every instance whose vehicle failed are kept in the run folder and their paths
    reported."""
    policy = (policy or MissionPolicy()).forcing(kind)
    # A SITL shares the machine: starved of CPU it stops, its own clock with it (measured on
    # PX4 SIH, 4 instances on 2 busy cores: 11 s of wall time without a frame or a tick of its
    # clock). It is slow, not lost: by default SITL_LINK_TIMEOUT_S of silence makes it lost.
    settings = settings or FlightSettings(link_timeout_s=SITL_LINK_TIMEOUT_S)
    with GroundStation(Run.one_link_each(deployment, policy=policy), options=options, recorder=recorder,
                       progress=progress) as gs:
        return gs.fly_simulated(deployment, settings, speedup=speedup, sitl=kind, binary=binary,
                                say=on_started, on_uploaded=on_uploaded, **sitl_options)


def download(connection: str, sysid: int, *, options: LinkOptions | None = None,
             recorder: RunSink | None = None, mission_type: int = 0) -> DownloadResult:
    """The mission (``mission_type`` 1: fence, 2: rally points) stored on vehicle ``sysid`` and
    its autopilot (raises LinkError / TransferError)."""
    from .vehicles.upload import download_mission

    o = options or LinkOptions()
    kw = {} if o.transfer is None else {"settings": o.transfer}
    autopilot, items = download_mission(connection, sysid, signing_key=o.signing_key, sink=recorder,
                                        heartbeat_timeout_s=o.heartbeat_timeout_s, mission_type=mission_type,
                                        **kw)
    return DownloadResult(sysid, autopilot, tuple(items))


def clear(connection: str, sysid: int, *, options: LinkOptions | None = None,
          recorder: RunSink | None = None, mission_type: int = 0) -> None:
    """Empty vehicle ``sysid``'s mission (``mission_type`` 1: fence, 2: rally points; raises
    LinkError / TransferError)."""
    from .vehicles.upload import clear_mission

    o = options or LinkOptions()
    kw = {} if o.transfer is None else {"settings": o.transfer}
    clear_mission(connection, sysid, signing_key=o.signing_key, sink=recorder,
                  heartbeat_timeout_s=o.heartbeat_timeout_s, mission_type=mission_type, **kw)
