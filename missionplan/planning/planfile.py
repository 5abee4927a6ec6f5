"""plan.json: the machine-readable plan, written by ``plan`` and read by ``upload``/``fly``, and
its map layers (GeoJSON).

The format is documented in README ("plan.json"). ``format`` and ``version`` let readers
refuse files they do not understand; unknown extra keys are ignored. The ``missions`` block
(the mission policy) is the façade's to write (``operations.write_plan``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from ..errors import PlanFileError
from ..types import Deployment, GeoOrigin, VehiclePose

PLAN_FORMAT = "missionplan.plan"
PLAN_VERSION = 1

POSE_FIELDS = ("name", "sysid", "sensor_kind", "cluster", "x_enu_m", "y_enu_m", "heading_enu_rad",
               "lat_deg", "lon_deg", "alt_m", "yaw_deg", "gimbal_pitch_deg", "cost", "autopilot")


OPTIONAL_POSE_FIELDS = ("link",)   # written only when set; older plans lack them


def pose_to_dict(p: VehiclePose) -> dict[str, Any]:
    out = {f: getattr(p, f) for f in POSE_FIELDS}
    out.update({f: getattr(p, f) for f in OPTIONAL_POSE_FIELDS if getattr(p, f) is not None})
    return out


def deployment_from_plan(plan: dict, path: str = "<plan>") -> Deployment:
    """Rebuild the Deployment (poses, home) from a plan.json dict, validating what we use."""
    if not isinstance(plan, dict) or plan.get("format") != PLAN_FORMAT:
        raise PlanFileError(f"{path}: not a missionplan plan (missing \"format\": \"{PLAN_FORMAT}\")")
    version = plan.get("version")
    if not isinstance(version, int) or version > PLAN_VERSION:
        raise PlanFileError(f"{path}: plan format version {version!r} is newer than this missionplan "
                            f"understands ({PLAN_VERSION})")
    try:
        origin = GeoOrigin(**{k: float(plan["origin"][k]) for k in ("lat_deg", "lon_deg", "alt_m")})
        home = plan["home"]
        poses = []
        for idx, v in enumerate(plan["vehicles"]):
            where = f"vehicles[{idx}]"
            missing = [f for f in POSE_FIELDS if f not in v]
            if missing:
                raise PlanFileError(f"{path}: {where} is missing '{missing[0]}'")
            for f in ("lat_deg", "lon_deg", "alt_m", "yaw_deg"):
                if not isinstance(v[f], (int, float)) or not math.isfinite(v[f]):
                    raise PlanFileError(f"{path}: {where}.{f} must be a finite number, got {v[f]!r}")
            poses.append(VehiclePose(**{f: v[f] for f in POSE_FIELDS},
                                     **{f: v[f] for f in OPTIONAL_POSE_FIELDS if v.get(f) is not None}))
        cov = plan.get("coverage", {})
        airspace, transit = _airspace_and_transit(plan, path)
        return Deployment(origin=origin, home_lat_deg=float(home["lat_deg"]),
                          home_lon_deg=float(home["lon_deg"]), poses=tuple(poses),
                          idle=tuple(plan.get("idle", ())),
                          coverage_fraction=float(cov.get("fraction_inside", float("nan"))),
                          expected_detections=float(cov.get("expected_detections", float("nan"))),
                          total_cost=float(plan.get("total_cost", float("nan"))),
                          transit=transit, airspace=airspace)
    except PlanFileError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise PlanFileError(f"{path}: malformed plan ({type(exc).__name__}: {exc})") from exc


def _airspace_and_transit(plan: dict, path: str):
    """The plan's airspace (``AirspaceSpec``) and transit (``Transit``) blocks, None where absent."""
    from .airspace import spec_from_dict
    from .transit import transit_from_dict

    airspace = transit = None
    for key, read in (("airspace", spec_from_dict), ("transit", transit_from_dict)):
        block = plan.get(key)
        if block is None:
            continue
        try:
            value = read(block)
        except (KeyError, TypeError, ValueError) as exc:
            raise PlanFileError(f"{path}: {key}: malformed ({type(exc).__name__}: {exc})") from exc
        if key == "airspace":
            airspace = value
        else:
            transit = value
    if transit is not None:
        names = {v["name"] for v in plan["vehicles"]}
        unknown = [v.name for v in transit.vehicles if v.name not in names]
        if unknown:
            raise PlanFileError(f"{path}: transit: vehicle '{unknown[0]}' is not in the plan")
    return airspace, transit


def read_plan(path: str | Path) -> tuple[dict, Deployment]:
    p = Path(path)
    try:
        plan = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PlanFileError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise PlanFileError(f"{p}: is a directory (give the plan.json inside it)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PlanFileError(f"{p}: cannot read ({exc})") from exc
    except json.JSONDecodeError as exc:
        raise PlanFileError(f"{p}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from exc
    return plan, deployment_from_plan(plan, str(p))


def dumps(obj: Any) -> str:
    """JSON with NaN/inf written as null (strict JSON readers reject NaN)."""

    def clean(o):
        if isinstance(o, float):
            return o if math.isfinite(o) else None
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        return o

    return json.dumps(clean(obj), indent=2, allow_nan=False) + "\n"


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def planned_positions(plan: dict[str, Any]) -> list[tuple[str | None, int, float, float, float]]:
    """(name, sysid, lat_deg, lon_deg, alt_m) of each vehicle entry of a plan.json document that
    has a whole sysid and finite coordinates (the others are left out)."""
    vehicles = plan.get("vehicles")
    return [(v.get("name"), v["sysid"], v["lat_deg"], v["lon_deg"], v["alt_m"])
            for v in (vehicles if isinstance(vehicles, list) else ())
            if isinstance(v, dict) and type(v.get("sysid")) is int
            and all(_number(v.get(k)) for k in ("lat_deg", "lon_deg", "alt_m"))]


def plan_document_geojson(plan: dict[str, Any]) -> dict[str, Any]:
    """The map layers a plan.json document holds, as a GeoJSON FeatureCollection: cluster
    centres, each vehicle's footprint and position, and with an airspace its zones, rally points
    and transit paths (``pipeline.plan_geojson`` adds the targets of
    a fresh plan to these). plan.json does not hold the targets, so there are no target points;
    entries without the fields a feature needs are left out."""
    feats: list[dict[str, Any]] = []
    clusters = plan.get("clusters")
    items = clusters.get("items") if isinstance(clusters, dict) else None
    for entry in items if isinstance(items, list) else ():
        if not (isinstance(entry, dict) and _number(entry.get("lat_deg"))
                and _number(entry.get("lon_deg"))):
            continue
        feats.append({"type": "Feature",
                      "geometry": {"type": "Point", "coordinates": [entry["lon_deg"], entry["lat_deg"]]},
                      "properties": {"kind": "cluster_center", "cluster": entry.get("index"),
                                     "size": entry.get("size"),
                                     "name": f"cluster {entry.get('index')} centre "
                                             f"({entry.get('size')} target{'' if entry.get('size') == 1 else 's'})"}})
    vehicles = plan.get("vehicles")
    for v in vehicles if isinstance(vehicles, list) else ():
        if not isinstance(v, dict):
            continue
        ring = v.get("footprint_lonlat_deg")
        if isinstance(ring, list) and len(ring) >= 4:
            feats.append({"type": "Feature",
                          "geometry": {"type": "Polygon", "coordinates": [ring]},
                          "properties": {"kind": "footprint", "vehicle": v.get("name"),
                                         "sysid": v.get("sysid"), "cluster": v.get("cluster"),
                                         "name": f"{v.get('name')} footprint",
                                         "style": {"color": "#000000", "weight": 2, "fill": False}}})
        if _number(v.get("lat_deg")) and _number(v.get("lon_deg")):
            yaw = v.get("yaw_deg")
            feats.append({"type": "Feature",
                          "geometry": {"type": "Point", "coordinates": [v["lon_deg"], v["lat_deg"]]},
                          "properties": {"kind": "vehicle", "vehicle": v.get("name"), "sysid": v.get("sysid"),
                                         "name": f"{v.get('name')} (sysid {v.get('sysid')})"
                                                 + (f" yaw {yaw:.0f} deg" if _number(yaw) else ""),
                                         "yaw_deg": yaw, "alt_m": v.get("alt_m"),
                                         "gimbal_pitch_deg": v.get("gimbal_pitch_deg")}})
    if "airspace" in plan or "transit" in plan:          # zones, rally points, transit paths
        from .airspace import plan_features

        feats += plan_features(plan)
    return {"type": "FeatureCollection", "features": feats}
