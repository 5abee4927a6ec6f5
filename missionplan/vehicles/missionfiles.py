"""Mission files: QGC WPL 110, QGroundControl ``.plan`` JSON, and their export to a folder.

QGC WPL 110 (``to_wpl``/``read_wpl``) and QGroundControl ``.plan`` JSON
(``to_qgc_plan``/``read_qgc_plan``). In both, a lat/lon is written as its degE7 integer plus a
quarter unit away from zero (9 decimals in WPL, <= 2.8 mm): readers that round
(``round(deg * 1e7)``, ours, MAVSDK) and readers that truncate (MAVProxy's ``int(deg * 1e7)``,
C casts) then recover the same integer. The bare 7-decimal value makes truncating readers land
1e-7 deg off for about 6 % of coordinates drawn uniformly over the globe (8 % near 33.6 N,
none near 117.8 W: the error depends on the magnitude).

Parameters and altitudes travel as float32 in MISSION_ITEM_INT. A value that is a float32 (as
everything downloaded from a vehicle is) is written as the shortest decimal that reads back to
that float32 (``38.544``, not ``38.54399871826172``); any other value as the shortest decimal
that reads back to it exactly.

``write_exports`` writes ``<vehicle>.waypoints`` and ``<vehicle>.plan`` per mission.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Iterable
from decimal import Decimal
from pathlib import Path
from typing import Any

from ..codec import get_key, json_number
from ..errors import InputError, PlanFileError
from ..files import write_atomic
from .mission import (FRAME_ALIASES, MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, MAV_CMD_NAV_WAYPOINT,
                      MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_MISSION_TYPE_MISSION,
                      MAV_TYPE_QUADROTOR, NAN, check_autopilot, deg_e7, has_location, make_item)
from ..types import Mission, MissionItem


# --------------------------------------------------------------------------- number formatting


def _f32(value: float) -> float:
    try:
        return struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:                             # beyond the float32 range
        return math.copysign(math.inf, value)


def _short(value: float) -> float:
    """A float32 value (a parameter received from the wire) as the float of the shortest decimal
    that rounds to that same float32: 38.54399871826172 -> 38.544. Other values as they are.

    MISSION_ITEM_INT carries params and z as float32, so a downloaded mission holds them exactly;
    written in full they show float32 noise. The short form reads back to the very float32 the
    vehicle holds. A planned (float64) value is a float32 only when it needs no more digits than
    a float32 has, so its text does not change.
    """
    v = float(value)
    if not math.isfinite(v) or abs(v) > 3.4028234663852886e38 or _f32(v) != v:
        return v
    for digits in range(1, 10):                       # 9 significant digits identify any float32
        short = float(f"{v:.{digits}g}")
        if _f32(short) == v:
            return short
    return v                                          # pragma: no cover - 9 digits always suffice


def _plan_number(value: float) -> float | None:
    """A parameter for .plan JSON: float32 values in their short form, NaN as null."""
    return json_number(_short(value))


def _fmt_float(value: float) -> str:
    """Shortest decimal, never an exponent, at least 8 decimals; 'nan' for NaN. A float32 value
    is written in the shortest form that reads back as that float32 (``_short``)."""
    v = _short(float(value))
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    text = format(Decimal(repr(v)), "f")
    whole, _, frac = text.partition(".")
    return f"{whole}.{frac.ljust(8, '0')}"


def _fmt_deg_e7(value: int) -> str:
    """degE7 integer as degrees plus a quarter unit away from zero (see module doc), 9 decimals."""
    v = int(value)
    if v == 0:
        return "0.000000000"
    sign = "-" if v < 0 else ""
    a = abs(v)
    return f"{sign}{a // 10_000_000}.{a % 10_000_000:07d}25"


def _deg_e7_biased(value: int) -> float:
    return float(_fmt_deg_e7(value))


# --------------------------------------------------------------------------- WPL 110

WPL_HEADER = "QGC WPL 110"
_WPL_FIELDS = ("seq", "current", "frame", "command", "param1", "param2", "param3", "param4",
               "x (lat)", "y (lon)", "z (alt)", "autocontinue")


def _wpl_home_row(mission: Mission) -> MissionItem:
    return make_item(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, x=deg_e7(mission.home_lat_deg),
                 y=deg_e7(mission.home_lon_deg), z=mission.home_alt_m)


def _wpl_rows(mission: Mission) -> list[MissionItem]:
    """The file rows: ArduPilot items as they are (seq 0 is home); PX4 items after a home row."""
    if mission.autopilot == "px4":
        shifted = [MissionItem(**{**_asdict(it), "seq": it.seq + 1, "current": 0}) for it in mission.items]
        return [_wpl_home_row(mission), *shifted]
    return list(mission.items)


def _asdict(item: MissionItem) -> dict[str, Any]:
    return {k: getattr(item, k) for k in MissionItem.__dataclass_fields__}


def to_wpl(mission: Mission) -> str:
    """QGC WPL 110 text: header, one tab-separated row per item, home at row 0.

    Columns: seq current frame command param1..4 x y z autocontinue. x/y of positions are
    degrees (9 decimals, see module doc), of other commands the plain value. For PX4 the file
    gets a home row 0 (as QGroundControl and Mission Planner expect) and the items follow it.
    """
    lines = [WPL_HEADER]
    for it in _wpl_rows(mission):
        if has_location(it.command, it.frame):
            xs, ys = _fmt_deg_e7(it.x), _fmt_deg_e7(it.y)
        else:
            xs, ys = _fmt_float(it.x), _fmt_float(it.y)
        lines.append("\t".join([
            str(it.seq), str(it.current), str(it.frame), str(it.command),
            _fmt_float(it.param1), _fmt_float(it.param2), _fmt_float(it.param3), _fmt_float(it.param4),
            xs, ys, _fmt_float(it.z), str(it.autocontinue)]))
    return "\n".join(lines) + "\n"


def _parse_int(text: str, field: str, where: str) -> int:
    try:
        value = float(text)
    except ValueError as exc:
        raise PlanFileError(f"{where}, field '{field}': not a number: {text!r}") from exc
    if not math.isfinite(value) or value != int(value):
        raise PlanFileError(f"{where}, field '{field}': expected an integer, got {text!r}")
    return int(value)


def _parse_float(text: str, field: str, where: str) -> float:
    try:
        return float(text)
    except ValueError as exc:
        raise PlanFileError(f"{where}, field '{field}': not a number: {text!r}") from exc


def _xy_from_float(value: float, command: int, frame: int, axis: str, where: str) -> int:
    """x/y of a file (degrees for positions, else the plain value) -> the MISSION_ITEM_INT int."""
    field = "x (lat)" if axis == "x" else "y (lon)"
    if not math.isfinite(value):
        if has_location(command, frame):
            raise PlanFileError(f"{where}, field '{field}': {value!r} is not a position")
        return 0                       # NaN param5/6 of a non-position command: unset
    if has_location(command, frame):
        limit = 90 if axis == "x" else 180
        value_e7 = deg_e7(value) if abs(value) < 1e3 else None
        if value_e7 is None or abs(value_e7) > limit * 10_000_000:
            raise PlanFileError(f"{where}, field '{field}': {value!r} outside [-{limit}, {limit}]")
        return value_e7
    if abs(value - round(value)) > 1e-6 or abs(value) > 2**31 - 1:
        raise PlanFileError(f"{where}, field '{field}': {value!r} is not an int32 parameter")
    return int(round(value))


def read_wpl(text: str, path: str = "<wpl>", *, autopilot: str | None = None) -> list[MissionItem]:
    """Parse QGC WPL 110 text into items (rows as they are, home row 0 included).

    ``autopilot='px4'`` treats row 0 as home (as ``to_wpl`` writes it for PX4): it is dropped and
    the rest renumbered from 0, the first becoming current. Raises PlanFileError naming the path
    and line for anything malformed. Blank lines and '#' comments are skipped, like pymavlink.
    """
    if autopilot is not None:
        check_autopilot(autopilot, path)
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        got = lines[0].strip() if lines else ""
        raise PlanFileError(f"{path}, line 1: expected header '{WPL_HEADER}', got {got[:40]!r}")
    items: list[MissionItem] = []
    line_of: list[int] = []
    for lineno, raw in enumerate(lines[1:], start=2):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        where = f"{path}, line {lineno}"
        fields = line.split()
        if len(fields) != 12:
            raise PlanFileError(f"{where}: expected 12 tab-separated fields, got {len(fields)}")
        seq = _parse_int(fields[0], "seq", where)
        current = _parse_int(fields[1], "current", where)
        frame = _parse_int(fields[2], "frame", where)
        command = _parse_int(fields[3], "command", where)
        params = [_parse_float(fields[4 + k], f"param{k + 1}", where) for k in range(4)]
        xf = _parse_float(fields[8], "x (lat)", where)
        yf = _parse_float(fields[9], "y (lon)", where)
        z = _parse_float(fields[10], "z (alt)", where)
        autocontinue = _parse_int(fields[11], "autocontinue", where)
        for name, value, top in (("current", current, 1), ("autocontinue", autocontinue, 1),
                                 ("frame", frame, 255), ("command", command, 65535)):
            if not 0 <= value <= top:
                raise PlanFileError(f"{where}, field '{name}': {value} outside 0..{top}")
        if seq != len(items):
            raise PlanFileError(f"{where}: seq {seq} out of order, expected {len(items)}")
        items.append(MissionItem(seq=seq, frame=frame, command=command, current=current,
                                 autocontinue=autocontinue, param1=params[0], param2=params[1],
                                 param3=params[2], param4=params[3],
                                 x=_xy_from_float(xf, command, frame, "x", where),
                                 y=_xy_from_float(yf, command, frame, "y", where), z=z,
                                 mission_type=MAV_MISSION_TYPE_MISSION))
        line_of.append(lineno)
    if autopilot == "px4":
        if not items:
            raise PlanFileError(f"{path}: no home row 0")
        items = [MissionItem(**{**_asdict(it), "seq": it.seq - 1, "current": 1 if it.seq == 1 else 0})
                 for it in items[1:]]
    return items


# --------------------------------------------------------------------------- QGroundControl .plan

_FIRMWARE_TYPE = {"ardupilot": MAV_AUTOPILOT_ARDUPILOTMEGA, "px4": MAV_AUTOPILOT_PX4}
_ALTITUDE_MODE = {MAV_FRAME_GLOBAL_RELATIVE_ALT: 1, MAV_FRAME_GLOBAL: 2}   # QGC: relative, AMSL


def to_qgc_plan(mission: Mission) -> dict:
    """QGroundControl .plan JSON (fileType Plan, version 1) as a dict; NaN becomes null.

    Items are SimpleItems with ``params`` [p1, p2, p3, p4, x, y, z] (x/y in degrees for
    positions, biased as in WPL). For ArduPilot the seq-0 home placeholder is not an item: it
    becomes ``plannedHomePosition`` and QGroundControl (or ``read_qgc_plan``) puts it back at
    seq 0 on upload, as ArduPilot expects. For PX4 ``plannedHomePosition`` is the mission home.
    The mission's fence and rally points go to ``geoFence`` / ``rallyPoints`` (``vehicles.fence``).
    """
    check_autopilot(mission.autopilot, f"vehicle '{mission.vehicle}'")
    items = list(mission.items)
    if mission.autopilot == "ardupilot" and items:
        home = items.pop(0)
        planned_home = [home.x / 1e7, home.y / 1e7, float(home.z)]
    else:
        planned_home = [float(mission.home_lat_deg), float(mission.home_lon_deg),
                        float(mission.home_alt_m)]
    out_items = []
    for jump_id, it in enumerate(items, start=1):
        if has_location(it.command, it.frame):
            x5, y6 = _deg_e7_biased(it.x), _deg_e7_biased(it.y)
        else:
            x5, y6 = it.x, it.y
        entry: dict[str, Any] = {
            "autoContinue": bool(it.autocontinue),
            "command": it.command,
            "doJumpId": jump_id,
            "frame": it.frame,
            "params": [_plan_number(it.param1), _plan_number(it.param2), _plan_number(it.param3),
                       _plan_number(it.param4), x5, y6, _plan_number(it.z)],
            "type": "SimpleItem",
        }
        if has_location(it.command, it.frame):
            entry["AMSLAltAboveTerrain"] = None
            entry["Altitude"] = _plan_number(it.z)
            entry["AltitudeMode"] = _ALTITUDE_MODE.get(FRAME_ALIASES.get(it.frame, it.frame), 1)
        out_items.append(entry)
    from .fence import qgc_geofence, qgc_rally_points

    return {
        "fileType": "Plan",
        "geoFence": qgc_geofence(mission.fence or ()),
        "groundStation": "missionplan",
        "mission": {
            "cruiseSpeed": 15,
            "firmwareType": _FIRMWARE_TYPE[mission.autopilot],
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": 5,
            "items": out_items,
            "plannedHomePosition": planned_home,
            "vehicleType": MAV_TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": qgc_rally_points(mission.rally or ()),
        "version": 1,
    }



def read_qgc_plan(data: dict | str | bytes, path: str = "<plan>") -> list[MissionItem]:
    """Items of a QGroundControl .plan (a parsed dict, or its JSON text).

    For an ArduPilot plan (firmwareType 3) the home placeholder is rebuilt at seq 0 from
    ``plannedHomePosition``, so ``read_qgc_plan(to_qgc_plan(m)) == m.items`` for both profiles
    (a value that is a float32 comes back as the same float32, see ``_short``). Raises PlanFileError naming the path and the JSON line (text) or key path (dict).
    """
    if isinstance(data, (str, bytes)):
        try:
            data = json.loads(data)
        except json.JSONDecodeError as exc:
            raise PlanFileError(f"{path}, line {exc.lineno}: not JSON: {exc.msg}") from exc
    if not isinstance(data, dict):
        raise PlanFileError(f"{path}: expected a JSON object at the top level")
    file_type = data.get("fileType")
    if file_type != "Plan":
        raise PlanFileError(f"{path}: fileType {file_type!r} is not 'Plan'")
    mission = get_key(data, "mission", dict, path)
    mw = f"{path}: mission"
    raw_items = get_key(mission, "items", list, mw)
    firmware = mission.get("firmwareType", 0)
    items: list[MissionItem] = []
    if firmware == MAV_AUTOPILOT_ARDUPILOTMEGA:
        home = get_key(mission, "plannedHomePosition", list, mw)
        if len(home) != 3 or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in home):
            raise PlanFileError(f"{mw}.plannedHomePosition: expected [lat, lon, alt], got {home!r}")
        hw = f"{mw}.plannedHomePosition"
        items.append(make_item(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT,
                           x=_xy_from_float(float(home[0]), MAV_CMD_NAV_WAYPOINT, 0, "x", hw),
                           y=_xy_from_float(float(home[1]), MAV_CMD_NAV_WAYPOINT, 0, "y", hw),
                           z=float(home[2])))
    for k, raw in enumerate(raw_items):
        iw = f"{mw}.items[{k}]"
        kind = get_key(raw, "type", str, iw)
        if kind != "SimpleItem":
            name = raw.get("complexItemType", kind)
            raise PlanFileError(f"{iw}: {name!r} items are not supported, only SimpleItem")
        command = get_key(raw, "command", int, iw)
        frame = get_key(raw, "frame", int, iw)
        auto = get_key(raw, "autoContinue", bool, iw)
        params = get_key(raw, "params", list, iw)
        if len(params) != 7:
            raise PlanFileError(f"{iw}.params: expected 7 values, got {len(params)}")
        values = []
        for j, v in enumerate(params):
            if v is None:
                values.append(NAN)
            elif isinstance(v, bool) or not isinstance(v, (int, float)):
                raise PlanFileError(f"{iw}.params[{j}]: expected a number or null, got {v!r}")
            else:
                values.append(float(v))
        seq = len(items)
        items.append(MissionItem(seq=seq, frame=frame, command=command, current=1 if seq == 0 else 0,
                                 autocontinue=int(auto), param1=values[0], param2=values[1],
                                 param3=values[2], param4=values[3],
                                 x=_xy_from_float(values[4], command, frame, "x", f"{iw}.params[4]"),
                                 y=_xy_from_float(values[5], command, frame, "y", f"{iw}.params[5]"),
                                 z=values[6], mission_type=MAV_MISSION_TYPE_MISSION))
    return items


# --------------------------------------------------------------------------- files


def _safe_name(name: str) -> str:
    if (not isinstance(name, str) or not name or name.startswith(".") or "/" in name or "\\" in name
            or "\0" in name):
        raise InputError(f"vehicle {name!r}: name cannot be used as a file name")
    return name


def write_exports(missions: Iterable[Mission], out_dir: str | os.PathLike) -> list[Path]:
    """Write ``<vehicle>.waypoints`` (WPL 110) and ``<vehicle>.plan`` per mission, atomically.

    Each file is written with ``files.write_atomic`` (a temporary file moved into place, mode
    0666 & ~umask). Returns the paths written, in mission order. InputError on a vehicle name
    that is not a file name, on two missions of the same vehicle, or when ``out_dir`` is not
    writable.
    """
    missions = list(missions)
    out = Path(out_dir)
    seen: set[str] = set()
    for m in missions:
        if _safe_name(m.vehicle) in seen:
            raise InputError(f"vehicle '{m.vehicle}': two missions for one vehicle")
        seen.add(m.vehicle)
    written: list[Path] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        for m in missions:
            wpl = out / f"{m.vehicle}.waypoints"
            write_atomic(wpl, to_wpl(m))
            written.append(wpl)
            plan = out / f"{m.vehicle}.plan"
            write_atomic(plan, json.dumps(to_qgc_plan(m), indent=4, sort_keys=True, allow_nan=False) + "\n")
            written.append(plan)
    except OSError as exc:
        raise InputError(f"{exc.filename or out}: cannot write mission export: {exc.strerror or exc}") from exc
    return written
