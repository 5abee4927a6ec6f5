"""Fence and rally points as mission items (mission_type 1 and 2), the autopilots' rules for
them, their read-back comparison, and the parameters that switch a fence on.

Pure: no I/O. ``operations.build_missions`` puts ``fence_items`` / ``rally_items`` into each
vehicle's ``Mission``; the upload job sends them through the same transfer step machine as the
mission, and verifies them by reading them back (``compare_fence_readback``).

Items (MAVLink common.xml; the layout ArduCopter 4.7 SITL accepted and read back, see
../shared/ardupilot/README.md):

* a polygon of n vertices: n consecutive ``NAV_FENCE_POLYGON_VERTEX_INCLUSION`` (5001) or
  ``_EXCLUSION`` (5002) items, param1 = n, x/y the vertex (degE7), frame 0 (GLOBAL), z 0;
* a circle: one ``NAV_FENCE_CIRCLE_INCLUSION`` (5003) / ``_EXCLUSION`` (5004), param1 = radius m;
* a rally point: ``NAV_RALLY_POINT`` (5100), frame 3 (relative to home), z = altitude (ArduPilot
  keeps it as whole metres in an int16: it is rounded here).
``current`` is 0 and ``autocontinue`` 1 everywhere (neither is kept by the autopilots).

Rules checked before anything is sent (``check_fence``), from the autopilots' own code:

* ArduPilot ``AC_PolyFence_loader::validate_fence``: the vertices of one polygon are
  consecutive and all carry its vertex count, at least 3; no circle or return point inside a
  polygon run; at most one return point; radius > 0; ``MissionItemProtocol_Fence``: a vertex
  count above 255 is INVALID_PARAM1; ``AC_Fence::pre_arm_check_polygon``: an inclusion circle
  not larger than FENCE_MARGIN fails the pre-arm check; rally altitudes fit an int16.
* PX4 ``Geofence::_updateFence``: a polygon or circle that does not contain home (inclusion) or
  that contains it (exclusion) is dropped from the active fence ("Geofence invalid, doesn't
  contain Home position"), so it is refused here instead.

Enabling (``fence_parameters``): ArduPilot FENCE_TYPE (4 polygons and circles, + 1 with a
ceiling), FENCE_ALT_MAX, FENCE_MARGIN, FENCE_ACTION 1 (RTL or land), then FENCE_ENABLE 1;
PX4 GF_ACTION 3 (return) and GF_MAX_VER_DIST (the ceiling, 0: none). Set through the parameter
protocol (``vehicles.params``) before arming, and read back from PARAM_VALUE.
"""

from __future__ import annotations

import math
from typing import Sequence

from ..errors import InputError
from ..types import AirspaceSpec, MissionItem
from .mission import MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT, deg_e7

MAV_MISSION_TYPE_FENCE = 1
MAV_MISSION_TYPE_RALLY = 2
FENCE_RETURN_POINT = 5000
POLYGON_INCLUSION = 5001
POLYGON_EXCLUSION = 5002
CIRCLE_INCLUSION = 5003
CIRCLE_EXCLUSION = 5004
RALLY_POINT = 5100
POLYGON_COMMANDS = frozenset({POLYGON_INCLUSION, POLYGON_EXCLUSION})
CIRCLE_COMMANDS = frozenset({CIRCLE_INCLUSION, CIRCLE_EXCLUSION})
FENCE_COMMANDS = POLYGON_COMMANDS | CIRCLE_COMMANDS | {FENCE_RETURN_POINT}
COMMAND_NAMES = {FENCE_RETURN_POINT: "FENCE_RETURN_POINT", POLYGON_INCLUSION: "FENCE_POLYGON_VERTEX_INCLUSION",
                 POLYGON_EXCLUSION: "FENCE_POLYGON_VERTEX_EXCLUSION", CIRCLE_INCLUSION: "FENCE_CIRCLE_INCLUSION",
                 CIRCLE_EXCLUSION: "FENCE_CIRCLE_EXCLUSION", RALLY_POINT: "RALLY_POINT"}
MISSION_TYPES = {"mission": 0, "fence": MAV_MISSION_TYPE_FENCE, "rally": MAV_MISSION_TYPE_RALLY}
ARDUPILOT_MAX_VERTICES = 255
_ALT_TOL_M = 0.01
_PARAM_TOL = 1e-3

# MAV_PARAM_TYPE (common.xml)
PARAM_INT8, PARAM_INT32, PARAM_REAL32 = 2, 6, 9


def _item(seq: int, command: int, mission_type: int, frame: int, x: int, y: int, z: float = 0.0,
          param1: float = 0.0) -> MissionItem:
    return MissionItem(seq=seq, frame=frame, command=command, current=0, autocontinue=1,
                       param1=float(param1), param2=0.0, param3=0.0, param4=0.0, x=int(x), y=int(y),
                       z=float(z), mission_type=mission_type)


def fence_items(spec: AirspaceSpec | None) -> tuple[MissionItem, ...]:
    """The zones of an airspace as fence items (mission_type 1): the polygons, then the circles,
    each in the file's order (the order QGroundControl's .plan holds them in, so an exported
    .plan reads back to these very items)."""
    if spec is None:
        return ()
    out: list[MissionItem] = []
    for z in sorted(spec.zones, key=lambda z: z.is_circle):
        inclusion = z.kind == "inclusion"
        if z.is_circle:
            lat, lon = z.center_lat_lon_deg
            out.append(_item(len(out), CIRCLE_INCLUSION if inclusion else CIRCLE_EXCLUSION,
                             MAV_MISSION_TYPE_FENCE, MAV_FRAME_GLOBAL, deg_e7(lat), deg_e7(lon),
                             param1=float(z.radius_m)))
        else:
            n = len(z.vertices_lat_lon_deg)
            for lat, lon in z.vertices_lat_lon_deg:
                out.append(_item(len(out), POLYGON_INCLUSION if inclusion else POLYGON_EXCLUSION,
                                 MAV_MISSION_TYPE_FENCE, MAV_FRAME_GLOBAL, deg_e7(lat), deg_e7(lon),
                                 param1=float(n)))
    return tuple(out)


def rally_items(spec: AirspaceSpec | None, autopilot: str) -> tuple[MissionItem, ...]:
    """The rally points as items (mission_type 2); ArduPilot's altitudes in whole metres."""
    if spec is None:
        return ()
    out = []
    for r in spec.rally:
        alt = float(round(r.alt_m)) if autopilot == "ardupilot" else float(r.alt_m)
        out.append(_item(len(out), RALLY_POINT, MAV_MISSION_TYPE_RALLY, MAV_FRAME_GLOBAL_RELATIVE_ALT,
                         deg_e7(r.lat_deg), deg_e7(r.lon_deg), z=alt))
    return tuple(out)


def fence_structure_problem(items: Sequence[MissionItem]) -> str | None:
    """The first reason fence items break the protocol's rules (both autopilots), else None:
    polygon vertices consecutive with one count of at least 3, radius > 0, one return point."""
    expected = 0                 # vertices still due in the current polygon run
    run_cmd = None
    run_count = 0
    returns = 0
    for it in items:
        c = int(it.command)
        if c not in FENCE_COMMANDS:
            return f"item {it.seq} has command {c}, not a fence command (5000-5004)"
        if c in POLYGON_COMMANDS:
            count = float(it.param1)
            if count != int(count) or count < 3:
                return (f"item {it.seq}: a polygon vertex with vertex count {count:g}; a polygon needs "
                        "at least 3 vertices")
            if expected == 0:
                run_cmd, run_count, expected = c, int(count), int(count)
            elif c != run_cmd:
                return (f"item {it.seq}: {COMMAND_NAMES[c]} inside a run of {run_count} "
                        f"{COMMAND_NAMES[run_cmd]} vertices")
            elif int(count) != run_count:
                return (f"item {it.seq}: vertex count {int(count)} disagrees with its polygon's "
                        f"{run_count}")
            expected -= 1
            continue
        if expected:
            return (f"item {it.seq}: {COMMAND_NAMES[c]} inside a polygon run ({expected} of "
                    f"{run_count} vertices still due)")
        if c in CIRCLE_COMMANDS and not (math.isfinite(float(it.param1)) and float(it.param1) > 0):
            return f"item {it.seq}: circle radius {float(it.param1):g} m must be > 0"
        if c == FENCE_RETURN_POINT:
            returns += 1
            if returns > 1:
                return f"item {it.seq}: a second return point (a fence has at most one)"
    if expected:
        return f"the last polygon has {run_count - expected} of its {run_count} vertices"
    return None


def _inside_polygon(lat: float, lon: float, ring: Sequence[tuple[float, float]]) -> bool:
    """PNPOLY on lat/lon, as PX4's Geofence::insidePolygon."""
    c = False
    n = len(ring)
    for i in range(n):
        la_i, lo_i = ring[i]
        la_j, lo_j = ring[i - 1]
        if (lo_i >= lon) != (lo_j >= lon) and lat <= (la_j - la_i) * (lon - lo_i) / (lo_j - lo_i) + la_i:
            c = not c
    return c


def check_fence(items: Sequence[MissionItem], rally: Sequence[MissionItem], autopilot: str, *,
                home_lat_deg: float, home_lon_deg: float, margin_m: float = 0.0, where: str = "fence") -> None:
    """InputError (one line, naming ``where`` and the item) when the fence or the rally points
    break a rule of ``autopilot`` (see the module doc)."""
    from ..geo import horizontal_distance_m

    problem = fence_structure_problem(items)
    if problem is not None:
        raise InputError(f"{where}: {problem}")
    k = 0
    while k < len(items):
        it = items[k]
        c = int(it.command)
        if c in POLYGON_COMMANDS:
            n = int(it.param1)
            if autopilot == "ardupilot" and n > ARDUPILOT_MAX_VERTICES:
                raise InputError(f"{where}: item {it.seq}: a polygon of {n} vertices; ArduPilot's fence takes at "
                                 f"most {ARDUPILOT_MAX_VERTICES} (MISSION_ACK INVALID_PARAM1)")
            ring = [(v.x / 1e7, v.y / 1e7) for v in items[k:k + n]]
            inside = _inside_polygon(home_lat_deg, home_lon_deg, ring)
            k += n
        else:
            n = 1
            inside = None
            if c in CIRCLE_COMMANDS:
                d = horizontal_distance_m(home_lat_deg, home_lon_deg, it.x / 1e7, it.y / 1e7)
                inside = d < float(it.param1)
                if autopilot == "ardupilot" and c == CIRCLE_INCLUSION and float(it.param1) <= margin_m:
                    raise InputError(f"{where}: item {it.seq}: inclusion circle of radius {float(it.param1):g} m "
                                     f"is not larger than the margin {margin_m:g} m (ArduPilot's pre-arm check "
                                     "refuses it)")
            k += 1
        if autopilot == "px4" and inside is not None:
            inclusion = c in (POLYGON_INCLUSION, CIRCLE_INCLUSION)
            if inside != inclusion:
                raise InputError(f"{where}: item {it.seq} ({COMMAND_NAMES[c]}): the zone "
                                 f"{'does not contain' if inclusion else 'contains'} home; PX4 drops it "
                                 "(\"Geofence invalid, doesn't contain Home position\")")
    for r in rally:
        if int(r.command) != RALLY_POINT:
            raise InputError(f"{where}: rally item {r.seq} has command {r.command}, not RALLY_POINT (5100)")
        if autopilot == "ardupilot" and not -32768 <= float(r.z) <= 32767:
            raise InputError(f"{where}: rally item {r.seq}: altitude {float(r.z):g} m does not fit ArduPilot's "
                             "int16 metres")


def compare_fence_readback(sent: Sequence[MissionItem], received: Sequence[MissionItem]) -> str | None:
    """None when a downloaded fence or rally list is the one sent; else one line naming the
    first differing item and field. Compared: count, command, mission_type, lat/lon integers,
    param1 (vertex count, radius) within 1e-3, rally altitude within 1 cm (fence z is not kept).
    Frames are not compared (ArduPilot reads fence items back in frame 0 whatever was sent)."""
    if len(received) != len(sent):
        return f"sent {len(sent)} items, received {len(received)}"
    for s, r in zip(sent, received):
        name = COMMAND_NAMES.get(int(s.command), f"MAV_CMD {s.command}")
        if int(r.command) != int(s.command):
            got = COMMAND_NAMES.get(int(r.command), f"MAV_CMD {r.command}")
            return f"seq {s.seq} command: sent {name}, received {got}"
        if int(r.mission_type) != int(s.mission_type):
            return f"seq {s.seq} {name} mission_type: sent {s.mission_type}, received {r.mission_type}"
        if int(r.x) != int(s.x) or int(r.y) != int(s.y):
            return f"seq {s.seq} {name} position: sent {s.x}, {s.y} (degE7), received {r.x}, {r.y}"
        if int(s.command) != RALLY_POINT and abs(float(r.param1) - float(s.param1)) > _PARAM_TOL:
            return f"seq {s.seq} {name} param1: sent {float(s.param1):g}, received {float(r.param1):g}"
        if int(s.command) == RALLY_POINT and abs(float(r.z) - float(s.z)) > _ALT_TOL_M:
            return f"seq {s.seq} {name} altitude: sent {float(s.z):g} m, received {float(r.z):g} m"
    return None


def _deg(value_e7: int) -> float:
    """degE7 -> degrees a quarter unit away from zero (as ``missionfiles`` writes positions), so
    readers that round and readers that truncate get the same integer back."""
    return (int(value_e7) + (0.25 if value_e7 >= 0 else -0.25)) / 1e7


def qgc_geofence(fence: Sequence[MissionItem]) -> dict:
    """Fence items as QGroundControl's .plan ``geoFence`` (version 2): polygons and circles."""
    polygons, circles = [], []
    k = 0
    while k < len(fence):
        it = fence[k]
        c = int(it.command)
        if c in POLYGON_COMMANDS:
            n = int(it.param1)
            polygons.append({"inclusion": c == POLYGON_INCLUSION, "version": 1,
                             "polygon": [[_deg(v.x), _deg(v.y)] for v in fence[k:k + n]]})
            k += n
            continue
        if c in CIRCLE_COMMANDS:
            circles.append({"circle": {"center": [_deg(it.x), _deg(it.y)], "radius": float(it.param1)},
                            "inclusion": c == CIRCLE_INCLUSION, "version": 1})
        k += 1
    return {"circles": circles, "polygons": polygons, "version": 2}


def qgc_rally_points(rally: Sequence[MissionItem]) -> dict:
    """Rally items as QGroundControl's .plan ``rallyPoints`` (version 2): [lat, lon, alt]."""
    return {"points": [[_deg(r.x), _deg(r.y), float(r.z)] for r in rally], "version": 2}


def fence_parameters(spec: AirspaceSpec | None, autopilot: str) -> list[tuple[str, float, int]]:
    """(name, value, MAV_PARAM_TYPE) to set, in order, to enable the fence on ``autopilot``."""
    if spec is None:
        return []
    ceiling = spec.max_alt_m
    if autopilot == "ardupilot":
        out = [("FENCE_TYPE", float(4 + (1 if ceiling is not None else 0)), PARAM_INT8)]
        if ceiling is not None:
            out.append(("FENCE_ALT_MAX", float(ceiling), PARAM_REAL32))
        out += [("FENCE_MARGIN", float(spec.margin_m), PARAM_REAL32),
                ("FENCE_ACTION", 1.0, PARAM_INT8),
                ("FENCE_ENABLE", 1.0, PARAM_INT8)]
        return out
    return [("GF_ACTION", 3.0, PARAM_INT32),
            ("GF_MAX_VER_DIST", float(ceiling) if ceiling is not None else 0.0, PARAM_REAL32)]


def describe_fence_item(item) -> str:
    """One line for a fence or rally item, e.g. 'seq 0 FENCE_CIRCLE_EXCLUSION lat 33.6570000 lon
    -117.8464000 radius 40 m'."""
    c = int(item.command)
    x, y = item.x, item.y
    if isinstance(x, float) or isinstance(y, float):
        lat, lon = float(x), float(y)
    else:
        lat, lon = x / 1e7, y / 1e7
    head = f"seq {int(item.seq)} {COMMAND_NAMES.get(c, f'MAV_CMD {c}')} lat {lat:.7f} lon {lon:.7f}"
    if c in POLYGON_COMMANDS:
        return f"{head} (polygon of {float(item.param1):g} vertices)"
    if c in CIRCLE_COMMANDS:
        return f"{head} radius {float(item.param1):g} m"
    if c == RALLY_POINT:
        return f"{head} alt {float(item.z):g} m"
    return head
