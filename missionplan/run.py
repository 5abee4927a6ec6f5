"""The run model: the vehicles of one run, their links and its mission policy, as frozen values.

A vehicle of a run (:class:`RunVehicle`) is its name (unique in the run), its sysid (unique only
within its link), the label of its link, its connection string and the autopilot profile the run
gives it without asking the vehicle. The run (:class:`Run`) is its vehicles, the connections as
given and the mission policy. Both are made once, here, from a deployment (or a plan's, a
mission list's or a log's vehicles) and the connections, and then flow unchanged to the
operations, the links' sinks, the progress display and the log: those take the value, never
(sysid, link) pairs or objects probed for attributes. ``VehicleKey`` is the part of the value a
log stores: (sysid, link label).

**Connections.** ``--connect`` values become one connection string for every vehicle (routed by
sysid) or a connection string per vehicle name (:func:`parse_connections`); from Python, a
string or a mapping vehicle name (or sysid) -> string. Connection strings follow pymavlink:
``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, and a serial port as MAVProxy and
pymavlink write it: ``/dev/ttyUSB0``, ``/dev/ttyUSB0,57600`` or ``serial:/dev/ttyUSB0:57600``
(the device may itself hold ':' as ``/dev/serial/by-path/`` names do; 57600 baud unless given, the
rate of SiK and RFD900 radios) (:func:`parse_connection`).

**Link labels** (:func:`link_labels`). A sysid is unique only within a link. Where a run's sysids
repeat (several links, e.g. SITL instances that all are sysid 1), every link of the run gets a
label, in this order of preference: the fleet link name every vehicle on it shares (``link =``
in fleet.toml, the ``LINK=CONN`` of --connect); the vehicle's name when it is alone on the link
(``NAME=CONN``); else ``link<i>`` (i: the link's place in the order its first vehicle comes). A
preference two links share, or that is not a valid label (letters, digits, ``_ . -``), falls back
to ``link<i>``. Runs whose sysids are unique have no labels (the log keeps ``/vehicle/<sysid>/``).

**Mission policy** (:class:`MissionPolicy`): a vehicle's autopilot profile is, in this order,
the one forced for the run (``--autopilot``, or what ``plan`` was told and recorded in
plan.json's ``missions`` block), the one its fleet entry names, the one its HEARTBEAT reports,
else ArduPilot; ``hold_s`` as given, else as planned.

Imports only the shared types and errors.
"""

from __future__ import annotations

import functools
import os
import re
import stat
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable, Mapping, NamedTuple, Protocol, Sequence

from .errors import InputError, LinkError
from .types import AUTOPILOTS, Deployment, EventSink, Mission, VehiclePose

__all__ = ["LINK_LABEL_RE", "SCHEMES", "SERIAL_BAUD_DEFAULT", "MissionPolicy", "Progress", "Run", "RunSink",
           "RunVehicle", "VehicleKey", "VehicleRow", "check_connection_string", "connection_for",
           "link_labels", "parse_connection", "parse_connections", "parse_serial", "serial_device_problem",
           "vehicle_rows"]

SCHEMES = ("udpin", "udpout", "tcp", "serial")
_FORMS = ("udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device "
          "(/dev/ttyUSB0, /dev/ttyUSB0,BAUD or serial:DEVICE:BAUD)")
LINK_LABEL_RE = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]*$")    # a link label: one topic level


# --------------------------------------------------------------------------- connection strings


def parse_connection(conn: str) -> tuple[str, str, int]:
    """(scheme, host, port) of a connection string -- for a serial port ("serial", device,
    baud); LinkError naming it when it is not one we open."""
    serial = parse_serial(conn)
    if serial is not None:
        return serial
    scheme, sep, rest = str(conn).partition(":")
    if not sep or scheme not in SCHEMES:
        raise LinkError(f"bad connection string '{conn}': expected {_FORMS}")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise LinkError(f"bad connection string '{conn}': expected {scheme}:HOST:PORT")
    try:
        port = int(port_text)
    except ValueError as exc:
        raise LinkError(f"bad connection string '{conn}': port '{port_text}' is not a number"
                        ) from exc
    lowest = 0 if scheme == "udpin" else 1
    if not lowest <= port <= 65535:
        raise LinkError(f"bad connection string '{conn}': port {port} outside {lowest}..65535")
    return scheme, host, port


def check_connection_string(conn: str, what: str = "--connect") -> None:
    """Raise InputError (a usage error, exit 2) when ``conn`` is not a connection string we open,
    or names a serial device that does not exist (or is not a device)."""
    try:
        scheme, device, _ = parse_connection(conn)
    except LinkError as exc:
        raise InputError(f"{what}: {exc}") from exc
    if scheme == "serial":
        why = serial_device_problem(device)
        if why is not None:
            raise InputError(f"{what} {conn}: {why}")


SERIAL_BAUD_DEFAULT = 57600


def parse_serial(conn: str) -> tuple[str, str, int] | None:
    """("serial", device, baud) for the serial forms, None for anything else."""
    text = str(conn)
    if text.startswith("serial:"):
        device, baud_text = text[len("serial:"):], ""
        head, sep, tail = device.rpartition(":")
        if sep and tail.isdigit():
            device, baud_text = head, tail
    elif text.startswith("/"):
        device, baud_text = text, ""
        head, sep, tail = text.rpartition(",")
        if sep and not os.path.exists(text):
            device, baud_text = head, tail
    else:
        return None
    if not device:
        raise LinkError(f"bad connection string '{conn}': no serial device (e.g. serial:/dev/ttyUSB0:57600)")
    baud = SERIAL_BAUD_DEFAULT
    if baud_text:
        if not baud_text.isdigit() or not 50 <= int(baud_text) <= 12_000_000:
            raise LinkError(f"bad connection string '{conn}': baud rate '{baud_text}' is not a whole "
                            "number in 50..12000000 (e.g. 57600)")
        baud = int(baud_text)
    return "serial", device, baud


def serial_device_problem(device: str) -> str | None:
    """Why ``device`` cannot be a serial port (missing, a folder, a regular file), else None."""
    try:
        st = os.stat(device)
    except FileNotFoundError:
        return (f"no such serial device {device} (is the radio or autopilot plugged in? "
                "ls /dev/serial/by-id/)")
    except OSError as exc:
        return f"cannot use {device}: {exc.strerror or exc}"
    if not stat.S_ISCHR(st.st_mode):
        return f"{device} is not a serial device (not a character device)"
    return None


def connection_for(connections: str | Mapping[Any, str], vehicle: str, sysid: int) -> str | None:
    """The connection string of one vehicle: the one string for all, else the mapping's entry
    for its name, else for its sysid (sysids are unique only within a link; names always are)."""
    if isinstance(connections, str):
        return connections
    conn = connections.get(vehicle)
    return conn if conn is not None else connections.get(sysid)


# --------------------------------------------------------------------------- vehicles


class VehicleKey(NamedTuple):
    """A vehicle's identity in a log: its sysid and the label of its link (None on the
    unlabelled topics ``/vehicle/<sysid>/``). Written ``<label>:<sysid>``, or ``<sysid>``."""

    sysid: int
    link: str | None = None

    def __str__(self) -> str:
        return str(self.sysid) if self.link is None else f"{self.link}:{self.sysid}"

    @property
    def order(self) -> tuple[int, str, int]:
        """Sort key: unlabelled vehicles first, then by label, then by sysid."""
        return (0 if self.link is None else 1, self.link or "", self.sysid)


@dataclass(frozen=True)
class RunVehicle:
    """One vehicle of a run (see the module doc)."""

    name: str
    sysid: int
    link: str | None = None          # the label of its link; None where the run's sysids are unique
    connection: str | None = None    # None: the run is not connected (yet), or none was given
    autopilot: str | None = None     # forced for the run, else its fleet entry's; None: its HEARTBEAT's

    @property
    def key(self) -> VehicleKey:
        """Its identity in the log: (sysid, link label)."""
        return VehicleKey(self.sysid, self.link)

    @property
    def label(self) -> str:
        """How it is named on a line: ``uav1 sysid 1``, or ``a1 north:1`` on a labelled link (the
        ``<label>:<sysid>`` that ``replay --vehicle`` takes)."""
        return f"{self.name} sysid {self.sysid}" if self.link is None else f"{self.name} {self.link}:{self.sysid}"


class VehicleRow(NamedTuple):
    """What a run's vehicle is made from: its name, sysid, fleet link name (or a recorded link
    label) and the autopilot its fleet entry (or its mission) names."""

    name: str
    sysid: int
    link: str | None = None
    autopilot: str | None = None


def vehicle_rows(vehicles: Deployment | Iterable[Any]) -> list[VehicleRow]:
    """The rows of a deployment's poses, Missions, RunVehicles, VehicleRows or (name, sysid[,
    link]) tuples, in order."""
    if isinstance(vehicles, Deployment):
        vehicles = vehicles.poses
    out = []
    for v in vehicles:
        if isinstance(v, VehicleRow):
            out.append(v)
        elif isinstance(v, VehiclePose):
            out.append(VehicleRow(v.name, int(v.sysid), v.link, v.autopilot))
        elif isinstance(v, Mission):
            out.append(VehicleRow(v.vehicle, int(v.sysid), None, v.autopilot))
        elif isinstance(v, RunVehicle):
            out.append(VehicleRow(v.name, v.sysid, v.link, v.autopilot))
        elif isinstance(v, tuple):
            out.append(VehicleRow(str(v[0]), int(v[1]), *v[2:]))
        else:
            raise TypeError(f"not a vehicle of a run: {type(v).__name__}")
    return out


# --------------------------------------------------------------------------- mission policy


@dataclass(frozen=True)
class MissionPolicy:
    """How poses become missions (see the module doc for which profile wins)."""

    autopilot: str | None = None          # forced for every vehicle
    hold_s: float | None = None           # hold the pose, then return; None: loiter
    fallback_autopilot: str = "ardupilot"
    fence: bool = False                   # switch the uploaded fence on before arming (``fly``)
    altitude_frame: str | None = None     # 'terrain' | 'amsl' | 'relative'; None: by the plan
    terrain: Any = None                   # vehicles.terrain_server.TerrainSource (the DEM's heights)
    terrain_spacing_m: int = 100          # the vehicles' TERRAIN_SPACING (ArduPilot's default)

    def __post_init__(self) -> None:
        for name in ("autopilot", "fallback_autopilot"):
            v = getattr(self, name)
            if v is not None and v not in AUTOPILOTS:
                raise InputError(f"{name} must be one of {', '.join(AUTOPILOTS)}, got {v!r}")
        if self.altitude_frame not in (None, "terrain", "amsl", "relative"):
            raise InputError(f"altitude_frame must be terrain, amsl or relative, got {self.altitude_frame!r}")

    @classmethod
    def from_plan(cls, plan: Mapping[str, Any] | None, *, autopilot: str | None = None,
                  hold_s: float | None = None, fence: bool | None = None,
                  altitude_frame: str | None = None, terrain: Any = None) -> "MissionPolicy":
        """The policy of a plan.json's ``missions`` block (the fence: its fleet's ``fence`` key),
        with explicit choices on top."""
        saved = (plan or {}).get("missions") or {}
        fleet = ((plan or {}).get("inputs") or {}).get("fleet") or {}
        return cls(autopilot=autopilot or saved.get("autopilot"),
                   hold_s=hold_s if hold_s is not None else saved.get("hold_s"),
                   fence=bool(fleet.get("fence", False)) if fence is None else bool(fence),
                   altitude_frame=altitude_frame or saved.get("altitude_frame"), terrain=terrain)

    def frame_for(self, pose: VehiclePose, profile: str) -> str:
        """A mission's altitude frame: as forced, else over a DEM (poses with ``agl_m``)
        terrain-relative on ArduPilot and AMSL on PX4 (which refuses terrain frames), else
        relative to home."""
        if self.altitude_frame is not None:
            return self.altitude_frame
        if pose.agl_m is None:
            return "relative"
        return "terrain" if profile == "ardupilot" else "amsl"

    def profile_for(self, pose: VehiclePose) -> str | None:
        """The profile decided without asking the vehicle, or None (ask its HEARTBEAT)."""
        return self.autopilot or pose.autopilot

    def forcing(self, autopilot: str) -> "MissionPolicy":
        """This policy with ``autopilot`` forced for every vehicle, unless one is forced already
        (a fleet of SITL instances of one kind)."""
        return self if self.autopilot is not None else replace(self, autopilot=autopilot)

    def plan_block(self, missions: Iterable[Mission], deployment: Deployment | None = None) -> dict[str, Any]:
        """plan.json's ``missions`` block: the policy as given, and the profile each vehicle's
        mission was built for (``from_plan`` reads it back); over a DEM (or with a forced frame)
        also the altitude frame, as given and per vehicle."""
        missions = list(missions)
        out: dict[str, Any] = {"autopilot": self.autopilot, "hold_s": self.hold_s,
                               "autopilot_by_vehicle": {m.vehicle: m.autopilot for m in missions}}
        poses = {p.name: p for p in deployment.poses} if deployment is not None else {}
        if self.altitude_frame is not None or any(p.agl_m is not None for p in poses.values()):
            out["altitude_frame"] = self.altitude_frame
            out["altitude_frame_by_vehicle"] = {m.vehicle: self.frame_for(poses[m.vehicle], m.autopilot)
                                                for m in missions if m.vehicle in poses}
        return out


# --------------------------------------------------------------------------- --connect


def parse_connections(values: Sequence[str], vehicles: Deployment | Iterable[Any], *,
                      option: str = "--connect", where: str = "the plan") -> str | dict[str, str]:
    """``--connect`` values -> what a run is made with: one ``CONN`` for every vehicle (routed by
    sysid), or ``KEY=CONN`` entries where KEY names a vehicle, a link of the fleet (``link =`` in
    fleet.toml: every vehicle on it) or a sysid that only one vehicle has. Returns the one string,
    or vehicle name -> connection string. Raises InputError (exit 2) naming the bad value.

    ``vehicles``: a Deployment, or the vehicles themselves (see :func:`vehicle_rows`; e.g. a log's
    vehicles with their recorded link labels); ``option`` and ``where`` name the option and what
    the vehicles come from in the messages."""
    rows = vehicle_rows(vehicles)
    links = sorted({r.link for r in rows if r.link})
    if len(values) == 1 and "=" not in values[0].split(":", 1)[0]:
        check_connection_string(values[0], option)
        sysids = [r.sysid for r in rows]
        if len(set(sysids)) != len(sysids):
            raise InputError(f"{option} {values[0]!r}: the fleet's sysids repeat across its links "
                             f"({', '.join(links)}): give {option} LINK=CONN for each link")
        return values[0]
    by_name = {r.name: r for r in rows}
    by_sysid: dict[int, list[VehicleRow]] = {}
    for r in rows:
        by_sysid.setdefault(r.sysid, []).append(r)
    out: dict[str, str] = {}
    given: dict[str, str] = {}
    for v in values:
        key, sep, conn = v.partition("=")
        if not sep or not conn or (":" not in conn and not conn.startswith("/")):
            raise InputError(f"{option} {v!r}: expected CONN or NAME=CONN (e.g. uav1=udpout:127.0.0.1:14550)")
        if key in by_name:
            targets = [by_name[key]]
        elif key in links:
            targets = [r for r in rows if r.link == key]
        elif key.isdigit() and int(key) in by_sysid:
            targets = by_sysid[int(key)]
            if len(targets) > 1:
                raise InputError(f"{option} {v!r}: sysid {key} is used on several links "
                                 f"({', '.join(r.name for r in targets)}): name the vehicle or the link")
        else:
            raise InputError(f"{option} {v!r}: no vehicle, link or sysid {key!r} in {where}")
        check_connection_string(conn, f"{option} {v}")
        for r in targets:
            if r.name in out:
                raise InputError(f"{option} {v!r}: vehicle {r.name} (sysid {r.sysid}) already has "
                                 f"a connection ({given[r.name]!r}); give each vehicle one")
            out[r.name] = conn
            given[r.name] = v
    missing = [r.name for r in rows if r.name not in out]
    if missing:
        shown = ", ".join(missing[:8]) + (f" and {len(missing) - 8} more" if len(missing) > 8 else "")
        raise InputError(f"{option}: no connection given for vehicle(s) {shown}")
    seen: dict[tuple[str, int], str] = {}
    for r in rows:
        other = seen.setdefault((out[r.name], r.sysid), r.name)
        if other != r.name:
            raise InputError(f"{option}: {other} and {r.name} both have sysid {r.sysid} on {out[r.name]}: "
                             "a sysid must be unique on a link")
    return out


def link_labels(vehicles: Deployment | Iterable[Any],
                connections: str | Mapping[Any, str] | None = None) -> dict[str, str]:
    """Vehicle name -> the label of its link (the module doc says which), for runs whose sysids
    repeat; ``{}`` when every sysid is unique. The links are the distinct connection strings of
    ``connections``, or, with ``connections`` None, the fleet's named links. Deterministic: the
    same vehicles and connections give the same labels."""
    rows = vehicle_rows(vehicles)
    sysids = [r.sysid for r in rows]
    if len(set(sysids)) == len(sysids) or isinstance(connections, str):
        return {}
    groups: dict[Any, list[VehicleRow]] = {}
    for r in rows:
        key = r.link if connections is None else connection_for(connections, r.name, r.sysid)
        if connections is not None and key is None:
            continue                     # no connection: it fails before any link opens
        groups.setdefault(key, []).append(r)
    if len(groups) < 2:
        return {}
    owners: dict[str, int] = {}          # fleet link name -> on how many links it is
    for members in groups.values():
        for name in {m.link for m in members if m.link}:
            owners[name] = owners.get(name, 0) + 1
    wanted: list[str | None] = []
    for members in groups.values():
        fleet = {m.link for m in members}
        (only,) = fleet if len(fleet) == 1 else (None,)
        if only is not None and owners.get(only) == 1:
            wanted.append(only)
        elif len(members) == 1:
            wanted.append(members[0].name)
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
            out[m.name] = label
    return out


# --------------------------------------------------------------------------- the run


@dataclass(frozen=True)
class Run:
    """The vehicles of one run (in its order), the connections as given and the mission policy."""

    vehicles: tuple[RunVehicle, ...]
    policy: MissionPolicy = field(default_factory=MissionPolicy)
    connections: str | Mapping[Any, str] | None = None     # None: not connected (planning)

    @classmethod
    def of(cls, vehicles: Deployment | Iterable[Any], connections: str | Mapping[Any, str] | None = None,
           *, policy: MissionPolicy | None = None) -> "Run":
        """The run of these vehicles (:func:`vehicle_rows`) over ``connections`` (None: not
        connected; the fleet's named links label them)."""
        rows = vehicle_rows(vehicles)
        return cls._made(rows, link_labels(rows, connections), connections, policy)

    @classmethod
    def connect(cls, values: Sequence[str], vehicles: Deployment | Iterable[Any], *,
                policy: MissionPolicy | None = None, option: str = "--connect",
                where: str = "the plan") -> "Run":
        """The run over ``--connect`` values (:func:`parse_connections`)."""
        rows = vehicle_rows(vehicles)
        return cls.of(rows, parse_connections(values, rows, option=option, where=where), policy=policy)

    @classmethod
    def one_link_each(cls, vehicles: Deployment | Iterable[Any], *,
                      policy: MissionPolicy | None = None) -> "Run":
        """A fleet still to be started with a link of its own per vehicle (a simulated fleet):
        labelled as it will be flown, connected later with :meth:`connected`."""
        rows = vehicle_rows(vehicles)
        return cls._made(rows, link_labels(rows, {r.name: r.name for r in rows}), None, policy)

    @classmethod
    def _made(cls, rows: Sequence[VehicleRow], labels: Mapping[str, str],
              connections: str | Mapping[Any, str] | None, policy: MissionPolicy | None) -> "Run":
        policy = policy or MissionPolicy()
        return cls(tuple(RunVehicle(r.name, r.sysid, labels.get(r.name),
                                    None if connections is None else connection_for(connections, r.name, r.sysid),
                                    policy.autopilot or r.autopilot) for r in rows),
                   policy, connections)

    def connected(self, connections: str | Mapping[Any, str]) -> "Run":
        """The same vehicles, with their labels, on ``connections`` (e.g. once a simulated
        fleet has started)."""
        return replace(self, connections=connections, vehicles=tuple(
            replace(v, connection=connection_for(connections, v.name, v.sysid)) for v in self.vehicles))

    @functools.cached_property
    def _by_name(self) -> dict[str, RunVehicle]:
        out: dict[str, RunVehicle] = {}
        for v in self.vehicles:
            out.setdefault(v.name, v)
        return out

    def find(self, name: str) -> RunVehicle | None:
        """The vehicle of this name, or None."""
        return self._by_name.get(name)

    def key_of(self, name: str, sysid: int) -> VehicleKey:
        """Where the log files a vehicle: this run's vehicle of that name, else the plain sysid."""
        v = self.find(name)
        return v.key if v is not None else VehicleKey(int(sysid))

    @property
    def labels(self) -> dict[str, str]:
        """Vehicle name -> link label of the vehicles on labelled links (``{}``: sysids unique)."""
        return {v.name: v.link for v in self.vehicles if v.link is not None}


# --------------------------------------------------------------------------- who hears a run

Progress = Callable[[RunVehicle, str], None]       # (the vehicle, what it does now)


class RunSink(EventSink, Protocol):
    """The record of a run: the MCAP recorder (``log.writer.Recorder``); ``types.NullSink``
    records nothing. Hears every link's frames and events (``EventSink``), gives a labelled
    link its own sink, and takes the run's missions, telemetry, plan and poses by vehicle."""

    def for_link(self, label: str) -> EventSink: ...

    def record_missions(self, missions: Iterable[tuple[VehicleKey, Mission]]) -> None: ...

    def record_telemetry(self, vehicle: VehicleKey, lat_deg: float, lon_deg: float, alt_m: float,
                         time_ns: int | None = None) -> None: ...

    def record_inputs(self, inputs: dict[str, Any]) -> None: ...

    def record_plan(self, plan: dict[str, Any]) -> None: ...

    def record_geo(self, geojson: dict[str, Any] | str, topic: str = "/plan/geo") -> None: ...

    def record_pose(self, vehicle: VehicleKey, lat_deg: float, lon_deg: float, alt_m: float,
                    time_ns: int | None = None) -> None: ...

    def flush(self) -> None: ...
