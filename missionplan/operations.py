"""The operations API: build missions, upload, download, clear and fly, from Python.

In the manner of MAVSDK-Python's ``System``: a ``GroundStation`` holds the links of a run
(opened once per connection string, shared by autopilot detection, upload and flight) and
offers the operations; each takes frozen options and returns result objects, never a
command line. ``cli.py`` only parses arguments, calls this module and prints::

    from missionplan import operations as ops
    from missionplan.planning.planfile import read_plan

    plan, deployment = read_plan("plans/plan.json")
    policy = ops.MissionPolicy.from_plan(plan)
    report = ops.fly(deployment, "udpout:127.0.0.1:14550", policy=policy)
    print(report.ok, [f.position_error_m for f in report.flights])

**Mission policy** (one, here): a vehicle's autopilot profile is, in this order, the one
forced for the run (``--autopilot``, or what ``plan`` was told and recorded in plan.json), the
one its fleet entry names, the one its HEARTBEAT reports, else ArduPilot. Home is the
deployment's home at the origin's altitude; ``hold_s`` as given, else as planned.

A vehicle that fails (silent, refuses, breaks its link) fails alone: every result list has
one entry per vehicle, in the order of the deployment.

**Identity.** A sysid is unique only within a link. Where a run's sysids repeat (several links,
e.g. SITL instances that all are sysid 1), every link of the run gets a label
(:func:`link_labels`: the fleet's link name, else the vehicle's name for a link of one vehicle,
else ``linkN``) and the recorder files each vehicle under ``/link/<label>/vehicle/<sysid>/``;
``progress`` always hears ``(vehicle name, text)``, names being unique in a run.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace
from typing import Any, Callable, Mapping, Sequence

from .errors import InputError, LinkError
from .vehicles.flight import FlightResult, FlightSettings, Flyer
from .types import Deployment, Mission, MissionItem, NullSink, UploadResult, VehiclePose

__all__ = ["MissionPolicy", "LinkOptions", "FlightSettings", "UploadReport", "FlightReport", "DownloadResult",
           "GroundStation", "build_missions", "upload", "download", "clear", "fly", "fly_simulated",
           "fly_sitl", "link_labels", "parse_connections"]

AUTOPILOTS = ("ardupilot", "px4")
Progress = Callable[[str, str], None]        # (vehicle name, text)


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class MissionPolicy:
    """How poses become missions (see the module doc for which profile wins)."""

    autopilot: str | None = None          # forced for every vehicle
    hold_s: float | None = None           # hold the pose, then return; None: loiter
    fallback_autopilot: str = "ardupilot"

    def __post_init__(self) -> None:
        for name in ("autopilot", "fallback_autopilot"):
            v = getattr(self, name)
            if v is not None and v not in AUTOPILOTS:
                raise InputError(f"{name} must be one of {', '.join(AUTOPILOTS)}, got {v!r}")

    @classmethod
    def from_plan(cls, plan: Mapping[str, Any] | None, *, autopilot: str | None = None,
                  hold_s: float | None = None) -> "MissionPolicy":
        """The policy of a plan.json's ``missions`` block, with explicit choices on top."""
        saved = (plan or {}).get("missions") or {}
        return cls(autopilot=autopilot or saved.get("autopilot"),
                   hold_s=hold_s if hold_s is not None else saved.get("hold_s"))

    def profile_for(self, pose: VehiclePose) -> str | None:
        """The profile decided without asking the vehicle, or None (ask its HEARTBEAT)."""
        return self.autopilot or pose.autopilot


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

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.uploads) and all(r.ok for r in self.flights)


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


# --------------------------------------------------------------------------- missions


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
        out.append(build_mission(pose, autopilot=profile, home_lat_deg=deployment.home_lat_deg,
                                 home_lon_deg=deployment.home_lon_deg,
                                 home_alt_m=float(deployment.origin.alt_m), hold_s=policy.hold_s))
    return out


def parse_connections(values: Sequence[str], deployment: Deployment | Sequence[Any], *,
                      option: str = "--connect", where: str = "the plan") -> str | dict[str, str]:
    """``--connect`` values -> what the operations take: one ``CONN`` for every vehicle (routed by
    sysid), or ``KEY=CONN`` entries where KEY names a vehicle, a link of the fleet (``link =`` in
    fleet.toml: every vehicle on it) or a sysid that only one vehicle has. Returns the one string,
    or vehicle name -> connection string. Raises InputError (exit 2) naming the bad value.

    ``deployment``: a Deployment, or the vehicles themselves (VehiclePoses, or (name, sysid,
    link) rows, e.g. a log's vehicles with their recorded link labels); ``option`` and
    ``where`` name the option and what the vehicles come from in the messages."""
    from .vehicles.link import check_connection_string

    poses = [_vehicle_row(v) for v in getattr(deployment, "poses", deployment)]
    links = sorted({link for _, _, link in poses if link})
    if len(values) == 1 and "=" not in values[0].split(":", 1)[0]:
        check_connection_string(values[0], option)
        sysids = [sysid for _, sysid, _ in poses]
        if len(set(sysids)) != len(sysids):
            raise InputError(f"{option} {values[0]!r}: the fleet's sysids repeat across its links "
                             f"({', '.join(links)}): give {option} LINK=CONN for each link")
        return values[0]
    by_name = {p[0]: p for p in poses}
    by_sysid: dict[int, list] = {}
    for p in poses:
        by_sysid.setdefault(p[1], []).append(p)
    out: dict[str, str] = {}
    given: dict[str, str] = {}
    for v in values:
        key, sep, conn = v.partition("=")
        if not sep or not conn or (":" not in conn and not conn.startswith("/")):
            raise InputError(f"{option} {v!r}: expected CONN or NAME=CONN (e.g. uav1=udpout:127.0.0.1:14550)")
        if key in by_name:
            targets = [by_name[key]]
        elif key in links:
            targets = [p for p in poses if p[2] == key]
        elif key.isdigit() and int(key) in by_sysid:
            targets = by_sysid[int(key)]
            if len(targets) > 1:
                raise InputError(f"{option} {v!r}: sysid {key} is used on several links "
                                 f"({', '.join(p[0] for p in targets)}): name the vehicle or the link")
        else:
            raise InputError(f"{option} {v!r}: no vehicle, link or sysid {key!r} in {where}")
        check_connection_string(conn, f"{option} {v}")
        for name, sysid, _ in targets:
            if name in out:
                raise InputError(f"{option} {v!r}: vehicle {name} (sysid {sysid}) already has "
                                 f"a connection ({given[name]!r}); give each vehicle one")
            out[name] = conn
            given[name] = v
    missing = [name for name, _, _ in poses if name not in out]
    if missing:
        shown = ", ".join(missing[:8]) + (f" and {len(missing) - 8} more" if len(missing) > 8 else "")
        raise InputError(f"{option}: no connection given for vehicle(s) {shown}")
    seen: dict[tuple[str, int], str] = {}
    for name, sysid, _ in poses:
        other = seen.setdefault((out[name], sysid), name)
        if other != name:
            raise InputError(f"{option}: {other} and {name} both have sysid {sysid} on {out[name]}: "
                             "a sysid must be unique on a link")
    return out


def _vehicle_row(v: Any) -> tuple[str, int, str | None]:
    """(name, sysid, fleet link name) of a VehiclePose, a Mission or a (name, sysid) pair."""
    if isinstance(v, tuple):
        return str(v[0]), int(v[1]), (v[2] if len(v) > 2 else None)
    name = getattr(v, "name", None) or v.vehicle
    return str(name), int(v.sysid), getattr(v, "link", None)


def link_labels(vehicles: Sequence[Any], connections: str | Mapping[Any, str] | None = None) -> dict[str, str]:
    """Vehicle name -> the label of its link, for runs whose sysids repeat (a sysid alone then
    does not name a vehicle); ``{}`` when every sysid is unique, so such runs keep the plain
    ``/vehicle/<sysid>/`` topics.

    ``vehicles``: VehiclePoses, Missions or (name, sysid) pairs, in the run's order. The links
    are the distinct connection strings of ``connections`` (as ``--connect`` gives them), or,
    with ``connections`` None, the fleet's named links. A link's label is, in this order of
    preference: the fleet link name every vehicle on it shares (``link =`` in fleet.toml, the
    ``LINK=CONN`` of --connect); the vehicle's name when it is alone on the link (``NAME=CONN``);
    else ``link<i>`` (i: the link's place in the order its first vehicle comes). A preference
    two links share, or that is not a valid label (letters, digits, ``_ . -``), falls back to
    ``link<i>``. Deterministic: the same vehicles and connections give the same labels."""
    from .log.recording import LINK_LABEL_RE
    from .vehicles.upload import connection_for

    rows = [_vehicle_row(v) for v in vehicles]
    sysids = [r[1] for r in rows]
    if len(set(sysids)) == len(sysids) or isinstance(connections, str):
        return {}
    groups: dict[Any, list[tuple[str, int, str | None]]] = {}
    for row in rows:
        key = row[2] if connections is None else connection_for(connections, row[0], row[1])
        if connections is not None and key is None:
            continue                     # no connection: it fails before any link opens
        groups.setdefault(key, []).append(row)
    if len(groups) < 2:
        return {}
    owners: dict[str, int] = {}          # fleet link name -> on how many links it is
    for members in groups.values():
        for name in {m[2] for m in members if m[2]}:
            owners[name] = owners.get(name, 0) + 1
    wanted: list[str | None] = []
    for members in groups.values():
        fleet = {m[2] for m in members}
        (only,) = fleet if len(fleet) == 1 else (None,)
        if only is not None and owners.get(only) == 1:
            wanted.append(only)
        elif len(members) == 1:
            wanted.append(members[0][0])
        else:
            wanted.append(None)
    usable = [w if w is not None and LINK_LABEL_RE.match(w) and wanted.count(w) == 1 else None
              for w in wanted]
    taken = {w for w in usable if w is not None}
    out: dict[str, str] = {}
    for i, (members, label) in enumerate(zip(groups.values(), usable)):
        if label is None:
            label, n = f"link{i}", 0
            while label in taken:
                n += 1
                label = f"link{i}_{n}"
            taken.add(label)
        for m in members:
            out[m[0]] = label
    return out


# --------------------------------------------------------------------------- the façade


class GroundStation:
    """The links of one run and the operations over them. Use as a context manager.

    The links are labelled (:func:`link_labels`) from the vehicles of the first call that
    names them (``missions_for``, ``detect_autopilots``, ``upload`` or ``fly``), or from
    ``vehicles`` when given; ``labels`` then maps vehicle names to link labels ({} when the
    run's sysids are unique)."""

    def __init__(self, connections: str | Mapping[str | int, str], *, options: LinkOptions | None = None,
                 recorder: Any = None, progress: Progress | None = None,
                 vehicles: Sequence[Any] | None = None):
        from .vehicles.link import LinkPool

        self.connections = connections
        self.options = options or LinkOptions()
        self.recorder = recorder
        self.progress = progress
        self.pool = LinkPool(signing_key=self.options.signing_key,
                             sink=recorder if recorder is not None else NullSink())
        self.labels: dict[str, str] | None = None
        self._silent_for_s: dict[str, float] = {}     # vehicle -> how long its HEARTBEAT was awaited
        if vehicles is not None:
            self.label_links(vehicles)

    def label_links(self, vehicles: Sequence[Any]) -> dict[str, str]:
        """Label the run's links from its vehicles (once: later calls return the labels)."""
        if self.labels is None:
            self.labels = link_labels(vehicles, self.connections)
            for v in vehicles:
                name, sysid, _ = _vehicle_row(v)
                label = self.labels.get(name)
                conn = self._conn(name, sysid)
                if label is not None and conn is not None:
                    self.pool.label(conn, label)
        return self.labels

    def _sink(self, vehicle: str) -> Any:
        """Where a vehicle's events go outside its link: the recorder, under its link's label."""
        from .vehicles.link import sink_for_link

        if self.recorder is None:
            return NullSink()
        return sink_for_link(self.recorder, (self.labels or {}).get(vehicle))

    def __enter__(self) -> "GroundStation":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.pool.close()

    def attach_recorder(self, recorder: Any) -> None:
        """Record from now on (frames of the open links included) to ``recorder``."""
        self.recorder = recorder
        self.pool.set_sink(recorder if recorder is not None else NullSink())

    def _conn(self, vehicle: str, sysid: int) -> str | None:
        from .vehicles.upload import connection_for

        return connection_for(self.connections, vehicle, sysid)

    # ---------------------------------------------------------------- missions
    def detect_autopilots(self, vehicles: Sequence[tuple[str, int]]) -> dict[str, str | LinkError]:
        """For (name, sysid) pairs: name -> autopilot name, or the LinkError of a vehicle that
        stayed silent; all at once."""
        from .vehicles.upload import detect_autopilots

        self.label_links(vehicles)
        return detect_autopilots(self.pool, self.connections, vehicles,
                                 heartbeat_timeout_s=self.options.heartbeat_timeout_s)

    def missions_for(self, deployment: Deployment, policy: MissionPolicy
                     ) -> tuple[list[Mission], dict[str, str]]:
        """Missions by the policy, asking the HEARTBEAT of the vehicles whose profile it leaves
        open (concurrently). Returns (missions, {name: why no heartbeat}) for silent vehicles,
        whose missions use the fallback profile and which ``upload`` reports as failed."""
        self.label_links(deployment.poses)
        open_ = [(p.name, p.sysid) for p in deployment.poses if policy.profile_for(p) is None]
        detected: dict[str, str] = {}
        silent: dict[str, str] = {}
        if open_:
            t0 = time.monotonic()
            for name, ap in self.detect_autopilots(open_).items():
                if isinstance(ap, LinkError):
                    silent[name] = str(ap)
                    self._silent_for_s[name] = time.monotonic() - t0
                else:
                    detected[name] = ap
        return build_missions(deployment, policy, detected), silent

    # ---------------------------------------------------------------- upload
    def upload(self, missions: Sequence[Mission], *, failed: Mapping[str, str] | None = None
               ) -> list[UploadResult]:
        """Upload and verify every mission at once; ``failed`` maps the names of vehicles already
        known to be unreachable to the reason (reported as it is, not tried again). Ctrl-C raises
        ``upload.UploadInterrupted`` with every vehicle's result."""
        from .vehicles.upload import UploadInterrupted, upload_with_pool

        failed = dict(failed or {})
        labels = self.label_links(missions)
        if self.recorder is not None:
            self.recorder.record_missions(missions, links=labels or None)
        todo = [m for m in missions if m.vehicle not in failed]
        kw = {} if self.options.transfer is None else {"settings": self.options.transfer}
        try:
            done = upload_with_pool(self.pool, todo, self.connections,
                                    heartbeat_timeout_s=self.options.heartbeat_timeout_s,
                                    verify=self.options.verify, progress=self.progress,
                                    progress_by_name=True, **kw)
        except UploadInterrupted as exc:
            by_name = {r.vehicle: r for r in exc.results}
            exc.results = [by_name.get(m.vehicle) or _not_tried(m, failed.get(m.vehicle, "not uploaded"),
                                                                self._silent_for_s.get(m.vehicle, 0.0))
                           for m in missions]
            raise
        by_name = {r.vehicle: r for r in done}
        results = []
        for m in missions:
            r = by_name.get(m.vehicle)
            if r is None:
                r = _not_tried(m, failed[m.vehicle], self._silent_for_s.get(m.vehicle, 0.0))
                if self.recorder is not None:
                    self._sink(m.vehicle).event("upload_result", {**asdict(r), "autopilot": None,
                                                                  "connection": self._conn(m.vehicle, m.sysid)})
            results.append(r)
        return results

    # ---------------------------------------------------------------- flight
    def fly(self, deployment: Deployment, missions: Sequence[Mission],
            settings: FlightSettings | None = None) -> list[FlightResult]:
        """Arm, take off and follow every vehicle (missions already uploaded) until it holds
        its pose or fails; vehicles that are ready fly while others still wait."""
        from .vehicles.driver import drive

        settings = settings or FlightSettings()
        self.label_links(deployment.poses)
        pose_of = {p.name: p for p in deployment.poses}
        results: dict[str, FlightResult] = {}
        groups: dict[int, tuple[Any, list[Flyer]]] = {}
        flyers: list[Flyer] = []
        for m in missions:
            conn = self._conn(m.vehicle, m.sysid)
            try:
                if conn is None:
                    raise LinkError(f"no connection given for sysid {m.sysid}")
                link = self.pool.get(conn)
            except LinkError as exc:
                results[m.vehicle] = FlightResult(m.vehicle, m.sysid, False, "link", error=str(exc))
                continue
            # the link's sink: the recorder under the link's label (or nothing)
            fl = Flyer(pose_of[m.vehicle], m, now=time.monotonic,
                       send=(lambda n, f, _l=link, _s=m.sysid: _l.send(_s, n, **f)),
                       settings=settings, sink=link.sink, progress=self.progress, progress_key=m.vehicle,
                       on_position=getattr(link.sink, "record_telemetry", None))
            groups.setdefault(id(link), (link, []))[1].append(fl)
            flyers.append(fl)
        try:
            drive(list(groups.values()))
        except KeyboardInterrupt:
            for fl in flyers:
                if not fl.done:
                    fl.fail("interrupted: the vehicle is left as it is (it may be flying)")
            raise
        for fl in flyers:
            results[fl.pose.name] = fl.result
        return [results[m.vehicle] for m in missions]


def _not_tried(m: Mission, why: str, elapsed_s: float = 0.0) -> UploadResult:
    """The result of a vehicle never uploaded to; ``elapsed_s``: how long it was waited for."""
    return UploadResult(m.vehicle, m.sysid, False, len(m.items), 0, elapsed_s, False, " ".join(str(why).split()))


# --------------------------------------------------------------------------- one-call API


def upload(deployment: Deployment, connections: str | Mapping[str | int, str], *,
           policy: MissionPolicy | None = None, options: LinkOptions | None = None,
           recorder: Any = None, progress: Progress | None = None) -> UploadReport:
    """Build the missions by the policy (asking HEARTBEATs where needed) and upload them all."""
    policy = policy or MissionPolicy()
    with GroundStation(connections, options=options, recorder=recorder, progress=progress,
                       vehicles=deployment.poses) as gs:
        missions, silent = gs.missions_for(deployment, policy)
        results = gs.upload(missions, failed=silent)
    return UploadReport(tuple(missions), tuple(results))


def fly(deployment: Deployment, connections: str | Mapping[str | int, str], *,
        policy: MissionPolicy | None = None, options: LinkOptions | None = None,
        settings: FlightSettings | None = None, recorder: Any = None,
        progress: Progress | None = None, on_uploaded: Callable[[UploadReport], None] | None = None
        ) -> FlightReport:
    """Upload (verified), then fly every vehicle whose upload succeeded to its pose."""
    policy = policy or MissionPolicy()
    with GroundStation(connections, options=options, recorder=recorder, progress=progress,
                       vehicles=deployment.poses) as gs:
        missions, silent = gs.missions_for(deployment, policy)
        uploads = gs.upload(missions, failed=silent)
        if on_uploaded is not None:
            on_uploaded(UploadReport(tuple(missions), tuple(uploads)))
        flyable = [m for m, r in zip(missions, uploads) if r.ok]
        flights = gs.fly(deployment, flyable, settings) if flyable else []
    return FlightReport(tuple(missions), tuple(uploads), tuple(flights))


def fly_simulated(deployment: Deployment, *, policy: MissionPolicy | None = None, speedup: float = 20.0,
                  options: LinkOptions | None = None, settings: FlightSettings | None = None,
                  recorder: Any = None, progress: Progress | None = None,
                  on_started: Callable[[str], None] | None = None,
                  on_uploaded: Callable[[UploadReport], None] | None = None) -> FlightReport:
    """``fly`` on simulated vehicles (one per pose, its sysid and profile) on loopback."""
    from sitl.mock_vehicle import MockVehicle

    policy = policy or MissionPolicy()
    options = options or LinkOptions()
    vehicles, connections = [], {}
    try:
        for p in deployment.poses:
            v = MockVehicle(p.sysid, autopilot=policy.profile_for(p) or policy.fallback_autopilot,
                            speedup=speedup, home_lat_deg=deployment.home_lat_deg,
                            home_lon_deg=deployment.home_lon_deg, signing_key=options.signing_key)
            v.start()
            vehicles.append(v)
            connections[p.name] = v.connection_string
        if on_started is not None:
            on_started(f"simulated fleet: {len(vehicles)} vehicles on loopback at {speedup:g}x speed")
        return fly(deployment, connections, policy=policy, options=options, settings=settings,
                   recorder=recorder, progress=progress, on_uploaded=on_uploaded)
    finally:
        for v in vehicles:
            v.stop()


#: Wall seconds of silence before a SITL vehicle counts as lost (a real one: FlightSettings'
#: 5 s): see fly_sitl.
SITL_LINK_TIMEOUT_S = 30.0


def fly_sitl(deployment: Deployment, *, kind: str, binary: str | None = None, speedup: float | None = None,
             policy: MissionPolicy | None = None, options: LinkOptions | None = None,
             settings: FlightSettings | None = None, recorder: Any = None,
             progress: Progress | None = None, on_started: Callable[[str], None] | None = None,
             on_uploaded: Callable[[UploadReport], None] | None = None, **sitl_options: Any) -> FlightReport:
    """``fly`` on real SITL instances launched for the deployment (``sitl.bridge``; options such
    as ``run_dir``, ``params``, ``instance_params`` go to ``launch_sitl``) at ``speedup`` (None:
    ``sitl.bridge.DEFAULT_SPEEDUP`` of the kind). The logs of every instance whose vehicle
    failed are kept in the run folder and their paths reported."""
    from sitl.bridge import DEFAULT_SPEEDUP, launch_sitl
    from sitl.errors import SitlError

    from .errors import VehicleError

    policy = policy or MissionPolicy()
    if policy.autopilot is None:
        policy = replace(policy, autopilot=kind)
    # A SITL shares the machine: starved of CPU it stops, its own clock with it (measured on
    # PX4 SIH, 4 instances on 2 busy cores: 11 s of wall time without a frame or a tick of its
    # clock). It is slow, not lost: by default SITL_LINK_TIMEOUT_S of silence makes it lost.
    settings = settings or FlightSettings(link_timeout_s=SITL_LINK_TIMEOUT_S)
    say = on_started or (lambda _t: None)
    if speedup is None:
        speedup = DEFAULT_SPEEDUP.get(kind, 1.0)
    try:
        fleets, connections = launch_sitl(deployment, kind=kind, binary=binary, speedup=speedup,
                                          progress=say, **sitl_options)
    except SitlError as exc:
        raise (InputError if exc.exit_code == 2 else VehicleError)(str(exc)) from exc
    report = None
    try:
        report = fly(deployment, connections, policy=policy, options=options, settings=settings,
                     recorder=recorder, progress=progress, on_uploaded=on_uploaded)
        return report
    finally:
        failed = {}
        if report is not None:
            failed = {r.sysid: r.error for r in (*report.uploads, *report.flights) if not r.ok}
        for fleet in fleets:
            for sysid, why in failed.items():
                fleet.mark_failed(sysid, f"failed ({why})")
            fleet.stop()


def download(connection: str, sysid: int, *, options: LinkOptions | None = None,
             recorder: Any = None) -> DownloadResult:
    """The mission stored on vehicle ``sysid`` and its autopilot (raises LinkError / TransferError)."""
    from .vehicles.upload import download_with_autopilot

    o = options or LinkOptions()
    kw = {} if o.transfer is None else {"settings": o.transfer}
    autopilot, items = download_with_autopilot(connection, sysid, signing_key=o.signing_key, sink=recorder,
                                               heartbeat_timeout_s=o.heartbeat_timeout_s, **kw)
    return DownloadResult(sysid, autopilot, tuple(items))


def clear(connection: str, sysid: int, *, options: LinkOptions | None = None, recorder: Any = None) -> None:
    """Empty vehicle ``sysid``'s mission (raises LinkError / TransferError)."""
    from .vehicles.upload import clear_mission

    o = options or LinkOptions()
    kw = {} if o.transfer is None else {"settings": o.transfer}
    clear_mission(connection, sysid, signing_key=o.signing_key, sink=recorder,
                  heartbeat_timeout_s=o.heartbeat_timeout_s, **kw)
