"""The vehicle side of fence (mission_type 1) and rally (mission_type 2) transfers, with the
storage rules of each autopilot, and the fence's own pre-arm check.

Written from the autopilots' code, independently of the ground station's
``missionplan.vehicles.fence`` (the two sides must not share a bug):

=================  =========================================  ==================================
                   ArduPilot (MissionItemProtocol_Fence /      PX4 (MavlinkMissionManager,
                   _Rally, AC_PolyFence_loader, AP_Rally)      Geofence)
=================  =========================================  ==================================
requests           MISSION_REQUEST, re-sent every 1 s, given  MISSION_REQUEST_INT, every 0.25 s,
                   up after 8 s (ACK OPERATION_CANCELLED)      given up after 5 s (silently)
item checks        command of the type (else UNSUPPORTED);    command of the type (else
                   frame 0/3/5/6/10/11 (else                   UNSUPPORTED), frame global or
                   UNSUPPORTED_FRAME); vertex count <= 255     relative (else UNSUPPORTED_FRAME)
                   (else INVALID_PARAM1); rally z an int16
                   (else INVALID_PARAM7)
fence complete     validate_fence: polygon vertices           accepted; a zone that does not
                   consecutive, one count, >= 3, circle        contain home (inclusion) or
                   radius > 0, at most one return point;       contains it (exclusion) is left out
                   else ACK ERROR and the old fence stays      of the active fence ("Geofence
                                                               invalid, doesn't contain Home")
storage / view     fence: frame 0, z 0, param1 count or        fence: frame GLOBAL(_INT), param1
                   radius; rally: int16 metres, frame 3 for    count or radius; rally: frame as
                   a relative upload, params 0; autocontinue   sent (its _INT alias for an ITEM_INT
                   0 on download                               download), z as float32
=================  =========================================  ==================================

Both keep the old list until an upload completes, accept MISSION_COUNT 0 and MISSION_CLEAR_ALL
(of the type, or ALL) as a clear, and answer downloads of the type. ``breach_reason(lat, lon)``
is what ArduPilot's AC_Fence says when the vehicle stands outside the fence ("Vehicle breaching
Polygon fence").
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as M

from missionplan.types import MissionItem

from .cnum import c_int, f32
from .interface import Vehicle
from .mission_server import item_from_msg

_POLY = (M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
_CIRCLE = (M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
_FENCE_CMDS = frozenset(_POLY + _CIRCLE + (M.MAV_CMD_NAV_FENCE_RETURN_POINT,))
_RALLY_CMDS = frozenset({M.MAV_CMD_NAV_RALLY_POINT})
_AP_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                        M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
_AP_RALLY_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                              M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_INT,
                              M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
_PX4_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT,
                         M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_EARTH_R_M = 6378137.0


def ardupilot_fence_problem(items: list[MissionItem]) -> str | None:
    """AC_PolyFence_loader::validate_fence: the STATUSTEXT of the first problem, else None."""
    expecting = None
    remaining = 0
    count = 0
    returns = 0
    for it in items:
        c = it.command
        if c in _POLY:
            n = c_int(it.param1, 0, 255)
            if n < 3:
                return f"Invalid vertex count ({n})"
            if remaining == 0:
                remaining, count, expecting = n, n, c
            elif c != expecting:
                return f"Received incorrect vertex type (want={expecting} got={c})"
            elif n != count:
                return f"Unexpected vertex count want={count} got={n}"
            remaining -= 1
        elif c in _CIRCLE:
            if remaining:
                return f"Received incorrect type (want={expecting} got={c})"
            if not f32(it.param1) > 0:
                return "Non-positive circle radius"
        else:                                  # a return point
            if remaining:
                return f"Received incorrect type (want={expecting} got={c})"
            returns += 1
            if returns > 1:
                return "Multiple return points"
    if remaining:
        return "Incorrect item count"
    return None


def _distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    dlat = math.radians(lat2 - lat1)
    dlon = math.radians(lon2 - lon1) * math.cos(math.radians((lat1 + lat2) / 2))
    return _EARTH_R_M * math.hypot(dlat, dlon)


def _inside(lat: float, lon: float, ring: list[tuple[float, float]]) -> bool:
    c = False
    for i in range(len(ring)):
        (ai, oi), (aj, oj) = ring[i], ring[i - 1]
        if (oi >= lon) != (oj >= lon) and lat <= (aj - ai) * (lon - oi) / (oj - oi) + ai:
            c = not c
    return c


def zones_of(items: list[MissionItem]) -> list[tuple[int, Any, float]]:
    """(command, polygon ring [(lat, lon)] or circle centre (lat, lon), radius m) per zone."""
    out = []
    k = 0
    while k < len(items):
        it = items[k]
        if it.command in _POLY:
            n = max(1, int(it.param1))
            out.append((it.command, [(v.x / 1e7, v.y / 1e7) for v in items[k:k + n]], 0.0))
            k += n
        else:
            if it.command in _CIRCLE:
                out.append((it.command, (it.x / 1e7, it.y / 1e7), float(it.param1)))
            k += 1
    return out


def breached(items: list[MissionItem], lat: float, lon: float) -> bool:
    """Outside any inclusion zone or inside any exclusion zone (AC_PolyFence_loader::breached,
    inclusion areas intersected, as both autopilots do by default)."""
    for cmd, shape, radius in zones_of(items):
        if cmd in _POLY:
            inside = _inside(lat, lon, shape)
        else:
            inside = _distance_m(lat, lon, shape[0], shape[1]) < radius
        inclusion = cmd in (M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION)
        if inside != inclusion:
            return True
    return False


class TypedStore:
    """One vehicle's fence or rally list and its side of the mission protocol for that type."""

    def __init__(self, vehicle: Vehicle, mission_type: int, max_items: int = 255) -> None:
        self.v = vehicle
        self.mission_type = int(mission_type)
        self.ap = vehicle.autopilot == "ardupilot"
        self.max_items = max_items
        self.items: list[MissionItem] = []          # as stored (what a download returns)
        self.active: list[MissionItem] = []         # PX4: the zones kept after the home check
        self.receiving = False
        self.partner = (0, 0)
        self.staging: list[MissionItem] = []
        self.count = 0
        self.next_seq = 0
        self.last_request_s = 0.0
        self.last_recv_s = 0.0
        self.request_retry_s = 1.0 if self.ap else 0.25
        self.give_up_s = 8.0 if self.ap else 5.0

    # --- replies
    def _ack(self, to, result: int) -> None:
        if result != M.MAV_MISSION_ACCEPTED:
            self.v.tally("nacks_sent")
        self.v.send(self.v.mav.mission_ack_encode(to[0], to[1], result, self.mission_type))

    def _request(self) -> None:
        to, mav = self.partner, self.v.mav
        self.last_request_s = self.v.now_s()
        self.v.tally("requests_sent")
        if self.ap:
            msg = mav.mission_request_encode(to[0], to[1], self.next_seq, self.mission_type)
        else:
            msg = mav.mission_request_int_encode(to[0], to[1], self.next_seq, self.mission_type)
        self.v.send(msg)

    # --- item rules
    def _accept(self, it: MissionItem) -> tuple[int, MissionItem | None]:
        """(result, the item as stored)."""
        fence = self.mission_type == M.MAV_MISSION_TYPE_FENCE
        cmds = _FENCE_CMDS if fence else _RALLY_CMDS
        if it.command not in cmds:
            return M.MAV_MISSION_UNSUPPORTED, None
        if self.ap:
            if it.frame not in (_AP_FRAMES if fence else _AP_RALLY_FRAMES):
                return M.MAV_MISSION_UNSUPPORTED_FRAME, None
            if abs(it.x) > 900_000_000:
                return M.MAV_MISSION_INVALID_PARAM5_X, None
            if abs(it.y) > 1_800_000_000:
                return M.MAV_MISSION_INVALID_PARAM6_Y, None
            if fence:
                if it.command in _POLY and it.param1 > 255:
                    return M.MAV_MISSION_INVALID_PARAM1, None
                p1 = float(int(it.param1)) if it.command in _POLY else f32(it.param1)
                if it.command == M.MAV_CMD_NAV_FENCE_RETURN_POINT:
                    p1 = 0.0
                return M.MAV_MISSION_ACCEPTED, MissionItem(it.seq, M.MAV_FRAME_GLOBAL, it.command, 0, 0,
                                                           p1, 0.0, 0.0, 0.0, it.x, it.y, 0.0, self.mission_type)
            if not -32768 <= it.z <= 32767:
                return M.MAV_MISSION_INVALID_PARAM7, None
            relative = it.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            terrain = it.frame in (M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
            frame = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT if relative else
                     M.MAV_FRAME_GLOBAL_TERRAIN_ALT if terrain else M.MAV_FRAME_GLOBAL)
            return M.MAV_MISSION_ACCEPTED, MissionItem(it.seq, frame, it.command, 0, 0, 0.0, 0.0, 0.0, 0.0,
                                                       it.x, it.y, float(int(it.z)), self.mission_type)
        if it.frame not in _PX4_FRAMES:
            return M.MAV_MISSION_UNSUPPORTED_FRAME, None
        p1 = f32(it.param1) if fence else 0.0
        if fence and it.command in _POLY:
            p1 = float(int(it.param1 + 0.5))
        return M.MAV_MISSION_ACCEPTED, MissionItem(it.seq, it.frame, it.command, 0, 1, p1, 0.0, 0.0, 0.0,
                                                   it.x, it.y, f32(it.z), self.mission_type)

    def _commit(self, items: list[MissionItem]) -> int:
        """Store a completed upload; the ACK result (ArduPilot refuses an invalid fence whole)."""
        if self.mission_type == M.MAV_MISSION_TYPE_FENCE:
            if self.ap:
                problem = ardupilot_fence_problem(items)
                if problem is not None:
                    self.v.statustext(M.MAV_SEVERITY_WARNING, problem)
                    return M.MAV_MISSION_ERROR
            self.items = list(items)
            self.active = self._px4_active(items) if not self.ap else list(items)
        else:
            self.items = list(items)
        self.v.tally("uploads_completed")
        return M.MAV_MISSION_ACCEPTED

    def _px4_active(self, items: list[MissionItem]) -> list[MissionItem]:
        """PX4 keeps only the zones that agree with home (Geofence::checkHomeRequirements)."""
        home = (self.v.home_lat_deg, self.v.home_lon_deg)
        keep: list[MissionItem] = []
        k = 0
        while k < len(items):
            it = items[k]
            n = max(1, int(it.param1)) if it.command in _POLY else 1
            zone = items[k:k + n]
            if it.command in _POLY + _CIRCLE and breached(zone, *home):
                self.v.statustext(M.MAV_SEVERITY_CRITICAL, "Geofence invalid, doesn't contain Home position")
            else:
                keep += zone
            k += n
        return keep

    # --- handlers (the MissionServer interface)
    def on_count(self, msg, src, now_s):
        count = int(msg.count)
        if self.receiving and src != self.partner:
            self._ack(src, M.MAV_MISSION_DENIED)
            return
        if count > self.max_items:
            self._ack(src, M.MAV_MISSION_NO_SPACE)
            return
        self.partner = src
        if count == 0:
            self.receiving = False
            self._ack(src, self._commit([]))
            return
        self.receiving, self.count, self.next_seq, self.staging = True, count, 0, []
        self.last_recv_s = now_s
        self._request()

    def on_item(self, msg, src, is_int, now_s):
        if not self.receiving:
            self._ack(src, M.MAV_MISSION_ERROR)
            return
        if int(msg.seq) != self.next_seq:
            if self.ap:
                self._ack(src, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        if src != self.partner:
            self._ack(src, M.MAV_MISSION_DENIED)
            return
        result, raw = item_from_msg(msg, is_int, self.v.autopilot)
        stored = None
        if raw is not None:
            result, stored = self._accept(raw)
        if result != M.MAV_MISSION_ACCEPTED:
            self.receiving = False
            self._ack(src, result)
            self.v.tally("uploads_failed")
            return
        self.v.tally("items_received")
        self.staging.append(stored)
        self.last_recv_s = now_s
        self.next_seq += 1
        if self.next_seq >= self.count:
            self.receiving = False
            self._ack(src, self._commit(self.staging))
            return
        self._request()

    def on_request_list(self, msg, src, now_s):
        if self.receiving:
            self._ack(src, M.MAV_MISSION_DENIED)
            return
        self.v.send(self.v.mav.mission_count_encode(src[0], src[1], len(self.items), self.mission_type))

    def on_request(self, msg, src, is_int, now_s):
        seq = int(msg.seq)
        if self.receiving:
            self._ack(src, M.MAV_MISSION_DENIED)
            return
        if not 0 <= seq < len(self.items):
            self._ack(src, M.MAV_MISSION_INVALID_SEQUENCE if self.ap else M.MAV_MISSION_ERROR)
            return
        it = self.items[seq]
        mav = self.v.mav
        frame = it.frame
        if not self.ap and is_int:
            frame = {M.MAV_FRAME_GLOBAL: M.MAV_FRAME_GLOBAL_INT,
                     M.MAV_FRAME_GLOBAL_RELATIVE_ALT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}.get(frame, frame)
        self.v.tally("items_sent")
        if is_int:
            self.v.send(mav.mission_item_int_encode(src[0], src[1], seq, frame, it.command, 0, it.autocontinue,
                                                     it.param1, it.param2, it.param3, it.param4, it.x, it.y,
                                                     it.z, self.mission_type))
        else:
            self.v.send(mav.mission_item_encode(src[0], src[1], seq, frame, it.command, 0, it.autocontinue,
                                                 it.param1, it.param2, it.param3, it.param4, f32(it.x * 1e-7),
                                                 f32(it.y * 1e-7), it.z, self.mission_type))

    def on_ack(self, msg, src, now_s):
        return None

    def on_clear_all(self, msg, src, now_s):
        self.receiving = False
        self._commit([])
        self._ack(src, M.MAV_MISSION_ACCEPTED)

    def on_set_current(self, msg, src, now_s):
        return None

    def on_write_partial(self, msg, src, now_s):
        self._ack(src, M.MAV_MISSION_UNSUPPORTED)

    def tick(self, now_s: float) -> None:
        if not self.receiving:
            return
        if now_s - self.last_recv_s > self.give_up_s:
            self.receiving = False
            self.v.tally("uploads_failed")
            if self.ap:
                self.v.statustext(M.MAV_SEVERITY_WARNING, "Fence upload timeout" if self.mission_type == 1
                                   else "Rally upload timeout")
                self._ack(self.partner, M.MAV_MISSION_OPERATION_CANCELLED)
        elif now_s - self.last_request_s > self.request_retry_s:
            self.v.tally("rerequests")
            self._request()

    # --- state for tests and the flight model
    def snapshot(self) -> list[MissionItem]:
        return [dataclasses.replace(it) for it in self.items]


def breach_reason(store: TypedStore, lat: float, lon: float) -> str | None:
    """ArduPilot's pre-arm text when the vehicle stands outside its fence, else None."""
    if store is None or not store.active:
        return None
    return "Vehicle breaching Polygon fence" if breached(store.active, lat, lon) else None
