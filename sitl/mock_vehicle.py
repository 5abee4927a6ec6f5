"""Our own simulated MAVLink vehicle: the vehicle side of the mission protocol on a real UDP socket.

It speaks MAVLink 2 through pymavlink's generated ``ardupilotmega`` dialect only, and never
imports the ground-station code (``missionplan.vehicles.transfer``/``link``/``upload``), so the two
sides of a test cannot share a bug.

Use::

    with MockVehicle(sysid=1, autopilot="px4") as v:
        conn = v.connection_string          # "udpout:127.0.0.1:PORT" for the ground station
        ...                                 # upload, download, fly
        v.mission                           # the items it stored, as received
        v.stats                             # counters (frames, items, NACKs, uploads, bad frames)

Public API (kept stable)::

    MockVehicle(sysid=1, *, autopilot="ardupilot", compid=1, bind=("127.0.0.1", 0), gcs=None,
                faults=None, signing_key=None, max_items=700, boot_no_space_s=0.0,
                truncate_on_count=None, speedup=1.0, home_lat_deg=33.6405,
                home_lon_deg=-117.8443, home_alt_m=10.0, refuse_arm=False,
                link_loss_at_s=None, ready_after_s=None, limits=None, gps_enabled=True,
                battery_failsafe_at_s=None)
    .start() -> MockVehicle     .stop()     context manager
    .address -> (host, port)    .connection_string -> "udpout:127.0.0.1:PORT"
    .mission -> list[MissionItem]            stored items as received (seq 0 included)
    .mission_as_downloaded(int_mode=True) -> list[MissionItem]   what a download returns now
    .stats -> dict[str, int]    .state -> VehicleState (position, heading, mode; see kinematics)
    .flight -> FlightModel      .silent -> bool
    .go_silent() / .restore_link()           simulate link loss from the test
    .battery_failsafe()                      the battery failsafe now (sitl.battery: RTL)

``refuse_arm`` makes every arming attempt fail (ArduPilot: COMMAND_ACK FAILED, PX4:
TEMPORARILY_REJECTED, with a STATUSTEXT); ``link_loss_at_s`` (simulated seconds after
start) makes the vehicle go silent: it sends nothing and ignores everything, but keeps
flying. ``ready_after_s`` (vehicle seconds; None = the profile's measured value, 42 s for
ArduCopter) is when the position estimate is ready; the whole boot timeline of ArduCopter
(GPS detected, EKF aligned, home set, IMUs consistent) scales with it, as do the
``Arm: ...`` refusals and periodic ``PreArm: ...`` STATUSTEXTs (see ``sitl.readiness``).
``gps_enabled=False`` makes a vehicle that never gets a fix (as SITL's ``SIM_GPS1_ENABLE 0``).
``terrain=True`` (ArduPilot profile) gives it a terrain database filled over the terrain
protocol (``sitl.terrain_client``): it asks for terrain, flies terrain-relative items above it,
and refuses to arm for a terrain-relative mission until it holds the terrain.
``boot_no_space_s`` (wall seconds, default 0) is ArduPilot's start-up before "ArduPilot
Ready": MISSION_COUNT gets NO_SPACE with "Only 0 items are supported", arming says
"Arm: System not initialised", and a mode set then is lost at its end (measured: about
``sitl.readiness.ARDUPILOT_BOOT_S`` vehicle seconds; pass that divided by the speed-up to
emulate it). ``limits`` overrides the profile's ``sitl.limits.KinematicLimits``.

Where things live (the vehicle side, split along its jobs):

- ``sitl.mock_vehicle`` — this class: lifecycle, message dispatch, the clocks, the flight
  model's stepping and readiness (``sitl.readiness``).
- ``sitl.endpoint`` — the UDP socket, signing, parsing, routing by sysid, timers.
- ``sitl.mission_server`` — the mission protocol base and the profile table;
  ``sitl.profile_ardupilot`` / ``sitl.profile_px4`` — each autopilot's item rules and server;
  ``sitl.geofence`` — fence and rally transfers (mission_type 1, 2) and the fence pre-arm check;
  ``sitl.params`` — the parameter protocol (``.params``: name -> value).
- ``sitl.commands`` — commands and flight modes; ``sitl.telemetry`` — the streams.
- ``sitl.interface`` — the vehicle as those parts see it (``Vehicle``, ``Served``, ...): they
  work through that public interface, never through this class's private members, and none
  of them imports this module.
- ``sitl.kinematics`` — the flight model; ``sitl.faults`` — seeded link faults;
  ``sitl.cnum`` — the C casts of the autopilots' storage; ``sitl.errors`` — our errors.

Both profiles answer MISSION_REQUEST with MISSION_ITEM and MISSION_REQUEST_INT with
MISSION_ITEM_INT (as the real autopilots do), answer MISSION_COUNT with NO_SPACE when
``count > max_items`` and for ``boot_no_space_s`` seconds after ``start()`` (as ArduPilot
does right after boot), and accept MISSION_COUNT 0 as a clear.

Clocks: the mission protocol, heartbeats and telemetry run on the wall clock (what a ground
station sees); the flight model and its timers (hold times, GPS/EKF ready delay,
``link_loss_at_s``) and PX4's mission-protocol timeouts (as PX4's run on its own clock) run on
a simulation clock ``speedup`` times faster.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missionplan.types import MissionItem

from .battery import Battery, failsafe_mode, failsafe_texts
from .commands import COPTER_MODES, PX4_AUTO_SUB_MODES, PX4_MAIN_MODES, Commands, px4_custom_mode
from .endpoint import Endpoint, check_key, signing_timestamp
from .errors import SimConfigError
from .faults import FaultConfig, FaultInjector
from .kinematics import FlightModel, VehicleState
from .limits import KinematicLimits
from .geofence import TypedStore, breach_reason
from .mission_server import MissionServer
from .params import ParamStore
from .profile_ardupilot import ArduPilotMissionServer, ardupilot_accept
from .profile_px4 import PX4MissionServer, px4_accept, px4_download_view, px4_wrap_yaw_deg
from .telemetry import Telemetry
from .terrain_client import TERRAIN_STREAMS_S, TerrainPart

__all__ = ["MockVehicle", "PROFILES", "COPTER_MODES", "PX4_MAIN_MODES", "PX4_AUTO_SUB_MODES",
           "px4_custom_mode", "ardupilot_accept", "px4_accept", "px4_download_view",
           "px4_wrap_yaw_deg"]

PROFILES = ("ardupilot", "px4")

M = mavlink2  # short alias for constants

PHYSICS_DT_S = 0.05               # simulation step of the flight model
MAX_STEPS_PER_TICK = 4000


class MockVehicle:
    """A simulated quadrotor speaking MAVLink 2 on a real UDP socket. See the module doc.

    Its parts (endpoint, mission server, commands, telemetry) work through the public
    interface ``sitl.interface.Vehicle`` / ``Served`` that this class provides (the members
    under "the parts' interface" below), never through its private members.
    """

    def __init__(self, sysid: int = 1, *, autopilot: str = "ardupilot", compid: int = 1,
                 bind: tuple[str, int] = ("127.0.0.1", 0), gcs: tuple[str, int] | None = None,
                 faults: FaultConfig | None = None, signing_key: bytes | None = None,
                 max_items: int = 700, boot_no_space_s: float = 0.0,
                 truncate_on_count: bool | None = None, speedup: float = 1.0,
                 home_lat_deg: float = 33.6405, home_lon_deg: float = -117.8443,
                 home_alt_m: float = 10.0, refuse_arm: bool = False,
                 link_loss_at_s: float | None = None, ready_after_s: float | None = None,
                 limits: KinematicLimits | None = None, gps_enabled: bool = True,
                 telemetry_period_scale: float = 1.0, terrain: bool = False,
                 terrain_spacing_m: int = 100, battery_failsafe_at_s: float | None = None) -> None:
        where = f"simulated vehicle sysid {sysid}"
        if not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise SimConfigError(f"{where}: sysid must be an integer in 1..255")
        if not isinstance(compid, int) or not 1 <= compid <= 255:
            raise SimConfigError(f"{where}: compid must be an integer in 1..255, got {compid!r}")
        if autopilot not in PROFILES:
            raise SimConfigError(f"{where}: autopilot must be one of {', '.join(PROFILES)}, "
                             f"got {autopilot!r}")
        if not isinstance(max_items, int) or max_items < 0:
            raise SimConfigError(f"{where}: max_items must be a non-negative integer")
        if not (isinstance(speedup, (int, float)) and math.isfinite(speedup) and speedup > 0):
            raise SimConfigError(f"{where}: speedup must be a positive number, got {speedup!r}")
        for name, val in (("home_lat_deg", home_lat_deg), ("home_lon_deg", home_lon_deg),
                          ("home_alt_m", home_alt_m), ("boot_no_space_s", boot_no_space_s),
                          ("ready_after_s", 0.0 if ready_after_s is None else ready_after_s)):
            if not (isinstance(val, (int, float)) and math.isfinite(val)):
                raise SimConfigError(f"{where}: {name} must be a finite number, got {val!r}")
        if not -90 <= home_lat_deg <= 90 or not -180 <= home_lon_deg <= 180:
            raise SimConfigError(f"{where}: home ({home_lat_deg}, {home_lon_deg}) is not a "
                             f"latitude/longitude in degrees")
        if not (isinstance(telemetry_period_scale, (int, float)) and math.isfinite(telemetry_period_scale)
                and telemetry_period_scale > 0):
            raise SimConfigError(f"{where}: telemetry_period_scale must be a positive number, "
                                 f"got {telemetry_period_scale!r}")
        if faults is not None and not isinstance(faults, FaultConfig):
            raise SimConfigError(f"{where}: faults must be a sitl.faults.FaultConfig")
        self.sysid = sysid
        self.compid = compid
        self.autopilot = autopilot
        self.bind = bind
        self.gcs = gcs
        self.fault_config = faults
        self.signing_key = check_key(signing_key, where)
        self.max_items = max_items
        self.boot_no_space_s = float(boot_no_space_s)
        self.truncate_on_count = (autopilot == "ardupilot") if truncate_on_count is None \
            else bool(truncate_on_count)
        self.speedup = float(speedup)
        self.home_lat_deg = float(home_lat_deg)
        self.home_lon_deg = float(home_lon_deg)
        self.home_alt_m = float(home_alt_m)
        self.refuse_arm = bool(refuse_arm)
        self.link_loss_at_s = None if link_loss_at_s is None else float(link_loss_at_s)
        self.battery = Battery(None if battery_failsafe_at_s is None else float(battery_failsafe_at_s))
        self.gps_enabled = bool(gps_enabled)
        self.limits = limits
        self.last_error: str | None = None

        self._endpoint: Endpoint | None = None
        self._own_endpoint = False
        self._faults = FaultInjector(faults, salt=f"sysid{sysid}")
        self._mav = mavlink2.MAVLink(None, sysid, compid)
        if self.signing_key is not None:
            self._mav.signing.secret_key = self.signing_key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = 0
            self._mav.signing.timestamp = signing_timestamp()
        self._stats: dict[str, int] = {}
        self._start_wall = time.monotonic()
        self._silent = False
        self._next_heartbeat = 0.0
        self._started = False
        self._sim_done_s = 0.0
        self._server: MissionServer = (ArduPilotMissionServer(self) if autopilot == "ardupilot"
                                       else PX4MissionServer(self))
        # every stream's period times the scale (a swarm on one radio link streams less)
        self._telemetry = Telemetry(self, self._server, telemetry_period_scale)
        self._commands = Commands(self, self._server, self._telemetry)
        self._flight = self._make_flight(ready_after_s)
        self.ready_after_s = self._flight.ready_after_s
        self._typed = {t: TypedStore(self, t) for t in (M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY)}
        self._params = ParamStore(self)
        self._flight.readiness.fence_check = lambda: breach_reason(
            self._typed[M.MAV_MISSION_TYPE_FENCE], self._flight.state.lat_deg, self._flight.state.lon_deg)
        self._booting = False
        self._home_sent = False
        self._terrain: TerrainPart | None = None
        if terrain and autopilot == "ardupilot":       # its terrain database (sitl.terrain_client)
            self._terrain = TerrainPart(self, terrain_spacing_m)
            for name, period_s in TERRAIN_STREAMS_S.items():
                self._telemetry.add_stream(name, period_s * telemetry_period_scale, self._terrain.send)

    # ------------------------------------------------------------------ public API
    def start(self) -> "MockVehicle":
        """Open the socket (if not shared) and start serving. Returns self."""
        if self._endpoint is None:
            ep = Endpoint(self.bind, self.gcs, self.signing_key)
            ep.add(self)
            self._own_endpoint = True
        if self._own_endpoint:
            self._endpoint.start()
        elif not self._started:
            self.on_start(time.monotonic())
        return self

    def stop(self) -> None:
        """Stop serving and close the socket (a shared socket is closed by its fleet)."""
        if self._own_endpoint and self._endpoint is not None:
            self._endpoint.stop()
        self._started = False

    def __enter__(self) -> "MockVehicle":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the vehicle listens on."""
        if self._endpoint is None:
            return (str(self.bind[0]), int(self.bind[1]))
        return self._endpoint.address

    @property
    def connection_string(self) -> str:
        """How a ground station reaches it: ``udpout:127.0.0.1:PORT``."""
        host, port = self.address
        if host in ("0.0.0.0", ""):
            host = "127.0.0.1"
        return f"udpout:{host}:{port}"

    @property
    def mission(self) -> list[MissionItem]:
        """The stored mission items as received (MISSION_ITEM_INT fields), a copy."""
        with self._lock():
            return [s.raw for s in self._server.committed]

    def mission_as_downloaded(self, int_mode: bool = True) -> list[MissionItem]:
        """What a download (MISSION_REQUEST_INT when ``int_mode``) returns right now."""
        with self._lock():
            srv = self._server
            return [dataclasses.replace(srv.download_item(i, int_mode),
                                        current=1 if i == srv.current_seq else 0)
                    for i in range(srv.count)]

    @property
    def fence(self) -> list[MissionItem]:
        """The stored fence items (as a download returns them)."""
        with self._lock():
            return self._typed[M.MAV_MISSION_TYPE_FENCE].snapshot()

    @property
    def rally(self) -> list[MissionItem]:
        """The stored rally points (as a download returns them)."""
        with self._lock():
            return self._typed[M.MAV_MISSION_TYPE_RALLY].snapshot()

    @property
    def params(self) -> dict[str, float]:
        with self._lock():
            return {k: v[0] for k, v in self._params.values.items()}

    @property
    def stats(self) -> dict[str, int]:
        """Counters: frames_rx/tx, items_received, nacks_sent, uploads_completed, bad_frames..."""
        with self._lock():
            out = dict.fromkeys(("frames_rx", "frames_tx", "items_received", "items_sent",
                                 "nacks_sent", "uploads_completed", "uploads_failed",
                                 "requests_sent", "rerequests", "final_acks_lost",
                                 "handler_errors", "commands_received"), 0)
            out.update(self._stats)
            if self._endpoint is not None:
                out.update(self._endpoint.stats)
            for k, n in self._faults.counts.items():
                out["faults_" + k] = n
            return out

    def go_silent(self) -> None:
        """Simulate link loss: stop sending and ignore everything received (keeps flying)."""
        self._silent = True

    def battery_failsafe(self) -> None:
        """Bring on the battery failsafe now (``sitl.battery``): the charge falls to the failsafe
        level, the vehicle says so in its autopilot's words and returns (RTL)."""
        with self._lock():
            self.battery.fail_now()

    def restore_link(self) -> None:
        self._silent = False
        self.link_loss_at_s = None

    @property
    def silent(self) -> bool:
        return self._silent

    # ------------------------------------------------------------------ the parts' interface
    # (sitl.interface.Vehicle: what the mission server, commands and telemetry use)
    @property
    def mav(self) -> Any:
        """The MAVLink 2 encoder of this vehicle (sysid, compid, signing)."""
        return self._mav

    @property
    def faults(self) -> FaultInjector:
        return self._faults

    @property
    def booting(self) -> bool:
        """ArduPilot's start-up: "ArduPilot Ready" not yet said."""
        return self._booting

    def tally(self, key: str, n: int = 1) -> None:
        self._stats[key] = self._stats.get(key, 0) + n

    def now_s(self) -> float:
        return time.monotonic() - self._start_wall

    def sim_s(self) -> float:
        return self.now_s() * self.speedup

    def in_boot_no_space(self, now_s: float) -> bool:
        return now_s < self.boot_no_space_s

    def send(self, msg: Any) -> None:
        if self._silent or self._endpoint is None:
            return
        buf = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        delays = self._faults.plan("tx", msg.get_type())
        ep = self._endpoint
        for d in delays:
            self.tally("frames_tx")
            if d <= 0:
                ep.transmit(buf)
            else:
                ep.schedule(d, lambda: ep.transmit(buf))

    def statustext(self, severity: int, text: str) -> None:
        self.send(self._mav.statustext_encode(severity, text.encode()[:50]))

    # (sitl.interface.Served: what the endpoint uses)
    def attach(self, endpoint: Endpoint) -> None:
        self._endpoint = endpoint

    def on_start(self, now_wall: float) -> None:
        self._start_wall = now_wall
        self._next_heartbeat = 0.0
        self._started = True
        self._booting = self.boot_no_space_s > 0
        self._flight_start()

    def greet(self) -> None:
        if self._started and not self._silent:
            self._telemetry.send_heartbeat()

    def handler_failed(self, error: str) -> None:
        self.tally("handler_errors")
        self.last_error = error

    def receive(self, msg: Any, addr: tuple[str, int]) -> None:
        if self._silent:
            return
        self.tally("frames_rx")
        delays = self._faults.plan("rx", msg.get_type())
        for d in delays:
            if d <= 0:
                self._handle(msg)
            else:
                self._endpoint.schedule(d, lambda: self._handle(msg))

    # ------------------------------------------------------------------ internals
    def _lock(self):
        return self._endpoint.lock if self._endpoint is not None else threading.RLock()

    _MISSION_MSGS = {"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST",
                     "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK",
                     "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_WRITE_PARTIAL_LIST"}

    def _targets_me(self, msg: Any, mission: bool) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if mission and self.autopilot == "px4" and ts != self.sysid:
            return False                      # PX4 wants its own sysid on mission messages
        if ts not in (0, self.sysid):
            return False
        return tc in (0, self.compid, M.MAV_COMP_ID_MISSIONPLANNER)

    def _handle(self, msg: Any) -> None:
        if self._silent:
            return
        name = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        now_s = self.now_s()
        if name in self._MISSION_MSGS:
            if not self._targets_me(msg, mission=True):
                self.tally("ignored_messages")
                return
            mt = int(getattr(msg, "mission_type", 0) or 0)
            srv = self._typed.get(mt, self._server)
            if name == "MISSION_CLEAR_ALL" and mt == M.MAV_MISSION_TYPE_ALL:
                for store in self._typed.values():
                    store.receiving = False
                    store.items, store.active = [], []
            if name == "MISSION_COUNT":
                srv.on_count(msg, src, now_s)
            elif name == "MISSION_ITEM_INT":
                srv.on_item(msg, src, True, now_s)
            elif name == "MISSION_ITEM":
                srv.on_item(msg, src, False, now_s)
            elif name == "MISSION_REQUEST_LIST":
                srv.on_request_list(msg, src, now_s)
            elif name == "MISSION_REQUEST_INT":
                srv.on_request(msg, src, True, now_s)
            elif name == "MISSION_REQUEST":
                srv.on_request(msg, src, False, now_s)
            elif name == "MISSION_ACK":
                srv.on_ack(msg, src, now_s)
            elif name == "MISSION_CLEAR_ALL":
                srv.on_clear_all(msg, src, now_s)
            elif name == "MISSION_SET_CURRENT":
                srv.on_set_current(msg, src, now_s)
            elif name == "MISSION_WRITE_PARTIAL_LIST":
                srv.on_write_partial(msg, src, now_s)
            return
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._targets_me(msg, mission=False):
                self.tally("ignored_messages")
                return
            self.tally("commands_received")
            self._commands.on_command(msg, src)
            return
        if name == "SET_MODE":
            if getattr(msg, "target_system", 0) not in (0, self.sysid):
                return
            self._commands.on_set_mode(msg, src)
            return
        if name in ("PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST"):
            self._params.on_message(msg, src)
            return
        if self._terrain is not None and self._terrain.handle(msg):
            return
        # HEARTBEAT and everything else from a GCS: nothing to do.

    def tick(self, now_wall: float) -> None:
        if not self._started:
            return
        now_s = now_wall - self._start_wall
        sim_s = now_s * self.speedup
        if self.link_loss_at_s is not None and not self._silent and sim_s >= self.link_loss_at_s:
            self._silent = True
        self._flight_tick(now_s, sim_s)
        if self._booting and not self.in_boot_no_space(now_s):
            self._boot_done()
        if self._silent:
            return
        self._server.tick(now_s)
        for store in self._typed.values():
            store.tick(now_s)
        if now_s >= self._next_heartbeat:
            # 1 Hz of vehicle time, as the autopilots send it (at most 20 Hz of wall time)
            self._next_heartbeat = now_s + max(0.05, 1.0 / self.speedup)
            self._telemetry.send_heartbeat()
        self._telemetry.send_streams(now_s, sim_s)

    # ------------------------------------------------------------------ heartbeat & modes
    # ------------------------------------------------------------------ flight model
    def _make_flight(self, ready_after_s: float | None) -> FlightModel:
        return FlightModel(self.autopilot, self.home_lat_deg, self.home_lon_deg,
                           self.home_alt_m, limits=self.limits, ready_after_s=ready_after_s,
                           gps_enabled=self.gps_enabled)

    def _boot_done(self) -> None:
        """End of ArduPilot's start-up: a mode set during it is lost (measured on SITL)."""
        self._booting = False
        if self.autopilot == "ardupilot":
            fm = self._flight
            if not fm.armed and fm.state.mode != "STABILIZE":
                fm.state.mode = "STABILIZE"
                fm.mission_active = False
            self.statustext(M.MAV_SEVERITY_INFO, "ArduPilot Ready")

    def _flight_start(self) -> None:
        self._home_sent = False
        self._sim_done_s = 0.0
        self._telemetry.restart()

    def _flight_tick(self, now_s: float, sim_s: float) -> None:
        fm = self._flight
        steps = int((sim_s - self._sim_done_s) / PHYSICS_DT_S)
        if steps > MAX_STEPS_PER_TICK:              # far behind (a stalled thread): skip ahead
            self._sim_done_s = sim_s - MAX_STEPS_PER_TICK * PHYSICS_DT_S
            steps = MAX_STEPS_PER_TICK
        for _ in range(max(0, steps)):
            fm.step(PHYSICS_DT_S)
            self._sim_done_s += PHYSICS_DT_S
        if fm.events:
            events, fm.events = fm.events, []
            for kind, value in events:
                if kind == "MISSION_CURRENT":
                    self._server.current_seq = int(value)
                    self._server.send_current()
                elif kind == "MISSION_ITEM_REACHED":
                    self.send(self._mav.mission_item_reached_encode(int(value)))
                elif kind == "STATUSTEXT":
                    self.statustext(M.MAV_SEVERITY_INFO, str(value))
        if not self._home_sent and fm.readiness.home_set(fm.time_s):
            self._home_sent = True                   # sent when home is set, then every 5 s
            self._telemetry.send_named("HOME_POSITION", sim_s)
        mode = failsafe_mode(self.autopilot) if self.battery.failsafe_due(fm.flight_time_s, fm.armed) else None
        if self.autopilot == "ardupilot":
            mode = self.battery.voltage_failsafe(self._params.get, fm.time_s, fm.armed) or mode
        if mode is not None:
            for text in failsafe_texts(self.autopilot, self.battery, fm.flight_time_s):
                self.statustext(M.MAV_SEVERITY_WARNING, text)
            fm.set_mode(mode)
        prearm = fm.readiness.prearm_due(fm.time_s, fm.state.mode, fm.armed)
        if prearm is not None:
            self.statustext(M.MAV_SEVERITY_CRITICAL, prearm)

    @property
    def state(self) -> VehicleState:
        """A copy of the flight state (position, heading, mode, armed, gimbal)."""
        with self._lock():
            return dataclasses.replace(self._flight.state)

    @property
    def flight(self) -> FlightModel:
        """The flight model itself (read it under care: it runs on the vehicle thread)."""
        return self._flight

    def __repr__(self) -> str:
        return (f"MockVehicle(sysid={self.sysid}, autopilot={self.autopilot!r}, "
                f"address={self.address!r})")
