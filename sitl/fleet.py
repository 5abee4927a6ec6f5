"""A fleet of simulated vehicles: N sysids on one UDP port, or one port each.

::

    with MockFleet(4, shared_port=True, autopilot=["ardupilot", "px4", "px4", "ardupilot"]) as f:
        f.connection_strings()     # {1: "udpout:127.0.0.1:PORT", 2: ..., ...} (same PORT)
        f.vehicles[0].mission

Public API (kept stable)::

    MockFleet(n, *, shared_port=True, base_sysid=1, autopilot="ardupilot" | list[str],
              faults=None, signing_key=None, speedup=1.0, bind=("127.0.0.1", 0), gcs=None,
              sysids=None, **vehicle_kw)     # vehicle_kw go to every MockVehicle
    .start() -> MockFleet   .stop()   context manager
    .vehicles -> list[MockVehicle]            sysids base_sysid .. base_sysid + n - 1
    .connection_strings() -> dict[int, str]   sysid -> "udpout:127.0.0.1:PORT"
    .run_forever(out=sys.stdout) -> None      print one line per vehicle, serve until Ctrl-C
    main(vehicles, port, autopilot, gcs, speedup, home_lat_deg=, home_lon_deg=) -> int
                                              the ``missionplan sim`` command (254 per port)

``sysids`` gives the vehicles' sysids (e.g. a plan's) instead of ``base_sysid`` onwards.
With ``shared_port`` one socket serves every vehicle, routed by ``target_system``; otherwise
each vehicle binds its own port (``bind``'s port must then be 0, or it is the first of
consecutive ports). ``faults`` is one ``FaultConfig`` for all: each vehicle draws its own
seeded streams (salted by its sysid), so the fleet is deterministic for a seed.
"""

from __future__ import annotations

import math
import sys
import threading
from typing import Any, Sequence, TextIO

from .endpoint import Endpoint, check_key
from .errors import SimConfigError, SimError
from .faults import FaultConfig
from .mock_vehicle import PROFILES, MockVehicle


class MockFleet:
    """N simulated vehicles with distinct sysids. See the module doc."""

    def __init__(self, n: int, *, shared_port: bool = True, base_sysid: int = 1,
                 autopilot: str | list[str] = "ardupilot", faults: FaultConfig | None = None,
                 signing_key: bytes | None = None, speedup: float = 1.0,
                 bind: tuple[str, int] = ("127.0.0.1", 0), gcs: tuple[str, int] | None = None,
                 sysids: list[int] | None = None, homes: Sequence[tuple[float, float]] | None = None,
                 **vehicle_kw: Any) -> None:
        if not isinstance(n, int) or n < 1:
            raise SimConfigError(f"simulated fleet: need at least one vehicle, got {n!r}")
        if sysids is not None:
            if len(sysids) != n or len(set(sysids)) != n:
                raise SimConfigError(f"simulated fleet: {n} distinct sysids needed, got "
                                     f"{list(sysids)}")
            for sid in sysids:
                if isinstance(sid, bool) or not isinstance(sid, int) or not 1 <= sid <= 255:
                    raise SimConfigError(f"simulated fleet: sysid {sid!r} is not in 1..255")
        elif not isinstance(base_sysid, int) or base_sysid < 1 or base_sysid + n - 1 > 255:
            raise SimConfigError(f"simulated fleet: sysids {base_sysid}..{base_sysid + n - 1} are "
                             f"not all in 1..255")
        if isinstance(autopilot, str):
            profiles = [autopilot] * n
        else:
            profiles = list(autopilot)
            if len(profiles) != n:
                raise SimConfigError(f"simulated fleet: {len(profiles)} autopilots given for "
                                 f"{n} vehicles")
        for p in profiles:
            if p not in PROFILES:
                raise SimConfigError(f"simulated fleet: autopilot must be one of "
                                 f"{', '.join(PROFILES)}, got {p!r}")
        self.shared_port = bool(shared_port)
        self.signing_key = check_key(signing_key, "simulated fleet")
        self.bind = (str(bind[0]), int(bind[1]))
        self.gcs = gcs
        self._endpoint: Endpoint | None = None
        self._running = False
        self.vehicles: list[MockVehicle] = []
        for i, profile in enumerate(profiles):
            vbind = self.bind
            if not self.shared_port and self.bind[1] != 0:
                vbind = (self.bind[0], self.bind[1] + i)
            kw = dict(vehicle_kw)
            if homes is not None:             # each vehicle on its own launch pad
                kw.update(home_lat_deg=float(homes[i][0]), home_lon_deg=float(homes[i][1]))
            self.vehicles.append(MockVehicle(
                sysids[i] if sysids is not None else base_sysid + i, autopilot=profile, bind=vbind, gcs=gcs, faults=faults,
                signing_key=self.signing_key, speedup=speedup, **kw))
        if self.shared_port:
            self._endpoint = Endpoint(self.bind, gcs, self.signing_key)
            for v in self.vehicles:
                self._endpoint.add(v)

    def start(self) -> "MockFleet":
        try:
            if self._endpoint is not None:
                self._endpoint.start()
            else:
                for v in self.vehicles:
                    v.start()
        except Exception:
            self.stop()
            raise
        self._running = True
        return self

    def stop(self) -> None:
        if self._endpoint is not None:
            self._endpoint.stop()
        for v in self.vehicles:
            v.stop()
        self._running = False

    def __enter__(self) -> "MockFleet":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def vehicle(self, sysid: int) -> MockVehicle:
        for v in self.vehicles:
            if v.sysid == sysid:
                return v
        raise SimConfigError(f"simulated fleet: no vehicle with sysid {sysid}")

    def connection_strings(self) -> dict[int, str]:
        """sysid -> the ``udpout:`` connection string a ground station uses for it."""
        return {v.sysid: v.connection_string for v in self.vehicles}

    def describe(self) -> list[str]:
        """One line per vehicle: sysid, autopilot, where to connect."""
        lines = []
        for v in self.vehicles:
            line = f"sysid {v.sysid:3d}  {v.autopilot:<9s}  connect {v.connection_string}"
            if self.gcs is not None:
                line += f"  (also sending to {self.gcs[0]}:{self.gcs[1]}: GCS uses udpin:)"
            lines.append(line)
        return lines

    def run_forever(self, out: TextIO | None = None, stop_event: threading.Event | None = None
                    ) -> None:
        """Start (if needed), print one line per vehicle, serve until Ctrl-C (or the event)."""
        out = out if out is not None else sys.stdout
        stop_event = stop_event or threading.Event()
        try:
            if not self._running:
                self.start()
            for line in self.describe():
                print(line, file=out, flush=True)
            print("simulated fleet running; Ctrl-C to stop", file=out, flush=True)
            while not stop_event.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()
            print("simulated fleet stopped", file=out, flush=True)


def _parse_hostport(text: str) -> tuple[str, int]:
    host, sep, port = str(text).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SimConfigError(f"--gcs: expected HOST:PORT, got {text!r}")
    return host, int(port)


MAX_SYSIDS_PER_LINK = 254          # MAVLink sysids 1..254 (255 is the ground station's)


def _swarm(vehicles: int, port: int, autopilot: str, gcs: str | None, speedup: float,
           kw: dict[str, Any], err: TextIO, stop_event: threading.Event | None = None) -> int:
    """More than 254 vehicles: several links, as a real swarm spreads over several radios. Link k
    (k = 0, 1, ...) is UDP ``port + k`` with sysids 1..254; one line per link, not per vehicle."""
    n_links = -(-vehicles // MAX_SYSIDS_PER_LINK)
    fleets: list[MockFleet] = []
    stop_event = stop_event or threading.Event()
    try:
        if port == 0 or port + n_links - 1 > 65535:
            raise SimConfigError(f"--port {port}: {vehicles} vehicles need {n_links} links on ports "
                                 f"{port}..{port + n_links - 1}")
        left = vehicles
        for k in range(n_links):
            n = min(left, MAX_SYSIDS_PER_LINK)
            left -= n
            fleets.append(MockFleet(n, shared_port=True, autopilot=autopilot, speedup=speedup,
                                    bind=("127.0.0.1", port + k),
                                    gcs=_parse_hostport(gcs) if gcs else None, **kw).start())
    except SimError as exc:
        for f in fleets:
            f.stop()
        print(f"missionplan: error: {exc}", file=err)
        return exc.exit_code
    try:
        for k, f in enumerate(fleets):
            print(f"link {k}: sysids 1..{len(f.vehicles)} ({autopilot}), connect "
                  f"{f.vehicles[0].connection_string}", flush=True)
        print(f"simulated fleet running ({vehicles} vehicles on {n_links} links); Ctrl-C to stop", flush=True)
        while not stop_event.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        for f in fleets:
            f.stop()
        print("simulated fleet stopped", flush=True)
    return 0


def main(vehicles: int, port: int, autopilot: str, gcs: str | None, speedup: float,
         home: tuple[float, float] | None = None, home_alt_m: float | None = None,
         sysids: Sequence[int] | None = None, autopilots: Sequence[str] | None = None,
         err: TextIO | None = None, home_lat_deg: float | None = None,
         home_lon_deg: float | None = None, telemetry_period_scale: float = 1.0,
         terrain: Any = None, pads: Sequence[tuple[float, float]] | None = None) -> int:
    """``missionplan sim``: a shared-port fleet on 127.0.0.1:PORT until Ctrl-C.

    ``telemetry_period_scale`` multiplies every telemetry stream's period (5: position at 1 Hz),
    e.g. for a swarm whose vehicles share a radio link. Past 254 vehicles: one link per 254.
    ``terrain``: a DEM's heights, ``terrain(lat_deg, lon_deg) -> (n,)`` metres AMSL: home stands
    at the ground's altitude there and the (ArduPilot) vehicles keep a terrain database filled
    over the terrain protocol by the ground station (``sitl.terrain_client``).

    ``home`` (lat, lon degrees; or ``home_lat_deg`` and ``home_lon_deg``) and ``home_alt_m``
    (AMSL) place every vehicle's home, e.g. at
    a plan's home; ``sysids`` (default 1..vehicles) and ``autopilots`` (one per vehicle,
    default ``autopilot`` for all) let ``sim --plan`` match a plan's fleet; ``pads`` (lat, lon
    per vehicle, with ``sysids``) stand each vehicle on its own launch pad. Returns the exit
    code: 0 after Ctrl-C; on a bad value or a port that cannot be bound, one line
    ``missionplan: error: ...`` on ``err`` (stderr) and 2 (usage) or 4 (link).
    """
    err = err if err is not None else sys.stderr
    if home is None and (home_lat_deg is not None or home_lon_deg is not None):
        home = (home_lat_deg, home_lon_deg)
    try:
        if not isinstance(port, int) or not 0 <= port < 65536:
            raise SimConfigError(f"--port: expected a UDP port number, got {port!r}")
        kw: dict[str, Any] = {}
        if telemetry_period_scale != 1.0:
            kw["telemetry_period_scale"] = telemetry_period_scale
        if home is not None:
            try:
                lat, lon = (float(v) for v in home)
            except (TypeError, ValueError):
                raise SimConfigError(f"--home: expected LAT,LON in degrees, got {home!r}") from None
            if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90
                    and -180 <= lon <= 180):
                raise SimConfigError(f"--home: ({lat}, {lon}) is not a latitude/longitude in "
                                     f"degrees")
            kw.update(home_lat_deg=lat, home_lon_deg=lon)
        if home_alt_m is not None:
            kw["home_alt_m"] = home_alt_m
        if terrain is not None:
            import inspect

            from .mock_vehicle import MockVehicle

            lat, lon = kw.get("home_lat_deg"), kw.get("home_lon_deg")
            if lat is None:
                defaults = inspect.signature(MockVehicle).parameters
                lat, lon = defaults["home_lat_deg"].default, defaults["home_lon_deg"].default
            alt = float(terrain([lat], [lon])[0])
            if not math.isfinite(alt):
                raise SimConfigError(f"--terrain: home {lat:.6f}, {lon:.6f} is outside the DEM's coverage")
            kw.update(home_lat_deg=lat, home_lon_deg=lon, home_alt_m=alt, terrain=True)
            print(f"terrain: home ground {alt:.1f} m AMSL; the vehicles ask the ground station for "
                  "terrain (TERRAIN_REQUEST)", flush=True)
        profiles: str | list[str] = autopilot if autopilots is None else list(autopilots)
        if sysids is None and vehicles > MAX_SYSIDS_PER_LINK:
            return _swarm(vehicles, port, autopilot, gcs, speedup, kw, err)
        if sysids is None:
            fleet = MockFleet(vehicles, shared_port=True, autopilot=profiles, speedup=speedup,
                              bind=("127.0.0.1", port),
                              gcs=_parse_hostport(gcs) if gcs else None, **kw)
        else:
            fleet = MockFleet(len(sysids), sysids=list(sysids), shared_port=True,
                              autopilot=profiles, speedup=speedup, bind=("127.0.0.1", port),
                              gcs=_parse_hostport(gcs) if gcs else None, homes=pads, **kw)
        fleet.start()
    except SimError as exc:
        print(f"missionplan: error: {exc}", file=err)
        return exc.exit_code
    fleet.run_forever()
    return 0
