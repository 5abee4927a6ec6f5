"""fleet.toml -> ``FleetSpec``; and the default fleet (the paper's four camera drones).

Every problem is a ``FleetError`` naming the file and the key, e.g.
``fleet.toml, key 'vehicle[2].camera.pitch_deg': must be < 0 (0 looks at the horizon)``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from ..errors import FleetError
from ..files import input_file_problem
from ..types import AUTOPILOTS, FleetSpec, LaunchSpec, VehicleSpec


TOP_KEYS = {"vehicle", "home", "autopilot", "fence", "altitude_reference", "launch"}
LAUNCH_KEYS = {"spacing_m", "heading_deg", "separation_h_m", "separation_v_m", "climb_mps",
               "descent_mps", "cruise_mps", "land_mps"}
PAD_KEYS = {"lat", "lon"}
HOME_KEYS = {"lat", "lon", "lat_deg", "lon_deg", "alt_m"}
VEHICLE_KEYS = {"name", "sysid", "altitude_m", "autopilot", "link", "camera", "acoustic",
                "altitude_reference", "pad"}
# Over a DEM, altitude_m is metres above the ground under the pose ("ground", the default) or
# above home ("home", as on flat ground, where the two are the same).
ALTITUDE_REFERENCES = ("ground", "home")
CAMERA_KEYS = {"image_width_px", "image_height_px", "focal_length_mm", "sensor_width_mm",
               "sensor_height_mm", "fx_px", "fy_px", "cx_px", "cy_px", "pitch_deg",
               "target_size_m", "n50_cycles", "max_range_m"}
ACOUSTIC_KEYS = {"min_range_m", "max_range_m"}

# The default fleet: the paper's scenario of four camera drones at 15, 30, 45 and 60 m.
# A small 1/2.3" camera (6.17 x 4.55 mm sensor, 4.5 mm lens, 4000 x 3000 px) on a gimbal
# pitched 40 degrees below the horizon.
DEFAULT_CAMERA = {
    "image_width_px": 4000, "image_height_px": 3000, "focal_length_mm": 4.5,
    "sensor_width_mm": 6.17, "sensor_height_mm": 4.55, "pitch_deg": -40.0,
}
DEFAULT_ALTITUDES_M = (15.0, 30.0, 45.0, 60.0)
MAX_ALTITUDE_M = 1000.0          # above home: past any drone's ceiling (and a mission's sense)


def _number(path: str, key: str, value: Any, *, positive: bool = False, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FleetError(path, f"must be a number, got {type(value).__name__} {value!r}", key=key)
    if integer and not isinstance(value, int):
        raise FleetError(path, f"must be a whole number, got {value!r}", key=key)
    if not math.isfinite(value):
        raise FleetError(path, f"must be finite, got {value!r}", key=key)
    if positive and value <= 0:
        raise FleetError(path, f"must be > 0, got {value!r}", key=key)
    return value


def _check_keys(path: str, where: str, table: dict, allowed: set[str]) -> None:
    for key in table:
        if key not in allowed:
            full = f"{where}.{key}" if where else key
            raise FleetError(path, "unknown key (allowed: " + ", ".join(sorted(allowed)) + ")", key=full)


def build_sensor(path: str, where: str, kind: str, table: dict, altitude_m: float):
    """Make a sensors.SensorModel from a fleet table, translating its errors to FleetError."""
    from sensors.errors import SensorConfigError

    try:
        if kind == "camera":
            _check_keys(path, where, table, CAMERA_KEYS)
            from sensors.camera import CameraModel

            for key, value in table.items():
                _number(path, f"{where}.{key}", value)
            for key in ("image_width_px", "image_height_px", "pitch_deg"):
                if key not in table:
                    raise FleetError(path, "missing", key=f"{where}.{key}")
            common = {k: table[k] for k in ("target_size_m", "n50_cycles", "max_range_m") if k in table}
            by_size = [k for k in ("focal_length_mm", "sensor_width_mm", "sensor_height_mm") if k in table]
            by_px = [k for k in ("fx_px", "fy_px") if k in table]
            if by_size and by_px:
                raise FleetError(path, "give either focal_length_mm + sensor_width_mm + sensor_height_mm "
                                 "or fx_px + fy_px, not both", key=where)
            if by_size:
                for key in ("focal_length_mm", "sensor_width_mm", "sensor_height_mm"):
                    if key not in table:
                        raise FleetError(path, "missing (focal_length_mm, sensor_width_mm and sensor_height_mm "
                                         "go together)", key=f"{where}.{key}")
                if "cx_px" in table or "cy_px" in table:
                    raise FleetError(path, "cx_px/cy_px go with fx_px/fy_px", key=where)
                return CameraModel.from_sensor_size(
                    focal_length_mm=table["focal_length_mm"], sensor_width_mm=table["sensor_width_mm"],
                    sensor_height_mm=table["sensor_height_mm"], image_width_px=table["image_width_px"],
                    image_height_px=table["image_height_px"], altitude_m=altitude_m,
                    pitch_deg=table["pitch_deg"], **common)
            if len(by_px) != 2:
                raise FleetError(path, "needs focal_length_mm + sensor_width_mm + sensor_height_mm "
                                 "or fx_px + fy_px", key=where)
            return CameraModel(image_width_px=table["image_width_px"], image_height_px=table["image_height_px"],
                               fx_px=table["fx_px"], fy_px=table["fy_px"], cx_px=table.get("cx_px"),
                               cy_px=table.get("cy_px"), altitude_m=altitude_m, pitch_deg=table["pitch_deg"],
                               **common)
        _check_keys(path, where, table, ACOUSTIC_KEYS)
        from sensors.acoustic import AcousticModel

        for key in ("min_range_m", "max_range_m"):
            if key not in table:
                raise FleetError(path, "missing", key=f"{where}.{key}")
            _number(path, f"{where}.{key}", table[key])
        return AcousticModel(min_range_m=table["min_range_m"], max_range_m=table["max_range_m"],
                             altitude_m=altitude_m)
    except SensorConfigError as exc:
        field = getattr(exc, "field", None)
        key = f"{where}.{field}" if field else where
        raise FleetError(path, str(exc), key=key) from exc


def _parse_launch(path: str, table: Any) -> LaunchSpec:
    if not isinstance(table, dict):
        raise FleetError(path, "must be a table", key="launch")
    _check_keys(path, "launch", table, LAUNCH_KEYS)
    vals = {k: float(_number(path, f"launch.{k}", v, positive=k != "heading_deg")) for k, v in table.items()}
    spec = LaunchSpec(**vals)
    if spec.spacing_m <= spec.separation_h_m:
        raise FleetError(path, f"{spec.spacing_m:g} m must be wider than the horizontal separation minimum "
                         f"{spec.separation_h_m:g} m (launch.separation_h_m)", key="launch.spacing_m")
    return spec


def _parse_pad(path: str, where: str, pad: Any) -> tuple[float, float]:
    if not isinstance(pad, dict):
        raise FleetError(path, "must be a table with lat and lon", key=f"{where}.pad")
    _check_keys(path, f"{where}.pad", pad, PAD_KEYS)
    if "lat" not in pad or "lon" not in pad:
        raise FleetError(path, "needs both lat and lon", key=f"{where}.pad")
    lat, lon = _number(path, f"{where}.pad.lat", pad["lat"]), _number(path, f"{where}.pad.lon", pad["lon"])
    if not -90 <= lat <= 90:
        raise FleetError(path, f"{lat} is outside [-90, 90]", key=f"{where}.pad.lat")
    if not -180 <= lon <= 180:
        raise FleetError(path, f"{lon} is outside [-180, 180]", key=f"{where}.pad.lon")
    return float(lat), float(lon)


def parse_fleet(data: dict, path: str = "<fleet>") -> FleetSpec:
    _check_keys(path, "", data, TOP_KEYS)
    launch = _parse_launch(path, data["launch"]) if "launch" in data else LaunchSpec()
    fence = data.get("fence", False)
    if not isinstance(fence, bool):
        raise FleetError(path, f"must be true or false (switch the uploaded fence on before arming), "
                         f"got {fence!r}", key="fence")
    autopilot = data.get("autopilot")
    if autopilot is not None and autopilot not in AUTOPILOTS:
        raise FleetError(path, f"must be one of {', '.join(AUTOPILOTS)}, got {autopilot!r}", key="autopilot")
    reference = data.get("altitude_reference", "ground")
    if reference not in ALTITUDE_REFERENCES:
        raise FleetError(path, f"must be one of {', '.join(ALTITUDE_REFERENCES)}, got {reference!r}",
                         key="altitude_reference")
    home_lat = home_lon = None
    if "home" in data:
        home = data["home"]
        if not isinstance(home, dict):
            raise FleetError(path, "must be a table with lat and lon", key="home")
        _check_keys(path, "home", home, HOME_KEYS)
        lat = home.get("lat", home.get("lat_deg"))
        lon = home.get("lon", home.get("lon_deg"))
        if lat is None or lon is None:
            raise FleetError(path, "needs both lat and lon", key="home")
        home_lat = _number(path, "home.lat", lat)
        home_lon = _number(path, "home.lon", lon)
        if not -90 <= home_lat <= 90:
            raise FleetError(path, f"{home_lat} is outside [-90, 90]", key="home.lat")
        if not -180 <= home_lon <= 180:
            raise FleetError(path, f"{home_lon} is outside [-180, 180]", key="home.lon")
    vehicles_raw = data.get("vehicle")
    if not isinstance(vehicles_raw, list) or not vehicles_raw:
        raise FleetError(path, "no [[vehicle]] tables", key="vehicle")
    vehicles: list[VehicleSpec] = []
    names: dict[str, int] = {}
    sysids: dict[tuple[str | None, int], int] = {}   # (link, sysid) -> vehicle: unique per link
    links: dict[str, int] = {}                        # link name -> first vehicle on it
    for idx, v in enumerate(vehicles_raw, start=1):
        where = f"vehicle[{idx}]"
        if not isinstance(v, dict):
            raise FleetError(path, "must be a table", key=where)
        _check_keys(path, where, v, VEHICLE_KEYS)
        name = v.get("name", f"uav{idx}")
        if not isinstance(name, str) or not name.strip() or any(c in name for c in "/\\\t\n"):
            raise FleetError(path, f"must be a non-empty name without slashes, got {name!r}", key=f"{where}.name")
        if name in names:
            raise FleetError(path, f"name {name!r} already used by vehicle[{names[name]}]", key=f"{where}.name")
        names[name] = idx
        link = v.get("link")
        if link is not None:
            if (not isinstance(link, str) or not link.strip() or link != link.strip()
                    or any(c in link for c in "=/\\\t\n ")):
                raise FleetError(path, f"must be a non-empty name without spaces, '=' or slashes, got {link!r}",
                                 key=f"{where}.link")
            links.setdefault(link, idx)
        sysid = v.get("sysid", idx)
        _number(path, f"{where}.sysid", sysid, integer=True)
        if not 1 <= sysid <= 254:
            raise FleetError(path, f"must be in 1..254, got {sysid}", key=f"{where}.sysid")
        if (link, sysid) in sysids:
            on = f" on link {link!r}" if link is not None else ""
            raise FleetError(path, f"sysid {sysid} already used by vehicle[{sysids[(link, sysid)]}]{on}",
                             key=f"{where}.sysid")
        sysids[(link, sysid)] = idx
        if "altitude_m" not in v:
            raise FleetError(path, "missing", key=f"{where}.altitude_m")
        altitude_m = float(_number(path, f"{where}.altitude_m", v["altitude_m"]))
        kinds = [k for k in ("camera", "acoustic") if k in v]
        if len(kinds) != 1:
            raise FleetError(path, "needs exactly one sensor table, [vehicle.camera] or [vehicle.acoustic]",
                             key=where)
        kind = kinds[0]
        if altitude_m <= 0:
            # Every vehicle flies a drone mission (take off to altitude_m above home).
            raise FleetError(path, f"must be > 0 (metres above home the drone flies at), got {altitude_m:g}",
                             key=f"{where}.altitude_m")
        if altitude_m > MAX_ALTITUDE_M:
            raise FleetError(path, f"must be at most {MAX_ALTITUDE_M:g} (metres above home the drone flies "
                             f"at), got {altitude_m:g}", key=f"{where}.altitude_m")
        table = v[kind]
        if not isinstance(table, dict):
            raise FleetError(path, "must be a table", key=f"{where}.{kind}")
        ap = v.get("autopilot", autopilot)
        if ap is not None and ap not in AUTOPILOTS:
            raise FleetError(path, f"must be one of {', '.join(AUTOPILOTS)}, got {ap!r}", key=f"{where}.autopilot")
        ref = v.get("altitude_reference", reference)
        if ref not in ALTITUDE_REFERENCES:
            raise FleetError(path, f"must be one of {', '.join(ALTITUDE_REFERENCES)}, got {ref!r}",
                             key=f"{where}.altitude_reference")
        sensor = build_sensor(path, f"{where}.{kind}", kind, table, altitude_m)
        pad = _parse_pad(path, where, v["pad"]) if "pad" in v else (None, None)
        vehicles.append(VehicleSpec(name=name, sysid=int(sysid), altitude_m=altitude_m, sensor=sensor,
                                    sensor_config={"kind": kind, **table}, autopilot=ap, link=link,
                                    altitude_reference=ref, pad_lat_deg=pad[0], pad_lon_deg=pad[1]))
    for link, first in links.items():
        if link in names:
            # --connect NAME=CONN names a vehicle or a link: the two must not be confused.
            raise FleetError(path, f"link {link!r} is also the name of vehicle[{names[link]}]",
                             key=f"vehicle[{first}].link")
    return FleetSpec(vehicles=tuple(vehicles), home_lat_deg=home_lat, home_lon_deg=home_lon,
                     autopilot=autopilot, source=path, fence=fence, launch=launch)


def read_fleet(path: str | Path) -> FleetSpec:
    p = Path(path)
    why = input_file_problem(p)       # before opening: never block on a FIFO nor read /dev/zero
    if why is not None:
        raise FleetError(str(p), why)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FleetError(str(p), "no such file") from None
    except UnicodeDecodeError as exc:
        raise FleetError(str(p), "is not UTF-8 text") from exc
    except OSError as exc:
        raise FleetError(str(p), f"cannot read: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise FleetError(str(p), f"is not valid TOML: {exc}") from exc
    return parse_fleet(data, str(p))


def default_fleet(autopilot: str | None = None) -> FleetSpec:
    data = {"vehicle": [
        {"name": f"uav{i + 1}", "sysid": i + 1, "altitude_m": alt, "camera": dict(DEFAULT_CAMERA)}
        for i, alt in enumerate(DEFAULT_ALTITUDES_M)
    ]}
    if autopilot:
        data["autopilot"] = autopilot
    spec = parse_fleet(data, "<default fleet>")
    return spec


def fleet_to_dict(fleet: FleetSpec) -> dict:
    """JSON-able record of the fleet as planned with (for plan.json and the log)."""
    out: dict[str, Any] = {"source": fleet.source, "autopilot": fleet.autopilot, "vehicle": []}
    if fleet.home_lat_deg is not None:
        out["home"] = {"lat": fleet.home_lat_deg, "lon": fleet.home_lon_deg}
    if fleet.fence:
        out["fence"] = True
    out["launch"] = {k: v for k, v in asdict(fleet.launch).items() if v is not None}
    for v in fleet.vehicles:
        entry = {"name": v.name, "sysid": v.sysid, "altitude_m": v.altitude_m, "autopilot": v.autopilot}
        if v.link is not None:
            entry["link"] = v.link
        if v.altitude_reference != "ground":
            entry["altitude_reference"] = v.altitude_reference
        if v.pad_lat_deg is not None:
            entry["pad"] = {"lat": v.pad_lat_deg, "lon": v.pad_lon_deg}
        entry[v.sensor_config["kind"]] = {k: val for k, val in v.sensor_config.items() if k != "kind"}
        out["vehicle"].append(entry)
    return out


def fleet_from_dict(record: dict, where: str = "the plan's inputs.fleet") -> FleetSpec:
    """The fleet a plan was made with, back from its record (``fleet_to_dict``): the same
    vehicles, sensors and home, for planning again (a re-plan of the survivors)."""
    if not isinstance(record, dict):
        raise FleetError(where, "is not a fleet record")
    data = {k: v for k, v in record.items() if k != "source" and v is not None}
    data["vehicle"] = [{k: v for k, v in entry.items() if v is not None} for entry in record.get("vehicle") or []]
    spec = parse_fleet(data, where)
    return replace(spec, source=str(record.get("source") or where))
