"""The JSON form of a Mission: one codec for the plan exports, the MCAP log and replay.

``mission_to_dict`` / ``mission_from_dict`` round-trip a ``types.Mission`` (NaN parameters are
written as null); ``get_key`` reads a checked key of a JSON object and ``json_number`` writes a
float for JSON, for every reader and writer of our JSON files. Standard library only: the log
reads missions back without the MAVLink dialect.
"""

from __future__ import annotations

import math
from typing import Any

from .errors import PlanFileError
from .types import AUTOPILOTS, NAN, Mission, MissionItem

MAV_MISSION_TYPE_MISSION = 0          # MAV_MISSION_TYPE: the mission (not fence or rally points)


def json_number(value: float) -> float | None:
    """A float for JSON: NaN becomes None (null)."""
    v = float(value)
    return None if math.isnan(v) else v


def get_key(obj: Any, key: str, kind, where: str):
    """``obj[key]`` checked to be of ``kind`` (float/int accept JSON numbers); PlanFileError
    naming ``where.key`` otherwise."""
    if not isinstance(obj, dict):
        raise PlanFileError(f"{where}: expected an object")
    if key not in obj:
        raise PlanFileError(f"{where}: missing key '{key}'")
    value = obj[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise PlanFileError(f"{where}.{key}: expected a number, got {value!r}")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise PlanFileError(f"{where}.{key}: expected an integer, got {value!r}")
        value = int(value)
    elif not isinstance(value, kind):
        raise PlanFileError(f"{where}.{key}: expected {kind.__name__}, got {value!r}")
    return value


_ITEM_INT_FIELDS = ("seq", "frame", "command", "current", "autocontinue", "x", "y", "mission_type")
_ITEM_FLOAT_FIELDS = ("param1", "param2", "param3", "param4", "z")


def mission_to_dict(m: Mission) -> dict:
    """A JSON-able dict of the mission (NaN params become None), for plan.json and MCAP; its
    fence and rally items under ``fence`` / ``rally`` where it carries them."""
    return {
        "vehicle": m.vehicle,
        "sysid": m.sysid,
        "autopilot": m.autopilot,
        "home_lat_deg": m.home_lat_deg,
        "home_lon_deg": m.home_lon_deg,
        "home_alt_m": m.home_alt_m,
        "items": _items_to_list(m.items),
        **{k: _items_to_list(getattr(m, k)) for k in ("fence", "rally") if getattr(m, k) is not None},
    }


def _items_to_list(items) -> list[dict]:
    return [{k: (json_number(getattr(it, k)) if k in _ITEM_FLOAT_FIELDS else getattr(it, k))
             for k in MissionItem.__dataclass_fields__} for it in items]


def mission_from_dict(d: dict, where: str = "mission") -> Mission:
    """Inverse of ``mission_to_dict``; PlanFileError naming the field on anything malformed."""
    if not isinstance(d, dict):
        raise PlanFileError(f"{where}: expected an object, got {type(d).__name__}")
    vehicle = get_key(d, "vehicle", str, where)
    w = f"{where} '{vehicle}'"
    sysid = get_key(d, "sysid", int, w)
    autopilot = get_key(d, "autopilot", str, w)
    if autopilot not in AUTOPILOTS:
        raise PlanFileError(f"{w}.autopilot: unknown autopilot {autopilot!r}")
    home = [float(get_key(d, k, float, w)) for k in ("home_lat_deg", "home_lon_deg")]
    home_alt = float(get_key(d, "home_alt_m", float, w)) if "home_alt_m" in d else 0.0
    items = _items_from_list(get_key(d, "items", list, w), f"{w}.items", MAV_MISSION_TYPE_MISSION)
    extra = {k: _items_from_list(get_key(d, k, list, w), f"{w}.{k}", mission_type)
             for k, mission_type in (("fence", 1), ("rally", 2)) if k in d}
    return Mission(vehicle=vehicle, sysid=sysid, autopilot=autopilot, items=items,
                   home_lat_deg=home[0], home_lon_deg=home[1], home_alt_m=home_alt, **extra)


def _items_from_list(raws: list, where: str, mission_type: int) -> tuple[MissionItem, ...]:
    items = []
    for i, raw in enumerate(raws):
        iw = f"{where}[{i}]"
        values: dict[str, Any] = {}
        for k in _ITEM_INT_FIELDS:
            if k == "mission_type" and k not in (raw if isinstance(raw, dict) else {}):
                values[k] = mission_type
                continue
            values[k] = get_key(raw, k, int, iw)
        for k in _ITEM_FLOAT_FIELDS:
            v = raw.get(k, 0.0) if isinstance(raw, dict) else None
            if v is None:
                values[k] = NAN
            elif isinstance(v, bool) or not isinstance(v, (int, float)):
                raise PlanFileError(f"{iw}.{k}: expected a number or null, got {v!r}")
            else:
                values[k] = float(v)
        if values["seq"] != i:
            raise PlanFileError(f"{iw}.seq: {values['seq']} out of order, expected {i}")
        if values["mission_type"] != mission_type:
            raise PlanFileError(f"{iw}.mission_type: {values['mission_type']}, expected {mission_type}")
        items.append(MissionItem(**values))
    return tuple(items)


__all__ = ["get_key", "json_number", "mission_from_dict", "mission_to_dict"]
