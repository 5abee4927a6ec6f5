"""The simulated vehicle as its parts see it: the small public interface they work through.

``sitl.mock_vehicle.MockVehicle`` is put together from parts -- the endpoint (``sitl.endpoint``),
the mission server and its profiles (``sitl.mission_server``, ``sitl.profile_ardupilot``,
``sitl.profile_px4``), commands (``sitl.commands``) and telemetry (``sitl.telemetry``) -- and
every part depends on these protocols, never on ``MockVehicle`` itself nor on its private
members, so no part imports ``mock_vehicle`` and the parts form no import cycle:

``Vehicle``
    What the mission server, commands and telemetry use: the vehicle's configuration, the
    wire (``send`` a message, a ``statustext``, ``tally`` a counter, the ``mav`` encoder, the
    ``faults`` injector), its clocks and its flight model.
``MissionStore``
    What commands and telemetry use of the mission server.
``Streams``
    What commands use of telemetry (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE).
``Served``
    What the endpoint uses of each vehicle it serves.
"""

from __future__ import annotations

from typing import Any, Protocol

from .battery import Battery
from .faults import FaultInjector
from .kinematics import FlightModel

__all__ = ["Vehicle", "MissionStore", "Streams", "Served"]


class Vehicle(Protocol):
    """One simulated vehicle, as its mission server, commands and telemetry use it."""

    sysid: int
    compid: int
    autopilot: str                    # 'ardupilot' | 'px4'
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float                 # AMSL of home
    max_items: int
    truncate_on_count: bool
    refuse_arm: bool
    signing_key: bytes | None
    speedup: float                    # vehicle seconds per wall second (PX4's timers run on it)
    battery: Battery                  # its charge and failsafe (sitl.battery)

    @property
    def mav(self) -> Any:
        """The vehicle's MAVLink 2 encoder (pymavlink ``MAVLink``): its ``*_encode`` methods."""

    @property
    def faults(self) -> FaultInjector:
        """The vehicle's seeded link faults (NACKed items, lost final ACKs)."""

    @property
    def flight(self) -> FlightModel:
        """The flight model (position, mode, arming, the mission it flies)."""

    @property
    def booting(self) -> bool:
        """ArduPilot's start-up ("ArduPilot Ready" not yet said)."""

    def send(self, msg: Any) -> None:
        """Send one message to the ground stations (faults and signing applied; silent: nothing)."""

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (cut to 50 bytes, as the autopilots do)."""

    def tally(self, key: str, n: int = 1) -> None:
        """Add ``n`` to the counter ``key`` of the vehicle's ``stats``."""

    def now_s(self) -> float:
        """Wall seconds since the vehicle started (the mission protocol's clock)."""

    def sim_s(self) -> float:
        """Vehicle (simulation) seconds since it started."""

    def in_boot_no_space(self, now_s: float) -> bool:
        """Whether ``now_s`` is inside ArduPilot's start-up (MISSION_COUNT gets NO_SPACE)."""


class MissionStore(Protocol):
    """The mission server, as commands and telemetry use it."""

    current_seq: int

    @property
    def count(self) -> int:
        """Items stored."""

    def send_ack(self, to: tuple[int, int], result: int, mission_type: int = 0, *,
                 final: bool = False) -> None:
        """Send a MISSION_ACK to ``to`` (sysid, compid)."""

    def send_current(self) -> None:
        """Send MISSION_CURRENT."""


class Streams(Protocol):
    """The telemetry streams, as commands use them."""

    def send_named(self, name: str, sim_s: float | None = None) -> bool:
        """Send one message by name now; False if the vehicle does not produce it."""

    def has_stream(self, name: str) -> bool:
        """Whether ``name`` is one of the periodic streams."""

    def set_interval(self, name: str, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: < 0 stops, 0 restores the default; False for an unknown name."""


class Served(Protocol):
    """A vehicle, as the endpoint that carries its frames serves it."""

    sysid: int

    def attach(self, endpoint: Any) -> None:
        """Use ``endpoint`` (``sitl.endpoint.Endpoint``) for sending, timers and the lock."""

    def on_start(self, now_wall: float) -> None:
        """The endpoint starts serving at monotonic time ``now_wall``."""

    def greet(self) -> None:
        """A ground station was heard for the first time: a HEARTBEAT now, if serving."""

    def receive(self, msg: Any, addr: tuple[str, int]) -> None:
        """A message for this vehicle from ``addr``."""

    def tick(self, now_wall: float) -> None:
        """Time passed: timers, the flight model, the streams."""

    def handler_failed(self, error: str) -> None:
        """A handler raised (``error``: its traceback); counted, kept in ``last_error``."""
