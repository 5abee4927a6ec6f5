"""A fleet of simulated vehicles: N sysids on one UDP port, or one port each.

::

    with MockFleet(4, shared_port=True, autopilot=["ardupilot", "px4", "px4", "ardupilot"]) as f:
        f.connection_strings()     # {1: "udpout:127.0.0.1:PORT", 2: ..., ...} (same PORT)
        f.vehicles[0].mission

Public API (kept stable)::

    MockFleet(n, *, shared_port=True, base_sysid=1, autopilot="ardupilot" | list[str],
              faults=None, signing_key=None, speedup=1.0, bind=("127.0.0.1", 0), gcs=None,
              **vehicle_kw)                  # vehicle_kw go to every MockVehicle
    .start() -> MockFleet   .stop()   context manager
    .vehicles -> list[MockVehicle]            sysids base_sysid .. base_sysid + n - 1
    .connection_strings() -> dict[int, str]   sysid -> "udpout:127.0.0.1:PORT"
    .run_forever(out=sys.stdout) -> None      print one line per vehicle, serve until Ctrl-C
    main(vehicles, port, autopilot, gcs, speedup, home_lat_deg=, home_lon_deg=) -> int
                                              the ``missionplan sim`` command (254 per port)

With ``shared_port`` one socket serves every vehicle, routed by ``target_system``; otherwise
each vehicle binds its own port (``bind``'s port must then be 0, or it is the first of
consecutive ports). ``faults`` is one ``FaultConfig`` for all: each vehicle draws its own
seeded streams (salted by its sysid), so the fleet is deterministic for a seed.
"""

from __future__ import annotations

import sys
import threading
from typing import Any, TextIO

from .endpoint import Endpoint, check_key
from .errors import SimConfigError
from .faults import FaultConfig
from .mock_vehicle import PROFILES, MockVehicle


class MockFleet:
    """N simulated vehicles with distinct sysids. See the module doc."""

    def __init__(self, n: int, *, shared_port: bool = True, base_sysid: int = 1,
                 autopilot: str | list[str] = "ardupilot", faults: FaultConfig | None = None,
                 signing_key: bytes | None = None, speedup: float = 1.0,
                 bind: tuple[str, int] = ("127.0.0.1", 0), gcs: tuple[str, int] | None = None,
                 **vehicle_kw: Any) -> None:
        if not isinstance(n, int) or n < 1:
            raise SimConfigError(f"simulated fleet: need at least one vehicle, got {n!r}")
        if not isinstance(base_sysid, int) or base_sysid < 1 or base_sysid + n - 1 > 255:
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
            self.vehicles.append(MockVehicle(
                base_sysid + i, autopilot=profile, bind=vbind, gcs=gcs, faults=faults,
                signing_key=self.signing_key, speedup=speedup, **vehicle_kw))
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


def main(vehicles: int, port: int, autopilot: str, gcs: str | None, speedup: float, *,
         home_lat_deg: float | None = None, home_lon_deg: float | None = None,
         out: TextIO | None = None, stop_event: threading.Event | None = None) -> int:
    """``missionplan sim``: simulated vehicles on 127.0.0.1 until Ctrl-C. Returns 0.

    Up to 254 vehicles share UDP ``port`` (sysids 1..N); a larger swarm lives on several links,
    one port each: link k (k = 0, 1, ...) on ``port + k`` with sysids 1..254, as a real swarm
    spreads over several radios. ``home_lat_deg``/``home_lon_deg``: where they stand at start.
    """
    out = out if out is not None else sys.stdout
    if not isinstance(port, int) or not 0 <= port < 65536:
        raise SimConfigError(f"--port: expected a UDP port number, got {port!r}")
    n_links = -(-vehicles // MAX_SYSIDS_PER_LINK)
    if n_links > 1 and (port == 0 or port + n_links - 1 > 65535):
        raise SimConfigError(f"--port {port}: {n_links} links need ports {port}..{port + n_links - 1}")
    home = {}
    if home_lat_deg is not None:
        home = {"home_lat_deg": float(home_lat_deg), "home_lon_deg": float(home_lon_deg)}
    gcs_addr = _parse_hostport(gcs) if gcs else None
    fleets = []
    stop_event = stop_event or threading.Event()
    try:
        left = vehicles
        for k in range(n_links):
            n = min(left, MAX_SYSIDS_PER_LINK)
            left -= n
            fleets.append(MockFleet(n, shared_port=True, autopilot=autopilot, speedup=speedup,
                                    bind=("127.0.0.1", port + k), gcs=gcs_addr, **home).start())
        if n_links == 1 and vehicles <= 20:
            for line in fleets[0].describe():
                print(line, file=out, flush=True)
        else:
            for k, f in enumerate(fleets):
                conn = f.vehicles[0].connection_string
                print(f"link {k}: sysids 1..{len(f.vehicles)} ({f.vehicles[0].autopilot}), connect "
                      f"{conn}", file=out, flush=True)
        print(f"simulated fleet running ({vehicles} vehicles on {n_links} link(s)); Ctrl-C to stop",
              file=out, flush=True)
        while not stop_event.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        for f in fleets:
            f.stop()
        print("simulated fleet stopped", file=out, flush=True)
    return 0
