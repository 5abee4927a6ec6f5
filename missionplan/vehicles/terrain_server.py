"""Serving terrain to the vehicles (TERRAIN_REQUEST -> TERRAIN_DATA) as a step machine.

ArduPilot keeps a terrain database (AP_Terrain) that it fills from the ground station: it sends
TERRAIN_REQUEST (``lat``/``lon`` of a grid block's south-west corner, ``grid_spacing`` metres,
a 56-bit ``mask``) about every 2 s while blocks are missing, and TERRAIN_REPORT (``pending`` /
``loaded`` 4 x 4 blocks, the terrain height under it). The answer, one TERRAIN_DATA per set bit
``b`` (MAVProxy's terrain module is the reference ground side; AP_Terrain's
``handle_terrain_data`` the reader): the same ``lat``/``lon``/``grid_spacing``, ``gridbit`` b,
and 16 int16 heights in metres above the geoid, ``data[4 x + y]`` the point ``x`` steps north
and ``y`` steps east of the block's corner, the block ``b // 8`` blocks (of 4 points) north and
``b % 8`` east of the request's corner.

**Where each point is** (``grid_point_latlon``), as AP_Terrain computes it: grids start on whole
degrees (``calculate_grid_info``); a point's north and east distances from that reference are
whole multiples of ``grid_spacing``; the point is at ``lat = ref + N / s`` and
``lon = ref + E / (s cos(mid-latitude))`` with ArduPilot's flat-earth ``s =
LOCATION_SCALING_FACTOR`` (m per 1e-7 degree, ``Location::offset`` / ``get_distance_NE``).
MAVProxy offsets the request corner along rhumb lines instead; the two agree to well under a
metre over a block (a test compares them).

**What the vehicle will believe** (``TerrainSource.ardupilot_height_m``): the bilinear
interpolation of the four grid points around a location, with the heights rounded to whole
metres as they travel, exactly AP_Terrain's ``height_amsl``. A terrain-relative mission item
whose altitude is ``alt above home - (that height at the pose - that height at home)`` puts the
vehicle at the planned altitude above the geoid even where the 100 m grid is coarser than the
DEM (``ardupilot_terrain_alt_m``).

``TerrainServer`` (one per vehicle, on the driver loop beside the vehicle's flight; no socket,
an injected clock and ``send``): asks for TERRAIN_REQUEST and TERRAIN_REPORT with
SET_MESSAGE_INTERVAL, answers each request's bits, at most ``rate_hz`` blocks a second, and keeps
what the vehicle reports. A new request replaces the one being served, as MAVProxy does, but a
block sent less than ``resend_s`` ago is not sent again: a vehicle at a simulation speed-up asks
(every 2 s of its time) faster than a request's 56 blocks go out, and answering each request
from its first bit would send the first blocks over and over and the last never (measured on
ArduCopter SITL at --speedup 10). It keeps ``pending``, ``loaded``, ``terrain_height_m``, ``current_height_m``. Blocks
the DEM does not cover are not sent (the vehicle keeps them pending, and the status says how
many there were). It is done when ``done_when()`` says so (its vehicle's flight ended).

**Home check.** A vehicle standing disarmed on the ground reports ``current_height`` (its height
above its terrain) close to 0; where it is more than ``HOME_CHECK_M`` off, its home altitude and
the served terrain disagree (measured on ArduCopter: a home given 604 m below the DEM's ground
made it believe itself 604 m under the ground) and the status says so (``home_off_m``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..types import EventSink, NullSink

__all__ = ["TerrainSource", "TerrainServer", "TerrainStatus", "grid_point_latlon",
           "ardupilot_terrain_alt_m", "terrain_lines", "LOCATION_SCALING_FACTOR"]

LOCATION_SCALING_FACTOR = 0.011131884502145034     # ArduPilot: metres per 1e-7 degree of latitude
BLOCK_MUL_X, BLOCK_MUL_Y, BLOCK_POINTS = 7, 8, 4   # 7 x 8 blocks of 4 x 4 points per request
BLOCK_SPACING_X = (BLOCK_MUL_X - 1) * BLOCK_POINTS # 24: grids overlap by one block
BLOCK_SPACING_Y = (BLOCK_MUL_Y - 1) * BLOCK_POINTS # 28
MSG_TERRAIN_REQUEST, MSG_TERRAIN_REPORT = 133, 136
MAV_CMD_SET_MESSAGE_INTERVAL = 511
DEFAULT_SPACING_M = 100                             # ArduPilot's TERRAIN_SPACING default
HOME_CHECK_M = 5.0                                  # a grounded vehicle this far off its terrain: say so


def _longitude_scale(lat_e7: float) -> float:
    return max(math.cos(math.radians(lat_e7 * 1e-7)), 0.01)


def _ref_deg(value_e7: float) -> int:
    """AP_Terrain's whole-degree reference: floor toward -inf, in 1e-7 degrees."""
    return int(math.floor(value_e7 / 1e7)) * 10_000_000


def grid_point_latlon(lat_e7: int, lon_e7: int, spacing_m: float, bit: int, index: int
                      ) -> tuple[float, float]:
    """(lat_deg, lon_deg) of point ``index`` (0..15) of block ``bit`` (0..55) of the request
    whose south-west corner is ``lat_e7``/``lon_e7`` (see the module doc)."""
    ref_lat, ref_lon = _ref_deg(lat_e7), _ref_deg(lon_e7)
    north_c = (lat_e7 - ref_lat) * LOCATION_SCALING_FACTOR
    east_c = (lon_e7 - ref_lon) * LOCATION_SCALING_FACTOR * _longitude_scale((ref_lat + lat_e7) / 2.0)
    gx = round(north_c / spacing_m)                 # the corner's index, in grid points
    gy = round(east_c / spacing_m)
    x = gx + (bit // BLOCK_MUL_Y) * BLOCK_POINTS + index // BLOCK_POINTS
    y = gy + (bit % BLOCK_MUL_Y) * BLOCK_POINTS + index % BLOCK_POINTS
    return _grid_latlon(ref_lat, ref_lon, x, y, spacing_m)


def _grid_latlon(ref_lat: int, ref_lon: int, x: float, y: float, spacing_m: float) -> tuple[float, float]:
    lat = ref_lat + x * spacing_m / LOCATION_SCALING_FACTOR
    lon = ref_lon + y * spacing_m / (LOCATION_SCALING_FACTOR * _longitude_scale((ref_lat + lat) / 2.0))
    return lat * 1e-7, lon * 1e-7


@dataclass
class TerrainSource:
    """The DEM's heights for the vehicles: ``height_amsl(lat_deg, lon_deg) -> (n,)`` metres above
    the geoid (NaN where unknown), e.g. ``planning.terrain.Dem.height_amsl_m``."""

    height_amsl: Callable[[np.ndarray, np.ndarray], np.ndarray]
    label: str = "DEM"
    dem: Any = field(default=None, repr=False)     # the planning.terrain.Dem it reads, when known

    def block(self, lat_e7: int, lon_e7: int, spacing_m: int, bit: int) -> list[int] | None:
        """The 16 heights (whole metres) of one TERRAIN_DATA, or None where the DEM has a gap."""
        pts = [grid_point_latlon(lat_e7, lon_e7, spacing_m, bit, i) for i in range(16)]
        lat = np.array([p[0] for p in pts])
        lon = np.array([p[1] for p in pts])
        h = np.asarray(self.height_amsl(lat, lon), dtype=float)
        if not np.all(np.isfinite(h)):
            return None
        return [int(v) for v in np.clip(np.round(h), -32768, 32767)]

    def ardupilot_height_m(self, lat_deg: float, lon_deg: float,
                           spacing_m: float = DEFAULT_SPACING_M) -> float | None:
        """The terrain height ArduPilot computes at a location from the served grid."""
        lat_e7, lon_e7 = lat_deg * 1e7, lon_deg * 1e7
        ref_lat, ref_lon = _ref_deg(lat_e7), _ref_deg(lon_e7)
        north = (lat_e7 - ref_lat) * LOCATION_SCALING_FACTOR
        east = (lon_e7 - ref_lon) * LOCATION_SCALING_FACTOR * _longitude_scale((ref_lat + lat_e7) / 2.0)
        ix, iy = int(north // spacing_m), int(east // spacing_m)
        fx, fy = (north - ix * spacing_m) / spacing_m, (east - iy * spacing_m) / spacing_m
        corners = [_grid_latlon(ref_lat, ref_lon, ix + a, iy + b, spacing_m) for a, b in
                   ((0, 0), (0, 1), (1, 0), (1, 1))]
        h = np.asarray(self.height_amsl(np.array([c[0] for c in corners]),
                                        np.array([c[1] for c in corners])), dtype=float)
        if not np.all(np.isfinite(h)):
            return None
        h00, h01, h10, h11 = np.round(h)
        avg1 = (1 - fx) * h00 + fx * h10
        avg2 = (1 - fx) * h01 + fx * h11
        return float((1 - fy) * avg1 + fy * avg2)


def ardupilot_terrain_alt_m(source: TerrainSource, pose, home_lat_deg: float, home_lon_deg: float,
                            spacing_m: float = DEFAULT_SPACING_M) -> float | None:
    """The terrain-relative altitude of a mission item that puts an ArduPilot vehicle, which
    measures it above its served grid and corrects that grid to its home altitude
    (AP_Terrain's reference offset), at the pose's altitude above home: ``alt_m - (G(pose) -
    G(home))``. None where the DEM does not cover the grid points."""
    g_pose = source.ardupilot_height_m(pose.lat_deg, pose.lon_deg, spacing_m)
    g_home = source.ardupilot_height_m(home_lat_deg, home_lon_deg, spacing_m)
    if g_pose is None or g_home is None:
        return None
    return float(pose.alt_m - (g_pose - g_home))


@dataclass
class TerrainStatus:
    """What the vehicle reported (TERRAIN_REPORT) and what was served to it."""

    pending: int | None = None
    loaded: int | None = None
    terrain_height_m: float | None = None
    current_height_m: float | None = None
    spacing_m: int | None = None
    requests: int = 0
    blocks_sent: int = 0
    blocks_unavailable: int = 0
    lat_deg: float | None = None          # where the vehicle was last (GLOBAL_POSITION_INT)
    lon_deg: float | None = None
    amsl_m: float | None = None
    agl_m: float | None = None            # amsl_m above the DEM there (filled by the caller)
    home_off_m: float | None = None       # disarmed on the ground: its height above its terrain

    @property
    def ready(self) -> bool:
        """Everything the vehicle asked for is loaded."""
        return self.pending == 0 and (self.loaded or 0) > 0

    def text(self, *, ground: bool = False) -> str:
        """One line: pending / loaded blocks (and with ``ground`` the terrain height it reports)."""
        if self.pending is None:
            return (f"terrain: {self.blocks_sent} blocks sent, no TERRAIN_REPORT yet"
                    if self.requests else "terrain: no TERRAIN_REQUEST yet")
        gap = f", {self.blocks_unavailable} blocks outside the DEM" if self.blocks_unavailable else ""
        if self.home_off_m is not None:
            gap += (f"; WARNING: on the ground it is {self.home_off_m:+.1f} m above its terrain: its home "
                    "altitude does not match the DEM")
        return (f"terrain: {self.pending} blocks pending, {self.loaded} loaded"
                + (f", ground {self.terrain_height_m:.1f} m AMSL" if ground and self.terrain_height_m is not None
                   and self.spacing_m else "") + gap)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def terrain_lines(statuses, planned_agl_m) -> list[str]:
    """One line per served vehicle for the end of a flight: what it reported, what it was sent
    and how high above the DEM it stood (``planned_agl_m``: vehicle name -> planned AGL)."""
    out = []
    for name, st in statuses.items():
        want = planned_agl_m.get(name)
        above = (f"; {st.agl_m:.1f} m above the DEM (planned {want:.1f} m)"
                 if st.agl_m is not None and want is not None else "")
        out.append(f"{name}: {st.text(ground=True)}, {st.blocks_sent} blocks served{above}")
    return out


Send = Callable[[str, dict[str, Any]], None]


@dataclass
class TerrainServer:
    """One vehicle's terrain server (see the module doc)."""

    sysid: int
    source: TerrainSource
    now: Callable[[], float]
    send: Send
    done_when: Callable[[], bool] = lambda: False
    vehicle: str = ""
    sink: EventSink = field(default_factory=NullSink)
    progress: Callable[[Any, str], None] | None = None
    progress_key: Any = None
    rate_hz: float = 50.0
    request_hz: float = 1.0
    resend_s: float = 2.0
    status: TerrainStatus = field(default_factory=TerrainStatus)

    def __post_init__(self) -> None:
        self._asked = False
        self._request: tuple[int, int, int] | None = None        # lat_e7, lon_e7, spacing
        self._queue: list[int] = []
        self._next_send = -math.inf
        self._failed: str | None = None
        self._sent_at: dict[tuple[int, int, int, int], float] = {}   # (lat, lon, spacing, bit) -> s
        self._last_said = ""
        self._armed: bool | None = None

    @property
    def done(self) -> bool:
        return self._failed is not None or bool(self.done_when())

    def deadline(self) -> float:
        return self.now() + (0.02 if self._queue else 0.25)

    def fail(self, message: str) -> None:
        self._failed = message

    def _say(self, text: str) -> None:
        if text == self._last_said:
            return
        self._last_said = text
        self.sink.event("terrain", {"vehicle": self.vehicle, "sysid": self.sysid, "text": text,
                                    **self.status.to_dict()})
        if self.progress is not None:
            try:
                self.progress(self.sysid if self.progress_key is None else self.progress_key, text)
            except Exception:  # noqa: BLE001 - a display must never stop serving
                pass

    def _ask_streams(self) -> None:
        for msg_id in (MSG_TERRAIN_REQUEST, MSG_TERRAIN_REPORT):
            self.send("COMMAND_LONG", dict(target_system=self.sysid, target_component=1,
                                           command=MAV_CMD_SET_MESSAGE_INTERVAL, confirmation=0,
                                           param1=float(msg_id), param2=1e6 / self.request_hz,
                                           param3=0.0, param4=0.0, param5=0.0, param6=0.0, param7=0.0))
        self._asked = True

    def handle(self, msg_name: str, f: dict[str, Any]) -> None:
        if self.done:
            return
        if msg_name == "HEARTBEAT":
            self._armed = bool(int(f.get("base_mode", 0)) & 128)
            if not self._asked:
                self._ask_streams()
        elif msg_name == "TERRAIN_REQUEST":
            self.status.requests += 1
            req = (int(f["lat"]), int(f["lon"]), int(f["grid_spacing"]))
            mask = int(f["mask"])
            now = self.now()
            self._request = req
            self._queue = [b for b in range(56) if mask >> b & 1
                           and now - self._sent_at.get((*req, b), -math.inf) >= self.resend_s]
        elif msg_name == "GLOBAL_POSITION_INT":
            st = self.status
            if f.get("lat") or f.get("lon"):
                st.lat_deg, st.lon_deg, st.amsl_m = f["lat"] / 1e7, f["lon"] / 1e7, f["alt"] / 1000.0
        elif msg_name == "TERRAIN_REPORT":
            st = self.status
            st.pending, st.loaded = int(f.get("pending", 0)), int(f.get("loaded", 0))
            st.spacing_m = int(f.get("spacing", 0))
            st.terrain_height_m = float(f.get("terrain_height", 0.0))
            st.current_height_m = float(f.get("current_height", 0.0))
            if self._armed is False and st.spacing_m and st.pending == 0:
                off = st.current_height_m
                st.home_off_m = off if abs(off) > HOME_CHECK_M else None
            self._say(st.text())

    def tick(self) -> None:
        if self.done:
            return
        if not self._asked:
            self._ask_streams()
        now = self.now()
        if not self._queue or now < self._next_send:
            return
        # as many blocks as the rate allows since the last send (at least one)
        n = 1 if self._next_send == -math.inf else max(1, int((now - self._next_send) * self.rate_hz) + 1)
        lat, lon, spacing = self._request
        for _ in range(min(n, len(self._queue))):
            bit = self._queue.pop(0)
            data = self.source.block(lat, lon, spacing, bit)
            if data is None:
                self.status.blocks_unavailable += 1
                continue
            self.send("TERRAIN_DATA", dict(lat=lat, lon=lon, grid_spacing=spacing, gridbit=bit, data=data))
            self._sent_at[(lat, lon, spacing, bit)] = now
            self.status.blocks_sent += 1
        self._next_send = now + 1.0 / self.rate_hz


def with_agl(status, source):
    """The status with the vehicle's height above the DEM where it was last seen."""
    if status.amsl_m is not None and status.lat_deg is not None:
        g = float(source.height_amsl([status.lat_deg], [status.lon_deg])[0])
        status.agl_m = status.amsl_m - g if g == g else None
    return status
