"""The simulated vehicle's terrain database: ArduPilot's side of the terrain protocol.

Written from ArduPilot's AP_Terrain (``calculate_grid_info``, ``handle_terrain_data``,
``height_amsl``, ``pre_arm_checks``), not from the ground station's code, so the two sides of a
test cannot share a bug:

- grids of 28 x 32 points ``spacing_m`` apart (north x east) start on whole degrees; a grid's
  south-west corner is the whole-degree reference moved by ``Location::offset`` (integer 1e-7
  degree steps, flat earth) by a multiple of 24 x 28 points (grids overlap by one 4 x 4 block);
- the vehicle wants the grid under home, under itself and under every terrain-relative mission
  item; ``request()`` is the TERRAIN_REQUEST for the first of them with blocks missing (its
  corner and the 56-bit mask of missing 4 x 4 blocks, bit = 8 * (x // 4) + y // 4);
- ``on_data`` stores a TERRAIN_DATA whose corner and spacing match a wanted grid
  (``data[4 i + j]`` is point ``i`` north, ``j`` east of its block);
- ``height_amsl(lat, lon)`` interpolates the four surrounding points bilinearly (None while
  one is missing); ``report()`` gives TERRAIN_REPORT's pending / loaded blocks and the
  heights; ``ready()`` is AP_Terrain's pre-arm check (nothing pending, home and here known).

The flight model flies terrain-relative items at the height this database gives, corrected
to the home altitude as AP_Terrain's reference offset does (clamped to ``TERRAIN_OFS_MAX``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from .interface import Vehicle

LSF = 0.011131884502145034          # LOCATION_SCALING_FACTOR: metres per 1e-7 degree
LSF_INV = 89.83204953368922         # LOCATION_SCALING_FACTOR_INV
GRID_X, GRID_Y = 28, 32             # points of a grid block (north x east)
STEP_X, STEP_Y = 24, 28             # grid blocks start this many points apart
OFS_MAX_M = 30.0                    # TERRAIN_OFS_MAX


def _lon_scale(lat_e7: int) -> float:
    return max(math.cos(lat_e7 * 1e-7 * math.pi / 180.0), 0.01)


def _offset(lat_e7: int, lon_e7: int, north_m: float, east_m: float) -> tuple[int, int]:
    """ArduPilot's ``Location::offset``."""
    dlat = int(north_m * LSF_INV)
    dlng = int((east_m * LSF_INV) / _lon_scale(lat_e7 + int(dlat / 2)))
    return lat_e7 + dlat, lon_e7 + dlng


def _whole_degree(v_e7: int) -> int:
    return int((v_e7 - 9999999 if v_e7 < 0 else v_e7) / 10_000_000) * 10_000_000


@dataclass
class _Grid:
    lat_e7: int
    lon_e7: int
    spacing_m: int
    bitmap: int = 0
    heights: dict[tuple[int, int], int] = field(default_factory=dict)


class TerrainClient:
    """A vehicle's terrain database (see the module doc)."""

    def __init__(self, spacing_m: int = 100):
        self.spacing_m = int(spacing_m)
        self.grids: dict[tuple[int, int], _Grid] = {}
        self.wanted: list[tuple[int, int]] = []          # lat_e7, lon_e7 of places it needs
        self.data_received = 0

    # ------------------------------------------------------------------ geometry
    def grid_info(self, lat_e7: int, lon_e7: int):
        """(grid corner lat_e7, lon_e7, idx_x, idx_y, frac_x, frac_y) of a location."""
        ref_lat, ref_lon = _whole_degree(lat_e7), _whole_degree(lon_e7)
        north = (lat_e7 - ref_lat) * LSF
        east = (lon_e7 - ref_lon) * LSF * _lon_scale((ref_lat + lat_e7) // 2)
        s = self.spacing_m
        ix, iy = int(north / s), int(east / s)
        gx, gy = ix // STEP_X, iy // STEP_Y
        corner = _offset(ref_lat, ref_lon, gx * STEP_X * float(s), gy * STEP_Y * float(s))
        return corner[0], corner[1], ix % STEP_X, iy % STEP_Y, (north - ix * s) / s, (east - iy * s) / s

    def _grid(self, lat_e7: int, lon_e7: int) -> _Grid:
        c = self.grid_info(lat_e7, lon_e7)[:2]
        g = self.grids.get(c)
        if g is None:
            g = self.grids[c] = _Grid(c[0], c[1], self.spacing_m)
        return g

    # ------------------------------------------------------------------ protocol
    def want(self, lat_deg: float, lon_deg: float) -> None:
        """Add a place whose terrain the vehicle needs (home, itself, a mission item)."""
        key = (round(lat_deg * 1e7), round(lon_deg * 1e7))
        if key not in self.wanted:
            self.wanted.append(key)
            self._grid(*key)

    def request(self) -> tuple[int, int, int, int] | None:
        """(mask, lat_e7, lon_e7, spacing) of the next TERRAIN_REQUEST, None when complete."""
        full = (1 << 56) - 1
        for key in self.wanted:
            g = self._grid(*key)
            if g.bitmap != full:
                return full & ~g.bitmap, g.lat_e7, g.lon_e7, g.spacing_m
        return None

    def on_data(self, lat_e7: int, lon_e7: int, spacing_m: int, gridbit: int, data) -> bool:
        g = self.grids.get((int(lat_e7), int(lon_e7)))
        if g is None or g.spacing_m != int(spacing_m) or not 0 <= int(gridbit) < 56:
            return False
        x0, y0 = (int(gridbit) // 8) * 4, (int(gridbit) % 8) * 4
        for i in range(4):
            for j in range(4):
                g.heights[(x0 + i, y0 + j)] = int(data[i * 4 + j])
        g.bitmap |= 1 << int(gridbit)
        self.data_received += 1
        return True

    def height_amsl(self, lat_deg: float, lon_deg: float) -> float | None:
        lat_e7, lon_e7 = round(lat_deg * 1e7), round(lon_deg * 1e7)
        clat, clon, ix, iy, fx, fy = self.grid_info(lat_e7, lon_e7)
        g = self.grids.get((clat, clon))
        if g is None:
            return None
        try:
            h00, h01 = g.heights[(ix, iy)], g.heights[(ix, iy + 1)]
            h10, h11 = g.heights[(ix + 1, iy)], g.heights[(ix + 1, iy + 1)]
        except KeyError:
            return None
        avg1 = (1 - fx) * h00 + fx * h10
        avg2 = (1 - fx) * h01 + fx * h11
        return (1 - fy) * avg1 + fy * avg2

    def statistics(self) -> tuple[int, int]:
        """(pending, loaded) 4 x 4 blocks: missing in the wanted grids, held in all."""
        wanted = {self.grid_info(*k)[:2] for k in self.wanted}
        pending = sum(56 - bin(self.grids[c].bitmap).count("1") for c in wanted if c in self.grids)
        loaded = sum(bin(g.bitmap).count("1") for g in self.grids.values())
        return pending, loaded

    def reference_offset_m(self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float) -> float:
        """AP_Terrain's correction of its heights to the home altitude (clamped)."""
        h = self.height_amsl(home_lat_deg, home_lon_deg)
        if h is None:
            return 0.0
        return max(-OFS_MAX_M, min(OFS_MAX_M, home_alt_m - h))

    def ready(self, home: tuple[float, float], here: tuple[float, float]) -> bool:
        pending, _ = self.statistics()
        return pending == 0 and self.height_amsl(*home) is not None and self.height_amsl(*here) is not None


_TERRAIN_FRAMES = (10, 11)                      # MAV_FRAME_GLOBAL_TERRAIN_ALT(_INT)
TERRAIN_STREAMS_S = {"TERRAIN_REQUEST": 1.0, "TERRAIN_REPORT": 1.0}   # default periods (wall s)


class TerrainPart:
    """What ``MockVehicle`` does with its terrain database (an ArduPilot profile with
    ``terrain=True``), as one of its parts working through ``sitl.interface.Vehicle``:
    TERRAIN_REQUEST / TERRAIN_REPORT as telemetry streams (``TERRAIN_STREAMS_S``, changed by
    SET_MESSAGE_INTERVAL), TERRAIN_DATA and TERRAIN_CHECK handled, terrain-relative items flown
    above its own terrain heights (the flight model's ``terrain_alt``), and arming refused
    ("Arm: waiting for terrain data", one of the flight model's ``arm_checks``) while a
    terrain-relative mission lacks them."""

    def __init__(self, vehicle: Vehicle, spacing_m: int = 100):
        self.v = vehicle
        self.db = TerrainClient(spacing_m)
        self.db.want(vehicle.home_lat_deg, vehicle.home_lon_deg)
        fm = vehicle.flight
        fm.terrain_alt = self.terrain_alt
        fm.arm_checks.append(self.arm_check)

    def terrain_alt(self, lat_deg: float, lon_deg: float) -> float | None:
        """The corrected terrain height (AMSL) the flight model flies terrain items above."""
        v, t = self.v, self.db
        h = t.height_amsl(lat_deg, lon_deg)
        if h is None:
            return None
        return h + t.reference_offset_m(v.home_lat_deg, v.home_lon_deg, v.home_alt_m)

    def _terrain_items(self):
        return [it for it in self.v.flight.items if getattr(it, "frame", None) in _TERRAIN_FRAMES
                and (it.x or it.y)]

    def _want_here(self) -> None:
        st = self.v.flight.state
        self.db.want(st.lat_deg, st.lon_deg)
        for it in self._terrain_items():
            self.db.want(it.x * 1e-7, it.y * 1e-7)

    def arm_check(self) -> str | None:
        if not self._terrain_items():
            return None
        self._want_here()
        v, st = self.v, self.v.flight.state
        if not self.db.ready((v.home_lat_deg, v.home_lon_deg), (st.lat_deg, st.lon_deg)):
            return "Arm: waiting for terrain data"
        return None

    def send(self, name: str) -> None:
        """One TERRAIN_REQUEST (when a wanted grid lacks blocks) or TERRAIN_REPORT."""
        self._want_here()
        if name == "TERRAIN_REQUEST":
            req = self.db.request()
            if req is not None:
                mask, lat, lon, spacing = req
                self.v.send(self.v.mav.terrain_request_encode(lat, lon, spacing, mask))
        else:
            st = self.v.flight.state
            self._report(st.lat_deg, st.lon_deg, here=True)

    def _report(self, lat_deg: float, lon_deg: float, *, here: bool) -> None:
        v, t = self.v, self.db
        pending, loaded = t.statistics()
        h = t.height_amsl(lat_deg, lon_deg)
        current = 0.0
        if here and h is not None:
            ground = h + t.reference_offset_m(v.home_lat_deg, v.home_lon_deg, v.home_alt_m)
            current = v.home_alt_m + v.flight.state.alt_m - ground
        v.send(v.mav.terrain_report_encode(round(lat_deg * 1e7), round(lon_deg * 1e7),
                                           t.spacing_m if h is not None else 0,
                                           float(h if h is not None else 0.0), float(current),
                                           pending, loaded))

    def handle(self, msg: Any) -> bool:
        """TERRAIN_DATA / TERRAIN_CHECK; False for any other message."""
        name = msg.get_type()
        if name == "TERRAIN_DATA":
            self.db.on_data(msg.lat, msg.lon, msg.grid_spacing, msg.gridbit, msg.data)
            return True
        if name == "TERRAIN_CHECK":
            self.db.want(msg.lat * 1e-7, msg.lon * 1e-7)
            self._report(msg.lat * 1e-7, msg.lon * 1e-7, here=False)
            return True
        return False
